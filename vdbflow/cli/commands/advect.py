"""``vdbflow advect``: carry a key frame's strokes through a motion cache, write the trajectories (.npz)."""

from __future__ import annotations

import argparse
import dataclasses
import os

from . import CAMERA_HELP, FRAMES_HELP, add_dask, add_progress, camera_of, frames, progress_of

HELP = "lift a key-frame drawing into 3D and carry its strokes through a motion cache"
#: the folder of a motion cache that keeps the cameras read from --stage (see read_usd_camera's memo_dir)
CAMERA_MEMO = ".vdbflow-cameras"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("cache", metavar="CACHE", help="motion cache folder (motion.json)")
    p.add_argument("--keyframe", required=True, metavar="KEY.svg", help="key-frame drawing (.svg or .json strokes)")
    p.add_argument("--out", required=True, metavar="RESULT.npz", help="the trajectories, a documented .npz")
    p.add_argument("--camera", metavar="PRIM|PARAMS", help=CAMERA_HELP.format(stage="--stage"))
    p.add_argument("--stage", metavar="SCENE.usd", help="USD stage holding the camera")
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse a key-frame SVG with malformed or empty elements (default: warn and leave them out), "
        "and a stroke wholly in the air that no depth reaches (default: warn and place it at the depth of "
        "the character's nearest part on screen)",
    )
    p.add_argument(
        "--keyframe-b",
        metavar="KEY_B.svg",
        help="a second, later key drawing with the same strokes: in-between the two keys "
        "(follows the 3D motion, hits both keys exactly)",
    )
    p.add_argument("--key-frame-b", type=float, metavar="F", help="frame of --keyframe-b (default: its data-frame)")
    p.add_argument(
        "--blend",
        choices=("smoothstep", "smootherstep", "linear"),
        default="smoothstep",
        help="two-key blend weight (default smoothstep)",
    )
    p.add_argument(
        "--key-frame",
        type=float,
        metavar="F",
        help="frame the drawing belongs to (default: its data-frame, else the cache's first frame)",
    )
    p.add_argument(
        "--frames",
        type=frames,
        metavar="SPEC",
        help=f"frames to advect over, one continuous span ({FRAMES_HELP}; default: the whole cache)",
    )
    p.add_argument("--order", type=int, default=4, choices=(1, 2, 3, 4), help="Runge-Kutta order (default 4)")
    p.add_argument("--steps-per-substep", type=int, default=1, metavar="K", help="integration steps per substep")
    p.add_argument(
        "--sampling",
        choices=("active", "trilinear"),
        default="active",
        help="velocity sampling at the edge of the active region (default active)",
    )
    p.add_argument(
        "--window",
        metavar="SPEC",
        default="off",
        help="history window: 'off' (default), 'on', or 'max_age=SUBSTEPS;shift=X,Y,Z' "
        "(voxels per merge) or 'shift=camera' (follow the camera), ';anchor=world|frame' "
        "(remembered velocities stay in the world, default, or move with --relative-to)",
    )
    p.add_argument(
        "--relative-to",
        metavar="FRAME",
        default="camera",
        help="reference frame to advect in: 'camera' (default: the camera's frame when it moves), "
        "'world', or an xform prim path of --stage",
    )
    p.add_argument(
        "--outside",
        choices=("frame", "world"),
        default="frame",
        help="where a point finds no velocity: ride with the frame (default) or stay put in the world",
    )
    p.add_argument(
        "--window-from",
        type=float,
        metavar="F",
        help="pre-roll the history window from frame F before the key frame (forward pass)",
    )
    p.add_argument("--depth", metavar="DEPTH.exr", help="lift onto this depth image instead of the motion field")
    p.add_argument(
        "--fallback-depth",
        type=float,
        metavar="Z",
        help="depth for strokes whose rays all miss the field (default: the depth of the character's "
        "nearest part on screen, with a warning)",
    )
    p.add_argument(
        "--perspective-widths",
        action="store_true",
        help="lines thin out as they recede (width scales with key depth / depth)",
    )
    p.add_argument(
        "--inset",
        type=float,
        default=0.0,
        metavar="VOXELS",
        help="lift points this many voxels past the field's first active voxel, toward the surface (default 0)",
    )
    from ...draw.defaults import SNAP_TOLERANCE  # not draw.lift's module: the parser imports no numpy

    p.add_argument(
        "--snap",
        type=float,
        default=SNAP_TOLERANCE,
        metavar="FRACTION",
        help="a lifted point where the field has no data at the key moves along its ray onto it, by at most "
        f"this fraction of its depth (default {SNAP_TOLERANCE:g}; 0: off)",
    )
    from ...draw.defaults import REFIT_DEFAULTS as DEFAULTS

    p.add_argument(
        "--emit",
        choices=("attr", "auto", "none"),
        default="attr",
        help="which strokes are emitted (trails drawn from their attached end's path, see docs/strokes.md): "
        "attr (default) those the key frame marks with data-emit; auto also every unmarked open stroke with "
        "exactly one end on the moving field at the key, from that end, and every other one whose end's recent "
        "path is the drawing (it says which and why); none carries every stroke",
    )
    p.add_argument(
        "--samples",
        choices=("dense", "control"),
        default="dense",
        help="carry each stroke as dense samples along its curve and refit the curve at every sample "
        "(dense, default), or carry only its control points (control; an emitted stroke is made from its "
        "anchor's path either way)",
    )
    # the refit's numbers, defaults from draw.refit.DEFAULTS (draw.defaults'): flag, DEFAULTS key, metavar, help
    for flag, key, metavar, text in (
        ("--sample-spacing", "sample_spacing_px", "PX", "key-frame pixels between dense samples"),
        (
            "--smoothing",
            "smoothing",
            "L",
            "refit smoothing: the wavelength, as a fraction of a stroke's length, at which its departure "
            "from the drawn shape is halved; 0 = off",
        ),
        (
            "--coherence",
            "coherence",
            "C",
            "pull of the refit toward the previous frame's shape moved by the samples' mean motion, per frame; 0 = off",
        ),
    ):
        p.add_argument(
            flag, type=float, default=DEFAULTS[key], metavar=metavar, help=f"{text} (default {DEFAULTS[key]:g})"
        )
    p.add_argument(
        "--dynamic-points",
        action=argparse.BooleanOptionalAction,
        default=DEFAULTS["dynamic_points"],
        help="add control points where a stroke has stretched (default on)",
    )
    p.add_argument(
        "--watch",
        action="store_true",
        help="after the first run, run again each time the key file is saved (Ctrl-C stops): each run rewrites "
        "the result, renders its frames into RESULT_frames/ (--render) and prints one line; worker processes "
        "draw part of the frames (VDBFLOW_FRAME_WORKERS=N, default one fewer than the cores, at most 3, about "
        "80 MB each of their own)",
    )
    p.add_argument(
        "--no-window-cache",
        dest="window_cache",
        action="store_false",
        help="with --window: neither reuse nor store the merged history-window fields in "
        "CACHE/.vdbflow-windows/, and neither build nor use the cache's history index in "
        "CACHE/.vdbflow-history/ (by default a run reuses the fields an earlier run with the same cache, "
        "window and key frame stored, and stores its own, and reads the grids through the index, built "
        "by the first run; see docs/advection.md and docs/reliability.md)",
    )
    p.add_argument(
        "--no-camera-cache",
        dest="camera_cache",
        action="store_false",
        help="with --stage: neither reuse nor store the camera read from the stage (nor its frame's states) in "
        "CACHE/.vdbflow-cameras/ (by default a run takes the camera an earlier run read from the same stage, prim "
        "and times while the stage's files are unchanged, without importing pxr, and the camera frame's states it "
        "computed)",
    )
    p.add_argument("--render", default="png", metavar="FORMATS", help="with --watch: the frames' formats (default png)")
    p.add_argument("--watch-runs", type=int, metavar="N", help=argparse.SUPPRESS)  # tests: stop after N runs
    add_progress(p)
    add_dask(p)


def parse_window(spec: str, camera=None):
    """``off`` -> None; ``on`` -> HistoryWindow(); ``max_age=N;shift=X,Y,Z|camera;anchor=world|frame``
    -> HistoryWindow(...).

    ``max_age`` is in substeps; ``shift`` is a constant offset in voxels per
    merge, or ``camera`` to move the window with the camera's position;
    ``anchor`` is the window's anchor (see :class:`vdbflow.HistoryWindow`).
    """
    from ...core.errors import UsageError
    from ...field.window import HistoryWindow

    s = (spec or "off").strip()
    if s.lower() in ("off", "none", "no"):
        return None
    if s.lower() in ("on", "yes", "default"):
        return HistoryWindow()
    kw = {}
    for part in filter(None, (x.strip() for x in s.split(";"))):
        k, _, v = part.partition("=")
        k = k.strip().lower().replace("-", "_")
        v = v.strip()
        if k == "max_age":
            try:
                kw[k] = int(v)
            except ValueError:
                raise UsageError(f"--window: max_age={v!r} is not a whole number of substeps") from None
        elif k == "shift":
            if v.lower() == "camera":
                if camera is None:
                    raise UsageError("--window shift=camera needs a camera")
                kw[k] = lambda t, cam=camera: cam.at(t).position
            else:
                try:
                    kw[k] = tuple(float(x) for x in v.split(","))
                except ValueError:
                    raise UsageError(f"--window: shift={v!r} is not X,Y,Z voxels or 'camera'") from None
        elif k == "anchor":
            if v not in ("world", "frame"):
                raise UsageError(f"--window: anchor={v!r} must be 'world' or 'frame'")
            kw[k] = v
        else:
            raise UsageError(f"--window: unknown key {k!r} (known: max_age, shift, anchor)")
    return HistoryWindow(**kw)


def _camera(args, manifest, frames):
    if not (args.camera and "=" in args.camera) and manifest.extra.get("space") == "pixels":
        return None
    ts = manifest.times
    if frames is not None:
        ts = ts[(ts >= frames[0] / manifest.fps - 1e-9) & (ts <= frames[1] / manifest.fps + 1e-9)]
    # a new process with the same stage takes the camera read before (CACHE/.vdbflow-cameras), without pxr
    memo = os.path.join(manifest.cache_dir, CAMERA_MEMO) if args.camera_cache and manifest.cache_dir else None
    return camera_of(args.camera, args.stage, ts, memo_dir=memo)


def span_of(spec):
    """A FrameSpec as the (first, last) span advection integrates over (no holes)."""
    from ...core.errors import UsageError

    if spec is None:
        return None
    if not spec.contiguous():
        raise UsageError(
            f"--frames {spec.text}: advection runs over one continuous span of frames; "
            f"give FIRST-LAST or FIRST:LAST (e.g. {spec.first:g}-{spec.last:g})"
        )
    return spec.bounds()


def _frame(args):
    from ...core.errors import FrameError

    rel = (args.relative_to or "camera").strip()
    if rel in ("camera", "world"):
        return rel
    if not rel.startswith("/"):
        raise FrameError(f"--relative-to {rel!r}: give 'camera', 'world' or a prim path (/...) of --stage")
    if not args.stage:
        raise FrameError(f"--relative-to {rel}: a prim path needs --stage SCENE.usd")
    from ...adapters.usd.camera import read_usd_frame

    return read_usd_frame(args.stage, rel)


def option_groups(args, camera) -> dict:
    """The advection's option groups from the parsed arguments, built once: ``integration``,
    ``window``, ``lift`` and ``refit`` for :func:`vdbflow.app.advect.advect_keyframe` (and the
    Dask tasks, which get the same objects)."""
    from ...draw.lift import Lift
    from ...draw.refit import Refit
    from ...field.options import Integration, Window

    return {
        "integration": Integration(
            order=args.order,
            steps_per_substep=args.steps_per_substep,
            method=args.sampling,
            frame=_frame(args),
            outside=args.outside,
        ),
        "window": Window(parse_window(args.window, camera), args.window_from),
        "lift": Lift(
            depth=args.depth,
            fallback_depth=args.fallback_depth,
            inset_voxels=args.inset,
            snap=args.snap,
            perspective_widths=args.perspective_widths,
            in_air="refuse" if args.strict else "nearest",
        ),
        "refit": Refit(
            samples=args.samples,
            sample_spacing_px=args.sample_spacing,
            smoothing=args.smoothing,
            coherence=args.coherence,
            dynamic_points=args.dynamic_points,
        ),
    }


def run(args) -> int:
    from ...app.distributed import advect_keyframe
    from ...field.sequence import MotionSequence
    from ...io.result import save_result

    seq = MotionSequence.open(args.cache)  # motion.json read once, here
    args.frames = span_of(args.frames)
    cam = _camera(args, seq.manifest, args.frames)
    groups = option_groups(args, cam)  # built once, for every run of --watch

    # --watch keeps the fields each substep is sampled in between its runs (the drawing never changes them)
    # a single run keeps them on disk for the next process (the same cache, window and key frame)
    memo = None
    if args.watch:  # the lazy window's fields per interval, else whole merged fields (field.atlasmemo)
        # scipy's OpenBLAS loaded here, in the thread whose BLAS limit holds (loaded later in another
        # thread, threadpoolctl leaves it its threads, which spin beside each re-run: core.threads;
        # the demo's re-runs' advect 0.27-0.30 s without this, 0.19-0.21 s with it)
        import scipy.linalg  # noqa: F401
        from ...field.atlasmemo import AtlasMemo

        memo = AtlasMemo()
    if args.window != "off" and args.window_cache:
        # the cache's history index (built once, here when it has none): the window is merged only
        # where the points are (field.lazy); where that does not apply, the merged fields are stored
        seq = seq.with_history()
    elif seq.history is not None:
        seq = dataclasses.replace(seq, history=None)  # the window merged whole from the files
    if memo is None and args.window_cache and args.window != "off":
        from ...field.windowstore import WindowStore

        memo = WindowStore(seq.cache_dir)
    if args.watch:
        groups = _kept_between_runs(groups, seq, cam)
        depths: dict = {}  # the --depth image, read once (again when the file changes)

    def once():
        if args.watch:
            groups["lift"] = _depth_read(groups["lift"], args.depth, depths)
        return _advect_once(args, seq, cam, groups, advect_keyframe, save_result, memo)

    if not args.watch:
        print("\n".join(once()[1]))
        return 0
    import time

    from ...app.watch import watch_files

    from ...core.errors import UsageError
    from ...draw.render import FORMATS

    frames_dir = _frames_dir(args.out)
    formats = [f.strip() for f in args.render.split(",") if f.strip()]
    if not formats or set(formats) - set(FORMATS):
        raise UsageError(f"--render {args.render!r}: give formats among {', '.join(FORMATS)}")

    # processes that draw part of each run's frames, started now (their imports while the first run advects)
    pool = _watch_pool(formats)

    def again() -> str:
        from ...app.render import render_frames

        t0 = time.perf_counter()
        res, lines = once()
        t1 = time.perf_counter()
        # the fast PNG writer: the same pixels, written in about a quarter of the time (the artist waits)
        written = render_frames(res, out_dir=frames_dir, formats=formats, png_writer="fast", pool=pool)
        n = sum(len(v) for v in written.values())
        return "; ".join(
            [
                *lines,
                f"rendered {n} files into {frames_dir} (advect {t1 - t0:.2f} s, render {time.perf_counter() - t1:.2f} s)",
            ]
        )

    with pool:
        watch_files([k for k in (args.keyframe, args.keyframe_b) if k], again, runs=args.watch_runs)
    return 0


def _watch_pool(formats):
    """``--watch``'s frame workers (:class:`~vdbflow.app.framepool.FramePool`): none when ``formats``
    draw no frame (``usd`` only) or ask for a preview, whose frames ``render_frames`` draws here."""
    from ...app.framepool import FramePool
    from ...app.render import pool_draws

    return FramePool() if pool_draws(formats) else FramePool(0)


def _kept_between_runs(groups: dict, seq, cam) -> dict:
    """``--watch``: the reference frame resolved once, so the camera's matrices and velocities it
    computes at each substep and stage (memoised in the Frame, the same values every run) are kept
    from one run to the next instead of being computed again."""
    import dataclasses

    from ...app.advect import advection_frame

    man = seq.manifest
    space = man.extra.get("space", "world") if isinstance(man.extra, dict) else "world"
    ig = groups["integration"]
    return {**groups, "integration": dataclasses.replace(ig, frame=advection_frame(ig.frame, cam, space))}


def _depth_read(lift, path, kept: dict):
    """``--watch``: ``lift`` with the ``--depth`` image read once and kept in ``kept`` (read again
    when the file's modification time or size changes), not read every run."""
    if not path:
        return lift
    import dataclasses

    from ...adapters.oiio import read_depth_exr
    from ...core.arrays import frozen

    try:
        st = os.stat(path)
    except OSError:
        return dataclasses.replace(lift, depth=path)  # read_depth_exr names the problem
    key = (os.fspath(path), st.st_mtime_ns, st.st_size)
    if key not in kept:
        kept.clear()
        kept[key] = frozen(read_depth_exr(path))
    return dataclasses.replace(lift, depth=kept[key])


def _frames_dir(out) -> str:
    root = os.path.splitext(os.fspath(out))[0]
    return root + "_frames"


def _advect_once(args, seq, cam, groups, advect_keyframe, save_result, memo=None):
    """One advection of the key file(s) as they are now: ``(result, the lines to print)``."""
    from ...io.keyframes import read_keyframe

    if args.strict:
        for key in filter(None, (args.keyframe, args.keyframe_b)):
            read_keyframe(key, strict=True)
    res = advect_keyframe(
        seq,
        args.keyframe,
        cam,
        key_frame=args.key_frame,
        frames=args.frames,
        key_b=args.keyframe_b,
        key_b_frame=args.key_frame_b,
        blend=args.blend,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=progress_of(args),
        **groups,
        emit=args.emit,
        **({} if memo is None else {"fields_memo": memo}),
        # a camera frame's states for the next process, beside the camera read from the stage
        frame_memo=os.path.join(seq.cache_dir, CAMERA_MEMO) if args.camera_cache and seq.cache_dir else None,
    )
    if args.stage:  # what render/view --occlude hide strokes behind by default
        res = dataclasses.replace(res, stage=os.path.abspath(args.stage))
    save_result(args.out, res)
    for s, note in zip(res.strokes, res.emit_notes):
        if note:
            print(f"{s.name}: {note}")
    inside = float(res.inside.mean()) if res.inside.size else 0.0
    lines = [
        f"advected {len(res.strokes)} strokes ({res.points_carried()}) over {len(res.times)} samples, "
        f"frames {res.frames[0]:g}..{res.frames[-1]:g}; {inside:.0%} of point-samples inside the field; "
        f"wrote {args.out}"
    ]
    if hasattr(memo, "keep_atlas") and memo.hits + memo.misses:
        lines.append(
            f"history window: {memo.hits} intervals sampled from the fields earlier runs kept, {memo.misses} merged "
            f"at the points' leaves ({memo.used / 1e9:.2f} of {memo.budget / 1e9:.2f} GB kept)"
        )
        memo.hits = memo.misses = 0
    elif seq.history is not None and not (
        memo is not None and getattr(memo, "reused", 0) + getattr(memo, "written", 0)
    ):
        line = f"history window: merged at the points' leaves from the history index {seq.history.folder}"
        if getattr(memo, "sampled", 0) + getattr(memo, "merged", 0):
            line += f"; {memo.sampled} intervals sampled from the atlases kept in {memo.root}, {memo.merged} merged"
            memo.sampled = memo.merged = 0
        lines.append(line)
    elif memo is not None and hasattr(memo, "reused"):
        lines.append(
            f"history window: {memo.reused} substep fields reused from {memo.root}, {memo.written} stored there"
        )
    gap = res.key_gap
    if gap is not None:
        lines.append(
            f"two keys: the largest departure of key B from key A's advected motion is {gap[0]:.4g} world units "
            f"at frame {gap[1] * res.fps:.4g}"
        )
    return res, lines

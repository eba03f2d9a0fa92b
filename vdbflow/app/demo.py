"""The demo: from nothing to a finished clip on the embedded bird scene.

This module owns the orchestration of ``vdbflow demo``; each stage calls the
library's public pieces and records its time and peak memory:

1. **scene** -- :func:`vdbflow.app.scenes.write_bird_scene` (USD, with its camera);
2. **export** -- the velocity cache (:func:`vdbflow.adapters.usd.stage.export_stage`),
   10 substeps per frame;
3. **advect** -- the shot's key frame (``data/bird_contrails_flap.svg`` for the
   default ``flap`` shot) lifted into 3D at its key frame and carried through
   the history window (:func:`vdbflow.app.advect.advect_keyframe`), then measured
   (:mod:`vdbflow.app.metrics`: arc length against the key, cusps, the distance
   both ways between each contrail and its tip's true recent path, the anchor's
   drift, the key frame against the drawing);
4. **render** -- PNG, EXR and SVG frames and the USD curves layer
   (:func:`vdbflow.app.render.render_frames`, strokes hidden where the bird is in
   front of them), then a contact sheet and an animated preview of the strokes
   over a flat-shaded render of the bird and a painted sky (:mod:`vdbflow.sky`);
5. **accuracy** -- the thesis's Table 7.1 test: a point seeded on the back edge
   of the tail, advected through the cache and compared with the vertex at
   every substep;
6. **report** -- ``report.html``, self-contained.

Each stage is a function of the run (:data:`STAGES`, in order); what one makes for the next ones
(the cache, the result, the pictures) it leaves on the run.  Re-running reuses every stage whose
inputs have not changed (a stamp file per stage records a digest of its inputs; see
``docs/reliability.md``).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from importlib import import_module, resources
from pathlib import Path
from typing import Callable

import numpy as np

from ..core.errors import VdbflowError
from ..core.files import replacing, write_text
from .report import StageLog

_LIFT, _ADVECT = "vdbflow.draw.lift", "vdbflow.app.advect"

#: the demo's inputs: the repository's data/ folder, shipped in the package as vdbflow/data
DATA_DIR = Path(str(resources.files("vdbflow") / "data"))
#: each shot's key-frame drawing (tools/make_bird_keyframe.py draws them)
KEYFRAMES = {
    "flap": DATA_DIR / "bird_contrails_flap.svg",
    "glide": DATA_DIR / "bird_contrails.svg",
    "banking": DATA_DIR / "bird_contrails_banking.svg",
}
KEYFRAME = KEYFRAMES["flap"]
#: the contact sheet's and the preview GIF's frames are at most this wide (pixels)
PREVIEW_WIDTH = 480
#: the page to scrub that the previews write beside them, and the report embeds
VIEW_PAGE = "view/index.html"


@dataclass(frozen=True)
class DemoSettings:
    """What the demo does; the defaults are the documented demo."""

    frames: int = 144
    preroll: int = 12
    substeps: int = 10  # scenes.DEMO_SUBSTEPS
    voxel_size: float = 0.5  # scenes.DEMO_VOXEL_SIZE
    #: what a band voxel holds (export_motion's ``extension``): "linear", the surface's local
    #: affine motion, keeps Table 7.1 at the demo's voxel size near the finer cache's figure
    extension: str = "linear"
    width: int = 960
    height: int = 540
    accuracy_substeps: int = 1250
    #: the Table 7.1 test runs through a second cache of just its frames at this voxel size
    #: (None: through the demo cache itself; with the "linear" extension the glide shot measures
    #: 0.0012 % of the motion box at 0.5 against 0.0011 % at 0.25, which costs a second export)
    accuracy_voxel_size: float | None = None
    #: the history window forgets velocities older than this many substeps (240: 1 s at 10 a frame).
    #: The contrails trail 0.45 s of the tips' paths, so none of their samples sits in older wake;
    #: a window that never forgets (None) grows with the flight, and its merges then took as long as
    #: the rest of the advection (the same strokes, to the last bit of the measures)
    window_max_age: int | None = 240
    inset_voxels: float = 2.0
    #: the reference frame the strokes are advected in ("camera": the tracking camera's; "world")
    frame: str = "camera"
    formats: tuple = ("png", "exr", "svg", "usd")
    preview_every: int = 1
    contact_every: int = 8
    compare_2d: bool = True
    compare_every: int = 24
    #: the report shows one frame of the key frame advected world-relative beside the camera-relative
    #: result, ``compare_after`` frames after the key (at most the clip's last frame)
    compare_frames: bool = True
    compare_after: int = 40
    #: the scene's shot (vdbflow.app.scenes.SHOTS; scenes.DEFAULT_SHOT)
    shot: str = "flap"

    def check(self) -> None:
        from .scenes import get_shot

        get_shot(self.shot)
        if self.frames < 2:
            raise VdbflowError("the demo needs at least 2 frames")
        if self.preroll < 0:
            raise VdbflowError("the pre-roll must be >= 0 frames")
        if self.substeps < 1:
            raise VdbflowError("the demo needs at least 1 substep per frame")
        if not (self.voxel_size > 0 and math.isfinite(self.voxel_size)):
            raise VdbflowError(f"voxel size must be positive, got {self.voxel_size}")
        if self.accuracy_substeps < 1:
            raise VdbflowError("the accuracy test needs at least 1 substep")
        if self.frame not in ("camera", "world"):
            raise VdbflowError(f"the demo advects in the 'camera' or the 'world' frame, not {self.frame!r}")


class _Say:
    def __init__(self, quiet: bool, verbose: bool):
        self.quiet, self.verbose = quiet, verbose

    def __call__(self, msg: str, *, detail: bool = False) -> None:
        if self.quiet or (detail and not self.verbose):
            return
        print(msg, file=sys.stderr, flush=True)


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, (bytes, bytearray)):
            h.update(p)
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


class _Stamp:
    """A stage's record of the digest of its inputs, beside its outputs."""

    def __init__(self, path: Path):
        self.path = path

    def matches(self, digest: str, *outputs: Path) -> bool:
        try:
            ok = json.loads(self.path.read_text()).get("digest") == digest
        except (OSError, ValueError):
            return False
        return ok and all(Path(o).exists() for o in outputs)

    def write(self, digest: str) -> None:
        write_text(self.path, json.dumps({"digest": digest}))


# -- pictures of the bird (for the contact sheet, the preview and the report) -------------------


def bird_plate(time_code: float, camera, width: int, height: int, shot: str = "glide") -> np.ndarray:
    """A flat-shaded render of the bird at ``time_code``: premultiplied RGBA (H, W, 4) float32."""
    from . import scenes
    from ..draw.shade import shade_mesh

    return shade_mesh(scenes.bird_points(time_code, shot), scenes.bird_mesh().triangles, camera, width, height)


def shot_sky(shot: str = "glide"):
    """The painted sky plate around a shot (:class:`vdbflow.sky.SkyPlate`), placed from its camera path."""
    from . import scenes
    from .sky import SkyPlate

    frames = np.arange(scenes.FIRST_FRAME, scenes.FIRST_FRAME + scenes.FRAMES, 4.0)
    eyes = np.array([scenes.camera_matrix(f, shot)[:3, 3] for f in frames])
    low = min(eyes[:, 1].min(), min(scenes.bird_points(f, shot)[:, 1].min() for f in frames))
    return SkyPlate(
        centre=(float(eyes[:, 0].mean()), float(eyes[:, 2].mean())),
        ground=float(low) - 40.0,
        eye=float(eyes[:, 1].mean()),
    )


def backdrop(time_code: float, camera, width: int, height: int, shot: str = "glide", *, sky=None) -> np.ndarray:
    """The bird (:func:`bird_plate`) over the shot's painted sky: opaque premultiplied RGBA (H, W, 4) float32."""
    sky = sky or shot_sky(shot)
    return _over(bird_plate(time_code, camera, width, height, shot), sky.render(camera, width, height))


def _over(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    return top + bottom * (1.0 - top[..., 3:4])


# -- the stages ---------------------------------------------------------------------------------


def run_demo(
    out="demo_out",
    *,
    settings: DemoSettings | None = None,
    keyframe=None,
    quiet: bool = False,
    verbose: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
) -> dict:
    """Run the demo into folder ``out``; returns a summary dict (also ``out/summary.json``).

    ``workers`` / ``scheduler`` run the export, the advection and the render as
    Dask tasks (see :mod:`vdbflow.app.distributed`); default: in this process.
    """
    from ..core.threads import one_blas_thread
    from .distributed import dask_client

    # numpy's BLAS on one thread for the whole run, not only inside the engine's calls: the small
    # products and 4x4 inverses of the stages around them (cameras, transforms, refits) spun
    # OpenBLAS's idle threads, which took the second process's core (core/threads.py)
    with dask_client(workers=workers, scheduler=scheduler) as client, one_blas_thread():
        return _run_demo(out, settings=settings, keyframe=keyframe, quiet=quiet, verbose=verbose, client=client)


@dataclass
class _Run:
    """One demo run: its settings and folders, and what each stage hands on to the next ones."""

    out: Path
    st: DemoSettings
    key: Path
    say: _Say
    progress: bool
    client: object
    first: int
    last: int
    log: StageLog = field(default_factory=StageLog)
    summary: dict = field(default_factory=dict)
    scene: Path | None = None
    cache: Path | None = None
    export: object = None  # the export's summary
    manifest: object = None
    res: object = None  # the AdvectResult
    coherence: dict = field(default_factory=dict)
    flist: list = field(default_factory=list)
    sheet_png: bytes | None = None
    acc: dict = field(default_factory=dict)
    compare_png: bytes | None = None
    frames_png: bytes | None = None
    #: the second process (:class:`vdbflow.app.beside.Beside`; false: none)
    beside: object = None

    @property
    def result_path(self) -> Path:
        """The advection's result file (``result.npz`` in the output folder)."""
        return self.out / "result.npz"


def _run_demo(out, *, settings, keyframe, quiet, verbose, client) -> dict:
    """:func:`run_demo` on ``client`` (None: in this process): the :data:`STAGES` in order.

    Parameters
    ----------
    out : path
        Output folder (created). Re-running reuses what is still valid.
    settings : DemoSettings, optional
        Shorter or coarser runs for tests; the defaults are the documented demo.
    keyframe : path, optional
        The key-frame drawing (default: the shot's, :data:`KEYFRAMES`).
    quiet, verbose : bool
        No output at all / more detail.
    """
    from . import scenes

    st = settings or DemoSettings()
    st.check()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = Path(keyframe) if keyframe else KEYFRAMES[st.shot]
    if not key.is_file():
        raise VdbflowError(
            f"{key}: the demo's key-frame drawing is missing (run from a source checkout, or pass --keyframe)"
        )
    run = _Run(
        out=out,
        st=st,
        key=key,
        say=_Say(quiet, verbose),
        progress=not quiet,
        client=client,
        first=scenes.FIRST_FRAME,
        last=scenes.FIRST_FRAME + st.frames - 1,
    )
    run.summary["settings"] = asdict(st)
    from .beside import Beside, wanted

    run.beside = Beside(enabled=client is None and wanted())
    try:
        for stage in STAGES:
            if stage.start is not None and stage.after is None:
                stage.start(run)
        for stage in STAGES:
            stage.run(run)
            for later in STAGES:
                if later.start is not None and later.after == stage.name:
                    later.start(run)
    finally:
        run.beside.close()
    return run.summary


def _beside(run: _Run, rec, got) -> None:
    """Record a stage that ran in the second process (``got``: :meth:`Beside.take`'s pair): its own
    time, CPU time and memory there, in place of the wait for it that ``rec`` measured here."""
    side, _value = got
    side.note = "; ".join(x for x in (side.note, rec.note) if x and x != "reused")
    i = next(i for i in range(len(run.log.stages) - 1, -1, -1) if run.log.stages[i] is rec)
    run.log.stages[i] = side


def _scene(run: _Run) -> None:
    """1. The bird's USD scene, baked at every substep as a DCC would bake it for a motion export."""
    from . import scenes

    st, out = run.st, run.out
    run.scene = scene = out / "scene" / "bird.usdc"
    with run.log.stage("scene") as rec:
        stamp = _Stamp(out / "scene" / ".stamp.json")
        d = _digest("scene", st.frames, st.preroll, st.substeps, st.shot, Path(scenes.__file__).read_bytes())
        if stamp.matches(d, scene):
            rec.note = "reused"
        else:
            scenes.write_bird_scene(
                scene, frames=st.frames, preroll=st.preroll, samples_per_frame=st.substeps, shot=st.shot
            )
            stamp.write(d)
        run.say(
            f"scene     {scene} ({st.shot} shot, {st.frames} frames at {scenes.FPS:g} fps)"
            f"{' [reused]' if rec.note else ''}"
        )


def _export(run: _Run) -> None:
    """2. The velocity cache (the export resumes by itself: valid files are kept)."""
    from . import distributed

    st = run.st
    run.cache = cache = run.out / "cache"
    frames = list(range(run.first - st.preroll, run.last + 1))
    options = {"voxel_size": st.voxel_size, "substeps": st.substeps, "extension": st.extension}
    side_cpu = 0.0
    with run.log.stage("export") as rec:
        if run.beside and len(frames) >= 2:
            # two processes, half of the frames each (the files are the same whoever writes them)
            t0 = time.perf_counter()
            scene, cut = str(run.scene.absolute()), len(frames) // 2
            run.beside.submit("export", distributed.export_chunk, scene, str(cache), frames[cut:], None, None, options)
            mine = distributed.export_chunk(scene, str(cache), frames[:cut], None, None, options)
            side, theirs = run.beside.take("export")
            side_cpu = side.cpu_seconds
            motion, camera = distributed.scene_inputs(scene)
            summ = distributed.combine_chunks(
                cache, motion, camera, frames, [mine, theirs], options, seconds=time.perf_counter() - t0
            )
        else:
            summ = distributed.export_stage(
                run.scene,
                cache,
                frames=(frames[0], frames[-1]),
                progress=run.progress,
                client=run.client,
                **options,
            )
        rec.note = f"{summ.written} written, {summ.kept} kept{', in 2 processes' if side_cpu else ''}"
        run.say(summ.format(), detail=True)
        run.say(f"export    {summ.files} substep grids in {cache} ({rec.note})")
    rec.cpu_seconds += side_cpu  # the second process's half
    run.export = summ
    run.summary["export"] = {
        "files": summ.files,
        "bytes_on_disk": summ.bytes_on_disk,
        "dense_bytes": summ.dense_bytes,
        "active_voxels": [
            int(summ.active_voxels.min()),
            int(np.median(summ.active_voxels)),
            int(summ.active_voxels.max()),
        ],
    }


def _advect(run: _Run) -> None:
    """3. The key frame lifted and carried through the history window, pre-rolled: ``result.npz``."""
    from ..adapters.usd.camera import read_usd_camera
    from ..draw.lift import Lift
    from ..draw.refit import DEFAULTS as REFIT_DEFAULTS
    from ..field.options import Integration, Window
    from ..field.window import HistoryWindow
    from ..io.manifest import read_manifest
    from ..io.result import RESULT_VERSION, load_result, save_result
    from . import distributed, scenes

    st, out, cache, key, first, last = run.st, run.out, run.cache, run.key, run.first, run.last
    run.manifest = man = read_manifest(cache)
    result_path = run.result_path
    with run.log.stage("advect") as rec:
        stamp = _Stamp(out / ".advect.stamp.json")
        d = _digest(
            "advect",
            (cache / "motion.json").read_bytes(),
            key.read_bytes(),
            st.window_max_age,
            st.preroll,
            st.inset_voxels,
            st.frame,
            RESULT_VERSION,
            sorted(REFIT_DEFAULTS.items()),
            # the code the result depends on most: the window, the lift and advect_keyframe
            *(Path(import_module(m).__file__).read_bytes() for m in (HistoryWindow.__module__, _LIFT, _ADVECT)),
        )
        if stamp.matches(d, result_path):
            res = load_result(result_path)
            rec.note = "reused"
        else:
            cam = read_usd_camera(run.scene, scenes.CAMERA, times=man.times)
            res = distributed.advect_keyframe(
                cache,
                key,
                cam,
                client=run.client,
                key_frame=first,
                frames=(first, last + (st.substeps - 1) / st.substeps),
                integration=Integration(frame=st.frame),
                window=Window(HistoryWindow(max_age=st.window_max_age), first - st.preroll),
                lift=Lift(inset_voxels=st.inset_voxels),
            )
            save_result(result_path, res)
            stamp.write(d)
        run.say(
            f"advect    {len(res.strokes)} strokes, {res.points_carried()} over {len(res.times)} substeps "
            f"-> {result_path}{' [reused]' if rec.note else ''}"
        )
    run.res = res


def _metrics(run: _Run) -> None:
    """The result's coherence measures (each labelled result is measured and shown in the report; the
    label is the frame advected in)."""
    st = run.st
    with run.log.stage("metrics"):
        coherence = {st.frame: coherence_of(run.res, st, first=run.first, last=run.last, key=run.key)}
        main = next(iter(coherence))
        run.coherence = coherence
        run.summary["coherence"] = dict(coherence[main].summary(), result=main)
        run.summary["coherence_over_time"] = {k: _over_time(m) for k, m in coherence.items()}
        c = run.summary["coherence"]
        run.say(
            f"metrics   arc length {c['arc_ratio_min']:.2f}-{c['arc_ratio_max']:.2f} x the key, cusps in "
            f"{c['frames_with_cusps']} of {c['frames']} frames, worst contrail "
            f"{100 * c.get('trail_distance_mean_worst', float('nan')):.1f} % of the width from its tip's path "
            f"(both ways); issue 21's goals {'met' if c['goals_met'] else 'NOT met'}"
        )


def _render(run: _Run) -> None:
    """4. The frames (PNG, EXR, SVG) and the USD curves layer, strokes hidden behind the bird's meshes."""
    from . import distributed

    st = run.st
    frames_dir = run.out / "frames"
    with run.log.stage("render") as rec:
        stamp = _Stamp(frames_dir / ".stamp.json")
        d = _digest("render", stamp_of(run.result_path), st.width, st.height, list(st.formats), "occlude=stage")
        run.flist = run.res.frame_list()
        if stamp.matches(d, frames_dir / "strokes.usda"):
            rec.note = "reused"
        else:
            written = distributed.render_result(
                run.result_path,
                frames_dir,
                formats=st.formats,
                width=st.width,
                height=st.height,
                progress=run.progress,
                occlude_cache="",
                occlude_stage=run.scene,
                client=run.client,
                loaded=run.res,
            )
            stamp.write(d)
            rec.note = ", ".join(f"{len(v)} {k}" for k, v in written.items())
        run.say(f"render    {len(run.flist)} frames in {frames_dir}{' [reused]' if rec.note == 'reused' else ''}")


def _preview_stamp(run: _Run) -> tuple[_Stamp, str, tuple]:
    st, out = run.st, run.out
    d = _digest(
        "preview",
        stamp_of(run.result_path),
        st.width,
        st.height,
        st.preview_every,
        st.contact_every,
        st.shot,
        Path(__file__).read_bytes(),
        (Path(__file__).parent / "sky.py").read_bytes(),
        (Path(__file__).parent / "view.py").read_bytes(),
    )
    outputs = (out / "contact_sheet.png", out / "preview.gif", out / VIEW_PAGE)
    return _Stamp(out / ".preview.stamp.json"), d, outputs


def _preview_start(run: _Run) -> None:
    stamp, d, outputs = _preview_stamp(run)
    if not stamp.matches(d, *outputs):
        run.beside.submit("preview", _previews_task, run.out, run.result_path, run.st)


def _previews_task(out: Path, result_path: Path, st: DemoSettings):
    """:func:`_previews` of a saved result (in the second process)."""
    from ..io.result import load_result

    res = load_result(result_path)
    _previews(out, res, res.frame_list(), st, progress=False)


def _preview(run: _Run) -> None:
    """The contact sheet and the animated preview over the bird and the sky."""
    st, out = run.st, run.out
    got = None
    with run.log.stage("preview") as rec:
        stamp, d, outputs = _preview_stamp(run)
        sheet, preview, _page = outputs
        if stamp.matches(d, *outputs):  # the page too, as the second process judges it (_preview_start)
            rec.note = "reused"
        else:
            got = run.beside.take("preview")
            if got is None:
                _previews(out, run.res, run.flist or run.res.frame_list(), st, progress=run.progress)
            stamp.write(d)
        run.sheet_png = sheet.read_bytes()
        run.say(f"preview   {sheet}, {preview.name}{' [reused]' if rec.note else ''}")
    if got is not None:
        _beside(run, rec, got)


def _accuracy_stamp(run: _Run) -> tuple[_Stamp, str, tuple]:
    st, out = run.st, run.out
    d = _digest(
        "accuracy",
        (run.cache / "motion.json").read_bytes(),
        st.accuracy_substeps,
        st.accuracy_voxel_size,
        st.shot,
        Path(__file__).read_bytes(),
    )
    return _Stamp(out / ".accuracy.stamp.json"), d, (out / "accuracy.npz", out / "accuracy.json")


def _accuracy_start(run: _Run) -> None:
    stamp, d, outputs = _accuracy_stamp(run)
    if not stamp.matches(d, *outputs):
        run.beside.submit("accuracy", _accuracy_task, run.out, run.scene, run.cache, run.st, run.first, run.last)


def _accuracy_task(out: Path, scene: Path, cache: Path, st: DemoSettings, first: int, last: int):
    """:func:`_accuracy_stage` (in the second process): its files are written; returns its note."""
    from ..adapters.usd.stage import export_stage
    from .beside import Noted

    _acc, note = _accuracy_stage(
        out, scene, cache, st, first=first, last=last, progress=False, say=_Say(True, False), export_stage=export_stage
    )
    return Noted(note, None)


def _read_accuracy(out: Path) -> dict:
    acc = json.loads((out / "accuracy.json").read_text())
    with np.load(out / "accuracy.npz") as z:
        acc.update({k: z[k] for k in z.files})
    return acc


def _accuracy(run: _Run) -> None:
    """5. The thesis's Table 7.1 test on the tail's back edge."""
    from ..adapters.usd.stage import export_stage

    st, out, cache = run.st, run.out, run.cache
    got = None
    with run.log.stage("accuracy") as rec:
        stamp, d, outputs = _accuracy_stamp(run)
        if stamp.matches(d, *outputs):
            acc = _read_accuracy(out)
            rec.note = "reused"
        else:
            got = run.beside.take("accuracy")
            if got is not None:
                acc = _read_accuracy(out)
            else:
                acc, rec.note = _accuracy_stage(
                    out,
                    run.scene,
                    cache,
                    st,
                    first=run.first,
                    last=run.last,
                    progress=run.progress,
                    say=run.say,
                    export_stage=export_stage,
                )
            stamp.write(d)
        run.say(
            f"accuracy  H = {acc['voxel_size']:g}: max deviation {acc['max_error']:.4f} units over {acc['steps']} "
            f"substeps = {acc['percent']:.4f} % of the {acc['box']:.1f}-unit motion box (thesis: 0.71 %)"
        )
    if got is not None:
        _beside(run, rec, got)
    run.acc = acc
    run.summary["accuracy"] = {
        k: (float(v) if isinstance(v, (float, np.floating)) else v)
        for k, v in acc.items()
        if not isinstance(v, np.ndarray)
    }


def _compare_stamp(run: _Run) -> tuple[_Stamp, str, tuple]:
    st, out = run.st, run.out
    result = stamp_of(run.result_path) if run.result_path.exists() else None
    d = _digest("compare", result, run.key.read_bytes(), st.width, st.height, st.compare_every, st.shot)
    return _Stamp(out / ".compare.stamp.json"), d, (out / "compare_2d.png",)


def _compare_start(run: _Run) -> None:
    """The 2D path needs only the scene and the key: it starts once the export is done (unless the
    sheet of the result already there is still good: a re-run that re-advects then draws it here)."""
    stamp, d, outputs = _compare_stamp(run)
    if run.st.compare_2d and not stamp.matches(d, *outputs):
        run.beside.submit("compare-2d", field_2d, run.out, run.key, run.st, first=run.first, last=run.last)


def _compare_2d(run: _Run) -> None:
    """6. The 2D motion-vector path on the same key frame, beside the 3D one (when the settings ask)."""
    st, out, key = run.st, run.out, run.key
    if not st.compare_2d:
        return
    got = None
    with run.log.stage("compare-2d") as rec:
        stamp, d, (sheet,) = _compare_stamp(run)
        if stamp.matches(d, sheet):
            run.compare_png = sheet.read_bytes()
            rec.note = "reused"
        else:
            got = run.beside.take("compare-2d")
            if got is not None:
                res2 = got[1]
            else:
                res2 = field_2d(out, key, st, first=run.first, last=run.last, progress=run.progress)
            t0, c0 = time.perf_counter(), time.process_time()
            run.compare_png, inside2d = compare_sheet(out, run.res, res2, st, first=run.first, last=run.last)
            sheet_s, sheet_cpu = time.perf_counter() - t0, time.process_time() - c0
            stamp.write(d)
            rec.note = f"{inside2d:.0%} of 2D point-samples inside the image"
        run.say(f"compare   the 2D motion-vector path beside the 3D one: {out / 'compare_2d.png'}")
    if got is not None:  # the 2D path ran beside, the sheet was drawn here: both count
        got[0].seconds += sheet_s
        got[0].cpu_seconds += sheet_cpu
        _beside(run, rec, got)


def _frames_stamp(run: _Run) -> tuple[_Stamp, str, tuple]:
    from ..io.result import RESULT_VERSION

    st, out = run.st, run.out
    png = out / "world_vs_camera.png"
    result = stamp_of(run.result_path) if run.result_path.exists() else None
    d = _digest("frames", result, run.key.read_bytes(), st.width, st.height, st.shot, RESULT_VERSION)
    return _Stamp(out / ".frames.stamp.json"), d, (png,)


def _frames_wanted(run: _Run) -> bool:
    return run.st.compare_frames and run.st.frame == "camera"


def _frames_start(run: _Run) -> None:
    """The world-relative advection needs only the cache: it starts once the export is done (unless the
    picture of the result already there is still good; see :func:`_compare_start`)."""
    stamp, d, (png,) = _frames_stamp(run)
    if _frames_wanted(run) and not stamp.matches(d, png):
        run.beside.submit("compare-frames", _world_task, run.out, run.key, run.scene, run.st, run.first, run.last)


def _world_task(out: Path, key: Path, scene: Path, st: DemoSettings, first: int, last: int):
    """:func:`world_result` (in the second process), with the scene's camera."""
    from ..adapters.usd.camera import read_usd_camera
    from ..io.manifest import read_manifest
    from . import scenes

    cam = read_usd_camera(scene, scenes.CAMERA, times=read_manifest(out / "cache").times)
    return world_result(out, key, cam, st, first=first, last=last)


def _compare_frames(run: _Run) -> None:
    """7. One frame of the key frame advected in the world and in the camera's frame, side by side."""
    from ..adapters.usd.camera import read_usd_camera
    from . import scenes

    st, out, key = run.st, run.out, run.key
    if not _frames_wanted(run):
        return
    got = None
    with run.log.stage("compare-frames") as rec:
        stamp, d, (png,) = _frames_stamp(run)
        if stamp.matches(d, png):
            rec.note = "reused"
        else:
            got = run.beside.take("compare-frames")
            cam = None if got is not None else read_usd_camera(run.scene, scenes.CAMERA, times=run.manifest.times)
            t0, c0 = time.perf_counter(), time.process_time()
            world = None if got is None else got[1]
            compare_frames(out, run.res, key, cam, st, first=run.first, last=run.last, png=png, world=world)
            tile_s, tile_cpu = time.perf_counter() - t0, time.process_time() - c0
            stamp.write(d)
        run.frames_png = png.read_bytes()
        run.say(f"frames    world- and camera-relative results side by side: {png}")
    if got is not None:  # the world-relative advection ran beside, the picture was drawn here: both count
        got[0].seconds += tile_s
        got[0].cpu_seconds += tile_cpu
        _beside(run, rec, got)


def _report(run: _Run) -> None:
    """8. ``report.html`` and ``summary.json`` (the report's own time is not in it)."""
    out, summary = run.out, run.summary
    summary["stages"] = [asdict(s) for s in run.log.stages]
    report_path = _write_report(
        out,
        run.log,
        summary,
        run.acc,
        run.sheet_png,
        run.export,
        run.compare_png,
        coherence=run.coherence,
        frames_png=run.frames_png,
        page_path=out / VIEW_PAGE,
        page_height=int(round(run.res.image_size[1])) + 560,
    )
    summary["report"] = str(report_path)
    write_text(out / "summary.json", json.dumps(summary, indent=2, default=str))
    run.say(f"report    {report_path}  (total {run.log.total_seconds:.1f} s)")


@dataclass(frozen=True)
class Stage:
    """One of the demo's stages: ``run(run)`` in this process, in the order of :data:`STAGES`; when
    ``start`` is given, ``start(run)`` queues the stage's work in the second process
    (:mod:`vdbflow.app.beside`) as soon as the stage named ``after`` has run, and ``run`` then waits for it
    (or, with no second process, does the work itself)."""

    name: str
    run: Callable
    start: Callable | None = None
    after: str | None = None


#: the demo's stages, in order; each reads what the ones before it left on the run.  With a second
#: process, half of the export, then the Table 7.1 test, the 2D path and the world-relative advection
#: (after the export), then the previews (after the advection) run there, beside the chain here
STAGES = (
    Stage("scene", _scene),
    Stage("export", _export),
    Stage("advect", _advect),
    Stage("metrics", _metrics),
    Stage("render", _render),
    Stage("preview", _preview, _preview_start, "advect"),
    Stage("accuracy", _accuracy, _accuracy_start, "export"),
    Stage("compare-2d", _compare_2d, _compare_start, "export"),
    Stage("compare-frames", _compare_frames, _frames_start, "export"),
    Stage("report", _report),
)


def _accuracy_stage(
    out: Path,
    scene: Path,
    cache: Path,
    st: DemoSettings,
    *,
    first: int,
    last: int,
    progress: bool,
    say,
    export_stage,
) -> tuple[dict, str]:
    """Table 7.1 through the demo cache and, when asked, a finer cache of the test's frames:
    ``(the measures, a note for the stage's record)``; written to ``accuracy.npz`` and ``accuracy.json``."""
    acc_demo = accuracy_test(cache, substeps=st.accuracy_substeps, start_frame=first, shot=st.shot)
    acc_demo["voxel_size"] = st.voxel_size
    acc, note = acc_demo, ""
    if st.accuracy_voxel_size is not None and st.accuracy_voxel_size != st.voxel_size:
        acc_last = min(last, first + int(math.ceil(st.accuracy_substeps / st.substeps)))
        fine = export_stage(
            scene,
            out / "cache_accuracy",
            voxel_size=st.accuracy_voxel_size,
            substeps=st.substeps,
            frames=(first - st.preroll, acc_last),
            progress=progress,
            extension=st.extension,
        )
        acc = accuracy_test(fine.cache_dir, substeps=st.accuracy_substeps, start_frame=first, shot=st.shot)
        acc["voxel_size"] = st.accuracy_voxel_size
        note = f"fine cache {fine.written} written, {fine.kept} kept"
    acc["demo_cache"] = {k: acc_demo[k] for k in ("max_error", "percent", "voxel_size")}
    with replacing(out / "accuracy.npz", suffix=".npz") as tmp:
        np.savez(tmp, **{k: v for k, v in acc.items() if isinstance(v, np.ndarray)})
    say(f"accuracy  demo cache (H = {st.voxel_size:g}): {acc_demo['percent']:.4f} % of the motion box", detail=True)
    scalars = {
        k: (float(v) if isinstance(v, (float, np.floating)) else v)
        for k, v in acc.items()
        if not isinstance(v, np.ndarray)
    }
    write_text(out / "accuracy.json", json.dumps(scalars, default=float))
    return acc, note


def stamp_of(path: Path) -> str:
    """A cheap digest of a file: size and modification time."""
    s = Path(path).stat()
    return f"{s.st_size}:{s.st_mtime_ns}"


def _previews(out: Path, res, flist, st: DemoSettings, *, progress: bool):
    """Contact sheet and animated preview of the strokes over the bird (premultiplied composites), and
    the page to scrub (``vdbflow view``'s, :data:`VIEW_PAGE`) over the same pictures of the bird: each
    frame's backdrop, drawn once for both, is the page's plate (JPEG at the previews' size, scaled up
    by the page), its strokes the frames' display lists, hidden behind the bird as the frames are."""
    from ..draw.preview import write_animation
    from .render import result_occluders, write_contact_sheet
    from ..draw.render import display_list, rasterize
    from . import view

    occ = result_occluders(res, stage=out / "scene" / "bird.usdc")  # the bird's meshes, as the frames
    # drawn at the thumbnails' size (stroke widths scale with it), not drawn full size and reduced
    f = max(1, int(math.ceil(st.width / PREVIEW_WIDTH)))
    w, h = st.width // f, st.height // f
    sky = shot_sky(st.shot)
    thumbs, sheet, plates, lists = [], [], [], []
    it = list(enumerate(flist))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="preview", unit="frame")
    for i, (frame, t, strokes) in it:
        want_sheet = i % st.contact_every == 0
        cam = res.camera.at(t)
        back = backdrop(frame, cam, w, h, st.shot, sky=sky)
        plates.append(view.plate_url(back))
        lists.append(view.frame_json(res, strokes, t, occluder=occ(t)))  # the frame's field read once for both
        if i % st.preview_every and not want_sheet:
            continue
        items = display_list(strokes, cam, w, h, occluder=occ(t))
        top = rasterize(items, w, h)
        small = _over(top, back)
        if i % st.preview_every == 0:
            thumbs.append(small)
        if want_sheet:
            sheet.append(small)
    sheet_path = out / "contact_sheet.png"
    write_contact_sheet(sheet, sheet_path, columns=min(6, len(sheet)))
    preview = out / "preview.gif"
    write_animation(thumbs, preview, fps=res.fps / max(1, st.preview_every))
    if [f for f, _, _ in flist] == [f for f, _, _ in res.frame_list()]:  # (the page shows every frame)
        page = view.view_page(res, plates=plates, lists=lists, title="vdbflow demo: the result")
        view.write_page(page, (out / VIEW_PAGE).parent)
    return sheet_path.read_bytes(), preview


def accuracy_test(
    cache, *, substeps: int = 1250, start_frame: float = 1.0, vertex: int | None = None, shot: str = "glide"
) -> dict:
    """Table 7.1: seed a point at a tail vertex at ``start_frame``, advect it ``substeps`` substeps
    through the cache, and compare it with the vertex at every substep.

    Returns a dict with ``times`` (S+1,), ``error`` (S+1,), ``advected`` and
    ``vertex`` (S+1, 3), ``max_error``, ``box`` (longest side of the motion
    bounding box), ``percent`` (max_error / box in %) and ``steps``.
    """
    from ..field.options import Integration
    from ..field.sequence import MotionSequence, advect_sequence
    from ..io.manifest import read_manifest
    from . import scenes

    fps = read_manifest(cache).fps
    seq = MotionSequence.open(cache)
    k0 = int(np.searchsorted(seq.times, start_frame / fps - 1e-9))
    if k0 >= len(seq.times) - 1:
        raise VdbflowError(f"{cache}: the cache ends before frame {start_frame:g}")
    steps = min(int(substeps), len(seq.times) - 1 - k0)
    t0, t1 = float(seq.times[k0]), float(seq.times[k0 + steps])
    mesh = scenes.bird_mesh()
    vi = mesh.tail_vertex if vertex is None else int(vertex)
    p0 = scenes.bird_points(t0 * fps, shot)[vi][None]
    traj = advect_sequence(seq, p0, t0, t1, integration=Integration(order=4, method="active"), progress=False)
    truth = np.stack([scenes.bird_points(t * fps, shot)[vi] for t in traj.times])
    adv = np.asarray(traj.xyz_ws)[:, 0]
    err = np.linalg.norm(adv - truth, axis=1)
    allp = np.concatenate([scenes.bird_points(f, shot) for f in np.arange(t0 * fps, t1 * fps + 1e-9, 1.0)])
    box = float((allp.max(axis=0) - allp.min(axis=0)).max())
    return {
        "times": np.asarray(traj.times),
        "error": err,
        "advected": adv,
        "vertex": truth,
        "max_error": float(err.max()),
        "box": box,
        "percent": 100.0 * float(err.max()) / box,
        "steps": steps,
    }


def compare_2d(out: Path, res3d, key: Path, st: DemoSettings, *, first: int, last: int, progress: bool):
    """The thesis's 2D path (section 4.1) on the demo: motion-vector images of the bird, imported as a
    one-layer field, the same key frame advected through it, shown beside the 3D result
    (:func:`field_2d`, then :func:`compare_sheet`).

    Returns ``(side-by-side PNG bytes, fraction of 2D point-samples inside the image)``.
    """
    res2 = field_2d(out, key, st, first=first, last=last, progress=progress)
    return compare_sheet(out, res3d, res2, st, first=first, last=last)


def field_2d(out: Path, key: Path, st: DemoSettings, *, first: int, last: int, progress: bool = False):
    """The 2D path's field and result: the bird's motion-vector images (``out/mv2d``) at half the frame
    size, imported as a one-layer cache (``out/cache2d``), and the key frame advected through it
    (an :class:`~vdbflow.io.result.AdvectResult`)."""
    from . import scenes
    from ..adapters.motion_vectors import import_motion_vectors, write_motion_vectors
    from ..export.motion2d import render_motion_vectors
    from .advect import advect_keyframe

    w2, h2 = max(2, st.width // 2), max(2, st.height // 2)
    mvdir = out / "mv2d"
    mvdir.mkdir(exist_ok=True)
    tris = scenes.bird_mesh().triangles
    it = range(first, last + 1)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="motion vectors", unit="frame")
    for f in it:
        mv, z = render_motion_vectors(
            scenes.bird_points(f, st.shot),
            scenes.bird_points(f + 1, st.shot),
            tris,
            scenes.scene_camera(f, st.shot),
            scenes.scene_camera(f + 1, st.shot),
            w2,
            h2,
        )
        write_motion_vectors(mvdir / f"mv.{f:04d}.exr", mv, z)
    import_motion_vectors(str(mvdir / "mv.%04d.exr"), out / "cache2d", fps=scenes.FPS, frames=(first, last))
    return advect_keyframe(out / "cache2d", key, None, key_frame=first, frames=(first, last))


def compare_sheet(out: Path, res3d, res2, st: DemoSettings, *, first: int, last: int):
    """Every ``compare_every``-th frame of the 3D result ``res3d`` beside the 2D one ``res2``
    (:func:`field_2d`), each over the bird and the sky: ``out/compare_2d.png``.

    Returns ``(its PNG bytes, fraction of 2D point-samples inside the image)``.
    """
    from ..draw.preview import thumbnail
    from ..draw.render import display_list, rasterize
    from . import scenes
    from .render import result_occluders, write_contact_sheet

    w2, h2 = max(2, st.width // 2), max(2, st.height // 2)
    f3 = {int(round(fr)): (t, ss) for fr, t, ss in res3d.frame_list()}
    f2 = {int(round(fr)): (t, ss) for fr, t, ss in res2.frame_list()}
    occ = result_occluders(res3d, stage=out / "scene" / "bird.usdc")  # the bird's meshes, as the frames
    sky = shot_sky(st.shot)
    tiles = []
    for f in range(first, last + 1, max(1, st.compare_every)):
        if f not in f3 or f not in f2:
            continue
        t, ss = f3[f]
        cam = res3d.camera.at(t)
        top = rasterize(display_list(ss, cam, st.width, st.height, occluder=occ(t)), st.width, st.height)
        tiles.append(thumbnail(_over(top, backdrop(f, cam, st.width, st.height, st.shot, sky=sky)), max_width=w2))
        t2, ss2 = f2[f]
        top2 = rasterize(display_list(ss2, res2.camera.at(t2), w2, h2), w2, h2)
        cam2 = scenes.scene_camera(f, st.shot)
        tiles.append(thumbnail(_over(top2, backdrop(f, cam2, w2, h2, st.shot, sky=sky)), max_width=w2))
    sheet = out / "compare_2d.png"
    # tiles must share one size: thumbnails of the 3D frames may differ by a pixel from the 2D ones
    hh = min(t.shape[0] for t in tiles)
    ww = min(t.shape[1] for t in tiles)
    write_contact_sheet([t[:hh, :ww] for t in tiles], sheet, columns=2)
    return sheet.read_bytes(), float(np.asarray(res2.inside).mean())


def compare_frames(
    out: Path, res, key: Path, camera, st: DemoSettings, *, first: int, last: int, png: Path, world=None
) -> int:
    """The key frame advected in the **world** frame (control points, the demo's other settings) up to
    ``compare_after`` frames after the key (:func:`world_result`, unless ``world`` is it already), and
    that frame of it beside the same frame of the demo's camera-relative result ``res``, both over the
    bird and the sky; written to ``png``.  Returns the frame."""
    from ..draw.preview import thumbnail
    from ..draw.render import display_list, rasterize
    from .render import result_occluders, write_contact_sheet

    f = min(last, first + max(1, int(st.compare_after)))
    if world is None:
        world = world_result(out, key, camera, st, first=first, last=last)

    def behind(r):  # the bird's meshes hide the strokes, as in the frames
        return result_occluders(r, stage=out / "scene" / "bird.usdc")

    sky = shot_sky(st.shot)
    tiles = []
    for r in (world, res):
        i = int(np.argmin(np.abs(r.frames - f)))
        t = float(r.times[i])
        cam = r.camera.at(t)
        top = rasterize(
            display_list(r.strokes_at(i), cam, st.width, st.height, occluder=behind(r)(t)), st.width, st.height
        )
        tiles.append(thumbnail(_over(top, backdrop(f, cam, st.width, st.height, st.shot, sky=sky)), max_width=480))
    hh = min(t.shape[0] for t in tiles)
    ww = min(t.shape[1] for t in tiles)
    write_contact_sheet([t[:hh, :ww] for t in tiles], png, columns=2)
    return f


def world_result(out: Path, key: Path, camera, st: DemoSettings, *, first: int, last: int):
    """The key frame's control points advected world-relative through ``out/cache`` from the key
    ``first`` to ``compare_after`` frames later (the demo's window and lift): an AdvectResult."""
    from ..draw.lift import Lift
    from ..draw.refit import Refit
    from ..field.options import Integration, Window
    from ..field.window import HistoryWindow
    from .advect import advect_keyframe

    return advect_keyframe(
        out / "cache",
        key,
        camera,
        key_frame=first,
        frames=(first, min(last, first + max(1, int(st.compare_after)))),
        integration=Integration(frame="world"),
        window=Window(HistoryWindow(max_age=st.window_max_age), first - st.preroll),
        lift=Lift(inset_voxels=st.inset_voxels),
        refit=Refit(samples="control"),
        emit="none",  # every stroke carried as control points (this compares carrying, not trails)
    )


def coherence_of(res, st: DemoSettings, *, first: int, last: int, key=None):
    """:func:`vdbflow.app.metrics.result_metrics` of the demo's result, with the shot's true emitter paths
    (the tips' vertices, from the start of the pre-roll, so the trails at the key frame have their history)
    and the key-frame drawing ``key`` (an SVG/JSON path; default the shot's)."""
    from ..io.keyframes import read_keyframe
    from . import scenes
    from .metrics import result_metrics

    drawing = {s.name: s.evaluate(s.sample_params(32)) for s in read_keyframe(key or KEYFRAMES[st.shot]).strokes}
    drawing = {k: v for k, v in drawing.items() if k in {s.name for s in res.strokes}}

    # 4 samples a frame resolve the tips' paths (a flap lasts 8 frames or more) at a quarter of the cost of 10
    emitters = scenes.emitter_paths(first - st.preroll, last, st.shot, samples_per_frame=4)
    names = {s.name for s in res.strokes}
    return result_metrics(res, emitters={k: v for k, v in emitters.items() if k in names}, drawing=drawing)


def _over_time(m) -> dict:
    """Per stroke, the measures at every frame (lists for summary.json)."""

    def col(a, j, scale=1.0):
        return [None if not np.isfinite(v) else round(float(v) * scale, 5) for v in np.asarray(a)[:, j]]

    return {
        "frames": [float(f) for f in m.frames],
        "strokes": {
            n: {
                "arc_ratio": col(m.arc_ratio, j),
                "cusps": [int(v) for v in m.cusps[:, j]],
                "trail_distance": col(m.trail_distance, j),
                "curve_to_path": col(m.curve_to_path, j),
                "path_to_curve": col(m.path_to_curve, j),
                "anchor_drift": col(m.anchor_drift, j),
                "emitter_cusps": [int(v) for v in m.emitter_cusps[:, j]],
            }
            for j, n in enumerate(m.names)
        },
    }


def _coherence_section(summary: dict, coherence: dict, frames_png: bytes | None) -> tuple[str, str]:
    from . import report

    shot = summary["settings"]["shot"]
    text = (
        "<p>Measured per stroke and frame on the evaluated curves in screen space "
        "(<code>vdbflow.app.metrics</code>), against each contrail's emitter's <b>true</b> path (the wing "
        "or tail tip's vertex in the scene, never a carried point) over its last T seconds, projected with "
        "the current camera: the distance both ways (the larger of the mean distance from the curve to "
        "the path and from the path to the curve, so a short trail does not pass), the anchor's drift "
        "(its attached end from the tip), cusps (turns of more than 120&deg; within 1 % of the image "
        "width) against the tip's own recent path's, arc length against the key frame's and the key "
        "frame against the drawing; distances in % of the image width. An emitted trail's T follows its "
        "emitter (at each frame, how far back the trail keeps the drawn length on screen: the key's in the "
        "table, its range over the clip in brackets); a carried stroke's is the time its tip took to travel "
        "the key-frame stroke's length. The goals (issue 21) hold for every shot.</p>"
    )
    frag = text + report.coherence_fragment({k: m.summary() for k, m in coherence.items()})
    for label, m in coherence.items():
        frag += report.image_fragment(
            report.coherence_plot_png(m, title=f"{label}-relative advection, {shot} shot"),
            f"coherence ({label})",
        )
    if frames_png is not None:
        n = summary["settings"]["compare_after"]
        frag += (
            f"<p>One frame ({n} frames after the key, or the last) of the same key frame with every stroke "
            "<b>carried</b> (its control points advected) <b>world-relative</b> (left: a point that finds no "
            "velocity stays where it is in the world, so the camera leaves it behind and the stroke "
            "stretches back to it), and the demo's result (right: camera-relative, its emitted strokes "
            "drawn from their tips' paths).</p>"
            + report.image_fragment(frames_png, "world-relative (left) and camera-relative (right)")
        )
    return "Coherence of the strokes over time", frag


def _write_report(
    out: Path,
    log: StageLog,
    summary: dict,
    acc: dict,
    sheet_png: bytes,
    summ,
    compare_png: bytes | None = None,
    *,
    coherence: dict | None = None,
    frames_png: bytes | None = None,
    page_path: Path | None = None,
    page_height: int = 1100,
) -> Path:
    from . import report

    first = Path(out / "frames" / "strokes.0001.png")
    sections = [
        (
            "What this is",
            "<p>The vdbflow demo: a procedural bird's motion exported as sparse OpenVDB velocity "
            "grids (one per substep, one fixed transform), and the contrails of a key frame drawn "
            "at frame 1: each contrail emitted from the tip it is drawn behind (the tip carried through "
            "the history window with RK4, the trail its path), drawn by true depth.</p>",
        ),
        ("Contact sheet (strokes over the bird)", report.image_fragment(sheet_png, "contact sheet")),
        (
            "Vertex tracking accuracy (thesis Table 7.1)",
            report.accuracy_fragment(
                vertex_final=acc["vertex"][-1],
                point_final=acc["advected"][-1],
                max_error=acc["max_error"],
                box=acc["box"],
                steps=acc["steps"],
            )
            + (
                f"<p>Through a cache of voxel size {acc['voxel_size']:g} exported from the same scene for these "
                f"frames. Through the demo's own cache (voxel size {acc['demo_cache']['voxel_size']:g}, which the "
                f"strokes use) the maximum deviation is {acc['demo_cache']['max_error']:.4f} units = "
                f"{acc['demo_cache']['percent']:.4f} % of the box.</p>"
                if acc["demo_cache"]["voxel_size"] != acc["voxel_size"]
                else f"<p>Through the demo's own cache (voxel size {acc['voxel_size']:g}), which the strokes use.</p>"
            )
            + report.image_fragment(
                report.error_plot_png(acc["times"], acc["error"], box=acc["box"]), "error over time"
            ),
        ),
        ("Time and peak memory per stage", report.stages_fragment(log)),
    ]
    if compare_png is not None:
        sections.append(
            (
                "The 2D motion-vector path beside the 3D one",
                "<p>Left: vdbflow's 3D path. Right: the same key frame advected through the bird's "
                "screen-space motion vectors (thesis section 4.1), one motion per pixel, every "
                f"{summary['settings']['compare_every']} frames. The 2D path has no depth: the far "
                "wing's contrail follows whatever surface is in front of it, lines cannot be ordered "
                "and motion stops at the image's edge.</p>" + report.image_fragment(compare_png, "2D vs 3D"),
            )
        )
    if coherence:
        sections.insert(2, _coherence_section(summary, coherence, frames_png))
    if page_path is not None and Path(page_path).is_file():
        sections.insert(
            3 if coherence else 2,
            (
                "The result to scrub (vdbflow view)",
                "<p>The page <code>vdbflow view</code> writes (also in <code>view/index.html</code>): a frame "
                "slider, play/pause, onion skins, a toggle per stroke and the coherence plots, the strokes "
                "drawn as the frames are, over the bird.</p>"
                + report.page_fragment(
                    Path(page_path).read_text(encoding="utf-8"), title="vdbflow view", height=page_height
                ),
            ),
        )
    sections += [
        ("Bytes on disk", report.disk_fragment(summ.bytes_on_disk, summ.dense_bytes, summ.files)),
    ]
    if first.exists():
        sections.insert(
            2,
            (
                "Frame 1 (strokes only, as written for compositing)",
                report.image_fragment(first.read_bytes(), "frame 1", dark=True),
            ),
        )
    return report.write_report(out / "report.html", title="vdbflow demo report", sections=sections)

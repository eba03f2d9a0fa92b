"""Rendering a clip to files: PNG/EXR frames, SVG, a USD curves layer and a preview.

This module owns :func:`render_frames`, the clip writer, and :func:`stage_occluders`, what hides
strokes where the scene's stage is known (its meshes' z-buffer at each frame): it draws each frame with
:mod:`vdbflow.draw.render` (display list, raster), writes the images through
:mod:`vdbflow.adapters.oiio`, SVG through :mod:`vdbflow.draw.svg_out`, the curves layer
through :mod:`vdbflow.adapters.usd.curves` and the contact sheet + GIF/MP4 preview
(:mod:`vdbflow.draw.preview`, :func:`write_contact_sheet`).  Chunks of one clip (a farm's
``--frames``) rendered into one folder share the USD layer and the preview (a record
merged under a lock).
"""

from __future__ import annotations

import bisect
import hashlib
import json
import os
import pickle
import threading

import numpy as np

from ..adapters.oiio import read_image, write_image
from ..core.errors import RenderError
from ..core.files import replacing
from ..core.progress import Progress
from ..core.threads import one_blas_thread
from ..draw.preview import Mp4Writer, contact_sheet_image, thumbnail, write_animation
from ..draw.lift import DEPTH_TOLERANCE_VOXELS, DepthOccluder
from ..draw.render import FORMATS, display_list, drawn_box, evaluate_samples, rasterize, srgb_to_linear
from ..draw.svg_out import write_svg
from ..io.folderlock import folder_lock
from ..io.result import AdvectResult

__all__ = [
    "render_frames",
    "write_contact_sheet",
    "occluding_stage",
    "result_occluders",
    "stage_occluders",
    "occlusion_tolerance",
    "pool_draws",
]


def write_contact_sheet(frames, path, **options) -> np.ndarray:
    """Tile frames into one PNG (:func:`vdbflow.draw.preview.contact_sheet_image`); returns the sheet (uint8 RGB)."""
    sheet = contact_sheet_image(frames, **options)
    write_image(path, sheet.astype(np.float32) / 255.0)
    return sheet


def occlusion_tolerance(result, *, tolerance=None, cache=None, margin_voxels: float = DEPTH_TOLERANCE_VOXELS) -> float:
    """The depth tolerance of :func:`stage_occluders` (world units): ``tolerance`` if given, else
    ``margin_voxels`` voxel edges of the motion cache (``cache`` or the one ``result`` was advected
    through) -- the margin the voxel occluder leaves lines lifted onto the field."""
    from ..core.errors import UsageError
    from ..io.manifest import read_manifest

    if tolerance is not None:
        return float(tolerance)
    folder = cache or result.cache
    if not folder:
        raise UsageError(
            "occlusion by the stage's meshes needs a depth tolerance: this result records no motion "
            "cache to take its voxel size from; give --depth-tolerance (world units) or --cache"
        )
    return float(margin_voxels) * float(read_manifest(folder, check_files=False).voxel_size)


def stage_occluders(stage, camera, width: int, height: int, *, tolerance: float):
    """``time -> DepthOccluder``: the z-buffer of every mesh of a USD stage at ``time`` (seconds), seen by
    ``camera.at(time)`` at ``width x height`` -- the projection the strokes are drawn with -- for
    :func:`render_frames`' ``occluders``.

    The stage's time code is ``time * fps`` (its ``timeCodesPerSecond``); a time outside its animation
    takes the first or last pose (held, as the stage's samples are).  One pose is rasterized per call
    (:func:`vdbflow.export.motion2d.depth_buffer`) and the last one kept.

    Parameters
    ----------
    stage : path or Usd.Stage
    camera : Camera or CameraTrack
    width, height : int
    tolerance : float
        World units; see :class:`~vdbflow.draw.lift.DepthOccluder`.
    """
    from ..export.motion2d import depth_buffer
    from .plate import stage_meshes, stage_pose

    motion = stage_meshes(stage)
    lo, hi = motion.time_range
    DepthOccluder(np.zeros((1, 1)), tolerance)  # the tolerance checked before any frame
    memo: dict = {}

    def at(time):
        t = float(time)
        occ = memo.get(t)
        if occ is None:
            tc = min(max(t * motion.fps, lo), hi)
            cam = camera.at(t)
            occ = DepthOccluder(depth_buffer(stage_pose(motion, tc), motion.triangles, cam, width, height), tolerance)
            memo.clear()
            memo[t] = occ
        return occ

    return at


def occluding_stage(result, stage=None, cache=None, *, say=print):
    """The stage whose meshes ``--occlude`` hides ``result``'s strokes behind: ``stage`` if given; else,
    unless a ``cache`` is named (its voxels), the one the result was advected with
    (:attr:`~vdbflow.io.result.AdvectResult.stage`) while that file is there; None (the field's voxels)
    otherwise, saying so when the recorded stage is gone."""
    if stage or cache or not getattr(result, "stage", ""):
        return stage or None
    if os.path.isfile(result.stage):
        return result.stage
    say(
        f"note: the stage this result was advected with ({result.stage}) is not there: hiding behind the field's voxels"
    )
    return None


def result_occluders(
    result,
    *,
    stage=None,
    cache=None,
    tolerance: float | None = None,
    margin_voxels: float = DEPTH_TOLERANCE_VOXELS,
    width: int | None = None,
    height: int | None = None,
):
    """What hides an :class:`~vdbflow.io.result.AdvectResult`'s strokes, ``time -> occluder``: the
    ``stage``'s meshes where it is given (:func:`stage_occluders` at ``width x height``, default the
    result's canvas; ``tolerance`` by :func:`occlusion_tolerance`), else the motion field's voxels
    (:meth:`AdvectResult.occluders` of ``cache``, default the one advected through)."""
    if stage is None:
        return result.occluders(cache or None)
    w = int(round(result.image_size[0])) if width is None else int(width)
    h = int(round(result.image_size[1])) if height is None else int(height)
    tol = occlusion_tolerance(result, tolerance=tolerance, cache=cache, margin_voxels=margin_voxels)
    return stage_occluders(stage, result.camera, w, h, tolerance=tol)


def _load_plate(plate, width, height):
    if plate is None or isinstance(plate, np.ndarray):
        return plate
    px, names = read_image(plate)
    if px.shape[:2] != (height, width):
        raise RenderError(f"{plate}: the plate is {px.shape[1]} x {px.shape[0]}, the frames {width} x {height}")
    if px.shape[2] == 4:
        return px
    if px.shape[2] >= 3:
        return px[..., :3]
    return np.repeat(px[..., :1], 3, axis=2)


def _clip_key(clip, settings: dict) -> str:
    """A digest of a clip (frames, times, every stroke's points and style) and of the render settings."""
    h = hashlib.sha256(json.dumps(settings, sort_keys=True).encode())
    for frame, time, strokes in clip:
        h.update(np.float64([frame, time]).tobytes())
        for st in strokes:
            h.update(np.ascontiguousarray(st.points, np.float64).tobytes())
            h.update(repr((st.name, st.style)).encode())
    return h.hexdigest()[:32]


def _merge_chunk(out: str, prefix: str, clip, mine: set, settings: dict) -> set:
    """Record this chunk's frames in ``out/.{prefix}.frames.json`` and return every frame of the same
    clip and settings rendered into ``out`` so far (this chunk's included).  Call it holding the lock."""
    key = _clip_key(clip, settings)
    known = {float(f) for f, _, _ in clip}
    record = os.path.join(out, f".{prefix}.frames.json")
    try:
        with open(record, encoding="utf-8") as f:
            doc = json.load(f)
        done = {float(x) for x in doc["frames"]} if doc.get("clip") == key else set()
    except (OSError, ValueError, KeyError, TypeError):
        done = set()
    done = (done & known) | mine
    with replacing(record) as tmp, open(tmp, "w", encoding="utf-8") as f:
        json.dump({"schema": "vdbflow.render-frames", "version": 1, "clip": key, "frames": sorted(done)}, f)
    return done


@one_blas_thread()
def render_frames(
    frames,
    camera=None,
    out_dir=None,
    *,
    formats=("png",),
    width: int | None = None,
    height: int | None = None,
    fps: float | None = None,
    plate=None,
    per_span: int = 16,
    tolerance: float | None = None,
    segment_samples: int = 8,
    prefix: str = "strokes",
    progress: bool | str | None = False,
    occluders=None,
    margin_voxels: float = 2.0,
    preview: str = "gif",
    usd_frames=None,
    usd_velocities: bool = False,
    meters_per_unit: float = 1.0,
    up_axis: str = "Y",
    usd_curves: str = "basis",
    clip=None,
    png_level: int | None = None,
    png_writer: str = "oiio",
    pool=None,
) -> dict:
    """Render a clip.

    Parameters
    ----------
    frames : sequence of (frame, time, strokes), or AdvectResult
        ``frame`` numbers name the files (``{prefix}.{frame:04d}.png``; a
        fractional frame is written ``0012.50``), ``time`` in seconds picks the
        camera and the USD time code (``time * fps``), ``strokes`` a list of
        :class:`Stroke`.  An :class:`~vdbflow.io.result.AdvectResult` gives its
        whole frames, its camera, canvas size and fps as defaults.
    camera : Camera or CameraTrack
        (Optional for an AdvectResult.)
    out_dir : path
        Created if missing.
    formats : sequence of str
        Any of ``png``, ``exr``, ``svg``, ``usd``, ``preview``.
    width, height : int
        Default 1920 x 1080 (an AdvectResult: its canvas).
    fps : float
        Frames per second of the clip (USD time codes and the preview); default 24.
    plate : path, ndarray or None
        Background plate for PNG/EXR.
    occluders : callable or None
        ``occluders(time) -> SparseGrid, DepthOccluder or None``: what hides the parts of strokes
        behind the character at that time: the stage's meshes (:func:`stage_occluders`), or the motion
        field's active voxels (:meth:`AdvectResult.occluders`, :func:`vdbflow.draw.lift.occluded`).
    margin_voxels : float
        Self-occlusion margin for lines drawn on the field (the voxel occluder's).
    preview : {"gif", "mp4"}
        The animated preview's format.
    usd_frames : sequence of (frame, time, strokes), optional
        The samples of the USD curves layer when they differ from ``frames`` (e.g. every substep of a
        result while the images are whole frames); default ``frames``.  With ``clip``, every sample of the
        clip: those belonging to the frames drawn (a sample belongs to the last frame at or before it) are written.
    usd_velocities : bool
        The curves layer also carries ``velocities`` (see :func:`vdbflow.adapters.usd.curves.write_usd_curves`).
    meters_per_unit, up_axis : float, str
        The curves layer's stage metrics.
    usd_curves : {"basis", "nurbs"}
        The curves layer's prims: ``BasisCurves``, cubic Bézier within 0.5 px of vdbflow's curves, which
        Blender and usdview draw as vdbflow does (the default; :mod:`vdbflow.adapters.usd.basis`), or
        ``NurbsCurves`` (vdbflow's curves exactly, for applications that evaluate them in full).
    clip : sequence of (frame, time, strokes), or None
        The whole clip ``frames`` is a chunk of (a farm task's ``--frames``).
        The USD layer and the preview then cover every frame of the clip that
        any chunk has rendered into ``out_dir`` with the same settings (recorded
        in ``.{prefix}.frames.json``, merged under a lock, so chunks may run in
        any order or at once): the same files one run over those frames writes.
    png_level : int or None
        zlib's level for the PNG frames, 0-9 (None: libpng's default); the pixels are the same at
        every level (:func:`vdbflow.adapters.oiio.write_image`).
    png_writer : {"oiio", "fast"}
        Who writes the PNG frames: OpenImageIO (libpng, at ``png_level``), or ``"fast"``:
        :func:`vdbflow.io.png.write_png_frame`, the same pixels, unfiltered rows through ISA-L's
        deflate (``vdbflow advect --watch``'s frames: about 4x faster; ``png_level`` must be None).
    pool : FramePool or None
        Processes that draw and write runs of frames (:class:`vdbflow.app.framepool.FramePool`,
        kept across ``--watch``'s runs) while this one draws the rest: the same files.  Used for
        PNG, EXR and SVG frames without occluders, a plate or a preview; otherwise ignored.
    progress : bool, str or None
        See :mod:`vdbflow.core.progress` (``"deadline"``, ``"tractor"``, ``"openjd"`` print farm lines).

    Returns
    -------
    dict
        format -> list of written paths.
    """
    if isinstance(frames, AdvectResult):
        res = frames
        camera = res.camera if camera is None else camera
        width = int(round(res.image_size[0])) if width is None else width
        height = int(round(res.image_size[1])) if height is None else height
        fps = res.fps if fps is None else fps
        frames = res.frame_list()
    width = 1920 if width is None else int(width)
    height = 1080 if height is None else int(height)
    fps = 24.0 if fps is None else float(fps)
    if camera is None or out_dir is None:
        raise RenderError("render_frames needs a camera and an output folder")
    fm = [f.strip().lower() for f in formats]
    bad = sorted(set(fm) - set(FORMATS))
    if bad:
        raise RenderError(f"unknown output formats {bad}; known: {', '.join(FORMATS)}")
    frames = list(frames)
    if not frames:
        raise RenderError("nothing to render: no frames")
    if "usd" in fm and usd_velocities and usd_curves == "basis":  # refused before any frame is drawn
        raise RenderError("velocities are written on NurbsCurves only (--usd-curves nurbs)")
    if preview not in ("gif", "mp4"):
        raise RenderError(f"the preview must be 'gif' or 'mp4', got {preview!r}")
    if png_writer not in ("oiio", "fast") or (png_writer == "fast" and png_level is not None):
        raise RenderError(f"png_writer must be 'oiio' or 'fast' (without png_level), got {png_writer!r}")
    out = os.fspath(out_dir)
    if os.path.exists(out) and not os.path.isdir(out):
        raise RenderError(f"{out}: exists and is not a folder (--out names the folder the frames go to)")
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise RenderError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from None
    pl = _load_plate(plate, width, height)
    written: dict = {f: [] for f in fm}
    thumbs = []
    bar = Progress(len(frames), progress=progress, desc="render", unit="frame")
    movie = None
    if "preview" in fm and preview == "mp4" and clip is None:
        # streamed from the full frames (a chunked render builds it from the chunks' thumbnails)
        movie = Mp4Writer(os.path.join(out, f"{prefix}_preview.mp4"), fps=fps)

    # display_list's options
    drawing = dict(per_span=per_span, tolerance=tolerance, segment_samples=segment_samples, margin_voxels=margin_voxels)

    def draw(frame, time, strokes):
        occ = occluders(time) if occluders is not None else None
        return display_list(strokes, camera.at(time), width, height, occluder=occ, **drawing)

    one = dict(
        fm=fm,
        out=out,
        prefix=prefix,
        width=width,
        height=height,
        fps=fps,
        plate=pl,
        png_writer=png_writer,
        png_level=png_level,
        drawing=drawing,
    )
    pooled = bool(pool) and pool_draws(fm) and occluders is None and pl is None and len(frames) > 1
    try:
        if pooled:
            # runs of frames drawn by the pool's processes and by this one, who is free takes the next
            # (a worker holds two shares at once: its second is sent without waiting for its answer
            # when the whole job pickles to at most pool.job_bytes, so a share is kept under it)
            f0, t0, s0 = frames[0]
            size = len(pickle.dumps((f0, t0, s0, camera.at(t0)), pickle.HIGHEST_PROTOCOL))
            room = pool.job_bytes - len(pickle.dumps((_render_share, [], one), pickle.HIGHEST_PROTOCOL))
            k = max(1, min(POOL_CHUNK, room // size, len(frames) // (2 * (pool.workers + 1))))
            chunks = [frames[i : i + k] for i in range(0, len(frames), k)]
            shares = [[(f, t, s, camera.at(t)) for f, t, s in c] for c in chunks]
            got = pool.map(_render_share, shares, one, done=lambda i: bar.update(len(shares[i])))
            for files in (f for part in got for f in part):
                for kind, p in files.items():
                    written[kind].append(p)
        for (frame, time, strokes), ev in () if pooled else _evaluated(frames, drawing):
            occ = occluders(time) if occluders is not None else None
            files, rgba = _frame_files(frame, time, strokes, camera.at(time), occ, evaluated=ev, **one)
            for k, p in files.items():
                written[k].append(p)
            if rgba is not None and "preview" in fm:
                thumbs.append(thumbnail(rgba, max_width=320))
                if movie is not None:
                    movie.add(rgba)
            bar.update(1)
    except BaseException:
        if movie is not None:
            movie.abort()  # no encoder or half-written file left behind
        raise
    finally:
        if png_writer != "fast":  # the kept canvas only for the fast writer's (--watch's) renders
            _CANVASES.canvas = None
    bar.close()
    clip_files = dict(
        prefix=prefix,
        fps=fps,
        camera=camera,
        width=width,
        preview=preview,
        usd_velocities=usd_velocities,
        meters_per_unit=meters_per_unit,
        up_axis=up_axis,
        usd_curves=usd_curves,
    )
    if clip is None or not ("usd" in fm or "preview" in fm):
        _write_clip_files(out, frames, thumbs, fm, written, usd_frames=usd_frames, movie=movie, **clip_files)
        return written
    settings = dict(
        width=width,
        height=height,
        fps=fps,
        **drawing,
        occluded=occluders is not None,
        plate=None if plate is None else str(plate),
    )
    mine = {float(f) for f, _, _ in frames}
    # the record, the USD layer and the preview change together, one chunk at a time
    with folder_lock(out, f".{prefix}.lock", error=RenderError):
        union = _merge_chunk(out, prefix, clip, mine, settings)
        if union != mine:
            extra = [c for c in clip if float(c[0]) in union and float(c[0]) not in mine]
            if "preview" in fm:
                have = dict(zip((float(f) for f, _, _ in frames), thumbs))
                for c in extra:
                    have[float(c[0])] = thumbnail(rasterize(draw(*c), width, height, plate=pl), max_width=320)
                thumbs = [have[float(c[0])] for c in clip if float(c[0]) in union]
            frames = [c for c in clip if float(c[0]) in union]
        _write_clip_files(out, frames, thumbs, fm, written, usd_frames=_owned(usd_frames, clip, union), **clip_files)
    return written


def _frame_files(
    frame,
    time,
    strokes,
    cam,
    occ,
    *,
    fm,
    out,
    prefix,
    width,
    height,
    fps,
    plate,
    png_writer,
    png_level,
    drawing: dict,
    evaluated=None,
) -> tuple[dict, np.ndarray | None]:
    """One frame of :func:`render_frames`: its PNG, EXR and SVG files among ``fm`` (``{format: path}``)
    and its raster (None when no format needs one), drawn with camera ``cam``, occluder ``occ`` and
    :func:`display_list`'s options ``drawing``."""
    tag = f"{int(frame):04d}" if float(frame).is_integer() else f"{float(frame):07.2f}"
    need_raster = any(f in fm for f in ("png", "exr", "preview"))
    files: dict = {}
    io = dict(fm=fm, out=out, prefix=prefix, fps=fps, png_writer=png_writer, png_level=png_level)
    if not need_raster and "svg" not in fm:  # only the files of the whole clip (usd)
        return files, None
    items = display_list(strokes, cam, width, height, occluder=occ, evaluated=evaluated, **drawing)
    rgba = None
    if need_raster:
        # the files' conversions visit only the box around the strokes (none outside it without a
        # plate): the files are those of the whole frame
        bx, by, bw, bh = box = (0, 0, width, height) if plate is not None else drawn_box(items, width, height)
        # without a plate or a preview, the thread's canvas drawn inside the box and cleared there after
        canvas = None if plate is not None or "preview" in fm else _canvas(width, height)
        cleared = False
        try:  # opened before rasterize: a frame that fails half drawn leaves no pixel to the next
            rgba = rasterize(items, width, height, plate=plate, into=canvas, box=None if canvas is None else box)
            if "png" in fm or "exr" in fm:
                # the fast PNG writer clears the canvas as it reads it when nothing else reads it after
                clear = canvas is not None and png_writer == "fast" and "exr" not in fm
                _write_frame(files, rgba[by : by + bh, bx : bx + bw], (bx, by, width, height), frame, tag, clear, **io)
                cleared = clear
        finally:
            if canvas is not None:
                if not cleared:
                    canvas[by : by + bh, bx : bx + bw] = 0.0
                rgba = None
    if "svg" in fm:
        p = files["svg"] = os.path.join(out, f"{prefix}.{tag}.svg")
        write_svg(p, items, width, height)
    return files, rgba


def _write_frame(files: dict, part, window, frame, tag, clear, *, fm, out, prefix, fps, png_writer, png_level) -> None:
    """A frame's PNG and EXR files among ``fm`` from its drawn ``part`` at ``window`` (``clear``: the
    fast PNG writer sets ``part`` to zero as it reads it)."""
    if "png" in fm:
        p = files["png"] = os.path.join(out, f"{prefix}.{tag}.png")
        if png_writer == "fast":
            from ..io.png import write_png_frame  # numba's, only when asked for

            write_png_frame(p, part, window, clear=clear)
        else:
            write_image(p, part, colorspace="sRGB", window=window, png_level=png_level)
    if "exr" in fm:
        p = files["exr"] = os.path.join(out, f"{prefix}.{tag}.exr")
        write_image(
            p,
            srgb_to_linear(part, np.float16),
            crop=True,
            colorspace="lin_rec709",
            timecode=(frame, fps),
            window=window,
        )


def pool_draws(formats) -> bool:
    """Whether a :class:`~vdbflow.app.framepool.FramePool`'s workers can draw frames in these formats:
    some frame file (``png``, ``exr``, ``svg``) and no ``preview`` (whose frames are drawn here, for
    its thumbnails and movie)."""
    fm = {f.strip().lower() for f in formats}
    return bool(fm & {"png", "exr", "svg"}) and "preview" not in fm


#: the frames a pool's process is given at a time (at most; fewer when a clip is short, or when a
#: share of them would pickle to more than the pool's ``job_bytes``)
POOL_CHUNK = 6

_CANVASES = threading.local()


def _canvas(width: int, height: int) -> np.ndarray:
    """This thread's canvas of zeros for frames of ``width x height`` (kept: a new frame's 8 MB of
    zeros, paged in as skia draws, cost more than clearing the box drawn).  ``render_frames`` lets it
    go at its end unless its PNG writer is the fast one (``--watch``'s re-runs and the pool's
    workers keep it, 16 bytes a pixel: 8 MB at 960 x 540, 133 MB at 4K)."""
    c = getattr(_CANVASES, "canvas", None)
    if c is None or c.shape != (height, width, 4):
        c = _CANVASES.canvas = np.zeros((height, width, 4), np.float32)
    return c


def _render_share(share, **one) -> list[dict]:
    """A pool process's frames (``[(frame, time, strokes, camera), ...]``): each one's files."""
    runs = _evaluated([(f, t, s) for f, t, s, _ in share], one["drawing"])
    return [_frame_files(*c, x[3], None, evaluated=ev, **one)[0] for (c, ev), x in zip(runs, share)]


def _evaluated(frames, drawing: dict, chunk: int = 16):
    """``((frame, time, strokes), samples)`` for each frame, the samples of runs of ``chunk`` frames
    evaluated together (:func:`vdbflow.draw.render.evaluate_samples`; None with a tolerance)."""
    for i in range(0, len(frames), chunk):
        part = frames[i : i + chunk]
        if drawing.get("tolerance") is None:
            yield from zip(part, evaluate_samples([s for _, _, s in part], per_span=drawing["per_span"]))
        else:
            yield from ((c, None) for c in part)


def _owned(samples, clip, frames: set):
    """The ``samples`` (frame, time, strokes) belonging to ``frames`` of ``clip``: a sample belongs to the
    last clip frame at or before it (the first frame for one before the clip)."""
    if samples is None:
        return None
    cf = sorted(float(c[0]) for c in clip)
    out = []
    for c in samples:
        i = max(bisect.bisect_right(cf, float(c[0]) + 1e-9) - 1, 0)
        if cf[i] in frames:
            out.append(c)
    return out


def _write_clip_files(
    out,
    frames,
    thumbs,
    fm,
    written,
    *,
    prefix,
    fps,
    camera,
    width,
    preview,
    usd_frames,
    usd_velocities,
    meters_per_unit,
    up_axis,
    usd_curves="basis",
    movie=None,
) -> None:
    """The files made from the whole clip: the USD curves layer, the contact sheet and the animation."""
    if "usd" in fm:
        from ..adapters.usd.curves import write_usd_curves  # pxr, only when a USD layer is asked for

        p = os.path.join(out, f"{prefix}.usda")
        write_usd_curves(
            p,
            [(t, s) for _, t, s in (frames if usd_frames is None else usd_frames)],
            fps=fps,
            camera=camera,
            image_width=width,
            velocities=usd_velocities,
            meters_per_unit=meters_per_unit,
            up_axis=up_axis,
            kind=usd_curves,
        )
        written["usd"].append(p)
    if "preview" in fm:
        p = os.path.join(out, f"{prefix}_contact.png")
        write_contact_sheet(thumbs, p, labels=[str(f) for f, _, _ in frames])
        written["preview"].append(p)
        p = os.path.join(out, f"{prefix}_preview.{preview}")
        if movie is not None:
            movie.finish()  # streamed while rendering
        else:
            write_animation(thumbs, p, fps=fps)
        written["preview"].append(p)

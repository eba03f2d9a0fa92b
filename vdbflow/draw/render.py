"""Drawing strokes: sampling in screen space, far-to-near ordering, anti-aliased raster, frame output.

This module owns

* :func:`sample_stroke` -- a stroke's curve sampled either with a fixed number
  of samples per knot span or adaptively until the projected curve is within
  a tolerance (pixels) of its polyline;
* :func:`display_list` -- the frame as a list of :class:`DrawItem` sorted
  **far to near by true depth** (distance along the camera axis): each
  outline is cut into short pieces of ``segment_samples`` samples, each piece
  sorted by its own mean depth, so a stroke passing in front of and behind
  another is drawn partly under and partly over it; consecutive pieces of
  one stroke in that order are merged back into one path (one blend, so a
  semi-transparent stroke does not darken where its pieces meet);
  a closed stroke's fill is one item at its mean depth, drawn before its
  outline.  Samples behind a pinhole camera's near plane are dropped, and so,
  given an *occluder* (the motion field at that time), are samples hidden
  behind its active voxels: a line that passes behind the character
  disappears there and reappears where its advected control points take it;
* :func:`rasterize` -- the display list as a premultiplied RGBA float image
  ``(H, W, 4)`` through Skia (``skia-python``: analytic anti-aliasing, round
  caps and joins, non-zero fill), optionally over a background plate;
* :func:`render_frames` -- a whole clip to PNG/EXR (:mod:`vdbflow.render_oiio`),
  SVG (:mod:`vdbflow.svg_out`), a USD curves layer (:mod:`vdbflow.usd_curves`)
  and a contact sheet + GIF/MP4 preview (:mod:`vdbflow.preview`);
* :func:`strokes_over_time` -- key-frame strokes with their control points
  replaced by advected positions, one list per time.

Colours are sRGB-encoded and blended as such (as a 2D paint program does);
EXR frames are converted to linear sRGB primaries (see :func:`srgb_to_linear`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..core.deps import require
from ..core.errors import RenderError
from ..core.files import replacing
from ..core.limits import check_allocation
from ..core.strokes import Stroke, StrokeStyle

__all__ = [
    "DrawItem",
    "sample_stroke",
    "display_list",
    "rasterize",
    "render_frame",
    "render_frames",
    "strokes_over_time",
    "srgb_to_linear",
    "FORMATS",
]

FORMATS = ("png", "exr", "svg", "usd", "preview")
MAX_PIXELS = 1 << 28


@dataclass(frozen=True, eq=False)
class DrawItem:
    """One draw call: a fill or an outline made of one or more polylines (pixels).

    Attributes
    ----------
    kind : {"fill", "stroke"}
    polylines : tuple of ndarray of shape (M, 2)
    depth : float
        Sort key: mean true depth (far items are drawn first).
    style : StrokeStyle
    name : str
        The stroke's name.
    width_px : float
        Outline width in output pixels.
    """

    kind: str
    polylines: tuple
    depth: float
    style: StrokeStyle
    name: str
    width_px: float


def sample_stroke(
    stroke: Stroke,
    camera,
    width: float,
    height: float,
    *,
    per_span: int = 16,
    tolerance: float | None = None,
    max_samples: int = 100_000,
):
    """Sample a stroke and project it.

    Parameters
    ----------
    stroke : Stroke
    camera : Camera
    width, height : float
        Output image size in pixels.
    per_span : int
        Samples per knot span (the starting density when adaptive).
    tolerance : float or None
        If given, bisect intervals until the projected midpoint of every
        interval is within ``tolerance`` pixels of its chord.
    max_samples : int
        Upper bound on the samples of one stroke.

    Returns
    -------
    u : ndarray of shape (M,)
    px : ndarray of shape (M, 2)
        Pixel positions (NaN where the point is not in front of the camera).
    depth : ndarray of shape (M,)
    """
    u = stroke.sample_params(per_span if tolerance is None else max(2, min(per_span, 4)))
    xyz = stroke.evaluate(u)
    px, z = camera.world_to_pixel(xyz, width, height)
    if tolerance is not None:
        tol = float(tolerance)
        if not tol > 0:
            raise RenderError(f"the sampling tolerance must be positive, got {tolerance!r}")
        for _ in range(24):
            um = 0.5 * (u[:-1] + u[1:])
            pm, zm = camera.world_to_pixel(stroke.evaluate(um), width, height)
            chord = 0.5 * (px[:-1] + px[1:])
            err = np.linalg.norm(pm - chord, axis=1)
            split = ~(err <= tol)  # NaN (behind the camera) splits too, up to the limit
            split &= (u[1:] - u[:-1]) > 1e-9 * (u[-1] - u[0])
            if not split.any() or len(u) + split.sum() > max_samples:
                break
            order = np.argsort(np.concatenate([u, um[split]]), kind="stable")
            u = np.concatenate([u, um[split]])[order]
            px = np.concatenate([px, pm[split]])[order]
            z = np.concatenate([z, zm[split]])[order]
    near = camera.clipping_range[0] if camera.projection == "perspective" else -np.inf
    bad = ~(z > near) | ~np.all(np.isfinite(px), axis=1)
    px = px.copy()
    px[bad] = np.nan
    return u, px, z


def _runs(valid: np.ndarray):
    """(start, stop) index pairs of runs of True."""
    v = np.concatenate([[False], valid, [False]]).astype(np.int8)
    d = np.diff(v)
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def stroke_width_px(style: StrokeStyle, width: float, depth: float | None = None) -> float:
    scale = 1.0 if style.canvas_width is None else width / style.canvas_width
    if style.width_depth is not None and depth is not None and depth > 0:
        scale *= style.width_depth / depth
    return style.width * scale


def display_list(
    strokes,
    camera,
    width: float,
    height: float,
    *,
    per_span: int = 16,
    tolerance: float | None = None,
    segment_samples: int = 8,
    occluder=None,
    margin_voxels: float = 2.0,
) -> list[DrawItem]:
    """The frame's draw calls, far to near (see the module docstring).

    Parameters
    ----------
    strokes : sequence of Stroke
    camera : Camera
    width, height : float
        Output size in pixels.
    per_span, tolerance
        As for :func:`sample_stroke`.
    segment_samples : int
        Sample intervals per depth-sorted piece of an outline.
    occluder, margin_voxels
        Hide samples behind a motion field's active voxels (see :func:`sample_stroke`).

    Returns
    -------
    list of DrawItem
    """
    n_seg = int(segment_samples)
    if n_seg < 1:
        raise RenderError(f"segment_samples must be >= 1, got {segment_samples!r}")
    pieces = []  # (depth, tie, stroke index, kind, polyline, seq)
    for si, s in enumerate(strokes):
        u, px, z = sample_stroke(s, camera, width, height, per_span=per_span, tolerance=tolerance)
        valid = np.all(np.isfinite(px), axis=1)
        st = s.style
        hidden = np.zeros(len(u), bool)
        if occluder is not None:
            from .lift import occluded

            hidden = occluded(occluder, camera, s.evaluate(u), margin_voxels=margin_voxels)
        # a fill cannot be cut by the silhouette: it is drawn whole unless all of it is hidden
        if s.closed and st.fill is not None and st.fill_opacity > 0 and valid.sum() >= 3 and not hidden[valid].all():
            pieces.append((float(np.mean(z[valid])), 0, si, "fill", px[valid], 0))
        valid &= ~hidden
        if st.opacity <= 0 or st.width <= 0:
            continue
        seq = 0
        for a, b in _runs(valid):
            if b - a < 2:
                continue
            starts = np.arange(a, b - 1, n_seg)
            for j in starts:
                k = min(j + n_seg + 1, b)
                pieces.append((float(np.mean(z[j:k])), 1, si, "stroke", px[j:k], seq))
                seq += 1
            seq += 1  # a gap (behind the camera) breaks contiguity
    # far first; at equal depth fills first, then strokes in drawing order
    pieces.sort(key=lambda p: (-p[0], p[1], p[2], p[5]))
    items: list[DrawItem] = []
    run: list = []

    def flush():
        if not run:
            return
        d0, _, si, kind, _, _ = run[0]
        s = strokes[si]
        polys, last_seq = [], None
        for p in sorted(run, key=lambda q: q[5]):
            if polys and kind == "stroke" and p[5] == last_seq + 1:
                polys[-1] = np.concatenate([polys[-1], p[4][1:]])
            else:
                polys.append(p[4])
            last_seq = p[5]
        depth = float(np.mean([p[0] for p in run]))
        items.append(DrawItem(kind, tuple(polys), depth, s.style, s.name, stroke_width_px(s.style, width, depth)))
        run.clear()

    def piece_width(p):
        return stroke_width_px(strokes[p[2]].style, width, p[0])

    for p in pieces:
        if run and not (
            p[3] == "stroke"
            and run[-1][3] == "stroke"
            and p[2] == run[-1][2]
            and abs(piece_width(p) - piece_width(run[0])) <= 0.02 * piece_width(run[0])
        ):
            flush()
        run.append(p)
    flush()
    return items


def skia_module():
    """skia-python's module (a :class:`DependencyError` with the install hint if it is missing)."""
    return require("skia", "rasterizing", "skia-python")


def rasterize(items, width: int, height: int, *, plate=None) -> np.ndarray:
    """Draw a display list: premultiplied RGBA ``(height, width, 4)`` float32.

    Parameters
    ----------
    items : sequence of DrawItem
        Far to near, as :func:`display_list` returns them.
    width, height : int
    plate : ndarray of shape (height, width, 3 or 4) or None
        A background image (straight RGB, or premultiplied RGBA) the strokes
        are composited over.
    """
    skia = skia_module()
    w, h = int(width), int(height)
    if w < 1 or h < 1 or w * h > MAX_PIXELS:
        raise RenderError(f"image size {width} x {height} is out of range")
    check_allocation(w * h * 16 * 2, f"a {w} x {h} float image")
    info = skia.ImageInfo.Make(w, h, skia.kRGBA_F32_ColorType, skia.kPremul_AlphaType)
    surface = skia.Surface.MakeRaster(info)
    if surface is None:
        raise RenderError(f"cannot make a {w} x {h} drawing surface")
    canvas = surface.getCanvas()
    canvas.clear(skia.Color4f(0, 0, 0, 0))
    for it in items:
        path = skia.Path()
        for poly in it.polylines:
            path.moveTo(float(poly[0, 0]), float(poly[0, 1]))
            for x, y in poly[1:]:
                path.lineTo(float(x), float(y))
            if it.kind == "fill":
                path.close()
        st = it.style
        if it.kind == "fill":
            paint = skia.Paint(AntiAlias=True, Style=skia.Paint.kFill_Style)
            paint.setColor4f(skia.Color4f(*st.fill, st.fill_opacity))
        else:
            paint = skia.Paint(
                AntiAlias=True,
                Style=skia.Paint.kStroke_Style,
                StrokeWidth=float(it.width_px),
                StrokeCap=skia.Paint.kRound_Cap,
                StrokeJoin=skia.Paint.kRound_Join,
            )
            paint.setColor4f(skia.Color4f(*st.color, st.opacity))
        canvas.drawPath(path, paint)
    out = np.zeros((h, w, 4), np.float32)
    if not surface.readPixels(info, out):
        raise RenderError("reading the drawing surface back failed")
    if plate is not None:
        pl = np.asarray(plate, dtype=np.float32)
        if pl.ndim != 3 or pl.shape[:2] != (h, w) or pl.shape[2] not in (3, 4):
            raise RenderError(f"the background plate has shape {pl.shape}, expected ({h}, {w}, 3 or 4)")
        if pl.shape[2] == 3:
            pl = np.concatenate([pl, np.ones((h, w, 1), np.float32)], axis=2)
        out = out + pl * (1.0 - out[..., 3:4])
    return out


def srgb_to_linear(rgba_premul: np.ndarray) -> np.ndarray:
    """Premultiplied sRGB-encoded RGBA -> premultiplied linear RGBA (alpha kept)."""
    a = rgba_premul[..., 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(a > 0, rgba_premul[..., :3] / a, 0.0)
    c = np.clip(c, 0.0, None)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.concatenate([lin * a, a], axis=-1).astype(np.float32)


def render_frame(
    strokes,
    camera,
    width: int,
    height: int,
    *,
    plate=None,
    per_span: int = 16,
    tolerance: float | None = None,
    segment_samples: int = 8,
    occluder=None,
    margin_voxels: float = 2.0,
):
    """One frame: ``(premultiplied RGBA (H, W, 4), display list)``."""
    items = display_list(
        strokes,
        camera,
        width,
        height,
        per_span=per_span,
        tolerance=tolerance,
        segment_samples=segment_samples,
        occluder=occluder,
        margin_voxels=margin_voxels,
    )
    return rasterize(items, width, height, plate=plate), items


def strokes_over_time(strokes, xyz_ws) -> list[list[Stroke]]:
    """Strokes whose control points follow advected positions.

    Parameters
    ----------
    strokes : sequence of Stroke
        The key-frame strokes; their control points, concatenated in order,
        are the ``N`` advected points.
    xyz_ws : ndarray of shape (S, N, 3)
        Positions per time.

    Returns
    -------
    list (length S) of list of Stroke
    """
    x = np.asarray(xyz_ws, dtype=np.float64)
    n = sum(s.count for s in strokes)
    if x.ndim != 3 or x.shape[1:] != (n, 3):
        raise RenderError(f"advected points have shape {x.shape}, expected (S, {n}, 3) for these strokes")
    cuts = np.cumsum([0] + [s.count for s in strokes])
    return [[s.with_points(x[t, cuts[i] : cuts[i + 1]]) for i, s in enumerate(strokes)] for t in range(len(x))]


def _load_plate(plate, width, height):
    if plate is None or isinstance(plate, np.ndarray):
        return plate
    from ..adapters.oiio import read_image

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
    import hashlib
    import json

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
    import json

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
    clip=None,
) -> dict:
    """Render a clip.

    Parameters
    ----------
    frames : sequence of (frame, time, strokes), or AdvectResult
        ``frame`` numbers name the files (``{prefix}.{frame:04d}.png``; a
        fractional frame is written ``0012.50``), ``time`` in seconds picks the
        camera and the USD time code (``time * fps``), ``strokes`` a list of
        :class:`Stroke`.  An :class:`~vdbflow.result.AdvectResult` gives its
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
        ``occluders(time) -> SparseGrid or None``: the motion field at that
        time, whose active voxels hide the parts of strokes behind them
        (the character); see :func:`vdbflow.lift.occluded`.
    margin_voxels : float
        Self-occlusion margin for lines drawn on the field.
    preview : {"gif", "mp4"}
        The animated preview's format.
    usd_frames : sequence of (frame, time, strokes), optional
        The samples of the USD curves layer when they differ from ``frames`` (e.g. every substep of a
        result while the images are whole frames); default ``frames``.  With ``clip``, every sample of the
        clip: those belonging to the frames drawn (a sample belongs to the last frame at or before it) are written.
    usd_velocities : bool
        The curves layer also carries ``velocities`` (see :func:`vdbflow.usd_curves.write_usd_curves`).
    meters_per_unit, up_axis : float, str
        The curves layer's stage metrics.
    clip : sequence of (frame, time, strokes), or None
        The whole clip ``frames`` is a chunk of (a farm task's ``--frames``).
        The USD layer and the preview then cover every frame of the clip that
        any chunk has rendered into ``out_dir`` with the same settings (recorded
        in ``.{prefix}.frames.json``, merged under a lock, so chunks may run in
        any order or at once): the same files one run over those frames writes.
    progress : bool, str or None
        See :mod:`vdbflow.core.progress` (``"deadline"``, ``"tractor"``, ``"openjd"`` print farm lines).

    Returns
    -------
    dict
        format -> list of written paths.
    """
    if hasattr(frames, "frame_list") and hasattr(frames, "xyz_ws"):  # an AdvectResult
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
    if preview not in ("gif", "mp4"):
        raise RenderError(f"the preview must be 'gif' or 'mp4', got {preview!r}")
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
    from ..core.progress import Progress

    bar = Progress(len(frames), progress=progress, desc="render", unit="frame")
    movie = None
    if "preview" in fm and preview == "mp4" and clip is None:
        from .preview import Mp4Writer

        # streamed from the full frames (a chunked render builds it from the chunks' thumbnails)
        movie = Mp4Writer(os.path.join(out, f"{prefix}_preview.mp4"), fps=fps)

    def draw(frame, time, strokes):
        cam = camera.at(time)
        occ = occluders(time) if occluders is not None else None
        return display_list(
            strokes,
            cam,
            width,
            height,
            per_span=per_span,
            tolerance=tolerance,
            segment_samples=segment_samples,
            occluder=occ,
            margin_voxels=margin_voxels,
        )

    try:
        for frame, time, strokes in frames:
            tag = f"{int(frame):04d}" if float(frame).is_integer() else f"{float(frame):07.2f}"
            need_raster = any(f in fm for f in ("png", "exr", "preview"))
            if not need_raster and "svg" not in fm:  # only the files of the whole clip (usd)
                bar.update(1)
                continue
            items = draw(frame, time, strokes)
            if need_raster:
                rgba = rasterize(items, width, height, plate=pl)
                if "png" in fm or "exr" in fm:
                    from ..adapters.oiio import write_image

                    if "png" in fm:
                        p = os.path.join(out, f"{prefix}.{tag}.png")
                        write_image(p, rgba, colorspace="sRGB")
                        written["png"].append(p)
                    if "exr" in fm:
                        p = os.path.join(out, f"{prefix}.{tag}.exr")
                        write_image(p, srgb_to_linear(rgba), colorspace="lin_rec709", timecode=(frame, fps))
                        written["exr"].append(p)
                if "preview" in fm:
                    from .preview import thumbnail

                    thumbs.append(thumbnail(rgba, max_width=320))
                    if movie is not None:
                        movie.add(rgba)
            if "svg" in fm:
                from .svg_out import write_svg

                p = os.path.join(out, f"{prefix}.{tag}.svg")
                write_svg(p, items, width, height)
                written["svg"].append(p)
            bar.update(1)
    except BaseException:
        if movie is not None:
            movie.abort()  # no encoder or half-written file left behind
        raise
    bar.close()
    if clip is None or not ("usd" in fm or "preview" in fm):
        _write_clip_files(
            out,
            frames,
            thumbs,
            fm,
            written,
            prefix=prefix,
            fps=fps,
            camera=camera,
            width=width,
            preview=preview,
            usd_frames=usd_frames,
            usd_velocities=usd_velocities,
            meters_per_unit=meters_per_unit,
            up_axis=up_axis,
            movie=movie,
        )
        return written
    settings = dict(
        width=width,
        height=height,
        fps=fps,
        per_span=per_span,
        tolerance=tolerance,
        segment_samples=segment_samples,
        margin_voxels=margin_voxels,
        occluded=occluders is not None,
        plate=None if plate is None else str(plate),
    )
    mine = {float(f) for f, _, _ in frames}
    from ..io.folderlock import folder_lock

    # the record, the USD layer and the preview change together, one chunk at a time
    with folder_lock(out, f".{prefix}.lock", error=RenderError):
        union = _merge_chunk(out, prefix, clip, mine, settings)
        if union != mine:
            extra = [c for c in clip if float(c[0]) in union and float(c[0]) not in mine]
            if "preview" in fm:
                from .preview import thumbnail

                have = dict(zip((float(f) for f, _, _ in frames), thumbs))
                for c in extra:
                    have[float(c[0])] = thumbnail(rasterize(draw(*c), width, height, plate=pl), max_width=320)
                thumbs = [have[float(c[0])] for c in clip if float(c[0]) in union]
            frames = [c for c in clip if float(c[0]) in union]
        _write_clip_files(
            out,
            frames,
            thumbs,
            fm,
            written,
            prefix=prefix,
            fps=fps,
            camera=camera,
            width=width,
            preview=preview,
            usd_frames=_owned(usd_frames, clip, union),
            usd_velocities=usd_velocities,
            meters_per_unit=meters_per_unit,
            up_axis=up_axis,
        )
    return written


def _owned(samples, clip, frames: set):
    """The ``samples`` (frame, time, strokes) belonging to ``frames`` of ``clip``: a sample belongs to the
    last clip frame at or before it (the first frame for one before the clip)."""
    if samples is None:
        return None
    import bisect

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
    movie=None,
) -> None:
    """The files made from the whole clip: the USD curves layer, the contact sheet and the animation."""
    if "usd" in fm:
        from ..adapters.usd.curves import write_usd_curves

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
        )
        written["usd"].append(p)
    if "preview" in fm:
        from .preview import contact_sheet, write_animation

        p = os.path.join(out, f"{prefix}_contact.png")
        contact_sheet(thumbs, p, labels=[str(f) for f, _, _ in frames])
        written["preview"].append(p)
        p = os.path.join(out, f"{prefix}_preview.{preview}")
        if movie is not None:
            movie.finish()  # streamed while rendering
        else:
            write_animation(thumbs, p, fps=fps)
        written["preview"].append(p)

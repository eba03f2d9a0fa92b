"""Drawing strokes: sampling in screen space, far-to-near ordering, anti-aliased raster.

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
  outline.  A stroke whose style has a ``profile`` (width and opacity along it,
  :class:`~vdbflow.core.strokes.StrokeStyle`) gets per-point widths and opacities at its
  samples' parameters, and its pieces merge whatever their widths.  Samples behind a pinhole camera's near plane are dropped, and so,
  given an *occluder*, are samples hidden behind the character: behind the
  stage's meshes (a :class:`~vdbflow.draw.lift.DepthOccluder`, their z-buffer at that
  time) or, without a stage, behind the motion field's active voxels at that time; a
  line that passes behind the character disappears there and reappears where its
  advected control points take it
  (a visible piece beside a hidden one shorter than twice its stroke width
  is dropped: a speck the voxels cannot decide, which would flicker);
* :func:`rasterize` -- the display list as a premultiplied RGBA float image
  ``(H, W, 4)`` through Skia (``skia-python``: analytic anti-aliasing, round
  caps and joins, non-zero fill), optionally over a background plate; an outline
  with per-point widths is filled as the union of a disc at every point and a
  trapezoid between neighbours (one fill, so it does not darken where they overlap),
  and per-point opacities multiply it in a layer (a triangle strip of vertex
  alphas, drawn over it with ``DstIn``) before it is blended over the frame;
* :func:`render_frame` -- one frame: its display list and its raster;
* :func:`strokes_over_time` (from :mod:`vdbflow.core.strokes`) -- key-frame strokes with their control points
  replaced by advected positions, one list per time.

Colours are sRGB-encoded and blended as such (as a 2D paint program does);
EXR frames are converted to linear sRGB primaries (see :func:`srgb_to_linear`).
Pictures are arrays and display lists here; :mod:`vdbflow.app.render` writes a clip's files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.deps import require
from ..core.errors import RenderError
from ..core.grid import SparseGrid
from ..core.limits import check_allocation
from ..core.strokes import Stroke, StrokeStyle, evaluate_nurbs, nurbs_basis, strokes_over_time
from .lift import DepthOccluder, depth_occluded, occluded, occluding_voxels

__all__ = [
    "DrawItem",
    "sample_stroke",
    "display_list",
    "rasterize",
    "render_frame",
    "strokes_over_time",
    "srgb_to_linear",
    "drawn_box",
    "evaluate_samples",
    "FORMATS",
]

FORMATS = ("png", "exr", "svg", "usd", "preview")
MAX_PIXELS = 1 << 28
#: a visible piece beside a hidden one shorter than this many stroke widths is not drawn
SPECK_WIDTHS = 2.0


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
        Outline width in output pixels (with ``widths``: their mean).
    widths : tuple of ndarray of shape (M,) or None
        Per-point outline widths (output pixels), one array per polyline: a stroke with a
        ``profile``; None: ``width_px`` all along.
    opacities : tuple of ndarray of shape (M,) or None
        Per-point opacities (0..1), one array per polyline (with ``widths``).
    colors : tuple of ndarray of shape (M, 3) or None
        Per-point colours (sRGB, 0..1), one array per polyline: a stroke with a ``color_profile``
        (with ``widths``); None: the style's ``color`` all along.
    """

    kind: str
    polylines: tuple
    depth: float
    style: StrokeStyle
    name: str
    width_px: float
    widths: tuple | None = None
    opacities: tuple | None = None
    colors: tuple | None = None


#: (knots, degree, control points, samples per span) -> (the parameters, their basis): a stroke's
#: curves over a clip share a few knot vectors
_SAMPLING: dict = {}


def _sampling(stroke: Stroke, per_span: int):
    key = (stroke.knots.tobytes(), stroke.degree, stroke.count, per_span)
    hit = _SAMPLING.get(key)
    if hit is None:
        u = stroke.sample_params(per_span)
        basis = nurbs_basis(stroke.knots, stroke.degree, stroke.count, u)
        for a in (u, *basis):
            a.setflags(write=False)
        if len(_SAMPLING) >= 256:
            _SAMPLING.clear()
        hit = _SAMPLING[key] = (u, basis)
    return hit


def evaluate_samples(frames, *, per_span: int = 16) -> list[list]:
    """:func:`sample_stroke`'s parameters and points (without a tolerance) of every stroke of every
    frame: ``frames`` a sequence of lists of strokes, the result ``[[(u, xyz), ...], ...]`` alike.
    The strokes that share a knot vector (one stroke over a clip) are evaluated together, in one
    call of :func:`vdbflow.core.strokes.evaluate_nurbs` (the same values as one at a time)."""
    out = [[None] * len(ss) for ss in frames]
    groups: dict = {}
    for j, ss in enumerate(frames):
        for m, s in enumerate(ss):
            groups.setdefault((s.knots.tobytes(), s.degree, s.count), []).append((j, m, s))
    for members in groups.values():
        s0 = members[0][2]
        u, basis = _sampling(s0, int(per_span))
        p = np.stack([np.asarray(s.points, np.float64) for _, _, s in members])
        w = np.stack([np.asarray(s.weights, np.float64) for _, _, s in members])
        xyz = evaluate_nurbs(p, w, s0.knots, s0.degree, u, basis=basis)
        for g, (j, m, _) in enumerate(members):
            out[j][m] = (u, xyz[g])
    return out


def sample_stroke(
    stroke: Stroke,
    camera,
    width: float,
    height: float,
    *,
    per_span: int = 16,
    tolerance: float | None = None,
    max_samples: int = 100_000,
    evaluated=None,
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
    evaluated : (ndarray of shape (M,), ndarray of shape (M, 3)) or None
        Without ``tolerance``: the samples' parameters and points as :func:`evaluate_samples`
        computed them for many strokes at once (the same values); None: evaluated here.

    Returns
    -------
    u : ndarray of shape (M,)
    px : ndarray of shape (M, 2)
        Pixel positions (NaN where the point is not in front of the camera).
    depth : ndarray of shape (M,)
    """
    if tolerance is None and evaluated is not None:
        u, xyz = evaluated
    elif tolerance is None:  # the parameters and their basis, once for the curves that share the knots
        u, basis = _sampling(stroke, int(per_span))
        xyz = evaluate_nurbs(stroke.points, stroke.weights, stroke.knots, stroke.degree, u, basis=basis)
    else:
        u = stroke.sample_params(max(2, min(per_span, 4)))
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
    speck_widths: float = SPECK_WIDTHS,
    evaluated=None,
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
    occluder : SparseGrid, ActiveSet, DepthOccluder or None
        What hides samples: a motion field's active voxels (the character's own,
        :func:`vdbflow.draw.lift.occluded`, with ``margin_voxels``), or a z-buffer of the scene's
        meshes at this time and camera (:class:`vdbflow.draw.lift.DepthOccluder`: a sample more
        than its tolerance behind the surface at its pixel); None: nothing.
    margin_voxels : float
        The voxels' self-occlusion margin (voxel edges).
    speck_widths : float
        With an occluder: a visible piece of a stroke next to a hidden one is dropped when it is
        shorter than this many of its stroke widths (a speck where the stroke slips out between
        two hidden parts, or at its end beside one, which the voxels' resolution cannot decide and
        which flickers from frame to frame); 0 keeps every piece.
    evaluated : list or None
        Each stroke's samples as :func:`evaluate_samples` gives them (without ``tolerance``).

    Returns
    -------
    list of DrawItem
    """
    n_seg = int(segment_samples)
    if n_seg < 1:
        raise RenderError(f"segment_samples must be >= 1, got {segment_samples!r}")
    if isinstance(occluder, SparseGrid):  # the character's voxels, once a frame
        occluder = occluding_voxels(occluder)
    # the frame's pieces, one row each: depth, tie (0 fill, 1 outline), stroke, seq, first and end sample
    rows: list = []
    samples: list = []  # per stroke: (px, per-point (widths, opacities, colours) or None)
    for si, s in enumerate(strokes):
        ev = None if evaluated is None else evaluated[si]
        u, px, z = sample_stroke(s, camera, width, height, per_span=per_span, tolerance=tolerance, evaluated=ev)
        valid = np.all(np.isfinite(px), axis=1)
        st = s.style
        hidden = np.zeros(len(u), bool)
        if isinstance(occluder, DepthOccluder):
            hidden = depth_occluded(occluder, px, z, width, height)
        elif occluder is not None:
            hidden = occluded(occluder, camera, s.evaluate(u), margin_voxels=margin_voxels)
        along = None
        # a fill cannot be cut by the silhouette: it is drawn whole unless all of it is hidden
        fill = None
        if s.closed and st.fill is not None and st.fill_opacity > 0 and valid.sum() >= 3 and not hidden[valid].all():
            fill = px[valid]
            rows.append(np.array([[float(np.mean(z[valid])), 0, si, 0, -1, -1]]))
        valid &= ~hidden
        samples.append((px, None, fill))
        if st.opacity <= 0 or st.width <= 0:
            continue
        if st.varies:  # per-point width (at its own depth), opacity and colour
            wf, of = st.factors_at(u)
            zs = np.where(z > 0, z, np.nan)
            base = np.array([stroke_width_px(st, width, float(d)) for d in zs]) if st.width_depth else None
            along = (
                (stroke_width_px(st, width) if base is None else base) * wf,
                np.clip(st.opacity * of, 0.0, 1.0),
                st.colors_at(u),
            )
            samples[-1] = (px, along, fill)
        seq = 0
        for a, b in _runs(valid):
            if b - a < 2:
                continue
            if speck_widths > 0 and ((a > 0 and hidden[a - 1]) or (b < len(hidden) and hidden[b])):
                length = float(np.sum(np.hypot(*np.diff(px[a:b], axis=0).T)))
                if length < speck_widths * stroke_width_px(st, width, float(np.mean(z[a:b]))):
                    continue
            starts = np.arange(a, b - 1, n_seg)
            ends = np.minimum(starts + n_seg + 1, b)
            # each piece's mean depth as np.mean computes it (the same sum and division): the whole
            # pieces' sums row by row (numpy's pairwise sum of each row, as of each slice)
            depth = np.empty(len(starts))
            whole = ends - starts == n_seg + 1
            depth[whole] = z[starts[whole, None] + np.arange(n_seg + 1)].sum(axis=1) / (n_seg + 1)
            for i in np.flatnonzero(~whole):
                depth[i] = z[starts[i] : ends[i]].sum() / (ends[i] - starts[i])
            piece = np.empty((len(starts), 6))
            piece[:, 0], piece[:, 1], piece[:, 2] = depth, 1, si
            piece[:, 3], piece[:, 4], piece[:, 5] = seq + np.arange(len(starts)), starts, ends
            rows.append(piece)
            seq += len(starts) + 1  # a gap (behind the camera) breaks contiguity
    if not rows:
        return []
    table = np.concatenate(rows)
    # far first; at equal depth fills first, then strokes in drawing order
    table = table[np.lexsort((table[:, 3], table[:, 2], table[:, 1], -table[:, 0]))]
    depth, kind, si = table[:, 0], table[:, 1], table[:, 2].astype(np.int64)
    # consecutive outline pieces of one stroke make one item, while (where the width depends on the
    # depth) each piece's width is within 2 % of the item's first piece's
    joins = (kind[1:] == 1) & (kind[:-1] == 1) & (si[1:] == si[:-1])
    cuts = [0]
    scaled = {i for i, s in enumerate(strokes) if s.style.width_depth is not None and samples[i][1] is None}
    for i in np.flatnonzero(~joins) + 1 if not scaled else range(1, len(table)):
        if not scaled or not joins[i - 1]:
            cuts.append(int(i))
        elif si[i] in scaled:
            st = strokes[si[i]].style
            w0 = stroke_width_px(st, width, float(depth[cuts[-1]]))
            if not abs(stroke_width_px(st, width, float(depth[i])) - w0) <= 0.02 * w0:
                cuts.append(int(i))
    cuts.append(len(table))
    items: list[DrawItem] = []
    for r0, r1 in zip(cuts[:-1], cuts[1:]):
        k = int(si[r0])
        s = strokes[k]
        px, along, fill = samples[k]
        item_depth = float(np.mean(depth[r0:r1]))
        if kind[r0] == 0:
            items.append(
                DrawItem("fill", (fill,), item_depth, s.style, s.name, stroke_width_px(s.style, width, item_depth))
            )
            continue
        run = table[r0:r1]
        run = run[np.argsort(run[:, 3], kind="stable")]
        # pieces of consecutive seq share their end points: each chain of them is one polyline
        chain = np.flatnonzero(np.diff(run[:, 3]) != 1) + 1
        bounds = [(int(c[0, 4]), int(c[-1, 5])) for c in np.split(run, chain)]
        polys = tuple(px[a:b] for a, b in bounds)
        if along is not None:
            ws, ops = tuple(along[0][a:b] for a, b in bounds), tuple(along[1][a:b] for a, b in bounds)
            cols = tuple(along[2][a:b] for a, b in bounds) if s.style.color_profile is not None else None
            wpx = float(np.mean(np.concatenate(ws)))
            items.append(DrawItem("stroke", polys, item_depth, s.style, s.name, wpx, ws, ops, cols))
        else:
            items.append(
                DrawItem("stroke", polys, item_depth, s.style, s.name, stroke_width_px(s.style, width, item_depth))
            )
    return items


def skia_module():
    """skia-python's module (a :class:`DependencyError` with the install hint if it is missing)."""
    return require("skia", "rasterizing", "skia-python")


_MOVE, _LINE, _CLOSE = 0, 1, 5  # SkPath's verbs
#: the serialized form of a path (SkPath::writeToMemory) when this skia writes it as
#: :func:`polyline_path` builds it: (header word, probe); None until probed, False if it does not
_SERIAL: list = [None]


def _serialized(points: np.ndarray, verbs: np.ndarray, head: int) -> bytes:
    """SkPath's serialized form: a header word, the counts of points, conic weights and verbs, the
    points (float32 x, y), the verbs (bytes), padded to 4 bytes."""
    pad = (-len(verbs)) % 4
    return b"".join(
        [
            np.int32([head, len(points), 0, len(verbs)]).tobytes(),
            np.ascontiguousarray(points, np.float32).tobytes(),
            verbs.astype(np.uint8).tobytes(),
            bytes(pad),
        ]
    )


def _serial_head(skia):
    """The header word of a winding path's serialized form, if this skia reads the form
    :func:`_serialized` writes back as the path ``moveTo``/``lineTo``/``close`` make (else False)."""
    if _SERIAL[0] is None:
        head = int(np.frombuffer(bytes(skia.Path().serialize()), np.int32)[0])
        pts = np.array([[1.25, 2.5], [3.0, 4.75], [5.5, 6.0], [7.0, 8.0], [9.0, 9.5]])
        ref = skia.Path()
        ref.moveTo(1.25, 2.5)
        ref.lineTo(3.0, 4.75)
        ref.lineTo(5.5, 6.0)
        ref.close()
        ref.moveTo(7.0, 8.0)
        ref.lineTo(9.0, 9.5)
        data = _serialized(pts, np.array([_MOVE, _LINE, _LINE, _CLOSE, _MOVE, _LINE]), head)
        got = skia.Path()
        ok = got.readFromMemory(data) == len(data) and got == ref
        _SERIAL[0] = head if ok else False
    return _SERIAL[0]


def polyline_path(skia, polylines, *, close: bool = False):
    """A ``skia.Path`` of polylines (each ``(M, 2)``, M >= 1): a ``moveTo`` to each one's first point, a
    ``lineTo`` to each next (the coordinates rounded to float32, as skia does) and, with ``close``, a
    ``close``.  Built from its serialized form in one call (thousands of points a frame through
    ``lineTo`` one by one cost more than their drawing), the same path (``==``)."""
    polys = [np.asarray(p, np.float64).reshape(-1, 2) for p in polylines]
    head = _serial_head(skia)
    if head is False:  # a skia whose serialized form differs: point by point
        path = skia.Path()
        for p in polys:
            path.addPoly([skia.Point(x, y) for x, y in p.tolist()], close)
        return path
    if not close:  # skia's moveTo replaces a moveTo just before it: a lone point is dropped but the last
        polys = [p for i, p in enumerate(polys) if len(p) > 1 or i == len(polys) - 1]
    verbs = []
    for p in polys:
        v = np.full(len(p) + close, _LINE, np.uint8)
        v[0] = _MOVE
        if close:
            v[-1] = _CLOSE
        verbs.append(v)
    data = _serialized(
        np.concatenate(polys) if polys else np.zeros((0, 2)), np.concatenate(verbs) if verbs else np.zeros(0), head
    )
    path = skia.Path()
    if path.readFromMemory(data) != len(data):
        raise RenderError(f"skia refused a path of {sum(len(p) for p in polys)} points")
    return path


def rasterize(items, width: int, height: int, *, plate=None, into=None, box=None) -> np.ndarray:
    """Draw a display list: premultiplied RGBA ``(height, width, 4)`` float32.

    Parameters
    ----------
    items : sequence of DrawItem
        Far to near, as :func:`display_list` returns them.
    width, height : int
    plate : ndarray of shape (height, width, 3 or 4) or None
        A background image (straight RGB, or premultiplied RGBA) the strokes
        are composited over.
    into : ndarray of shape (height, width, 4) float32 or None
        A C-contiguous array of zeros to draw into and return (a frame's canvas used again, cleared
        where it was drawn); None: a new one.  Not with ``plate``.
    box : (x, y, w, h) or None
        Draw inside this box of whole pixels only (a clip: the pixels inside it are those drawn
        without it), e.g. :func:`drawn_box`'s, so that clearing it clears the canvas.
    """
    skia = skia_module()
    w, h = int(width), int(height)
    if w < 1 or h < 1 or w * h > MAX_PIXELS:
        raise RenderError(f"image size {width} x {height} is out of range")
    check_allocation(w * h * 16 * 2, f"a {w} x {h} float image")
    info = skia.ImageInfo.Make(w, h, skia.kRGBA_F32_ColorType, skia.kPremul_AlphaType)
    # skia draws straight into the returned array, which starts transparent (zero pages): no
    # surface of its own to clear and copy back
    if into is None:
        out = np.zeros((h, w, 4), np.float32)
    else:
        out = into
        if plate is not None or out.shape != (h, w, 4) or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise RenderError(f"a canvas to draw into must be ({h}, {w}, 4) float32 without a plate")
    surface = skia.Surface.MakeRasterDirect(info, out, w * 16)
    if surface is None:
        raise RenderError(f"cannot make a {w} x {h} drawing surface")
    canvas = surface.getCanvas()
    if box is not None:
        canvas.clipRect(skia.Rect.MakeXYWH(*(float(int(v)) for v in box)))
    for it in items:
        if it.widths is not None:
            _draw_varying(skia, canvas, it)
            continue
        path = polyline_path(skia, it.polylines, close=it.kind == "fill")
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
    del canvas, surface  # the drawing is in ``out``
    if plate is not None:
        pl = np.asarray(plate, dtype=np.float32)
        if pl.ndim != 3 or pl.shape[:2] != (h, w) or pl.shape[2] not in (3, 4):
            raise RenderError(f"the background plate has shape {pl.shape}, expected ({h}, {w}, 3 or 4)")
        if pl.shape[2] == 3:
            pl = np.concatenate([pl, np.ones((h, w, 1), np.float32)], axis=2)
        out = out + pl * (1.0 - out[..., 3:4])
    return out


def _turn_normals(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a polyline's segments (n - 1, 2) and at its points (n, 2), the latter scaled
    by the miter factor (at most 4) so that an offset along them clears both neighbouring segments."""
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ns = np.stack([-d[:, 1], d[:, 0]], axis=1)
    nv = np.concatenate([ns[:1], ns[:-1] + ns[1:], ns[-1:]])
    ln = np.linalg.norm(nv, axis=1, keepdims=True)
    before = np.concatenate([ns[:1], ns])  # each point's incoming segment's normal (the first: its own)
    nv = np.where(ln > 1e-9, nv / np.maximum(ln, 1e-300), before)
    cos = np.einsum("ij,ij->i", nv, before)
    return ns, nv / np.clip(np.abs(cos), 0.25, 1.0)[:, None]


def _argb(alpha: np.ndarray, rgb: np.ndarray | None = None) -> list[int]:
    """8-bit ARGB colours (skia's) of alphas (N,) and colours (N, 3) (None: white)."""
    a = np.round(np.clip(alpha, 0.0, 1.0) * 255).astype(np.uint32) << 24
    if rgb is None:
        return [int(c) for c in a | 0xFFFFFF]
    c = np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint32)
    return [int(x) for x in a | (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]]


def _draw_varying(skia, canvas, it: DrawItem) -> None:
    """An outline with per-point widths, opacities and colours (see the module docstring)."""
    st = it.style
    cover = skia.Path()
    cover.setFillType(skia.PathFillType.kWinding)
    strips, dots = [], []
    colors = it.colors if it.colors is not None else (None,) * len(it.polylines)
    for poly, ws, ops, cs in zip(it.polylines, it.widths, it.opacities, colors):
        p = np.asarray(poly, np.float64)
        w = np.asarray(ws, np.float64)
        a = np.asarray(ops, np.float64)
        keep = np.concatenate([[True], np.any(np.diff(p, axis=0) != 0, axis=1)])
        p, w, a = p[keep], np.where(np.isfinite(w[keep]), w[keep], 0.0), a[keep]
        c = None if cs is None else np.asarray(cs, np.float64)[keep]
        r = 0.5 * np.maximum(w, 0.0)
        for (x, y), rr in zip(p, r):
            if rr > 0:
                cover.addCircle(float(x), float(y), float(rr), skia.PathDirection.kCW)
        if len(p) < 2:  # one point (a piece seen end on): a dot of its width, its strip a square
            if len(p) and r[0] > 0:
                q, reach = np.array([p[0] - (r[0] + 2.0, 0.0), p[0] + (r[0] + 2.0, 0.0)]), r[0] + 2.0
                dots.append(
                    (
                        q,
                        np.array([[0.0, 1.0]] * 2),
                        np.full(2, reach),
                        a[:1].repeat(2),
                        c if c is None else c[:1].repeat(2, axis=0),
                    )
                )
            continue
        ns, nv = _turn_normals(p)
        ra, rb = ns * r[:-1, None], ns * r[1:, None]
        quads = np.stack([p[:-1] + ra, p[1:] + rb, p[1:] - rb, p[:-1] - ra], axis=1)  # (n - 1, 4, 2)
        x, y = quads[..., 0], quads[..., 1]
        area = np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1)
        quads[area < 0] = quads[area < 0, ::-1]  # the discs' winding
        for q in quads.tolist():
            cover.addPoly([skia.Point(*c) for c in q], True)
        if c is not None or not np.all(a == a[0]):
            # the opacity (and colour) strip: 2 px wider than the outline, its ends pushed out past the caps
            t0, t1 = p[1] - p[0], p[-1] - p[-2]
            t0, t1 = t0 / np.linalg.norm(t0), t1 / np.linalg.norm(t1)
            reach = r + 2.0
            q = np.concatenate([[p[0] - t0 * reach[0]], p, [p[-1] + t1 * reach[-1]]])
            n = np.concatenate([nv[:1], nv, nv[-1:]])
            rq = np.concatenate([reach[:1], reach, reach[-1:]])
            aq = np.concatenate([a[:1], a, a[-1:]])
            cq = None if c is None else np.concatenate([c[:1], c, c[-1:]])
            strips.append((q, n, rq, aq, cq))
    alphas = np.concatenate([np.asarray(o, np.float64) for o in it.opacities])
    if strips or any(not np.array_equal(d[3], dots[0][3]) or not np.array_equal(d[4], dots[0][4]) for d in dots):
        strips += dots  # beside other strips (or of other colours) a dot needs its own
    flat = not strips
    paint = skia.Paint(AntiAlias=True, Style=skia.Paint.kFill_Style)
    if flat:  # one opacity and colour all along: one fill
        rgb = st.color if it.colors is None else np.asarray(it.colors[0], np.float64).reshape(-1, 3)[0]
        paint.setColor4f(skia.Color4f(*(float(v) for v in rgb), float(alphas[0]) if len(alphas) else 1.0))
        canvas.drawPath(cover, paint)
        return
    tinted = it.colors is not None
    # the outline's coverage in a layer, then the strip: kept where it covers (DstIn, its alphas only),
    # or with colours, drawn in its place (SrcIn: the strip's colour and alpha times the coverage)
    paint.setColor4f(skia.Color4f(*((1.0, 1.0, 1.0) if tinted else st.color), 1.0))
    bounds = cover.computeTightBounds().makeOutset(4.0, 4.0)
    canvas.saveLayer(bounds, None)
    canvas.drawPath(cover, paint)
    mask = skia.Paint()
    mask.setBlendMode(skia.BlendMode.kSrcIn if tinted else skia.BlendMode.kDstIn)
    canvas.saveLayer(bounds, mask)
    put = skia.Paint()
    put.setBlendMode(skia.BlendMode.kSrc)
    for q, n, rq, aq, cq in strips:
        pos = np.empty((2 * len(q), 2))
        pos[0::2], pos[1::2] = q + n * rq[:, None], q - n * rq[:, None]
        cols = np.repeat(_argb(aq, cq), 2)
        v = skia.Vertices(
            skia.Vertices.kTriangleStrip_VertexMode,
            [skia.Point(float(x), float(y)) for x, y in pos],
            None,
            [int(c) for c in cols],
        )
        canvas.drawVertices(v, put, skia.BlendMode.kDst)
    canvas.restore()
    canvas.restore()


def drawn_box(items, width: int, height: int) -> tuple[int, int, int, int]:
    """``(x, y, w, h)``: a box of the ``width x height`` frame outside which :func:`rasterize` draws
    nothing for ``items`` (without a plate): every polyline's bounds grown by half its stroke width
    (its widest, where it varies along it; round caps and joins reach that far) and 2 pixels of anti-aliasing, whole pixels, clipped to
    the frame; ``(0, 0, 0, 0)`` when nothing is drawn in the frame."""
    x0 = y0 = math.inf
    x1 = y1 = -math.inf
    for it in items:
        wide = float(it.width_px)
        if it.widths is not None:  # widths along the stroke: the widest (the mean is width_px)
            wide = max([wide] + [float(np.nanmax(w)) for w in it.widths if np.isfinite(w).any()])
        reach = (0.5 * wide if it.kind == "stroke" else 0.0) + 2.0
        for poly in it.polylines:
            p = np.asarray(poly, np.float64)
            if len(p) == 0:
                continue
            lo, hi = p.min(axis=0), p.max(axis=0)
            x0, y0 = min(x0, lo[0] - reach), min(y0, lo[1] - reach)
            x1, y1 = max(x1, hi[0] + reach), max(y1, hi[1] + reach)
    if not (x0 < x1 and y0 < y1):
        return 0, 0, 0, 0
    bx0, by0 = max(0, int(math.floor(x0))), max(0, int(math.floor(y0)))
    bx1, by1 = min(int(width), int(math.ceil(x1)) + 1), min(int(height), int(math.ceil(y1)) + 1)
    if bx0 >= bx1 or by0 >= by1:
        return 0, 0, 0, 0
    return bx0, by0, bx1 - bx0, by1 - by0


def srgb_to_linear(rgba_premul: np.ndarray, dtype=np.float32) -> np.ndarray:
    """Premultiplied sRGB-encoded RGBA -> premultiplied linear RGBA (alpha kept), as ``dtype``.

    Only the pixels with alpha > 0 are converted (the others have no colour:
    0, as the formula gives); strokes cover a few per cent of a frame.  The
    arithmetic is the input's (float32 for a rendered frame), so the values do
    not depend on how many pixels are covered; ``dtype=np.float16`` rounds to
    nearest even, as OpenImageIO does when it writes a half-float EXR."""
    px = np.asarray(rgba_premul)
    flat = px.reshape(-1, px.shape[-1])
    alpha = flat[:, 3]
    nonzero = np.flatnonzero(alpha)  # one pass over the frame; the rest looks at these only
    positive = alpha[nonzero] > 0
    covered = nonzero[positive]
    out = np.zeros(flat.shape, dtype)
    sel = flat[covered]
    a = sel[:, 3:4]
    c = np.clip(sel[:, :3] / a, 0.0, None)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    out[covered, :3] = lin * a
    out[covered, 3] = a[:, 0]
    if covered.size != nonzero.size:  # negative or NaN alpha: kept, no colour
        rest = nonzero[~positive]
        out[rest, 3] = alpha[rest]
    return out.reshape(px.shape)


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
    speck_widths: float = SPECK_WIDTHS,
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
        speck_widths=speck_widths,
    )
    return rasterize(items, width, height, plate=plate), items

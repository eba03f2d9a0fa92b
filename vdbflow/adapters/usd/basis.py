"""Adapter: the animated strokes as ``UsdGeom.BasisCurves`` (cubic Bézier), for DCCs that draw NURBS
curves otherwise (Blender draws a uniform B-spline of a NurbsCurves' control points, dropping its
knots and weights).

Owns :func:`bezier_of` (a stroke as a chain of cubic Bézier segments within a pixel tolerance of
vdbflow's own curve) and :func:`write_basis_curves` (the layer).  Each stroke's every knot span is
cut into ``k`` equal pieces, each piece the cubic Hermite segment through the curve's points and
tangents at its ends (``P1 = P0 + C'(a) (b - a) / 3``, ``P2 = P3 - C'(b) (b - a) / 3``): exact for a
non-rational cubic span, and for any span within ``O(h^4)``.  ``k`` doubles (up to 64) until the
segments' points at a quarter, half and three quarters lie within the tolerance of the curve at the
same parameters, measured in pixels through the camera at every written sample (the parametric
distance bounds the drawn one), with each segment taken as Blender draws it, 12 chords
(:data:`DRAWN_CHORDS`; the chords' middles probed too); one ``k`` per stroke over the clip, so the vertex count stays the
same while the curve's knots do.  Widths are per vertex (``widths`` interpolation ``vertex``): the
stroke's pixel width at each vertex's depth, in world units, times its style's ``profile`` width
factor at the vertex's curve parameter (:func:`vertex_params`); where the style varies colour or
opacity along the stroke, ``displayColor`` / ``displayOpacity`` are per vertex too, at the same
parameters (:func:`vdbflow.adapters.usd.look.vertex_look`).  Closed strokes are ``periodic``
(their last segment ends at the first vertex).  Everything else (stage metrics, time codes,
colours, custom data, ``extent``) is as :mod:`vdbflow.adapters.usd.curves` writes it.
"""

from __future__ import annotations

import numpy as np

from ...core.errors import RenderError

__all__ = ["bezier_of", "write_basis_curves", "MAX_PIECES", "DRAWN_CHORDS"]

#: the most pieces a knot span is cut into
MAX_PIECES = 64
#: chords a DCC draws each Bézier segment with: Blender's default curve resolution, which its USD
#: importer keeps (a 300 px cubic span drawn as 12 chords strays 0.56 px; tests/blender)
DRAWN_CHORDS = 12
_PROBES = np.array([0.25, 0.5, 0.75])


def _probes(chords: int | None) -> np.ndarray:
    """Where a segment is probed: a quarter, half, three quarters, and with ``chords`` every chord's middle."""
    return _PROBES if chords is None else np.union1d(_PROBES, (np.arange(chords) + 0.5) / chords)


def _segments(stroke, k: int, probes=None):
    """(params of the segment ends (S+1,), Bézier control points (3S+1, D), the curve at ``probes`` of
    every segment (S * P, D) or None).

    The tangents are one-sided second-order differences inwards of each segment (forward at its start,
    backward at its end); the curve is evaluated once, at the ends, the difference points and the probes."""
    br = stroke.span_breaks()
    f = np.arange(k) / k
    u = np.concatenate([(br[:-1, None] + (br[1:] - br[:-1])[:, None] * f[None, :]).reshape(-1), br[-1:]])
    lo, hi = u[:-1], u[1:]
    a, b = stroke.domain
    h = 1e-6 * (b - a)
    n, m = len(u), len(lo)
    at = [u, lo + h, lo + 2 * h, hi - h, hi - 2 * h]
    if probes is not None:
        at.append((lo[:, None] + (hi - lo)[:, None] * probes[None, :]).reshape(-1))
    e = stroke.evaluate(np.clip(np.concatenate(at), a, b))
    p, f1, f2, b1, b2 = e[:n], e[n : n + m], e[n + m : n + 2 * m], e[n + 2 * m : n + 3 * m], e[n + 3 * m : n + 4 * m]
    d0 = (-3 * p[:-1] + 4 * f1 - f2) / (2 * h)
    d1 = -(-3 * p[1:] + 4 * b1 - b2) / (2 * h)
    step = (hi - lo)[:, None] / 3
    cv = np.empty((3 * len(lo) + 1, p.shape[1]))
    cv[0::3] = p
    cv[1::3] = p[:-1] + d0 * step
    cv[2::3] = p[1:] - d1 * step
    return u, cv, (e[n + 4 * m :] if probes is not None else None)


def vertex_params(stroke, n_vertices: int) -> np.ndarray:
    """The curve parameters of a Bézier chain's ``n_vertices`` vertices (``3S + 1``, as :func:`bezier_of`
    gives them for ``stroke``): the segments' ends, and their handles a third and two thirds along."""
    br = stroke.span_breaks()
    k = (int(n_vertices) - 1) // (3 * (len(br) - 1))
    f = np.arange(k) / k
    u = np.concatenate([(br[:-1, None] + (br[1:] - br[:-1])[:, None] * f[None, :]).reshape(-1), br[-1:]])
    out = np.empty(3 * (len(u) - 1) + 1)
    out[0::3] = u
    out[1::3] = u[:-1] + (u[1:] - u[:-1]) / 3
    out[2::3] = u[:-1] + 2 * (u[1:] - u[:-1]) / 3
    return out


def _bezier_at(cv: np.ndarray, t) -> np.ndarray:
    """Points of every segment at local parameters ``t`` (T,): shape (S, T, D)."""
    t = np.asarray(t)[None, :, None]
    p0, p1, p2, p3 = (cv[i:-1:3][:, None, :] if i < 3 else cv[3::3][:, None, :] for i in range(4))
    s = 1 - t
    return s**3 * p0 + 3 * s * s * t * p1 + 3 * s * t * t * p2 + t**3 * p3


def _drawn_at(cv: np.ndarray, t, chords: int | None) -> np.ndarray:
    """Points of every segment at ``t`` (T,) as drawn: exactly (``chords`` None) or on the polyline of
    ``chords`` equal parameter steps a segment, shape (S, T, D)."""
    if chords is None:
        return _bezier_at(cv, t)
    t = np.asarray(t, np.float64)
    j = np.minimum(np.floor(t * chords), chords - 1)
    a, b = _bezier_at(cv, j / chords), _bezier_at(cv, (j + 1) / chords)
    return a + (b - a) * (t * chords - j)[None, :, None]


def bezier_error(stroke, cv: np.ndarray, u: np.ndarray, project=None, *, chords: int | None = None) -> float:
    """The largest distance (pixels through ``project``, else world units) between the Bézier segments
    ``cv`` and ``stroke`` at the same parameters, probed at a quarter, half and three quarters; with
    ``chords``, the segments as a DCC draws them, polylines of that many chords, probed also at every
    chord's middle (where a polyline strays most)."""
    lo, hi = u[:-1], u[1:]
    probes = _probes(chords)
    ref = stroke.evaluate((lo[:, None] + (hi - lo)[:, None] * probes[None, :]).reshape(-1))
    return _error(cv, ref, probes, project, chords)


def _error(cv, ref, probes, project, chords) -> float:
    """:func:`bezier_error` given the curve ``ref`` at the ``probes`` of every segment."""
    got = _drawn_at(cv, probes, chords).reshape(-1, cv.shape[1])
    if project is not None:
        ref, got = project(ref), project(got)
    return float(np.max(np.linalg.norm(got - ref, axis=1))) if len(ref) else 0.0


def bezier_of(
    strokes_over_time, *, tolerance: float = 0.5, projections=None, chords: int | None = None
) -> tuple[int, list]:
    """One stroke over time as cubic Bézier chains within ``tolerance`` of its curve.

    Parameters
    ----------
    strokes_over_time : sequence of Stroke
        The stroke at each written sample.
    tolerance : float, keyword-only
        Pixels when ``projections`` are given (one ``world (N, 3) -> pixels (N, 2)`` per sample), else
        world units.
    chords : int or None, keyword-only
        Hold the segments as drawn with this many chords each to the tolerance (see :func:`bezier_error`;
        the layer uses :data:`DRAWN_CHORDS`); None: the exact segments.

    Returns
    -------
    (int, list of ndarray of shape (3S+1, 3))
        The pieces per knot span, and each sample's Bézier vertices.
    """
    projections = projections or [None] * len(strokes_over_time)
    probes = _probes(chords)
    k = 1
    while True:
        chains = []
        for s, pr in zip(strokes_over_time, projections):
            _, cv, ref = _segments(s, k, probes)
            if k < MAX_PIECES and not _error(cv, ref, probes, pr, chords) <= tolerance:  # (NaN: not within)
                break  # (the other samples need not be measured at this k)
            chains.append(cv)
        else:
            return k, chains
        k *= 2


def _pixels(cam, image_width: float):
    """``world (N, 3) -> pixels (N, 2)`` through ``cam`` on a canvas ``image_width`` wide (square pixels)."""

    def project(xyz):
        return cam.world_to_pixel(xyz, image_width, image_width / cam.aspect)[0]

    return project


def write_basis_curves(stage, root: str, frames, codes, *, camera, image_width: float, tolerance: float = 0.5):
    """Define ``root/NAME`` BasisCurves (cubic, Bézier) on ``stage`` for ``frames`` ((time, strokes)) at
    time codes ``codes``; returns ``[(prim, name, stroke_index)]`` for the caller's shared attributes."""
    from pxr import Tf, UsdGeom, Vt

    from ...draw.render import stroke_width_px
    from .look import vertex_look

    first = frames[0][1]
    cams = [camera.at(t) for t, _ in frames] if camera is not None else [None] * len(frames)
    out = []
    used: set[str] = set()
    for i, s in enumerate(first):
        name = Tf.MakeValidIdentifier(s.name or f"stroke_{i}")
        while name in used:
            name += "_"
        used.add(name)
        over = [st[i] for _, st in frames]
        proj = [_pixels(c, image_width) if c is not None else None for c in cams]
        _, chains = bezier_of(over, tolerance=tolerance, projections=proj, chords=DRAWN_CHORDS)
        curve = UsdGeom.BasisCurves.Define(stage, f"{root}/{name}")
        curve.CreateTypeAttr(UsdGeom.Tokens.cubic)
        curve.CreateBasisAttr(UsdGeom.Tokens.bezier)
        curve.CreateWrapAttr(UsdGeom.Tokens.periodic if s.closed else UsdGeom.Tokens.nonperiodic)
        counts_attr, pts_attr, w_attr = (
            curve.CreateCurveVertexCountsAttr(),
            curve.CreatePointsAttr(),
            curve.CreateWidthsAttr(),
        )
        curve.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        same = len({len(c) for c in chains}) == 1
        if same:
            counts_attr.Set(Vt.IntArray([len(chains[0]) - (1 if s.closed else 0)]))
        for code, cv, st, cam in zip(codes, chains, over, cams):
            pts = cv[:-1] if s.closed else cv  # periodic: the last segment ends at the first vertex
            if not same:
                counts_attr.Set(Vt.IntArray([len(pts)]), code)
            pts_attr.Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)), code)
            if cam is not None:
                _, z = cam.world_to_screen(pts)
                zm = float(np.mean(z[z > 0])) if np.any(z > 0) else 1.0
                span = cam.window()[1, 0] - cam.window()[0, 0]
                px = stroke_width_px(st.style, image_width, zm)
                depth = np.where(z > 0, z, zm) if cam.projection == "perspective" else np.ones(len(pts))
                w = px * depth * span / image_width
            else:
                w = np.full(len(pts), st.style.width)
            if st.style.varies:  # the width, colour and opacity along the stroke, at each vertex's parameter
                u = vertex_params(st, len(cv))[: len(pts)]
                if st.style.profile is not None:
                    w = w * st.style.factors_at(u)[0]
                vertex_look(curve, st.style, u, code)
            w_attr.Set(Vt.FloatArray.FromNumpy(w.astype(np.float32)), code)
        out.append((curve, name, i))
    return out


def check_tolerance(tolerance: float) -> float:
    t = float(tolerance)
    if not (t > 0 and np.isfinite(t)):
        raise RenderError(f"the BasisCurves tolerance must be a positive number of pixels, got {tolerance!r}")
    return t

"""A stroke's NURBS curve as a chain of cubic Béziers that stays within a pixel tolerance of it.

Owns :func:`bezier_chain`, used by the ``--usd-curves basis`` layer (``UsdGeom.BasisCurves``, cubic,
Bézier basis): every DCC draws a cubic Bézier the same way, while NURBS knots and weights are
dropped by some (``docs/rendering.md``).

Each span of the NURBS (between distinct knots) is cut into pieces; a piece ``[u0, u1]`` becomes the
cubic Hermite of the curve there -- its ends ``C(u0)``, ``C(u1)`` and end tangents ``C'(u0)``,
``C'(u1)`` (one-sided, from the piece's own span) -- so the chain is continuous with continuous
tangents, and exact where the curve is a polynomial of degree 3 or less (a non-rational cubic
stroke: one piece per span).  A piece is halved while the distance between the Bézier and the curve
at equal parameters (an upper bound of the drawn distance), projected to the image by the camera,
exceeds the tolerance at any of its check points.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import RenderError

__all__ = ["bezier_chain", "evaluate_beziers"]

#: check points per piece (inside it, equally spaced in its parameter)
_CHECKS = 16
#: the most halvings of one span
_MAX_DEPTH = 24


def _span_polys(stroke):
    """``(x, c)``: the piecewise polynomial of the homogeneous curve ``(w P, w)``: breakpoints ``x``
    (the knots) and coefficients ``c`` of shape (degree + 1, len(x) - 1, 4), highest power first."""
    from scipy.interpolate import BSpline, PPoly

    h = np.concatenate([stroke.points * stroke.weights[:, None], stroke.weights[:, None]], axis=1)
    polys = [PPoly.from_spline(BSpline(stroke.knots, h[:, d], stroke.degree)) for d in range(4)]
    return polys[0].x, np.stack([p.c for p in polys], axis=-1)


def _value_and_tangent(x, c, span, u):
    """The curve point and its derivative at ``u`` (M,) evaluated in the polynomial of ``span`` (M,)."""
    s = (u - x[span])[:, None]
    deg = c.shape[0] - 1
    val = np.zeros((len(u), 4))
    der = np.zeros((len(u), 4))
    for k in range(deg + 1):
        a = c[k, span]  # coefficient of s ** (deg - k)
        val = val * s + a
        if k < deg:
            der = der * s + (deg - k) * a
    w, dw = val[:, 3:], der[:, 3:]
    p = val[:, :3] / w
    return p, (der[:, :3] - dw * p) / w


def evaluate_beziers(hulls, t) -> np.ndarray:
    """Points of cubic Béziers ``hulls`` (M, 4, 3) at parameters ``t`` (T,) in 0..1: shape (M, T, 3)."""
    t = np.asarray(t, np.float64)[None, :, None]
    b = hulls[:, :, None, :]
    mt = 1.0 - t
    return mt**3 * b[:, 0] + 3 * mt**2 * t * b[:, 1] + 3 * mt * t**2 * b[:, 2] + t**3 * b[:, 3]


def bezier_chain(stroke, camera, image_width: float, *, tolerance: float = 0.25):
    """The stroke as a chain of cubic Béziers within ``tolerance`` pixels of its curve.

    Parameters
    ----------
    stroke : Stroke
        World-space NURBS.
    camera : Camera
        The camera the tolerance is measured through (its image ``image_width`` pixels wide).
    image_width : float
    tolerance : float, keyword-only
        Pixels; the largest projected distance at equal parameters, at the check points.

    Returns
    -------
    points : ndarray of shape (3 * M + 1, 3)
        The chain's vertices (``P0 H H P1 H H P2 ...``, USD's ``bezier`` basis, ``vstep`` 3).
    params : ndarray of shape (3 * M + 1,)
        The stroke parameter of each vertex (handles at a third and two thirds of their piece).
    """
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise RenderError(f"the Bézier tolerance must be a positive number of pixels, got {tolerance!r}")
    x, c = _span_polys(stroke)
    br = stroke.span_breaks()
    lo, hi = br[:-1], br[1:]
    span = np.clip(np.searchsorted(x, lo, side="right") - 1, 0, c.shape[1] - 1)
    w = camera.window()
    px_per_unit = float(image_width) / float(w[1, 0] - w[0, 0])
    half = (w[1] - w[0]) / 2
    t = (np.arange(_CHECKS) + 1.0) / (_CHECKS + 1)
    done = []  # (u0, u1, span, hull)
    for _ in range(_MAX_DEPTH + 1):
        p0, d0 = _value_and_tangent(x, c, span, lo)
        p1, d1 = _value_and_tangent(x, c, span, hi)
        du = (hi - lo)[:, None]
        hull = np.stack([p0, p0 + d0 * du / 3, p1 - d1 * du / 3, p1], axis=1)
        uu = lo[:, None] + (hi - lo)[:, None] * t[None, :]
        truth, _ = _value_and_tangent(x, c, np.repeat(span, _CHECKS), uu.reshape(-1))
        approx = evaluate_beziers(hull, t).reshape(-1, 3)
        a, _ = camera.world_to_screen(truth)
        b, _ = camera.world_to_screen(approx)
        err = np.linalg.norm((a - b) * half * px_per_unit, axis=1).reshape(len(lo), _CHECKS)
        bad = np.nanmax(np.where(np.isfinite(err), err, 0.0), axis=1) > tolerance
        done += [(u0, u1, h) for u0, u1, h in zip(lo[~bad], hi[~bad], hull[~bad])]
        if not bad.any():
            break
        mid = (lo[bad] + hi[bad]) / 2
        lo, hi, span = np.concatenate([lo[bad], mid]), np.concatenate([mid, hi[bad]]), np.tile(span[bad], 2)
    else:
        raise RenderError(f"stroke {stroke.name!r}: no Bézier chain within {tolerance} px after {_MAX_DEPTH} halvings")
    done.sort(key=lambda d: d[0])
    u0 = np.array([d[0] for d in done])
    u1 = np.array([d[1] for d in done])
    hulls = np.stack([d[2] for d in done])
    points = np.concatenate([hulls[:, :3].reshape(-1, 3), hulls[-1:, 3]])
    params = np.concatenate([(u0[:, None] + (u1 - u0)[:, None] * np.array([0, 1, 2]) / 3).reshape(-1), u1[-1:]])
    return points, params

"""Positions at substep times and their central-difference velocities (thesis eq. 4.2).

Owns the time side of the export:

* :func:`substep_time_codes` -- ``t = frame + s / N`` for every substep of a frame range;
* :class:`SampledPoints` -- points sampled at (possibly irregular) time codes,
  evaluated anywhere by a **cubic Hermite spline with three-point (Bessel)
  tangents**: ``m_k`` is the derivative at ``t_k`` of the parabola through the
  samples ``k-1, k, k+1`` (for evenly spaced frames, exactly Catmull-Rom's
  ``(P[k+1] - P[k-1]) / 2h``); the end tangents are the parabola's through the
  first / last three samples.  The curve passes through every sample, its
  velocity is continuous across samples (linear interpolation would make it
  jump at every frame), and motion up to quadratic in time is reproduced
  exactly.  Outside the sampled range it continues linearly along the end
  tangent for one time code (so the substeps of the last frame keep moving),
  then holds (as USD holds a last sample: a prim whose animation ends early
  stops there);
* :func:`difference_kind` and :func:`central_difference` --
  ``v(t) = (P(t + d) - P(t - d)) / 2d`` with ``d`` the substep interval,
  one-sided (forward / backward) where ``t - d`` or ``t + d`` falls outside the
  source's range.  Velocities are in world units per second.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import ExportError
from ..core.limits import check_allocation

#: time codes closer than this are the same time
TIME_EPS = 1e-9
#: how far (in time codes) positions continue along the end tangents before they hold
EXTRAPOLATE = 1.0


def substep_time_codes(first_frame: int, last_frame: int, substeps: int) -> np.ndarray:
    """Time codes ``frame + s / substeps`` for frames ``first..last`` (inclusive), shape (F*N,)."""
    n = int(substeps)
    f = np.arange(int(first_frame), int(last_frame) + 1, dtype=np.float64)
    return (f[:, None] + np.arange(n, dtype=np.float64)[None, :] / n).reshape(-1)


class SampledPoints:
    """Points sampled at time codes, evaluated by cubic Hermite interpolation.

    Parameters
    ----------
    times : ndarray of shape (K,)
        Strictly increasing time codes.
    points : ndarray of shape (K, N, 3)
        Positions at those times (float64).
    name : str, keyword-only
        Names the data in errors (a prim path).
    """

    def __init__(self, times, points, *, name: str = "points"):
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] != len(t):
            raise ExportError(f"{name}: points must have shape (K, N, 3) with K = {len(t)} times, got {p.shape}")
        if len(t) == 0:
            raise ExportError(f"{name}: no time samples")
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            raise ExportError(f"{name}: sample times must increase strictly")
        bad = ~np.isfinite(p).all(axis=(1, 2))
        if bad.any():
            k = int(np.argmax(bad))
            raise ExportError(f"{name}: non-finite (NaN or infinite) points at frame {t[k]:g}")
        self.name = name
        self.times = t
        self.points = p
        check_allocation(p.nbytes, f"{name}: Hermite tangents")
        self.tangents = _bessel_tangents(t, p)

    @property
    def count(self) -> int:
        """Points per sample."""
        return self.points.shape[1]

    def at(self, time_code: float) -> np.ndarray:
        """Positions at ``time_code``, shape (N, 3) float64."""
        t, p, m = self.times, self.points, self.tangents
        x = float(time_code)
        if len(t) == 1:
            return p[0].copy()
        if x <= t[0]:
            return p[0] + m[0] * (max(x, t[0] - EXTRAPOLATE) - t[0])
        if x >= t[-1]:
            return p[-1] + m[-1] * (min(x, t[-1] + EXTRAPOLATE) - t[-1])
        k = int(np.searchsorted(t, x, side="right")) - 1
        h = t[k + 1] - t[k]
        s = (x - t[k]) / h
        s2, s3 = s * s, s * s * s
        h00 = 2 * s3 - 3 * s2 + 1
        h10 = s3 - 2 * s2 + s
        h01 = -2 * s3 + 3 * s2
        h11 = s3 - s2
        return h00 * p[k] + (h10 * h) * m[k] + h01 * p[k + 1] + (h11 * h) * m[k + 1]


def _bessel_tangents(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    k = len(t)
    m = np.zeros_like(p)
    if k == 1:
        return m
    if k == 2:
        m[:] = (p[1] - p[0]) / (t[1] - t[0])
        return m
    h = np.diff(t)  # (K-1,)
    d = (p[1:] - p[:-1]) / h[:, None, None]  # secant slopes
    w0 = h[1:] / (h[:-1] + h[1:])  # weight of the left slope
    m[1:-1] = w0[:, None, None] * d[:-1] + (1 - w0)[:, None, None] * d[1:]
    # end tangents: the parabola through the first / last three samples
    h0, h1 = h[0], h[1]
    m[0] = ((2 * h0 + h1) * d[0] - h0 * d[1]) / (h0 + h1)
    h0, h1 = h[-1], h[-2]
    m[-1] = ((2 * h0 + h1) * d[-1] - h0 * d[-2]) / (h0 + h1)
    return m


def difference_kind(time_code: float, step: float, lo: float, hi: float) -> str:
    """``"central"``, ``"forward"`` or ``"backward"`` for a substep at ``time_code``.

    One-sided where ``time_code -+ step`` leaves the source range ``[lo, hi]``
    (time codes); a range shorter than two steps is an error.
    """
    if hi - lo < step - TIME_EPS:
        raise ExportError(f"the animation range {lo:g}..{hi:g} is shorter than one substep ({step:g} frames)")
    if time_code - step < lo - TIME_EPS:
        return "forward"
    if time_code + step > hi + TIME_EPS:
        return "backward"
    return "central"


def central_difference(
    p_minus: np.ndarray, p: np.ndarray, p_plus: np.ndarray, *, kind: str, delta_seconds: float
) -> np.ndarray:
    """Velocity (N, 3) from positions at ``t - d``, ``t``, ``t + d`` (only two are used one-sided)."""
    if kind == "central":
        return (p_plus - p_minus) / (2.0 * delta_seconds)
    if kind == "forward":
        return (p_plus - p) / delta_seconds
    if kind == "backward":
        return (p - p_minus) / delta_seconds
    raise ValueError(f"unknown difference kind {kind!r}")

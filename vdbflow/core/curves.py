"""NURBS curves of several strokes at several times, as flat arrays (a value type).

:class:`CurveTrack` is what :func:`vdbflow.draw.refit.refit_stroke` makes for a whole result and
what the result file stores (:mod:`vdbflow.io.result`); it lives here so that the file format
needs no drawing code.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .errors import StrokeError

__all__ = ["CurveTrack", "Curve"]

Curve = tuple  # (points (K, 3), weights (K,), knots (K + degree + 1,))


@dataclass(frozen=True, eq=False)
class CurveTrack:
    """The NURBS curves of ``M`` strokes at ``S`` times, control point counts varying (frozen).

    Attributes
    ----------
    counts : ndarray of shape (S, M) int64
        Control points of stroke ``m`` at time ``i``.
    degrees : ndarray of shape (M,) int64
    points : ndarray of shape (sum(counts), 3)
        Time-major, then stroke order.
    weights : ndarray of shape (sum(counts),)
    knots : ndarray of shape (sum over curves of counts + degree + 1,)
        Each curve's knots, same order.
    """

    counts: np.ndarray
    degrees: np.ndarray
    points: np.ndarray
    weights: np.ndarray
    knots: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.counts, dtype=np.int64)
        d = np.asarray(self.degrees, dtype=np.int64).reshape(-1)
        p = np.asarray(self.points, dtype=np.float64)
        w = np.asarray(self.weights, dtype=np.float64).reshape(-1)
        k = np.asarray(self.knots, dtype=np.float64).reshape(-1)
        if c.ndim != 2 or c.shape[1] != len(d):
            raise StrokeError(f"curve counts have shape {c.shape}, expected (S, {len(d)})")
        if np.any(c < d[None, :] + 1):
            raise StrokeError("a curve has fewer control points than its degree needs")
        total = int(c.sum())
        if p.shape != (total, 3) or w.shape != (total,) or k.shape != (total + int((d + 1).sum()) * len(c),):
            raise StrokeError(
                f"curve arrays do not add up: {total} control points in the counts, "
                f"points {p.shape}, weights {w.shape}, knots {k.shape}"
            )
        po = np.concatenate([[0], np.cumsum(c.reshape(-1))])
        ko = np.concatenate([[0], np.cumsum((c + d[None, :] + 1).reshape(-1))])
        for name, v in (
            ("counts", c),
            ("degrees", d),
            ("points", p),
            ("weights", w),
            ("knots", k),
            ("_po", po),
            ("_ko", ko),
        ):
            v.setflags(write=False)
            object.__setattr__(self, name, v)

    @property
    def shape(self) -> tuple:
        """``(S, M)``."""
        return self.counts.shape

    def curve(self, i: int, m: int) -> Curve:
        """``(points, weights, knots)`` of stroke ``m`` at time ``i``."""
        j = int(i) * self.counts.shape[1] + int(m)
        a, b = self._po[j], self._po[j + 1]
        return self.points[a:b], self.weights[a:b], self.knots[self._ko[j] : self._ko[j + 1]]

    def strokes_at(self, i: int, like) -> list:
        """The strokes ``like`` (same order) with their curves at time ``i``."""
        return [
            dataclasses.replace(s, points=p, weights=w, knots=k)
            for s, (p, w, k) in ((s, self.curve(i, m)) for m, s in enumerate(like))
        ]

    @classmethod
    def from_curves(cls, per_stroke, degrees) -> "CurveTrack":
        """From ``per_stroke[m][i] = (points, weights, knots)``."""
        m = len(per_stroke)
        s = len(per_stroke[0]) if m else 0
        pts, ws, ks = [], [], []
        counts = np.zeros((s, m), np.int64)
        for i in range(s):
            for j in range(m):
                p, w, k = per_stroke[j][i]
                counts[i, j] = len(p)
                pts.append(p)
                ws.append(w)
                ks.append(k)

        def cat(a, shape):
            return np.concatenate(a) if a else np.zeros(shape)

        return cls(counts, np.asarray(degrees, np.int64), cat(pts, (0, 3)), cat(ws, (0,)), cat(ks, (0,)))

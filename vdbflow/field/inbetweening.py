"""Two-key in-betweening: blend a forward and a backward advection so both keys are hit.

This module owns :func:`inbetween` and its result :class:`InBetween`.  The
control points of key A (time ``t_a``) are advected forward to ``t_b`` and the
same control points of key B (time ``t_b``) backward to ``t_a``; every
in-between is ``(1 - w) A(t) + w B(t)`` with a smooth weight ``w`` going from 0
at ``t_a`` to 1 at ``t_b``.  Each in-between therefore follows the 3D motion,
and the result equals key A at ``t_a`` and key B at ``t_b`` exactly.  The gap
``|A(t) - B(t)|`` before blending measures how far the artist's keys depart
from the 3D motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.errors import VdbflowError
from .options import Integration
from .sampling import as_points
from .sequence import MotionSequence, Trajectory, advect_sequence

__all__ = ["inbetween", "InBetween", "WEIGHTS"]


def _smoothstep(s):
    return s * s * (3.0 - 2.0 * s)


def _smootherstep(s):
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


#: blend weight name -> w(s) for s in [0, 1], w(0) = 0, w(1) = 1
WEIGHTS = {"linear": lambda s: s, "smoothstep": _smoothstep, "smootherstep": _smootherstep}


@dataclass(frozen=True, eq=False)
class InBetween:
    """The blended in-betweens of two keys (frozen).

    Attributes
    ----------
    times : ndarray of shape (S + 1,)
        From ``t_a`` to ``t_b``.
    xyz_ws : ndarray of shape (S + 1, N, 3)
        The blended control points; ``xyz_ws[0]`` is key A, ``xyz_ws[-1]`` key B.
    forward : Trajectory
        Key A advected forward (times ascending).
    backward : Trajectory
        Key B advected backward, reordered to ascending times.
    weights : ndarray of shape (S + 1,)
        The blend weight of the backward solution at each time.
    gap : ndarray of shape (S + 1, N)
        ``|forward - backward|`` per control point before blending (world units).
    max_gap : float
        The largest gap.
    max_gap_time : float
        When it occurs.
    """

    times: np.ndarray
    xyz_ws: np.ndarray
    forward: Trajectory
    backward: Trajectory
    weights: np.ndarray
    gap: np.ndarray
    max_gap: float
    max_gap_time: float

    def __post_init__(self) -> None:
        for k in ("times", "xyz_ws", "weights", "gap"):
            a = np.ascontiguousarray(getattr(self, k))
            a.setflags(write=False)
            object.__setattr__(self, k, a)


def inbetween(
    seq: MotionSequence,
    key_a,
    key_b,
    *,
    t_a: float,
    t_b: float,
    integration: Integration | None = None,
    window=None,
    weight: str = "smoothstep",
    progress: bool | None = None,
    advect=None,
    **options,
) -> InBetween:
    """In-betweens of two key drawings' control points that follow the 3D motion.

    Parameters
    ----------
    seq : MotionSequence
    key_a, key_b : ndarray of shape (N, 3)
        The same control points (same order) at key A and key B, world space.
    t_a, t_b : float
        The keys' times in seconds, ``t_a < t_b``.
    integration, window, progress, **options
        As for :func:`vdbflow.advect_sequence` (``options``: the fields of the
        :class:`~vdbflow.field.options.Integration` one by one).
    weight : {"smoothstep", "smootherstep", "linear"}
        The blend weight ``w(s)``, ``s = (t - t_a) / (t_b - t_a)``.
    advect : callable or None
        What carries the points, with :func:`vdbflow.advect_sequence`'s signature (its default);
        e.g. a :class:`vdbflow.app.distributed.DaskAdvect`.

    Returns
    -------
    InBetween
    """
    a = as_points(key_a, "key_a")
    b = as_points(key_b, "key_b")
    if a.shape != b.shape:
        raise VdbflowError(
            f"key_a has {len(a)} control points but key_b has {len(b)}; "
            "in-betweening needs the same points in both keys"
        )
    if weight not in WEIGHTS:
        raise VdbflowError(f"unknown blend weight {weight!r}; expected one of {tuple(WEIGHTS)}")
    try:
        t_a, t_b = float(t_a), float(t_b)
    except (TypeError, ValueError):
        raise VdbflowError(f"t_a and t_b must be numbers, got {t_a!r}, {t_b!r}") from None
    if not t_a < t_b:
        raise VdbflowError(f"key A must come before key B (t_a={t_a}, t_b={t_b})")
    kw = dict(integration=Integration.of(integration, **options), window=window, progress=progress)
    advect = advect_sequence if advect is None else advect
    fwd = advect(seq, a, t_a, t_b, **kw)
    bwd = advect(seq, b, t_b, t_a, **kw)
    times = fwd.times
    if bwd.times.shape != times.shape or not np.allclose(
        bwd.times[::-1], times, rtol=0, atol=1e-9 * max(1.0, abs(t_b - t_a))
    ):
        raise VdbflowError("internal: forward and backward step times differ")  # pragma: no cover
    back = Trajectory(times=times, xyz_ws=bwd.xyz_ws[::-1], inside=bwd.inside[::-1])
    s = np.clip((times - t_a) / (t_b - t_a), 0.0, 1.0)
    w = WEIGHTS[weight](s)
    w[0], w[-1] = 0.0, 1.0
    xa, xb = fwd.xyz_ws, back.xyz_ws
    blend = xa + (xb - xa) * w[:, None, None]
    blend[0] = a  # exactly the keys
    blend[-1] = b
    gap = np.linalg.norm(xa - xb, axis=2)
    if gap.size:
        r = np.unravel_index(int(np.argmax(gap)), gap.shape)
        max_gap, max_time = float(gap[r]), float(times[r[0]])
    else:
        max_gap, max_time = 0.0, float(t_a)
    return InBetween(
        times=times,
        xyz_ws=blend,
        forward=fwd,
        backward=back,
        weights=w,
        gap=gap,
        max_gap=max_gap,
        max_gap_time=max_time,
    )

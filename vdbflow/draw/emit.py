"""Emitted strokes: a trail made from its anchor's path, moved by the air, equal to the drawing at the key.

This module owns the pure-array part of emitted strokes (``docs/strokes.md``, *Emitted strokes*):

* :func:`trail_positions` -- the trail's samples at every output time, shape (S, M, 3), from the
  anchor's trajectory, the drawn (lifted) stroke, the key time, the trail's duration and the air;
* the air: :func:`world_air`, :func:`wind_air`, :func:`frame_air` (rigid with a moving frame such
  as the camera), callables ``move(xyz, tau, t)`` that carry what was emitted at ``tau`` to ``t``;
* :func:`drawn_at_ages` -- the drawn stroke at arc-length fractions from its anchor (its samples'
  material parameters and lifted positions);
* :func:`path_trail` / :func:`default_trail` -- the trail's duration at the key when the drawing does not
  give one, and :func:`follow_trail` -- then the duration at every time, which keeps the drawn length.

The trail at time ``t`` is ``M`` samples at age fractions ``s`` in [0, 1] (0 the anchor, 1 the
tail), emitted at ``tau = t - s T(t)`` (``T(t)`` the duration at ``t``, ``T`` its value at the key, the
drawn part's).  With ``a(tau)`` the anchor's position (interpolated between
its samples, ``tau`` clamped to them), ``d(f)`` the drawn stroke at arc fraction ``f`` from its
anchor and ``A(p, tau, t)`` the air:

* ``tau >= t_key``: ``A(a(tau), tau, t)`` (the path since the key);
* ``t_key - T <= tau < t_key`` (the drawn part, emitted before the key), ``f = (t_key - tau) / T``:
  after the key ``A(d(f), t_key, t)``; before it the blend of ``A(a(tau), tau, t)`` and
  ``A(d(f), t_key, t)`` with weight ``smoothstep((t - tau) / (t_key - tau))`` on the drawing;
* ``tau < t_key - T``: the path, shifted toward the drawing's tail: before the key the blend of
  ``A(a(tau), tau, t)`` and ``A(d(1) + a(tau) - a(t_key - T), t_key, t)`` with weight
  ``smoothstep((t - t_key + T) / T)``: 0 from ``T`` before the key on, equal to the drawn part's
  weight at its tail, so the trail has no jump there; after the key (where ``T(t)`` has grown faster
  than the time since the key) the shifted path moved by the air, as the drawn part is.

So the trail is the drawing at ``t_key``, the pure path more than ``T`` from the key, and
continuous in ``t`` and ``s``.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ..core.errors import StrokeError

__all__ = [
    "TRAIL_RANGE",
    "trail_positions",
    "follow_trail",
    "world_air",
    "wind_air",
    "frame_air",
    "air_for",
    "drawn_at_ages",
    "drawn_arc",
    "default_trail",
    "path_trail",
    "screen_speed",
    "smoothstep",
]

#: the range (seconds) a trail's default duration is clamped to
TRAIL_RANGE = (0.1, 2.0)

#: the air: ``move(xyz (..., 3), tau (...), t (...))`` -> where what was emitted at ``xyz`` at ``tau`` is at
#: ``t`` (..., 3); it may return ``xyz`` itself or an array it keeps (read-only or not): the trail never
#: writes into what it returns
Air = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def smoothstep(x):
    """``3 x^2 - 2 x^3`` of ``x`` clipped to [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# -- the air --------------------------------------------------------------------------------------


def _still(xyz, tau, t):
    return np.asarray(xyz, dtype=np.float64)


def world_air() -> Air:
    """Still air: what was emitted stays where it was (one function, which keeps nothing)."""
    return _still


def wind_air(wind) -> Air:
    """Air drifting at the world velocity ``wind`` (3,): ``p + wind (t - tau)``."""
    w = np.asarray(wind, dtype=np.float64).reshape(3)

    def move(xyz, tau, t):
        dt = np.asarray(t, dtype=np.float64) - np.asarray(tau, dtype=np.float64)
        return np.asarray(xyz, dtype=np.float64) + dt[..., None] * w

    return move


def frame_air(times, matrices) -> Air:
    """Air rigid with a moving frame (e.g. the camera): ``p(t) = F(t) F(tau)^-1 p``.

    Parameters
    ----------
    times : ndarray of shape (T,)
        Increasing seconds.
    matrices : ndarray of shape (T, 4, 4)
        The frame's local-to-world matrices (column vectors) at ``times``; between them the
        frame's coordinates of a point are interpolated linearly (exact for a frame that only
        translates at a steady speed between samples), outside them held.
    """
    ts = np.asarray(times, dtype=np.float64).reshape(-1)
    m = np.asarray(matrices, dtype=np.float64)
    if m.shape != (len(ts), 4, 4) or len(ts) == 0 or np.any(np.diff(ts) <= 0):
        raise StrokeError(f"a frame's air needs increasing times and (T, 4, 4) matrices, got {m.shape}")
    inv = np.linalg.inv(m)

    def at(mats, time):
        tt = np.asarray(time, dtype=np.float64)
        if len(ts) == 1:
            return np.broadcast_to(mats[0], tt.shape + (4, 4))
        i = np.clip(np.searchsorted(ts, tt, side="right") - 1, 0, len(ts) - 2)
        f = np.clip((tt - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)[..., None, None]
        return (1.0 - f) * mats[i] + f * mats[i + 1]

    def move(xyz, tau, t):
        p = np.asarray(xyz, dtype=np.float64)
        tau_b, t_b = np.broadcast_arrays(np.asarray(tau, np.float64), np.asarray(t, np.float64))
        g = at(inv, tau_b)
        q = np.einsum("...ij,...j->...i", g[..., :3, :3], p) + g[..., :3, 3]
        f = at(m, t_b)
        return np.einsum("...ij,...j->...i", f[..., :3, :3], q) + f[..., :3, 3]

    return move


def air_for(emission, camera_times=None, camera_matrices=None) -> Air:
    """The air of an :class:`~vdbflow.core.strokes.Emission`; ``"camera"`` needs the camera's
    camera-to-world matrices at some times (a still camera: the air is the world's)."""
    kind = emission.air_kind
    if kind == "wind":
        return wind_air(emission.wind)
    if kind == "camera":
        if camera_times is None:
            raise StrokeError("camera air needs the camera's matrices over time")
        return frame_air(camera_times, camera_matrices)
    return world_air()


# -- the drawn stroke, by age ---------------------------------------------------------------------


def drawn_arc(stroke2d, *, per_span: int = 64):
    """The drawing's arc-length table :func:`drawn_at_ages` reads: ``(u (P,), fractions (P,),
    length_px)``, material parameters ``per_span`` per knot span, the fraction of the drawn length
    up to each (0 to 1; even steps for a drawing of no length) and the length in pixels."""
    u_dense = stroke2d.sample_params(per_span)
    xy = stroke2d.evaluate(u_dense)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    length = float(arc[-1])
    if length > 0:
        frac = arc / length
    else:
        frac = np.linspace(0.0, 1.0, len(arc))
    return u_dense, frac, length


def drawn_at_ages(stroke2d, stroke, ages, end: str, *, per_span: int = 64, arc=None):
    """The drawn stroke at arc-length fractions ``ages`` from its anchor end.

    Parameters
    ----------
    stroke2d : Stroke2D
        The drawing (arc length is measured on it, in key-frame pixels).
    stroke : Stroke
        The same stroke lifted (same parameterisation).
    ages : ndarray of shape (M,)
        Fractions in [0, 1] of the drawn length from the anchor.
    end : {"start", "end"}
        The anchor end.
    arc : tuple or None
        ``drawn_arc(stroke2d, per_span=per_span)``, made once by a caller that asks several times.

    Returns
    -------
    u : ndarray of shape (M,)
        The material parameters at those fractions (decreasing for ``end == "end"``).
    xyz : ndarray of shape (M, 3)
        ``stroke.evaluate(u)``.
    length_px : float
        The drawn length in pixels.
    """
    s = np.asarray(ages, dtype=np.float64).reshape(-1)
    u_dense, frac, length = drawn_arc(stroke2d, per_span=per_span) if arc is None else arc
    if end == "start":
        u = np.interp(s, frac, u_dense)
    elif end == "end":
        u = np.interp(s, (1.0 - frac)[::-1], u_dense[::-1])
    else:
        raise StrokeError(f"emit must be 'start' or 'end', got {end!r}")
    return u, stroke.evaluate(u), length


def screen_speed(camera, xyz_ws, velocity_ws, width: float, height: float, *, h: float = 1e-3) -> float:
    """Pixels per second of a point at ``xyz_ws`` (3,) moving at ``velocity_ws`` (3,), projected by
    ``camera`` held still (a central difference over ``h`` seconds)."""
    p = np.asarray(xyz_ws, dtype=np.float64).reshape(1, 3)
    v = np.asarray(velocity_ws, dtype=np.float64).reshape(1, 3)
    a = np.asarray(camera.world_to_pixel(p - v * h, width, height)[0], dtype=np.float64).reshape(-1)[:2]
    b = np.asarray(camera.world_to_pixel(p + v * h, width, height)[0], dtype=np.float64).reshape(-1)[:2]
    return float(np.linalg.norm(b - a) / (2 * h))


def default_trail(length_px: float, speed_px: float, *, clamp=TRAIL_RANGE) -> tuple[float, str]:
    """The trail's duration: the drawn length over the anchor's screen speed relative to the air,
    clamped to ``clamp``; and a sentence saying how it was chosen."""
    lo, hi = clamp
    if not (speed_px > 0 and math.isfinite(speed_px)):
        return float(hi), f"the anchor does not move against the air at the key: {hi:g} s (the longest)"
    t = float(length_px) / float(speed_px)
    c = min(max(t, lo), hi)
    why = f"{length_px:.0f} px drawn / {speed_px:.0f} px/s = {t:.3g} s"
    if c != t:
        why += f", clamped to {c:g} s ({lo:g}-{hi:g} s)"
    return c, why


def path_trail(length_px: float, times, path_px, key_index: int, *, clamp=TRAIL_RANGE) -> tuple[float, str]:
    """The trail's duration from the anchor's own path: the time the anchor took, up to the key, to
    travel the drawn length on screen relative to the air (``path_px``: where what it emitted at each
    time is at the key, projected by the key's camera held still), clamped to ``clamp``.

    This is the drawn length over the anchor's *mean* screen speed along that stretch; the speed at the
    key alone is wrong for an emitter whose speed changes within the trail (a wing tip at the top of
    its stroke, nearly still, with the drawing covering a fast down-stroke).  Where the path before
    the key is shorter than the drawing (a key near the first frame), the stretch after the key serves,
    and where the whole path is shorter, its mean speed; an anchor that does not move gets the longest.

    Parameters
    ----------
    length_px : float
        The drawn stroke's length on screen.
    times : ndarray of shape (S,)
        Increasing seconds of the anchor's samples.
    path_px : ndarray of shape (S, 2)
        The anchor's path as described above, in pixels.
    key_index : int
        The key's sample.

    Returns
    -------
    trail : float
    why : str
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    q = np.asarray(path_px, dtype=np.float64).reshape(len(t), -1)[:, :2]
    k = int(key_index)
    L = float(length_px)
    step = np.linalg.norm(np.diff(q, axis=0), axis=1)
    step[~np.isfinite(step)] = 0.0

    def reach(lengths, durations):
        c = np.concatenate([[0.0], np.cumsum(lengths)])
        if len(c) < 2 or c[-1] < L:
            return None
        i = int(np.searchsorted(c, L))  # c[i-1] < L <= c[i]
        f = (L - c[i - 1]) / max(c[i] - c[i - 1], 1e-300)
        d = np.concatenate([[0.0], np.cumsum(durations)])
        return float(d[i - 1] + f * (d[i] - d[i - 1]))

    dt = np.diff(t)
    before = reach(step[:k][::-1], dt[:k][::-1])
    where = "before the key"
    if before is None:
        before = reach(step[k:], dt[k:])
        where = "after the key"
    if before is None:
        total, span = float(step.sum()), float(t[-1] - t[0])
        speed = total / span if span > 0 else 0.0
        where = "over the whole advected span"
    else:
        speed = L / before if before > 0 else math.inf
    trail, why = default_trail(L, speed, clamp=clamp)
    return trail, f"{why}, the anchor's mean screen speed {where}"


# -- the trail ------------------------------------------------------------------------------------


def _interp3(x, xp, fp):
    """``fp`` (P, 3) interpolated at ``x`` (any shape) over increasing ``xp`` (P,), per column: (..., 3)."""
    out = np.empty(np.shape(x) + (3,))
    for k in range(3):
        out[..., k] = np.interp(x, xp, fp[:, k])
    return out


def _trail(ta, xa, xd, fd, tau, tt, tk, Tk, move):
    """What the trail holds at times ``tt`` for emission times ``tau`` (same shape): (..., 3).

    Each part of the rule (the module docstring) is computed on its own points only: every value is
    elementwise, so a point's value does not depend on which others are asked with it."""
    tau_c = np.clip(tau, ta[0], ta[-1])
    at_tau = _interp3(tau_c, ta, xa)  # the emitter where each sample was emitted (the drawn tail's shift moves it too)
    path = move(at_tau, tau_c, tt)
    # written below where the other parts hold, each part's points read before they are written (the
    # parts do not overlap): with :func:`world_air`'s still air, ``at_tau`` itself (this function's own
    # array, which that air returns and does not keep); else a copy, never the air's own array (an air
    # may return its input and keep it, or freeze what it returns)
    out = at_tau if move is _still else np.array(path, dtype=np.float64, copy=True)
    # the drawn part, emitted before the key
    in_drawn = (tau >= tk - Tk) & (tau < tk)
    if np.any(in_drawn):
        tau_d, tt_d = tau[in_drawn], tt[in_drawn]
        f = np.clip((tk - tau_d) / Tk, 0.0, 1.0)
        d = move(_interp3(f, fd, xd), np.full_like(tau_d, tk), tt_d)
        w = np.ones(len(tau_d))
        before = tt_d < tk
        if np.any(before):
            with np.errstate(divide="ignore", invalid="ignore"):
                w[before] = smoothstep((tt_d[before] - tau_d[before]) / np.maximum(tk - tau_d[before], 1e-300))
        out[in_drawn] = (1.0 - w[:, None]) * path[in_drawn] + w[:, None] * d
    # before the drawn tail: the path shifted toward the drawing's tail (after the key, only when the
    # trail has grown longer than the drawn part: a duration that follows a slowing emitter)
    ext = tau < tk - Tk
    if np.any(ext):
        tail_key = float(np.clip(tk - Tk, ta[0], ta[-1]))
        shift = xd[-1] - _interp3(np.array(tail_key), ta, xa)
        tau_e, tt_e = tau[ext], tt[ext]
        de = move(at_tau[ext] + shift, np.full_like(tau_e, tk), tt_e)
        we = np.ones(len(tau_e))
        before = tt_e < tk
        if np.any(before):
            we[before] = smoothstep((tt_e[before] - (tk - Tk)) / Tk)
        out[ext] = (1.0 - we[:, None]) * path[ext] + we[:, None] * de
    return out


def _checked(anchor_times, anchor_xyz, drawn_xyz, drawn_ages):
    ta = np.asarray(anchor_times, dtype=np.float64).reshape(-1)
    xa = np.asarray(anchor_xyz, dtype=np.float64)
    xd = np.asarray(drawn_xyz, dtype=np.float64)
    fd = np.asarray(drawn_ages, dtype=np.float64).reshape(-1)
    if xa.shape != (len(ta), 3) or len(ta) == 0 or np.any(np.diff(ta) <= 0):
        raise StrokeError(f"the anchor needs increasing times and (A, 3) positions, got {xa.shape}")
    if xd.shape != (len(fd), 3) or len(fd) < 2 or np.any(np.diff(fd) < 0):
        raise StrokeError(f"the drawn stroke needs (P, 3) points at increasing fractions, got {xd.shape}")
    return ta, xa, xd, fd


def _positive(x, what="the trail's duration") -> float:
    x = float(x)
    if not (math.isfinite(x) and x > 0):
        raise StrokeError(f"{what} must be a positive number of seconds, got {x!r}")
    return x


def trail_positions(
    anchor_times,
    anchor_xyz,
    drawn_xyz,
    drawn_ages,
    ages,
    *,
    key_time: float,
    trail,
    key_trail: float | None = None,
    air: Air | None = None,
    times=None,
) -> np.ndarray:
    """The trail's samples at every output time (see the module docstring for the rule).

    Parameters
    ----------
    anchor_times : ndarray of shape (A,)
        Increasing seconds of the anchor's samples (its advected trajectory; it must include the key).
    anchor_xyz : ndarray of shape (A, 3)
        The anchor's world positions there.
    drawn_xyz : ndarray of shape (P, 3)
        The drawn stroke, lifted, at arc fractions ``drawn_ages`` from its anchor end.
    drawn_ages : ndarray of shape (P,)
        Increasing fractions, 0 (the anchor) to 1 (the tail).
    ages : ndarray of shape (M,)
        The trail's age fractions in [0, 1].
    key_time : float
        The key's time.
    trail : float or ndarray of shape (S,)
        The trail's duration ``T`` (seconds, > 0): one for every output time, or one per output time
        (:func:`follow_trail`, a duration that follows the emitter).
    key_trail : float or None
        The drawn part's duration: the drawing is what was emitted over ``key_trail`` seconds before
        the key (default: ``trail`` when it is one number, else its value at the output time nearest
        the key).
    air : callable or None
        ``move(xyz (..., 3), tau (...), t (...)) -> (..., 3)`` (:func:`world_air`, the default,
        :func:`wind_air`, :func:`frame_air`).
    times : ndarray of shape (S,) or None
        The output times (default ``anchor_times``).

    Returns
    -------
    ndarray of shape (S, M, 3)
        A view of an (M, S, 3) array (an age's samples at every time together).
    """
    ta, xa, xd, fd = _checked(anchor_times, anchor_xyz, drawn_xyz, drawn_ages)
    s = np.asarray(ages, dtype=np.float64).reshape(-1)
    t = ta if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    tr = np.asarray(trail, dtype=np.float64)
    if tr.ndim == 0:
        T = np.full(len(t), _positive(tr))
    elif tr.shape == (len(t),) and np.all(np.isfinite(tr) & (tr > 0)):
        T = tr.copy()
    else:
        raise StrokeError(f"the trail's duration must be positive seconds, one or one per output time, got {trail!r}")
    tk = float(key_time)
    Tk = _positive(T[int(np.argmin(np.abs(t - tk)))] if key_trail is None else key_trail, "the drawn part's duration")
    move = world_air() if air is None else air
    # computed age by age (elementwise: the same values in any order), so that the samples of one age at
    # every time are one block of memory: the refit takes them as the columns of one matrix
    tt = np.broadcast_to(t[None, :], (len(s), len(t)))
    tau = tt - s[:, None] * T[None, :]
    return _trail(ta, xa, xd, fd, tau, tt, tk, Tk, move).transpose(1, 0, 2)


def follow_trail(
    anchor_times,
    anchor_xyz,
    drawn_xyz,
    drawn_ages,
    *,
    key_time: float,
    key_trail: float,
    project,
    air: Air | None = None,
    times=None,
    step: float | None = None,
    clamp=TRAIL_RANGE,
    known_from: float | None = None,
    chunk: int = 256,
) -> np.ndarray:
    """A duration that follows the emitter: at each output time ``t``, how far back the trail keeps the
    drawn length on screen.

    ``T(t)`` is the time back from ``t`` over which what the trail holds (:func:`trail_positions` with
    ``key_trail``: the emitter's path moved by the air, the drawing near the key) is as long on screen,
    as the camera at ``t`` sees it, as the drawn part is at the key; clamped to ``clamp``.  At the key
    it is ``key_trail`` (the drawn part is the drawing), and more than ``T`` from the key it is the
    time the emitter took, relative to the air, to travel the drawn length on screen: a slowing
    emitter leaves a trail as long as the drawing, over a longer time.

    Parameters
    ----------
    anchor_times, anchor_xyz, drawn_xyz, drawn_ages, key_time, air, times
        As :func:`trail_positions`.
    key_trail : float
        The drawn part's duration (seconds).
    project : callable
        ``project(xyz (B, J, 3), t (B,)) -> (B, J, 2)`` pixels of world points as the camera at each
        time sees them.
    step : float or None
        The emission-time step the length is measured at (default the anchor's median step).
    clamp : (float, float)
        The range of the result (seconds).
    known_from : float or None
        The first emission time the anchor's path is known from (the cache's first sample; before it,
        ``anchor_times`` hold a guess).  Where following the emitter would reach back past it (before
        the key; after the key, past the drawn part too), ``T(t)`` grows no longer than
        ``max(key_trail, t - known_from)``: a guess is not followed, and the trail there is no longer
        than the key's ``T`` would make it.  ``T(t)`` stays continuous (the smaller of two continuous
        functions; both are ``key_trail`` at the key).
    chunk : int
        Output times measured together.  Each one's length is summed back from its anchor in blocks,
        only until it reaches the drawn length: the same sums, in the same order, as over the whole
        clamp, so the result does not depend on ``chunk`` or the blocks.

    Returns
    -------
    ndarray of shape (S,)
    """
    ta, xa, xd, fd = _checked(anchor_times, anchor_xyz, drawn_xyz, drawn_ages)
    t = ta if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    tk, Tk = float(key_time), _positive(key_trail, "the drawn part's duration")
    lo, hi = (float(v) for v in clamp)
    dt = float(step) if step else (float(np.median(np.diff(ta))) if len(ta) > 1 else Tk / 32)
    dt = min(dt, Tk / 8)
    back = np.arange(int(math.ceil(max(hi, Tk) / dt)) + 1) * dt  # (J,) seconds back
    move = world_air() if air is None else air

    def lengths(ts, j0, j1, carry):
        """The trail's length on screen from its anchor back to each of ``back[j0:j1]``, at times ``ts``
        (B,): (B, j1 - j0), each row summed in order along the trail (``carry`` (B,): the sums at ``j0 - 1``,
        whose point is asked again for the first segment), so a sum does not depend on the blocks."""
        js = np.arange(max(j0 - 1, 0), j1)
        # always 2 points or more a row (j1 > j0, and j0 - 1 asked again): a batched camera product
        # (CameraStack) gives such a block the bits the whole row's product gives it; a block of 1 point
        # may round otherwise (tests/test_emit.py pins both)
        tt = np.broadcast_to(ts[:, None], (len(ts), len(js)))
        xyz = _trail(ta, xa, xd, fd, tt - back[js][None, :], tt, tk, Tk, move)
        px = np.asarray(project(xyz, ts), dtype=np.float64)[..., :2]
        d = np.diff(px, axis=1)
        # np.linalg.norm(d, axis=2)'s arithmetic (the root of x x + y y), without its reduction over
        # an axis of two: the same bits, in half the time
        seg = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
        seg[~np.isfinite(seg)] = 0.0
        if j0 == 0:
            return np.concatenate([np.zeros((len(ts), 1)), np.cumsum(seg, axis=1)], axis=1)
        seg[:, 0] += carry
        return np.cumsum(seg, axis=1)

    # the drawn part's own length at the key, measured the same way: so that T(t_key) is key_trail
    L = float(np.interp(Tk, back, lengths(np.array([tk]), 0, len(back), None)[0]))
    out = np.full(len(t), hi)
    # the length reaches L near key_trail back: measured back in blocks, each row only until it has
    # (its sums are those of the whole row: the cost is the trail's own length, not the clamp's)
    # (T changes slowly: each chunk's first block reaches a little past the longest T of the chunk before)
    guess = Tk
    for a in range(0, len(t) if L > 0 else 0, chunk):
        rows = np.arange(a, min(a + chunk, len(t)))
        carry = np.zeros(len(rows))
        j0, j1 = 0, min(len(back), int(math.ceil(1.1 * guess / dt)) + 2)
        more = max(4, (j1 + 3) // 4)
        while len(rows) and j0 < len(back):
            c = lengths(t[rows], j0, j1, carry)
            done = c[:, -1] >= L
            if np.any(done):
                cd = c[done]
                j = np.sum(cd < L, axis=1)  # the first sum >= L (they increase): c[j-1] < L <= c[j]
                prev = np.where(j > 0, cd[np.arange(len(cd)), np.maximum(j - 1, 0)], carry[done])
                now = cd[np.arange(len(cd)), j]
                f = (L - prev) / np.maximum(now - prev, 1e-300)
                g = j0 + j  # >= 1: c[0] = 0 < L
                out[rows[done]] = back[g - 1] + f * (back[g] - back[g - 1])
            rows, carry = rows[~done], c[~done, -1]
            j0, j1, more = j1, min(len(back), j1 + more), 2 * more
        found = out[a : a + chunk][out[a : a + chunk] < hi]
        guess = float(found.max()) if len(found) else guess
    out = np.clip(out, lo, hi)
    if known_from is not None:
        g = np.where(t < tk, float(known_from), min(float(known_from), tk - Tk))
        out = np.minimum(out, np.maximum(Tk, t - g))
    return out

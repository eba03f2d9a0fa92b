"""Runge-Kutta point integrators through sparse velocity grids.

This module owns the fused numba kernels that carry points through one grid
(static field) or through a pair of neighbouring substep grids blended in
time, and the public :func:`advect_points`.

The schemes are those of OpenVDB's ``tools::VelocityIntegrator``:

=====  ==========================================================================
order  update of ``x`` over a step ``h`` (``k_i`` = velocity at the stage)
=====  ==========================================================================
1      Euler: ``x + h k1``
2      midpoint: ``k2 = v(x + h/2 k1)``; ``x + h k2``
3      Kutta: ``k2 = v(x + h/2 k1)``, ``k3 = v(x + h (2 k2 - k1))``;
       ``x + h/6 (k1 + 4 k2 + k3)``
4      classic: ``k2 = v(x + h/2 k1)``, ``k3 = v(x + h/2 k2)``, ``k4 = v(x + h k3)``;
       ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)``
=====  ==========================================================================

Stages sit at times ``t``, ``t + h/2`` and ``t + h``; in a time-varying field
the velocity at a stage blends the two neighbouring substep grids linearly.
Velocity is in world units per second; the kernels work in index space and
convert each sampled velocity with the inverse linear part of the transform.
Positions are float64 throughout (OpenVDB keeps them in the grid's float32).
"""

from __future__ import annotations

import numba
import numpy as np

from ..core.errors import VdbflowError
from ..core.grid import SparseGrid
from ..core.limits import check_allocation
from .sampling import as_points, method_code, sample3c, sampler_index

__all__ = ["advect_points", "ORDERS"]

ORDERS = (1, 2, 3, 4)


@numba.njit(cache=True, inline="always")
def _velocity(fa, fb, x, y, z, alpha, method, M, cka, cba, ckb, cbb):
    """Index-space velocity at (x, y, z) of ``(1 - alpha) A + alpha B``, whether a
    contributing grid had an active corner, and the two grids' leaf caches."""
    vx = 0.0
    vy = 0.0
    vz = 0.0
    ins = False
    for which in range(2):
        wgt = 1.0 - alpha if which == 0 else alpha
        if wgt > 0.0:
            f = fa if which == 0 else fb
            ck = cka if which == 0 else ckb
            cb = cba if which == 0 else cbb
            sx, sy, sz, si, ck, cb = sample3c(f, x, y, z, method, ck, cb)
            if which == 0:
                cka = ck
                cba = cb
            else:
                ckb = ck
                cbb = cb
            vx += wgt * sx
            vy += wgt * sy
            vz += wgt * sz
            ins = ins or si
    return (M[0, 0] * vx + M[0, 1] * vy + M[0, 2] * vz,
            M[1, 0] * vx + M[1, 1] * vy + M[1, 2] * vz,
            M[2, 0] * vx + M[2, 1] * vy + M[2, 2] * vz, ins, cka, cba, ckb, cbb)


@numba.njit(cache=True, inline="always")
def _alpha(tau, ta, tb, hold):
    if hold >= 0.0:
        return hold
    if tb == ta:
        return 0.0
    a = (tau - ta) / (tb - ta)
    return min(max(a, 0.0), 1.0)


@numba.njit(cache=True, inline="always")
def _stage_c(order, st):
    # stage times as fractions of the step
    if st == 0:
        return 0.0
    if order == 4 and st == 3 or order == 3 and st == 2:
        return 1.0
    return 0.5


@numba.njit(cache=True, inline="always")
def _stage_b(order, st):
    # weights of the stage velocities in the update
    if order == 1:
        return 1.0
    if order == 2:
        return 0.0 if st == 0 else 1.0
    if order == 3:
        return 4.0 / 6.0 if st == 1 else 1.0 / 6.0
    return 2.0 / 6.0 if st == 1 or st == 2 else 1.0 / 6.0


@numba.njit(cache=True, inline="always")
def _rk_step(fa, fb, x, y, z, t, h, ta, tb, hold, order, method, M, cka, cba, ckb, cbb):
    """One step of the scheme ``order`` from (x, y, z) at time t; returns the new
    position, whether the first stage found an active voxel, and the leaf caches."""
    px = x
    py = y
    pz = z
    sx = 0.0
    sy = 0.0
    sz = 0.0
    k1x = 0.0
    k1y = 0.0
    k1z = 0.0
    ins = False
    for st in range(order):
        a = _alpha(t + _stage_c(order, st) * h, ta, tb, hold)
        kx, ky, kz, si, cka, cba, ckb, cbb = _velocity(fa, fb, px, py, pz, a, method, M, cka, cba, ckb, cbb)
        b = _stage_b(order, st)
        sx += b * kx
        sy += b * ky
        sz += b * kz
        if st == 0:
            ins = si
            k1x = kx
            k1y = ky
            k1z = kz
        # the next stage's position
        if order == 3 and st == 1:
            px = x + h * (2.0 * kx - k1x)
            py = y + h * (2.0 * ky - k1y)
            pz = z + h * (2.0 * kz - k1z)
        else:
            c = 1.0 if (order == 4 and st == 2) else 0.5
            px = x + c * h * kx
            py = y + c * h * ky
            pz = z + c * h * kz
    return x + h * sx, y + h * sy, z + h * sz, ins, cka, cba, ckb, cbb


@numba.njit(cache=True, parallel=True)
def advect_kernel(fa, fb, xyz_is, t0, h, steps, ta, tb, hold, order, method, M, A,
                  anchor_is, anchor_ws, traj_ws, inside, s0):
    """Advance ``xyz_is`` (N, 3, index space, in place) by ``steps`` steps of ``h``
    from time ``t0`` through the blend of ``fa`` (time ``ta``) and ``fb`` (``tb``).

    ``hold >= 0`` fixes the blend weight (0 = A only).  When ``traj_ws`` has rows,
    the world position after step ``s`` goes to ``traj_ws[s0 + s + 1]`` and the
    first-stage inside flag of step ``s`` to ``inside[s0 + s]``.  World positions
    are ``anchor_ws + A (x_is - anchor_is)`` (``A`` the linear part of the
    transform), so a point that does not move keeps its world position exactly.
    """
    record = traj_ws.shape[0] > 0
    for n in numba.prange(xyz_is.shape[0]):
        x = xyz_is[n, 0]
        y = xyz_is[n, 1]
        z = xyz_is[n, 2]
        cka = np.int64(-2)  # empty leaf caches
        cba = np.int64(0)
        ckb = np.int64(-2)
        cbb = np.int64(0)
        for s in range(steps):
            x, y, z, ins, cka, cba, ckb, cbb = _rk_step(fa, fb, x, y, z, t0 + s * h, h, ta, tb, hold, order,
                                                        method, M, cka, cba, ckb, cbb)
            if record:
                r = s0 + s + 1
                dx = x - anchor_is[n, 0]
                dy = y - anchor_is[n, 1]
                dz = z - anchor_is[n, 2]
                traj_ws[r, n, 0] = anchor_ws[n, 0] + A[0, 0] * dx + A[0, 1] * dy + A[0, 2] * dz
                traj_ws[r, n, 1] = anchor_ws[n, 1] + A[1, 0] * dx + A[1, 1] * dy + A[1, 2] * dz
                traj_ws[r, n, 2] = anchor_ws[n, 2] + A[2, 0] * dx + A[2, 1] * dy + A[2, 2] * dz
                inside[s0 + s, n] = ins
        xyz_is[n, 0] = x
        xyz_is[n, 1] = y
        xyz_is[n, 2] = z


@numba.njit(cache=True, parallel=True)
def inside_kernel(fa, fb, xyz_is, alpha, method, M, out):
    """Whether each point of ``xyz_is`` sees an active voxel in the blend at ``alpha``."""
    for n in numba.prange(xyz_is.shape[0]):
        _, _, _, ins, _, _, _, _ = _velocity(fa, fb, xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], alpha, method, M,
                                             np.int64(-2), np.int64(0), np.int64(-2), np.int64(0))
        out[n] = ins


_NO_TRAJ = np.zeros((0, 0, 3))
_NO_INSIDE = np.zeros((0, 0), np.bool_)


def check_order(order) -> int:
    if order not in ORDERS or isinstance(order, bool):
        raise VdbflowError(f"order must be one of {ORDERS} (Euler, RK2, RK3, RK4), got {order!r}")
    return int(order)


def velocity_field(grid: SparseGrid):
    """The kernel field tuple of a velocity grid (vec3s / vec3d), validated."""
    if not isinstance(grid, SparseGrid):
        raise VdbflowError(f"a velocity field must be a vdbflow.SparseGrid, got {type(grid).__name__}")
    if grid.components != 3:
        raise VdbflowError(f"velocity grid {grid.name!r} holds {grid.value_type} values, not 3-vectors")
    return sampler_index(grid).field


def advect_points(field: SparseGrid, xyz_ws, dt: float, steps: int, *, order: int = 4,
                  method: str = "trilinear") -> np.ndarray:
    """Carry points through one static velocity grid.

    Parameters
    ----------
    field : SparseGrid
        A vec3s or vec3d grid of world-space velocity (world units per second).
    xyz_ws : ndarray of shape (N, 3)
        Start positions in world space.
    dt : float
        Time step in seconds (negative integrates backward).
    steps : int
        Number of steps (>= 0).
    order : {1, 2, 3, 4}
        Euler, midpoint RK2, RK3 or RK4 (OpenVDB's ``VelocityIntegrator`` schemes).
    method : {"trilinear", "active"}
        Sampling method (see :func:`vdbflow.sample`); ``"trilinear"`` matches
        OpenVDB's ``tools::PointAdvect``.

    Returns
    -------
    ndarray of shape (N, 3), float64
        The positions after ``steps`` steps, world space.
    """
    order = check_order(order)
    code = method_code(method)
    f = velocity_field(field)
    pts = as_points(xyz_ws)
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise VdbflowError(f"dt must be a number, got {dt!r}") from None
    if not np.isfinite(dt):
        raise VdbflowError(f"dt must be finite, got {dt}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 0:
        raise VdbflowError(f"steps must be a non-negative integer, got {steps!r}")
    check_allocation(pts.nbytes * 2, f"advecting {len(pts)} points")
    if not (len(pts) and steps and dt != 0.0):
        return pts.copy()
    tr = field.transform
    start_is = np.ascontiguousarray(tr.world_to_index(pts))
    xyz_is = start_is.copy()
    A = np.ascontiguousarray(tr.linear)
    M = np.ascontiguousarray(np.linalg.inv(A))
    advect_kernel(f, f, xyz_is, 0.0, dt, int(steps), 0.0, 0.0, 0.0, order, code, M, A,
                  start_is, pts, _NO_TRAJ, _NO_INSIDE, 0)
    return to_world(pts, start_is, xyz_is, A)


def to_world(anchor_ws: np.ndarray, anchor_is: np.ndarray, xyz_is: np.ndarray, A: np.ndarray) -> np.ndarray:
    """World positions of index positions, as displacements from an anchor (exact when unmoved)."""
    return anchor_ws + (xyz_is - anchor_is) @ A.T

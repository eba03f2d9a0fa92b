"""Runge-Kutta point integrators through sparse velocity grids.

This module owns the schemes as data (:data:`TABLEAUX`, Butcher tableaux), the
argument groups the kernels take, and the public :func:`advect_points`; the fused
numba kernels that carry points through one grid (static field) or through a pair
of neighbouring substep grids blended in time live in :mod:`._kernels`.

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

from dataclasses import dataclass

import numpy as np

from ..core.arrays import frozen
from ..core.errors import VdbflowError
from ..core.grid import SparseGrid
from ..core.limits import check_allocation
from ._kernels import Clock, FrameMaps, Record, Scheme, Space, advect_kernel, advect_static_kernel
from ._kernels import STAGGERED
from .sampling import as_points, method_code, sampler_index

__all__ = ["advect_points", "ORDERS", "TABLEAUX", "Tableau"]


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge-Kutta scheme as its Butcher tableau: stage ``i`` samples at
    ``x + h sum_j a[i][j] k_j``, time ``t + c[i] h``; the step is ``x + h sum_i b[i] k_i``."""

    name: str
    a: tuple
    b: tuple
    c: tuple

    @property
    def stages(self) -> int:
        return len(self.b)


#: order -> scheme (OpenVDB's ``tools::VelocityIntegrator``; the table in the module docstring)
TABLEAUX = {
    1: Tableau("Euler", a=((),), b=(1.0,), c=(0.0,)),
    2: Tableau("midpoint", a=((), (0.5,)), b=(0.0, 1.0), c=(0.0, 0.5)),
    3: Tableau("Kutta", a=((), (0.5,), (-1.0, 2.0)), b=(1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0), c=(0.0, 0.5, 1.0)),
    4: Tableau(
        "classic RK4",
        a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
        b=(1.0 / 6.0, 2.0 / 6.0, 2.0 / 6.0, 1.0 / 6.0),
        c=(0.0, 0.5, 0.5, 1.0),
    ),
}

ORDERS = tuple(TABLEAUX)


def _packed(t: Tableau) -> tuple:
    A = np.zeros((4, 4))
    for i, row in enumerate(t.a):
        A[i, : len(row)] = row
    B = np.zeros(4)
    B[: t.stages] = t.b
    C = np.zeros(4)
    C[: t.stages] = t.c
    return frozen(A), frozen(B), frozen(C), t.stages


_PACKED = {order: _packed(t) for order, t in TABLEAUX.items()}


def scheme(order: int, method: int) -> Scheme:
    """The kernel's :class:`~._kernels.Scheme` of an RK order and a sampling method code."""
    A, B, C, stages = _PACKED[order]
    return Scheme(A, B, C, stages, int(method))


def clock(t0: float, h: float, steps: int, ta: float, tb: float, hold: float) -> Clock:
    """The kernel's :class:`~._kernels.Clock` (typed once, so the kernel compiles once)."""
    return Clock(float(t0), float(h), int(steps), float(ta), float(tb), float(hold))


def space(to_world: np.ndarray) -> Space:
    """The kernel's :class:`~._kernels.Space` of a transform's linear part."""
    A = np.ascontiguousarray(to_world, dtype=np.float64)
    return Space(np.ascontiguousarray(np.linalg.inv(A)), A)


def record(anchor_is, anchor_ws, traj_ws, inside, s0: int) -> Record:
    """The kernel's :class:`~._kernels.Record` (trajectory rows from ``s0``)."""
    return Record(anchor_is, anchor_ws, traj_ws, inside, int(s0))


def frame_maps(maps: np.ndarray, outside_world: bool) -> FrameMaps:
    """The kernel's :class:`~._kernels.FrameMaps` of a moving frame: ``maps`` (steps, stages, 33)
    from :func:`vdbflow.field.frames.stage_maps`."""
    m = np.ascontiguousarray(maps, dtype=np.float64)
    if m.ndim != 3 or m.shape[2] != 33:
        raise VdbflowError(f"frame maps must have shape (steps, stages, 33), got {m.shape}")
    return FrameMaps(True, m, bool(outside_world))


#: the world frame: the kernel's usual path (the maps are not read)
NO_FRAME = FrameMaps(False, np.zeros((1, 4, 33)), False)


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


def advect_points(
    field: SparseGrid, xyz_ws, dt: float, steps: int, *, order: int = 4, method: str = "trilinear"
) -> np.ndarray:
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
        OpenVDB's ``tools::PointAdvect``. A ``staggered`` grid is sampled as
        ``PointAdvect<..., true>`` does (``StaggeredBoxSampler``).

    Returns
    -------
    ndarray of shape (N, 3), float64
        The positions after ``steps`` steps, world space.
    """
    order = check_order(order)
    code = method_code(method)
    f = velocity_field(field)
    if field.grid_class == "staggered":
        code |= STAGGERED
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
    sp = space(tr.linear)
    advect(
        (f, f),
        xyz_is,
        clock(0.0, dt, steps, 0.0, 0.0, 0.0),
        scheme(order, code),
        sp,
        record(start_is, pts, _NO_TRAJ, _NO_INSIDE, 0),
        NO_FRAME,
    )
    return to_world(pts, start_is, xyz_is, sp.to_world)


def advect(fields: tuple, xyz_is: np.ndarray, clk: Clock, rk: Scheme, sp: Space, rec: Record, frame: FrameMaps):
    """Run the point kernel of one call (arguments as :func:`~._kernels.advect_kernel`), chosen
    once per call: the static kernel when one field is held fixed (``clk.hold`` 0 or 1) in the
    world frame, so its hot loop has no time blend and no frame branches; else the full one."""
    if not frame.framed and clk.hold in (0.0, 1.0):
        advect_static_kernel(fields[0] if clk.hold == 0.0 else fields[1], xyz_is, clk, rk, sp, rec)
    else:
        advect_kernel(fields, xyz_is, clk, rk, sp, rec, frame)


def to_world(anchor_ws: np.ndarray, anchor_is: np.ndarray, xyz_is: np.ndarray, A: np.ndarray) -> np.ndarray:
    """World positions of index positions, as displacements from an anchor (exact when unmoved)."""
    return anchor_ws + (xyz_is - anchor_is) @ A.T

"""Velocity-based averaging dilation of a sparse velocity set (thesis §4.1.4, §4.2.4).

Owns the halo rule: each iteration activates the 6-neighbour (face) shell of
the active set, and each newly activated voxel gets the *mean of its active
6-neighbours* -- the neighbours that were active before that iteration.  Halo
voxels stay active even where the mean is exactly zero.  The default count,
:func:`dilation_iterations`, is ``1 + ceil(max|v| * dt / H)``: enough shells
that a point moving at the fastest speed for one substep stays inside the
active region.

Every iteration visits only the voxels added by the previous one (the
*frontier*; all voxels for the first): a voxel that was not yet active can
only have active neighbours in the latest frontier, so the means are complete.
Cost is proportional to the voxels touched, never to the bounding box.
"""

from __future__ import annotations

import math

import numpy as np

from ._kernels import _shell
from .voxels import VoxelTable

_STEPS = np.array([1 << 42, -(1 << 42), 1 << 21, -(1 << 21), 1, -1], dtype=np.int64)


def dilation_iterations(max_speed: float, dt: float, voxel_size: float) -> int:
    """``1 + ceil(max_speed * dt / voxel_size)`` (speed in world units/s, dt in s)."""
    x = float(max_speed) * float(dt) / float(voxel_size)
    if not math.isfinite(x) or x < 0:
        raise ValueError(f"bad dilation inputs: speed {max_speed}, dt {dt}, voxel size {voxel_size}")
    # a tiny tolerance keeps an exact multiple (e.g. 1.0000000000000002) from adding a shell
    return 1 + int(math.ceil(x - 1e-9))


def dilate(table: VoxelTable, iterations: int) -> int:
    """Grow ``table`` by ``iterations`` averaging shells in place.

    The halo voxels' ``dist2`` entries are reused as neighbour counts (their
    distance to the surface has no meaning).

    Parameters
    ----------
    table : VoxelTable
        Active voxels with their values; on return also the halo.
    iterations : int
        Number of 6-neighbour shells (0 leaves the table as it is).

    Returns
    -------
    int
        The number of voxels afterwards.
    """
    iterations = int(iterations)
    if iterations < 0:
        raise ValueError("dilation iterations must be >= 0")
    lo, hi = 0, table.n
    table.gen[:hi] = 0
    for g in range(1, iterations + 1):
        if hi == lo:
            break
        # a shell is usually about as large as the frontier; grow (and redo the shell) only if not
        table.reserve(table.n + 2 * (hi - lo))
        lo, hi = table.n, table.insert_with(_shell, lo, hi, _STEPS, tail=(g,))
    return table.n

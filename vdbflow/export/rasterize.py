"""Band rasterization of moving triangles into a :class:`~vdbflow.export.voxels.VoxelTable`.

Owns the geometric core of the export: every voxel whose centre lies within
``band`` voxels of a triangle gets the velocity of the *closest point on the
surface*, interpolated barycentrically from the triangle's vertex velocities.
Where several triangles (of one mesh or of several) are within reach, the
nearest one in 3D wins, so a wing in front of a body keeps its own velocity.
Optionally the inside of closed meshes is filled too (:func:`fill_interior`):
along each index-space ``k`` column, an even-odd ray parity finds the inside
spans, and each interior voxel gets the velocity interpolated linearly along
the column between the entry and exit points (exact for rigid motion).

All inputs are in index space (``xyz_is = transform.world_to_index(xyz_ws)``),
so a voxel centre is an integer position.  Cost is proportional to the voxels
near each triangle (and, with the interior, to the interior voxels).
"""

from __future__ import annotations

import math

import numpy as np

from ._kernels import _band_kernel, _fill_kernel, _hits, _key, _rebuild, closest_point_barycentric  # noqa: F401
from .voxels import VoxelTable, find


def surface_area(points_is: np.ndarray, triangles: np.ndarray) -> float:
    """Total area of the triangles (index-space units squared)."""
    if not len(triangles):
        return 0.0
    a, b, c = (points_is[triangles[:, m]] for m in range(3))
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def estimate_voxels(area_is: float, *, band: float, dilation: int = 0, triangles: int = 0) -> int:
    """A rough count of the voxels a band of ``band`` voxels plus ``dilation`` shells will hold.

    Used to size tables and to refuse, before allocating, a voxel size that
    would exceed the memory cap.
    """
    return int(area_is * (2.0 * band + 1.0 + 2.0 * dilation) * 1.25) + 8 * int(triangles) + 4096


def rasterize_band(table: VoxelTable, points_is: np.ndarray, velocities: np.ndarray,
                   triangles: np.ndarray, *, band: float = 2.0, reserve: bool = True) -> int:
    """Add the band voxels of a triangle mesh to ``table`` (nearest surface wins).

    Parameters
    ----------
    table : VoxelTable
        Receives the voxels; existing voxels are overwritten where a triangle is nearer.
    points_is : ndarray of shape (N, 3)
        Vertex positions in index space (float64).
    velocities : ndarray of shape (N, 3)
        Vertex velocities (world units per second, float64).
    triangles : ndarray of shape (T, 3)
        Vertex indices; a degenerate triangle (repeated index) rasterizes a segment or a point.
    band : float, keyword-only
        Radius in voxels (distance from the voxel centre to the surface).
    reserve : bool, keyword-only
        Size an empty table from the surface area first (else it only grows on demand).

    Returns
    -------
    int
        The number of voxels in the table afterwards.
    """
    pts = np.ascontiguousarray(points_is, dtype=np.float64)
    vel = np.ascontiguousarray(velocities, dtype=np.float64)
    tris = np.ascontiguousarray(triangles, dtype=np.int64)
    band = float(band)
    start = table.n
    if start == 0 and reserve:
        table.reserve(estimate_voxels(surface_area(pts, tris), band=band, triangles=len(tris)))
    while True:
        n = _band_kernel(pts, vel, tris, band, table.slot_keys, table.slot_idx, table.bits,
                         table.keys, table.values, table.dist2, table.gen, start, table.capacity)
        if n >= 0:
            table.n = n
            return n
        # out of room: the partial insertions are discarded and the pass redone larger
        keep = start
        table.n = keep
        _rebuild(table.slot_keys, table.slot_idx, table.bits, table.keys, keep)
        table.reserve(table.capacity * 2)


# -- interior --------------------------------------------------------------------------



def fill_interior(table: VoxelTable, points_is: np.ndarray, velocities: np.ndarray,
                  triangles: np.ndarray) -> int:
    """Add the voxels inside one closed triangle mesh not yet in ``table``.

    Parameters
    ----------
    table : VoxelTable
        Already holding the band (band voxels keep their values).
    points_is, velocities : ndarray of shape (N, 3)
        Index-space positions and velocities of the vertices.
    triangles : ndarray of shape (T, 3)
        A closed (watertight) mesh; orientation does not matter (even-odd rule).

    Returns
    -------
    int
        The number of voxels in the table afterwards.
    """
    pts = np.ascontiguousarray(points_is, dtype=np.float64)
    vel = np.ascontiguousarray(velocities, dtype=np.float64)
    tris = np.ascontiguousarray(triangles, dtype=np.int64)
    empty_i = np.empty(0, np.int64)
    empty_f = np.empty(0, np.float64)
    nh = _hits(pts, vel, tris, True, empty_i, empty_f, np.empty((0, 3)))
    from ..limits import check_allocation

    check_allocation(nh * 48, f"interior ray hits ({nh})")
    col = np.empty(nh, np.int64)
    zs = np.empty(nh, np.float64)
    vs = np.empty((nh, 3), np.float64)
    _hits(pts, vel, tris, False, col, zs, vs)
    order = np.lexsort((zs, col)).astype(np.int64)
    start = table.n
    # interior volume estimate: the spans' lengths
    while True:
        n = _fill_kernel(order, col, zs, vs, table.slot_keys, table.slot_idx, table.bits,
                         table.keys, table.values, table.dist2, table.gen, start, table.capacity)
        if n >= 0:
            table.n = n
            return n
        table.n = start
        _rebuild(table.slot_keys, table.slot_idx, table.bits, table.keys, start)
        table.reserve(table.capacity * 2)


def find_voxel(table: VoxelTable, ijk) -> int:
    """Dense index of voxel ``ijk`` in ``table`` or -1 (for tests and tools)."""
    i, j, k = (int(x) for x in ijk)
    return int(find(table.slot_keys, table.slot_idx, table.bits, int(_key(i, j, k))))

"""Band rasterization of moving triangles into a :class:`~vdbflow.export.voxels.VoxelTable`.

Owns the geometric core of the export: every voxel whose centre lies within
``band`` voxels of a triangle gets the velocity of the *closest point on the
surface*, interpolated barycentrically from the triangle's vertex velocities.
Where several triangles (of one mesh or of several) are within reach, the
nearest one in 3D wins, so a wing in front of a body keeps its own velocity.
The surface is taken as its features -- faces, edges, vertices
(:class:`MeshTopology`) -- each of whose reach is enumerated exactly, so the
work is close to the number of band voxels (see ``_kernels._band_features_kernel``).
Optionally the inside of closed meshes is filled too (:func:`fill_interior`):
along each index-space ``k`` column, an even-odd ray parity finds the inside
spans, and each interior voxel gets the velocity interpolated linearly along
the column between the entry and exit points (exact for rigid motion).

All inputs are in index space (``xyz_is = transform.world_to_index(xyz_ws)``),
so a voxel centre is an integer position.  Cost is close to proportional to the
band voxels (and, with the interior, to the interior voxels).
"""

from __future__ import annotations

import numpy as np

from ._kernels import (  # noqa: F401
    _band_features_kernel,
    _face_gradient_terms,
    _fill_kernel,
    _hits,
    _key,
    _rebuild,
    _vertex_gradient_means,
    closest_point_barycentric,
)
from .voxels import VoxelTable, find


class MeshTopology:
    """The features of a triangle mesh, fixed while its points move.

    Attributes
    ----------
    edges : ndarray of shape (E, 2)
        Unique undirected edges (sorted vertex pairs; zero-length index pairs left out).
    opposite : ndarray of shape (E, 2)
        Third vertex of (up to) two faces on each edge, -1 where there is none.
    vertices : ndarray of shape (V,)
        The vertices used by the triangles, sorted.
    neighbour_ptr : ndarray of shape (V + 1,), neighbours : ndarray
        ``neighbours[neighbour_ptr[m]:neighbour_ptr[m + 1]]`` are the edge neighbours of ``vertices[m]``.
    """

    def __init__(self, triangles: np.ndarray):
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(t)
        e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
        third = np.concatenate([t[:, 2], t[:, 0], t[:, 1]])
        e.sort(axis=1)
        keep = e[:, 0] != e[:, 1]
        e, third = e[keep], third[keep]
        if len(e):
            edges, inv = np.unique(e, axis=0, return_inverse=True)
            inv = np.asarray(inv).reshape(-1)
        else:
            edges, inv = np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
        opp = np.full((len(edges), 2), -1, np.int64)
        order = np.argsort(inv, kind="stable")
        si = inv[order]
        if len(si):
            first = np.ones(len(si), bool)
            first[1:] = si[1:] != si[:-1]
            start = np.maximum.accumulate(np.where(first, np.arange(len(si)), 0))
            rank = np.arange(len(si)) - start
            ok = rank < 2
            opp[si[ok], rank[ok]] = third[order][ok]
        verts = np.unique(t)
        both = np.concatenate([edges, edges[:, ::-1]]) if len(edges) else np.zeros((0, 2), np.int64)
        both = both[np.lexsort((both[:, 1], both[:, 0]))]
        ends = np.append(verts, verts[-1] + 1) if len(verts) else np.zeros(1, np.int64)
        self.edges = np.ascontiguousarray(edges, dtype=np.int64)
        self.opposite = opp
        self.vertices = verts.astype(np.int64)
        self.neighbour_ptr = np.searchsorted(both[:, 0], ends).astype(np.int64)
        self.neighbours = np.ascontiguousarray(both[:, 1], dtype=np.int64)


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


def _mesh_arrays(points_is, velocities, triangles):
    """``(points (N, 3) float64, velocities (N, 3) float64, triangles int64)``, C-contiguous, as the
    kernels take them."""
    return (
        np.ascontiguousarray(points_is, dtype=np.float64),
        np.ascontiguousarray(velocities, dtype=np.float64),
        np.ascontiguousarray(triangles, dtype=np.int64),
    )


def velocity_gradients(points_is: np.ndarray, velocities: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-vertex velocity gradients (N, 3, 3), ``d velocity / d index position``.

    Each face's gradient ``J`` maps its edges to their velocity differences
    (``J e = dv``) and its normal ``n`` to the in-plane vector ``w`` with
    ``w . e = -n . dv`` for both edges (``w . n = 0``): the normal's own
    derivative under a locally rigid motion (``J`` skew on the normal), the
    only one the vertex motion leaves open.  A vertex takes the area-weighted
    mean of its faces' gradients; a vertex of degenerate faces only gets zero.
    """
    p, v, t = _mesh_arrays(points_is, velocities, triangles)
    t = t.reshape(-1, 3)
    grad = np.zeros((len(p), 3, 3))
    if not len(t):
        return grad
    # J = [dv1 dv2 w] [e1 e2 n]^-1 per face (the inverse's rows (e2 x n, n x e1, e1 x e2) / det written
    # out: a batched LAPACK inverse of many 3x3 matrices is far slower on a busy machine); the faces'
    # terms and the vertices' means are loops (_kernels), the products numpy's matmul
    D, R = np.empty((len(t), 3, 3)), np.empty((len(t), 3, 3))
    area2, kept = np.empty(len(t)), np.empty(len(t), np.int64)
    m = _face_gradient_terms(p, v, t, D, R, area2, kept)
    J = D[:m] @ R[:m]
    _vertex_gradient_means(t, kept[:m], J, area2[:m], grad)
    return grad


def rasterize_band(
    table: VoxelTable,
    points_is: np.ndarray,
    velocities: np.ndarray,
    triangles: np.ndarray,
    *,
    band: float = 2.0,
    reserve: bool = True,
    topology: MeshTopology | None = None,
    extension: str = "nearest",
) -> int:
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
    topology : MeshTopology, keyword-only
        The triangles' features, if already known (they do not change with the points).
    extension : {"nearest", "linear"}, keyword-only
        ``"nearest"``: a voxel holds the velocity of its closest surface point.
        ``"linear"``: that velocity plus the surface's velocity gradient times the
        offset from the closest point to the voxel centre (:func:`velocity_gradients`),
        so trilinear sampling at the surface reproduces a locally affine motion.

    Returns
    -------
    int
        The number of voxels in the table afterwards.
    """
    pts, vel, tris = _mesh_arrays(points_is, velocities, triangles)
    band = float(band)
    start = table.n
    if start == 0 and reserve:
        table.reserve(estimate_voxels(surface_area(pts, tris), band=band, triangles=len(tris)))
    topo = topology if topology is not None else MeshTopology(tris)
    if topo.triangles.shape != tris.shape:
        raise ValueError("topology was built for other triangles")
    if len(pts) and len(tris) and (tris.min() < 0 or tris.max() >= len(pts)):
        raise ValueError(f"triangle indices outside 0..{len(pts) - 1}")
    if extension == "linear":
        grad = velocity_gradients(pts, vel, tris)
    elif extension == "nearest":
        grad = np.zeros((0, 3, 3))
    else:
        raise ValueError(f"unknown band velocity extension {extension!r}")
    # out of room, the partial insertions are discarded and the pass redone larger (VoxelTable.insert_with)
    return table.insert_with(
        _band_features_kernel,
        pts,
        vel,
        grad,
        tris,
        topo.edges,
        topo.opposite,
        topo.vertices,
        topo.neighbour_ptr,
        topo.neighbours,
        band,
    )


# -- interior --------------------------------------------------------------------------


def fill_interior(table: VoxelTable, points_is: np.ndarray, velocities: np.ndarray, triangles: np.ndarray) -> int:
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
    pts, vel, tris = _mesh_arrays(points_is, velocities, triangles)
    empty_i = np.empty(0, np.int64)
    empty_f = np.empty(0, np.float64)
    nh = _hits(pts, vel, tris, True, empty_i, empty_f, np.empty((0, 3)))
    from ..core.limits import check_allocation

    check_allocation(nh * 48, f"interior ray hits ({nh})")
    col = np.empty(nh, np.int64)
    zs = np.empty(nh, np.float64)
    vs = np.empty((nh, 3), np.float64)
    _hits(pts, vel, tris, False, col, zs, vs)
    order = np.lexsort((zs, col)).astype(np.int64)
    return table.insert_with(_fill_kernel, order, col, zs, vs)


def find_voxel(table: VoxelTable, ijk) -> int:
    """Dense index of voxel ``ijk`` in ``table`` or -1 (for tests and tools)."""
    i, j, k = (int(x) for x in ijk)
    return int(find(table.slot_keys, table.slot_idx, table.bits, int(_key(i, j, k))))

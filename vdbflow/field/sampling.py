"""Trilinear sampling on a SparseGrid's leaf atlas; the public function is ``vdbflow.sample``.

This module owns

* the per-grid lookup structure (:class:`SamplerIndex`): an open-addressing
  hash table from packed leaf keys (:func:`vdbflow.core.grid.leaf_keys`) to leaf
  atlas rows, plus one table per active-tile size; it is built once per grid
  and cached (grids are frozen);
* the public :func:`sample` (its numba point kernels live in :mod:`._kernels`,
  beside the integrators that inline them);

Two methods:

``"trilinear"``
    OpenVDB's ``BoxSampler`` in index space: the eight voxels around the point
    contribute their stored values whether active or not (an inactive voxel of
    a leaf gives the leaf's stored inactive value, a voxel without leaf or tile
    gives the background, an active tile gives its value everywhere it covers).
    The interpolation is done in OpenVDB's order (along z, then y, then x), in
    float64 (OpenVDB works in the value type; the two agree to its precision).
``"active"``
    The weights are renormalised over the active corners only, so that a point
    at the edge of the (dilated) active region keeps the velocity of the region
    instead of being pulled toward the background.  Where no corner is active
    the trilinear value is returned.

Both report, per point, whether any of the eight corners was active (OpenVDB's
``BoxSampler::sample`` return value).
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np

from ..core.errors import SequenceError, VdbflowError
from ..core.grid import SparseGrid
from ..core.arrays import readonly_view
from ..core.limits import check_allocation
from ._kernels import EMPTY, PAD, STAGGERED, build_table, first_non_finite, pad_leaves, sample1_many, sample3_many

__all__ = ["sample", "SamplerIndex", "sampler_index", "METHODS", "check_finite"]

#: method name -> kernel code
METHODS = {"trilinear": 0, "active": 1}


# ----------------------------------------------------------------------------------------
# the per-grid index
# ----------------------------------------------------------------------------------------
def _table_size(n: int) -> int:
    size = 16
    while size < 2 * n:
        size *= 2
    return size


@dataclass(frozen=True, eq=False)
class SamplerIndex:
    """The lookup structure of one grid, in the form the numba kernels take.

    ``field`` is the tuple ``(table, values (L*729, C), active (L*729,), extra (T+1, C))``:
    ``table`` (int64) holds a header (number of levels, ``L*729``, the background
    row, then shift / offset / mask per level) and the open-addressing slots
    (key, code) of each level, a code being a leaf (>= 0) or ``-(tile + 1)``;
    ``extra`` holds the tile values and, last, the background.  ``values`` and
    ``active`` are the padded leaf atlas: each leaf's 9^3 block holds its 8^3 voxels
    and, on the +1 faces, the values and active states the sampler reads there (a
    neighbour leaf's voxel, a tile's value or the background), so a cell whose lower
    corner is a leaf voxel is read from one block at fixed strides.  A value row
    ``r < L*729`` is a leaf block's row, else ``extra[r - L*729]``.
    """

    field: tuple
    components: int
    nbytes: int


#: the lookup tables of the last grids without tiles indexed, by their leaf origins' bytes
_tables: dict = {}
_TABLES = 4


def _build_table(name: str, levels: dict, L: int, T: int) -> np.ndarray:
    """The lookup table of grid ``name``'s leaves and tiles (``levels``: shift -> (coords, codes))."""
    from ..core.grid import leaf_keys

    used = [(shift, levels[shift]) for shift in sorted(levels) if levels[shift][0] or shift == 3]
    header = 3 + 3 * len(used)
    sizes_l = [_table_size(sum(len(c) for c in coords)) for _s, (coords, _v) in used]
    total = header + 2 * sum(sizes_l)
    check_allocation(total * 8, f"the sampler index of grid {name!r}")
    table = np.full(total, EMPTY, np.int64)
    table[0] = len(used)
    table[1] = L * PAD
    table[2] = L * PAD + T
    off = header
    for lv, ((shift, (coords, codes)), size) in enumerate(zip(used, sizes_l)):
        table[3 + 3 * lv : 6 + 3 * lv] = (shift, off, size - 1)
        if coords:
            c = np.concatenate(coords)
            build_table(leaf_keys(c), np.concatenate(codes).astype(np.int64), table, off, size)
        off += 2 * size
    return table


def _leaf_table(name: str, leaf_origins: np.ndarray, levels: dict | None = None) -> np.ndarray:
    """The lookup table of a grid without tiles, leaf ``n`` at ``leaf_origins[n]``: the last few
    are kept (the history window's grids of consecutive intervals mostly hold the same leaves)."""
    org = np.ascontiguousarray(leaf_origins, dtype=np.int64)
    memo_key = org.tobytes()
    with _cache_lock:
        table = _tables.get(memo_key)
    if table is None:
        if levels is None:
            levels = {3: ([org >> 3], [np.arange(len(org), dtype=np.int64)]) if len(org) else ([], [])}
        table = _build_table(name, levels, len(org), 0)
        with _cache_lock:
            if len(_tables) >= _TABLES:
                _tables.pop(next(iter(_tables)))
            _tables[memo_key] = readonly_view(table)
    return table


def atlas_field(name: str, leaf_origins: np.ndarray, pvals: np.ndarray, pmask: np.ndarray, background) -> tuple:
    """The kernel field tuple (:attr:`SamplerIndex.field`) of a grid without tiles whose padded atlas
    ``pvals`` (L*PAD, C) / ``pmask`` (L*PAD,) its caller filled (leaf ``n`` at ``leaf_origins[n]``,
    the faces as :func:`~vdbflow.field._kernels.pad_leaves` fills them), with ``background`` (C,)."""
    table = _leaf_table(name, leaf_origins)
    extra = np.asarray(background, dtype=pvals.dtype).reshape(1, pvals.shape[1])
    return tuple(readonly_view(a) for a in (table, pvals, pmask, extra))


def _build_index(grid: SparseGrid) -> SamplerIndex:
    comps = grid.components
    dt = grid.dtype
    vdt = dt if dt in (np.float32, np.float64) else np.dtype(np.float64)
    L = grid.leaf_count
    T = grid.tile_count
    values = np.asarray(grid.leaf_values, dtype=vdt).reshape(L * 512, comps)
    active = np.ascontiguousarray(grid.leaf_masks.reshape(L * 512))
    extra = np.concatenate(
        [
            np.asarray(grid.tile_values, dtype=vdt).reshape(T, comps),
            np.asarray(grid.background, dtype=vdt).reshape(1, comps),
        ]
    )
    # levels: shift 3 holds leaves and 8-voxel tiles; larger tiles get one level per size
    sizes = grid.tile_sizes.astype(np.int64)
    levels: dict[int, tuple[list, list]] = {3: ([], [])}
    if L:
        levels[3][0].append(grid.leaf_origins.astype(np.int64) >> 3)
        levels[3][1].append(np.arange(L, dtype=np.int64))
    for s in np.unique(sizes):
        shift = int(s).bit_length() - 1
        if (1 << shift) != s or shift < 3:
            raise VdbflowError(f"grid {grid.name!r}: tile size {int(s)} is not a power of two >= 8")
        rows = np.nonzero(sizes == s)[0]
        levels.setdefault(shift, ([], []))
        levels[shift][0].append(grid.tile_origins[rows].astype(np.int64) >> shift)
        levels[shift][1].append(-(rows.astype(np.int64) + 1))
    # a grid without tiles has the table of its leaf origins: the last few are kept (the history
    # window's grids of consecutive intervals mostly hold the same leaves)
    if T:
        table = _build_table(grid.name, levels, L, T)
    else:
        table = _leaf_table(grid.name, grid.leaf_origins, levels)
    check_allocation(L * PAD * (comps * np.dtype(vdt).itemsize + 1), f"the sampler atlas of grid {grid.name!r}")
    pvals = np.empty((L * PAD, comps), vdt)
    pmask = np.empty(L * PAD, np.bool_)
    if L:
        origins = np.ascontiguousarray(grid.leaf_origins, dtype=np.int64)
        pad_leaves(table, np.ascontiguousarray(values), active, extra, origins, pvals, pmask)
    field = tuple(readonly_view(a) for a in (table, pvals, pmask, extra))
    nbytes = table.nbytes + extra.nbytes + pvals.nbytes + pmask.nbytes
    return SamplerIndex(field=field, components=comps, nbytes=nbytes)


_cache: "weakref.WeakKeyDictionary[SparseGrid, SamplerIndex]" = weakref.WeakKeyDictionary()
_cache_lock = threading.Lock()


def sampler_index(grid: SparseGrid) -> SamplerIndex:
    """The (cached) :class:`SamplerIndex` of ``grid``."""
    if not isinstance(grid, SparseGrid):
        raise VdbflowError(f"expected a vdbflow.SparseGrid, got {type(grid).__name__}")
    with _cache_lock:
        idx = _cache.get(grid)
    if idx is None:
        if grid.components not in (1, 3):
            raise VdbflowError(f"grid {grid.name!r}: cannot sample {grid.value_type} values")
        idx = _build_index(grid)
        with _cache_lock:
            _cache[grid] = idx
    return idx


def check_finite(grid: SparseGrid, where: str) -> None:
    """Refuse a grid holding a NaN or infinite value (leaf voxels, tiles or background).

    The sampler reads stored values of inactive voxels too, so every stored
    value is checked; one pass without allocation (numba).  ``where`` names the
    grid's file in the error.

    Raises
    ------
    SequenceError
        Naming ``where``, the grid and the first bad voxel (index ``(i, j, k)``).
    """
    if not np.issubdtype(grid.dtype, np.floating):
        return
    comps = grid.components
    lv = grid.leaf_values
    bad = first_non_finite(lv.reshape(-1)) if lv.size else -1
    if bad >= 0:
        leaf, rest = divmod(bad // comps, 512)
        x, y, z = rest >> 6, (rest >> 3) & 7, rest & 7
        ijk = tuple(int(v) for v in grid.leaf_origins[leaf] + (x, y, z))
        value = lv.reshape(len(lv), 512, comps)[leaf, rest]
        state = "active" if grid.leaf_masks.reshape(len(lv), 512)[leaf, rest] else "inactive"
        raise SequenceError(
            f"{where}: grid {grid.name!r} holds a non-finite value {value.tolist()} at "
            f"{state} voxel {ijk}; a velocity must be finite (re-export the cache)"
        )
    tv = grid.tile_values
    bad = first_non_finite(np.ascontiguousarray(tv).reshape(-1)) if tv.size else -1
    if bad >= 0:
        t = bad // comps
        raise SequenceError(
            f"{where}: grid {grid.name!r} holds a non-finite value in the active tile at "
            f"{tuple(int(v) for v in grid.tile_origins[t])}; a velocity must be finite"
        )
    if not np.all(np.isfinite(grid.background)):
        raise SequenceError(
            f"{where}: grid {grid.name!r} has a non-finite background {np.asarray(grid.background).tolist()}"
        )


def method_code(method: str) -> int:
    """The kernel code of a sampling method name (raises on an unknown one)."""
    try:
        return METHODS[method]
    except (KeyError, TypeError):
        raise VdbflowError(f"unknown sampling method {method!r}; expected one of {tuple(METHODS)}") from None


def as_points(xyz, what: str = "xyz_ws") -> np.ndarray:
    """Validate and convert points to a C-contiguous float64 (N, 3) array."""
    p = np.asarray(xyz)
    if p.ndim != 2 or p.shape[1] != 3:
        raise VdbflowError(f"{what} must have shape (N, 3), got {p.shape}")
    if not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
        raise VdbflowError(f"{what} must be numeric, got dtype {p.dtype}")
    p = np.ascontiguousarray(p, dtype=np.float64)
    if not np.all(np.isfinite(p)):
        raise VdbflowError(f"{what} contains non-finite coordinates (NaN or infinity)")
    return p


def sample(grid: SparseGrid, xyz_ws, *, method: str = "trilinear"):
    """Sample ``grid`` at world-space points.

    Parameters
    ----------
    grid : SparseGrid
        A scalar (float, double, int) or 3-vector (vec3s, vec3d) grid.
    xyz_ws : ndarray of shape (N, 3)
        World-space positions.
    method : {"trilinear", "active"}
        ``"trilinear"`` is OpenVDB's ``BoxSampler``; ``"active"`` renormalises
        the weights over the active corners (see the module docstring).

    Returns
    -------
    values : ndarray of shape (N, 3) or (N,), float64
        The sampled values, in the grid's units (not converted to index space).
    inside : ndarray of shape (N,), bool
        True where at least one of the eight corners is active.

    A 3-vector grid of class ``staggered`` (MAC: component c stored at the face centre half a voxel
    below the voxel centre along c) is sampled as OpenVDB's ``StaggeredBoxSampler`` does: component c
    trilinearly at the index position + 0.5 along c.
    """
    code = method_code(method)
    pts = as_points(xyz_ws)
    idx = sampler_index(grid)
    if grid.grid_class == "staggered" and idx.components == 3:
        code |= STAGGERED
    n = len(pts)
    check_allocation(n * (8 * idx.components + 1 + 24), f"sampling {n} points")
    xyz_is = grid.transform.world_to_index(pts)
    inside = np.zeros(n, np.bool_)
    if idx.components == 3:
        out = np.empty((n, 3))
        if n:
            sample3_many(idx.field, np.ascontiguousarray(xyz_is), code, out, inside)
    else:
        out = np.empty(n)
        if n:
            sample1_many(idx.field, np.ascontiguousarray(xyz_is), code, out, inside)
    return out, inside

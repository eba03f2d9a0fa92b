"""Trilinear sampling of a :class:`~vdbflow.grid.SparseGrid` on its leaf atlas.

This module owns

* the per-grid lookup structure (:class:`SamplerIndex`): an open-addressing
  hash table from packed leaf keys (:func:`vdbflow.grid.leaf_keys`) to leaf
  atlas rows, plus one table per active-tile size; it is built once per grid
  and cached (grids are frozen);
* the numba point kernels (:func:`sample3`, :func:`sample1`) that the
  integrators inline;
* the public :func:`sample`.

Two methods:

``"trilinear"``
    OpenVDB's ``BoxSampler`` in index space: the eight voxels around the point
    contribute their stored values whether active or not (an inactive voxel of
    a leaf gives the leaf's stored inactive value, a voxel without leaf or tile
    gives the background, an active tile gives its value everywhere it covers).
    The weighted sum is formed in float64 (OpenVDB forms the same sum as nested
    lerps in the value type; the two agree to the value type's precision).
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

import numba
import numpy as np

from .errors import VdbflowError
from .grid import SparseGrid
from .limits import check_allocation

__all__ = ["sample", "SamplerIndex", "sampler_index", "METHODS"]

#: method name -> kernel code
METHODS = {"trilinear": 0, "active": 1}

_EMPTY = np.int64(-1)
_HASH_MUL = np.int64(-7046029254386353131)  # 0x9E3779B97F4A7C15 as a signed 64-bit integer
_BIAS = 1 << 20
_LIMIT = float(1 << 23) - 16.0  # index coordinates beyond this are outside every grid


# ----------------------------------------------------------------------------------------
# hash tables
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _pack(i, j, k, shift):
    return ((((i >> shift) + _BIAS) << 42) | (((j >> shift) + _BIAS) << 21)
            | ((k >> shift) + _BIAS))


@numba.njit(cache=True, inline="always")
def _slot(key, mask):
    return ((key * _HASH_MUL) >> 24) & mask


@numba.njit(cache=True)
def _build_table(keys, values, hkeys, hvals):
    mask = len(hkeys) - 1
    for n in range(len(keys)):
        key = keys[n]
        s = _slot(key, mask)
        while hkeys[s] != _EMPTY and hkeys[s] != key:
            s = (s + 1) & mask
        hkeys[s] = key
        hvals[s] = values[n]


@numba.njit(cache=True, inline="always")
def _find(hkeys, hvals, off, mask, key):
    s = _slot(key, mask)
    while True:
        k = hkeys[off + s]
        if k == key:
            return hvals[off + s]
        if k == _EMPTY:
            return -2147483647
        s = (s + 1) & mask


@numba.njit(cache=True, inline="always")
def _lookup(f, i, j, k):
    """Where voxel (i, j, k) lives: (kind, index) with kind 0 = background,
    1 = leaf voxel (index into the flattened atlas), 2 = tile (tile row)."""
    hkeys, hvals, shifts, offs, masks = f[0], f[1], f[2], f[3], f[4]
    for lv in range(len(shifts)):
        s = shifts[lv]
        r = _find(hkeys, hvals, offs[lv], masks[lv], _pack(i, j, k, s))
        if r != -2147483647:
            if r >= 0:
                return 1, r * 512 + (i & 7) * 64 + (j & 7) * 8 + (k & 7)
            return 2, -r - 1
    return 0, 0


# ----------------------------------------------------------------------------------------
# point kernels
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _corner3(f, kind, o):
    if kind == 1:
        return f[5][o, 0], f[5][o, 1], f[5][o, 2], f[6][o]
    if kind == 2:
        return f[7][o, 0], f[7][o, 1], f[7][o, 2], True
    return f[8][0], f[8][1], f[8][2], False


@numba.njit(cache=True)
def sample3(f, x, y, z, method):
    """Sample a 3-component field tuple at index position (x, y, z).

    Returns ``(vx, vy, vz, inside)`` in the grid's value units (float64).
    """
    if not (abs(x) < _LIMIT and abs(y) < _LIMIT and abs(z) < _LIMIT):
        return float(f[8][0]), float(f[8][1]), float(f[8][2]), False
    fx = np.floor(x)
    fy = np.floor(y)
    fz = np.floor(z)
    i0 = np.int64(fx)
    j0 = np.int64(fy)
    k0 = np.int64(fz)
    u = x - fx
    v = y - fy
    w = z - fz
    kind, base = _lookup(f, i0, j0, k0)
    one_leaf = kind == 1 and (i0 & 7) != 7 and (j0 & 7) != 7 and (k0 & 7) != 7
    tx = 0.0
    ty = 0.0
    tz = 0.0
    ax = 0.0
    ay = 0.0
    az = 0.0
    wsum = 0.0
    inside = False
    for a in range(2):
        wa = u if a else 1.0 - u
        for b in range(2):
            wb = wa * (v if b else 1.0 - v)
            for c in range(2):
                wt = wb * (w if c else 1.0 - w)
                if one_leaf:
                    kd = 1
                    o = base + a * 64 + b * 8 + c
                elif a == 0 and b == 0 and c == 0:
                    kd = kind
                    o = base
                else:
                    kd, o = _lookup(f, i0 + a, j0 + b, k0 + c)
                cx, cy, cz, act = _corner3(f, kd, o)
                tx += wt * cx
                ty += wt * cy
                tz += wt * cz
                if act:
                    inside = True
                    wsum += wt
                    ax += wt * cx
                    ay += wt * cy
                    az += wt * cz
    if method == 1 and wsum > 0.0:
        return ax / wsum, ay / wsum, az / wsum, True
    return tx, ty, tz, inside


@numba.njit(cache=True, inline="always")
def _corner1(f, kind, o):
    if kind == 1:
        return f[5][o, 0], f[6][o]
    if kind == 2:
        return f[7][o, 0], True
    return f[8][0], False


@numba.njit(cache=True)
def sample1(f, x, y, z, method):
    """Sample a scalar field tuple at index position (x, y, z): ``(value, inside)``."""
    if not (abs(x) < _LIMIT and abs(y) < _LIMIT and abs(z) < _LIMIT):
        return float(f[8][0]), False
    fx = np.floor(x)
    fy = np.floor(y)
    fz = np.floor(z)
    i0 = np.int64(fx)
    j0 = np.int64(fy)
    k0 = np.int64(fz)
    u = x - fx
    v = y - fy
    w = z - fz
    t = 0.0
    s = 0.0
    wsum = 0.0
    inside = False
    for a in range(2):
        wa = u if a else 1.0 - u
        for b in range(2):
            wb = wa * (v if b else 1.0 - v)
            for c in range(2):
                wt = wb * (w if c else 1.0 - w)
                kd, o = _lookup(f, i0 + a, j0 + b, k0 + c)
                cv, act = _corner1(f, kd, o)
                t += wt * cv
                if act:
                    inside = True
                    wsum += wt
                    s += wt * cv
    if method == 1 and wsum > 0.0:
        return s / wsum, True
    return t, inside


@numba.njit(cache=True, parallel=True)
def _sample3_many(f, xyz_is, method, out, inside):
    for n in numba.prange(xyz_is.shape[0]):
        vx, vy, vz, ins = sample3(f, xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], method)
        out[n, 0] = vx
        out[n, 1] = vy
        out[n, 2] = vz
        inside[n] = ins


@numba.njit(cache=True, parallel=True)
def _sample1_many(f, xyz_is, method, out, inside):
    for n in numba.prange(xyz_is.shape[0]):
        val, ins = sample1(f, xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], method)
        out[n] = val
        inside[n] = ins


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

    ``field`` is the tuple ``(hkeys, hvals, shifts, offsets, masks, values (L*512, C),
    active (L*512,), tile_values (T, C), background (C,))``; ``hvals`` holds a leaf row
    (>= 0) or ``-(tile + 1)`` for a tile.
    """

    field: tuple
    components: int
    nbytes: int


def _readonly(a: np.ndarray) -> np.ndarray:
    # one array type per dtype for numba (read-only, C-contiguous) keeps compilations few
    a = np.ascontiguousarray(a).view()
    a.setflags(write=False)
    return a


def _build_index(grid: SparseGrid) -> SamplerIndex:
    comps = grid.components
    dt = grid.dtype
    vdt = dt if dt in (np.float32, np.float64) else np.dtype(np.float64)
    L = grid.leaf_count
    T = grid.tile_count
    values = np.asarray(grid.leaf_values, dtype=vdt).reshape(L * 512, comps)
    active = grid.leaf_masks.reshape(L * 512)
    tvals = np.asarray(grid.tile_values, dtype=vdt).reshape(T, comps)
    bg = np.asarray(grid.background, dtype=vdt).reshape(comps)
    if L == 0:  # keep the kernels' array shapes non-empty-safe
        values = np.zeros((0, comps), vdt)
        active = np.zeros(0, np.bool_)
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
    shifts, offs, masks, tables = [], [], [], []
    total = 0
    for shift in sorted(levels):
        coords, vals = levels[shift]
        if not coords and shift != 3:
            continue
        c = np.concatenate(coords) if coords else np.zeros((0, 3), np.int64)
        v = np.concatenate(vals) if vals else np.zeros(0, np.int64)
        size = _table_size(len(c))
        shifts.append(shift)
        offs.append(total)
        masks.append(size - 1)
        tables.append((c, v, size))
        total += size
    check_allocation(total * 12, f"the sampler index of grid {grid.name!r}")
    hkeys = np.full(total, _EMPTY, np.int64)
    hvals = np.zeros(total, np.int32)
    for (c, v, size), off in zip(tables, offs):
        if len(c):
            from .grid import leaf_keys

            keys = leaf_keys(c)
            _build_table(keys, v.astype(np.int32), hkeys[off:off + size], hvals[off:off + size])
    field = tuple(_readonly(a) for a in (
        hkeys, hvals, np.array(shifts, np.int64), np.array(offs, np.int64),
        np.array(masks, np.int64), values, active, tvals, bg))
    nbytes = hkeys.nbytes + hvals.nbytes
    if values.base is None or vdt != dt:
        nbytes += values.nbytes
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
    return np.ascontiguousarray(p, dtype=np.float64)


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
    """
    code = method_code(method)
    pts = as_points(xyz_ws)
    idx = sampler_index(grid)
    n = len(pts)
    check_allocation(n * (8 * idx.components + 1 + 24), f"sampling {n} points")
    xyz_is = grid.transform.world_to_index(pts)
    inside = np.zeros(n, np.bool_)
    if idx.components == 3:
        out = np.empty((n, 3))
        if n:
            _sample3_many(idx.field, np.ascontiguousarray(xyz_is), code, out, inside)
    else:
        out = np.empty(n)
        if n:
            _sample1_many(idx.field, np.ascontiguousarray(xyz_is), code, out, inside)
    return out, inside

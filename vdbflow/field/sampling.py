"""Trilinear sampling on a SparseGrid's leaf atlas; the public function is ``vdbflow.sample``.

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

import numba
import numpy as np

from ..core.errors import SequenceError, VdbflowError
from ..core.grid import SparseGrid
from ..core.limits import check_allocation

__all__ = ["sample", "SamplerIndex", "sampler_index", "METHODS", "check_finite"]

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
def _build_table(keys, codes, table, off, size):
    mask = size - 1
    for n in range(len(keys)):
        key = keys[n]
        s = _slot(key, mask)
        while table[off + 2 * s] != _EMPTY and table[off + 2 * s] != key:
            s = (s + 1) & mask
        table[off + 2 * s] = key
        table[off + 2 * s + 1] = codes[n]


@numba.njit(cache=True, inline="always")
def _lookup(table, i, j, k):
    """The value row of voxel (i, j, k): a leaf voxel's row in the atlas, or
    ``tile_base + t`` for active tile t, or the background row ``tile_base + T``."""
    nl = table[0]
    tile_base = table[1]
    for lv in range(nl):
        h = 3 + 3 * lv
        shift = table[h]
        off = table[h + 1]
        mask = table[h + 2]
        key = _pack(i, j, k, shift)
        s = _slot(key, mask)
        while True:
            kk = table[off + 2 * s]
            if kk == key:
                code = table[off + 2 * s + 1]
                if code >= 0:
                    return code * 512 + (i & 7) * 64 + (j & 7) * 8 + (k & 7)
                return tile_base - code - 1
            if kk == _EMPTY:
                break
            s = (s + 1) & mask
    return table[2]


# ----------------------------------------------------------------------------------------
# point kernels
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _lerp(a, b, w):
    return a + (b - a) * w


@numba.njit(cache=True, inline="always")
def _tri(c000, c001, c010, c011, c100, c101, c110, c111, u, v, w):
    # OpenVDB's BoxSampler order: along z, then y, then x
    return _lerp(_lerp(_lerp(c000, c001, w), _lerp(c010, c011, w), v),
                 _lerp(_lerp(c100, c101, w), _lerp(c110, c111, w), v), u)


@numba.njit(cache=True, inline="always")
def _renorm(m, u, v, w):
    """Weights of the eight corners restricted to the active ones (bit n of ``m``
    is corner n in the order 000 001 010 011 100 101 110 111), and their sum."""
    w0 = (1.0 - u) * (1.0 - v) * (1.0 - w) if m & 1 else 0.0
    w1 = (1.0 - u) * (1.0 - v) * w if m & 2 else 0.0
    w2 = (1.0 - u) * v * (1.0 - w) if m & 4 else 0.0
    w3 = (1.0 - u) * v * w if m & 8 else 0.0
    w4 = u * (1.0 - v) * (1.0 - w) if m & 16 else 0.0
    w5 = u * (1.0 - v) * w if m & 32 else 0.0
    w6 = u * v * (1.0 - w) if m & 64 else 0.0
    w7 = u * v * w if m & 128 else 0.0
    return w0, w1, w2, w3, w4, w5, w6, w7, w0 + w1 + w2 + w3 + w4 + w5 + w6 + w7


@numba.njit(cache=True, inline="always")
def _row3(vals, amask, extra, tile_base, r):
    if r < tile_base:
        return np.float64(vals[r, 0]), np.float64(vals[r, 1]), np.float64(vals[r, 2]), amask[r]
    e = r - tile_base
    return (np.float64(extra[e, 0]), np.float64(extra[e, 1]), np.float64(extra[e, 2]),
            e < extra.shape[0] - 1)


@numba.njit(cache=True, inline="always")
def sample3(f, x, y, z, method):
    """Sample a 3-component field tuple at index position (x, y, z).

    Returns ``(vx, vy, vz, inside)`` in the grid's value units (float64).
    """
    vx, vy, vz, ins, _, _ = sample3c(f, x, y, z, method, np.int64(-2), np.int64(0))
    return vx, vy, vz, ins


@numba.njit(cache=True, inline="always")
def _cell(x, y, z):
    """The cell of index position (x, y, z): its lower corner (int64) and the fractions in it."""
    fx = np.floor(x)
    fy = np.floor(y)
    fz = np.floor(z)
    return np.int64(fx), np.int64(fy), np.int64(fz), x - fx, y - fy, z - fz


@numba.njit(cache=True, inline="always")
def sample3c(f, x, y, z, method, ck, cb):
    """:func:`sample3` with a one-leaf cache: ``ck`` is the packed key of the leaf
    last found and ``cb`` its first row (pass -2 for an empty cache).  Returns
    ``(vx, vy, vz, inside, ck, cb)`` with the cache updated."""
    table, vals, amask, extra = f[0], f[1], f[2], f[3]
    if not (abs(x) < _LIMIT and abs(y) < _LIMIT and abs(z) < _LIMIT):
        e = extra.shape[0] - 1
        return np.float64(extra[e, 0]), np.float64(extra[e, 1]), np.float64(extra[e, 2]), False, ck, cb
    i0, j0, k0, u, v, w = _cell(x, y, z)
    key = _pack(i0, j0, k0, 3)
    local = (i0 & 7) * 64 + (j0 & 7) * 8 + (k0 & 7)
    if key == ck:
        o = cb + local
    else:
        o = _lookup(table, i0, j0, k0)
        if o < table[1]:
            ck = key
            cb = o - local
    if o < table[1] and (i0 & 7) != 7 and (j0 & 7) != 7 and (k0 & 7) != 7:
        # all eight corners in one leaf: fixed strides in the atlas
        m = (np.int64(amask[o]) | (np.int64(amask[o + 1]) << 1) | (np.int64(amask[o + 8]) << 2)
             | (np.int64(amask[o + 9]) << 3) | (np.int64(amask[o + 64]) << 4)
             | (np.int64(amask[o + 65]) << 5) | (np.int64(amask[o + 72]) << 6)
             | (np.int64(amask[o + 73]) << 7))
        if method == 1 and m != 0 and m != 255:
            w0, w1, w2, w3, w4, w5, w6, w7, ws = _renorm(m, u, v, w)
            if ws > 0.0:
                r = 1.0 / ws
                rx = (w0 * vals[o, 0] + w1 * vals[o + 1, 0] + w2 * vals[o + 8, 0] + w3 * vals[o + 9, 0]
                      + w4 * vals[o + 64, 0] + w5 * vals[o + 65, 0] + w6 * vals[o + 72, 0]
                      + w7 * vals[o + 73, 0]) * r
                ry = (w0 * vals[o, 1] + w1 * vals[o + 1, 1] + w2 * vals[o + 8, 1] + w3 * vals[o + 9, 1]
                      + w4 * vals[o + 64, 1] + w5 * vals[o + 65, 1] + w6 * vals[o + 72, 1]
                      + w7 * vals[o + 73, 1]) * r
                rz = (w0 * vals[o, 2] + w1 * vals[o + 1, 2] + w2 * vals[o + 8, 2] + w3 * vals[o + 9, 2]
                      + w4 * vals[o + 64, 2] + w5 * vals[o + 65, 2] + w6 * vals[o + 72, 2]
                      + w7 * vals[o + 73, 2]) * r
                return rx, ry, rz, True, ck, cb
        rx = _tri(np.float64(vals[o, 0]), vals[o + 1, 0], vals[o + 8, 0], vals[o + 9, 0],
                  vals[o + 64, 0], vals[o + 65, 0], vals[o + 72, 0], vals[o + 73, 0], u, v, w)
        ry = _tri(np.float64(vals[o, 1]), vals[o + 1, 1], vals[o + 8, 1], vals[o + 9, 1],
                  vals[o + 64, 1], vals[o + 65, 1], vals[o + 72, 1], vals[o + 73, 1], u, v, w)
        rz = _tri(np.float64(vals[o, 2]), vals[o + 1, 2], vals[o + 8, 2], vals[o + 9, 2],
                  vals[o + 64, 2], vals[o + 65, 2], vals[o + 72, 2], vals[o + 73, 2], u, v, w)
        return rx, ry, rz, m != 0, ck, cb
    vx, vy, vz, ins = _sample3_general(table, vals, amask, extra, i0, j0, k0, u, v, w, o, method)
    return vx, vy, vz, ins, ck, cb


@numba.njit(cache=True, inline="always")
def _block(table, i, j, k):
    """The 8^3 block holding voxel (i, j, k): ``(base, per_voxel)``; a leaf voxel's row
    is ``base + local`` when ``per_voxel``, else every voxel of the block has row ``base``
    (a tile or the background: one value for the whole block)."""
    r = _lookup(table, i, j, k)
    if r < table[1]:
        return r - ((i & 7) * 64 + (j & 7) * 8 + (k & 7)), True
    return r, False


@numba.njit(cache=True, inline="always")
def _corner_row(base, per_voxel, i, j, k):
    return base + (i & 7) * 64 + (j & 7) * 8 + (k & 7) if per_voxel else base


@numba.njit(cache=True)
def _sample3_general(table, vals, amask, extra, i0, j0, k0, u, v, w, o, method):
    """Cells across leaf boundaries, tiles or the background: one lookup per 8^3
    block the eight corners touch (1, 2, 4 or 8 of them)."""
    tb = table[1]
    i1 = i0 + 1
    j1 = j0 + 1
    k1 = k0 + 1
    cx = (i0 & 7) == 7
    cy = (j0 & 7) == 7
    cz = (k0 & 7) == 7
    b000, p000 = (o - ((i0 & 7) * 64 + (j0 & 7) * 8 + (k0 & 7)), True) if o < tb else (o, False)
    b001, p001 = _block(table, i0, j0, k1) if cz else (b000, p000)
    b010, p010 = _block(table, i0, j1, k0) if cy else (b000, p000)
    if cy and cz:
        b011, p011 = _block(table, i0, j1, k1)
    elif cy:
        b011, p011 = b010, p010
    else:
        b011, p011 = b001, p001
    if cx:
        b100, p100 = _block(table, i1, j0, k0)
        b101, p101 = _block(table, i1, j0, k1) if cz else (b100, p100)
        b110, p110 = _block(table, i1, j1, k0) if cy else (b100, p100)
        if cy and cz:
            b111, p111 = _block(table, i1, j1, k1)
        elif cy:
            b111, p111 = b110, p110
        else:
            b111, p111 = b101, p101
    else:
        b100, p100 = b000, p000
        b101, p101 = b001, p001
        b110, p110 = b010, p010
        b111, p111 = b011, p011
    x000, y000, z000, a0 = _row3(vals, amask, extra, tb, _corner_row(b000, p000, i0, j0, k0))
    x001, y001, z001, a1 = _row3(vals, amask, extra, tb, _corner_row(b001, p001, i0, j0, k1))
    x010, y010, z010, a2 = _row3(vals, amask, extra, tb, _corner_row(b010, p010, i0, j1, k0))
    x011, y011, z011, a3 = _row3(vals, amask, extra, tb, _corner_row(b011, p011, i0, j1, k1))
    x100, y100, z100, a4 = _row3(vals, amask, extra, tb, _corner_row(b100, p100, i1, j0, k0))
    x101, y101, z101, a5 = _row3(vals, amask, extra, tb, _corner_row(b101, p101, i1, j0, k1))
    x110, y110, z110, a6 = _row3(vals, amask, extra, tb, _corner_row(b110, p110, i1, j1, k0))
    x111, y111, z111, a7 = _row3(vals, amask, extra, tb, _corner_row(b111, p111, i1, j1, k1))
    m = (np.int64(a0) | (np.int64(a1) << 1) | (np.int64(a2) << 2) | (np.int64(a3) << 3)
         | (np.int64(a4) << 4) | (np.int64(a5) << 5) | (np.int64(a6) << 6) | (np.int64(a7) << 7))
    if method == 1 and m != 0 and m != 255:
        w0, w1, w2, w3, w4, w5, w6, w7, ws = _renorm(m, u, v, w)
        if ws > 0.0:
            r = 1.0 / ws
            return ((w0 * x000 + w1 * x001 + w2 * x010 + w3 * x011 + w4 * x100 + w5 * x101
                     + w6 * x110 + w7 * x111) * r,
                    (w0 * y000 + w1 * y001 + w2 * y010 + w3 * y011 + w4 * y100 + w5 * y101
                     + w6 * y110 + w7 * y111) * r,
                    (w0 * z000 + w1 * z001 + w2 * z010 + w3 * z011 + w4 * z100 + w5 * z101
                     + w6 * z110 + w7 * z111) * r, True)
    return (_tri(x000, x001, x010, x011, x100, x101, x110, x111, u, v, w),
            _tri(y000, y001, y010, y011, y100, y101, y110, y111, u, v, w),
            _tri(z000, z001, z010, z011, z100, z101, z110, z111, u, v, w), m != 0)


@numba.njit(cache=True, inline="always")
def _row1(vals, amask, extra, tile_base, r):
    if r < tile_base:
        return np.float64(vals[r, 0]), amask[r]
    e = r - tile_base
    return np.float64(extra[e, 0]), e < extra.shape[0] - 1


@numba.njit(cache=True, inline="always")
def sample1(f, x, y, z, method):
    """Sample a scalar field tuple at index position (x, y, z): ``(value, inside)``."""
    table, vals, amask, extra = f[0], f[1], f[2], f[3]
    if not (abs(x) < _LIMIT and abs(y) < _LIMIT and abs(z) < _LIMIT):
        return np.float64(extra[extra.shape[0] - 1, 0]), False
    i0, j0, k0, u, v, w = _cell(x, y, z)
    tb = table[1]
    c0, a0 = _row1(vals, amask, extra, tb, _lookup(table, i0, j0, k0))
    c1, a1 = _row1(vals, amask, extra, tb, _lookup(table, i0, j0, k0 + 1))
    c2, a2 = _row1(vals, amask, extra, tb, _lookup(table, i0, j0 + 1, k0))
    c3, a3 = _row1(vals, amask, extra, tb, _lookup(table, i0, j0 + 1, k0 + 1))
    c4, a4 = _row1(vals, amask, extra, tb, _lookup(table, i0 + 1, j0, k0))
    c5, a5 = _row1(vals, amask, extra, tb, _lookup(table, i0 + 1, j0, k0 + 1))
    c6, a6 = _row1(vals, amask, extra, tb, _lookup(table, i0 + 1, j0 + 1, k0))
    c7, a7 = _row1(vals, amask, extra, tb, _lookup(table, i0 + 1, j0 + 1, k0 + 1))
    m = (np.int64(a0) | (np.int64(a1) << 1) | (np.int64(a2) << 2) | (np.int64(a3) << 3)
         | (np.int64(a4) << 4) | (np.int64(a5) << 5) | (np.int64(a6) << 6) | (np.int64(a7) << 7))
    if method == 1 and m != 0 and m != 255:
        w0, w1, w2, w3, w4, w5, w6, w7, ws = _renorm(m, u, v, w)
        if ws > 0.0:
            return (w0 * c0 + w1 * c1 + w2 * c2 + w3 * c3 + w4 * c4 + w5 * c5 + w6 * c6
                    + w7 * c7) / ws, True
    return _tri(c0, c1, c2, c3, c4, c5, c6, c7, u, v, w), m != 0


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

    ``field`` is the tuple ``(table, values (L*512, C), active (L*512,), extra (T+1, C))``:
    ``table`` (int64) holds a header (number of levels, ``L*512``, the background
    row, then shift / offset / mask per level) and the open-addressing slots
    (key, code) of each level, a code being a leaf row (>= 0) or ``-(tile + 1)``;
    ``extra`` holds the tile values and, last, the background.  A value row
    ``r < L*512`` is a leaf voxel, else ``extra[r - L*512]``.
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
    from ..core.grid import leaf_keys

    comps = grid.components
    dt = grid.dtype
    vdt = dt if dt in (np.float32, np.float64) else np.dtype(np.float64)
    L = grid.leaf_count
    T = grid.tile_count
    values = np.asarray(grid.leaf_values, dtype=vdt).reshape(L * 512, comps)
    active = grid.leaf_masks.reshape(L * 512)
    extra = np.concatenate([np.asarray(grid.tile_values, dtype=vdt).reshape(T, comps),
                            np.asarray(grid.background, dtype=vdt).reshape(1, comps)])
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
    used = [(shift, levels[shift]) for shift in sorted(levels) if levels[shift][0] or shift == 3]
    header = 3 + 3 * len(used)
    sizes_l = [_table_size(sum(len(c) for c in coords)) for _s, (coords, _v) in used]
    total = header + 2 * sum(sizes_l)
    check_allocation(total * 8, f"the sampler index of grid {grid.name!r}")
    table = np.full(total, _EMPTY, np.int64)
    table[0] = len(used)
    table[1] = L * 512
    table[2] = L * 512 + T
    off = header
    for lv, ((shift, (coords, codes)), size) in enumerate(zip(used, sizes_l)):
        table[3 + 3 * lv: 6 + 3 * lv] = (shift, off, size - 1)
        if coords:
            c = np.concatenate(coords)
            _build_table(leaf_keys(c), np.concatenate(codes).astype(np.int64), table, off, size)
        off += 2 * size
    field = tuple(_readonly(a) for a in (table, values, active, extra))
    nbytes = table.nbytes + extra.nbytes + (values.nbytes if vdt != dt else 0)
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


@numba.njit(cache=True, nogil=True)
def _first_non_finite(flat):  # pragma: no cover - compiled
    """Index of the first non-finite number of a 1-D float array, or -1 (no allocation)."""
    for i in range(flat.shape[0]):
        x = flat[i]
        if not (x - x == 0.0):  # NaN - NaN and inf - inf are NaN
            return i
    return -1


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
    bad = _first_non_finite(lv.reshape(-1)) if lv.size else -1
    if bad >= 0:
        leaf, rest = divmod(bad // comps, 512)
        x, y, z = rest >> 6, (rest >> 3) & 7, rest & 7
        ijk = tuple(int(v) for v in grid.leaf_origins[leaf] + (x, y, z))
        value = lv.reshape(len(lv), 512, comps)[leaf, rest]
        state = "active" if grid.leaf_masks.reshape(len(lv), 512)[leaf, rest] else "inactive"
        raise SequenceError(f"{where}: grid {grid.name!r} holds a non-finite value {value.tolist()} at "
                           f"{state} voxel {ijk}; a velocity must be finite (re-export the cache)")
    tv = grid.tile_values
    bad = _first_non_finite(np.ascontiguousarray(tv).reshape(-1)) if tv.size else -1
    if bad >= 0:
        t = bad // comps
        raise SequenceError(f"{where}: grid {grid.name!r} holds a non-finite value in the active tile at "
                           f"{tuple(int(v) for v in grid.tile_origins[t])}; a velocity must be finite")
    if not np.all(np.isfinite(grid.background)):
        raise SequenceError(f"{where}: grid {grid.name!r} has a non-finite background "
                           f"{np.asarray(grid.background).tolist()}")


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

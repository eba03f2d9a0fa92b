"""The numba kernels of the advection engine, in one module so numba's on-disk cache is safe.

numba caches a compiled kernel per source file and invalidates it only when *that* file
changes; a kernel that inlines a function of another file would keep running stale
machine code after an edit there (a called jitted function is linked into its caller's cached
code, so the same holds for calls).  So every kernel that inlines or calls the sampler lives here,
beside it: the leaf hash tables, the point samplers (:func:`sample3c`, :func:`sample1`),
the Runge-Kutta step (driven by a Butcher tableau, see :mod:`vdbflow.field.integrate`)
and the parallel kernels over points.  The Python-facing modules (``sampling``,
``integrate``, ``sequence``) validate, build the argument groups below and call in.

Argument groups (named tuples, so one kernel signature holds whatever is added):

* ``fields``: ``(fa, fb)``, two field tuples (:class:`~vdbflow.field.sampling.SamplerIndex`
  ``.field``) blended in time, ``fa`` at ``clock.ta`` and ``fb`` at ``clock.tb``;
* :class:`Clock`: the steps of one call and the times of the two fields;
* :class:`Scheme`: the Butcher tableau and the sampling method;
* :class:`Space`: the linear maps between world and index space;
* :class:`Record`: where the trajectory and the inside flags go;
* :class:`FrameMaps`: a moving reference frame's per-stage maps (or none: the world).
"""

from __future__ import annotations

from typing import NamedTuple

from ..core.jit import numba
import numpy as np

from ..core.keys import KEY_BIAS


class Clock(NamedTuple):
    """Time of one kernel call: ``steps`` steps of ``h`` from ``t0``; field A at ``ta``,
    B at ``tb``; ``hold >= 0`` fixes the blend weight (0 = A only), ``hold < 0`` blends
    linearly in time at each stage."""

    t0: float
    h: float
    steps: int
    ta: float
    tb: float
    hold: float


class Scheme(NamedTuple):
    """An explicit Runge-Kutta scheme as data: ``a`` (4, 4) stage matrix (row ``i`` gives
    stage ``i``'s position ``x + h sum_j a[i, j] k_j``), ``b`` (4,) weights of the update,
    ``c`` (4,) stage times as fractions of the step, ``stages`` (<= 4) used; ``method``
    the sampling method code."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    stages: int
    method: int


class Space(NamedTuple):
    """``to_index`` (3, 3): world velocity -> index velocity (inverse linear part of the
    transform); ``to_world`` (3, 3): index displacement -> world displacement."""

    to_index: np.ndarray
    to_world: np.ndarray


class Record(NamedTuple):
    """Trajectory output: when ``traj_ws`` has rows, the world position after step ``s``
    goes to ``traj_ws[s0 + s + 1]`` and the first-stage inside flag of step ``s`` to
    ``inside[s0 + s]``; world positions are ``anchor_ws + to_world (x_is - anchor_is)``,
    so a point that does not move keeps its world position exactly."""

    anchor_is: np.ndarray
    anchor_ws: np.ndarray
    traj_ws: np.ndarray
    inside: np.ndarray
    s0: int


class FrameMaps(NamedTuple):
    """Integration in a moving reference frame (:mod:`vdbflow.field.frames`): when ``framed``,
    the state is a frame coordinate and step ``s``, stage ``i`` uses ``maps[s, i]`` (33 floats,
    :func:`~vdbflow.field.frames.stage_maps`: ``G`` 3x4 state -> index position, ``G_l^-1``
    3x3 applied to the sampled index velocity, ``K`` 3x4 the velocity of a point that stays
    put in the world); ``outside_world``: a stage with no active voxel uses ``K [y, 1]``
    (else zero: the point rides with the frame).  Not ``framed``: the world, ``maps`` unused."""

    framed: bool
    maps: np.ndarray
    outside_world: bool


EMPTY = np.int64(-1)
# the 21-bit key packing (core/keys.py) inside the kernels: a literal in this file, so numba's
# cache sees it, checked against the one definition
_BIAS = 1 << 20
if _BIAS != KEY_BIAS:  # pragma: no cover
    raise ImportError("the kernels' key bias differs from core.keys.KEY_BIAS")
_HASH_MUL = np.int64(-7046029254386353131)  # 0x9E3779B97F4A7C15 as a signed 64-bit integer
LIMIT = float(1 << 23) - 16.0  # index coordinates beyond this are outside every grid
#: rows per leaf in the sampler's padded atlas: a leaf's 8^3 voxels plus the +1 face, edge and corner
#: of its neighbours (9^3, x-major: ``x * 81 + y * 9 + z``), so the eight corners of every cell whose
#: lower corner is a leaf voxel are read at fixed strides from one block (:func:`pad_leaves`)
PAD = 729
#: bit of the sampling method code: the grid is staggered (MAC), sampled as OpenVDB's StaggeredBoxSampler
STAGGERED = 2
#: the options of the parallel point kernels.  They allocate nothing, so numba's reference
#: counting (``_nrt=False``) is switched off: with it, every array a kernel binds (a field tuple
#: unpacked, a view such as a frame's ``maps[s]``) took an atomic increment and decrement of the
#: array's shared count, many per RK stage, and two threads fought over its cache line
#: (docs/advection.md, "Where the RK4 time goes").
_POINTS = dict(cache=True, parallel=True, _nrt=False)
#: the options of a point kernel's loop body.  Each parallel kernel's ``prange`` body is one call
#: of a function compiled with these (not inlined): numba's parfor passes and the parfor's own
#: compile of its body (typed again as a function of its own) then see a few lines, not the
#: thousands the inlined sampler makes, and the call costs nothing beside a point's RK steps
#: (docs/advection.md, "What a first run compiles").
_POINT = dict(cache=True, nogil=True, _nrt=False)
#: the options of the small arithmetic helpers (a few lines, no loop): called, not IR-inlined.
#: numba compiles each once per signature and LLVM inlines the calls when it optimises the
#: kernel that links them; IR inlining (``inline="always"``) would type and compile them again
#: at every call site (the trilinear blend alone is seven ``_lerp`` sites, three times a sample).
_SMALL = dict(cache=True, nogil=True, _nrt=False)


# ----------------------------------------------------------------------------------------
# hash tables
# ----------------------------------------------------------------------------------------
@numba.njit(**_SMALL)
def _pack(i, j, k, shift):
    return (((i >> shift) + _BIAS) << 42) | (((j >> shift) + _BIAS) << 21) | ((k >> shift) + _BIAS)


@numba.njit(**_SMALL)
def _slot(key, mask):
    return ((key * _HASH_MUL) >> 24) & mask


@numba.njit(cache=True)
def build_table(keys, codes, table, off, size):
    mask = size - 1
    for n in range(len(keys)):
        key = keys[n]
        s = _slot(key, mask)
        while table[off + 2 * s] != EMPTY and table[off + 2 * s] != key:
            s = (s + 1) & mask
        table[off + 2 * s] = key
        table[off + 2 * s + 1] = codes[n]


@numba.njit(cache=True)
def pad_leaves(table, values, active, extra, origins, pvals, pmask):
    """Fill the padded atlas (``pvals`` (L*PAD, C), ``pmask`` (L*PAD,)) from the leaf atlas
    (``values`` (L*512, C), ``active`` (L*512,)): each leaf's own voxels, then the +1 face, edge
    and corner of its neighbours as the sampler would read them through ``table`` (a neighbour
    leaf's voxel, an active tile's value, else the background, with their active states).
    ``table`` must already map the leaves to their padded rows."""
    tb = table[1]
    last = extra.shape[0] - 1
    C = values.shape[1]
    for n in range(origins.shape[0]):
        ox = origins[n, 0]
        oy = origins[n, 1]
        oz = origins[n, 2]
        for a in range(8):
            for b in range(8):
                for c in range(8):
                    d = n * PAD + a * 81 + b * 9 + c
                    r = n * 512 + a * 64 + b * 8 + c
                    for q in range(C):
                        pvals[d, q] = values[r, q]
                    pmask[d] = active[r]
        # the +1 face, edge and corner lie in 7 neighbouring 8-voxel blocks: each block is one leaf, or lies
        # in one tile or the background (tiles are aligned to their size), so one lookup serves all its voxels
        for m in range(1, 8):
            da = m >> 2
            db = (m >> 1) & 1
            dc = m & 1
            r = _lookup(table, ox + 8 * da, oy + 8 * db, oz + 8 * dc)
            leaf = r // PAD  # the neighbour's block starts at its lower corner: local row 0
            e = r - tb
            for a in range(8 * da, 8 + da):
                for b in range(8 * db, 8 + db):
                    for c in range(8 * dc, 8 + dc):
                        d = n * PAD + a * 81 + b * 9 + c
                        if r < tb:
                            ra = leaf * 512 + (a & 7) * 64 + (b & 7) * 8 + (c & 7)
                            for q in range(C):
                                pvals[d, q] = values[ra, q]
                            pmask[d] = active[ra]
                        else:
                            for q in range(C):
                                pvals[d, q] = extra[e, q]
                            pmask[d] = e < last


@numba.njit(**_SMALL)
def _local(i, j, k):
    """Row of voxel (i, j, k) inside its leaf's padded block (see :data:`PAD`)."""
    return (i & 7) * 81 + (j & 7) * 9 + (k & 7)


@numba.njit(cache=True, inline="always")
def _lookup(table, i, j, k):
    """The value row of voxel (i, j, k): a leaf voxel's row in the padded atlas, or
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
                    return code * PAD + _local(i, j, k)
                return tile_base - code - 1
            if kk == EMPTY:
                break
            s = (s + 1) & mask
    return table[2]


@numba.njit(cache=True)
def lookup_called(table, i, j, k):
    """:func:`_lookup` as a called function, for the cold paths (a cell whose corners are not all in
    one leaf) that look up several blocks: each inlined copy of the hash probe is compiled again."""
    return _lookup(table, i, j, k)


# ----------------------------------------------------------------------------------------
# point kernels
# ----------------------------------------------------------------------------------------
@numba.njit(**_SMALL)
def _lerp(a, b, w):
    return a + (b - a) * w


@numba.njit(**_SMALL)
def _tri(c000, c001, c010, c011, c100, c101, c110, c111, u, v, w):
    # OpenVDB's BoxSampler order: along z, then y, then x
    return _lerp(
        _lerp(_lerp(c000, c001, w), _lerp(c010, c011, w), v), _lerp(_lerp(c100, c101, w), _lerp(c110, c111, w), v), u
    )


@numba.njit(**_SMALL)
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


@numba.njit(**_SMALL)
def _row3(vals, amask, extra, tile_base, r):
    if r < tile_base:
        return np.float64(vals[r, 0]), np.float64(vals[r, 1]), np.float64(vals[r, 2]), amask[r]
    e = r - tile_base
    return (np.float64(extra[e, 0]), np.float64(extra[e, 1]), np.float64(extra[e, 2]), e < extra.shape[0] - 1)


@numba.njit(**_SMALL)
def _tri_block(vals, o, c, u, v, w):
    """Trilinear value of component ``c`` of the cell whose lower corner is padded row ``o``
    (its eight corners at fixed strides in the block), in float64."""
    return _tri(
        np.float64(vals[o, c]),
        np.float64(vals[o + 1, c]),
        np.float64(vals[o + 9, c]),
        np.float64(vals[o + 10, c]),
        np.float64(vals[o + 81, c]),
        np.float64(vals[o + 82, c]),
        np.float64(vals[o + 90, c]),
        np.float64(vals[o + 91, c]),
        u,
        v,
        w,
    )


@numba.njit(**_SMALL)
def _weighted(vals, o, c, w0, w1, w2, w3, w4, w5, w6, w7):
    """:func:`_tri_block` with explicit corner weights (the ``"active"`` method's), unnormalised."""
    return (
        w0 * vals[o, c]
        + w1 * vals[o + 1, c]
        + w2 * vals[o + 9, c]
        + w3 * vals[o + 10, c]
        + w4 * vals[o + 81, c]
        + w5 * vals[o + 82, c]
        + w6 * vals[o + 90, c]
        + w7 * vals[o + 91, c]
    )


@numba.njit(cache=True, inline="always")
def sample3(f, x, y, z, method):
    """Sample a 3-component field tuple at index position (x, y, z).

    Returns ``(vx, vy, vz, inside)`` in the grid's value units (float64).
    """
    vx, vy, vz, ins, _, _ = sample3c(f, x, y, z, method, np.int64(-2), np.int64(0))
    return vx, vy, vz, ins


@numba.njit(**_SMALL)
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
    if not (abs(x) < LIMIT and abs(y) < LIMIT and abs(z) < LIMIT):
        e = extra.shape[0] - 1
        return np.float64(extra[e, 0]), np.float64(extra[e, 1]), np.float64(extra[e, 2]), False, ck, cb
    i0, j0, k0, u, v, w = _cell(x, y, z)
    key = _pack(i0, j0, k0, 3)
    local = _local(i0, j0, k0)
    if key == ck:
        o = cb + local
    else:
        o = _lookup(table, i0, j0, k0)
        if o < table[1]:
            ck = key
            cb = o - local
    if o < table[1]:
        # the lower corner is a leaf voxel: all eight corners in its padded block, fixed strides
        m = (
            np.int64(amask[o])
            | (np.int64(amask[o + 1]) << 1)
            | (np.int64(amask[o + 9]) << 2)
            | (np.int64(amask[o + 10]) << 3)
            | (np.int64(amask[o + 81]) << 4)
            | (np.int64(amask[o + 82]) << 5)
            | (np.int64(amask[o + 90]) << 6)
            | (np.int64(amask[o + 91]) << 7)
        )
        if method == 1 and m != 0 and m != 255:
            w0, w1, w2, w3, w4, w5, w6, w7, ws = _renorm(m, u, v, w)
            if ws > 0.0:
                r = 1.0 / ws
                return (
                    _weighted(vals, o, 0, w0, w1, w2, w3, w4, w5, w6, w7) * r,
                    _weighted(vals, o, 1, w0, w1, w2, w3, w4, w5, w6, w7) * r,
                    _weighted(vals, o, 2, w0, w1, w2, w3, w4, w5, w6, w7) * r,
                    True,
                    ck,
                    cb,
                )
        return (
            _tri_block(vals, o, 0, u, v, w),
            _tri_block(vals, o, 1, u, v, w),
            _tri_block(vals, o, 2, u, v, w),
            m != 0,
            ck,
            cb,
        )
    vx, vy, vz, ins = _sample3_general(table, vals, amask, extra, i0, j0, k0, u, v, w, o, method)
    return vx, vy, vz, ins, ck, cb


@numba.njit(cache=True, inline="always")
def sample3m(f, x, y, z, method, ck, cb):
    """:func:`sample3c` for any method code: with the :data:`STAGGERED` bit, component c is sampled at
    the index position + 0.5 along axis c (a MAC grid's face centre, as OpenVDB's
    ``StaggeredBoxSampler``), inside where any of the three samples is.

    One call site of :func:`sample3c` in a loop (not one per component): every call site of an
    ``inline="always"`` function is a copy that numba types and compiles again, and the kernels
    that inline this one compiled for minutes with four."""
    staggered = (method & STAGGERED) != 0
    m = method & 1 if staggered else method
    n = 3 if staggered else 1
    vx = 0.0
    vy = 0.0
    vz = 0.0
    ins = False
    for c in range(n):
        ox = 0.5 if staggered and c == 0 else 0.0
        oy = 0.5 if c == 1 else 0.0
        oz = 0.5 if c == 2 else 0.0
        sx, sy, sz, si, ck, cb = sample3c(f, x + ox, y + oy, z + oz, m, ck, cb)
        if not staggered:
            vx = sx
            vy = sy
            vz = sz
        elif c == 0:
            vx = sx
        elif c == 1:
            vy = sy
        else:
            vz = sz
        ins = ins or si
    return vx, vy, vz, ins, ck, cb


@numba.njit(**_SMALL)
def _block(table, i, j, k):
    """The 8^3 block holding voxel (i, j, k): ``(base, per_voxel)``; a leaf voxel's row
    is ``base + local`` when ``per_voxel``, else every voxel of the block has row ``base``
    (a tile or the background: one value for the whole block)."""
    r = lookup_called(table, i, j, k)
    if r < table[1]:
        return r - _local(i, j, k), True
    return r, False


@numba.njit(**_SMALL)
def _corner_row(base, per_voxel, i, j, k):
    return base + _local(i, j, k) if per_voxel else base


@numba.njit(cache=True)
def _sample3_general(table, vals, amask, extra, i0, j0, k0, u, v, w, o, method):
    """Cells whose lower corner is not a leaf voxel (a tile or the background): one lookup
    per 8^3 block the eight corners touch (1, 2, 4 or 8 of them)."""
    tb = table[1]
    i1 = i0 + 1
    j1 = j0 + 1
    k1 = k0 + 1
    cx = (i0 & 7) == 7
    cy = (j0 & 7) == 7
    cz = (k0 & 7) == 7
    b000, p000 = (o - _local(i0, j0, k0), True) if o < tb else (o, False)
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
    m = (
        np.int64(a0)
        | (np.int64(a1) << 1)
        | (np.int64(a2) << 2)
        | (np.int64(a3) << 3)
        | (np.int64(a4) << 4)
        | (np.int64(a5) << 5)
        | (np.int64(a6) << 6)
        | (np.int64(a7) << 7)
    )
    if method == 1 and m != 0 and m != 255:
        w0, w1, w2, w3, w4, w5, w6, w7, ws = _renorm(m, u, v, w)
        if ws > 0.0:
            r = 1.0 / ws
            return (
                (w0 * x000 + w1 * x001 + w2 * x010 + w3 * x011 + w4 * x100 + w5 * x101 + w6 * x110 + w7 * x111) * r,
                (w0 * y000 + w1 * y001 + w2 * y010 + w3 * y011 + w4 * y100 + w5 * y101 + w6 * y110 + w7 * y111) * r,
                (w0 * z000 + w1 * z001 + w2 * z010 + w3 * z011 + w4 * z100 + w5 * z101 + w6 * z110 + w7 * z111) * r,
                True,
            )
    return (
        _tri(x000, x001, x010, x011, x100, x101, x110, x111, u, v, w),
        _tri(y000, y001, y010, y011, y100, y101, y110, y111, u, v, w),
        _tri(z000, z001, z010, z011, z100, z101, z110, z111, u, v, w),
        m != 0,
    )


@numba.njit(**_SMALL)
def _row1(vals, amask, extra, tile_base, r):
    if r < tile_base:
        return np.float64(vals[r, 0]), amask[r]
    e = r - tile_base
    return np.float64(extra[e, 0]), e < extra.shape[0] - 1


@numba.njit(cache=True, inline="always")
def sample1(f, x, y, z, method):
    """Sample a scalar field tuple at index position (x, y, z): ``(value, inside)``."""
    table, vals, amask, extra = f[0], f[1], f[2], f[3]
    if not (abs(x) < LIMIT and abs(y) < LIMIT and abs(z) < LIMIT):
        return np.float64(extra[extra.shape[0] - 1, 0]), False
    i0, j0, k0, u, v, w = _cell(x, y, z)
    tb = table[1]
    o = _lookup(table, i0, j0, k0)
    if o < tb:  # the lower corner is a leaf voxel: the eight corners in its padded block
        c0, a0 = _row1(vals, amask, extra, tb, o)
        c1, a1 = _row1(vals, amask, extra, tb, o + 1)
        c2, a2 = _row1(vals, amask, extra, tb, o + 9)
        c3, a3 = _row1(vals, amask, extra, tb, o + 10)
        c4, a4 = _row1(vals, amask, extra, tb, o + 81)
        c5, a5 = _row1(vals, amask, extra, tb, o + 82)
        c6, a6 = _row1(vals, amask, extra, tb, o + 90)
        c7, a7 = _row1(vals, amask, extra, tb, o + 91)
    else:
        c0, a0 = _row1(vals, amask, extra, tb, o)
        c1, a1 = _row1(vals, amask, extra, tb, lookup_called(table, i0, j0, k0 + 1))
        c2, a2 = _row1(vals, amask, extra, tb, lookup_called(table, i0, j0 + 1, k0))
        c3, a3 = _row1(vals, amask, extra, tb, lookup_called(table, i0, j0 + 1, k0 + 1))
        c4, a4 = _row1(vals, amask, extra, tb, lookup_called(table, i0 + 1, j0, k0))
        c5, a5 = _row1(vals, amask, extra, tb, lookup_called(table, i0 + 1, j0, k0 + 1))
        c6, a6 = _row1(vals, amask, extra, tb, lookup_called(table, i0 + 1, j0 + 1, k0))
        c7, a7 = _row1(vals, amask, extra, tb, lookup_called(table, i0 + 1, j0 + 1, k0 + 1))
    m = (
        np.int64(a0)
        | (np.int64(a1) << 1)
        | (np.int64(a2) << 2)
        | (np.int64(a3) << 3)
        | (np.int64(a4) << 4)
        | (np.int64(a5) << 5)
        | (np.int64(a6) << 6)
        | (np.int64(a7) << 7)
    )
    if method == 1 and m != 0 and m != 255:
        w0, w1, w2, w3, w4, w5, w6, w7, ws = _renorm(m, u, v, w)
        if ws > 0.0:
            return (w0 * c0 + w1 * c1 + w2 * c2 + w3 * c3 + w4 * c4 + w5 * c5 + w6 * c6 + w7 * c7) / ws, True
    return _tri(c0, c1, c2, c3, c4, c5, c6, c7, u, v, w), m != 0


@numba.njit(**_POINT)
def sample3m_called(f, x, y, z, method, ck, cb):
    """:func:`sample3m` as a called function: one compiled copy of the sampler for the kernels
    that take one sample per point (:func:`sample3_many`, :func:`inside_kernel`)."""
    return sample3m(f, x, y, z, method, ck, cb)


@numba.njit(**_POINTS)
def sample3_many(f, xyz_is, method, out, inside):
    t, v, m, e = f
    for n in numba.prange(xyz_is.shape[0]):
        vx, vy, vz, ins, _, _ = sample3m_called(
            (t, v, m, e), xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], method, np.int64(-2), np.int64(0)
        )
        out[n, 0] = vx
        out[n, 1] = vy
        out[n, 2] = vz
        inside[n] = ins


@numba.njit(**_POINTS)
def sample1_many(f, xyz_is, method, out, inside):
    for n in numba.prange(xyz_is.shape[0]):
        val, ins = sample1(f, xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], method)
        out[n] = val
        inside[n] = ins


@numba.njit(cache=True, nogil=True)
def first_non_finite(flat):  # pragma: no cover - compiled
    """Index of the first non-finite number of a 1-D float array, or -1 (no allocation)."""
    for i in range(flat.shape[0]):
        x = flat[i]
        if not (x - x == 0.0):  # NaN - NaN and inf - inf are NaN
            return i
    return -1


# ----------------------------------------------------------------------------------------
# Runge-Kutta through the time blend of two fields
# ----------------------------------------------------------------------------------------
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
            sx, sy, sz, si, ck, cb = sample3m(f, x, y, z, method, ck, cb)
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
    return (
        M[0, 0] * vx + M[0, 1] * vy + M[0, 2] * vz,
        M[1, 0] * vx + M[1, 1] * vy + M[1, 2] * vz,
        M[2, 0] * vx + M[2, 1] * vy + M[2, 2] * vz,
        ins,
        cka,
        cba,
        ckb,
        cbb,
    )


@numba.njit(**_SMALL)
def _alpha(tau, clock):
    if clock.hold >= 0.0:
        return clock.hold
    if clock.tb == clock.ta:
        return 0.0
    a = (tau - clock.ta) / (clock.tb - clock.ta)
    return min(max(a, 0.0), 1.0)


@numba.njit(**_SMALL)
def _stage_point(x, y, z, h, A, st, k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z):
    """Stage ``st``'s position ``x + h sum_j A[st, j] k_j`` (row ``st`` of the tableau)."""
    return (
        x + h * (A[st, 0] * k1x + A[st, 1] * k2x + A[st, 2] * k3x),
        y + h * (A[st, 0] * k1y + A[st, 1] * k2y + A[st, 2] * k3y),
        z + h * (A[st, 0] * k1z + A[st, 1] * k2z + A[st, 2] * k3z),
    )


@numba.njit(**_SMALL)
def _keep_stage(st, kx, ky, kz, k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z):
    """The stage velocities ``k1, k2, k3`` with stage ``st``'s ``k`` stored in its slot (the last
    stage of a 4-stage scheme needs none)."""
    if st == 0:
        return kx, ky, kz, k2x, k2y, k2z, k3x, k3y, k3z
    if st == 1:
        return k1x, k1y, k1z, kx, ky, kz, k3x, k3y, k3z
    if st == 2:
        return k1x, k1y, k1z, k2x, k2y, k2z, kx, ky, kz
    return k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z


@numba.njit(**_SMALL)
def _record(rec, A, s, n, x, y, z, ins):
    """Point ``n`` after step ``s`` of the trajectory ``rec`` (``traj_ws, inside, anchor_is,
    anchor_ws``, see :class:`Record`), when it has rows: its world position as a displacement
    from its anchor, and the step's first-stage inside flag."""
    traj_ws, inside, anchor_is, anchor_ws = rec
    if traj_ws.shape[0] == 0:
        return
    dx = x - anchor_is[n, 0]
    dy = y - anchor_is[n, 1]
    dz = z - anchor_is[n, 2]
    traj_ws[s + 1, n, 0] = anchor_ws[n, 0] + A[0, 0] * dx + A[0, 1] * dy + A[0, 2] * dz
    traj_ws[s + 1, n, 1] = anchor_ws[n, 1] + A[1, 0] * dx + A[1, 1] * dy + A[1, 2] * dz
    traj_ws[s + 1, n, 2] = anchor_ws[n, 2] + A[2, 0] * dx + A[2, 1] * dy + A[2, 2] * dz
    inside[s, n] = ins


@numba.njit(cache=True, inline="always")
def _rk_step(fa, fb, x, y, z, t, clock, A, B, C, stages, method, M, cka, cba, ckb, cbb, framed, fm, ms, outw):
    """One step of the scheme ``(A, B, C, stages)`` (a :class:`Scheme`'s arrays) from
    (x, y, z) at time t; returns the new position, whether the first stage found an
    active voxel, and the leaf caches.  ``framed``: (x, y, z) is a frame state and
    ``fm[ms, st]`` stage ``st``'s maps (see :class:`FrameMaps`; ``outw`` its ``outside_world``),
    read element by element (no array view in the loop)."""
    h = clock.h
    k1x = k1y = k1z = 0.0
    k2x = k2y = k2z = 0.0
    k3x = k3y = k3z = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    ins = False
    for st in range(stages):
        # the stage's position from the earlier stages' velocities (row st of the tableau)
        px, py, pz = _stage_point(x, y, z, h, A, st, k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z)
        a = _alpha(t + C[st] * h, clock)
        # one call site of the inlined sampler for both cases (each site is compiled again)
        if framed:
            qx = fm[ms, st, 0] * px + fm[ms, st, 1] * py + fm[ms, st, 2] * pz + fm[ms, st, 3]
            qy = fm[ms, st, 4] * px + fm[ms, st, 5] * py + fm[ms, st, 6] * pz + fm[ms, st, 7]
            qz = fm[ms, st, 8] * px + fm[ms, st, 9] * py + fm[ms, st, 10] * pz + fm[ms, st, 11]
        else:
            qx = px
            qy = py
            qz = pz
        ux, uy, uz, si, cka, cba, ckb, cbb = _velocity(fa, fb, qx, qy, qz, a, method, M, cka, cba, ckb, cbb)
        if not framed:
            kx = ux
            ky = uy
            kz = uz
        elif si:
            kx = fm[ms, st, 12] * ux + fm[ms, st, 13] * uy + fm[ms, st, 14] * uz
            ky = fm[ms, st, 15] * ux + fm[ms, st, 16] * uy + fm[ms, st, 17] * uz
            kz = fm[ms, st, 18] * ux + fm[ms, st, 19] * uy + fm[ms, st, 20] * uz
        elif outw:
            kx = fm[ms, st, 21] * px + fm[ms, st, 22] * py + fm[ms, st, 23] * pz + fm[ms, st, 24]
            ky = fm[ms, st, 25] * px + fm[ms, st, 26] * py + fm[ms, st, 27] * pz + fm[ms, st, 28]
            kz = fm[ms, st, 29] * px + fm[ms, st, 30] * py + fm[ms, st, 31] * pz + fm[ms, st, 32]
        else:
            kx = 0.0
            ky = 0.0
            kz = 0.0
        b = B[st]
        sx += b * kx
        sy += b * ky
        sz += b * kz
        if st == 0:
            ins = si
        k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z = _keep_stage(
            st, kx, ky, kz, k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z
        )
    return x + h * sx, y + h * sy, z + h * sz, ins, cka, cba, ckb, cbb


@numba.njit(**_SMALL)
def _load_point(xyz_is, n):
    """Point ``n`` of ``xyz_is`` as three coordinates, and an empty leaf cache (``ck, cb``) for
    each field it samples (see :func:`sample3m`)."""
    return xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], np.int64(-2), np.int64(0)


@numba.njit(**_SMALL)
def _store_point(xyz_is, n, x, y, z):
    xyz_is[n, 0] = x
    xyz_is[n, 1] = y
    xyz_is[n, 2] = z


@numba.njit(**_POINT)
def _advect_point(
    ta, va, ma, ea, tb, vb, mb, eb, xyz_is, n, clock, RA, RB, RC, stages, method, M, framed, maps, outw, rec, A, s0
):
    """Point ``n`` of :func:`advect_kernel`: its ``clock.steps`` steps, recorded when ``rec``
    (``traj_ws, inside, anchor_is, anchor_ws``, see :class:`Record`) has rows.  The field tuples
    come as their arrays (a parfor cannot pass a tuple of arrays into its body)."""
    fa = (ta, va, ma, ea)
    fb = (tb, vb, mb, eb)
    x, y, z, cka, cba = _load_point(xyz_is, n)
    ckb, cbb = cka, cba
    for s in range(clock.steps):
        x, y, z, ins, cka, cba, ckb, cbb = _rk_step(
            fa,
            fb,
            x,
            y,
            z,
            clock.t0 + s * clock.h,
            clock,
            RA,
            RB,
            RC,
            stages,
            method,
            M,
            cka,
            cba,
            ckb,
            cbb,
            framed,
            maps,
            s if framed else 0,
            outw,
        )
        _record(rec, A, s0 + s, n, x, y, z, ins)
    _store_point(xyz_is, n, x, y, z)


@numba.njit(**_POINTS)
def advect_kernel(fields, xyz_is, clock, scheme, space, record, frame):
    """Advance ``xyz_is`` (N, 3, index space, in place) by ``clock.steps`` steps of
    ``clock.h`` from ``clock.t0`` through the blend of ``fields`` (see the groups above).
    In a moving ``frame`` (:class:`FrameMaps`) ``xyz_is`` and the recorded positions are
    frame states (index positions of the frame frozen at its reference time), which the
    caller maps to the world.  The loop body is one call of :func:`_advect_point` (see
    :data:`_POINT`)."""
    # unpack the groups outside the parallel loop: numba's parfors cannot take tuples of arrays
    ta, va, ma, ea = fields[0]
    tb, vb, mb, eb = fields[1]
    RA = scheme.a
    RB = scheme.b
    RC = scheme.c
    stages = scheme.stages
    method = scheme.method
    M = space.to_index
    A = space.to_world
    traj_ws = record.traj_ws
    inside = record.inside
    anchor_is = record.anchor_is
    anchor_ws = record.anchor_ws
    s0 = record.s0
    framed = frame.framed
    maps = frame.maps
    outw = frame.outside_world
    for n in numba.prange(xyz_is.shape[0]):
        _advect_point(
            ta,
            va,
            ma,
            ea,
            tb,
            vb,
            mb,
            eb,
            xyz_is,
            np.int64(n),
            clock,
            RA,
            RB,
            RC,
            stages,
            method,
            M,
            framed,
            maps,
            outw,
            (traj_ws, inside, anchor_is, anchor_ws),
            A,
            s0,
        )


@numba.njit(cache=True, inline="always")
def _rk_step_static(f, x, y, z, h, A, B, stages, method, M, ck, cb):
    """:func:`_rk_step` through one static field in the world frame (no time blend, no frame
    maps): the same arithmetic, so the same positions bit for bit, without the branches."""
    k1x = k1y = k1z = 0.0
    k2x = k2y = k2z = 0.0
    k3x = k3y = k3z = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    ins = False
    for st in range(stages):
        px, py, pz = _stage_point(x, y, z, h, A, st, k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z)
        vx, vy, vz, si, ck, cb = sample3m(f, px, py, pz, method, ck, cb)
        kx = M[0, 0] * vx + M[0, 1] * vy + M[0, 2] * vz
        ky = M[1, 0] * vx + M[1, 1] * vy + M[1, 2] * vz
        kz = M[2, 0] * vx + M[2, 1] * vy + M[2, 2] * vz
        b = B[st]
        sx += b * kx
        sy += b * ky
        sz += b * kz
        if st == 0:
            ins = si
        k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z = _keep_stage(
            st, kx, ky, kz, k1x, k1y, k1z, k2x, k2y, k2z, k3x, k3y, k3z
        )
    return x + h * sx, y + h * sy, z + h * sz, ins, ck, cb


@numba.njit(**_POINT)
def _advect_static_point(t, v, m, e, xyz_is, n, h, steps, RA, RB, stages, method, M, rec, A, s0):
    """Point ``n`` of :func:`advect_static_kernel` (arguments as :func:`_advect_point`'s)."""
    f = (t, v, m, e)
    x, y, z, ck, cb = _load_point(xyz_is, n)
    for s in range(steps):
        x, y, z, ins, ck, cb = _rk_step_static(f, x, y, z, h, RA, RB, stages, method, M, ck, cb)
        _record(rec, A, s0 + s, n, x, y, z, ins)
    _store_point(xyz_is, n, x, y, z)


@numba.njit(**_POINTS)
def advect_static_kernel(f, xyz_is, clock, scheme, space, record):
    """:func:`advect_kernel` for one field tuple ``f`` held fixed in time, in the world frame
    (``advect_points``, and ``advect_sequence`` with ``time_interpolation="hold"``): one sample
    per stage, no blend weight, no frame maps.  Same arguments otherwise, same results."""
    t, v, m, e = f
    RA = scheme.a
    RB = scheme.b
    stages = scheme.stages
    method = scheme.method
    M = space.to_index
    A = space.to_world
    traj_ws = record.traj_ws
    inside = record.inside
    anchor_is = record.anchor_is
    anchor_ws = record.anchor_ws
    s0 = record.s0
    h = clock.h
    steps = clock.steps
    for n in numba.prange(xyz_is.shape[0]):
        _advect_static_point(
            t,
            v,
            m,
            e,
            xyz_is,
            np.int64(n),
            h,
            steps,
            RA,
            RB,
            stages,
            method,
            M,
            (traj_ws, inside, anchor_is, anchor_ws),
            A,
            s0,
        )


@numba.njit(**_POINT)
def _inside_point(ta, va, ma, ea, tb, vb, mb, eb, x, y, z, alpha, method):
    """Whether (x, y, z) sees an active voxel in the blend of the two fields at ``alpha``."""
    ins = False
    if 1.0 - alpha > 0.0:
        ins = sample3m_called((ta, va, ma, ea), x, y, z, method, np.int64(-2), np.int64(0))[3]
    if alpha > 0.0 and not ins:
        ins = sample3m_called((tb, vb, mb, eb), x, y, z, method, np.int64(-2), np.int64(0))[3]
    return ins


@numba.njit(**_POINTS)
def inside_kernel(fields, xyz_is, alpha, method, space, out):
    """Whether each point of ``xyz_is`` sees an active voxel in the blend at ``alpha``."""
    ta, va, ma, ea = fields[0]
    tb, vb, mb, eb = fields[1]
    for n in numba.prange(xyz_is.shape[0]):
        out[n] = _inside_point(ta, va, ma, ea, tb, vb, mb, eb, xyz_is[n, 0], xyz_is[n, 1], xyz_is[n, 2], alpha, method)

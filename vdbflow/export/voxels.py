"""`VoxelTable`: a growable sparse set of voxels with a vec3 value each (export's working store).

Voxels are keyed by one int64 per index coordinate ``(i, j, k)``:
``((i + 2**20) << 42) | ((j + 2**20) << 21) | (k + 2**20)``, so the six face
neighbours of a key are ``key +- 1``, ``key +- 2**21`` and ``key +- 2**42``.
The table is an open-addressing hash (linear probing, power-of-two slots, load
at most 1/2) over *dense* arrays in insertion order: keys, values (float64),
squared distances and a generation number.  Everything costs time and memory
proportional to the voxels stored, never to a bounding box.  The numba kernels
here are shared by :mod:`rasterize` and :mod:`dilate`.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import ExportError
from ..core.keys import KEY_BIAS, pack_keys, unpack_keys
from ..core.limits import check_allocation
from ._kernels import _fill_atlas, _leaf_keys, _rebuild, find, find_or_insert  # noqa: F401 (re-exported)

#: index coordinates must lie within +-COORD_LIMIT (the key packs 21 bits per axis)
COORD_LIMIT = KEY_BIAS - 64
EMPTY = np.int64(-1)
#: bytes per stored voxel: dense key, 3 float64 values, distance, generation, plus 2 slots (key, index)
BYTES_PER_VOXEL = 8 + 24 + 8 + 4 + 2 * (8 + 8)


def pack(ijk: np.ndarray) -> np.ndarray:
    """Pack integer index coordinates (N, 3) into int64 keys (N,)."""
    return pack_keys(ijk)


def unpack(keys: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pack`: (N,) int64 -> (N, 3) int32 index coordinates."""
    return unpack_keys(keys).astype(np.int32)


class VoxelTable:
    """A sparse voxel set with vec3 values; see the module docstring.

    Parameters
    ----------
    capacity : int
        Voxels it can hold before growing.
    what : str
        Names the data in a :class:`MemoryCapError`.
    """

    def __init__(self, capacity: int = 1 << 12, *, what: str = "voxel table"):
        self.what = what
        self.n = 0
        self._alloc(max(int(capacity), 64))

    def _alloc(self, capacity: int) -> None:
        bits = max(7, int(np.ceil(np.log2(capacity * 2))))
        cap = (1 << bits) // 2
        check_allocation(cap * BYTES_PER_VOXEL, f"{self.what} ({cap} voxels)")
        self.bits = bits
        self.capacity = cap
        self.slot_keys = np.full(1 << bits, -1, np.int64)
        self.slot_idx = np.zeros(1 << bits, np.int64)
        self.keys = np.empty(cap, np.int64)
        self.values = np.empty((cap, 3), np.float64)
        self.dist2 = np.empty(cap, np.float64)
        self.gen = np.empty(cap, np.int32)

    def clear(self) -> None:
        """Remove every voxel (keeps the allocation)."""
        self.n = 0
        self.slot_keys[:] = -1

    def reserve(self, count: int) -> None:
        """Make room for ``count`` voxels in total, keeping the stored ones (memory-capped)."""
        if count <= self.capacity:
            return
        new = self.capacity
        while new < count:
            new *= 2
        keys, values, dist2, gen, n = self.keys, self.values, self.dist2, self.gen, self.n
        self._alloc(new)
        self.keys[:n] = keys[:n]
        self.values[:n] = values[:n]
        self.dist2[:n] = dist2[:n]
        self.gen[:n] = gen[:n]
        _rebuild(self.slot_keys, self.slot_idx, self.bits, self.keys, n)

    def insert_with(self, kernel, *args, tail: tuple = ()) -> int:
        """Run a kernel that inserts voxels, ``kernel(*args, slot_keys, slot_idx, bits, keys, values,
        dist2, gen, *tail, n, capacity)``, returning the new count or -1 when it runs out of room;
        then its insertions are dropped (the table is back at ``n`` voxels), the table doubles and
        the kernel runs again.  Returns the new count (also ``self.n``)."""
        start = self.n
        while True:
            n = kernel(
                *args,
                self.slot_keys,
                self.slot_idx,
                self.bits,
                self.keys,
                self.values,
                self.dist2,
                self.gen,
                *tail,
                start,
                self.capacity,
            )
            if n >= 0:
                self.n = n
                return n
            _rebuild(self.slot_keys, self.slot_idx, self.bits, self.keys, start)
            self.reserve(self.capacity * 2)

    # -- results -------------------------------------------------------------------
    def coords(self) -> np.ndarray:
        """Index coordinates of the stored voxels, (n, 3) int32, insertion order."""
        return unpack(self.keys[: self.n])

    def vectors(self) -> np.ndarray:
        """Values of the stored voxels, (n, 3) float64 (a copy)."""
        return self.values[: self.n].copy()

    def leaf_atlas(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The voxels as a :class:`~vdbflow.SparseGrid` leaf atlas (float32 vec3 values).

        Returns ``(leaf_origins (L, 3) int32, leaf_values (L, 8, 8, 8, 3) float32,
        leaf_masks (L, 8, 8, 8) bool)``, leaves sorted by (i, j, k) like
        :meth:`SparseGrid.from_coords`; inactive voxels hold zero.
        """
        leaves = _leaf_keys(self.keys, self.n)
        nl = len(leaves)
        check_allocation(nl * 512 * 13, f"{self.what}: leaf atlas of {nl} leaves")
        lv = np.zeros((nl, 8, 8, 8, 3), np.float32)
        lm = np.zeros((nl, 8, 8, 8), np.bool_)
        _fill_atlas(self.keys, self.values, self.n, leaves, lv, lm)
        return unpack(leaves), lv, lm


def check_index_range(lo_is: np.ndarray, hi_is: np.ndarray, where: str) -> None:
    """Raise :class:`ExportError` if index-space bounds leave the packable range."""
    if np.any(np.asarray(lo_is) < -COORD_LIMIT) or np.any(np.asarray(hi_is) > COORD_LIMIT):

        def fmt(v):  # floats: a huge or infinite coordinate has no int64
            return "[" + ", ".join(f"{float(x):.6g}" for x in np.asarray(v, np.float64).reshape(-1)) + "]"

        raise ExportError(
            f"{where}: the geometry spans index coordinates {fmt(np.floor(lo_is))} .. "
            f"{fmt(np.ceil(hi_is))}, beyond +-{COORD_LIMIT} voxels; "
            "use a larger voxel size or an --origin nearer the geometry"
        )

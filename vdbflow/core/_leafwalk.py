"""Compiled walks over a leaf atlas: the active voxels of leaves as flat arrays.

Owns the numba kernels behind :meth:`SparseGrid.coords` and
:meth:`SparseGrid.values`.  Each visits a leaf's value mask eight voxels (one
z-row, one 64-bit word) at a time, skips empty rows, and writes each active
voxel's coordinates or value once, straight into the result: no index arrays,
no boolean-mask gather, no concatenation.  numba is imported on first use.
"""

from __future__ import annotations

import sys

import numpy as np

_KERNELS = None


def _kernels():
    global _KERNELS
    if _KERNELS is None:
        from .jit import numba

        @numba.njit(cache=True, nogil=True)
        def coords(rows, shifts, origins, out):  # pragma: no cover - compiled
            # rows: (L, 64) uint64 views of the (L, 512) bool masks, one word per z-row;
            # voxel z of a row is the byte at bit shifts[z] of its word
            k = 0
            for leaf in range(rows.shape[0]):
                ox, oy, oz = origins[leaf, 0], origins[leaf, 1], origins[leaf, 2]
                for r in range(64):
                    w = rows[leaf, r]
                    if w == 0:
                        continue
                    x = ox + (r >> 3)
                    y = oy + (r & 7)
                    for z in range(8):
                        if (w >> shifts[z]) & np.uint64(255):
                            out[k, 0] = x
                            out[k, 1] = y
                            out[k, 2] = oz + z
                            k += 1
            return k

        @numba.njit(cache=True, nogil=True)
        def values(rows, shifts, vals, out):  # pragma: no cover - compiled
            # vals: (L, 512, C) leaf values; out: (N, C).  C is 1 or 3 in practice: written
            # out for those, so the copy is a few moves, not a loop
            comps = vals.shape[2]
            k = 0
            for leaf in range(rows.shape[0]):
                for r in range(64):
                    w = rows[leaf, r]
                    if w == 0:
                        continue
                    for z in range(8):
                        if (w >> shifts[z]) & np.uint64(255):
                            i = r * 8 + z
                            if comps == 3:
                                out[k, 0] = vals[leaf, i, 0]
                                out[k, 1] = vals[leaf, i, 1]
                                out[k, 2] = vals[leaf, i, 2]
                            elif comps == 1:
                                out[k, 0] = vals[leaf, i, 0]
                            else:
                                for c in range(comps):
                                    out[k, c] = vals[leaf, i, c]
                            k += 1
            return k

        _KERNELS = (coords, values)
    return _KERNELS


#: the first bit of the byte of a row's word that holds voxel z of the row
_SHIFTS = (
    np.arange(8, dtype=np.uint64) * np.uint64(8)
    if sys.byteorder == "little"
    else (7 - np.arange(8, dtype=np.uint64)) * np.uint64(8)
)


def _rows(masks: np.ndarray) -> np.ndarray:
    """The (L, 8, 8, 8) bool masks as (L, 64) native uint64 words, one a z-row."""
    m = np.ascontiguousarray(masks).reshape(-1, 512)
    return m.view(np.uint8).view(np.uint64).reshape(-1, 64)


def active_coords(masks: np.ndarray, origins: np.ndarray, count: int) -> np.ndarray:
    """Coordinates (count, 3) int32 of the active voxels of leaves ``origins`` (L, 3) with
    ``masks`` (L, 8, 8, 8) bool, in leaf order then OpenVDB's offset order (x major)."""
    out = np.empty((count, 3), np.int32)
    if count:
        n = _kernels()[0](_rows(masks), _SHIFTS, np.ascontiguousarray(origins, np.int32), out)
        assert n == count
    return out


def active_values(masks: np.ndarray, leaf_values: np.ndarray, count: int) -> np.ndarray:
    """Values (count,) or (count, C) of the active voxels, aligned with :func:`active_coords`."""
    n_leaves = len(masks)
    vshape = leaf_values.shape[4:]
    comps = int(np.prod(vshape)) if vshape else 1
    out = np.empty((count, comps), leaf_values.dtype)
    if count:
        vals = np.ascontiguousarray(leaf_values).reshape(n_leaves, 512, comps)
        if vals.dtype == np.bool_:
            vals, o = vals.view(np.uint8), out.view(np.uint8)
        else:
            o = out
        n = _kernels()[1](_rows(masks), _SHIFTS, vals, o)
        assert n == count
    return out.reshape(count, *vshape)

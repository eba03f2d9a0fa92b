"""The 21-bit key packing of integer coordinates: ``((i + 2**20) << 42) | ((j + 2**20) << 21) | (k + 2**20)``.

Keys sort like (i, j, k) and are exact for coordinates in ``[-2**20, 2**20)``.  The numba kernel
modules (``field._kernels``, ``export._kernels``) pack inside their kernels with these constants:
a jitted packer imported from here would be inlined across files, which numba's cache cannot track.
"""

from __future__ import annotations

import numpy as np

__all__ = ["KEY_BIAS", "KEY_BITS", "KEY_MASK", "pack_keys", "unpack_keys"]

#: bits per axis, the bias that makes coordinates non-negative, and the mask of one axis
KEY_BITS = 21
KEY_BIAS = 1 << (KEY_BITS - 1)
KEY_MASK = (1 << KEY_BITS) - 1


def pack_keys(ijk) -> np.ndarray:
    """Integer coordinates (N, 3) -> int64 keys (N,) (no range check: see the callers)."""
    c = np.asarray(ijk, dtype=np.int64) + KEY_BIAS
    return (c[:, 0] << (2 * KEY_BITS)) | (c[:, 1] << KEY_BITS) | c[:, 2]


def unpack_keys(keys) -> np.ndarray:
    """Inverse of :func:`pack_keys`: int64 keys (N,) -> int64 coordinates (N, 3)."""
    k = np.asarray(keys, dtype=np.int64)
    return np.stack([(k >> (2 * KEY_BITS)) & KEY_MASK, (k >> KEY_BITS) & KEY_MASK, k & KEY_MASK], axis=1) - KEY_BIAS

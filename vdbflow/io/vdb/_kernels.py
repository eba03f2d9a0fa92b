"""The numba kernels of the .vdb reader, at module level so numba's on-disk cache serves them.

Owns: the walk over the leaf headers of a buffer section (``scan``), the check of
every blosc block's header (``check_blosc``), the copy of uncompressed blocks
(``copy_raw``), and the placing of stored leaf values in their voxels (``expand``
in place, ``scatter`` from a packed array).  The kernels return status codes
(``vdbflow.io.vdb._reader`` turns them into the errors); none allocates.

Kept out of ``_reader`` and imported on first use, so that importing
:mod:`vdbflow.io.vdb` does not import numba.  Kernels defined as closures (they
were, inside factory functions) are compiled again in every process: numba keys
the cache of a closure on its pickled free variables, and a pickled dispatcher
differs from one process to the next.
"""

from __future__ import annotations

from ...core.jit import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def le(u8, p, n):  # pragma: no cover - compiled
    """The little-endian integer of ``n`` bytes at ``u8[p]``."""
    v = np.int64(0)
    for k in range(n - 1, -1, -1):
        v = (v << 8) | np.int64(u8[p + k])
    return v


@numba.njit(cache=True, nogil=True)
def scan(
    u8, pos, end, counts, mask_comp, half, compressed, isz, fsz, st, ln, nb, comp, modes, ext
):  # pragma: no cover - compiled
    """Walk the headers of the leaf blocks of a buffer section (the checks of the Python loop
    it replaced); returns (status, leaf, position for the message, value for the message,
    end position)."""
    for i in range(counts.shape[0]):
        start = pos
        p = pos + 64  # the value mask repeats the topology's (OpenVDB uses the topology's)
        if p + 1 > end:
            return 1, i, start, 0, pos
        m = u8[p]
        p += 1
        if m:
            if m > 6:
                return 2, i, p - 1, m, pos
            modes[i] = m
            if m == 2 or m == 4 or m == 5:
                ext[i, 0] = p
                p += fsz
                if m == 5:
                    ext[i, 1] = p
                    p += fsz
            if m == 3 or m == 4 or m == 5:
                ext[i, 2] = p
                p += 64
            if p > end:
                return 3, i, start, 0, pos
        n = counts[i] if (mask_comp and m != 6) else 512
        want = n * isz
        nb[i] = want
        if half and n == 0:
            st[i], ln[i], nb[i], comp[i] = p, 0, 0, False  # no block at all for zero half values
        elif compressed:
            if p + 8 > end:
                return 3, i, start, 0, pos
            size = le(u8, p, 8)
            p += 8
            if size <= 0:
                if -size != want:
                    return 4, i, p - 8, -size, pos
                st[i], ln[i], comp[i] = p, want, False
                p += want
            else:
                st[i], ln[i], comp[i] = p, size, True
                p += size
        else:
            st[i], ln[i], comp[i] = p, want, False
            p += want
        if p > end:
            return 3, i, start, 0, pos
        pos = p
    return 0, 0, 0, 0, pos


@numba.njit(cache=True, nogil=True)
def check_blosc(u8, st, ln, nb, comp):  # pragma: no cover - compiled
    """Check the header of every blosc block; returns (status, leaf, header's size)."""
    # header: version, codec version, flags, typesize (u8), nbytes, blocksize, cbytes (u32)
    for i in range(st.shape[0]):
        if not comp[i]:
            continue
        s = st[i]
        if ln[i] < 16:
            return 1, i, 0
        bflags = u8[s + 2]
        typesize = u8[s + 3]
        n = le(u8, s + 4, 4)
        blocksize = le(u8, s + 8, 4)
        cbytes = le(u8, s + 12, 4)
        if (
            n != nb[i]
            or cbytes != ln[i]
            or typesize == 0
            or (n != 0 and not (0 < blocksize <= max(n, 1 << 16)))
            or ((bflags & 2) != 0 and cbytes != n + 16)
        ):
            return 2, i, n
    return 0, 0, 0


@numba.njit(cache=True, nogil=True)
def copy_raw(u8, st, nb, dst, out):  # pragma: no cover - compiled
    """Copy the uncompressed blocks to their places in ``out``."""
    for i in range(st.shape[0]):
        out[dst[i] : dst[i] + nb[i]] = u8[st[i] : st[i] + nb[i]]


@numba.njit(cache=True, nogil=True)
def expand(values, stored, plain, bg):  # pragma: no cover - compiled
    """Spread each leaf's stored values (packed at the start of its row) to their voxels,
    back to front in place, and fill the rest with the background."""
    comps = values.shape[2]
    for leaf in range(values.shape[0]):
        k = 0
        for i in range(512):
            k += stored[leaf, i]
        if k == 512:
            continue  # every value stored: already in place
        k -= 1
        fill = plain[leaf]
        for i in range(511, -1, -1):
            if k < 0 and not fill:
                break  # the rest of the row is in place and keeps its special fill
            if stored[leaf, i]:
                if k != i:
                    if comps == 3:
                        values[leaf, i, 0] = values[leaf, k, 0]
                        values[leaf, i, 1] = values[leaf, k, 1]
                        values[leaf, i, 2] = values[leaf, k, 2]
                    else:
                        for j in range(comps):
                            values[leaf, i, j] = values[leaf, k, j]
                k -= 1
            elif fill:
                if comps == 3:
                    values[leaf, i, 0] = bg[0]
                    values[leaf, i, 1] = bg[1]
                    values[leaf, i, 2] = bg[2]
                else:
                    for j in range(comps):
                        values[leaf, i, j] = bg[j]


@numba.njit(cache=True, nogil=True)
def scatter(values, stored, plain, flat, bg):  # pragma: no cover - compiled
    """Place the packed stored leaf values and fill the rest with the background."""
    k = 0
    comps = values.shape[2]
    for leaf in range(values.shape[0]):
        fill = plain[leaf]
        for i in range(512):
            if stored[leaf, i]:
                for j in range(comps):
                    values[leaf, i, j] = flat[k, j]
                k += 1
            elif fill:
                for j in range(comps):
                    values[leaf, i, j] = bg[j]

"""Writing :class:`~vdbflow.SparseGrid` objects as OpenVDB files (format version 224).

Owns: the canonical encoding of a grid -- header, unique grid names, typed
metadata, the transform's map, the 5-4-3 tree built from the leaf atlas and
the active tiles, per-node mask compression and zip/blosc blocks -- and the
atomic write (temporary name, then ``os.replace``).

Every active voxel keeps its value and its active state, also where the value
equals the background; inactive voxel values inside leaves are kept as well.
"""

from __future__ import annotations

import hashlib
import os
import struct
import tempfile
import uuid
import zlib

import numpy as np

from ...core.errors import VdbflowError, VdbFormatError
from ...core.files import publish
from ...core.grid import SparseGrid, leaf_keys
from ...core.limits import check_allocation
from . import _format as F

_COMPRESSION = {
    "blosc": F.COMPRESS_BLOSC | F.COMPRESS_ACTIVE_MASK,
    "zip": F.COMPRESS_ZIP | F.COMPRESS_ACTIVE_MASK,
    "none": F.COMPRESS_ACTIVE_MASK,
}
_UINT = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


# -- metadata -------------------------------------------------------------------------------


def _encode_meta_value(key: str, v) -> tuple[str, bytes]:
    if isinstance(v, (bool, np.bool_)):
        return "bool", bytes([1 if v else 0])
    if isinstance(v, str):
        return "string", v.encode("utf-8")
    if isinstance(v, np.int32):
        return "int32", struct.pack("<i", int(v))
    if isinstance(v, (int, np.int64)):
        if not -(1 << 63) <= int(v) < (1 << 63):
            raise VdbFormatError(f"metadata {key!r}: {v} does not fit in an int64")
        return "int64", struct.pack("<q", int(v))
    if isinstance(v, np.float32):
        return "float", struct.pack("<f", float(v))
    if isinstance(v, (float, np.float64)):
        return "double", struct.pack("<d", float(v))
    if isinstance(v, np.ndarray):
        suffix = {np.dtype(np.int32): "i", np.dtype(np.float32): "s", np.dtype(np.float64): "d"}.get(v.dtype)
        if suffix is not None:
            if v.shape in ((2,), (3,), (4,)):
                return f"vec{v.shape[0]}{suffix}", v.astype(v.dtype.newbyteorder("<")).tobytes()
            if v.shape in ((3, 3), (4, 4)) and suffix != "i":
                return f"mat{v.shape[0]}{suffix}", v.astype(v.dtype.newbyteorder("<")).tobytes()
    raise VdbFormatError(
        f"metadata {key!r}: cannot store a {type(v).__name__}"
        f"{' ' + str(v.dtype) + ' ' + str(v.shape) if isinstance(v, np.ndarray) else ''} "
        "(use str, bool, int, float, numpy int32/int64/float32/float64 scalars, or int32/float32/float64 "
        "arrays of shape (2,), (3,), (4,), (3, 3), (4, 4))"
    )


def _encode_metamap(items: dict) -> bytes:
    out = [struct.pack("<I", len(items))]
    for key, v in items.items():
        tname, payload = _encode_meta_value(key, v)
        out += [_string(key), _string(tname), struct.pack("<I", len(payload)), payload]
    return b"".join(out)


# -- transform --------------------------------------------------------------------------------


def _scale_block(s: np.ndarray) -> bytes:
    inv = 1.0 / s
    return np.concatenate([s, np.abs(s), inv, inv * inv, inv / 2]).astype("<f8").tobytes()


def _encode_transform(t) -> bytes:
    a, tr, mt = t.linear, t.translation, t.map_type
    diag = np.array_equal(a, np.diag(np.diag(a)))
    s = np.diag(a).copy()
    no_t = not np.any(tr)
    if mt == "UniformScaleMap" and diag and no_t and s[0] == s[1] == s[2]:
        return _string(mt) + _scale_block(s)
    if mt == "ScaleMap" and diag and no_t:
        return _string(mt) + _scale_block(s)
    if mt == "UniformScaleTranslateMap" and diag and s[0] == s[1] == s[2]:
        return _string(mt) + tr.astype("<f8").tobytes() + _scale_block(s)
    if mt == "ScaleTranslateMap" and diag:
        return _string(mt) + tr.astype("<f8").tobytes() + _scale_block(s)
    if mt == "TranslationMap" and np.array_equal(a, np.eye(3)):
        return _string(mt) + tr.astype("<f8").tobytes()
    name = "UnitaryMap" if mt == "UnitaryMap" and no_t else "AffineMap"
    return _string(name) + t.matrix.T.astype("<f8").tobytes()


# -- values -------------------------------------------------------------------------------------


class _Enc:
    """Per-grid encoding settings."""

    def __init__(self, info: F.ValueTypeInfo, half: bool, flags: int, name: str):
        self.info = info
        self.half = half
        self.flags = flags
        self.name = name
        self.comps = info.components
        self.full_dt = info.dtype
        self.stored_dt = np.dtype("<f2") if half else info.dtype
        self.ubits = _UINT[self.stored_dt.itemsize]

    def truncate(self, v: np.ndarray) -> np.ndarray:
        """Values as they will read back (half precision when saving as half), full dtype."""
        v = np.asarray(v, self.full_dt)
        return v.astype(np.float16).astype(self.full_dt) if self.half else v

    def block(self, raw: bytes) -> bytes:
        """One data block: zip/blosc with its int64 size, or the raw bytes."""
        f = self.flags
        if self.half and not raw:
            return b""  # OpenVDB writes no block at all for zero half values
        if f & F.COMPRESS_BLOSC:
            if not raw:
                return struct.pack("<q", 0)
            comp = _blosc_compress()(raw)
            return struct.pack("<q", len(comp)) + comp
        if f & F.COMPRESS_ZIP:
            comp = zlib.compress(raw, 6)
            if len(comp) < len(raw):
                return struct.pack("<q", len(comp)) + comp
            return struct.pack("<q", -len(raw)) + raw
        return raw


_BLOSC = None


def _blosc_compress():
    """blosc with OpenVDB's settings (lz4, level 9, byte shuffle, 4-byte items)."""
    global _BLOSC
    if _BLOSC is None:
        import blosc

        ext = getattr(blosc, "blosc_extension", None)
        if ext is not None and hasattr(ext, "compress"):  # the checks of blosc.compress cost more than lz4
            shuffle = blosc.SHUFFLE
            _BLOSC = lambda raw: ext.compress(raw, 4, 9, shuffle, "lz4")  # noqa: E731
        else:  # pragma: no cover - other builds of the blosc module

            def _BLOSC(raw):
                return blosc.compress(
                    raw,
                    typesize=4,
                    clevel=9,
                    shuffle=blosc.SHUFFLE,  # noqa: E731
                    cname="lz4",
                )

    return _BLOSC


_MODES = None


def _leaf_modes_kernel():
    """Compiled: per leaf, the mask-compression mode (0, 1, 2 or 6) and its first inactive voxel."""
    global _MODES
    if _MODES is None:
        from ...core.jit import numba

        @numba.njit(cache=True, nogil=True)
        def leaf_modes(vb, masks, bgb, nbgb, modes, first):  # pragma: no cover - compiled
            comps = vb.shape[2]
            for leaf in range(vb.shape[0]):
                is_bg = True
                is_nbg = True
                is_one = True
                f = -1
                for i in range(512):
                    if masks[leaf, i]:
                        continue
                    if f < 0:
                        f = i
                    for j in range(comps):
                        v = vb[leaf, i, j]
                        if v != bgb[j]:
                            is_bg = False
                        if v != nbgb[j]:
                            is_nbg = False
                        if v != vb[leaf, f, j]:
                            is_one = False
                    if not (is_bg or is_nbg or is_one):
                        break
                first[leaf] = max(f, 0)
                if is_bg:
                    modes[leaf] = 0
                elif is_nbg:
                    modes[leaf] = 1
                elif is_one:
                    modes[leaf] = 2
                else:
                    modes[leaf] = 6

        _MODES = leaf_modes
    return _MODES


def _negative(info, v):
    if info.dtype.kind == "u":
        return (v == 0).astype(v.dtype)
    with np.errstate(over="ignore"):
        return np.negative(v)


def _node_values(enc: _Enc, values: np.ndarray, active: np.ndarray, child: np.ndarray, bg: np.ndarray) -> bytes:
    """Mode byte, inactive values and data block of one internal node.

    values (N, C) full dtype (already truncated), active and child (N,) bool.
    """
    info = enc.info
    inactive = ~active & ~child
    vb = values.view(_UINT[info.dtype.itemsize])
    bgb = bg.view(_UINT[info.dtype.itemsize])
    mode, extra = F.NO_MASK_AND_ALL_VALS, b""
    inact_vals = vb[inactive]
    if not enc.flags & F.COMPRESS_ACTIVE_MASK:
        pass  # without mask compression every value is stored
    elif not len(inact_vals) or np.all(inact_vals == bgb):
        mode = F.NO_MASK_OR_INACTIVE_VALS
    else:
        nbg = _negative(info, bg).view(_UINT[info.dtype.itemsize])
        v0 = inact_vals[0]
        if np.all(inact_vals == nbg):
            mode = F.NO_MASK_AND_MINUS_BG
        elif np.all(inact_vals == v0):
            mode = F.NO_MASK_AND_ONE_INACTIVE_VAL
            extra = v0.view(info.dtype).astype(info.dtype.newbyteorder("<")).tobytes()
    if mode == F.NO_MASK_AND_ALL_VALS:
        vals = values.copy()
        vals[child] = 0
    else:
        vals = values[active]
    raw = vals.astype(enc.stored_dt).tobytes()
    return bytes([mode]) + extra + enc.block(raw)


def _leaf_buffers(enc: _Enc, origins: np.ndarray, values: np.ndarray, masks: np.ndarray, bg: np.ndarray) -> bytes:
    """The buffer section: every leaf's mask, mode, inactive values and data block."""
    info = enc.info
    nleaves = len(origins)
    packed = np.packbits(masks.reshape(nleaves, 512), axis=1, bitorder="little")
    if info.name in F.BIT_LEAF_RECORDS:
        rec = np.empty(nleaves, F.BIT_LEAF_RECORDS[info.name])
        rec["m"], rec["o"] = packed, origins
        if info.name == "bool":
            rec["v"] = np.packbits(values.reshape(nleaves, 512).astype(bool), axis=1, bitorder="little")
        return rec.tobytes()
    comps = enc.comps
    v = enc.truncate(values).reshape(nleaves, 512, comps)
    m = masks.reshape(nleaves, 512)
    ub = _UINT[info.dtype.itemsize]
    vb = v.view(ub)
    bgb = np.ascontiguousarray(bg.view(ub))
    nbgb = np.ascontiguousarray(_negative(info, bg).view(ub))
    modes = np.empty(nleaves, np.uint8)
    first = np.empty(nleaves, np.int64)
    _leaf_modes_kernel()(np.ascontiguousarray(vb), np.ascontiguousarray(m), bgb, nbgb, modes, first)
    if not enc.flags & F.COMPRESS_ACTIVE_MASK:
        modes[:] = F.NO_MASK_AND_ALL_VALS  # without mask compression every value is stored
    first_vals = {}
    for i in np.flatnonzero(modes == F.NO_MASK_AND_ONE_INACTIVE_VAL).tolist():
        first_vals[i] = v[i, first[i]].astype(info.dtype.newbyteorder("<")).tobytes()
    sv = v if not enc.half else v.astype(np.float16)
    sub = _UINT[enc.stored_dt.itemsize]
    packed_vals = np.empty((nleaves * 512, comps), sub)
    ends = np.empty(nleaves, np.int64)
    _pack_kernel()(np.ascontiguousarray(sv.view(sub)), np.ascontiguousarray(m), modes, packed_vals, ends)
    isz = enc.stored_dt.itemsize * comps
    flat = memoryview(packed_vals.reshape(-1).view(np.uint8))
    ends_l = (ends * isz).tolist()
    packed_b = packed.tobytes()
    modes_l = modes.tolist()
    mode_bytes = [bytes((k,)) for k in range(7)]
    out = []
    add = out.append
    start = 0
    if enc.flags & F.COMPRESS_BLOSC and not enc.half:
        compress = _blosc_compress()
        pack_size = struct.Struct("<q").pack
        no_values = pack_size(0)

        def add_block(raw) -> None:  # enc.block for blosc, without its checks and a copy on every leaf
            if raw:
                comp = compress(raw)
                add(pack_size(len(comp)))
                add(comp)
            else:
                add(no_values)

    else:

        def add_block(raw) -> None:
            add(enc.block(raw))

    for i in range(nleaves):
        end = ends_l[i]
        md = modes_l[i]
        add(packed_b[64 * i : 64 * i + 64])
        add(mode_bytes[md])
        if md == F.NO_MASK_AND_ONE_INACTIVE_VAL:
            add(first_vals[i])
        add_block(flat[start:end])
        start = end
    return b"".join(out)


_PACK = None


def _pack_kernel():
    """Compiled: the values each leaf stores (its active ones, or all 512 in mode 6), packed
    one leaf after the other; ``ends[l]`` is the number of values up to leaf ``l``."""
    global _PACK
    if _PACK is None:
        from ...core.jit import numba

        @numba.njit(cache=True, nogil=True)
        def pack(vb, masks, modes, out, ends):  # pragma: no cover - compiled
            comps = vb.shape[2]
            k = 0
            for leaf in range(vb.shape[0]):
                every = modes[leaf] == 6
                for i in range(512):
                    if every or masks[leaf, i]:
                        for j in range(comps):
                            out[k, j] = vb[leaf, i, j]
                        k += 1
                ends[leaf] = k

        _PACK = pack
    return _PACK


# -- tree --------------------------------------------------------------------------------------


def _split_tiles(g: SparseGrid):
    """Active tiles as (origins (T,3) int64, sizes (T,), values (T,C)) of sizes 8, 128, 4096."""
    o = g.tile_origins.astype(np.int64)
    s = g.tile_sizes.astype(np.int64)
    v = g.tile_values.reshape(len(s), g.components)
    outs_o, outs_s, outs_v = [], [], []
    for size in np.unique(s).tolist():
        sel = s == size
        if size in (8, 128, 4096):
            outs_o.append(o[sel])
            outs_s.append(s[sel])
            outs_v.append(v[sel])
            continue
        sub = next((t for t in (4096, 128, 8) if t <= size and size % t == 0), None)
        if sub is None:
            raise VdbFormatError(
                f"grid {g.name!r}: an active tile of edge {size} cannot be stored (edges must be "
                "multiples of 8); use SparseGrid.expand_tiles() first"
            )
        k = size // sub
        check_allocation(int(sel.sum()) * k**3 * 40, f"splitting the tiles of grid {g.name!r}")
        r = np.arange(k, dtype=np.int64) * sub
        grid3 = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        outs_o.append((o[sel][:, None, :] + grid3[None]).reshape(-1, 3))
        outs_s.append(np.full(int(sel.sum()) * k**3, sub, np.int64))
        outs_v.append(np.repeat(v[sel], k**3, axis=0))
    if not outs_o:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros((0, v.shape[1]), v.dtype)
    return np.concatenate(outs_o), np.concatenate(outs_s), np.concatenate(outs_v)


def _local_offset(o: np.ndarray, parent: np.ndarray, child_log2: int, log2: int) -> np.ndarray:
    x = (o - parent) >> child_log2
    return (x[:, 0] << (2 * log2)) | (x[:, 1] << log2) | x[:, 2]


def _encode_tree(g: SparseGrid, enc: _Enc) -> bytes:
    info = enc.info
    comps = enc.comps
    bg = enc.truncate(g.background).reshape(comps)
    origins = g.leaf_origins.astype(np.int64)
    t_o, t_s, t_v = _split_tiles(g)
    t_v = enc.truncate(t_v).reshape(-1, comps)
    if info.name == "mask":
        t_v = np.ones_like(t_v)
    # inactive tiles that are not the background (a level set's inside) go where active ones go, with
    # their value-mask bit off
    n_inact = len(g.inactive_tile_sizes)
    t_a = np.ones(len(t_s) + n_inact, bool)
    if n_inact:
        t_a[len(t_s) :] = False
        t_o = np.concatenate([t_o, g.inactive_tile_origins.astype(np.int64)])
        t_s = np.concatenate([t_s, g.inactive_tile_sizes.astype(np.int64)])
        t_v = np.concatenate([t_v, enc.truncate(g.inactive_tile_values).reshape(-1, comps).astype(t_v.dtype)])
    o5 = origins & ~np.int64(4095)
    o4 = origins & ~np.int64(127)
    order = np.lexsort((leaf_keys(origins >> 3), leaf_keys(o4 >> 3), leaf_keys(o5 >> 3)))
    origins, o4, o5 = origins[order], o4[order], o5[order]
    values = g.leaf_values[order]
    masks = g.leaf_masks[order]
    if len(origins) > 1 and np.any(np.all(origins[1:] == origins[:-1], axis=1)):
        raise VdbFormatError(f"grid {g.name!r}: two leaves share an origin")

    root_t = t_s == 4096
    mid_t = t_s == 128
    low_t = t_s == 8
    # every level-5 node: from leaves and from the 128 / 8 tiles inside it
    tile_o5 = t_o[~root_t] & ~np.int64(4095)
    all_o5 = np.concatenate([o5, tile_o5]) if len(tile_o5) else o5
    if len(all_o5):
        k5 = np.unique(leaf_keys(all_o5 >> 3))
        nodes5 = np.unique(all_o5, axis=0)  # same order as the keys (lexicographic)
    else:
        k5 = np.zeros(0, np.int64)
        nodes5 = np.zeros((0, 3), np.int64)
    rt_o = t_o[root_t]
    if len(rt_o):
        ko = np.argsort(leaf_keys(rt_o >> 3))
        rt_o, rt_v, rt_a = rt_o[ko], t_v[root_t][ko], t_a[root_t][ko]
        if np.isin(leaf_keys(rt_o >> 3), k5).any():
            raise VdbFormatError(f"grid {g.name!r}: a 4096-tile overlaps leaves or smaller tiles")
        if len(rt_o) > 1 and np.any(np.diff(leaf_keys(rt_o >> 3)) == 0):
            raise VdbFormatError(f"grid {g.name!r}: two 4096-tiles share an origin")
    else:
        rt_v, rt_a = t_v[root_t], t_a[root_t]

    topo = [
        struct.pack("<i", 1),
        bg.astype(info.dtype.newbyteorder("<")).tobytes(),
        struct.pack("<II", len(rt_o), len(nodes5)),
    ]
    if len(rt_o):
        rec = np.empty(len(rt_o), [("c", "<i4", (3,)), ("v", info.dtype.newbyteorder("<"), (comps,)), ("a", "u1")])
        rec["c"], rec["v"], rec["a"] = rt_o, rt_v, rt_a.astype(np.uint8)
        topo.append(rec.tobytes())

    leaf_k5 = leaf_keys(o5 >> 3)
    leaf_k4 = leaf_keys(o4 >> 3)
    mid_o, mid_v, mid_a = t_o[mid_t], t_v[mid_t], t_a[mid_t]
    low_o, low_v, low_a = t_o[low_t], t_v[low_t], t_a[low_t]
    mid_k5 = leaf_keys((mid_o & ~np.int64(4095)) >> 3)
    low_k4 = leaf_keys((low_o & ~np.int64(127)) >> 3)
    low_k5 = leaf_keys((low_o & ~np.int64(4095)) >> 3)
    leaf_masks_packed = np.packbits(masks.reshape(len(origins), 512), axis=1, bitorder="little")
    if info.name == "mask":
        leaf_masks_packed = np.packbits(
            (masks & values.astype(bool)).reshape(len(origins), 512), axis=1, bitorder="little"
        )
    l_lo = np.searchsorted(leaf_k5, k5, "left")
    l_hi = np.searchsorted(leaf_k5, k5, "right")
    for n5 in range(len(k5)):
        origin5 = nodes5[n5]
        key5 = k5[n5]
        a, b = l_lo[n5], l_hi[n5]
        sub_k4 = leaf_k4[a:b]
        lows = np.flatnonzero(low_k5 == key5)
        mids = np.flatnonzero(mid_k5 == key5)
        n4_keys = np.unique(np.concatenate([sub_k4, low_k4[lows]]))
        n4_origins = (
            np.unique(np.concatenate([o4[a:b], low_o[lows] & ~np.int64(127)]), axis=0)
            if len(n4_keys)
            else np.zeros((0, 3), np.int64)
        )
        cmask = np.zeros(32768, bool)
        vmask = np.zeros(32768, bool)
        vals = np.empty((32768, comps), info.dtype)
        vals[...] = bg
        if len(n4_origins):
            cmask[_local_offset(n4_origins, origin5, 7, 5)] = True
        if len(mids):
            off = _local_offset(mid_o[mids], origin5, 7, 5)
            if cmask[off].any() or len(np.unique(off)) != len(off):
                raise VdbFormatError(f"grid {g.name!r}: a 128-tile overlaps leaves, 8-tiles or another 128-tile")
            vmask[off] = mid_a[mids]
            vals[off] = mid_v[mids]
        topo += [
            struct.pack("<3i", *origin5.tolist()),
            np.packbits(cmask, bitorder="little").tobytes(),
            np.packbits(vmask, bitorder="little").tobytes(),
            _node_values(enc, vals, vmask, cmask, bg),
        ]
        s_lo = np.searchsorted(sub_k4, n4_keys, "left") + a
        s_hi = np.searchsorted(sub_k4, n4_keys, "right") + a
        low_sub_k4 = low_k4[lows]
        for n4 in range(len(n4_keys)):
            origin4 = n4_origins[n4]
            la, lb = s_lo[n4], s_hi[n4]
            cm = np.zeros(4096, bool)
            vm = np.zeros(4096, bool)
            v4 = np.empty((4096, comps), info.dtype)
            v4[...] = bg
            cm[_local_offset(origins[la:lb], origin4, 3, 4)] = True
            tl = lows[low_sub_k4 == n4_keys[n4]]
            if len(tl):
                off = _local_offset(low_o[tl], origin4, 3, 4)
                if cm[off].any() or len(np.unique(off)) != len(off):
                    raise VdbFormatError(f"grid {g.name!r}: an 8-tile overlaps a leaf or another 8-tile")
                vm[off] = low_a[tl]
                v4[off] = low_v[tl]
            topo += [
                np.packbits(cm, bitorder="little").tobytes(),
                np.packbits(vm, bitorder="little").tobytes(),
                _node_values(enc, v4, vm, cm, bg),
                leaf_masks_packed[la:lb].tobytes(),
            ]
    buffers = _leaf_buffers(enc, origins.astype(np.int32), values, masks, bg)
    return b"".join(topo) + buffers


# -- grids and files -----------------------------------------------------------------------------


def _index_bbox(g: SparseGrid) -> np.ndarray | None:
    """Inclusive bbox (2, 3) of the active voxels and tiles, from 64-bit words of the masks."""
    lo, hi = [], []
    n = g.leaf_count
    if n:
        words = np.ascontiguousarray(g.leaf_masks).reshape(n, 512).view(np.uint64).reshape(n, 8, 8)  # (leaf, x, y)
        nz = words != 0
        any_x = nz.any(axis=2)
        any_y = nz.any(axis=1)
        zbits = np.bitwise_or.reduce(words.reshape(n, 64), axis=1)
        any_z = zbits[:, None].view(np.uint8).reshape(n, 8) != 0
        keep = any_x.any(axis=1)
        if keep.any():
            o = g.leaf_origins[keep].astype(np.int64)
            ax = np.stack([any_x[keep], any_y[keep], any_z[keep]], axis=1)  # (k, 3, 8)
            first = ax.argmax(axis=2)
            last = 7 - ax[:, :, ::-1].argmax(axis=2)
            lo.append((o + first).min(axis=0))
            hi.append((o + last).max(axis=0))
    if g.tile_count:
        o = g.tile_origins.astype(np.int64)
        lo.append(o.min(axis=0))
        hi.append((o + g.tile_sizes[:, None].astype(np.int64) - 1).max(axis=0))
    if not lo:
        return None
    return np.stack([np.min(lo, axis=0), np.max(hi, axis=0)])


def _grid_metadata(g: SparseGrid, half: bool, flags: int) -> dict:
    for k in g.metadata:
        if k in F.STANDARD_KEYS:
            raise VdbFormatError(
                f"grid {g.name!r}: metadata key {k!r} is reserved (it is written from the grid's own fields)"
            )
    meta = dict(g.metadata)
    meta["name"] = g.name
    meta["class"] = g.grid_class
    if g.vector_type is not None:
        meta["vector_type"] = g.vector_type
    bbox = _index_bbox(g)
    if bbox is not None:
        meta["file_bbox_min"] = bbox[0].astype(np.int32)
        meta["file_bbox_max"] = bbox[1].astype(np.int32)
    meta["file_voxel_count"] = np.int64(g.active_voxel_count)
    meta["file_mem_bytes"] = np.int64(g.leaf_values.nbytes + g.leaf_masks.nbytes // 8 + g.tile_values.nbytes)
    meta["file_compression"] = F.compression_to_string(flags)
    if half:
        meta["is_saved_as_half_float"] = True
    return meta


def _same_tree(a: SparseGrid, b: SparseGrid) -> bool:
    """True when ``b`` shares ``a``'s leaf arrays (then it is written as an instance of ``a``)."""
    return (
        a.value_type == b.value_type
        and a.leaf_values is b.leaf_values
        and a.leaf_masks is b.leaf_masks
        and np.array_equal(a.leaf_origins, b.leaf_origins)
        and np.array_equal(a.tile_origins, b.tile_origins)
        and np.array_equal(a.tile_sizes, b.tile_sizes)
        and a.tile_values.tobytes() == b.tile_values.tobytes()
        and np.array_equal(a.inactive_tile_origins, b.inactive_tile_origins)
        and a.inactive_tile_values.tobytes() == b.inactive_tile_values.tobytes()
        and a.background.tobytes() == b.background.tobytes()
    )


def _file_uuid(choice: str | None, body: bytes) -> bytes:
    """The 36 ASCII bytes of a file's UUID: derived from ``body`` (None), random, or given."""
    if choice is None:
        return str(uuid.UUID(bytes=hashlib.blake2b(body, digest_size=16).digest(), version=4)).encode("ascii")
    if choice == "random":
        return str(uuid.uuid4()).encode("ascii")
    try:
        return str(uuid.UUID(str(choice))).encode("ascii")
    except ValueError:
        raise VdbFormatError(f"file_uuid {choice!r} is not a UUID, None or 'random'") from None


def encode_file(
    grids, *, compression: str = "blosc", half: bool = False, flags: int | None = None, file_uuid: str | None = None
) -> bytes:
    """The bytes of a .vdb file holding ``grids`` (see :func:`vdbflow.io.vdb.write_grids`).

    ``file_uuid``: None (default) derives the file's UUID from everything else it
    holds, so equal grids give byte-equal files; ``"random"`` draws one; a UUID
    string is used as given.

    ``flags`` overrides ``compression`` with raw OpenVDB compression flags
    (``_format.COMPRESS_*``), e.g. 0 for no active-mask compression; for tests.
    """
    if flags is None:
        if compression not in _COMPRESSION:
            raise VdbFormatError(f"unknown compression {compression!r}; expected one of {sorted(_COMPRESSION)}")
        flags = _COMPRESSION[compression]
    grids = list(grids)
    for g in grids:
        if not isinstance(g, SparseGrid):
            raise VdbFormatError(f"write_grids needs SparseGrid objects, got {type(g).__name__}")
    head = [
        struct.pack("<qIIIB", F.MAGIC, F.FILE_VERSION, *F.LIBRARY_VERSION, 1),
        b"-" * 36,
        struct.pack("<I", 0),
        struct.pack("<i", len(grids)),
    ]
    out = [b"".join(head)]
    offset = len(out[0])
    counts: dict[str, int] = {}
    for g in grids:
        counts[g.name] = counts.get(g.name, 0) + 1
    used: set[str] = set()
    written: list[tuple[SparseGrid, str, bool]] = []
    for g in grids:
        name = g.name
        if not name or counts[name] > 1:
            name = f"{g.name}{F.NAME_SEP}0"
        n = 1
        while name in used:
            name = f"{g.name}{F.NAME_SEP}{n}"
            n += 1
        used.add(name)
        info = F.VALUE_TYPES[g.value_type]
        g_half = bool(half) and info.real
        enc = _Enc(info, g_half, flags, g.name)
        parent = next((u for (w, u, h) in written if h == g_half and _same_tree(w, g)), "")
        gtype = f"Tree_{g.value_type}{F.TREE_SUFFIX}" + (F.HALF_SUFFIX if g_half else "")
        try:
            body_head = (
                struct.pack("<I", flags)
                + _encode_metamap(_grid_metadata(g, g_half, flags))
                + _encode_transform(g.transform)
            )
            tree = b"" if parent else _encode_tree(g, enc)
        except VdbFormatError:
            raise
        except VdbflowError as exc:  # e.g. coordinates beyond what leaf keys can order
            raise VdbFormatError(f"grid {g.name!r}: {exc}") from None
        desc = _string(name) + _string(gtype) + _string(parent)
        grid_pos = offset + len(desc) + 24
        block_pos = grid_pos + len(body_head)
        end_pos = block_pos + len(tree)
        out += [desc, struct.pack("<qqq", grid_pos, block_pos, end_pos), body_head, tree]
        offset = end_pos
        written.append((g, name, g_half))
    data = b"".join(out)
    at = len(head[0])  # the UUID follows the magic, versions and offsets flag
    return data[:at] + _file_uuid(file_uuid, data) + data[at + 36 :]


def write_grids_impl(
    path,
    grids,
    *,
    compression: str = "blosc",
    half: bool = False,
    flags: int | None = None,
    file_uuid: str | None = None,
) -> None:
    p = os.fspath(path)
    try:
        data = encode_file(grids, compression=compression, half=half, flags=flags, file_uuid=file_uuid)
    except VdbFormatError as exc:
        raise VdbFormatError(f"{p}: cannot write: {exc}") from None
    d = os.path.dirname(os.path.abspath(p))
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=os.path.basename(p) + ".", suffix=".tmp", dir=d)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())  # the data are on disk before the name points to them
        publish(tmp, p)
        tmp = None
    except OSError as exc:
        raise VdbFormatError(f"{p}: cannot write ({exc.strerror or exc})") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass

"""Reading OpenVDB files (format versions 222-224) into :class:`~vdbflow.SparseGrid`.

Owns: the bounds-checked byte cursor, the file header, grid descriptors,
typed metadata, transforms (maps), and the tree decoder (root, internal
nodes 5 and 4, leaves 3; every compression flag and per-node mask mode).

Every size read from a file is checked against the bytes that remain and,
before a large allocation, against :func:`vdbflow.core.limits.check_allocation`;
corrupt input raises :class:`~vdbflow.VdbFormatError` naming the file and the
byte offset.
"""

from __future__ import annotations

import dataclasses
import os
import struct
import zlib
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from ...core.errors import UnsupportedGridError, VdbflowError, VdbFormatError
from ...core.grid import SparseGrid
from ...core.limits import check_allocation
from ...core.transform import Transform
from . import _format as F

_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_I64 = struct.Struct("<q")
_3I32 = struct.Struct("<3i")
_BLOSC_HEADER = struct.Struct("<BBBBIII")  # version, codec version, flags, typesize, nbytes, blocksize, cbytes
_BLOSC_MEMCPYED = 0x02  # the block holds the data uncompressed after the header

_METADATA_SIMPLE = {
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
    "float": np.dtype("<f4"),
    "double": np.dtype("<f8"),
}
_METADATA_ARRAYS = {
    "vec2i": ("<i4", (2,)),
    "vec2s": ("<f4", (2,)),
    "vec2d": ("<f8", (2,)),
    "vec3i": ("<i4", (3,)),
    "vec3s": ("<f4", (3,)),
    "vec3d": ("<f8", (3,)),
    "vec4i": ("<i4", (4,)),
    "vec4s": ("<f4", (4,)),
    "vec4d": ("<f8", (4,)),
    "mat3s": ("<f4", (3, 3)),
    "mat3d": ("<f8", (3, 3)),
    "mat4s": ("<f4", (4, 4)),
    "mat4d": ("<f8", (4, 4)),
}


class _Cursor:
    """A position in a byte buffer whose every read is bounds-checked."""

    __slots__ = ("buf", "pos", "end", "path")

    def __init__(self, buf, path: str, pos: int = 0):
        self.buf = buf
        self.pos = pos
        self.end = len(buf)
        self.path = path

    def fail(self, msg: str, pos: int | None = None):
        raise VdbFormatError(f"{self.path}: {msg} (at byte offset {self.pos if pos is None else pos})")

    def need(self, n: int, what: str) -> None:
        if n < 0 or n > self.end - self.pos:
            self.fail(f"truncated or corrupt file: {what} needs {n} bytes, {max(self.end - self.pos, 0)} remain")

    def take(self, n: int, what: str):
        self.need(n, what)
        p = self.pos
        self.pos = p + n
        return self.buf[p : p + n]

    def _unpack(self, st: struct.Struct, what: str):
        self.need(st.size, what)
        v = st.unpack_from(self.buf, self.pos)
        self.pos += st.size
        return v

    def u8(self, what: str) -> int:
        self.need(1, what)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def i32(self, what: str) -> int:
        return self._unpack(_I32, what)[0]

    def u32(self, what: str) -> int:
        return self._unpack(_U32, what)[0]

    def i64(self, what: str) -> int:
        return self._unpack(_I64, what)[0]

    def coord(self, what: str) -> tuple[int, int, int]:
        return self._unpack(_3I32, what)

    def string(self, what: str) -> str:
        n = self.u32(what + " length")
        return bytes(self.take(n, what)).decode("utf-8", "replace")

    def array(self, dtype, count: int, what: str) -> np.ndarray:
        dt = np.dtype(dtype)
        return np.frombuffer(self.take(dt.itemsize * count, what), dt)

    def seek(self, pos: int, what: str) -> None:
        if pos < 0 or pos > self.end:
            self.fail(f"corrupt file: {what} points to offset {pos}, outside the file of {self.end} bytes")
        self.pos = pos


# -- file header ---------------------------------------------------------------------------


@dataclass
class _FileHeader:
    version: int
    library: tuple[int, int]
    has_offsets: bool
    uuid: str
    metadata: dict
    grid_count: int


def _read_file_header(c: _Cursor) -> _FileHeader:
    if c.end < 8:
        c.fail(f"not an OpenVDB file (only {c.end} bytes)", 0)
    if c.i64("magic number") != F.MAGIC:
        c.fail("not an OpenVDB file (bad magic number)", 0)
    version = c.u32("file format version")
    if version < F.MIN_FILE_VERSION:
        c.fail(
            f"file format version {version} is older than 222, which vdbflow does not read "
            f"(re-save the file with OpenVDB 3 or newer)",
            8,
        )
    if version > F.FILE_VERSION:
        c.fail(f"file format version {version} is newer than {F.FILE_VERSION}, which vdbflow does not read", 8)
    major = c.u32("library major version")
    minor = c.u32("library minor version")
    has_offsets = c.u8("grid offsets flag") != 0
    uuid = bytes(c.take(36, "file UUID")).decode("ascii", "replace")
    meta = _read_metamap(c, "file metadata")
    count = c.i32("grid count")
    if count < 0 or count * 36 > c.end - c.pos:
        c.fail(f"corrupt file: grid count {count} does not fit in the remaining {c.end - c.pos} bytes")
    return _FileHeader(version, (major, minor), has_offsets, uuid, meta, count)


# -- metadata -----------------------------------------------------------------------------

_SKIP = object()


def _decode_meta(c: _Cursor, type_name: str, payload, key: str, pos: int) -> Any:
    n = len(payload)
    if type_name == "string":
        return bytes(payload).decode("utf-8", "replace")
    if type_name == "bool":
        if n != 1:
            c.fail(f"corrupt metadata {key!r}: a bool of {n} bytes", pos)
        return bool(payload[0])
    dt = _METADATA_SIMPLE.get(type_name)
    if dt is not None:
        if n != dt.itemsize:
            c.fail(f"corrupt metadata {key!r}: a {type_name} of {n} bytes", pos)
        return np.frombuffer(payload, dt)[0].astype(dt.type)
    spec = _METADATA_ARRAYS.get(type_name)
    if spec is not None:
        dt, shape = np.dtype(spec[0]), spec[1]
        if n != dt.itemsize * int(np.prod(shape)):
            c.fail(f"corrupt metadata {key!r}: a {type_name} of {n} bytes", pos)
        return np.frombuffer(payload, dt).reshape(shape).astype(dt.type)
    return _SKIP  # unknown or internal types (e.g. "__delayedload") are skipped


def _read_metamap(c: _Cursor, what: str) -> dict:
    count = c.u32(what + " count")
    if count * 12 > c.end - c.pos:
        c.fail(f"corrupt file: {what} claims {count} entries, more than the remaining bytes hold")
    out: dict[str, Any] = {}
    for _ in range(count):
        key = c.string(what + " name")
        type_name = c.string(f"type of metadata {key!r}")
        size = c.u32(f"size of metadata {key!r}")
        pos = c.pos
        value = _decode_meta(c, type_name, c.take(size, f"value of metadata {key!r}"), key, pos)
        if value is not _SKIP:
            out[key] = value
    return out


# -- transforms -----------------------------------------------------------------------------


def _read_transform(c: _Cursor, label: str) -> tuple[str, Transform | None]:
    map_type = c.string(f"{label}: map type")
    pos = c.pos
    m = np.eye(4)
    if map_type in ("UniformScaleMap", "ScaleMap"):
        v = c.array("<f8", 15, f"{label}: {map_type}")
        m[:3, :3] = np.diag(v[0:3])
    elif map_type in ("UniformScaleTranslateMap", "ScaleTranslateMap"):
        v = c.array("<f8", 18, f"{label}: {map_type}")
        m[:3, 3] = v[0:3]
        m[:3, :3] = np.diag(v[3:6])
    elif map_type == "TranslationMap":
        m[:3, 3] = c.array("<f8", 3, f"{label}: {map_type}")
    elif map_type in ("AffineMap", "UnitaryMap"):
        rows = c.array("<f8", 16, f"{label}: {map_type}").reshape(4, 4)
        m = rows.T.astype(np.float64)  # OpenVDB multiplies row vectors: xyz_ws = ijk @ M
    else:
        return map_type, None
    try:
        return map_type, Transform(m, map_type)
    except VdbflowError as exc:
        c.fail(f"{label}: invalid {map_type} ({exc})", pos)


# -- value decoding ---------------------------------------------------------------------------


def _decompress(c: _Cursor, flags: int, nbytes: int, what: str):
    """One data block of ``nbytes`` decoded bytes (OpenVDB's readData)."""
    if not flags & (F.COMPRESS_BLOSC | F.COMPRESS_ZIP):
        return c.take(nbytes, what)
    pos = c.pos
    size = c.i64(what + " size")
    if size <= 0:
        if -size != nbytes:
            c.fail(f"corrupt file: {what} holds {-size} bytes, expected {nbytes}", pos)
        return c.take(nbytes, what)
    chunk = c.take(size, what)
    if flags & F.COMPRESS_BLOSC:
        return _unblosc(c, chunk, nbytes, what, pos)
    return _unzip(c, chunk, nbytes, what, pos)


def _unblosc(c: _Cursor, chunk, nbytes: int, what: str, pos: int):
    import blosc

    if len(chunk) < 16:
        c.fail(f"corrupt blosc block in {what}", pos)
    _ver, _vlz, bflags, typesize, n, blocksize, cbytes = _BLOSC_HEADER.unpack_from(chunk, 0)
    if (
        n != nbytes
        or cbytes != len(chunk)
        or typesize == 0
        or (n and not 0 < blocksize <= max(n, 1 << 16))
        or (bflags & _BLOSC_MEMCPYED and cbytes != n + 16)
    ):
        c.fail(f"corrupt blosc block in {what} (header says {n} bytes, expected {nbytes})", pos)
    try:
        out = blosc.decompress(chunk)
    except Exception as exc:  # the blosc module raises several types
        c.fail(f"corrupt blosc block in {what} ({exc})", pos)
    if len(out) != nbytes:
        c.fail(f"corrupt blosc block in {what}: {len(out)} bytes, expected {nbytes}", pos)
    return out


def _unzip(c: _Cursor, chunk, nbytes: int, what: str, pos: int):
    d = zlib.decompressobj()
    try:
        out = d.decompress(chunk, nbytes + 1)
    except zlib.error as exc:
        c.fail(f"corrupt zip block in {what} ({exc})", pos)
    if len(out) != nbytes:
        c.fail(f"corrupt zip block in {what}: {len(out)} bytes or more, expected {nbytes}", pos)
    return out


def _negative(info: F.ValueTypeInfo, v: np.ndarray) -> np.ndarray:
    if info.dtype.kind == "u":  # bool / mask
        return (v == 0).astype(v.dtype)
    with np.errstate(over="ignore"):
        return np.negative(v)


@dataclass
class _Ctx:
    """What the tree decoder needs to know about one grid."""

    c: _Cursor
    info: F.ValueTypeInfo
    half: bool
    flags: int
    label: str
    background: np.ndarray | None = None  # shape (comps,)
    inactive: tuple | None = None  # collectors of non-background inactive tiles (origins, sizes, values)

    @property
    def stored_dtype(self) -> np.dtype:
        return np.dtype("<f2") if self.half else self.info.dtype

    @property
    def stored_itemsize(self) -> int:
        return self.stored_dtype.itemsize * self.info.components


def _read_node_values(ctx: _Ctx, count: int, active: np.ndarray) -> np.ndarray:
    """OpenVDB's readCompressedValues for one internal node: (count, comps) values."""
    c, info = ctx.c, ctx.info
    comps = info.components
    pos = c.pos
    mode = c.u8(f"{ctx.label}: node compression mode")
    if mode > 6:
        c.fail(f"corrupt file: {ctx.label}: unknown node compression mode {mode}", pos)
    bg = ctx.background
    in1 = bg
    in0 = bg if mode == F.NO_MASK_OR_INACTIVE_VALS else _negative(info, bg)
    if mode in (2, 4, 5):
        in0 = c.array(info.dtype, comps, f"{ctx.label}: inactive value")
        if mode == 5:
            in1 = c.array(info.dtype, comps, f"{ctx.label}: inactive value")
    sel = None
    if mode in (3, 4, 5):
        sel = np.unpackbits(c.array("u1", count // 8, f"{ctx.label}: selection mask"), bitorder="little").view(np.bool_)
    ntemp = count
    if ctx.flags & F.COMPRESS_ACTIVE_MASK and mode != F.NO_MASK_AND_ALL_VALS:
        ntemp = int(np.count_nonzero(active))
    if ctx.half and ntemp == 0:
        raw = b""  # OpenVDB writes no block at all for zero half values
    else:
        raw = _decompress(c, ctx.flags, ntemp * ctx.stored_itemsize, f"{ctx.label}: node values")
    stored = np.frombuffer(raw, ctx.stored_dtype).reshape(ntemp, comps).astype(info.native)
    if ntemp == count:
        return stored
    out = np.empty((count, comps), stored.dtype)
    out[...] = in0
    if sel is not None:
        out[sel] = in1
    out[active] = stored
    return out


def _bits(c: _Cursor, nbits: int, what: str) -> np.ndarray:
    return np.unpackbits(c.array("u1", nbits // 8, what), bitorder="little").view(np.bool_)


def _offsets_to_xyz(offsets: np.ndarray, log2: int) -> np.ndarray:
    o = offsets.astype(np.int64)
    m = (1 << log2) - 1
    return np.stack([o >> (2 * log2), (o >> log2) & m, o & m], axis=1)


@dataclass
class _Tree:
    background: np.ndarray
    leaf_origins: np.ndarray
    leaf_values: np.ndarray
    leaf_masks: np.ndarray
    tile_origins: np.ndarray
    tile_sizes: np.ndarray
    tile_values: np.ndarray
    inactive_tile_origins: np.ndarray
    inactive_tile_sizes: np.ndarray
    inactive_tile_values: np.ndarray


def _read_tree(ctx: _Ctx) -> _Tree:
    c, info = ctx.c, ctx.info
    comps = info.components
    c.i32(f"{ctx.label}: buffer count")
    bg = c.array(info.dtype, comps, f"{ctx.label}: background").astype(info.native)
    ctx.background = bg
    pos = c.pos
    ntiles = c.u32(f"{ctx.label}: root tile count")
    nchildren = c.u32(f"{ctx.label}: root child count")
    tile_rec = 12 + info.itemsize + 1
    if ntiles * tile_rec + nchildren * (12 + 8192 + 1) > c.end - c.pos:
        c.fail(
            f"corrupt file: {ctx.label}: {ntiles} root tiles and {nchildren} children "
            f"do not fit in the remaining {c.end - c.pos} bytes",
            pos,
        )
    tile_o, tile_s, tile_v = [], [], []
    ctx.inactive = None if info.name in ("bool", "mask") else ([], [], [])
    if ntiles:
        rec = np.dtype([("c", "<i4", (3,)), ("v", info.dtype, (comps,)), ("a", "u1")])
        t = c.array(rec, ntiles, f"{ctx.label}: root tiles")
        if np.any(t["c"] & 4095):
            c.fail(f"corrupt file: {ctx.label}: a root tile origin is not a multiple of 4096", pos + 8)
        act = t["a"] != 0
        tile_o.append(t["c"][act].astype(np.int32))
        tile_s.append(np.full(int(act.sum()), 4096, np.int32))
        tile_v.append(t["v"][act])
        if ctx.inactive is not None:
            off = ~act & np.any(t["v"].reshape(ntiles, -1) != bg.reshape(1, -1), axis=1)
            ctx.inactive[0].append(t["c"][off].astype(np.int32))
            ctx.inactive[1].append(np.full(int(off.sum()), 4096, np.int32))
            ctx.inactive[2].append(t["v"][off])
    leaf_o: list[np.ndarray] = []  # per internal-4 node: (k, 3) origins
    leaf_m: list = []  # per internal-4 node: k*64 bytes of value masks
    root_children = []
    root_leaf_ranges = []
    for _ in range(nchildren):
        cpos = c.pos
        origin = c.coord(f"{ctx.label}: root child origin")
        if any(v & 4095 for v in origin):
            c.fail(f"corrupt file: {ctx.label}: root child origin {origin} is not a multiple of 4096", cpos)
        root_children.append(origin)
        first = len(leaf_o)
        _read_internal(ctx, np.array(origin, np.int64), F.INTERNAL2_LOG2, leaf_o, leaf_m, tile_o, tile_s, tile_v)
        root_leaf_ranges.append((first, len(leaf_o)))
    if len(set(root_children)) != len(root_children):
        c.fail(f"corrupt file: {ctx.label}: two root children share an origin")
    # buffers follow in the root table's (sorted) order
    order = sorted(range(nchildren), key=lambda i: root_children[i])
    if order != list(range(nchildren)):
        leaf_o = [leaf_o[j] for i in order for j in range(*root_leaf_ranges[i])]
        leaf_m = [leaf_m[j] for i in order for j in range(*root_leaf_ranges[i])]
    origins = np.concatenate(leaf_o).astype(np.int32) if leaf_o else np.zeros((0, 3), np.int32)
    nleaves = len(origins)
    masks_bytes = b"".join(leaf_m)
    vshape = (comps,) if comps > 1 else ()
    out_dt = info.native
    check_allocation(nleaves * 512 * (info.itemsize + 1), f"{c.path}: {ctx.label} ({nleaves} leaves)")
    masks = np.unpackbits(np.frombuffer(masks_bytes, np.uint8), bitorder="little").view(np.bool_)
    masks = masks.reshape(nleaves, 512)
    if info.name in ("bool", "mask"):
        values, masks = _read_bool_leaves(ctx, origins, masks)
    else:
        values = _read_leaf_buffers(ctx, masks)
    if info.name == "mask":
        values = masks.copy()
    to = np.concatenate(tile_o) if tile_o else np.zeros((0, 3), np.int32)
    ts = np.concatenate(tile_s) if tile_s else np.zeros(0, np.int32)
    tv = np.concatenate(tile_v).astype(out_dt) if tile_v else np.zeros((0, comps), out_dt)
    if info.name == "mask":
        tv = np.ones_like(tv)
    ins = ctx.inactive
    io_ = np.concatenate(ins[0]) if ins and ins[0] else np.zeros((0, 3), np.int32)
    is_ = np.concatenate(ins[1]) if ins and ins[1] else np.zeros(0, np.int32)
    iv = (
        np.concatenate([x.reshape(-1, comps) for x in ins[2]]).astype(out_dt)
        if ins and ins[2]
        else np.zeros((0, comps), out_dt)
    )
    return _Tree(
        inactive_tile_origins=io_,
        inactive_tile_sizes=is_,
        inactive_tile_values=iv.reshape(len(is_), *vshape),
        background=bg.reshape(vshape),
        leaf_origins=origins,
        leaf_values=values.reshape(nleaves, 8, 8, 8, *vshape),
        leaf_masks=masks.reshape(nleaves, 8, 8, 8),
        tile_origins=to,
        tile_sizes=ts,
        tile_values=tv.reshape(len(ts), *vshape),
    )


def _read_internal(ctx: _Ctx, origin: np.ndarray, log2: int, leaf_o, leaf_m, tile_o, tile_s, tile_v):
    """Topology of one internal node (log2 5 or 4) and, recursively, its children."""
    c = ctx.c
    n = 1 << (3 * log2)
    child_log2 = F.LEAF_LOG2 if log2 == F.INTERNAL1_LOG2 else F.INTERNAL1_LOG2 + F.LEAF_LOG2
    cmask = _bits(c, n, f"{ctx.label}: child mask")
    vmask = _bits(c, n, f"{ctx.label}: value mask")
    values = _read_node_values(ctx, n, vmask)
    tiles = np.flatnonzero(vmask & ~cmask)
    if len(tiles):
        tile_o.append((origin + (_offsets_to_xyz(tiles, log2) << child_log2)).astype(np.int32))
        tile_s.append(np.full(len(tiles), 1 << child_log2, np.int32))
        tile_v.append(values[tiles])
    off = np.flatnonzero(~vmask & ~cmask)
    if len(off) and ctx.inactive is not None:
        # inactive tiles that are not the background (a level set's inside): kept, not dropped
        v = values[off].reshape(len(off), -1)
        keep = off[np.any(v != ctx.background.reshape(1, -1), axis=1)]
        if len(keep):
            ctx.inactive[0].append((origin + (_offsets_to_xyz(keep, log2) << child_log2)).astype(np.int32))
            ctx.inactive[1].append(np.full(len(keep), 1 << child_log2, np.int32))
            ctx.inactive[2].append(values[keep])
    kids = np.flatnonzero(cmask)
    if not len(kids):
        return
    kid_origins = origin + (_offsets_to_xyz(kids, log2) << child_log2)
    if log2 == F.INTERNAL1_LOG2:
        leaf_o.append(kid_origins)
        leaf_m.append(bytes(c.take(64 * len(kids), f"{ctx.label}: leaf masks")))
        return
    if len(kids) * (1024 + 1) > c.end - c.pos:
        c.fail(f"corrupt file: {ctx.label}: {len(kids)} child nodes do not fit in the remaining bytes")
    for o in kid_origins:
        _read_internal(ctx, o, F.INTERNAL1_LOG2, leaf_o, leaf_m, tile_o, tile_s, tile_v)


def _read_leaf_buffers(ctx: _Ctx, masks: np.ndarray) -> np.ndarray:
    """Values of every leaf, (L, 512, comps), from the buffer section."""
    c, info = ctx.c, ctx.info
    comps = info.components
    nleaves = len(masks)
    counts = np.count_nonzero(masks, axis=1).astype(np.int64)
    isz = ctx.stored_itemsize
    fsz = info.itemsize
    mask_comp = bool(ctx.flags & F.COMPRESS_ACTIVE_MASK)
    use_blosc = bool(ctx.flags & F.COMPRESS_BLOSC)
    use_zip = bool(ctx.flags & F.COMPRESS_ZIP) and not use_blosc
    buf, end = c.buf, c.end
    label = ctx.label
    # the per-leaf headers, walked by a compiled kernel; an error comes back as a code and
    # is raised here with the message the checks have always given
    st, ln, nb, comp, modes_a, ext = (
        np.empty(nleaves, np.int64),
        np.empty(nleaves, np.int64),
        np.empty(nleaves, np.int64),
        np.empty(nleaves, np.bool_),
        np.zeros(nleaves, np.uint8),
        np.full((nleaves, 3), -1, np.int64),
    )
    u8 = np.frombuffer(buf, np.uint8)
    status, i, at, val, pos = _compiled().scan(
        u8, c.pos, end, counts, mask_comp, ctx.half, use_blosc or use_zip, isz, fsz, st, ln, nb, comp, modes_a, ext
    )
    if status == _SCAN_MISSING:
        c.pos = at
        c.fail(f"truncated file: {label}: leaf {i} of {nleaves} is missing")
    if status == _SCAN_MODE:
        c.fail(f"corrupt file: {label}: leaf {i}: unknown compression mode {val}", at)
    if status == _SCAN_SHORT:
        c.fail(f"truncated file: {label}: leaf {i} of {nleaves} is cut short", at)
    if status == _SCAN_SIZE:
        c.fail(f"corrupt file: {label}: leaf {i} holds {val} bytes, expected {nb[i]}", at)
    c.pos = pos
    modes = modes_a
    extras = {int(k): tuple(ext[k].tolist()) for k in np.flatnonzero(modes_a)}
    chunks = (st, ln, nb, comp)
    total = int(nb.sum())
    check_allocation(total + nleaves * 512 * (fsz + 1), f"{c.path}: {label} ({nleaves} leaves)")
    out_dt = info.native
    values = np.empty((nleaves, 512, comps), out_dt)
    modes_a = np.frombuffer(bytes(modes), np.uint8)
    if mask_comp:
        stored = masks | (modes_a == 6)[:, None]
    else:
        stored = np.ones_like(masks)
    bg = ctx.background.astype(out_dt).reshape(comps)
    plain = np.ones(nleaves, np.bool_)  # leaves whose unstored values are the background
    special = np.array([k for k in extras if modes[k] != 6], np.int64) if (extras and mask_comp) else None
    if special is not None and len(special):
        plain[special] = False
    if ctx.half:
        # half values: decode packed, widen, then place them
        flat = np.empty(total, np.uint8)
        _decode_blocks(c, chunks, flat, 0, use_blosc, use_zip, label)
        flat = flat.view(ctx.stored_dtype).reshape(-1, comps).astype(out_dt)
        _compiled().scatter(values, stored, plain, flat, bg)
    else:
        # each leaf's block goes to the start of its own row, then spreads out in place
        _decode_blocks(c, chunks, values.reshape(-1).view(np.uint8), 512 * fsz, use_blosc, use_zip, label)
        _compiled().expand(values, stored, plain, bg)
    if special is not None and len(special):
        nbg = _negative(info, bg)
        in0 = np.empty((len(special), comps), out_dt)
        in1 = np.empty((len(special), comps), out_dt)
        sel = np.zeros((len(special), 512), np.bool_)
        for k, i in enumerate(special.tolist()):
            m = modes[i]
            e0, e1, es = extras[i]
            in0[k] = np.frombuffer(buf[e0 : e0 + fsz], info.dtype) if e0 >= 0 else (bg if m == 0 else nbg)
            in1[k] = np.frombuffer(buf[e1 : e1 + fsz], info.dtype) if e1 >= 0 else bg
            if es >= 0:
                sel[k] = np.unpackbits(np.frombuffer(buf[es : es + 64], np.uint8), bitorder="little")
        fill = np.where(sel[:, :, None], in1[:, None, :], in0[:, None, :])
        values[special] = np.where(stored[special][:, :, None], values[special], fill)
    return values


def _decode_blocks(
    c: _Cursor, chunks, out: np.ndarray, stride: int, use_blosc: bool, use_zip: bool, label: str
) -> None:
    """Decode every leaf block into the byte array ``out``: block ``i`` at ``i * stride``,
    or one after the other when ``stride`` is 0.  Every block fits: its size was checked.
    ``chunks`` are the arrays (start, length, decoded bytes, compressed) of the blocks."""
    buf = c.buf
    st, ln, nb, comp = chunks
    dst = np.arange(len(nb), dtype=np.int64) * stride if stride else np.cumsum(nb) - nb
    if use_blosc:
        import blosc

        status, i, n = _compiled().check_blosc(np.frombuffer(buf, np.uint8), st, ln, nb, comp)
        if status == _BLOSC_SHORT:
            c.fail(f"corrupt blosc block in {label}: leaf values", int(st[i]) - 8)
        if status == _BLOSC_HEADER_BAD:
            c.fail(
                f"corrupt blosc block in {label}: leaf values (header says {n} bytes, expected {nb[i]})", int(st[i]) - 8
            )
        base = out.ctypes.data
        # the extension's own function: blosc.decompress_ptr only adds type checks, which
        # cost more than the decompression of a small leaf block
        decompress_ptr = getattr(getattr(blosc, "blosc_extension", None), "decompress_ptr", blosc.decompress_ptr)
        packed = np.flatnonzero(comp)
        for s0, s1, d, want in zip(
            st[packed].tolist(), (st + ln)[packed].tolist(), dst[packed].tolist(), nb[packed].tolist()
        ):
            try:
                got = decompress_ptr(buf[s0:s1], base + d)
            except Exception as exc:  # the blosc module raises several types
                c.fail(f"corrupt blosc block in {label}: leaf values ({exc})", s0 - 8)
            if got != want:
                c.fail(f"corrupt blosc block in {label}: leaf values", s0 - 8)
        raw = np.flatnonzero(~comp & (nb > 0))
        if len(raw):
            _compiled().copy_raw(np.frombuffer(buf, np.uint8), st[raw], nb[raw], dst[raw], out)
    else:
        for s0, n0, want, d, packed in zip(st.tolist(), ln.tolist(), nb.tolist(), dst.tolist(), comp.tolist()):
            if not want:
                continue
            if packed:
                raw = _unzip(c, buf[s0 : s0 + n0], want, f"{label}: leaf values", s0 - 8)
            else:
                raw = buf[s0 : s0 + want]
            out[d : d + want] = np.frombuffer(raw, np.uint8)


# status codes of the leaf-header kernels
_SCAN_OK, _SCAN_MISSING, _SCAN_MODE, _SCAN_SHORT, _SCAN_SIZE = range(5)
_BLOSC_OK, _BLOSC_SHORT, _BLOSC_HEADER_BAD = range(3)


def _compiled():
    """The reader's compiled kernels (:mod:`vdbflow.io.vdb._kernels`), imported on first
    use so that importing the reader does not import numba."""
    from . import _kernels

    return _kernels


def _read_bool_leaves(ctx: _Ctx, origins: np.ndarray, topo_masks: np.ndarray):
    """Bool leaves (value mask, origin, value bits) and mask leaves (bits, origin)."""
    c = ctx.c
    n = len(origins)
    pos = c.pos
    t = c.array(F.BIT_LEAF_RECORDS["bool" if ctx.info.name == "bool" else "mask"], n, f"{ctx.label}: leaf buffers")
    if not np.array_equal(t["o"], origins):
        c.fail(f"corrupt file: {ctx.label}: leaf buffer origins disagree with the topology", pos)
    masks = np.unpackbits(t["m"], axis=1, bitorder="little").view(np.bool_)
    if ctx.info.name == "bool":
        values = np.unpackbits(t["v"], axis=1, bitorder="little").view(np.bool_)
    else:
        values = masks.copy()
    return values.reshape(n, 512, 1), masks


# -- grids ---------------------------------------------------------------------------------


@dataclass
class _Descriptor:
    unique_name: str
    grid_type: str
    half: bool
    parent: str
    grid_pos: int
    block_pos: int
    end_pos: int


def _read_descriptor(c: _Cursor) -> _Descriptor:
    unique = c.string("grid name")
    gtype = c.string(f"type of grid {unique!r}")
    half = gtype.endswith(F.HALF_SUFFIX)
    if half:
        gtype = gtype[: -len(F.HALF_SUFFIX)]
    parent = c.string(f"instance parent of grid {unique!r}")
    gp = c.i64(f"offsets of grid {unique!r}")
    bp = c.i64(f"offsets of grid {unique!r}")
    ep = c.i64(f"offsets of grid {unique!r}")
    return _Descriptor(unique, gtype, half, parent, gp, bp, ep)


def _value_type_token(grid_type: str) -> tuple[F.ValueTypeInfo | None, str]:
    """The layout of a grid type name, or None and the reason it is unsupported."""
    if not grid_type.startswith("Tree_"):
        return None, f"type {grid_type!r} is not a tree grid"
    rest = grid_type[5:]
    if not rest.endswith(F.TREE_SUFFIX):
        return None, f"type {grid_type!r} is not a 5-4-3 tree (the only configuration vdbflow reads)"
    token = rest[: -len(F.TREE_SUFFIX)]
    info = F.VALUE_TYPES.get(token)
    if info is None:
        return None, f"value type {token!r} (grid type {grid_type!r}) is not read by vdbflow"
    return info, ""


@dataclass
class _GridRecord:
    header: F.GridHeader
    info: F.ValueTypeInfo | None
    reason: str  # why unsupported ("" if supported)
    desc: _Descriptor
    tree_pos: int  # offset of the tree (topology)
    flags: int


def _read_grid_head(c: _Cursor, fh: _FileHeader, d: _Descriptor) -> _GridRecord:
    stripped = d.unique_name.split(F.NAME_SEP, 1)[0]
    label = f"grid {stripped!r}"
    flags = c.u32(f"{label}: compression")
    meta = _read_metamap(c, f"{label}: metadata")
    map_type, transform = _read_transform(c, label)
    info, reason = _value_type_token(d.grid_type)
    if transform is None and not reason:
        reason = f"map type {map_type!r} is not read by vdbflow"
    name = meta.get("name")
    name = name if isinstance(name, str) else stripped
    cls = meta.get("class", "unknown")
    cls = cls if cls in F.GRID_CLASS_STRINGS else "unknown"
    vt = meta.get("vector_type")
    if vt is not None:
        vt = vt if vt in F.VECTOR_TYPE_STRINGS else "invariant"
    user = {k: v for k, v in meta.items() if k not in F.STANDARD_KEYS}
    std = {k: v for k, v in meta.items() if k in F.STANDARD_KEYS}
    tree_pos = c.pos
    bg = None
    if info is not None and not d.parent:
        # the background is the first value of the tree, after the buffer count
        p = tree_pos + 4
        if p + info.itemsize <= c.end:
            b = np.frombuffer(c.buf[p : p + info.itemsize], info.dtype).astype(info.native)
            bg = b[0] if info.components == 1 else b
            if info.name in ("bool", "mask"):
                bg = bool(bg)
    header = F.GridHeader(
        name=name,
        unique_name=d.unique_name,
        grid_type=d.grid_type,
        value_type=info.name if info is not None else None,
        saved_as_half=d.half,
        instance_parent=d.parent,
        transform=transform,
        map_type=map_type,
        grid_class=cls,
        vector_type=vt,
        metadata=MappingProxyType(user),
        file_metadata=MappingProxyType(std),
        compression=F.compression_to_string(flags),
        background=bg,
        file_version=fh.version,
        offsets=(d.grid_pos, d.block_pos, d.end_pos),
    )
    return _GridRecord(header, info, reason, d, tree_pos, flags)


def _iter_records(c: _Cursor, fh: _FileHeader):
    """Yield (record, tree or None) per grid in file order.

    With grid offsets, trees are not decoded here (the caller seeks to them);
    without, a tree is decoded in place (the only way past it).
    """
    for _ in range(fh.grid_count):
        d = _read_descriptor(c)
        if fh.has_offsets:
            checks = [("grid start", d.grid_pos), ("grid end", d.end_pos)]
            if not d.parent:  # an instance has no tree (OpenVDB stores 0 as its tree offset)
                checks.append(("tree start", d.block_pos))
            for what, p in checks:
                if not c.pos <= p <= c.end:
                    c.fail(f"corrupt file: grid {d.unique_name!r}: {what} offset {p} is outside [{c.pos}, {c.end}]")
            if not d.grid_pos <= d.end_pos or not (d.parent or d.grid_pos <= d.block_pos <= d.end_pos):
                c.fail(
                    f"corrupt file: grid {d.unique_name!r}: offsets {d.grid_pos}, {d.block_pos}, "
                    f"{d.end_pos} are out of order"
                )
            c.seek(d.grid_pos, "grid start")
            rec = _read_grid_head(c, fh, d)
            c.seek(d.end_pos, "grid end")
            yield rec, None
        else:
            rec = _read_grid_head(c, fh, d)
            tree = None
            if not d.parent:
                if rec.info is None:
                    c.fail(
                        f"grid {rec.header.name!r}: {rec.reason}; the file has no grid offsets, "
                        f"so the grids after it cannot be reached either"
                    )
                tree = _decode_tree(c, rec)
            yield rec, tree


def _decode_tree(c: _Cursor, rec: _GridRecord) -> _Tree:
    ctx = _Ctx(c, rec.info, rec.desc.half and rec.info.real, rec.flags, f"grid {rec.header.name!r}")
    return _read_tree(ctx)


def _load(path) -> tuple[str, bytes]:
    p = os.fspath(path)
    try:
        with open(p, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            check_allocation(size, f"reading {p}")
            data = f.read()
    except OSError as exc:
        raise VdbFormatError(f"{p}: cannot read ({exc.strerror or exc})") from None
    return p, data


def _make_grid(rec: _GridRecord, tree: _Tree) -> SparseGrid:
    h = rec.header
    try:
        return SparseGrid(
            name=h.name,
            transform=h.transform,
            value_type=rec.info.name,
            leaf_origins=tree.leaf_origins,
            leaf_values=tree.leaf_values,
            leaf_masks=tree.leaf_masks,
            background=tree.background,
            tile_origins=tree.tile_origins,
            tile_sizes=tree.tile_sizes,
            tile_values=tree.tile_values,
            inactive_tile_origins=tree.inactive_tile_origins,
            inactive_tile_sizes=tree.inactive_tile_sizes,
            inactive_tile_values=tree.inactive_tile_values,
            grid_class=h.grid_class,
            vector_type=h.vector_type,
            metadata=h.metadata,
        )
    except VdbflowError as exc:
        raise VdbFormatError(f"grid {h.name!r}: {exc}") from None


def read_grids_impl(
    path, *, skip_unsupported: bool = False, select=None, data: bytes | None = None
) -> list[SparseGrid]:
    """Decode the grids of the file ``path`` (or of ``data``, then ``path`` only names it)."""
    if data is None:
        p, data = _load(path)
    else:
        p = os.fspath(path)
    c = _Cursor(memoryview(data), p)
    fh = _read_file_header(c)
    records = list(_iter_records(c, fh))
    by_unique = {rec.header.unique_name: k for k, (rec, _t) in enumerate(records)}
    wanted = range(len(records)) if select is None else select(records)
    trees: dict[int, _Tree] = {}

    def tree_of(k: int) -> _Tree:
        # a loop, not a recursive closure: a closure that calls itself is a reference
        # cycle holding the file's bytes until the garbage collector runs
        chain = []
        while True:
            rec, tree = records[k]
            if tree is None:
                tree = trees.get(k)
            if tree is not None or not rec.desc.parent:
                break
            j = by_unique.get(rec.desc.parent)
            if j is None or j == k or len(chain) > len(records):
                c.fail(
                    f"corrupt file: grid {rec.header.name!r} is an instance of "
                    f"{rec.desc.parent!r}, which is not in the file"
                )
            prec = records[j][0]
            if prec.info is None or prec.info.name != rec.info.name:
                raise UnsupportedGridError(
                    f"{p}: grid {rec.header.name!r} shares the tree of grid {prec.header.name!r}, "
                    f"whose type {prec.desc.grid_type!r} it cannot be read as"
                )
            chain.append(k)
            k = j
        if tree is None:
            c.seek(rec.tree_pos, "tree start")
            tree = _decode_tree(c, rec)
        for kk in (*chain, k):
            trees[kk] = tree
        return tree

    out = []
    for k in wanted:
        rec = records[k][0]
        if rec.reason:
            if skip_unsupported:
                continue
            raise UnsupportedGridError(
                f"{p}: grid {rec.header.name!r}: {rec.reason} "
                f"(read_grids(..., skip_unsupported=True) reads the other grids)"
            )
        try:
            out.append(_make_grid(rec, tree_of(k)))
        except UnsupportedGridError:
            if skip_unsupported:
                continue
            raise
        except VdbFormatError as exc:
            msg = str(exc)
            raise VdbFormatError(msg if msg.startswith(p) else f"{p}: {msg}") from None
    return out


def read_header_impl(path) -> list[F.GridHeader]:
    p = os.fspath(path)
    try:
        with open(p, "rb") as f:
            if os.fstat(f.fileno()).st_size == 0:
                raise VdbFormatError(f"{p}: not an OpenVDB file (empty)")
            import mmap

            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                c = _Cursor(mm, p)
                fh = _read_file_header(c)
                if fh.has_offsets:
                    return _with_parent_backgrounds([rec.header for rec, _t in _iter_records(c, fh)])
    except OSError as exc:
        raise VdbFormatError(f"{p}: cannot read ({exc.strerror or exc})") from None
    return _headers_by_decoding(p)


def _headers_by_decoding(p: str, data: bytes | None = None) -> list[F.GridHeader]:
    """Headers of a file (or of ``data``) found by reading it whole; trees are decoded
    only where the file has no grid offsets to seek past them."""
    if data is None:
        _p, data = _load(p)
    c = _Cursor(memoryview(data), p)
    fh = _read_file_header(c)
    return _with_parent_backgrounds([rec.header for rec, _t in _iter_records(c, fh)])


def _with_parent_backgrounds(headers: list[F.GridHeader]) -> list[F.GridHeader]:
    """Instances have no tree of their own: give them their parent's background."""
    by_unique = {h.unique_name: h for h in headers}
    out = []
    for h in headers:
        parent = by_unique.get(h.instance_parent) if h.instance_parent else None
        if parent is not None and h.background is None and parent.value_type == h.value_type:
            h = dataclasses.replace(h, background=parent.background)
        out.append(h)
    return out

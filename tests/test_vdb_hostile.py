"""vdbflow.io.vdb on hostile input: truncations, flipped bytes, absurd counts -- only VdbflowError.

How long the hostile inputs take is measured by benchmarks/bench_vdb_hostile.py (against a
clean decode of the same file), not here."""

from __future__ import annotations

import struct

import numpy as np
import pytest

import vdbflow
from vdbflow import SparseGrid, Transform
from vdbflow.core.limits import set_memory_cap
from vdbflow.io.vdb import decode_grids, decode_headers, encode_file, read_grids, read_header


def small_file(compression="blosc", half=False) -> bytes:
    """Two grids -- a vec3s grid with leaves, a tile and metadata, and an instance of it --
    in about 12 KB (most of it the root's internal node masks)."""
    rng = np.random.default_rng(5)
    ijk = np.concatenate([rng.integers(0, 20, (40, 3)), [[100, 2, 5]]])
    vel = SparseGrid.from_coords(
        ijk,
        rng.standard_normal((41, 3)).astype(np.float32),
        transform=Transform.uniform(0.5),
        name="vel",
        vector_type="contravariant relative",
        metadata={"t": 0.5, "s": "x"},
        background=(0.0, 0.5, 0.0),
    )
    vel = vel.replace(tile_origins=[[64, 64, 64]], tile_sizes=[8], tile_values=[[1.0, 2.0, 3.0]])
    inst = vel.replace(name="vel2", transform=Transform.uniform(0.25))
    return encode_file([vel, inst], compression=compression, half=half)


def attempt(data: bytes, *, stream: bool = True) -> None:
    tries = [(decode_grids, data), (decode_headers, data)]
    if stream:
        tries.append((decode_grids, without_offsets(data)))
    for fn, d in tries:
        try:
            fn(d, name="hostile.vdb")
        except vdbflow.VdbflowError as exc:
            assert "hostile.vdb" in str(exc)


def without_offsets(data: bytes) -> bytes:
    """The same file as a stream without grid offsets: the tree decoder must find every cut."""
    b = bytearray(data)
    b[20] = 0
    return bytes(b)


def truncations(data, lengths, *, headers=True) -> None:
    """Decode every prefix ``data[:n]`` of ``lengths``: each must raise a VdbFormatError naming the file."""
    for n in lengths:
        with pytest.raises(vdbflow.VdbFormatError, match="cut.vdb"):
            decode_grids(data[:n], name="cut.vdb")
        if headers:
            try:
                decode_headers(data[:n], name="cut.vdb")
            except vdbflow.VdbFormatError as exc:
                assert "cut.vdb" in str(exc)


def stream_lengths(stream: bytes) -> list:
    """A stride through a stream without offsets, and every length in its last 600 bytes (the leaves)."""
    return sorted(set(range(0, len(stream), 37)) | set(range(len(stream) - 600, len(stream))))


@pytest.mark.parametrize("compression,half", [("blosc", False), ("zip", True), ("none", False)])
def test_every_truncation_raises_a_vdbflow_error(compression, half):
    data = small_file(compression, half)
    truncations(data, range(len(data)), headers=False)
    truncations(data, range(0, len(data), 3))
    # without grid offsets the cut is found inside the tree: a stride through the
    # file, every length in its last 600 bytes (the leaves); all lengths under -m slow
    stream = without_offsets(data)
    truncations(stream, stream_lengths(stream), headers=False)


def test_truncated_file_on_disk(tmp_path):
    data = small_file()
    for n in (0, 7, 30, 200, len(data) // 2, len(data) - 1):
        (tmp_path / "cut.vdb").write_bytes(data[:n])
        with pytest.raises(vdbflow.VdbFormatError, match="cut.vdb"):
            read_grids(tmp_path / "cut.vdb")
        with pytest.raises(vdbflow.VdbFormatError, match="cut.vdb"):
            read_header(tmp_path / "cut.vdb")


@pytest.mark.slow
@pytest.mark.parametrize("compression,half", [("blosc", False), ("zip", True), ("none", False)])
def test_every_truncation_of_a_stream(compression, half):
    stream = without_offsets(small_file(compression, half))
    truncations(stream, range(len(stream)))


@pytest.mark.parametrize("compression", ["blosc", "zip", "none"])
def test_flipped_bytes_only_raise_vdbflow_errors(compression):
    flipped_bytes(small_file(compression))


def flipped_bytes(data: bytes) -> None:
    """The first 250 bytes and 250 random ones, each flipped by 0x01 and 0xFF: only VdbflowErrors."""
    rng = np.random.default_rng(11)
    positions = list(range(min(250, len(data)))) + rng.integers(0, len(data), 250).tolist()
    for k, pos in enumerate(positions):
        for mask in (0x01, 0xFF):
            b = bytearray(data)
            b[pos] ^= mask
            attempt(bytes(b), stream=k % 3 == 0)


@pytest.mark.slow
def test_flipped_bytes_everywhere():
    data = small_file("blosc", True)
    for pos in range(len(data)):
        for mask in (0x01, 0x10, 0x80, 0xFF):
            b = bytearray(data)
            b[pos] ^= mask
            attempt(bytes(b))


def _find(data: bytes, needle: bytes) -> int:
    k = data.find(needle)
    assert k >= 0
    return k


ABSURD = (
    "grid count",
    "metadata count",
    "string length",
    "root tiles",
    "root children",
    "block size",
    "uncompressed block size",
)


def absurd_file(what: str) -> bytes:
    """The small file with one count or size (``what``, see ABSURD) made absurdly large."""
    data = bytearray(small_file("zip" if what == "uncompressed block size" else "blosc"))
    huge = 0x7FFFFFF0
    if what == "grid count":
        k = 8 + 4 + 8 + 1 + 36 + 4
        data[k : k + 4] = struct.pack("<i", huge)
    elif what == "metadata count":
        k = 8 + 4 + 8 + 1 + 36
        data[k : k + 4] = struct.pack("<I", huge)
    elif what == "string length":
        k = 8 + 4 + 8 + 1 + 36 + 4 + 4
        data[k : k + 4] = struct.pack("<I", 0xFFFFFFFF)
    else:
        # the first tree: buffer count 1, the vec3s background, then the tile and child counts
        bg = np.array([0.0, 0.5, 0.0], "<f4").tobytes()
        k = _find(bytes(data), struct.pack("<i", 1) + bg + struct.pack("<II", 0, 1)) + 16
        if what == "root tiles":
            data[k : k + 4] = struct.pack("<I", huge)
        elif what == "root children":
            data[k + 4 : k + 8] = struct.pack("<I", huge)
        else:
            # the first leaf's data block size (after root child origin, two 8 KiB + 1 KiB of masks ...)
            m = data.find(struct.pack("<q", 0), k)  # first node's empty block (no active tiles)
            data[m : m + 8] = struct.pack("<q", (1 << 62) if what == "block size" else -(1 << 62))
    return bytes(data)


@pytest.mark.parametrize("what", ABSURD)
def test_absurd_counts(tmp_path, what):
    path = tmp_path / "absurd.vdb"
    path.write_bytes(absurd_file(what))
    with pytest.raises(vdbflow.VdbFormatError, match="absurd.vdb"):
        read_grids(path)


def test_memory_cap_stops_large_trees(tmp_path):
    path = tmp_path / "c.vdb"
    path.write_bytes(small_file())
    set_memory_cap(100_000)
    try:
        with pytest.raises(vdbflow.MemoryCapError, match="c.vdb: grid .vel. .* leaves"):
            read_grids(path)
    finally:
        set_memory_cap(None)


def test_not_a_vdb_and_missing_file(tmp_path):
    p = tmp_path / "x.vdb"
    p.write_bytes(b"hello world, this is not a vdb file at all")
    with pytest.raises(vdbflow.VdbFormatError, match="not an OpenVDB file"):
        read_grids(p)
    p.write_bytes(b"")
    with pytest.raises(vdbflow.VdbFormatError, match="not an OpenVDB file"):
        read_header(p)
    with pytest.raises(vdbflow.VdbFormatError, match="cannot read"):
        read_grids(tmp_path / "missing.vdb")

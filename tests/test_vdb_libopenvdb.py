"""vdbflow.io.vdb against libopenvdb's C++ for the value types pyopenvdb cannot handle
(double, int32, int64, vec3d, vec3i, mask; also float, vec3s, bool and half doubles),
both directions, through benchmarks/peers/vdb_types_peer.cpp (compiled on first use)."""

from __future__ import annotations

import pathlib
import subprocess

import numpy as np
import pytest

from vdbflow.io.vdb import read_grids, read_header, write_grids

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = ROOT / "benchmarks" / "peers" / "vdb_types_peer.cpp"
EXE = ROOT / "benchmarks" / "build" / "vdb_types_peer"

pytestmark = pytest.mark.slow  # compiling the peer takes minutes on a busy machine


@pytest.fixture(scope="module")
def peer():
    EXE.parent.mkdir(exist_ok=True)
    if not EXE.exists() or EXE.stat().st_mtime < SRC.stat().st_mtime:
        subprocess.run(
            ["g++", "-O2", "-std=c++17", str(SRC), "-lopenvdb", "-ltbb", "-lImath-3_1", "-o", str(EXE)], check=True
        )
    return EXE


def dump(peer, path) -> dict:
    """Grid name -> (type, half, count, voxels {(x,y,z): values}, tiles {(x,y,z,size): values})."""
    out = subprocess.run([str(peer), "dump", str(path)], check=True, capture_output=True, text=True).stdout
    grids, cur = {}, None
    for line in out.splitlines():
        f = line.split()
        if f[0] == "grid":
            cur = grids[f[1]] = (f[2], f[3] == "1", int(f[4]), {}, {})
        elif f[0] == "v":
            cur[3][tuple(map(int, f[1:4]))] = f[4:]
        else:
            lo = tuple(map(int, f[1:4]))
            cur[4][(*lo, int(f[4]) - lo[0] + 1)] = f[7:]
    return grids


def as_values(texts, dtype):
    if dtype == np.bool_:
        return np.array([[int(t) != 0 for t in row] for row in texts])
    if np.issubdtype(dtype, np.integer):
        return np.array([[int(t) for t in row] for row in texts], dtype)
    return np.array([[float(t) for t in row] for row in texts]).astype(dtype)


def assert_matches(grid, entry):
    _type, _half, count, voxels, tiles = entry
    assert grid.active_voxel_count == count
    lo, x, y, z = np.nonzero(grid.leaf_masks)
    coords = grid.leaf_origins[lo] + np.stack([x, y, z], 1)
    ours = {tuple(c): v for c, v in zip(coords.tolist(), grid.leaf_values[grid.leaf_masks].reshape(len(lo), -1))}
    assert set(ours) == set(voxels)
    keys = sorted(voxels)
    theirs = as_values([voxels[k] for k in keys], grid.dtype)
    assert np.array_equal(np.array([ours[k] for k in keys]).reshape(theirs.shape), theirs)
    our_tiles = {
        (*o, s): v
        for o, s, v in zip(
            grid.tile_origins.tolist(), grid.tile_sizes.tolist(), grid.tile_values.reshape(grid.tile_count, -1)
        )
    }
    assert set(our_tiles) == set(tiles)
    for k, v in our_tiles.items():
        assert np.array_equal(v, as_values([tiles[k]], grid.dtype)[0])


def test_we_read_what_libopenvdb_writes(tmp_path, peer):
    path = tmp_path / "types.vdb"
    subprocess.run([str(peer), "write", str(path)], check=True)
    theirs = dump(peer, path)
    ours = {g.name: g for g in read_grids(path)}
    assert set(ours) == set(theirs)
    assert {h.name: h.saved_as_half for h in read_header(path)}["double_half"]
    for name, g in ours.items():
        expect_type = "mask" if name == "mask" else theirs[name][0]
        assert g.value_type == expect_type
        assert_matches(g, theirs[name])


@pytest.mark.parametrize("compression", ["blosc", "zip", "none"])
def test_libopenvdb_reads_what_we_write(tmp_path, peer, compression):
    src = tmp_path / "types.vdb"
    subprocess.run([str(peer), "write", str(src)], check=True)
    grids = read_grids(src)
    for half in (False, True):
        out = tmp_path / f"ours-{half}.vdb"
        write_grids(out, grids, compression=compression, half=half)
        theirs = dump(peer, out)
        for g in grids:
            if half and g.value_type in ("float", "double", "vec3s", "vec3d"):
                g = g.replace(
                    leaf_values=g.leaf_values.astype(np.float16).astype(g.dtype),
                    tile_values=g.tile_values.astype(np.float16).astype(g.dtype),
                )
                assert theirs[g.name][1]  # saved as half
            assert_matches(g, theirs[g.name])

"""vdbflow.io.vdb: value types, half floats, mask-compression modes, tiles, instancing,
duplicate names, unsupported grids, versions and streams without grid offsets."""

from __future__ import annotations

import numpy as np
import pytest

import vdbflow
from test_vdb_roundtrip import pyopenvdb_grid, pyopenvdb_voxels, sorted_voxels
from vdbflow import SparseGrid, Transform
from vdbflow.io.vdb import encode_file, read_grids, read_header, write_grids

VALUE_DTYPES = {
    "float": (np.float32, ()),
    "double": (np.float64, ()),
    "int32": (np.int32, ()),
    "int64": (np.int64, ()),
    "bool": (np.bool_, ()),
    "vec3s": (np.float32, (3,)),
    "vec3d": (np.float64, (3,)),
    "vec3i": (np.int32, (3,)),
}


def make_grid(rng, value_type, n=300, name="g", tiles=True):
    dt, shape = VALUE_DTYPES[value_type]
    ijk = rng.integers(-100, 100, (n, 3))
    if dt == np.bool_:
        vals = rng.random((n, *shape)) < 0.5
    elif np.issubdtype(dt, np.integer):
        vals = rng.integers(-1000, 1000, (n, *shape)).astype(dt)
    else:
        vals = rng.standard_normal((n, *shape)).astype(dt)
    g = SparseGrid.from_coords(ijk, vals, transform=Transform.uniform(0.5), name=name, value_type=value_type)
    if tiles:
        tv = vals[:3]
        g = g.replace(
            tile_origins=[[-8192, 0, 0], [1024, 1024, 1152], [520, 8, -16]], tile_sizes=[4096, 128, 8], tile_values=tv
        )
    return g


def assert_same_voxels(a: SparseGrid, b: SparseGrid):
    assert a.value_type == b.value_type
    ca, va = sorted_voxels(a)
    cb, vb = sorted_voxels(b)
    assert np.array_equal(ca, cb)
    assert np.array_equal(va, vb)


@pytest.mark.parametrize("compression", ["blosc", "zip", "none"])
@pytest.mark.parametrize("value_type", sorted(VALUE_DTYPES))
def test_every_value_type_roundtrips(tmp_path, rng, value_type, compression):
    g = make_grid(rng, value_type)
    path = tmp_path / "t.vdb"
    write_grids(path, [g], compression=compression)
    (r,) = read_grids(path)
    assert r.tile_count == 3 and sorted(r.tile_sizes.tolist()) == [8, 128, 4096]
    assert r.active_voxel_count == g.active_voxel_count
    # compare leaves exactly (tiles are compared through their own arrays)
    o = np.lexsort(g.leaf_origins.T[::-1])
    q = np.lexsort(r.leaf_origins.T[::-1])
    assert np.array_equal(g.leaf_origins[o], r.leaf_origins[q])
    assert np.array_equal(g.leaf_masks[o], r.leaf_masks[q])
    assert np.array_equal(g.leaf_values[o], r.leaf_values[q])
    to = np.lexsort(g.tile_origins.T[::-1])
    tq = np.lexsort(r.tile_origins.T[::-1])
    assert np.array_equal(g.tile_values[to], r.tile_values[tq])
    assert np.array_equal(g.tile_origins[to], r.tile_origins[tq])


def test_mask_grid_roundtrips(tmp_path, rng):
    ijk = rng.integers(-60, 60, (500, 3))
    g = SparseGrid.from_coords(ijk, np.ones(500, bool), transform=Transform.uniform(1.0), name="m", value_type="mask")
    g = g.replace(leaf_values=g.leaf_masks)
    write_grids(tmp_path / "m.vdb", [g])
    (r,) = read_grids(tmp_path / "m.vdb")
    assert r.value_type == "mask"
    assert_same_voxels(g, r)
    assert np.array_equal(r.leaf_values, r.leaf_masks)


@pytest.mark.parametrize("value_type", ["float", "double", "vec3s", "vec3d"])
def test_half_roundtrip_rounds_to_float16(tmp_path, rng, value_type):
    g = make_grid(rng, value_type, tiles=False)
    write_grids(tmp_path / "h.vdb", [g], half=True)
    (h,) = read_header(tmp_path / "h.vdb")
    assert h.saved_as_half and h.grid_type == f"Tree_{value_type}_5_4_3"
    (r,) = read_grids(tmp_path / "h.vdb")
    expect = g.values().astype(np.float16).astype(g.dtype)
    _, v = sorted_voxels(r)
    _, v0 = sorted_voxels(g.replace(leaf_values=g.leaf_values.astype(np.float16).astype(g.dtype)))
    assert np.array_equal(v, v0)
    assert np.array_equal(np.sort(r.values(), axis=0), np.sort(expect, axis=0))


@pytest.mark.pyopenvdb
def test_half_both_ways_with_pyopenvdb(tmp_path, rng, pyopenvdb):
    ijk = rng.integers(-200, 200, (800, 3))
    vals = (rng.standard_normal((800, 3)) * 10).astype(np.float32)
    pg = pyopenvdb_grid(pyopenvdb.Vec3SGrid, "vel", ijk, vals)
    pg.saveFloatAsHalf = True
    pyopenvdb.write(str(tmp_path / "p.vdb"), grids=[pg])
    (r,) = read_grids(tmp_path / "p.vdb")
    c0, v0 = sorted_voxels(r)
    pg.saveFloatAsHalf = False
    c1, v1 = pyopenvdb_voxels(pg)
    assert np.array_equal(c0, c1)
    assert np.array_equal(v0, v1.astype(np.float32).astype(np.float16).astype(np.float32))
    # and back: we write half, libopenvdb reads the same rounded values
    write_grids(tmp_path / "q.vdb", [r], half=True)
    back = pyopenvdb.read(str(tmp_path / "q.vdb"), "vel")
    assert back.saveFloatAsHalf
    c2, v2 = pyopenvdb_voxels(back)
    assert np.array_equal(c2, c0) and np.array_equal(v2.astype(np.float32), v0)


@pytest.mark.pyopenvdb
def test_every_mask_compression_mode_from_pyopenvdb(tmp_path, rng, pyopenvdb):
    bg = 2.0
    pg = pyopenvdb.FloatGrid(background=bg)
    pg.name = "modes"
    acc = pg.getAccessor()
    # inactive values per leaf: -bg (mode 1), 7 (mode 2), +-bg (mode 3), bg/7 (mode 4), 5/7 (mode 5), 3 values (6)
    patterns = [[-bg], [7.0], [-bg, bg], [bg, 7.0], [5.0, 7.0], [1.0, 5.0, 7.0]]
    for leaf, pat in enumerate(patterns):
        ox = 8 * leaf - 24
        for n, (x, y, z) in enumerate(np.ndindex(8, 8, 8)):
            acc.setValueOff((ox + x, y, z), pat[n % len(pat)])
        for x, y, z in rng.integers(0, 8, (20, 3)).tolist():
            acc.setValueOn((ox + x, y, z), float(rng.standard_normal()))
    pg.fill((512, 512, 512), (1023, 1023, 1023), 9.0, False)  # inactive tiles with a non-background value
    pg.fill((0, 256, 0), (127, 383, 127), 4.0, True)  # an active 128-tile
    pyopenvdb.write(str(tmp_path / "modes.vdb"), grids=[pg])
    (r,) = read_grids(tmp_path / "modes.vdb")
    assert r.leaf_count == len(patterns)
    c0, v0 = sorted_voxels(r)
    c1, v1 = pyopenvdb_voxels(pg)
    assert np.array_equal(c0, c1) and np.array_equal(v0, v1.astype(np.float32))
    for k in range(r.leaf_count):
        block = np.zeros((8, 8, 8), np.float32)
        pg.copyToArray(block, ijk=tuple(int(v) for v in r.leaf_origins[k]))
        assert np.array_equal(r.leaf_values[k], block)
    # we write the inactive values back (modes 0, 1, 2, 6) and libopenvdb reads them
    write_grids(tmp_path / "back.vdb", [r])
    back = pyopenvdb.read(str(tmp_path / "back.vdb"), "modes")
    for k in range(r.leaf_count):
        block = np.zeros((8, 8, 8), np.float32)
        back.copyToArray(block, ijk=tuple(int(v) for v in r.leaf_origins[k]))
        assert np.array_equal(r.leaf_values[k], block)


@pytest.mark.pyopenvdb
def test_bool_grid_both_ways(tmp_path, rng, pyopenvdb):
    ijk = rng.integers(-90, 90, (400, 3))
    pg = pyopenvdb_grid(pyopenvdb.BoolGrid, "flags", ijk, rng.random(len(ijk)) < 0.5)
    pyopenvdb.write(str(tmp_path / "b.vdb"), grids=[pg])
    (r,) = read_grids(tmp_path / "b.vdb")
    c0, v0 = sorted_voxels(r)
    c1, v1 = pyopenvdb_voxels(pg)
    assert r.value_type == "bool" and np.array_equal(c0, c1) and np.array_equal(v0, v1.astype(bool))
    write_grids(tmp_path / "c.vdb", [r])
    c2, v2 = pyopenvdb_voxels(pyopenvdb.read(str(tmp_path / "c.vdb"), "flags"))
    assert np.array_equal(c2, c0) and np.array_equal(v2.astype(bool), v0)


@pytest.mark.pyopenvdb
def test_instancing_both_ways(tmp_path, rng, pyopenvdb):
    pg = pyopenvdb_grid(pyopenvdb.FloatGrid, "a", rng.integers(-50, 50, (100, 3)), 1.5)
    inst = pg.copy()  # shares the tree
    inst.name = "b"
    inst.transform = pyopenvdb.createLinearTransform(voxelSize=2.0)
    pyopenvdb.write(str(tmp_path / "i.vdb"), grids=[pg, inst])
    ha, hb = read_header(tmp_path / "i.vdb")
    assert ha.instance_parent == "" and hb.instance_parent == "a"
    assert hb.background == ha.background == 0.0 and hb.transform == Transform.uniform(2.0)
    a, b = read_grids(tmp_path / "i.vdb")
    assert b.leaf_values is a.leaf_values and b.transform == Transform.uniform(2.0)
    assert_same_voxels(a, b.replace(transform=a.transform))
    write_grids(tmp_path / "j.vdb", [a, b])
    assert read_header(tmp_path / "j.vdb")[1].instance_parent == "a"
    pa, pb = pyopenvdb.readAll(str(tmp_path / "j.vdb"))[0]
    assert pb.sharesWith(pa) and pb.activeVoxelCount() == a.active_voxel_count


@pytest.mark.pyopenvdb
def test_same_names_in_file_order(tmp_path, rng, pyopenvdb):
    grids = [make_grid(rng, "float", n=10 + 10 * k, name="density", tiles=False) for k in range(3)]
    write_grids(tmp_path / "d.vdb", grids)
    assert [g.active_voxel_count for g in read_grids(tmp_path / "d.vdb")] == [10, 20, 30]
    theirs = pyopenvdb.readAll(str(tmp_path / "d.vdb"))[0]
    assert [g.name for g in theirs] == ["density"] * 3
    assert [g.activeVoxelCount() for g in theirs] == [10, 20, 30]


def _patched(data: bytes, old: bytes, new: bytes) -> bytes:
    assert len(old) == len(new) and data.count(old) >= 1
    return data.replace(old, new, 1)


def test_unsupported_grid_type_and_skip(tmp_path, rng):
    a = make_grid(rng, "float", name="a", tiles=False)
    b = make_grid(rng, "vec3s", name="b", tiles=False)
    data = encode_file([a, b])
    path = tmp_path / "u.vdb"
    path.write_bytes(_patched(data, b"Tree_float_5_4_3", b"Tree_quat4_5_4_3"))
    with pytest.raises(vdbflow.UnsupportedGridError, match="grid 'a'.*quat4"):
        read_grids(path)
    (only_b,) = read_grids(path, skip_unsupported=True)
    assert only_b.name == "b"
    assert [h.value_type for h in read_header(path)] == [None, "vec3s"]
    path.write_bytes(_patched(data, b"Tree_float_5_4_3", b"Tree_float_5_4_4"))
    with pytest.raises(vdbflow.UnsupportedGridError, match="5-4-3"):
        read_grids(path)


@pytest.mark.pyopenvdb
def test_frustum_transform_is_unsupported(tmp_path, pyopenvdb):
    pg = pyopenvdb.FloatGrid()
    pg.name = "f"
    pg.getAccessor().setValueOn((1, 2, 3), 1.0)
    pg.transform = pyopenvdb.createFrustumTransform((0, 0, 0), (10, 10, 10), 0.5, 2.0, 1.0)
    ok = pyopenvdb.FloatGrid()
    ok.name = "ok"
    pyopenvdb.write(str(tmp_path / "f.vdb"), grids=[pg, ok])
    with pytest.raises(vdbflow.UnsupportedGridError, match="NonlinearFrustumMap"):
        read_grids(tmp_path / "f.vdb")
    assert [g.name for g in read_grids(tmp_path / "f.vdb", skip_unsupported=True)] == ["ok"]


def test_old_and_new_versions_are_clear_errors(tmp_path, rng):
    data = bytearray(encode_file([make_grid(rng, "float", tiles=False)]))
    data[8:12] = (221).to_bytes(4, "little")
    (tmp_path / "old.vdb").write_bytes(bytes(data))
    with pytest.raises(vdbflow.VdbFormatError, match="old.vdb.*version 221 is older than 222"):
        read_grids(tmp_path / "old.vdb")
    data[8:12] = (300).to_bytes(4, "little")
    (tmp_path / "new.vdb").write_bytes(bytes(data))
    with pytest.raises(vdbflow.VdbFormatError, match="version 300 is newer"):
        read_header(tmp_path / "new.vdb")


def test_stream_without_grid_offsets(tmp_path, rng):
    grids = [make_grid(rng, "vec3s", name="a", tiles=False), make_grid(rng, "float", name="b", tiles=False)]
    data = bytearray(encode_file(grids))
    assert data[20] == 1
    data[20] = 0  # "has grid offsets" flag
    (tmp_path / "s.vdb").write_bytes(bytes(data))
    back = read_grids(tmp_path / "s.vdb")
    for g, r in zip(grids, back):
        assert_same_voxels(g, r)
    assert [h.name for h in read_header(tmp_path / "s.vdb")] == ["a", "b"]


def test_transform_map_types_roundtrip(tmp_path, rng):
    rot = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    rot[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    transforms = [
        Transform.uniform(0.5),
        Transform.uniform(0.5, (1, 2, 3)),
        Transform(np.diag([0.5, 0.25, 2.0, 1.0]), "ScaleMap"),
        Transform.scale_translate((1, 2, 3), (4, 5, 6)),
        Transform(np.array([[1, 0, 0, 4], [0, 1, 0, 5], [0, 0, 1, 6], [0, 0, 0, 1.0]]), "TranslationMap"),
        Transform.affine(rot @ np.diag([0.5, 0.5, 0.5, 1.0])),
        Transform(rot, "UnitaryMap"),
    ]
    grids = [
        make_grid(rng, "float", n=5, name=f"g{k}", tiles=False).replace(transform=t) for k, t in enumerate(transforms)
    ]
    write_grids(tmp_path / "x.vdb", grids)
    for t, r in zip(transforms, read_grids(tmp_path / "x.vdb")):
        assert r.transform == t and r.transform.map_type == t.map_type


def test_metadata_types_roundtrip(tmp_path, rng):
    meta = {
        "s": "text",
        "b": True,
        "i32": np.int32(-3),
        "i64": np.int64(1 << 40),
        "pyint": 5,
        "f": np.float32(0.5),
        "d": 0.25,
        "v3i": np.array([1, 2, 3], np.int32),
        "v3s": np.array([1, 2, 3], np.float32),
        "v3d": np.array([1, 2, 3], np.float64),
        "m4d": np.arange(16.0).reshape(4, 4),
    }
    g = make_grid(rng, "float", n=5, tiles=False).replace(metadata=meta)
    write_grids(tmp_path / "meta.vdb", [g])
    (r,) = read_grids(tmp_path / "meta.vdb")
    assert set(r.metadata) == set(meta)
    expect_types = {
        "s": str,
        "b": bool,
        "i32": np.int32,
        "i64": np.int64,
        "pyint": np.int64,
        "f": np.float32,
        "d": np.float64,
    }
    for k, t in expect_types.items():
        assert type(r.metadata[k]) is t and r.metadata[k] == meta[k]
    for k in ("v3i", "v3s", "v3d", "m4d"):
        assert r.metadata[k].dtype == meta[k].dtype and np.array_equal(r.metadata[k], meta[k])
    with pytest.raises(vdbflow.VdbFormatError, match="metadata 'bad'"):
        write_grids(tmp_path / "bad.vdb", [g.replace(metadata={"bad": [1, 2]})])
    with pytest.raises(vdbflow.VdbFormatError, match="reserved"):
        write_grids(tmp_path / "bad.vdb", [g.replace(metadata={"class": "x"})])
    assert not (tmp_path / "bad.vdb").exists()


def test_empty_grid_and_grid_classes(tmp_path):
    e = SparseGrid.from_coords(
        np.zeros((0, 3), int),
        np.zeros((0, 3), np.float32),
        transform=Transform.uniform(1.0),
        name="empty",
        grid_class="staggered",
        vector_type="covariant",
    )
    ls = SparseGrid.from_coords(
        np.array([[0, 0, 0]]),
        np.array([0.1], np.float32),
        transform=Transform.uniform(1.0),
        name="ls",
        grid_class="level set",
        background=0.3,
    )
    write_grids(tmp_path / "e.vdb", [e, ls], compression="zip")
    re, rls = read_grids(tmp_path / "e.vdb")
    assert re.active_voxel_count == 0 and re.grid_class == "staggered" and re.vector_type == "covariant"
    assert rls.grid_class == "level set" and float(rls.background) == np.float32(0.3)


def test_write_is_atomic(tmp_path, rng):
    good = make_grid(rng, "vec3s", name="vel", tiles=False)
    path = tmp_path / "vel.vdb"
    write_grids(path, [good])
    before = path.read_bytes()
    bad = good.replace(tile_origins=[[0, 0, 0]], tile_sizes=[5], tile_values=[[1, 2, 3]])  # edge 5 cannot be stored
    with pytest.raises(vdbflow.VdbFormatError, match="vel.vdb.*edge 5"):
        write_grids(path, [good, bad])
    assert path.read_bytes() == before  # the old file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["vel.vdb"]  # no temporary left behind
    with pytest.raises(vdbflow.VdbFormatError, match="cannot write"):
        write_grids(tmp_path / "missing-dir" / "x.vdb", [good])
    with pytest.raises(vdbflow.VdbFormatError, match="unknown compression"):
        write_grids(path, [good], compression="lzma")


def test_tiles_of_other_multiples_of_eight_are_split(tmp_path, rng):
    g = make_grid(rng, "float", n=10, tiles=False)
    g = g.replace(tile_origins=[[8192, 0, 0], [16384, 256, 0]], tile_sizes=[8192, 256], tile_values=[1.0, 2.0])
    write_grids(tmp_path / "s.vdb", [g])
    (r,) = read_grids(tmp_path / "s.vdb")
    assert r.active_voxel_count == g.active_voxel_count
    assert sorted(set(r.tile_sizes.tolist())) == [128, 4096] and r.tile_count == 8 + 8


@pytest.mark.pyopenvdb
def test_metadata_written_by_pyopenvdb(tmp_path, pyopenvdb):
    pg = pyopenvdb.FloatGrid()
    pg.getAccessor().setValueOn((0, 0, 0), 1.0)
    pg.metadata = {"s": "text", "b": True, "i": 7, "f": 0.25, "v3i": (1, 2, 3), "v3d": (0.5, 1.5, 2.5)}
    pg.name = "m"  # after the metadata, which replaces the name too
    pyopenvdb.write(str(tmp_path / "m.vdb"), grids=[pg])
    (g,) = read_grids(tmp_path / "m.vdb")
    meta = dict(g.metadata)
    assert meta["s"] == "text" and meta["b"] is True
    assert type(meta["i"]) is np.int32 and meta["i"] == 7  # pyopenvdb stores a Python int as int32
    assert type(meta["f"]) is np.float64 and meta["f"] == 0.25
    assert meta["v3i"].dtype == np.int32 and meta["v3i"].tolist() == [1, 2, 3]
    assert meta["v3d"].dtype == np.float64 and meta["v3d"].tolist() == [0.5, 1.5, 2.5]
    # and back: libopenvdb sees the same values
    write_grids(tmp_path / "n.vdb", [g])
    back = pyopenvdb.read(str(tmp_path / "n.vdb"), "m").metadata
    assert {k: back[k] for k in meta} == {
        "s": "text",
        "b": True,
        "i": 7,
        "f": 0.25,
        "v3i": (1, 2, 3),
        "v3d": (0.5, 1.5, 2.5),
    }


@pytest.mark.pyopenvdb
def test_unnamed_grids(tmp_path, rng, pyopenvdb):
    grids = [make_grid(rng, "float", n=5 + k, name="", tiles=False) for k in range(2)]
    write_grids(tmp_path / "u.vdb", grids)
    assert [h.unique_name for h in read_header(tmp_path / "u.vdb")] == ["\x1e0", "\x1e1"]
    assert [g.name for g in read_grids(tmp_path / "u.vdb")] == ["", ""]
    theirs = pyopenvdb.readAll(str(tmp_path / "u.vdb"))[0]
    assert [(g.name, g.activeVoxelCount()) for g in theirs] == [("", 5), ("", 6)]


@pytest.mark.pyopenvdb
@pytest.mark.parametrize("half", [False, True])
def test_leaf_without_active_voxels(tmp_path, pyopenvdb, half):
    pg = pyopenvdb.FloatGrid(background=0.5)
    pg.name = "e"
    acc = pg.getAccessor()
    acc.setValueOn((0, 0, 0), 1.0)
    acc.setValueOff((0, 0, 0), 3.0)  # the leaf stays, with no active voxel
    acc.setValueOn((100, 0, 0), 2.0)
    pg.saveFloatAsHalf = half
    pyopenvdb.write(str(tmp_path / "e.vdb"), grids=[pg])
    (r,) = read_grids(tmp_path / "e.vdb")
    assert r.leaf_count == 2 and r.active_voxel_count == 1
    k = int(np.flatnonzero(~r.leaf_masks.any(axis=(1, 2, 3)))[0])
    assert r.leaf_values[k, 0, 0, 0] == 3.0 and r.leaf_values[k, 1, 0, 0] == 0.5
    write_grids(tmp_path / "f.vdb", [r], half=half)
    back = pyopenvdb.read(str(tmp_path / "f.vdb"), "e")
    assert back.leafCount() == 2 and back.activeVoxelCount() == 1
    assert back.getConstAccessor().getValue((0, 0, 0)) == 3.0

"""vdbflow.io.vdb: write -> read round trips and cross-checks with libopenvdb (pyopenvdb), both ways."""

from __future__ import annotations

import numpy as np
import pytest

import vdbflow
from vdbflow import SparseGrid, Transform
from vdbflow.io.vdb import read_grid, read_grids, read_header, write_grids

COMPRESSIONS = ("blosc", "zip", "none")


def sorted_voxels(grid: SparseGrid):
    """Active coordinates and values, sorted by coordinate (order-independent comparison)."""
    c = grid.coords().astype(np.int64)
    v = grid.values()
    order = np.lexsort((c[:, 2], c[:, 1], c[:, 0]))
    return c[order], v[order]


def pyopenvdb_grid(cls, name: str, ijk, values, **kw):
    """A pyopenvdb grid (``cls(**kw)``, e.g. ``background=``) named ``name`` with the voxels ``ijk``
    (N, 3) set active at ``values``: one a voxel (scalars, or rows of 3), or one value for all."""
    pg = cls(**kw)
    pg.name = name
    acc = pg.getAccessor()
    coords = np.asarray(ijk).tolist()
    vals = np.asarray(values).tolist() if np.ndim(values) else [values] * len(coords)
    for c, v in zip(coords, vals):
        acc.setValueOn(tuple(c), tuple(v) if isinstance(v, list) else v)
    return pg


def pyopenvdb_voxels(pgrid):
    """Active voxels of a pyopenvdb grid (tiles expanded), sorted by coordinate."""
    items = [(it.min, it.max, it.value) for it in pgrid.citerOnValues()]
    if not items:
        return np.zeros((0, 3), np.int64), np.zeros((0,))
    lo = np.array([i[0] for i in items], np.int64)
    hi = np.array([i[1] for i in items], np.int64)
    val = np.array([i[2] for i in items])
    single = np.all(lo == hi, axis=1)
    coords, values = [lo[single]], [val[single]]
    for k in np.flatnonzero(~single):
        r = [np.arange(lo[k, a], hi[k, a] + 1) for a in range(3)]
        g = np.stack(np.meshgrid(*r, indexing="ij"), axis=-1).reshape(-1, 3)
        coords.append(g)
        values.append(np.repeat(val[k : k + 1], len(g), axis=0))
    c = np.concatenate(coords)
    v = np.concatenate(values)
    order = np.lexsort((c[:, 2], c[:, 1], c[:, 0]))
    return c[order], v[order]


def random_vec3_grid(rng, n=3000, spread=300, name="vel"):
    ijk = rng.integers(-spread, spread, (n, 3))
    vals = rng.standard_normal((n, 3)).astype(np.float32)
    vals[: n // 10] = 0.0  # active voxels equal to the background must stay active
    return SparseGrid.from_coords(
        ijk,
        vals,
        transform=Transform.uniform(0.25, (1.0, -2.0, 0.5)),
        name=name,
        vector_type="contravariant relative",
        metadata={"vdbflow_time": 0.125, "vdbflow_frame": np.int32(7)},
    )


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_vec3s_roundtrip_is_exact(tmp_path, rng, compression):
    g = random_vec3_grid(rng)
    path = tmp_path / "a.vdb"
    write_grids(path, [g], compression=compression)
    (r,) = read_grids(path)
    c0, v0 = sorted_voxels(g)
    c1, v1 = sorted_voxels(r)
    assert np.array_equal(c0, c1)
    assert np.array_equal(v0.view(np.uint32), v1.view(np.uint32))
    assert r.transform == g.transform and r.transform.map_type == g.transform.map_type
    assert r.name == "vel" and r.vector_type == "contravariant relative" and r.value_type == "vec3s"
    assert dict(r.metadata) == {"vdbflow_time": 0.125, "vdbflow_frame": 7}
    assert type(r.metadata["vdbflow_time"]) is np.float64
    assert type(r.metadata["vdbflow_frame"]) is np.int32


@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_float_roundtrip_keeps_inactive_leaf_values(tmp_path, rng, compression):
    ijk = rng.integers(-40, 40, (400, 3))
    g = SparseGrid.from_coords(
        ijk, rng.random(400).astype(np.float32), transform=Transform.uniform(0.1), name="density", background=0.5
    )
    lv = np.array(g.leaf_values)
    lv[~g.leaf_masks] = rng.random(int((~g.leaf_masks).sum())).astype(np.float32)
    lv[0][~g.leaf_masks[0]] = -0.5  # one leaf whose inactive values are all -background
    lv[1][~g.leaf_masks[1]] = 3.0  # one leaf with one non-background inactive value
    lv[2][~g.leaf_masks[2]] = 0.5
    g = g.replace(leaf_values=lv)
    path = tmp_path / "b.vdb"
    write_grids(path, [g], compression=compression)
    (r,) = read_grids(path)
    order = np.lexsort(g.leaf_origins.T[::-1])
    rorder = np.lexsort(r.leaf_origins.T[::-1])
    assert np.array_equal(g.leaf_origins[order], r.leaf_origins[rorder])
    assert np.array_equal(g.leaf_masks[order], r.leaf_masks[rorder])
    assert np.array_equal(g.leaf_values[order], r.leaf_values[rorder])
    assert float(r.background) == 0.5


@pytest.mark.pyopenvdb
@pytest.mark.parametrize("compression", COMPRESSIONS)
def test_pyopenvdb_reads_what_we_write(tmp_path, rng, pyopenvdb, compression):
    g = random_vec3_grid(rng)
    path = tmp_path / "c.vdb"
    write_grids(path, [g], compression=compression)
    pg = pyopenvdb.read(str(path), "vel")
    assert pg.activeVoxelCount() == g.active_voxel_count
    c0, v0 = sorted_voxels(g)
    c1, v1 = pyopenvdb_voxels(pg)
    assert np.array_equal(c0, c1)
    assert np.array_equal(v0, v1.astype(np.float32))
    assert pg.metadata["vdbflow_frame"] == 7 and pg.metadata["vdbflow_time"] == 0.125
    assert pg.vectorType == pyopenvdb.VectorType.CONTRAVARIANT_RELATIVE
    assert np.allclose(pg.transform.indexToWorld((1, 2, 3)), g.transform.index_to_world((1, 2, 3)))


@pytest.mark.pyopenvdb
def test_we_read_what_pyopenvdb_writes(tmp_path, rng, pyopenvdb):
    ijk = rng.integers(-500, 500, (1500, 3))
    vals = rng.standard_normal((1500, 3)).astype(np.float32)
    pv = pyopenvdb_grid(pyopenvdb.Vec3SGrid, "vel", ijk, vals)
    pv.fill((1016, 1024, 1024), (1159, 1151, 1151), (1.0, 2.0, 3.0), True)  # tiles of 128 and 8
    pv.transform = pyopenvdb.createLinearTransform(voxelSize=0.5)
    pf = pyopenvdb_grid(pyopenvdb.FloatGrid, "density", ijk[:300], ijk[:300, 0] * 0.25, background=1.5)
    path = tmp_path / "d.vdb"
    pyopenvdb.write(str(path), grids=[pv, pf])
    rv, rf = read_grids(path)
    assert rv.tile_count > 0 and set(rv.tile_sizes.tolist()) >= {8, 128}
    for ours, theirs in ((rv, pv), (rf, pf)):
        c0, v0 = sorted_voxels(ours)
        c1, v1 = pyopenvdb_voxels(theirs)
        assert np.array_equal(c0, c1)
        assert np.array_equal(v0, v1.astype(np.float32))
    assert float(rf.background) == 1.5
    assert rv.transform == Transform.uniform(0.5)
    hv, hf = read_header(path)
    assert (hv.name, hv.value_type, hf.name, hf.value_type) == ("vel", "vec3s", "density", "float")
    assert hv.transform == rv.transform and hf.background == 1.5
    assert read_grid(path, "density").active_voxel_count == rf.active_voxel_count


def test_read_grid_by_name_and_missing(tmp_path, rng):
    a = random_vec3_grid(rng, n=50, name="a")
    b = random_vec3_grid(rng, n=60, name="b")
    path = tmp_path / "e.vdb"
    write_grids(path, [a, b])
    assert read_grid(path).name == "a"
    assert read_grid(path, "b").active_voxel_count == b.active_voxel_count
    with pytest.raises(vdbflow.VdbFormatError, match="no grid named 'c'"):
        read_grid(path, "c")


@pytest.mark.pyopenvdb
@pytest.mark.parametrize("flags", [0, 1, 4])  # none, zip, blosc -- all without active-mask compression
def test_without_mask_compression(tmp_path, rng, pyopenvdb, flags):
    from vdbflow.io.vdb import decode_grids, encode_file

    g = random_vec3_grid(rng, n=500)
    g = g.replace(tile_origins=[[4096, 0, 0]], tile_sizes=[8], tile_values=[[1.0, 2.0, 3.0]])
    data = encode_file([g], flags=flags)
    (tmp_path / "f.vdb").write_bytes(data)
    (r,) = decode_grids(data)
    c0, v0 = sorted_voxels(g)
    c1, v1 = sorted_voxels(r)
    c2, v2 = pyopenvdb_voxels(pyopenvdb.read(str(tmp_path / "f.vdb"), "vel"))
    assert np.array_equal(c0, c1) and np.array_equal(v0, v1)
    assert np.array_equal(c0, c2) and np.array_equal(v0, v2.astype(np.float32))

"""Property tests (hypothesis) for vdbflow.io.vdb: random sparse topologies x value types x
compressions x half precision, written by vdbflow and read by libopenvdb, and the reverse."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_vdb_roundtrip import pyopenvdb_grid, pyopenvdb_voxels, sorted_voxels
from vdbflow import SparseGrid, Transform
from vdbflow.io.vdb import decode_grids, decode_headers, encode_file

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
TYPES = {
    "float": (np.float32, ()),
    "vec3s": (np.float32, (3,)),
    "double": (np.float64, ()),
    "vec3d": (np.float64, (3,)),
    "int32": (np.int32, ()),
    "int64": (np.int64, ()),
    "vec3i": (np.int32, (3,)),
    "bool": (np.bool_, ()),
}


@st.composite
def topologies(draw):
    """Active coordinates: clusters (several leaves), lone voxels, negative coordinates, or nothing."""
    n_clusters = draw(st.integers(0, 3))
    parts = []
    for _ in range(n_clusters):
        centre = np.array(draw(st.tuples(*[st.integers(-5000, 5000)] * 3)))
        size = draw(st.integers(1, 60))
        seed = draw(st.integers(0, 2**32 - 1))
        parts.append(centre + np.random.default_rng(seed).integers(-12, 12, (size, 3)))
    singles = draw(st.lists(st.tuples(*[st.integers(-100000, 100000)] * 3), max_size=4))
    if singles:
        parts.append(np.array(singles))
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros((0, 3), np.int64)


@st.composite
def tiles(draw):
    """Active tiles away from the voxels (at x >= 2**20): 8, 128 and 4096 edges."""
    out = []
    for k, size in enumerate(draw(st.lists(st.sampled_from([8, 128, 4096]), max_size=3, unique=True))):
        o = np.array(draw(st.tuples(st.just(0), st.integers(-3, 3), st.integers(-3, 3)))) * 4096
        o[0] = (1 << 20) + 16384 * k  # one x block per tile: tiles never overlap
        out.append((o, size))
    return out


def values_for(value_type, n, seed):
    dt, shape = TYPES[value_type]
    rng = np.random.default_rng(seed)
    if dt == np.bool_:
        return rng.random((n, *shape)) < 0.5
    if np.issubdtype(dt, np.integer):
        return rng.integers(-(2**31), 2**31 - 1, (n, *shape)).astype(dt)
    v = rng.standard_normal((n, *shape)) * 10.0 ** rng.integers(-3, 4, (n, *shape))
    v[: n // 4] = 0.0  # active voxels equal to the background
    return v.astype(dt)


def build(value_type, ijk, tile_list, seed, background=None):
    vals = values_for(value_type, len(ijk), seed)
    g = SparseGrid.from_coords(
        ijk,
        vals,
        transform=Transform.uniform(0.1, (0.5, 0, -1)),
        name="g",
        value_type=value_type,
        background=background,
        metadata={"seed": seed, "label": f"s{seed}", "ratio": np.float32(seed % 7) / 3},
    )
    if tile_list:
        tv = values_for(value_type, len(tile_list), seed + 1)
        g = g.replace(tile_origins=[o for o, _ in tile_list], tile_sizes=[s for _, s in tile_list], tile_values=tv)
    return g


def leaves_sorted(g):
    o = np.lexsort(g.leaf_origins.T[::-1])
    t = np.lexsort(g.tile_origins.T[::-1])
    return (g.leaf_origins[o], g.leaf_masks[o], g.leaf_values[o], g.tile_origins[t], g.tile_sizes[t], g.tile_values[t])


@SETTINGS
@given(
    ijk=topologies(),
    tile_list=tiles(),
    value_type=st.sampled_from(sorted(TYPES)),
    compression=st.sampled_from(["blosc", "zip", "none"]),
    half=st.booleans(),
    seed=st.integers(0, 10**6),
)
def test_vdbflow_roundtrip(ijk, tile_list, value_type, compression, half, seed):
    g = build(value_type, ijk, tile_list, seed)
    data = encode_file([g], compression=compression, half=half)
    (r,) = decode_grids(data)
    (h,) = decode_headers(data)
    if g.active_voxel_count:
        assert np.array_equal(h.file_metadata["file_bbox_min"], g.index_bbox[0])
        assert np.array_equal(h.file_metadata["file_bbox_max"], g.index_bbox[1])
    assert h.file_metadata["file_voxel_count"] == g.active_voxel_count
    real = TYPES[value_type][0] in (np.float32, np.float64)
    expect = g
    if half and real:
        expect = g.replace(
            leaf_values=g.leaf_values.astype(np.float16).astype(g.dtype),
            tile_values=g.tile_values.astype(np.float16).astype(g.dtype),
        )
    for a, b in zip(leaves_sorted(expect), leaves_sorted(r)):
        assert np.array_equal(a, b)
    assert r.transform == g.transform and dict(r.metadata) == dict(g.metadata)


@pytest.mark.pyopenvdb
@SETTINGS
@given(
    ijk=topologies(),
    tile_list=tiles(),
    value_type=st.sampled_from(["float", "vec3s", "bool"]),
    compression=st.sampled_from(["blosc", "zip", "none"]),
    half=st.booleans(),
    seed=st.integers(0, 10**6),
)
def test_pyopenvdb_reads_vdbflow(tmp_path, pyopenvdb, ijk, tile_list, value_type, compression, half, seed):
    g = build(value_type, ijk, [t for t in tile_list if t[1] == 8], seed)  # keep the expansion small
    path = tmp_path / "w.vdb"
    path.write_bytes(encode_file([g], compression=compression, half=half))
    pg = pyopenvdb.readAll(str(path))[0][0]
    assert pg.activeVoxelCount() == g.active_voxel_count
    c0, v0 = sorted_voxels(g)
    c1, v1 = pyopenvdb_voxels(pg)
    assert np.array_equal(c0, c1)
    if half and value_type != "bool":
        v0 = v0.astype(np.float16).astype(np.float32)
    assert np.array_equal(v0, v1.astype(v0.dtype).reshape(v0.shape))
    assert pg.metadata["seed"] == seed and pg.metadata["label"] == f"s{seed}"
    assert pg.metadata["ratio"] == pytest.approx(float(g.metadata["ratio"]))
    assert np.allclose(pg.transform.indexToWorld((1, 2, 3)), g.transform.index_to_world((1, 2, 3)))


@pytest.mark.pyopenvdb
@SETTINGS
@given(
    ijk=topologies(),
    value_type=st.sampled_from(["float", "vec3s", "bool"]),
    half=st.booleans(),
    seed=st.integers(0, 10**6),
    fills=st.lists(st.tuples(st.integers(-300, 300), st.integers(1, 40), st.booleans()), max_size=2),
)
def test_vdbflow_reads_pyopenvdb(tmp_path, pyopenvdb, ijk, value_type, half, seed, fills):
    cls = {"float": pyopenvdb.FloatGrid, "vec3s": pyopenvdb.Vec3SGrid, "bool": pyopenvdb.BoolGrid}[value_type]
    vals = values_for(value_type, len(ijk) + len(fills), seed)
    pg = pyopenvdb_grid(cls, "p", ijk, vals[: len(ijk)])
    for (start, size, active), v in zip(fills, vals[len(ijk) :].tolist()):
        lo = (start, start - 7, 2 * start)
        hi = (start + size, start + 2 * size, 2 * start + size)
        pg.fill(lo, hi, tuple(v) if isinstance(v, list) else v, active)
    pg.saveFloatAsHalf = half
    path = tmp_path / "p.vdb"
    pyopenvdb.write(str(path), grids=[pg])
    (r,) = decode_grids(path.read_bytes())
    pg.saveFloatAsHalf = False
    c0, v0 = sorted_voxels(r)
    c1, v1 = pyopenvdb_voxels(pg)
    assert np.array_equal(c0, c1)
    v1 = v1.astype(v0.dtype).reshape(v0.shape)
    if half and value_type != "bool":
        v1 = v1.astype(np.float16).astype(np.float32)
    assert np.array_equal(v0, v1)

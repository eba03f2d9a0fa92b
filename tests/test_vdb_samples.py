"""vdbflow.io.vdb reads every real file in tests/data/vdb-samples/ exactly as libopenvdb does."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import sample_files
from test_vdb_roundtrip import pyopenvdb_voxels, sorted_voxels
from vdbflow.io.vdb import read_grids, read_header

_CLASS = {"unknown": "unknown", "level set": "level set", "fog volume": "fog volume", "staggered": "staggered"}


def _leaf_block(pgrid, origin, comps):
    shape = (8, 8, 8, 3) if comps == 3 else (8, 8, 8)
    arr = np.zeros(shape, np.float32)
    pgrid.copyToArray(arr, ijk=tuple(int(v) for v in origin))
    return arr


@pytest.mark.pyopenvdb
@pytest.mark.parametrize("path", sample_files(), ids=lambda p: p.name)
def test_sample_equals_pyopenvdb(path, pyopenvdb, rng):
    ours = read_grids(path)
    theirs, _file_meta = pyopenvdb.readAll(str(path))
    assert len(ours) == len(theirs)
    for g, pg in zip(ours, theirs):
        assert g.name == pg.name
        assert g.active_voxel_count == pg.activeVoxelCount()
        assert g.leaf_count == pg.leafCount()
        assert g.grid_class == pg.gridClass
        c0, v0 = sorted_voxels(g)
        c1, v1 = pyopenvdb_voxels(pg)
        assert np.array_equal(c0, c1)
        assert np.array_equal(v0, v1.astype(v0.dtype))
        # inactive values inside leaves as well, on a sample of leaves
        for k in rng.choice(g.leaf_count, size=min(40, g.leaf_count), replace=False):
            block = _leaf_block(pg, g.leaf_origins[k], g.components)
            assert np.array_equal(g.leaf_values[k], block)
        assert np.array_equal(
            np.asarray(g.background, np.float32).ravel(), np.asarray(pg.background, np.float32).ravel()
        )
        probe = np.array([[3, -4, 5], [0, 0, 0], [17, 2, -9]])
        assert np.allclose(
            g.transform.index_to_world(probe),
            [pg.transform.indexToWorld(tuple(p)) for p in probe.tolist()],
            rtol=0,
            atol=1e-9,
        )
        theirs_meta = {
            k: v
            for k, v in pg.metadata.items()
            if k not in ("class", "name", "vector_type", "is_saved_as_half_float") and not k.startswith("file_")
        }
        assert set(g.metadata) == set(theirs_meta)
        for k, v in theirs_meta.items():
            assert np.all(np.asarray(g.metadata[k]) == np.asarray(v)), k


@pytest.mark.parametrize("path", sample_files(), ids=lambda p: p.name)
def test_sample_header_matches_full_read(path):
    headers = read_header(path)
    grids = read_grids(path)
    assert [h.name for h in headers] == [g.name for g in grids]
    for h, g in zip(headers, grids):
        assert h.value_type == g.value_type
        assert h.transform == g.transform and h.transform.map_type == g.transform.map_type
        assert h.grid_class == g.grid_class
        assert dict(h.metadata).keys() == dict(g.metadata).keys()
        assert np.array_equal(np.asarray(h.background), np.asarray(g.background))
        if "file_voxel_count" in h.file_metadata:
            assert int(h.file_metadata["file_voxel_count"]) == g.active_voxel_count


def test_sample_versions_and_half():
    by_name = {p.name: p for p in sample_files()}
    (sphere,) = read_header(by_name["mjurczyk-openvdb__sphere.vdb"])
    assert sphere.file_version == 222 and sphere.saved_as_half and sphere.grid_class == "level set"
    (gaffer,) = read_header(by_name["gaffer__GafferArnoldTest_sphere.vdb"])
    assert gaffer.file_version == 223
    heads = read_header(by_name["arnold-usd__grids.vdb"])
    assert [h.name for h in heads] == ["density"] * 3
    assert len({h.unique_name for h in heads}) == 3

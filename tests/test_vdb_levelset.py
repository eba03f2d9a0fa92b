"""Level sets keep their inside (issue 12.7): inactive tiles whose value is not the background (an
SDF's interior, -background) survive read and write, checked against libopenvdb (pyopenvdb)."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.io.vdb import read_grid, write_grids

from tests.conftest import SAMPLES

pytestmark = pytest.mark.pyopenvdb


def _probe_points(rng, radius, n=400):
    """Index points inside, on and outside a sphere of ``radius`` voxels around the origin."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(0, 1.6 * radius, n)
    return np.round(d * r[:, None]).astype(int)


def _values(pgrid, ijk):
    acc = pgrid.getConstAccessor()
    return np.array([acc.getValue(tuple(map(int, c))) for c in ijk])


@pytest.mark.parametrize("compression", ["blosc", "none"])
def test_level_set_sphere_round_trips_with_its_inside(tmp_path, pyopenvdb, rng, compression):
    vdb = pyopenvdb
    # a large sphere: a narrow band of leaves, and inside it inactive tiles at -background
    src = vdb.createLevelSetSphere(radius=60.0, center=(0, 0, 0), voxelSize=1.0, halfWidth=3.0)
    src.name = "ls"
    inside_tiles = [it for it in src.citerOffValues() if it.count > 1 and it.value < 0]
    assert inside_tiles, "the sphere must have interior tiles for this test to mean anything"
    p_in = tmp_path / "in.vdb"
    vdb.write(str(p_in), grids=[src])

    g = read_grid(p_in, "ls")
    assert g.grid_class == "level set"
    assert len(g.inactive_tile_sizes) and np.all(g.inactive_tile_values < 0)
    assert set(g.inactive_tile_sizes.tolist()) <= {8, 128}
    p_out = tmp_path / "out.vdb"
    write_grids(p_out, [g], compression=compression)

    back = vdb.read(str(p_out), "ls")
    probes = _probe_points(rng, 60.0)
    centre = np.zeros((1, 3), int)
    ours, theirs = _values(back, np.r_[probes, centre]), _values(src, np.r_[probes, centre])
    np.testing.assert_array_equal(ours, theirs)  # exact, inside, band and outside
    assert theirs[-1] == -src.background  # the centre is inside
    assert back.activeVoxelCount() == src.activeVoxelCount()

    # every inactive tile comes back with its value, and so does our own reading of it
    def tiles(grid):
        return sorted(
            (tuple(it.min), it.count, float(it.value))
            for it in grid.citerOffValues()
            if it.count > 1 and it.value != grid.background
        )

    assert tiles(back) == tiles(src)
    again = read_grid(p_out, "ls")
    np.testing.assert_array_equal(again.inactive_tile_origins, g.inactive_tile_origins)
    np.testing.assert_array_equal(again.inactive_tile_values, g.inactive_tile_values)


def test_openvdb_sample_level_set_keeps_its_sign(tmp_path, pyopenvdb):
    """The openvdb.org sphere (file version 222, half floats): read, written, re-read by libopenvdb."""
    path = SAMPLES / "mjurczyk-openvdb__sphere.vdb"
    g = read_grid(path)
    out = tmp_path / "s.vdb"
    write_grids(out, [g])
    src = pyopenvdb.read(str(path), g.name)
    back = pyopenvdb.read(str(out), g.name)
    ijk = [(0, 0, 0), (5, 3, 1), (-10, 0, 2), (200, 0, 0)]
    np.testing.assert_array_equal(_values(back, ijk), _values(src, ijk))
    assert _values(back, [(0, 0, 0)])[0] < 0

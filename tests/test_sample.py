from __future__ import annotations

import numpy as np
import pytest

from _advect_reference import DictGrid, sample_ref
import vdbflow
from vdbflow import SparseGrid, Transform, VdbflowError, sample


def _grid(rng, comps=3, n=400, span=20, transform=None, tiles=False, inactive=False):
    ijk = np.unique(rng.integers(-span, span, (n, 3)), axis=0)
    shape = (len(ijk), 3) if comps == 3 else (len(ijk),)
    vals = rng.normal(size=shape).astype(np.float32)
    tr = transform or Transform.uniform(0.5, (0.3, -0.2, 0.1))
    bg = np.full(shape[1:], 0.25, np.float32)
    g = SparseGrid.from_coords(ijk, vals, transform=tr, background=bg)
    if inactive:  # stored values in inactive leaf voxels differ from the background
        lv = np.array(g.leaf_values)
        lv[~g.leaf_masks] = rng.normal(size=lv[~g.leaf_masks].shape)
        g = g.replace(leaf_values=lv)
    if tiles:
        tv = rng.normal(size=(2, *shape[1:])).astype(np.float32)
        g = g.replace(tile_origins=[[40, 0, 0], [128, -128, 0]], tile_sizes=[8, 128], tile_values=tv)
    return g


def _points(rng, g, n=300):
    lo, hi = g.index_bbox
    p = rng.uniform(lo - 2, hi + 2, (n, 3))
    p[: n // 10] = np.round(p[: n // 10])  # exactly on voxels
    return g.transform.index_to_world(p)


@pytest.mark.parametrize("method", ["trilinear", "active"])
@pytest.mark.parametrize("comps", [3, 1])
def test_matches_reference_sampler(rng, method, comps):
    g = _grid(rng, comps=comps, tiles=True, inactive=True)
    pts = _points(rng, g)
    # include points inside and around both tiles
    extra = g.transform.index_to_world(rng.uniform([38, -2, -2], [50, 10, 10], (50, 3)))
    extra2 = g.transform.index_to_world(rng.uniform([126, -130, -2], [260, 2, 130], (50, 3)))
    pts = np.concatenate([pts, extra, extra2])
    got, inside = sample(g, pts, method=method)
    want, want_inside = sample_ref(DictGrid(g), pts, method)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(inside, want_inside)
    assert inside.any() and not inside.all()


def test_voxel_centres_give_stored_values(rng):
    g = _grid(rng, inactive=True)
    c = g.coords()
    got, inside = sample(g, g.transform.index_to_world(c))
    np.testing.assert_allclose(got, g.values(), rtol=0, atol=1e-12)
    assert inside.all()
    # an inactive voxel inside a leaf gives its stored value, a voxel far away the background
    l = int(np.argmax((~g.leaf_masks).reshape(g.leaf_count, -1).any(1)))
    x, y, z = np.argwhere(~g.leaf_masks[l])[0]
    ijk = g.leaf_origins[l] + [x, y, z]
    got, inside = sample(g, g.transform.index_to_world(np.array([ijk, [500, 500, 500]], float)))
    np.testing.assert_allclose(got[0], g.leaf_values[l, x, y, z], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got[1], g.background)
    assert inside.tolist() == [any(sample_ref(DictGrid(g), g.transform.index_to_world([ijk]))[1]), False]


def test_linear_field_is_sampled_exactly_on_an_affine_transform(rng):
    m = np.eye(4)
    m[:3, :3] = [[0.4, 0.1, 0.0], [-0.1, 0.5, 0.05], [0.0, 0.02, 0.3]]
    m[:3, 3] = [1.0, 2.0, -3.0]
    tr = Transform.affine(m)
    r = np.arange(-6, 7)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    J = np.array([[0.0, -1.0, 0.5], [1.0, 0.0, 0.0], [0.25, 0.0, 0.0]])
    xyz = tr.index_to_world(ijk)
    g = SparseGrid.from_coords(ijk, (xyz @ J.T).astype(np.float64), transform=tr)
    assert g.value_type == "vec3d"
    p = tr.index_to_world(rng.uniform(-5.5, 5.5, (200, 3)))
    for method in ("trilinear", "active"):
        got, inside = sample(g, p, method=method)
        np.testing.assert_allclose(got, p @ J.T, atol=1e-12)
        assert inside.all()


def test_active_method_keeps_the_region_value_at_its_edge():
    # one active voxel of value 2 with background 0: trilinear fades, active keeps 2
    g = SparseGrid.from_coords(
        np.array([[0, 0, 0]]), np.array([[2.0, 0, 0]], np.float32), transform=Transform.uniform(1.0)
    )
    p = np.array([[0.5, 0.5, 0.5], [-0.9, 0.0, 0.0], [1.5, 0.0, 0.0]])
    tri, ins_t = sample(g, p)
    act, ins_a = sample(g, p, method="active")
    np.testing.assert_allclose(tri[:, 0], [0.25, 0.2, 0.0])
    np.testing.assert_allclose(act[:, 0], [2.0, 2.0, 0.0])
    assert ins_t.tolist() == ins_a.tolist() == [True, True, False]


def test_points_far_away_are_outside_and_non_finite_ones_rejected():
    g = SparseGrid.from_coords(
        np.array([[0, 0, 0]]),
        np.ones((1, 3), np.float32),
        transform=Transform.uniform(1.0),
        background=np.float32([1, 2, 3]),
    )
    p = np.array([[1e12, 0, 0], [-1e300, 0, 0], [9e6, 9e6, 9e6]])
    got, inside = sample(g, p)
    assert not inside.any()
    np.testing.assert_array_equal(got, np.tile([1.0, 2.0, 3.0], (3, 1)))
    with pytest.raises(VdbflowError, match="non-finite"):
        sample(g, np.array([[np.nan, 0, 0]]))


def test_empty_grid_and_no_points():
    g = SparseGrid.from_coords(np.zeros((0, 3), int), np.zeros((0, 3), np.float32), transform=Transform.uniform(1.0))
    got, inside = sample(g, np.zeros((3, 3)))
    assert got.shape == (3, 3) and not inside.any() and not got.any()
    got, inside = sample(g, np.zeros((0, 3)))
    assert got.shape == (0, 3) and inside.shape == (0,)


def test_bad_input_raises_vdbflow_errors(rng):
    g = _grid(rng)
    with pytest.raises(VdbflowError, match=r"shape \(N, 3\)"):
        sample(g, np.zeros((4, 2)))
    with pytest.raises(VdbflowError, match="numeric"):
        sample(g, np.array([["a", "b", "c"]]))
    with pytest.raises(VdbflowError, match="unknown sampling method 'cubic'"):
        sample(g, np.zeros((1, 3)), method="cubic")
    with pytest.raises(VdbflowError, match="SparseGrid"):
        sample("grid.vdb", np.zeros((1, 3)))


@pytest.mark.pyopenvdb
def test_tree_semantics_match_libopenvdb(pyopenvdb, tmp_path, rng):
    """Tiles, inactive leaf values and background as libopenvdb's own tree has them:
    a grid built with pyopenvdb (fill -> tiles, setValueOff -> inactive values),
    read by vdbflow, sampled, and compared with BoxSampler's formula evaluated
    on pyopenvdb's accessor."""
    vdb = pyopenvdb
    g = vdb.Vec3SGrid(background=(0.5, -0.5, 0.25))
    g.name = "vel"
    g.transform = vdb.createLinearTransform(voxelSize=0.5)
    g.fill((8, 0, 0), (15, 7, 7), (1.0, 2.0, 3.0), active=True)  # one 8^3 tile
    g.fill((128, 0, 0), (255, 127, 127), (-1.0, 0.5, 2.0), active=True)  # one 128^3 tile
    acc = g.getAccessor()
    ijk = rng.integers(-12, 8, (400, 3))
    for c in ijk.tolist():
        acc.setValueOn(tuple(c), tuple(rng.normal(size=3).tolist()))
    for c in rng.integers(-12, 8, (150, 3)).tolist():
        acc.setValueOff(tuple(c), tuple(rng.normal(size=3).tolist()))
    path = tmp_path / "t.vdb"
    vdb.write(str(path), grids=[g])
    ours = vdbflow.read_grid(path, "vel")
    assert ours.tile_count >= 2
    pts_is = np.concatenate([rng.uniform(-14, 18, (300, 3)), rng.uniform([126, -2, -2], [258, 130, 130], (100, 3))])
    got, inside = sample(ours, ours.transform.index_to_world(pts_is))
    want = []
    want_in = []
    for p in pts_is:
        i0 = np.floor(p).astype(int)
        u = p - i0
        vals, act = {}, False
        for a in (0, 1):
            for b in (0, 1):
                for c in (0, 1):
                    q = (int(i0[0] + a), int(i0[1] + b), int(i0[2] + c))
                    vals[a, b, c] = np.array(acc.getValue(q), np.float64)
                    act = act or acc.isValueOn(q)

        def lerp(x, y, t):
            return x + (y - x) * t

        want.append(
            lerp(
                lerp(lerp(vals[0, 0, 0], vals[0, 0, 1], u[2]), lerp(vals[0, 1, 0], vals[0, 1, 1], u[2]), u[1]),
                lerp(lerp(vals[1, 0, 0], vals[1, 0, 1], u[2]), lerp(vals[1, 1, 0], vals[1, 1, 1], u[2]), u[1]),
                u[0],
            )
        )
        want_in.append(act)
    np.testing.assert_allclose(got, np.array(want), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(inside, want_in)


@pytest.mark.parametrize("tiles", [False, True])
def test_padded_atlas_borders_are_what_the_sampler_reads_there(rng, tiles):
    """Each leaf's +1 face, edge and corner (pad_leaves: one lookup per neighbouring 8-voxel block) hold, voxel
    by voxel, what a lookup of that voxel gives: a neighbour leaf's voxel, a tile's value or the background."""
    from vdbflow.field._kernels import PAD, _lookup
    from vdbflow.field.sampling import _build_index

    ijk = np.unique(rng.integers(-20, 32, (500, 3)), axis=0)
    vals = rng.normal(size=(len(ijk), 3)).astype(np.float32)
    g = SparseGrid.from_coords(ijk, vals, transform=Transform.uniform(0.5), background=np.full(3, 0.25, np.float32))
    lv = np.array(g.leaf_values)
    lv[~g.leaf_masks] = rng.normal(size=lv[~g.leaf_masks].shape)  # inactive voxels' values differ too
    g = g.replace(leaf_values=lv)
    if tiles:  # beside the leaves at x origin 24 (a 32-voxel tile) and below those at x origin -24 (an 8-voxel one)
        tv = rng.normal(size=(2, 3)).astype(np.float32)
        lo = g.leaf_origins
        assert (lo[:, 0] == 24).any() and not (lo[:, 0] >= 32).any()
        g = g.replace(tile_origins=[[32, 0, 0], [-32, 0, 0]], tile_sizes=[32, 8], tile_values=tv)
    table, pvals, pmask, extra = _build_index(g).field
    tb, last = int(table[1]), len(extra) - 1
    values = np.asarray(g.leaf_values, np.float32).reshape(-1, 3)
    active = g.leaf_masks.reshape(-1)
    seen = set()
    for n, (ox, oy, oz) in enumerate(g.leaf_origins.astype(np.int64)):
        for a in range(9):
            for b in range(9):
                for c in range(9):
                    if a < 8 and b < 8 and c < 8:
                        continue
                    d = n * PAD + a * 81 + b * 9 + c
                    r = int(_lookup(table, ox + a, oy + b, oz + c))
                    if r < tb:
                        ra = (r // PAD) * 512 + ((ox + a) & 7) * 64 + ((oy + b) & 7) * 8 + ((oz + c) & 7)
                        want, on, kind = values[ra], active[ra], "leaf"
                    else:
                        want, on, kind = extra[r - tb], r - tb < last, ("tile" if r - tb < last else "background")
                    np.testing.assert_array_equal(pvals[d], want)
                    assert pmask[d] == on
                    seen.add(kind)
    assert seen == ({"leaf", "tile", "background"} if tiles else {"leaf", "background"})

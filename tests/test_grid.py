from __future__ import annotations

import numpy as np
import pytest

from vdbflow import SparseGrid, Transform, VdbflowError
from vdbflow.core.limits import set_memory_cap


def _random_grid(rng, n=300, comps=3):
    ijk = np.unique(rng.integers(-40, 40, (n, 3)), axis=0).astype(np.int32)
    shape = (len(ijk), 3) if comps == 3 else (len(ijk),)
    vals = rng.normal(size=shape).astype(np.float32)
    return ijk, vals, SparseGrid.from_coords(ijk, vals, transform=Transform.uniform(0.5), name="vel")


def _as_dict(ijk, vals):
    return {tuple(c): tuple(np.atleast_1d(v)) for c, v in zip(ijk.tolist(), vals)}


@pytest.mark.parametrize("comps", [1, 3])
def test_from_coords_round_trip(rng, comps):
    ijk, vals, g = _random_grid(rng, comps=comps)
    assert g.value_type == ("vec3s" if comps == 3 else "float")
    assert g.active_voxel_count == len(ijk)
    assert _as_dict(g.coords(), g.values()) == _as_dict(ijk, vals)
    assert np.all(g.leaf_origins % 8 == 0)
    np.testing.assert_array_equal(g.index_bbox, [ijk.min(0), ijk.max(0)])


@pytest.mark.parametrize(
    "dtype,comps",
    [
        (np.float32, 3),
        (np.float64, 3),
        (np.int32, 3),
        (np.float32, 1),
        (np.float64, 1),
        (np.int32, 1),
        (np.int64, 1),
        (np.bool_, 1),
    ],
)
def test_coords_and_values_in_leaf_order(rng, dtype, comps):
    # the compiled walk gives what numpy's mask gather gives, in the same order, for every type
    ijk = rng.integers(-70, 70, (3000, 3))
    ijk = np.concatenate([ijk, np.stack(np.meshgrid(*[np.arange(16, 24)] * 3, indexing="ij"), -1).reshape(-1, 3)])
    shape = (len(ijk), comps) if comps == 3 else (len(ijk),)
    vals = (rng.normal(size=shape) * 5).astype(dtype)
    g = SparseGrid.from_coords(ijk, vals, transform=Transform.uniform(1.0))
    assert g.leaf_masks.reshape(-1, 512).all(axis=1).any()  # a full leaf as well as sparse ones
    flat = np.flatnonzero(g.leaf_masks.reshape(-1))
    offsets = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(512, 3)
    c, v = g.coords(), g.values()
    assert c.dtype == np.int32 and v.dtype == g.dtype and v.shape == (len(flat), *shape[1:])
    np.testing.assert_array_equal(c, g.leaf_origins[flat >> 9] + offsets[flat & 511])
    np.testing.assert_array_equal(v, g.leaf_values[g.leaf_masks])
    assert g.active_voxel_count == len(flat) == len(np.unique(ijk, axis=0))


def test_negative_coordinates_land_in_the_right_leaf():
    g = SparseGrid.from_coords(np.array([[-1, -8, -9]]), np.array([1.0], np.float32), transform=Transform.uniform(1.0))
    np.testing.assert_array_equal(g.leaf_origins, [[-8, -8, -16]])
    np.testing.assert_array_equal(g.coords(), [[-1, -8, -9]])


def test_tiles_expand_consistently():
    g = SparseGrid.from_coords(np.array([[0, 0, 0]]), np.array([2.0], np.float32), transform=Transform.uniform(1.0))
    g = g.replace(tile_origins=[[128, 0, 0]], tile_sizes=[8], tile_values=[5.0])
    assert g.active_voxel_count == 1 + 512
    c, v = g.coords(), g.values()
    assert len(c) == len(v) == 513
    assert set(v.tolist()) == {2.0, 5.0}
    e = g.expand_tiles()
    assert e.tile_count == 0 and e.leaf_count == 2
    assert _as_dict(e.coords(), e.values()) == _as_dict(c, v)
    np.testing.assert_array_equal(g.index_bbox, [[0, 0, 0], [135, 7, 7]])


def test_no_tiles_are_empty_arrays_of_the_value_shape(rng):
    _, _, g = _random_grid(rng)
    for kind in ("tile", "inactive_tile"):
        o, sz, v = (getattr(g, f"{kind}_{k}") for k in ("origins", "sizes", "values"))
        assert (o.shape, o.dtype, sz.shape, sz.dtype, v.shape, v.dtype) == (
            (0, 3),
            np.int32,
            (0,),
            np.int32,
            (0, 3),
            np.float32,
        )
    t = g.replace(inactive_tile_origins=[[128, 0, 0]], inactive_tile_sizes=[128], inactive_tile_values=[[-1, 0, 0]])
    assert t.inactive_tile_origins.dtype == np.int32 and t.inactive_tile_values.tolist() == [[-1.0, 0.0, 0.0]]


def test_grids_are_frozen(rng):
    _, _, g = _random_grid(rng)
    with pytest.raises(ValueError):
        g.leaf_values[0, 0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        g.name = "x"


def test_memory_cap_applies_to_tile_expansion():
    g = SparseGrid.from_coords(
        np.zeros((0, 3), np.int32), np.zeros((0, 3), np.float32), transform=Transform.uniform(1.0)
    )
    g = g.replace(tile_origins=[[0, 0, 0]], tile_sizes=[4096], tile_values=[[1, 2, 3]])
    set_memory_cap(1 << 30)
    try:
        with pytest.raises(VdbflowError, match="memory cap"):
            g.coords()
    finally:
        set_memory_cap(None)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(grid_class="blob"), "grid class"),
        (dict(vector_type="sideways"), "vector type"),
        (
            dict(tile_origins=[[0, 0, 0]], tile_sizes=[8, 8], tile_values=[[1, 2, 3]]),
            r"tile arrays do not match \(1 origins\)",
        ),
        (dict(tile_origins=[[0, 0, 0]], tile_sizes=[8]), r"'vel': tile arrays do not match \(1 origins\)"),
        (dict(tile_origins=[[4, 0, 0]], tile_sizes=[8], tile_values=[[1, 2, 3]]), "tile origins must be multiples"),
        (
            dict(inactive_tile_origins=[[0, 0, 0]], inactive_tile_values=[[1, 2, 3]]),
            r"'vel': inactive tile arrays do not match \(1 origins\)",
        ),
        (
            dict(inactive_tile_origins=[[0, 0, 0]], inactive_tile_sizes=[16], inactive_tile_values=[[1, 2, 3]]),
            "inactive tiles must be 8, 128 or 4096",
        ),
    ],
)
def test_bad_fields_rejected(rng, kw, match):
    _, _, g = _random_grid(rng)
    with pytest.raises(VdbflowError, match=match):
        g.replace(**kw)

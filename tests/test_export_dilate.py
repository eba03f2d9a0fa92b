"""Averaging dilation: against a dense brute-force reference, halo rules, iteration count."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.export.dilate import dilate, dilation_iterations
from vdbflow.export.voxels import VoxelTable, pack, unpack

_NEIGHBOURS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def _table(ijk, values):
    t = VoxelTable(8)
    keys = pack(ijk)
    # insert through the public kernels: one "band" pass would need triangles, so fill directly
    from vdbflow.export.voxels import find_or_insert

    t.reserve(len(keys))
    for m, k in enumerate(keys):
        idx, new = find_or_insert(t.slot_keys, t.slot_idx, t.bits, int(k), t.n)
        assert new
        t.keys[t.n] = k
        t.values[t.n] = values[m]
        t.n += 1
    return t


def _brute(ijk, values, iterations, pad):
    """Dense reference of the thesis rule: new voxel = mean of the previously active 6-neighbours."""
    lo = ijk.min(axis=0) - pad
    shape = tuple(ijk.max(axis=0) - lo + 1 + pad)
    act = np.zeros(shape, bool)
    val = np.zeros(shape + (3,))
    loc = ijk - lo
    act[tuple(loc.T)] = True
    val[tuple(loc.T)] = values
    for _ in range(iterations):
        s = np.zeros(shape + (3,))
        c = np.zeros(shape)
        for d in _NEIGHBOURS:
            a = np.roll(act, d, axis=(0, 1, 2))
            v = np.roll(val * act[..., None], d, axis=(0, 1, 2))
            s += v
            c += a
        new = (c > 0) & ~act
        val[new] = s[new] / c[new][:, None]
        act |= new
    out = np.argwhere(act)
    return out + lo, val[tuple(out.T)]


@pytest.mark.parametrize("iterations", [0, 1, 2, 4])
def test_matches_brute_force_reference(rng, iterations):
    ijk = rng.integers(-6, 6, size=(40, 3))
    ijk = np.unique(ijk, axis=0)
    values = rng.normal(size=(len(ijk), 3))
    t = _table(ijk, values)
    dilate(t, iterations)
    ref_ijk, ref_val = _brute(ijk, values, iterations, pad=iterations + 2)
    got = dict(zip(map(tuple, t.coords()), t.vectors()))
    assert set(got) == set(map(tuple, ref_ijk))
    for c, v in zip(map(tuple, ref_ijk), ref_val):
        np.testing.assert_allclose(got[c], v, rtol=1e-12, atol=1e-12)


def test_single_voxel_shells_are_diamonds_with_copied_value():
    t = _table(np.array([[3, -2, 5]]), np.array([[1.0, 2.0, 3.0]]))
    dilate(t, 3)
    c = t.coords() - np.array([3, -2, 5])
    # the 3-shell face dilation of a point is the L1 ball of radius 3: 63 voxels
    assert t.n == 63
    assert np.abs(c).sum(axis=1).max() == 3
    np.testing.assert_allclose(t.vectors(), np.tile([1.0, 2.0, 3.0], (63, 1)))


def test_zero_valued_halo_stays_active():
    ijk = np.array([[0, 0, 0], [1, 0, 0]])
    t = _table(ijk, np.zeros((2, 3)))
    dilate(t, 2)
    assert t.n > 2
    assert np.all(t.vectors() == 0.0)
    assert len(np.unique(pack(t.coords()))) == t.n


def test_mean_of_two_opposite_neighbours():
    # voxel (0,0,0) sits between +x and -x velocities: its mean is zero, (0,1,0) sees only one
    ijk = np.array([[-1, 0, 0], [1, 0, 0]])
    vals = np.array([[2.0, 0, 0], [-2.0, 0, 0]])
    t = _table(ijk, vals)
    dilate(t, 1)
    got = dict(zip(map(tuple, t.coords()), t.vectors()))
    np.testing.assert_array_equal(got[(0, 0, 0)], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(got[(-1, 1, 0)], [2.0, 0.0, 0.0])
    assert (0, 0, 0) in got and (-2, 0, 0) in got and (2, 0, 0) in got


def test_growing_past_the_initial_capacity(rng):
    ijk = np.unique(rng.integers(-20, 20, size=(300, 3)), axis=0)
    t = _table(ijk, rng.normal(size=(len(ijk), 3)))
    cap0 = t.capacity
    dilate(t, 3)
    assert t.capacity > cap0
    assert len(np.unique(t.keys[: t.n])) == t.n


def test_pack_round_trip(rng):
    ijk = rng.integers(-(1 << 20) + 64, (1 << 20) - 64, size=(1000, 3))
    np.testing.assert_array_equal(unpack(pack(ijk)), ijk)


@pytest.mark.parametrize(
    "speed, dt, h, expected",
    [
        (0.0, 0.1, 1.0, 1),
        (10.0, 0.1, 1.0, 2),  # exactly one voxel per substep
        (10.0, 0.1, 0.5, 3),
        (10.0, 0.1, 0.3, 5),  # 3.33 voxels -> ceil 4
        (1e-6, 1 / 240, 0.5, 2),
    ],
)
def test_iteration_count(speed, dt, h, expected):
    assert dilation_iterations(speed, dt, h) == expected


def test_dilating_twice_equals_dilating_once_by_the_sum(rng):
    ijk = np.unique(rng.integers(-5, 5, size=(30, 3)), axis=0)
    values = rng.normal(size=(len(ijk), 3))
    a = _table(ijk, values)
    a.gen[: a.n] = 0
    dilate(a, 2)
    dilate(a, 1)
    b = _table(ijk, values)
    dilate(b, 2)
    # the second call starts a new averaging from the dilated set: same as the reference of 2 then 1
    ref_ijk, ref_val = _brute(ijk, values, 2, pad=5)
    ref2_ijk, ref2_val = _brute(ref_ijk, ref_val, 1, pad=3)
    got = dict(zip(map(tuple, a.coords()), a.vectors()))
    assert set(got) == set(map(tuple, ref2_ijk))
    for c, v in zip(map(tuple, ref2_ijk), ref2_val):
        np.testing.assert_allclose(got[c], v, rtol=1e-12, atol=1e-12)


def test_leaf_atlas_equals_from_coords(rng):
    from vdbflow import SparseGrid, Transform

    ijk = np.unique(rng.integers(-40, 40, size=(500, 3)), axis=0)
    vals = rng.normal(size=(len(ijk), 3))
    t = _table(ijk, vals)
    o, lv, lm = t.leaf_atlas()
    g = SparseGrid.from_coords(ijk, vals.astype(np.float32), transform=Transform.uniform(1.0))
    np.testing.assert_array_equal(o, g.leaf_origins)
    np.testing.assert_array_equal(lm, g.leaf_masks)
    np.testing.assert_array_equal(lv, g.leaf_values)

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import HistoryWindow, SparseGrid, Transform, TransformMismatchError, VdbflowError

TR = Transform.uniform(0.5)


def _g(ijk, vals, t=None, tr=TR):
    meta = {} if t is None else {"vdbflow_time": t}
    return SparseGrid.from_coords(
        np.asarray(ijk), np.asarray(vals, np.float32), transform=tr, name="vel", metadata=meta
    )


def _d(grid):
    return {tuple(c): tuple(v) for c, v in zip(grid.coords().tolist(), grid.values().tolist())}


def test_newer_active_voxels_replace_and_others_keep_their_last_value():
    a = _g([[0, 0, 0], [1, 0, 0], [20, 0, 0]], [[1, 0, 0], [2, 0, 0], [3, 0, 0]])
    b = _g([[1, 0, 0], [-9, 0, 0]], [[5, 0, 0], [6, 0, 0]])
    w = HistoryWindow()
    s = w.merge(w.start(a), b)
    assert _d(s.grid) == {(0, 0, 0): (1, 0, 0), (1, 0, 0): (5, 0, 0), (20, 0, 0): (3, 0, 0), (-9, 0, 0): (6, 0, 0)}
    assert s.merges == 2
    # ages: refreshed voxels 0, remembered ones 1
    ages = {
        tuple(c): int(s.ages[l, x, y, z])
        for (l, x, y, z), c in zip(np.argwhere(s.grid.leaf_masks), s.grid.coords().tolist())
    }
    assert ages == {(0, 0, 0): 1, (1, 0, 0): 0, (20, 0, 0): 1, (-9, 0, 0): 0}


def test_max_age_forgets_stale_voxels():
    w = HistoryWindow(max_age=2)
    s = w.start(_g([[0, 0, 0], [40, 0, 0]], [[1, 0, 0], [2, 0, 0]]))
    for _ in range(2):
        s = w.merge(s, _g([[40, 0, 0]], [[2, 0, 0]]))
    assert (0, 0, 0) in _d(s.grid)
    s = w.merge(s, _g([[40, 0, 0]], [[2, 0, 0]]))
    assert _d(s.grid) == {(40, 0, 0): (2, 0, 0)}
    assert s.grid.leaf_count == 1  # the emptied leaf is dropped


def test_constant_shift_moves_whole_voxels_and_carries_the_fraction():
    w = HistoryWindow(shift=(0.4, 8, -3))
    s = w.start(_g([[0, 0, 0]], [[1, 0, 0]]))
    empty = _g(np.zeros((0, 3), int), np.zeros((0, 3)))
    s = w.merge(s, empty)
    assert _d(s.grid) == {(0, 8, -3): (1, 0, 0)}
    np.testing.assert_allclose(s.carry, [0.4, 0, 0])
    s = w.merge(s, empty)  # 0.8 -> one voxel, carry -0.2
    assert _d(s.grid) == {(1, 16, -6): (1, 0, 0)}
    np.testing.assert_allclose(s.carry, [-0.2, 0, 0])


def test_whole_leaf_shift_keeps_blocks_and_callable_shift_follows_a_reference():
    cam = lambda t: np.array([t * 4.0, 0.0, 0.0])  # noqa: E731 - 4 world units/s = 8 voxels/s
    w = HistoryWindow(shift=cam)
    s = w.start(_g([[3, 2, 1]], [[1, 2, 3]], t=0.0))
    s = w.merge(s, _g([[100, 0, 0]], [[0, 0, 1]], t=1.0))
    assert _d(s.grid) == {(11, 2, 1): (1, 2, 3), (100, 0, 0): (0, 0, 1)}
    with pytest.raises(VdbflowError, match="needs the grids' times"):
        w.merge(w.start(_g([[0, 0, 0]], [[1, 0, 0]])), _g([[0, 0, 0]], [[1, 0, 0]]))


@pytest.mark.parametrize("shift", [None, (3, -5, 8), (-11, 2, 16)])
def test_merge_matches_a_voxel_dictionary(rng, shift):
    w = HistoryWindow(max_age=3, shift=shift)
    d = np.zeros(3, int) if shift is None else np.array(shift)
    state, ref, age = None, {}, {}
    for step in range(6):
        ijk = np.unique(rng.integers(-30, 30, (200, 3)), axis=0)
        vals = rng.normal(size=(len(ijk), 3)).astype(np.float32)
        state = w.merge(state, _g(ijk, vals))
        if step:
            ref = {tuple(np.add(c, d).tolist()): v for c, v in ref.items()}
            age = {tuple(np.add(c, d).tolist()): a for c, a in age.items()}
        for c in list(age):
            age[c] += 1
        for c, v in zip(map(tuple, ijk.tolist()), vals.tolist()):
            ref[c], age[c] = tuple(v), 0
        for c in [c for c, a in age.items() if a > 3]:
            del ref[c], age[c]
        got = _d(state.grid)
        assert got.keys() == ref.keys()
        np.testing.assert_allclose([got[c] for c in ref], [ref[c] for c in ref], rtol=0, atol=1e-6)


def test_errors():
    with pytest.raises(VdbflowError, match="max_age"):
        HistoryWindow(max_age=-1)
    with pytest.raises(VdbflowError, match="max_age"):
        HistoryWindow(max_age=1.5)
    with pytest.raises(VdbflowError, match="shift must be three finite numbers"):
        HistoryWindow(shift=(1, 2))
    w = HistoryWindow()
    s = w.start(_g([[0, 0, 0]], [[1, 0, 0]]))
    with pytest.raises(TransformMismatchError, match="history window"):
        w.merge(s, _g([[0, 0, 0]], [[1, 0, 0]], tr=Transform.uniform(0.25)))
    with pytest.raises(VdbflowError, match="SparseGrid"):
        w.merge(s, "vel.vdb")


def test_the_re_basing_maps_of_many_merges_at_once_are_each_pair_s_bit_for_bit(rng):
    from vdbflow.field.window import rebase_map, rebase_maps

    tr = Transform(np.array([[0.5, 0.1, 0, 1.5], [0, 0.45, 0.05, -2], [0.02, 0, 0.55, 0.25], [0, 0, 0, 1]]))
    D = np.zeros((12, 4, 4))
    D[:, :3, :] = rng.normal(size=(12, 3, 4)) * rng.uniform(0.01, 30.0, (12, 1, 1))
    D[5] = D[4]  # a frame of constant velocity between two merges: nothing to re-base
    D[8] = D[7] * (1 + 1e-12)
    got = rebase_maps(D[:-1], D[1:], tr)
    want = np.stack([rebase_map(D[q], D[q + 1], tr) for q in range(11)])
    assert got.tobytes() == want.tobytes()
    assert not got[4].any() and not got[7].any() and np.all(np.abs(got[[0, 1, 2, 9]]).max(axis=(1, 2)) > 0)

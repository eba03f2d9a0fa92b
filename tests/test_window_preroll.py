"""The history window's pre-roll (``window_from``): points start in the wake of earlier motion."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import HistoryWindow, MotionSequence, SparseGrid, Transform, VdbflowError, advect_sequence
from vdbflow.field.sequence import start_window

TR = Transform.uniform(1.0)


def _blob(centre, v):
    r = np.arange(-3, 4)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3) + np.asarray(centre)
    return SparseGrid.from_coords(ijk, np.tile(np.float32(v), (len(ijk), 1)), transform=TR, name="vel")


@pytest.fixture
def seq():
    # substeps 0-4: motion at the origin (+x, 1 unit/s); 5-10: motion only far away
    grids = [_blob((0, 0, 0), (1, 0, 0))] * 5 + [_blob((100, 0, 0), (0, 1, 0))] * 6
    return MotionSequence.from_grids(grids, np.arange(11, dtype=float))


def test_without_preroll_the_wake_is_empty(seq):
    tj = advect_sequence(seq, [[0.0, 0, 0]], 5.0, 7.0, window=HistoryWindow(), progress=False)
    np.testing.assert_allclose(tj.xyz_ws[-1], [[0.0, 0, 0]])
    assert not tj.inside[-1, 0]


def test_preroll_remembers_the_earlier_motion(seq):
    tj = advect_sequence(seq, [[0.0, 0, 0]], 5.0, 7.0, window=HistoryWindow(), window_from=0.0, progress=False)
    np.testing.assert_allclose(tj.xyz_ws[-1], [[2.0, 0, 0]], atol=1e-6)
    assert tj.inside[-1, 0]


def test_preroll_respects_max_age(seq):
    # merged at t = 0..4, then 5 and 6 arrive: with max_age 1 the origin's voxels are forgotten by t=6
    tj = advect_sequence(seq, [[0.0, 0, 0]], 5.0, 7.0, window=HistoryWindow(max_age=1), window_from=0.0, progress=False)
    assert tj.xyz_ws[-1, 0, 0] < 1.5


def test_preroll_backward_uses_later_grids(seq):
    grids = [_blob((100, 0, 0), (0, 1, 0))] * 6 + [_blob((0, 0, 0), (1, 0, 0))] * 5
    s = MotionSequence.from_grids(grids, np.arange(11, dtype=float))
    tj = advect_sequence(s, [[0.0, 0, 0]], 5.0, 3.0, window=HistoryWindow(), window_from=10.0, progress=False)
    np.testing.assert_allclose(tj.xyz_ws[-1], [[-2.0, 0, 0]], atol=1e-6)


def _turning(t):
    # a frame that turns about z and drifts in x: the window re-expresses what it remembers
    c, s = np.cos(0.05 * t), np.sin(0.05 * t)
    return np.array([[c, -s, 0, 0.1 * t], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


@pytest.mark.parametrize("frame", [None, _turning], ids=["world", "turning"])
@pytest.mark.parametrize("t0, t1, wf", [(5.0, 7.0, 0.0), (5.5, 8.0, 0.0), (5.5, 3.0, 10.0), (4.0, 1.5, 9.5)])
def test_a_window_started_once_gives_the_same_trajectory(seq, t0, t1, wf, frame):
    """start_window + window_state is the pre-roll advect_sequence merges itself, to the last bit."""
    w = HistoryWindow(max_age=3)
    kw = dict(window=w, window_from=wf, progress=False, frame=frame)
    pts = [[0.0, 0, 0], [0.4, -0.3, 0.2], [99.0, 1, 0]]
    own = advect_sequence(seq, pts, t0, t1, **kw)
    start = start_window(seq, t0, window=w, window_from=wf, backward=t1 < t0, frame=frame)
    given = advect_sequence(seq, pts, t0, t1, **kw, window_state=start)
    for a, b in ((own.times, given.times), (own.xyz_ws, given.xyz_ws), (own.inside, given.inside)):
        assert np.array_equal(a, b)


def test_start_window_is_the_preroll_up_to_the_start_grid(seq):
    # t0 = 5.5: the pre-roll 0..4, then the grid at 5 the integration starts in
    start = start_window(seq, 5.5, window=HistoryWindow(max_age=1), window_from=0.0)
    assert start.time == 5.0 and start.merges == 6
    ref = None
    for k in range(6):
        ref = HistoryWindow(max_age=1).merge(ref, seq.grid(k), time=float(k))
    assert np.array_equal(start.grid.leaf_origins, ref.grid.leaf_origins)
    assert np.array_equal(start.grid.leaf_masks, ref.grid.leaf_masks)
    assert np.array_equal(start.grid.leaf_values, ref.grid.leaf_values)


def test_a_window_state_of_another_start_grid_is_refused(seq):
    start = start_window(seq, 4.0, window=HistoryWindow(), window_from=0.0)
    with pytest.raises(VdbflowError, match="window_state is the window at t=4.0 s, not at the grid"):
        advect_sequence(seq, [[0.0, 0, 0]], 5.0, 7.0, window=HistoryWindow(), window_state=start, progress=False)
    with pytest.raises(VdbflowError, match="window_state needs a window"):
        advect_sequence(seq, [[0.0, 0, 0]], 4.0, 7.0, window_state=start, progress=False)

"""The history window's pre-roll (``window_from``): points start in the wake of earlier motion."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import HistoryWindow, MotionSequence, SparseGrid, Transform, advect_sequence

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

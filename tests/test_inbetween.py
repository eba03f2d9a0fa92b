from __future__ import annotations

import numpy as np
import pytest

from vdbflow import MotionSequence, SparseGrid, Transform, VdbflowError, advect_sequence, inbetween

TR = Transform.uniform(0.5)


def _rotation(omega=1.0, span=24):
    r = np.arange(-span, span + 1)
    ijk = np.stack(np.meshgrid(r, r, np.arange(-3, 4), indexing="ij"), -1).reshape(-1, 3)
    p = TR.index_to_world(ijk)
    vel = omega * np.stack([-p[:, 1], p[:, 0], np.zeros(len(p))], 1)
    return SparseGrid.from_coords(ijk, vel.astype(np.float32), transform=TR, name="vel")


@pytest.fixture(scope="module")
def seq():
    g = _rotation()
    return MotionSequence.from_grids([g] * 5, np.linspace(0.0, 1.0, 5))


def test_hits_both_keys_exactly_and_follows_the_motion(seq, rng):
    key_a = np.c_[rng.uniform(2, 6, (6, 2)), np.zeros(6)]
    true_b = advect_sequence(seq, key_a, 0.0, 1.0, steps_per_substep=4).final
    key_b = true_b + rng.normal(scale=0.3, size=true_b.shape) * [1, 1, 0]  # the artist's key departs
    ib = inbetween(seq, key_a, key_b, t_a=0.0, t_b=1.0, steps_per_substep=4)
    np.testing.assert_array_equal(ib.xyz_ws[0], key_a)
    np.testing.assert_array_equal(ib.xyz_ws[-1], key_b)
    assert ib.times[0] == 0.0 and ib.times[-1] == 1.0 and len(ib.times) == 17
    assert ib.weights[0] == 0.0 and ib.weights[-1] == 1.0 and np.all(np.diff(ib.weights) > 0)
    # the gap is the departure of key B from the motion, carried back to key A
    gap_b = np.linalg.norm(ib.forward.final - key_b, axis=1)
    np.testing.assert_allclose(ib.gap[-1], gap_b, atol=1e-9)
    assert ib.max_gap == pytest.approx(ib.gap.max()) and ib.max_gap > 0.05
    # in between, blended points stay within the two solutions' span
    mid = len(ib.times) // 2
    lo = np.minimum(ib.forward.xyz_ws[mid], ib.backward.xyz_ws[mid]) - 1e-9
    hi = np.maximum(ib.forward.xyz_ws[mid], ib.backward.xyz_ws[mid]) + 1e-9
    assert np.all((ib.xyz_ws[mid] >= lo) & (ib.xyz_ws[mid] <= hi))


def test_consistent_keys_give_a_tiny_gap_and_the_motion_itself(seq, rng):
    key_a = np.c_[rng.uniform(2, 6, (4, 2)), np.zeros(4)]
    fwd = advect_sequence(seq, key_a, 0.25, 0.75, steps_per_substep=8)
    ib = inbetween(seq, key_a, fwd.final, t_a=0.25, t_b=0.75, steps_per_substep=8)
    assert ib.max_gap < 1e-5
    np.testing.assert_allclose(ib.xyz_ws, fwd.xyz_ws, atol=1e-5)


def test_weights_and_errors(seq):
    k = np.ones((2, 3))
    lin = inbetween(seq, k, k, t_a=0.0, t_b=1.0, weight="linear")
    np.testing.assert_allclose(lin.weights, np.linspace(0, 1, 5))
    ss = inbetween(seq, k, k, t_a=0.0, t_b=1.0)
    np.testing.assert_allclose(ss.weights[2], 0.5)
    with pytest.raises(VdbflowError, match="same points"):
        inbetween(seq, k, np.ones((3, 3)), t_a=0.0, t_b=1.0)
    with pytest.raises(VdbflowError, match="before key B"):
        inbetween(seq, k, k, t_a=1.0, t_b=0.0)
    with pytest.raises(VdbflowError, match="unknown blend weight"):
        inbetween(seq, k, k, t_a=0.0, t_b=1.0, weight="cubic")

from __future__ import annotations

import numpy as np
import pytest

from _advect_reference import DictGrid, advect_ref
from vdbflow import SparseGrid, Transform, VdbflowError, advect_points


def _swirl(rng, transform=None, span=12):
    r = np.arange(-span, span + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    ijk = ijk[rng.uniform(size=len(ijk)) < 0.9]  # holes: inactive corners inside
    tr = transform or Transform.uniform(0.5, (0.2, 0.1, -0.3))
    p = tr.index_to_world(ijk)
    vel = np.stack([-p[:, 1] + 0.3 * np.sin(p[:, 2]), p[:, 0], 0.5 * np.cos(p[:, 0])], 1)
    return SparseGrid.from_coords(ijk, vel.astype(np.float32), transform=tr, name="vel")


@pytest.mark.parametrize("order", [1, 2, 3, 4])
@pytest.mark.parametrize("method", ["trilinear", "active"])
def test_matches_the_reference_schemes(rng, order, method):
    g = _swirl(rng)
    p0 = rng.uniform(-4, 4, (12, 3))
    got = advect_points(g, p0, 0.05, 6, order=order, method=method)
    want = advect_ref(DictGrid(g), p0, 0.05, 6, order, method)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert np.abs(got - p0).max() > 0.1


def test_affine_transform_converts_velocity_to_index_space(rng):
    m = np.eye(4)
    m[:3, :3] = [[0.4, 0.1, 0.0], [-0.1, 0.5, 0.05], [0.0, 0.02, 0.3]]
    m[:3, 3] = [0.3, -0.2, 0.1]
    g = _swirl(rng, Transform.affine(m))
    p0 = g.transform.index_to_world(rng.uniform(-5, 5, (8, 3)))
    got = advect_points(g, p0, 0.04, 5, order=4)
    want = advect_ref(DictGrid(g), p0, 0.04, 5, 4)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_identities(rng):
    g = _swirl(rng)
    p0 = rng.uniform(-4, 4, (20, 3))
    np.testing.assert_array_equal(advect_points(g, p0, 0.0, 10), p0)
    np.testing.assert_array_equal(advect_points(g, p0, 0.1, 0), p0)
    z = g.replace(leaf_values=np.zeros_like(g.leaf_values))
    for order in (1, 2, 3, 4):
        np.testing.assert_array_equal(advect_points(z, p0, 0.1, 7, order=order), p0)
    # points outside every leaf do not move (background velocity zero)
    far = np.array([[100.0, 100.0, 100.0]])
    np.testing.assert_array_equal(advect_points(g, far, 0.1, 5), far)


def test_backward_retraces_forward(rng):
    g = _swirl(rng)
    p0 = rng.uniform(-3, 3, (50, 3))
    fwd = advect_points(g, p0, 0.02, 40, order=4, method="active")
    back = advect_points(g, fwd, -0.02, 40, order=4, method="active")
    err = np.abs(back - p0).max()
    assert err < 1e-3
    assert np.abs(fwd - p0).max() > 0.5


def test_result_is_a_new_array(rng):
    g = _swirl(rng)
    p0 = rng.uniform(-3, 3, (5, 3))
    keep = p0.copy()
    out = advect_points(g, p0, 0.1, 3)
    np.testing.assert_array_equal(p0, keep)
    assert out is not p0 and out.dtype == np.float64 and out.shape == (5, 3)


def test_bad_arguments(rng):
    g = _swirl(rng, span=3)
    p = np.zeros((2, 3))
    with pytest.raises(VdbflowError, match="order must be one of"):
        advect_points(g, p, 0.1, 1, order=5)
    with pytest.raises(VdbflowError, match="steps must be a non-negative integer"):
        advect_points(g, p, 0.1, -1)
    with pytest.raises(VdbflowError, match="steps must be a non-negative integer"):
        advect_points(g, p, 0.1, 2.5)
    with pytest.raises(VdbflowError, match="dt must be finite"):
        advect_points(g, p, float("nan"), 1)
    with pytest.raises(VdbflowError, match="dt must be a number"):
        advect_points(g, p, "fast", 1)
    with pytest.raises(VdbflowError, match=r"shape \(N, 3\)"):
        advect_points(g, np.zeros(3), 0.1, 1)
    scalar = SparseGrid.from_coords(np.zeros((1, 3), int), np.ones(1, np.float32), transform=Transform.uniform(1.0))
    with pytest.raises(VdbflowError, match="not 3-vectors"):
        advect_points(scalar, p, 0.1, 1)


def test_tableaux_are_consistent_explicit_schemes_of_their_order():
    from vdbflow.field.integrate import TABLEAUX

    for order, t in TABLEAUX.items():
        assert t.stages == order == len(t.a) == len(t.c)
        assert sum(t.b) == pytest.approx(1.0)
        for i, row in enumerate(t.a):
            assert len(row) <= i  # explicit: a stage uses only the stages before it
            assert sum(row) == pytest.approx(t.c[i])  # row sums are the stage times
        if order >= 2:
            assert sum(b * c for b, c in zip(t.b, t.c)) == pytest.approx(0.5)
        if order >= 3:
            assert sum(b * c * c for b, c in zip(t.b, t.c)) == pytest.approx(1 / 3)

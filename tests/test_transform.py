from __future__ import annotations

import numpy as np
import pytest

from vdbflow import Transform, TransformMismatchError, VdbflowError


def test_uniform_maps_voxel_centres(rng):
    t = Transform.uniform(0.5, translation=(1.0, -2.0, 3.0))
    ijk = rng.integers(-100, 100, (50, 3))
    np.testing.assert_allclose(t.index_to_world(ijk), ijk * 0.5 + [1.0, -2.0, 3.0])
    np.testing.assert_allclose(t.world_to_index(t.index_to_world(ijk)), ijk, atol=1e-12)
    np.testing.assert_allclose(t.voxel_size, [0.5] * 3)
    assert t.map_type == "UniformScaleTranslateMap"
    assert Transform.uniform(2.0).map_type == "UniformScaleMap"


def test_affine_inverse_round_trip(rng):
    a = rng.normal(size=(3, 3)) + np.eye(3) * 3
    m = np.eye(4)
    m[:3, :3] = a
    m[:3, 3] = [4, 5, 6]
    t = Transform.affine(m)
    p = rng.normal(size=(20, 3))
    np.testing.assert_allclose(t.index_to_world(t.world_to_index(p)), p, atol=1e-10)
    np.testing.assert_allclose(t.voxel_size, np.linalg.norm(a, axis=0))


def test_equality_and_hash():
    assert Transform.uniform(0.1) == Transform.uniform(0.1)
    assert Transform.uniform(0.1) != Transform.uniform(0.2)
    assert len({Transform.uniform(0.1), Transform.uniform(0.1)}) == 1


def test_index_offset_whole_voxels():
    canon = Transform.uniform(0.25, translation=(0.0, 0.0, 0.0))
    other = Transform.uniform(0.25, translation=(0.5, -0.75, 1.0))
    d = canon.index_offset_to(other)
    np.testing.assert_array_equal(d, [2, -3, 4])
    ijk = np.array([[1, 2, 3]])
    np.testing.assert_allclose(other.index_to_world(ijk), canon.index_to_world(ijk + d))


@pytest.mark.parametrize(
    "other, match",
    [
        (Transform.uniform(0.3), "voxel size"),
        (Transform.uniform(0.25, translation=(0.1, 0, 0)), "fractional"),
    ],
)
def test_index_offset_mismatch_names_both(other, match):
    canon = Transform.uniform(0.25)
    with pytest.raises(TransformMismatchError, match=match) as info:
        canon.index_offset_to(other)
    assert "0.25" in str(info.value) and other.describe() in str(info.value)


@pytest.mark.parametrize("h", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_voxel_size(h):
    with pytest.raises(VdbflowError, match="voxel size"):
        Transform.uniform(h)


def test_singular_matrix_rejected():
    m = np.eye(4)
    m[2, 2] = 0
    with pytest.raises(VdbflowError, match="singular"):
        Transform.affine(m)

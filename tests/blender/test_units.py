"""vdbflow.blender.units (no bpy: runs in the default suite; Blender's own importer is checked against it
in tests/blender/test_gpencil.py)."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import BlenderError
from vdbflow.blender.units import apply, from_blender, to_blender


def test_y_up_becomes_z_up_and_units_become_metres():
    m = to_blender(0.1, "Y")
    np.testing.assert_allclose(apply(m, [[0, 1, 0], [0, 0, 1], [1, 0, 0]]), [[0, 0, 0.1], [0, -0.1, 0], [0.1, 0, 0]])
    assert np.linalg.det(m[:3, :3]) > 0  # a rotation, not a mirror
    np.testing.assert_allclose(to_blender(2.0, "Z"), np.diag([2.0, 2.0, 2.0, 1.0]))


def test_from_blender_inverts():
    rng = np.random.default_rng(5)
    p = rng.normal(size=(6, 3))
    for up in ("Y", "Z"):
        np.testing.assert_allclose(apply(from_blender(0.01, up), apply(to_blender(0.01, up), p)), p, atol=1e-12)


@pytest.mark.parametrize(
    "mpu, up, match", [(0.0, "Y", "positive"), (float("nan"), "Y", "positive"), (1, "X", "up axis")]
)
def test_bad_metrics(mpu, up, match):
    with pytest.raises(BlenderError, match=match):
        to_blender(mpu, up)

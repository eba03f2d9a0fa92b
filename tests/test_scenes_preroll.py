"""The bird scene's pre-roll: time samples before frame 1 continue the same flight."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.app import scenes


def test_preroll_samples_the_same_analytic_motion(tmp_path):
    from pxr import Usd, UsdGeom

    path = scenes.write_bird_scene(tmp_path / "b.usda", frames=3, preroll=2)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetStartTimeCode() == -1 and stage.GetEndTimeCode() == 3
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/bird/tail")).GetPointsAttr()
    assert attr.GetTimeSamples() == [-1.0, 0.0, 1.0, 2.0, 3.0]
    o = scenes.bird_mesh().offsets
    for f in (-1.0, 0.0, 2.0):
        got = np.asarray(attr.Get(f), dtype=np.float64)
        np.testing.assert_allclose(got, scenes.bird_points(f)[o[3] : o[4]], atol=1e-4)


def test_negative_preroll_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="preroll"):
        scenes.write_bird_scene(tmp_path / "b.usda", frames=3, preroll=-1)


def test_substep_samples(tmp_path):
    from pxr import Usd, UsdGeom

    path = scenes.write_bird_scene(tmp_path / "b.usdc", frames=2, preroll=1, samples_per_frame=4)
    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/bird/body")).GetPointsAttr()
    assert attr.GetTimeSamples() == [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0]
    np.testing.assert_allclose(
        np.asarray(attr.Get(1.25), np.float64), scenes.bird_points(1.25)[: scenes.bird_mesh().offsets[1]], atol=1e-4
    )

"""Every USD layer vdbflow writes passes every validator usd-core registers (UsdValidation), and says
its units and up axis (issue 12.2)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdValidation, UsdVol

from tests.test_usd_curves import CAM, strokes
from vdbflow import RenderError
from vdbflow.adapters.usd.stage import export_stage
from vdbflow.app.scenes import METERS_PER_UNIT, write_bird_scene
from vdbflow.adapters.usd.curves import write_usd_curves


def _errors(path) -> list[str]:
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) >= 20  # every registered one, not a chosen few
    stage = Usd.Stage.Open(str(path))
    errs = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errs]


def test_validators_catch_missing_units(tmp_path):
    """The check can fail: a layer without metersPerUnit is reported."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    UsdGeom.Xform.Define(stage, "/a")
    stage.SetDefaultPrim(stage.GetPrimAtPath("/a"))
    stage.Save()
    assert any("MetersPerUnit" in e for e in _errors(tmp_path / "bare.usda"))


@pytest.fixture(scope="module")
def bird_cache(tmp_path_factory):
    d = tmp_path_factory.mktemp("bird")
    scene = write_bird_scene(d / "bird.usda", frames=3)
    export_stage(scene, d / "cache", voxel_size=1.0, substeps=2, frames=(1, 3), progress=False)
    return d


def test_demo_scene_validates(bird_cache):
    path = bird_cache / "bird.usda"
    assert _errors(path) == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == METERS_PER_UNIT
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y


def test_motion_usda_validates_and_has_an_extent_per_file(bird_cache):
    path = bird_cache / "cache" / "motion.usda"
    assert _errors(path) == []
    stage = Usd.Stage.Open(str(path))
    # the scene's units travel into the cache
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(METERS_PER_UNIT)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    vol = UsdVol.Volume(stage.GetDefaultPrim())
    ext = vol.GetExtentAttr()
    asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(vol.GetFieldPaths()["vel"]))
    times = asset.GetFilePathAttr().GetTimeSamples()
    assert ext.GetTimeSamples() == times and len(times) == 6
    from vdbflow.io.vdb import read_grid

    boxes = []
    for tc in times:
        box = np.array(ext.Get(tc))
        f = bird_cache / "cache" / asset.GetFilePathAttr().Get(tc).path
        g = read_grid(f, "vel")
        wb = g.world_bbox  # voxel centres; the extent adds half a voxel (1.0) all round
        np.testing.assert_allclose(box, [wb[0] - 0.5, wb[1] + 0.5], atol=1e-4)
        boxes.append(box)
    # the bird flies: the boxes move, so one box over the flight would be wrong for each file
    assert np.abs(boxes[-1][0] - boxes[0][0]).max() > 1.0


def test_curves_layer_validates_with_velocities(tmp_path):
    base = strokes()
    v = np.array([3.0, -1.0, 0.5])  # world units per second
    times = [1 / 24, 1.5 / 24, 2 / 24, 3 / 24]  # uneven, as substeps and frames mixed
    frames = [(t, [s.with_points(s.points + v * t) for s in base]) for t in times]
    path = tmp_path / "strokes.usda"
    write_usd_curves(
        path, frames, fps=24, camera=CAM, image_width=1000, velocities=True, meters_per_unit=0.01, up_axis="Z"
    )
    assert _errors(path) == []
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    c = UsdGeom.NurbsCurves(stage.GetPrimAtPath("/Strokes/tail"))
    assert c.GetVelocitiesAttr().GetTimeSamples() == [1.0, 1.5, 2.0, 3.0]
    for tc in (1.0, 1.5, 3.0):
        np.testing.assert_allclose(np.array(c.GetVelocitiesAttr().Get(tc)), np.tile(v, (4, 1)), atol=1e-4)
    # USD's own extrapolation from the velocities lands on the next sample
    p = np.array(c.ComputePointsAtTime(Usd.TimeCode(1.25), Usd.TimeCode(1.0)))
    np.testing.assert_allclose(p, base[1].points + v * (1.25 / 24), atol=1e-5)


def test_curves_velocities_need_two_frames(tmp_path):
    a, b = strokes()
    with pytest.raises(RenderError, match="two frames"):
        write_usd_curves(tmp_path / "x.usda", [(0.0, [a, b])], velocities=True)
    with pytest.raises(RenderError, match="metrics"):
        write_usd_curves(tmp_path / "x.usda", [(0.0, [a, b])], up_axis="X")


def test_render_command_usd_every_substep_with_velocities(tmp_path, capsys):
    from tests.test_cmd_advect_render import synthetic_result
    from vdbflow.cli import main
    from vdbflow.io.result import save_result

    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())  # samples every half frame, 0.5 .. 4, moving +x 0.5 units a frame
    rc = main(
        [
            "render",
            str(p),
            "--out",
            str(tmp_path / "o"),
            "--formats",
            "png,usd",
            "--quiet",
            "--usd-every-substep",
            "--usd-velocities",
            "--usd-curves",
            "nurbs",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    assert sorted(x.name for x in (tmp_path / "o").glob("*.png")) == [f"strokes.000{f}.png" for f in (1, 2, 3, 4)]
    stage = Usd.Stage.Open(str(tmp_path / "o" / "strokes.usda"))
    c = UsdGeom.NurbsCurves(stage.GetPrimAtPath("/Strokes/tail"))
    assert c.GetPointsAttr().GetTimeSamples() == [0.5 * k for k in range(1, 9)]
    np.testing.assert_allclose(np.array(c.GetVelocitiesAttr().Get(2.5)), np.tile([12.0, 0, 0], (4, 1)), atol=1e-4)
    assert _errors(tmp_path / "o" / "strokes.usda") == []

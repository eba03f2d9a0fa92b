"""Stage metrics (``metersPerUnit``, ``upAxis``) on every USD layer vdbflow writes, from the scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")  # usd-core is a dependency; this says so if it is missing
from pxr import Sdf, Usd, UsdGeom, UsdVol  # noqa: E402

from vdbflow import SequenceError  # noqa: E402
from vdbflow.adapters.usd.camera import read_usd_camera  # noqa: E402
from vdbflow.adapters.usd.stage import export_stage  # noqa: E402
from vdbflow.app import scenes  # noqa: E402
from vdbflow.io.result import AdvectResult, save_result  # noqa: E402
from vdbflow.cli import main  # noqa: E402
from vdbflow.core.strokes import Stroke, StrokeStyle  # noqa: E402
from vdbflow.io.manifest import read_manifest, write_manifest  # noqa: E402

FRAMES = 3
#: body vertices the test stroke runs through
PICK = [0, 7, 19, 33]


def make_shot(d):
    """In folder ``d``: the bird scene ``bird.usda``, its cache ``cache/`` and a result ``r.npz`` whose one
    stroke (degree 1) runs through body vertices ``PICK`` at each frame; returns ``(d, points (F, 4, 3))``."""
    scene = scenes.write_bird_scene(d / "bird.usda", frames=FRAMES)
    export_stage(scene, d / "cache", voxel_size=1.0, substeps=1, frames=(1, FRAMES), progress=False)
    stage = Usd.Stage.Open(str(scene))
    body = UsdGeom.Mesh(stage.GetPrimAtPath(scenes.PRIMS[0])).GetPointsAttr()
    frames = np.arange(1, FRAMES + 1, dtype=float)
    times = frames / scenes.FPS
    xyz = np.stack([np.array(body.Get(f), dtype=np.float64)[PICK] for f in frames])
    key = Stroke(xyz[0], degree=1, name="line", style=StrokeStyle(color=(1, 0, 0), width=2, canvas_width=320))
    cam = read_usd_camera(scene, scenes.CAMERA, times=times)
    res = AdvectResult(
        (key,), times, xyz, np.ones(xyz.shape[:2], bool), cam, scenes.FPS, times[0], (320, 180), cache=str(d / "cache")
    )
    save_result(d / "r.npz", res)
    return d, xyz


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    return make_shot(tmp_path_factory.mktemp("metrics"))


def test_manifest_json_carries_the_scenes_metrics(shot):
    d, _ = shot
    man = read_manifest(d / "cache")
    assert (man.meters_per_unit, man.up_axis) == (pytest.approx(scenes.METERS_PER_UNIT), "Y")
    doc = json.loads((d / "cache" / "motion.json").read_text())
    assert doc["meters_per_unit"] == pytest.approx(scenes.METERS_PER_UNIT) and doc["up_axis"] == "Y"


def test_scene_strokes_and_manifest_line_up_in_one_stage(shot, capsys):
    d, xyz = shot
    assert (
        main(
            ["render", str(d / "r.npz"), "--out", str(d / "o"), "--formats", "usd", "--quiet", "--usd-curves", "nurbs"]
        )
        == 0
    )
    layers = [d / "o" / "strokes.usda", d / "cache" / "motion.usda", d / "bird.usda"]
    for p in layers:  # each layer on its own says the scene's units: a DCC scales them all alike
        s = Usd.Stage.Open(str(p))
        assert UsdGeom.GetStageMetersPerUnit(s) == pytest.approx(scenes.METERS_PER_UNIT), p.name
        assert UsdGeom.GetStageUpAxis(s) == UsdGeom.Tokens.y, p.name
    root = Sdf.Layer.CreateAnonymous("shot.usda")
    root.subLayerPaths = [str(p) for p in layers]
    stage = Usd.Stage.Open(root)
    curve = UsdGeom.NurbsCurves(stage.GetPrimAtPath("/Strokes/line"))
    vol = UsdVol.Volume(stage.GetPrimAtPath("/motion"))
    body = UsdGeom.Mesh(stage.GetPrimAtPath(scenes.PRIMS[0])).GetPointsAttr()
    for k, f in enumerate(range(1, FRAMES + 1)):
        pts = np.array(curve.GetPointsAttr().Get(f))
        # the stroke's control points are the body's vertices, in the same units
        np.testing.assert_allclose(pts, np.array(body.Get(f))[PICK], atol=1e-4)
        np.testing.assert_allclose(pts, xyz[k], atol=1e-4)
        lo, hi = np.array(vol.GetExtentAttr().Get(f))
        assert np.all(pts >= lo) and np.all(pts <= hi), f  # inside the velocity field's box


def test_render_takes_metrics_from_an_option(shot, tmp_path):
    d, _ = shot
    args = ["render", str(d / "r.npz"), "--out", str(tmp_path), "--formats", "usd", "--quiet"]
    assert main(args + ["--meters-per-unit", "0.01", "--up-axis", "Z"]) == 0
    s = Usd.Stage.Open(str(tmp_path / "strokes.usda"))
    assert UsdGeom.GetStageMetersPerUnit(s) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(s) == UsdGeom.Tokens.z


def test_without_a_cache_the_default_is_one_metre_y_up(shot, tmp_path):
    d, _ = shot
    from vdbflow.io.result import load_result

    res = load_result(d / "r.npz")
    assert res.stage_metrics() == (pytest.approx(scenes.METERS_PER_UNIT), "Y")
    import dataclasses

    assert dataclasses.replace(res, cache="").stage_metrics() == (1.0, "Y")


def test_old_manifests_read_as_one_metre_and_bad_metrics_are_refused(shot, tmp_path):
    d, _ = shot
    man = read_manifest(d / "cache")
    doc = man.to_json()
    del doc["meters_per_unit"], doc["up_axis"]
    (tmp_path / "motion.json").write_text(json.dumps(doc))
    old = read_manifest(tmp_path, check_files=False)
    assert (old.meters_per_unit, old.up_axis) == (1.0, "Y")
    for key, bad in (("meters_per_unit", -1), ("meters_per_unit", "0.1"), ("up_axis", "X")):
        (tmp_path / "motion.json").write_text(json.dumps(dict(doc, **{key: bad})))
        with pytest.raises(SequenceError, match=f"motion.json: {key}"):
            read_manifest(tmp_path, check_files=False)
    import dataclasses

    with pytest.raises(SequenceError, match="up_axis"):
        write_manifest(dataclasses.replace(man, up_axis="x", cache_dir=tmp_path))


def test_index_writes_metrics_from_its_options(tmp_path):
    from tests.test_index import _cube
    from vdbflow.io.vdb import write_grids

    write_grids(tmp_path / "v.0001.vdb", [_cube("vel")])
    rc = main(["index", str(tmp_path / "v.####.vdb"), "--fps", "24", "--meters-per-unit", "0.01", "--up-axis", "Z"])
    assert rc == 0
    man = read_manifest(tmp_path)
    assert (man.meters_per_unit, man.up_axis) == (0.01, "Z")
    s = Usd.Stage.Open(str(tmp_path / "motion.usda"))
    assert UsdGeom.GetStageMetersPerUnit(s) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(s) == UsdGeom.Tokens.z

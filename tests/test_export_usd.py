"""The USD adapter and the CLI: animated prims, xforms, velocities, selection, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdVol, Vt

from vdbflow import CameraError, ExportError, cli, read_grid
from vdbflow.adapters.usd.stage import camera_path, export_stage, stage_motion
from vdbflow.io.manifest import read_manifest
from vdbflow.adapters.usd.manifest import read_usd_manifest_paths

QUAD = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)


def _stage(
    path,
    *,
    frames=range(1, 6),
    points=None,
    counts=(4,),
    indices=(0, 1, 2, 3),
    velocity=None,
    xform_translate=None,
    name="/world/geo",
    fps=24.0,
):
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(fps)
    stage.SetStartTimeCode(min(frames))
    stage.SetEndTimeCode(max(frames))
    UsdGeom.Xform.Define(stage, "/world")
    m = UsdGeom.Mesh.Define(stage, name)
    m.CreateFaceVertexCountsAttr().Set(Vt.IntArray(list(counts)))
    m.CreateFaceVertexIndicesAttr().Set(Vt.IntArray(list(indices)))
    attr = m.CreatePointsAttr()
    for f in frames:
        p = points(f) if points is not None else QUAD
        attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(p, np.float32)), f)
        if velocity is not None:
            m.CreateVelocitiesAttr().Set(Vt.Vec3fArray.FromNumpy(np.tile(np.float32(velocity), (len(p), 1))), f)
    if xform_translate is not None:
        op = UsdGeom.Xformable(stage.GetPrimAtPath("/world")).AddTranslateOp()
        for f in frames:
            op.Set(Gf.Vec3d(*xform_translate(f)), f)
    stage.Save()
    return path


def test_moving_points_give_the_velocity(tmp_path):
    v = np.array([12.0, 0.0, -6.0])  # units / s at 24 fps
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + v * f / 24.0)
    s = export_stage(scene, tmp_path / "c", voxel_size=0.5, substeps=2, progress=False)
    assert s.files == 10 and s.written == 10
    g = read_grid(s.manifest.samples[3].path, "vel")
    np.testing.assert_allclose(g.values(), np.broadcast_to(v, (g.active_voxel_count, 3)), rtol=1e-5)
    assert g.metadata["vdbflow_prims"] == "/world/geo"
    assert g.vector_type == "contravariant relative"


def test_animated_xform_moves_static_points(tmp_path):
    scene = _stage(tmp_path / "s.usda", frames=range(1, 5), xform_translate=lambda f: (0.0, 2.0 * f, 0.0))
    m = stage_motion(scene)
    assert m.names == ("/world/geo",)
    np.testing.assert_allclose(m.positions(2.5)[0], [-2.0, -2.0 + 5.0, 0.0])
    s = export_stage(scene, tmp_path / "c", voxel_size=0.5, substeps=2, frames=(2, 3), progress=False)
    g = read_grid(s.manifest.samples[1].path, "vel")
    np.testing.assert_allclose(g.values(), np.broadcast_to([0.0, 48.0, 0.0], (g.active_voxel_count, 3)), rtol=1e-5)


def test_authored_velocities_use_compute_points_at_time(tmp_path):
    # points jump each frame but authored velocities say 24 units/s in x: USD extrapolates them
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + [f * 1.0, 0, 0], velocity=[24.0, 0, 0])
    m = stage_motion(scene)
    np.testing.assert_allclose(m.positions(2.5)[0], QUAD[0] + [2.5, 0, 0], atol=1e-6)


def test_prims_pattern_selects_and_reports(tmp_path):
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + [f, 0, 0])
    assert stage_motion(scene, prims=["/world"]).names == ("/world/geo",)
    assert stage_motion(scene, prims=["/wor*/g?o"]).names == ("/world/geo",)
    with pytest.raises(ExportError, match="no point-based prim matches /nothing"):
        stage_motion(scene, prims=["/nothing"])


def test_no_animated_points_is_a_clear_error(tmp_path):
    scene = _stage(tmp_path / "s.usda")
    with pytest.raises(ExportError, match="no animated points"):
        stage_motion(scene)


def test_changing_topology_names_prim_and_frame(tmp_path):
    def pts(f):
        return QUAD if f < 3 else np.concatenate([QUAD, [[0, 0, 1]]])

    scene = _stage(tmp_path / "s.usda", points=pts)
    with pytest.raises(ExportError, match=r"/world/geo: the topology changes at frame 3"):
        stage_motion(scene)


def test_nan_points_name_prim_and_frame(tmp_path):
    def pts(f):
        p = QUAD + [f, 0, 0]
        if f == 4:
            p = p.copy()
            p[2, 1] = np.nan
        return p

    scene = _stage(tmp_path / "s.usda", points=pts)
    with pytest.raises(ExportError, match=r"/world/geo: non-finite .* at frame 4"):
        stage_motion(scene)


def test_unreadable_stage(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n this is not usd\n")
    with pytest.raises(ExportError, match="bad.usda: cannot open"):
        stage_motion(bad)
    with pytest.raises(ExportError, match="no such USD file"):
        stage_motion(tmp_path / "missing.usda")


def test_usd_manifest_is_an_animated_volume(tmp_path):
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + [f, 0, 0])
    s = export_stage(scene, tmp_path / "c", voxel_size=0.5, substeps=3, frames=(2, 3), progress=False)
    stage = Usd.Stage.Open(str(tmp_path / "c" / "motion.usda"))
    vol = UsdVol.Volume(stage.GetDefaultPrim())
    assert vol and "vel" in vol.GetFieldPaths()
    asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(vol.GetFieldPaths()["vel"]))
    assert asset.GetFieldNameAttr().Get() == "vel"
    times = asset.GetFilePathAttr().GetTimeSamples()
    np.testing.assert_allclose(times, [2, 2 + 1 / 3, 2 + 2 / 3, 3, 3 + 1 / 3, 3 + 2 / 3])
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert vol.GetExtentAttr().GetTimeSamples() == times  # one box per file
    boxes = np.array([vol.GetExtentAttr().Get(tc) for tc in times])
    ext = np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])
    assert boxes[-1, 0, 0] - boxes[0, 0, 0] == pytest.approx(5 / 3, abs=0.5)  # the quad moved 1 2/3 units
    # the quad (4 x 4, moving +x one unit per frame, frames 2..3.67) with its band and halo
    assert ext[0, 0] < -2 + 2 and ext[1, 0] > 2 + 3 and ext[0, 2] < -1 and ext[1, 2] > 1
    paths = read_usd_manifest_paths(tmp_path / "c")
    assert [p for _, p in paths] == [x.path for x in s.manifest.samples]
    assert all(p.is_file() for _, p in paths)


def test_camera_path_and_errors(tmp_path):
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + [f, 0, 0])
    with pytest.raises(CameraError, match="no prim '/cam'"):
        camera_path(scene, "/cam")


def _export_argv(scene, out, *more) -> list:
    """``vdbflow export``'s arguments for ``scene`` into ``out`` at voxel 0.5, 2 substeps, then ``more``."""
    return ["export", str(scene), "--out", str(out), "--voxel-size", "0.5", "--substeps", "2", *more]


def test_cli_export_and_resume(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + [f, 0, 0])
    out = tmp_path / "cache"
    args = _export_argv(scene, out, "--frames", "1:3", "--quiet")
    assert cli.main(args) == 0
    text = capsys.readouterr().out
    assert "6 (6 written, 0 kept" in text and "active per file" in text and "dense equivalent" in text
    m = read_manifest(out)
    assert len(m.samples) == 6 and m.prims == ("/world/geo",)
    assert cli.main(args) == 0
    assert "6 (0 written, 6 kept" in capsys.readouterr().out
    doc = json.loads((out / "motion.json").read_text())
    assert doc["schema"] == "vdbflow.motion"


def test_cli_errors_are_one_line(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    rc = cli.main(["export", str(scene), "--out", str(tmp_path / "c"), "--voxel-size", "0.5", "--quiet"])
    assert rc == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no animated points" in err and err.count("\n") == 1
    assert not (tmp_path / "c").exists()


def test_cli_camera_relative_with_a_camera_following_the_geometry(tmp_path):
    v = np.array([24.0, 0.0, 12.0])
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + v * f / 24.0)
    stage = Usd.Stage.Open(str(scene))
    cam = UsdGeom.Camera.Define(stage, "/cam")
    op = cam.AddTranslateOp()
    for f in range(1, 6):
        op.Set(Gf.Vec3d(*(v * f / 24.0 + [0, 0, 40])), f)
    stage.Save()
    out = tmp_path / "c"
    assert cli.main(_export_argv(scene, out, "--camera-relative", "/cam", "--quiet", "--no-usd")) == 0
    m = read_manifest(out)
    assert m.camera_relative == "/cam" and not (out / "motion.usda").exists()
    g = read_grid(m.samples[4].path, "vel")
    np.testing.assert_allclose(g.values(), 0.0, atol=1e-4)


def test_installed_script_exports(tmp_path):
    import shutil
    import subprocess
    import sys

    exe = shutil.which("vdbflow", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert exe
    scene = _stage(tmp_path / "s.usda", points=lambda f: QUAD + [f, 0, 0])
    r = subprocess.run(
        [exe, *_export_argv(scene, tmp_path / "c", "--frames", "2:3", "--progress", "bar")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "4 (4 written" in r.stdout and "substep" in r.stderr  # the progress bar goes to stderr
    bad = subprocess.run(
        [exe, "export", str(tmp_path / "none.usda"), "--out", str(tmp_path / "d"), "--voxel-size", "0.5"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 1 and bad.stderr.startswith("error: ") and "no such USD file" in bad.stderr

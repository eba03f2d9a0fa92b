"""vdbflow.app.dcc and `vdbflow dcc-sequence` / `vdbflow export --dcc-sequence`: whole-frame files and
motion_dcc.usda (Blender plays them: tests/blender/test_dcc_in_blender.py)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdVol

from tests.test_cmd_advect_render import uniform_cache
from vdbflow import SequenceError
from vdbflow.app.dcc import DCC_USD, write_dcc_sequence
from vdbflow.cli import main
from vdbflow.io.manifest import read_manifest, write_manifest
from vdbflow.io.vdb import read_grid


def _dcc_layer(cache):
    stage = Usd.Stage.Open(str(cache / DCC_USD))
    vol = UsdVol.Volume(stage.GetDefaultPrim())
    asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(vol.GetFieldPaths()["vel"]))
    return stage, vol, asset.GetFilePathAttr()


def test_command_links_each_frames_first_substep_and_writes_integer_time_codes(tmp_path, capsys):
    man = uniform_cache(tmp_path / "c", frames=(1, 4), substeps=2, step=(1, 0, 0))
    assert main(["dcc-sequence", str(tmp_path / "c")]) == 0
    assert "4 whole-frame files (4 hard links)" in capsys.readouterr().out
    names = sorted(os.listdir(tmp_path / "c" / "dcc"))
    assert names == [f"vel.{f:04d}.vdb" for f in (1, 2, 3, 4)]
    firsts = {s.frame: s.path for s in man.samples if s.substep == 0}
    for f in (1, 2, 3, 4):
        a, b = os.stat(firsts[f]), os.stat(tmp_path / "c" / "dcc" / f"vel.{f:04d}.vdb")
        assert (a.st_ino, a.st_dev) == (b.st_ino, b.st_dev) and a.st_nlink == 2  # a hard link, not a copy
    stage, vol, attr = _dcc_layer(tmp_path / "c")
    assert attr.GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
    assert attr.Get(3).path == "./dcc/vel.0003.vdb"
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 4.0)
    assert stage.GetDefaultPrim().GetCustomDataByKey("vdbflow:schema") == "vdbflow.motion.dcc"
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(man.meters_per_unit)
    # the grid moves one voxel a substep: frame 3's extent is the box of substep 0 of frame 3
    box = np.array(vol.GetExtentAttr().Get(3))
    wb = read_grid(firsts[3], "vel").world_bbox
    np.testing.assert_allclose(box, [wb[0] - 0.25, wb[1] + 0.25], atol=1e-5)
    # motion.json and motion.usda stay as they were
    assert read_manifest(tmp_path / "c").samples == man.samples


def test_copy_and_rerun(tmp_path, capsys):
    man = uniform_cache(tmp_path / "c", frames=(1, 2), substeps=3)
    _, counts = write_dcc_sequence(tmp_path / "c", copy=True)
    assert counts == {"link": 0, "copy": 2}
    f = tmp_path / "c" / "dcc" / "vel.0002.vdb"
    src = next(s.path for s in man.samples if s.frame == 2 and s.substep == 0)
    assert os.stat(f).st_ino != os.stat(src).st_ino and f.read_bytes() == src.read_bytes()
    _, counts = write_dcc_sequence(tmp_path / "c", write_usd=False)  # replaces the copies by links
    assert counts == {"link": 2, "copy": 0} and os.stat(f).st_ino == os.stat(src).st_ino
    assert not [n for n in os.listdir(tmp_path / "c" / "dcc") if n.endswith(".tmp")]


def test_a_frame_without_its_whole_frame_file_is_refused(tmp_path):
    import dataclasses

    man = uniform_cache(tmp_path / "c", frames=(1, 2), substeps=2)
    write_manifest(dataclasses.replace(man, samples=tuple(s for s in man.samples if (s.frame, s.substep) != (2, 0))))
    with pytest.raises(SequenceError, match=r"frames \[2\] have no substep-0 file"):
        write_dcc_sequence(tmp_path / "c")


def test_export_option(tmp_path, capsys):
    from vdbflow.app.scenes import write_bird_scene

    scene = write_bird_scene(tmp_path / "bird.usda", frames=2)
    args = ["export", str(scene), "--out", str(tmp_path / "c"), "--voxel-size", "2", "--substeps", "2"]
    assert main(args + ["--frames", "1:2", "--quiet", "--dcc-sequence"]) == 0
    assert "2 whole-frame files for DCCs" in capsys.readouterr().out
    assert sorted(os.listdir(tmp_path / "c" / "dcc")) == ["vel.0001.vdb", "vel.0002.vdb"]
    stage, _, attr = _dcc_layer(tmp_path / "c")  # (the stage kept alive while its attribute is read)
    assert attr.GetTimeSamples() == [1.0, 2.0]

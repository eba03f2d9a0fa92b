"""The add-on .zip (``make blender-addon``, tools/build_blender_addon.py) installed and enabled in a real
Blender, its import operator run.  Run by ``make test-blender``."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = r"""
import sys, bpy
zip_path, result = sys.argv[1], sys.argv[2]
bpy.ops.wm.read_factory_settings(use_empty=True)
assert bpy.ops.preferences.addon_install(filepath=zip_path) == {"FINISHED"}
assert bpy.ops.preferences.addon_enable(module="vdbflow_blender") == {"FINISHED"}
import vdbflow
print("vdbflow from", vdbflow.__file__)
assert "vdbflow_motion" in dir(bpy.ops.export_scene) and "vdbflow_advect" in dir(bpy.ops.object)
assert bpy.ops.import_scene.vdbflow_result(filepath=result) == {"FINISHED"}
ob = bpy.context.active_object
print("imported", ob.type, len(ob.data.layers[0].frames))
assert bpy.ops.export_scene.vdbflow_keyframe.poll()
bpy.context.scene.frame_set(2)
assert bpy.ops.export_scene.vdbflow_keyframe(filepath=result[:-4] + ".json") == {"FINISHED"}
bpy.ops.mesh.primitive_cube_add()
cube = bpy.context.active_object
cube.location = (0, 0, 0); cube.keyframe_insert("location", frame=1)
cube.location = (1, 0, 0); cube.keyframe_insert("location", frame=2)
bpy.context.scene.frame_start, bpy.context.scene.frame_end = 1, 2
cache = result[:-4] + "_cache"
r = bpy.ops.export_scene.vdbflow_motion(directory=cache, voxel_size=0.25, substeps=2)
assert r == {"FINISHED"}, r
print("exported", sorted(__import__("os").listdir(cache)))
bpy.ops.preferences.addon_disable(module="vdbflow_blender")
assert "vdbflow_result" not in dir(bpy.ops.import_scene)
print("disabled")
"""


def test_the_addon_zip_installs_and_imports_a_result(tmp_path):
    from tests.test_cmd_advect_render import synthetic_result
    from vdbflow import read_keyframe
    from vdbflow.io.result import save_result

    out = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "build_blender_addon.py"), "--out", str(tmp_path / "dist")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    zip_path = Path(out.stdout.strip())
    names = zipfile.ZipFile(zip_path).namelist()
    assert "vdbflow_blender/__init__.py" in names and "vdbflow_blender/lib/vdbflow/blender/gpencil.py" in names
    assert not any("/data/" in n or "__pycache__" in n for n in names)
    save_result(tmp_path / "r.npz", synthetic_result())
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "user")  # the add-on goes here, not into ~/.config
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(zip_path), str(tmp_path / "r.npz")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert f"vdbflow from {tmp_path / 'user'}" in run.stdout  # the add-on's own copy
    assert "imported GREASEPENCIL 4" in run.stdout and "disabled" in run.stdout
    assert "'motion.json', 'motion.usda', 'vel']" in run.stdout  # the operator's cache (usd-core is in this venv)
    key = read_keyframe(tmp_path / "r.json")
    assert key.frame == 2.0 and [s.name for s in key.strokes] == ["ring", "tail"]

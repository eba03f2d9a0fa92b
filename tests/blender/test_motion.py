"""vdbflow.blender.motion in a real Blender: animated objects exported to a motion cache whose velocity
is the objects' motion.  Run by ``make test-blender``."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.blender


def _fcurves(action):
    """An action's F-curves (Blender 4.4+ keeps them in layers, strips and channel bags)."""
    if hasattr(action, "layers") and len(action.layers):
        return [fc for layer in action.layers for st in layer.strips for bag in st.channelbags for fc in bag.fcurves]
    return list(action.fcurves)


def test_a_moving_cube_exports_its_velocity(tmp_path):
    import bpy

    from vdbflow import BlenderError
    from vdbflow.blender.motion import export_objects
    from vdbflow.io.manifest import read_manifest
    from vdbflow.io.vdb import read_grid

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.fps = 24
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(0.0, 0.0, 0.0))
    cube = bpy.context.active_object
    for f, x in ((1, 0.0), (5, 2.0)):  # 0.5 m a frame along +X
        cube.location = (x, 0.0, 0.0)
        cube.keyframe_insert("location", frame=f)
    for fc in _fcurves(cube.animation_data.action):
        for k in fc.keyframe_points:
            k.interpolation = "LINEAR"
    sc.frame_set(3)
    summary = export_objects([cube], tmp_path / "c", frames=(2, 4), substeps=2, voxel_size=0.25)
    assert sc.frame_current == 3  # restored
    man = read_manifest(tmp_path / "c")
    assert [(s.frame, s.substep) for s in man.samples] == [(2, 0), (2, 1), (3, 0), (3, 1), (4, 0), (4, 1)]
    assert (man.meters_per_unit, man.up_axis) == (1.0, "Z") and man.prims == ("/Cube",)
    assert summary is not None
    g = read_grid(man.samples[2].path, "vel")  # frame 3: the cube at x = 1
    v = g.values()
    np.testing.assert_allclose(np.median(v, axis=0), [0.5 * 24, 0.0, 0.0], atol=1e-3)  # 12 m/s along +X
    lo, hi = g.world_bbox
    assert lo[0] < 0.0 + 1e-6 and hi[0] > 2.0 - 1e-6  # around the cube's faces at x = 0 and 2
    # in a Y-up, decimetre world (a USD scene's) the same motion is 120 units/s along X, the cube's
    # up (Blender's Z) along Y
    export_objects([cube], tmp_path / "dm", frames=(2, 3), substeps=1, voxel_size=2.5, meters_per_unit=0.1, up_axis="Y")
    g = read_grid(read_manifest(tmp_path / "dm").samples[1].path, "vel")
    np.testing.assert_allclose(np.median(g.values(), axis=0), [120.0, 0.0, 0.0], atol=1e-2)
    with pytest.raises(BlenderError, match="no objects"):
        export_objects([], tmp_path / "x", frames=(1, 2), voxel_size=1.0)

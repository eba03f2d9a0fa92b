"""The DCC sequence (vdbflow.app.dcc) played in a real Blender: motion_dcc.usda imports as a volume
sequence, and at three frames its grid loads with the values of that frame's file.  Run by
``make test-blender``."""

from __future__ import annotations

import numpy as np
import pytest

from tests.blender._nodes import probe

pytestmark = pytest.mark.blender


def _sampler(bpy, volume, points):
    """A mesh of ``points`` (the volume's own coordinates) whose Geometry Nodes sample the volume's ``vel``
    grid at them (Blender's Sample Grid node) into the point attribute ``v``."""
    ob, ng, gin, gout, info = probe(bpy, "sample vel", points, volume)
    n, link = ng.nodes, ng.links.new
    get = n.new("GeometryNodeGetNamedGrid")
    get.data_type = "VECTOR"
    get.inputs["Name"].default_value = "vel"
    sample = n.new("GeometryNodeSampleGrid")
    sample.data_type = "VECTOR"
    store = n.new("GeometryNodeStoreNamedAttribute")
    store.data_type = "FLOAT_VECTOR"
    store.inputs["Name"].default_value = "v"
    link(info.outputs["Geometry"], get.inputs["Volume"])
    link(get.outputs["Grid"], sample.inputs["Grid"])
    link(n.new("GeometryNodeInputPosition").outputs["Position"], sample.inputs["Position"])
    link(gin.outputs[0], store.inputs["Geometry"])
    link(sample.outputs["Value"], store.inputs["Value"])
    link(store.outputs["Geometry"], gout.inputs[0])
    return ob


def test_the_dcc_sequence_plays_in_blender(tmp_path):
    import bpy

    from vdbflow.adapters.usd.stage import export_stage
    from vdbflow.app import scenes
    from vdbflow.app.dcc import DCC_USD, write_dcc_sequence
    from vdbflow.io.vdb import read_grid

    scene = scenes.write_bird_scene(tmp_path / "bird.usda", frames=4)
    export_stage(scene, tmp_path / "c", voxel_size=1.0, substeps=2, frames=(1, 4), progress=False)
    dcc, _ = write_dcc_sequence(tmp_path / "c")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=str(tmp_path / "c" / DCC_USD)) == {"FINISHED"}
    vol = next(o for o in bpy.context.scene.objects if o.type == "VOLUME")
    assert vol.data.is_sequence
    rng = np.random.default_rng(3)
    for f in (1, 3, 4):
        grid = read_grid(tmp_path / "c" / "dcc" / f"vel.{f:04d}.vdb", "vel")
        ijk, values = grid.coords(), grid.values()
        pick = rng.choice(len(ijk), 5, replace=False)
        xyz = grid.transform.index_to_world(ijk[pick])  # voxel centres: no interpolation
        bpy.context.scene.frame_set(f)
        ev = vol.evaluated_get(bpy.context.evaluated_depsgraph_get())
        assert ev.data.grids.frame_filepath.endswith(f"vel.{f:04d}.vdb"), (f, ev.data.grids.frame_filepath)
        assert ev.data.grids.load() and "vel" in [g.name for g in ev.data.grids]
        probe = _sampler(bpy, vol, xyz)
        got = probe.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.attributes["v"]
        v = np.array([tuple(d.vector) for d in got.data])
        np.testing.assert_allclose(
            v, values[pick], rtol=1e-4, atol=1e-4 * np.abs(values).max()
        )  # that frame's grid, loaded
        assert np.abs(values[pick]).max() > 0
        bpy.data.objects.remove(probe)

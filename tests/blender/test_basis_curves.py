"""The ``--usd-curves basis`` layer in a real Blender (``bpy`` 4.5): each stroke imports as a Bézier Curves
object, and the curve Blender evaluates stays within 0.5 px (projected by vdbflow's camera) of vdbflow's own
NURBS at every frame.  Run by ``make test-blender``."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.blender.units import to_blender

pytestmark = pytest.mark.blender


def _resampled(bpy, obj, count: int) -> np.ndarray:
    """The positions of ``obj``'s curve as Blender evaluates it (a Resample Curve node of ``count`` points
    after the importer's own modifiers), in the object's coordinates, (count, 3)."""
    ng = bpy.data.node_groups.new("resample", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    rs = ng.nodes.new("GeometryNodeResampleCurve")
    rs.inputs["Count"].default_value = count
    ng.links.new(gin.outputs[0], rs.inputs["Curve"])
    ng.links.new(rs.outputs["Curve"], gout.inputs[0])
    mod = obj.modifiers.new("resample", "NODES")
    mod.node_group = ng
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    pos = ev.data.attributes["position"]
    co = np.zeros(len(pos.data) * 3)
    pos.data.foreach_get("vector", co)
    obj.modifiers.remove(mod)
    return co.reshape(-1, 3)


def test_basis_curves_draw_in_blender_as_vdbflow_draws_them(tmp_path):
    import bpy

    from tests.test_usd_curves import CAM, _drawn_distance_px, _projected_px, strokes
    from vdbflow.adapters.usd.curves import write_usd_curves

    base = strokes()  # a rational circle (many Bézier pieces) and a cubic
    frames = [(f / 24.0, [s.with_points(s.points * (1 + 0.1 * f) + [f, 0, 0]) for s in base]) for f in (1, 2, 3)]
    path = tmp_path / "strokes.usda"
    write_usd_curves(path, frames, fps=24, camera=CAM, image_width=1000, curves="basis", meters_per_unit=0.1)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=str(path)) == {"FINISHED"}
    sc = bpy.context.scene
    worst = 0.0
    for k, (_, strokes_) in enumerate(frames):
        sc.frame_set(k + 1)
        for s in strokes_:
            obj = bpy.data.objects["wing_tip_L" if s.name == "wing tip.L" else s.name]
            assert obj.type == "CURVES" and list(obj.data.attributes["curve_type"].data)[0].value == 2  # Bézier
            # the object's coordinates are the layer's (its matrix is the units' and up axis' conversion)
            np.testing.assert_allclose(np.array(obj.matrix_world), to_blender(0.1, "Y"), atol=1e-6)
            drawn = _resampled(bpy, obj, 20000)  # Blender's evaluated curve
            nurbs = s.evaluate(np.linspace(*s.domain, 40000))
            d = _drawn_distance_px(_projected_px(CAM, nurbs, 1000), _projected_px(CAM, drawn, 1000))
            assert d < 0.5, (k, s.name, d)
            worst = max(worst, d)
    assert worst > 0.0

"""`--usd-curves basis` at a full-size render in a real Blender (``bpy`` 4.5): Blender draws each Bézier
segment as 12 chords (its curve resolution, which its USD importer keeps), so a long segment exact as a
curve would stray from vdbflow's stroke as drawn; the layer is cut so Blender's drawn curve stays within
0.5 px (projected by vdbflow's camera, 1000 px wide) of vdbflow's NURBS at every frame.  Run by
``make test-blender``."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.blender.units import to_blender

pytestmark = pytest.mark.blender

WIDTH = 1000


def _resampled(bpy, obj, count: int) -> np.ndarray:
    """``obj``'s curve as Blender evaluates it (a Resample Curve node of ``count`` points after the
    importer's own modifiers), in the object's coordinates, (count, 3)."""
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


def _distance_px(cam, a, b) -> float:
    """The symmetric (Hausdorff) distance in pixels between dense world point sets ``a`` and ``b``."""
    from scipy.spatial import cKDTree

    pa = cam.world_to_pixel(a, WIDTH, WIDTH / cam.aspect)[0]
    pb = cam.world_to_pixel(b, WIDTH, WIDTH / cam.aspect)[0]
    return float(max(cKDTree(pb).query(pa)[0].max(), cKDTree(pa).query(pb)[0].max()))


def test_blender_draws_long_basis_segments_within_half_a_pixel(tmp_path):
    import bpy

    from tests.test_usd_curves import CAM, strokes
    from vdbflow.adapters.usd.basis import bezier_error, bezier_of
    from vdbflow.adapters.usd.curves import write_usd_curves

    base = strokes()  # a rational circle and a cubic (one span, about 300 px long here)
    frames = [(f / 24.0, [s.with_points(s.points * (1 + 0.1 * f) + [f, 0, 0]) for s in base]) for f in (1, 2, 3)]
    # the premise: exact as a curve, the cubic's one segment strays by more than 0.5 px as 12 chords
    tail = frames[0][1][1]
    k, (cv,) = bezier_of([tail], tolerance=1e-9)
    u = tail.span_breaks()

    def px(x):
        return CAM.world_to_pixel(x, WIDTH, WIDTH / CAM.aspect)[0]

    assert k == 1 and bezier_error(tail, cv, u, px) < 1e-6 and bezier_error(tail, cv, u, px, chords=12) > 0.5
    path = tmp_path / "strokes.usda"
    write_usd_curves(path, frames, fps=24, camera=CAM, image_width=WIDTH, kind="basis", meters_per_unit=0.1)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=str(path)) == {"FINISHED"}
    worst = {}
    for f, (_, strokes_) in zip((1, 2, 3), frames):
        bpy.context.scene.frame_set(f)
        for s in strokes_:
            obj = bpy.data.objects["wing_tip_L" if s.name == "wing tip.L" else s.name]
            assert obj.type == "CURVES" and obj.data.attributes["curve_type"].data[0].value == 2  # Bézier
            # the object's coordinates are the layer's: its matrix is the units' and up axis' conversion
            np.testing.assert_allclose(np.array(obj.matrix_world), to_blender(0.1, "Y"), atol=1e-6)
            d = _distance_px(CAM, s.evaluate(np.linspace(*s.domain, 40000)), _resampled(bpy, obj, 20000))
            worst[s.name] = max(worst.get(s.name, 0.0), d)
    assert 0.0 < max(worst.values()) < 0.5, worst

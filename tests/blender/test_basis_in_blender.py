"""`vdbflow render --usd-curves basis` in a real Blender: the BasisCurves Blender draws stay within 0.5 px of
vdbflow's curves at every frame, where the NurbsCurves layer, as Blender draws it, does not.  Run by
``make test-blender``."""

from __future__ import annotations

import numpy as np
import pytest

from tests.blender._nodes import probe

pytestmark = pytest.mark.blender


def _drawn(bpy, obj, count=400):
    """Points on the curves Blender evaluates for ``obj`` (its own coordinates), read through Geometry
    Nodes on a mesh: a Curves object's curves ``count`` points a curve (Curve to Points -> Points to
    Vertices), joined with the vertices of what evaluates to a mesh (a NURBS Curve object read from USD,
    tessellated by Blender)."""
    ob, ng, _, out, info = probe(bpy, "drawn", (), obj)
    n, link = ng.nodes, ng.links.new
    pts = n.new("GeometryNodeCurveToPoints")
    pts.mode = "COUNT"
    pts.inputs["Count"].default_value = count
    verts = n.new("GeometryNodePointsToVertices")
    join = n.new("GeometryNodeJoinGeometry")
    link(info.outputs["Geometry"], pts.inputs["Curve"])
    link(pts.outputs["Points"], verts.inputs["Points"])
    link(verts.outputs["Mesh"], join.inputs["Geometry"])
    link(info.outputs["Geometry"], join.inputs["Geometry"])
    link(join.outputs["Geometry"], out.inputs[0])
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    co = np.zeros(len(ev.data.vertices) * 3)
    ev.data.vertices.foreach_get("co", co)
    bpy.data.objects.remove(ob)
    return co.reshape(-1, 3)


def _error_px(res, i, name, xyz) -> float:
    """Largest distance in pixels from the points ``xyz`` to vdbflow's curve ``name`` at sample ``i``."""
    cam = res.camera.at(res.times[i])
    w = res.image_size[0]
    s = next(s for s in res.strokes_at(i) if s.name == name)
    a, b = s.domain
    ref = cam.world_to_pixel(s.evaluate(np.linspace(a, b, 4000)), w, w / cam.aspect)[0]
    got = cam.world_to_pixel(xyz, w, w / cam.aspect)[0]
    return float(np.sqrt(((got[:, None] - ref[None]) ** 2).sum(-1)).min(axis=1).max())


def test_blender_draws_the_basis_curves_as_vdbflow_does(tmp_path):
    import bpy

    from tests.test_cmd_advect_render import synthetic_result
    from vdbflow.cli import main
    from vdbflow.io.result import load_result, save_result

    save_result(tmp_path / "r.npz", synthetic_result())  # a rational circle and a cubic, moving
    res = load_result(tmp_path / "r.npz")
    errors = {}
    for kind in ("basis", "nurbs"):
        out = tmp_path / kind
        args = ["render", str(tmp_path / "r.npz"), "--out", str(out), "--formats", "usd", "--quiet"]
        assert main(args + ["--usd-curves", kind]) == 0
        bpy.ops.wm.read_factory_settings(use_empty=True)
        assert bpy.ops.wm.usd_import(filepath=str(out / "strokes.usda")) == {"FINISHED"}
        for i, f in enumerate(res.frames):
            if abs(f - round(f)) > 1e-6:
                continue
            bpy.context.scene.frame_set(int(round(f)))
            for name in ("ring", "tail"):
                xyz = _drawn(bpy, bpy.data.objects[name])
                assert len(xyz) >= (400 if kind == "basis" else 20)
                errors[kind, name, int(round(f))] = _error_px(res, i, name, xyz)
    basis = [v for (k, _, _), v in errors.items() if k == "basis"]
    assert len(basis) == 8 and max(basis) <= 0.5, errors
    # Blender drops the NurbsCurves' knots and weights: the circle it draws is another curve (measured
    # 1.5 px off at frame 1, where the Bezier chain is 0.04 px; later frames of its tessellated NURBS
    # Curve object are not compared: its mesh, read here, keeps frame 1's shape)
    assert errors["nurbs", "ring", 1] > 1.0, errors

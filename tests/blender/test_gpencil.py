"""vdbflow.blender.gpencil in a real Blender (``bpy`` 4.5): results in as Grease Pencil v3, key frames out,
and vdbflow's USD layers lining up with the scene in Blender's units.  Run by ``make test-blender``."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.blender.units import apply, to_blender
from vdbflow.core.strokes import Emission

pytestmark = pytest.mark.blender


@pytest.fixture
def bpy():
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    from tests.test_stage_metrics import make_shot
    from vdbflow.cli import main

    d, xyz = make_shot(tmp_path_factory.mktemp("blender"))
    # the NURBS layer: its control points are compared with the body's vertices below
    args = ["render", str(d / "r.npz"), "--out", str(d / "o"), "--formats", "usd", "--quiet", "--usd-curves", "nurbs"]
    assert main(args) == 0
    return d, xyz


def _world_points(bpy, obj):
    """World positions of the evaluated mesh's vertices, (N, 3)."""
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    co = np.zeros(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    return apply(np.array(obj.matrix_world), co.reshape(-1, 3))


def _gp_points(obj, frame):
    d = obj.data.layers[0].get_frame_at(frame).drawing
    out = []
    for s in d.strokes:
        out.append(np.array([tuple(p.position) for p in s.points]))
    return d, out


def test_imported_result_has_a_stroke_per_stroke_per_frame_where_the_character_is(bpy, shot):
    from tests.test_stage_metrics import PICK
    from vdbflow.app import scenes
    from vdbflow.io.result import load_result
    from vdbflow.blender.gpencil import import_result

    d, xyz = shot
    assert bpy.ops.wm.usd_import(filepath=str(d / "bird.usda")) == {"FINISHED"}
    body = bpy.data.objects["body"]
    obj = import_result(d / "r.npz", per_span=4)
    assert obj.type == "GREASEPENCIL" and obj.data.bl_rna.identifier == "GreasePencilv3"
    res = load_result(d / "r.npz")
    frames = [int(f) for f, _, _ in res.frame_list()]
    assert [f.frame_number for f in obj.data.layers[0].frames] == frames == [1, 2, 3]
    m = np.array(obj.matrix_world)
    np.testing.assert_allclose(m, to_blender(scenes.METERS_PER_UNIT, "Y"), atol=1e-6)
    for k, f in enumerate(frames):
        drawing, strokes = _gp_points(obj, f)
        assert len(strokes) == len(res.strokes) == 1
        pts = strokes[0]
        assert len(pts) == 3 * 4 + 1  # three spans of a degree-1 stroke, four points each, and the end
        np.testing.assert_allclose(pts[::4], xyz[k], atol=1e-4)  # the vertices, in vdbflow's units
        # in Blender's world, on the vertices of the body as Blender's own USD importer placed it
        bpy.context.scene.frame_set(f)
        verts = _world_points(bpy, body)[PICK]
        np.testing.assert_allclose(apply(m, pts[::4]), verts, atol=1e-5)
    s = drawing.strokes[0]
    assert s.cyclic is False and s.points[0].opacity == pytest.approx(1.0)
    mat = obj.data.materials[s.material_index].grease_pencil
    np.testing.assert_allclose(mat.color[:3], [1.0, 0.0, 0.0], atol=1e-6)  # sRGB red is linear red
    assert s.points[0].radius > 0


def test_radius_gives_vdbflows_pixel_width_on_screen(bpy, tmp_path):
    from tests.test_cmd_advect_render import CAM, W, synthetic_result
    from vdbflow.io.result import save_result
    from vdbflow.blender.gpencil import import_result

    save_result(tmp_path / "r.npz", synthetic_result())
    obj = import_result(tmp_path / "r.npz", meters_per_unit=1.0, up_axis="Y")
    _, strokes = _gp_points(obj, 1)
    tail = obj.data.layers[0].get_frame_at(1).drawing.strokes[1]
    r = np.array([p.radius for p in tail.points])
    _, z = CAM.world_to_screen(strokes[1])
    span = CAM.window()[1, 0] - CAM.window()[0, 0]
    np.testing.assert_allclose(2 * r * W / (z * span), 2.0, rtol=1e-5)  # the tail is 2 px wide


def test_a_profile_imports_as_radius_and_opacity_along_the_stroke(bpy, tmp_path):
    import dataclasses

    from tests.test_cmd_advect_render import CAM, W, synthetic_result
    from vdbflow.io.result import save_result
    from vdbflow.blender.gpencil import import_result

    res = synthetic_result()
    tail = res.strokes[1]
    st = dataclasses.replace(tail.style, profile=((0.0, 1.0, 1.0), (1.0, 0.25, 0.5)))
    save_result(
        tmp_path / "r.npz", dataclasses.replace(res, strokes=(res.strokes[0], dataclasses.replace(tail, style=st)))
    )
    obj = import_result(tmp_path / "r.npz", meters_per_unit=1.0, up_axis="Y")
    _, strokes = _gp_points(obj, 1)
    pts = obj.data.layers[0].get_frame_at(1).drawing.strokes[1].points
    r, o = np.array([p.radius for p in pts]), np.array([p.opacity for p in pts])
    _, z = CAM.world_to_screen(strokes[1])
    span = CAM.window()[1, 0] - CAM.window()[0, 0]
    u = np.linspace(0.0, 1.0, len(pts))  # the points are at equal parameter steps along the one span
    np.testing.assert_allclose(2 * r * W / (z * span), 2.0 * (1 - 0.75 * u), rtol=1e-5)
    np.testing.assert_allclose(o, 1 - 0.5 * u, atol=1e-6)


def test_a_colour_profile_imports_as_vertex_colours_along_the_stroke(bpy, tmp_path):
    import dataclasses

    from tests.test_cmd_advect_render import synthetic_result
    from vdbflow.io.result import save_result
    from vdbflow.blender.gpencil import import_result
    from vdbflow.core.strokes import linear_from_srgb

    res = synthetic_result()
    tail = res.strokes[1]
    st = dataclasses.replace(tail.style, color_profile=((0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.5, 1.0)))
    save_result(
        tmp_path / "r.npz", dataclasses.replace(res, strokes=(res.strokes[0], dataclasses.replace(tail, style=st)))
    )
    obj = import_result(tmp_path / "r.npz", meters_per_unit=1.0, up_axis="Y")
    d = obj.data.layers[0].get_frame_at(1).drawing
    cols = np.zeros(len(d.attributes["vertex_color"].data) * 4, np.float32)
    d.attributes["vertex_color"].data.foreach_get("color", cols)
    cols = cols.reshape(-1, 4)
    n0 = len(d.strokes[0].points)
    first, second = cols[:n0], cols[n0:]
    assert np.all(first[:, 3] == 0)  # the uniform stroke keeps its material's colour
    u = np.linspace(0.0, 1.0, len(second))  # the points are at equal parameter steps along the one span
    np.testing.assert_allclose(second[:, 3], 1.0)
    np.testing.assert_allclose(second[:, :3], linear_from_srgb(np.c_[1 - u, 0.5 * u, u]), atol=1e-6)


def _draw(bpy, points_list, *, cyclic=(), name="drawn", frame=5):
    gp = bpy.data.grease_pencils_v3.new(name)
    obj = bpy.data.objects.new(name, gp)
    bpy.context.scene.collection.objects.link(obj)
    mat = bpy.data.materials.new("ink")
    bpy.data.materials.create_gpencil_data(mat)
    mat.grease_pencil.color = (0.0, 0.2140, 1.0, 1.0)  # linear of sRGB (0, 0.5, 1)
    gp.materials.append(mat)
    lay = gp.layers.new("ink")
    d = lay.frames.new(frame).drawing
    d.add_strokes([len(p) for p in points_list])
    for s, pts in zip(d.strokes, points_list):
        for q, p in zip(s.points, pts):
            q.position = p
            q.radius = 0.05
            q.opacity = 0.5
    for i in cyclic:
        d.strokes[i].cyclic = True
    return obj


def test_a_drawn_layer_exports_as_a_key_frame_with_its_points_and_depths(bpy, tmp_path, rng):
    from vdbflow import read_keyframe
    from vdbflow.core.camera import Camera
    from vdbflow.blender.gpencil import export_keyframe

    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    lines = [rng.uniform(-3, 3, (n, 3)) for n in (5, 2, 7)]
    obj = _draw(bpy, lines, cyclic=(2,))
    key = export_keyframe(
        obj, tmp_path / "k.json", frame=7, camera=cam, width=640, height=426.67, meters_per_unit=1.0, up_axis="Z"
    )
    back = read_keyframe(tmp_path / "k.json")
    assert back.frame == 5.0 and (back.width, back.height) == (640, 426.67)
    assert [s.count for s in back.strokes] == [5, 2, 8]  # the cyclic one ends where it starts
    for s, k, pts in zip(back.strokes, key.strokes, lines):
        np.testing.assert_allclose(s.points, k.points)
        xyz = cam.pixel_to_world(s.points, s.depth, 640, 426.67)
        np.testing.assert_allclose(xyz[: len(pts)], pts, atol=1e-5)  # points and depths give the 3D points
        assert s.degree == 1 and s.emission is None
        np.testing.assert_allclose(s.style.color, (0.0, 0.5, 1.0), atol=2e-3)
        assert s.style.opacity == pytest.approx(0.5)
    assert back.strokes[2].closed and not back.strokes[0].closed


def test_pressure_and_strength_export_as_width_and_opacity_along_the_stroke(bpy, tmp_path):
    from vdbflow import read_keyframe
    from vdbflow.core.camera import Camera
    from vdbflow.blender.gpencil import export_keyframe

    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    pts = np.array([[-3.0, 0, 0], [0, 1, 0], [3, 0, 0]])
    obj = _draw(bpy, [pts, pts + [0, -2, 0]])
    first = obj.data.layers[0].frames[0].drawing.strokes[0]
    for q, r, o in zip(first.points, (0.06, 0.04, 0.02), (1.0, 0.6, 0.2)):
        q.radius, q.opacity = r, o
    export_keyframe(
        obj, tmp_path / "k.json", frame=5, camera=cam, width=640, height=426.67, meters_per_unit=1.0, up_axis="Z"
    )
    tapered, even = read_keyframe(tmp_path / "k.json").strokes
    # the points' radii and opacities as factors of their means, at the points' parameters (0, 0.5, 1)
    np.testing.assert_allclose(
        np.array(tapered.style.profile), [[0, 1.5, 1 / 0.6], [0.5, 1, 1], [1, 0.5, 0.2 / 0.6]], atol=1e-6
    )
    assert tapered.style.opacity == pytest.approx(0.6)
    assert even.style.profile is None  # uniform points: the uniform style, as before


def test_vertex_colours_export_as_colour_along_the_stroke(bpy, tmp_path):
    from vdbflow import read_keyframe
    from vdbflow.core.camera import Camera
    from vdbflow.blender.gpencil import export_keyframe

    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    pts = np.array([[-3.0, 0, 0], [0, 1, 0], [3, 0, 0]])
    obj = _draw(bpy, [pts, pts + [0, -2, 0]])
    d = obj.data.layers[0].frames[0].drawing
    a = d.attributes.new("vertex_color", "FLOAT_COLOR", "POINT")
    # the first stroke: red, half red over the material's blue, nothing (the material's blue); the second: none
    vc = np.array([[1, 0, 0, 1], [1, 0, 0, 0.5], [0, 0, 0, 0]] + [[0, 0, 0, 0]] * 3, np.float32)
    a.data.foreach_set("color", vc.ravel())
    export_keyframe(
        obj, tmp_path / "k.json", frame=5, camera=cam, width=640, height=426.67, meters_per_unit=1.0, up_axis="Z"
    )
    tinted, plain = read_keyframe(tmp_path / "k.json").strokes
    mat = np.array([0.0, 0.2140, 1.0])  # linear
    mixed = np.array([[1, 0, 0], 0.5 * mat + [0.5, 0, 0], mat])

    def srgb(c):
        c = np.clip(c, 0, 1)
        return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)

    cp = np.array(tinted.style.color_profile)
    np.testing.assert_allclose(cp[:, 0], [0, 0.5, 1])  # at the points' parameters
    np.testing.assert_allclose(cp[:, 1:], srgb(mixed), atol=1e-5)
    assert plain.style.color_profile is None  # one colour: the uniform style, as before
    np.testing.assert_allclose(plain.style.color, (0.0, 0.5, 1.0), atol=2e-3)


def test_colour_along_a_stroke_comes_back_from_blender(bpy, tmp_path):
    """Imported as vertex colours, exported back as the stroke's colour profile: the same colours at the
    same parameters (the points are at equal parameter steps along the one span)."""
    import dataclasses

    from tests.test_cmd_advect_render import CAM, H, W, synthetic_result
    from vdbflow import read_keyframe
    from vdbflow.blender.gpencil import export_keyframe, import_result
    from vdbflow.io.result import save_result

    res = synthetic_result()
    tail = res.strokes[1]
    cp = ((0.0, 1.0, 0.0, 0.0), (0.5, 1.0, 0.8, 0.0), (1.0, 0.0, 0.2, 1.0))
    st = dataclasses.replace(tail.style, color_profile=cp)
    save_result(
        tmp_path / "r.npz", dataclasses.replace(res, strokes=(res.strokes[0], dataclasses.replace(tail, style=st)))
    )
    obj = import_result(tmp_path / "r.npz", meters_per_unit=1.0, up_axis="Y")
    export_keyframe(obj, tmp_path / "k.json", frame=1, camera=CAM, width=W, height=H)
    ring, back = read_keyframe(tmp_path / "k.json").strokes
    assert ring.style.color_profile is None and ring.style.color == pytest.approx((1, 0, 0), abs=2e-3)
    u = np.array(back.style.color_profile)[:, 0]
    np.testing.assert_allclose(np.array(back.style.color_profile)[:, 1:], st.colors_at(u), atol=2e-3)


def test_the_scene_camera_projects_as_blender_does(bpy):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from vdbflow.blender.gpencil import scene_camera

    sc = bpy.context.scene
    sc.render.resolution_x, sc.render.resolution_y = 800, 450
    data = bpy.data.cameras.new("cam")
    data.lens, data.shift_x, data.shift_y = 35.0, 0.1, -0.05
    ob = bpy.data.objects.new("cam", data)
    sc.collection.objects.link(ob)
    ob.location = (1.0, -12.0, 3.0)
    ob.rotation_euler = (1.3, 0.0, 0.2)
    sc.camera = ob
    bpy.context.view_layer.update()
    pts = np.array([[0.0, 0.0, 0.0], [1.5, 2.0, -0.5], [-2.0, 1.0, 1.0]])  # Blender world, metres
    for mpu, up in ((1.0, "Z"), (0.1, "Y")):
        cam = scene_camera(sc, meters_per_unit=mpu, up_axis=up)
        px, depth = cam.world_to_pixel(apply(np.linalg.inv(to_blender(mpu, up)), pts), 800, 450)
        for p, q, z in zip(pts, px, depth):
            v = world_to_camera_view(sc, ob, Vector(p))  # x, y in 0..1 from the bottom left; z the depth
            np.testing.assert_allclose(q, [v.x * 800, (1 - v.y) * 450], atol=1e-3)
            assert z * mpu == pytest.approx(v.z, rel=1e-5)


def test_emitted_strokes_stay_emitted_through_blender(bpy, tmp_path):
    from _emit_scene import CAM, H, W, bobbing_cache, contrail, keyframe

    from vdbflow import advect_keyframe, read_keyframe
    from vdbflow.blender.gpencil import export_keyframe, import_result
    from vdbflow.io.result import save_result

    bobbing_cache(tmp_path / "cache")
    key = keyframe(
        tmp_path / "key.json",
        [contrail("tip", trail=0.2), contrail("back", end="end", trail=0.15), contrail("free", end=None)],
    )
    res = advect_keyframe(tmp_path / "cache", key, CAM)
    save_result(tmp_path / "r.npz", res)
    obj = import_result(tmp_path / "r.npz")  # the result file keeps each stroke's emission
    frame = int(round(res.frames[len(res.frames) // 2]))
    export_keyframe(obj, tmp_path / "k.json", frame=frame, camera=CAM, width=W, height=H)
    back = read_keyframe(tmp_path / "k.json")
    assert [s.name for s in back.strokes] == ["tip", "back", "free"]
    assert [s.emission for s in back.strokes] == [s.emission for s in res.strokes]
    assert back.strokes[1].emission.end == "end" and back.strokes[1].emission.trail == 0.15
    assert back.strokes[2].emission is None
    # a stroke drawn in Blender is emitted once its curve attribute says so
    drawing = obj.data.layers[0].get_frame_at(frame).drawing
    drawing.attributes["vdbflow_emit"].data[2].value = 1
    drawing.attributes["vdbflow_air"].data[2].value = 1
    again = export_keyframe(obj, frame=frame, camera=CAM, width=W, height=H)
    assert again.strokes[2].emission == Emission("start", None, "camera")


def test_bad_objects_and_frames_are_clear_errors(bpy, tmp_path):
    from vdbflow import BlenderError
    from vdbflow.blender.gpencil import export_keyframe

    mesh = bpy.data.objects.new("m", bpy.data.meshes.new("m"))
    with pytest.raises(BlenderError, match="'m' is not a Grease Pencil"):
        export_keyframe(mesh)
    obj = _draw(bpy, [np.zeros((3, 3)) + [0, 0, 1]])
    with pytest.raises(BlenderError, match="no drawing at or before frame 2"):
        export_keyframe(obj, frame=2)
    with pytest.raises(BlenderError, match="no layer 'x'"):
        export_keyframe(obj, layer="x")
    with pytest.raises(BlenderError, match="no camera"):
        export_keyframe(obj, frame=5)


def test_strokes_layer_and_manifest_line_up_with_the_scene_in_blenders_units(bpy, shot):
    from tests.test_stage_metrics import PICK

    d, _ = shot
    for p in ("bird.usda", "o/strokes.usda", "cache/motion.usda"):
        assert bpy.ops.wm.usd_import(filepath=str(d / p)) == {"FINISHED"}, p
    sc = bpy.context.scene
    body = bpy.data.objects["body"]
    curve = bpy.data.objects["line"]  # a NURBS Curve object, animated by a MESH_SEQUENCE_CACHE modifier
    vol = next(o for o in sc.objects if o.type == "VOLUME")
    for f in (1, 2, 3):
        sc.frame_set(f)
        verts = _world_points(bpy, body)[PICK]
        ev = curve.evaluated_get(bpy.context.evaluated_depsgraph_get())
        co = np.array([tuple(p.co)[:3] for p in ev.data.splines[0].points])
        ctrl = apply(np.array(curve.matrix_world), co)
        np.testing.assert_allclose(ctrl, verts, atol=1e-4)  # the stroke's control points on the body
        if f > 1:  # Blender reads motion.usda's substep names as another sequence: the first frame only
            continue
        ev = vol.evaluated_get(bpy.context.evaluated_depsgraph_get())
        box = apply(np.array(vol.matrix_world), np.array(ev.bound_box))
        lo, hi = box.min(axis=0), box.max(axis=0)
        assert np.all(verts >= lo - 1e-4) and np.all(verts <= hi + 1e-4), f  # inside the velocity field
        assert np.all(hi - lo < 10.0)  # metres: the bird is about 2 m across, not 10x that


def test_a_layer_advected_through_a_cache_comes_back_moved(bpy, tmp_path):
    import math

    from tests.test_cmd_advect_render import uniform_cache
    from vdbflow.blender.gpencil import advect_layer
    from vdbflow.io.result import load_result

    uniform_cache(tmp_path / "cache")  # a cube of +2 units/s along x, frames 1-4, Y up, 1 m a unit
    sc = bpy.context.scene
    sc.render.fps, sc.render.resolution_x, sc.render.resolution_y = 24, 320, 240
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    sc.collection.objects.link(cam)
    cam.location, cam.rotation_euler = (0.0, -20.0, 0.0), (math.pi / 2, 0.0, 0.0)  # vdbflow's (0, 0, 20), looking at it
    sc.camera = cam
    # a line on the cube's front face (vdbflow z = 3.25 is Blender's y = -3.25)
    obj = _draw(bpy, [np.array([[-2.0, -3.25, 0.5], [0.0, -3.25, -0.5], [2.0, -3.25, 0.5]])], frame=2)
    sc.frame_set(5)
    back = advect_layer(obj, tmp_path / "cache", frame=3, out=tmp_path / "r.npz")  # the drawing at or before 3
    assert back.type == "GREASEPENCIL" and sc.frame_current == 5
    res = load_result(tmp_path / "r.npz")
    assert res.key_time == pytest.approx(2 / 24)
    k = int(np.argmin(np.abs(res.times - res.key_time)))
    key_pts = res.strokes_at(k)[0].points
    np.testing.assert_allclose(key_pts[:, 2], 3.25, atol=1e-6)  # lifted where it was drawn, no depth guess
    for i, t in enumerate(res.times):
        np.testing.assert_allclose(res.strokes_at(i)[0].points, key_pts + [2.0 * (t - res.key_time), 0, 0], atol=1e-5)
    assert [f.frame_number for f in back.data.layers[0].frames] == [1, 2, 3, 4]

"""``vdbflow plate`` (issue 22.1): the plate, its depth image (as ``advect --depth`` reads it) and the
Inkscape template, read back after drawing; the shading of draw/shade.py and the depth of its meshes."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, Vt

from vdbflow.adapters.oiio import read_depth_exr, read_image
from vdbflow.app.plate import fastest_paths, key_template
from vdbflow.cli import main
from vdbflow.core.camera import Camera
from vdbflow.core.errors import StrokeError, VdbflowError
from vdbflow.draw.shade import shade_mesh
from vdbflow.export.motion2d import render_motion_vectors
from vdbflow.io.keyframes import read_keyframe

W, H = 64, 36
CAM = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=35, horizontal_aperture=36, vertical_aperture=20.25)
QUAD = np.array([[0, 1, 2], [0, 2, 3]])


def mesh_depth(pts, tris, cam, w, h):
    """The plate's depth image: the depth AOV of the motion-vector renderer."""
    return render_motion_vectors(pts, pts, tris, cam, cam, w, h)[1]


def _quad(z, half=2.0, tilt=0.0):
    x = np.array([-half, half, half, -half])
    y = np.array([-half, -half, half, half])
    return np.stack([x, y, z + tilt * x], axis=1)


def test_depth_is_the_nearest_surface_along_the_camera_axis():
    far, near = _quad(0.0, half=4.0), _quad(3.0, half=1.0)  # depths 10 and 7
    pts = np.concatenate([far, near])
    tris = np.concatenate([QUAD, QUAD + 4])
    d = mesh_depth(pts, tris, CAM, W, H)
    assert d.shape == (H, W) and d.dtype == np.float32
    assert d[H // 2, W // 2] == pytest.approx(7.0)  # the near quad occludes the far one
    assert d[H // 2, 10] == pytest.approx(10.0)  # only the far quad there
    assert np.isinf(d[0, 0])  # nothing at the corner
    # the order of the triangles does not matter
    np.testing.assert_array_equal(d, mesh_depth(pts, tris[::-1], CAM, W, H))


def test_depth_is_perspective_correct_on_a_tilted_plane():
    pts = _quad(0.0, half=3.0, tilt=0.8)  # z = 0.8 x: depth 10 - 0.8 x along each ray
    d = mesh_depth(pts, QUAD, CAM, W, H)
    ys, xs = np.nonzero(np.isfinite(d))
    o, dirs, _ = CAM.pixel_rays(np.stack([xs + 0.5, ys + 0.5], axis=1), W, H)
    # the ray o + s * dir meets z = 0.8 x; the planar depth is 10 - z
    s = (o[:, 2] - 0.8 * o[:, 0]) / (0.8 * dirs[:, 0] - dirs[:, 2])
    z = o[:, 2] + s * dirs[:, 2]
    np.testing.assert_allclose(d[ys, xs], 10 - z, rtol=1e-5)
    assert len(xs) > 100


def test_shading_covers_what_the_depth_covers():
    pts = _quad(0.0, half=3.0, tilt=0.8)
    rgba = shade_mesh(pts, QUAD, CAM, W, H)
    d = mesh_depth(pts, QUAD, CAM, W, H)
    inside = rgba[..., 3] > 0.99
    assert inside.sum() > 100
    assert np.isfinite(d[inside]).all() and np.all(rgba[np.isinf(d)][:, 3] < 0.99)
    # a plane facing the camera is brighter than one seen at a slant
    face = shade_mesh(_quad(0.0, half=3.0), QUAD, CAM, W, H)
    assert face[H // 2, W // 2, 0] > rgba[H // 2, W // 2, 0]


def test_fastest_paths_are_the_longest_and_spread_apart():
    t = np.linspace(0, 1, 5)[:, None, None]
    start = np.array([[0, 0, 0], [0.01, 0, 0], [2, 1, 0], [-2, -1, 0]], float)
    speed = np.array([[3, 0, 0], [3.1, 0, 0], [1, 0, 0], [0, 0, 0]], float)
    paths = start + t * speed
    # point 1 is the fastest; point 0 ends beside it and is left out; point 3 does not move
    assert fastest_paths(paths, CAM, W, H, 3).tolist() == [1, 2]


def _write_stage(path: Path, frames=(1, 5)):
    """A quad sliding along +X, 1 unit a frame, and a camera at z = 10 looking at it."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(frames[0])
    stage.SetEndTimeCode(frames[1])
    m = UsdGeom.Mesh.Define(stage, "/thing/quad")
    m.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
    pa = m.CreatePointsAttr()
    for f in range(frames[0], frames[1] + 1):
        pa.Set(Vt.Vec3fArray.FromNumpy((_quad(0.0, half=1.0) + (f - 3, 0, 0)).astype(np.float32)), f)
    cam = UsdGeom.Camera.Define(stage, "/cam")
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(20.25)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 1000))
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    stage.Save()


def test_plate_command_writes_plate_depth_and_template(tmp_path, capsys):
    _write_stage(tmp_path / "s.usda")
    out = tmp_path / "plate"
    assert main(["plate", str(tmp_path / "s.usda"), "--frame", "3", "--out", str(out), "--size", "96x54"]) == 0
    assert "key.svg" in capsys.readouterr().out
    plate, _ = read_image(out / "plate.png")
    assert plate.shape == (54, 96, 4)
    depth = read_depth_exr(out / "depth.exr")  # the reader `advect --depth` uses
    assert depth.shape == (54, 96)
    assert depth[27, 48] == pytest.approx(10.0)  # the quad at frame 3 is at the centre, 10 in front
    assert np.isinf(depth[27, 5])
    # the plate shows the quad where the depth has it (and the grey background elsewhere)
    hit = np.isfinite(depth)
    assert np.abs(plate[hit][:, :3] - plate[27, 5, :3]).max(axis=1).min() > 0.05
    assert np.allclose(plate[~hit][:, :3].mean(axis=0), 0.25, atol=0.02)
    text = (out / "key.svg").read_text()
    assert 'data-frame="3"' in text and 'viewBox="0 0 96 54"' in text
    assert re.search(r'<image[^>]*xlink:href="plate.png"', text)
    # an empty template is no drawing yet
    with pytest.raises(StrokeError, match="no strokes"):
        read_keyframe(out / "key.svg")


def test_plate_onion_skins_and_trails_add_to_the_picture(tmp_path):
    _write_stage(tmp_path / "s.usda")
    args = ["plate", str(tmp_path / "s.usda"), "--camera", "/cam", "--frame", "4", "--size", "96x54"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--onion", "2", "--trails", "2"]) == 0
    a, _ = read_image(tmp_path / "a" / "plate.png")
    b, _ = read_image(tmp_path / "b" / "plate.png")
    depth = read_depth_exr(tmp_path / "a" / "depth.exr")
    changed = np.abs(a - b).max(axis=2) > 0.02
    # the earlier frames lie to the left of the quad (it moves along +X): there the pictures differ
    ys, xs = np.nonzero(changed & np.isinf(depth))
    assert len(xs) > 20 and np.median(xs) < np.nonzero(np.isfinite(depth))[1].min()
    np.testing.assert_array_equal(read_depth_exr(tmp_path / "b" / "depth.exr"), depth)


def test_trails_of_named_prims(tmp_path, capsys):
    from vdbflow.app.plate import write_plate
    from vdbflow.adapters.usd.camera import read_usd_camera

    _write_stage(tmp_path / "s.usda")
    cam = read_usd_camera(tmp_path / "s.usda", "/cam")
    r = write_plate(tmp_path / "s.usda", cam, 4, tmp_path / "p", size=(96, 54), trails=2, trail_prims=["/thing"])
    assert len(r["trails"]) == 2  # the quad's corners are its points
    with pytest.raises(VdbflowError, match=r"--trail-prims /other: no prim matches \(the prims: /thing/quad\)"):
        write_plate(tmp_path / "s.usda", cam, 4, tmp_path / "p", trails=2, trail_prims=["/other"])


def test_plate_refuses_a_frame_outside_the_animation(tmp_path, capsys):
    _write_stage(tmp_path / "s.usda")
    assert main(["plate", str(tmp_path / "s.usda"), "--frame", "9", "--out", str(tmp_path / "p")]) == 1
    assert "s.usda: frame 9 is outside its animation (frames 1..5)" in capsys.readouterr().err
    with pytest.raises(VdbflowError, match="camera"):
        from vdbflow.cli.commands import camera_of

        camera_of(None, None)


# -- the template, drawn in and saved by Inkscape ------------------------------------------------------


def _as_inkscape_saves_it(template: str, drawing: str) -> str:
    """The template after Inkscape 1.x: its namedview filled in, the drawing layer moved by the user
    (a transform on the layer) with a path in it, and an extra hidden sketch layer."""
    out = template.replace(
        '<g id="strokes" inkscape:groupmode="layer" inkscape:label="strokes"/>',
        '<g id="strokes" inkscape:groupmode="layer" inkscape:label="strokes" transform="translate(10,-5)">'
        + drawing
        + "</g>\n"
        '  <g inkscape:groupmode="layer" id="layer3" inkscape:label="sketch" style="display:none">'
        '<path id="rough" d="M 0,0 L 50,50" style="stroke:#000"/></g>',
    )
    return out.replace(
        'inkscape:current-layer="strokes"/>',
        'inkscape:current-layer="strokes" inkscape:zoom="1.0" inkscape:cx="480" inkscape:cy="270" '
        'inkscape:window-width="1920" showgrid="false"><inkscape:page x="0" y="0" width="960" height="540" '
        'id="page1"/></sodipodi:namedview>',
    )


def test_the_template_reads_back_after_drawing_in_it(tmp_path):
    drawn = (
        '<path style="fill:none;stroke:#ff0000;stroke-width:3" d="m 100,200 c 50,-40 100,-40 150,0" '
        'id="path1" sodipodi:nodetypes="cc" inkscape:label="contrail"/>'
    )
    key = tmp_path / "key.svg"
    key.write_text(_as_inkscape_saves_it(key_template(960, 540, 13), drawn))
    (tmp_path / "plate.png").write_bytes(b"")  # the linked image is not read
    kf = read_keyframe(key, strict=True)
    assert (kf.width, kf.height, kf.frame) == (960, 540, 13)
    assert [s.name for s in kf.strokes] == ["path1"]  # no plate image, no hidden sketch
    s = kf.strokes[0]
    np.testing.assert_allclose(s.points[0], [110, 195])  # the layer's transform applied
    np.testing.assert_allclose(s.points[-1], [260, 195])
    assert s.style.width == pytest.approx(3) and s.style.color == pytest.approx((1, 0, 0))


def test_drawing_in_the_template_by_script(tmp_path):
    from vdbflow.app.plate import draw_in_template

    key = tmp_path / "key.svg"
    key.write_text(key_template(96, 54, 2))
    draw_in_template(key, [("a", [[10, 10], [40, 20], [60, 10]], "fill:none;stroke:#0f0")], transform="scale(0.5)")
    kf = read_keyframe(key)
    assert [s.name for s in kf.strokes] == ["a"] and kf.frame == 2
    np.testing.assert_allclose(kf.strokes[0].points[[0, -1]], [[5, 5], [30, 5]])
    with pytest.raises(VdbflowError, match="no empty layer"):
        draw_in_template(key, [])


def test_a_stage_is_read_once_per_process_and_version_of_its_file(tmp_path):
    from vdbflow.app import distributed
    from vdbflow.app.plate import stage_meshes, stage_read

    p = tmp_path / "s.usda"
    _write_stage(p)
    motion, camera = distributed.scene_inputs(p, ["/*"], "/cam")  # an export's chunk
    assert camera.path == "/cam" and motion.prims
    again = stage_read(str(p), prims=("/*",), camera_relative="/cam")
    assert again[0] is motion and again[1] is camera
    meshes = stage_meshes(p)  # the plate's, the view's, the occluders'
    assert stage_meshes(p) is meshes and distributed.scene_inputs(p, ["/*"])[0] is meshes
    assert stage_read(p)[0] is not meshes  # the animated prims only: a read of its own
    p.write_text(p.read_text() + "\n")  # another version of the file
    assert stage_meshes(p) is not meshes

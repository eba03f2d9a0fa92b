"""Occlusion by a stage's meshes (:func:`vdbflow.app.render.stage_occluders`): their z-buffer at each frame,
seen by the result's camera, hides what lies behind them; ``vdbflow render --occlude --stage``; without a
stage the voxels hide, as before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom, Vt

from vdbflow.adapters.oiio import read_image
from vdbflow.app.render import occlusion_tolerance, render_frames, result_occluders, stage_occluders
from vdbflow.cli import main
from vdbflow.core.camera import Camera, CameraTrack
from vdbflow.core.grid import SparseGrid
from vdbflow.core.strokes import Stroke, StrokeStyle
from vdbflow.draw.lift import DepthOccluder
from vdbflow.io.result import AdvectResult, save_result

W, H = 96, 64
FPS = 24.0
CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)


def _write_stage(path: Path, frames=(1, 3)):
    """A wall (x in -1..1, y in -4..4, at z = 0) sliding along +X one unit a frame, at x = 0 at frame 2."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetStartTimeCode(frames[0])
    stage.SetEndTimeCode(frames[1])
    m = UsdGeom.Mesh.Define(stage, "/wall")
    m.CreateFaceVertexCountsAttr(Vt.IntArray([4]))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray([0, 1, 2, 3]))
    quad = np.array([[-1, -4, 0], [1, -4, 0], [1, 4, 0], [-1, 4, 0]], np.float32)
    pa = m.CreatePointsAttr()
    for f in range(frames[0], frames[1] + 1):
        pa.Set(Vt.Vec3fArray.FromNumpy(quad + np.float32([f - 2, 0, 0])), f)
    stage.Save()
    return path


def _result(cache: str = "") -> AdvectResult:
    """Three still lines across the frame at frames 1..5: 3 units behind the wall, 3 in front, 0.3 behind."""
    style = StrokeStyle(color=(1, 0, 0), width=3, canvas_width=W)
    lines = [
        Stroke(np.array([[-6.0, y, z], [6.0, y, z]]), degree=1, style=style, name=n)
        for n, y, z in (("behind", 1.5, -3.0), ("front", -1.5, 3.0), ("just", 0.0, -0.3))
    ]
    times = np.arange(1, 6) / FPS
    xyz = np.repeat(np.concatenate([s.points for s in lines])[None], len(times), axis=0)
    track = CameraTrack([times[0], times[-1]], (CAM, CAM))
    return AdvectResult(
        tuple(lines), times, xyz, np.ones(xyz.shape[:2], bool), track, FPS, times[0], (W, H), cache=cache
    )


def _columns(cam, x_ws, z_ws=0.0):
    px, _ = cam.world_to_pixel(np.array([[x, 0.0, z_ws] for x in x_ws]), W, H)
    return px[:, 0]


def _row(y, z):
    return int(CAM.world_to_pixel(np.array([[0.0, y, z]]), W, H)[0][0, 1])


def test_the_meshes_hide_what_is_behind_them_at_each_frame(tmp_path):
    stage = _write_stage(tmp_path / "wall.usda")
    res = _result()
    occ = stage_occluders(stage, res.camera, W, H, tolerance=0.5)
    d2 = occ(2 / FPS)
    assert isinstance(d2, DepthOccluder) and d2.depth.shape == (H, W) and d2.tolerance == 0.5
    lo, hi = _columns(CAM, [-1.0, 1.0])
    cols = np.nonzero(np.isfinite(d2.depth[H // 2]))[0]
    assert abs(cols.min() - lo) <= 1 and abs(cols.max() + 1 - hi) <= 1
    np.testing.assert_allclose(d2.depth[H // 2, cols], 20.0, rtol=1e-6)  # the wall's planar depth
    # it moves with the stage: one unit right at frame 3
    assert np.isfinite(occ(3 / FPS).depth[H // 2]).argmax() > cols.min() + 3
    out = render_frames(res, out_dir=tmp_path / "frames", formats=["png"], occluders=occ)
    assert len(out["png"]) == 5
    rb, rf, rj = _row(1.5, -3.0), _row(-1.5, 3.0), _row(0.0, -0.3)
    for frame in (1, 2, 3):
        img, _ = read_image(tmp_path / "frames" / f"strokes.{frame:04d}.png")
        c = int(round(np.mean(_columns(CAM, [frame - 2.0]))))  # the wall's centre column at that frame
        assert img[rb, c, 3] == 0  # behind the wall: hidden
        assert img[rb, c + 25 if c < W // 2 else c - 25, 3] > 0.5  # beside it: drawn
        assert img[rf, c, 3] > 0.5  # in front of it: drawn
        assert img[rj, c, 3] > 0.5  # 0.3 behind its surface, within the tolerance: drawn


def test_the_depth_tolerance(tmp_path):
    stage = _write_stage(tmp_path / "wall.usda")
    res = _result()
    rj = _row(0.0, -0.3)
    c = int(round(_columns(CAM, [0.0])[0]))
    for tol, hidden in ((0.5, False), (0.1, True)):
        out = tmp_path / f"t{tol}"
        render_frames(
            res, out_dir=out, formats=["png"], occluders=stage_occluders(stage, res.camera, W, H, tolerance=tol)
        )
        img, _ = read_image(out / "strokes.0002.png")
        assert (img[rj, c, 3] == 0) == hidden
    with pytest.raises(Exception, match="tolerance"):
        stage_occluders(stage, res.camera, W, H, tolerance=-1.0)


def test_a_frame_outside_the_stages_animation_takes_its_first_or_last_pose(tmp_path):
    stage = _write_stage(tmp_path / "wall.usda", frames=(2, 3))
    occ = stage_occluders(stage, CAM, W, H, tolerance=0.5)
    last = occ(3 / FPS).depth
    first = occ(2 / FPS).depth
    assert not np.array_equal(first, last)
    np.testing.assert_array_equal(occ(5 / FPS).depth, last)  # after: held at frame 3
    np.testing.assert_array_equal(occ(1 / FPS).depth, first)  # before: held at frame 2
    np.testing.assert_array_equal(occ(-4.0).depth, first)


def test_the_default_tolerance_is_the_margin_in_the_caches_voxels(tmp_path):
    from test_cmd_advect_render import uniform_cache

    uniform_cache(tmp_path / "cache", voxel=0.25)
    assert occlusion_tolerance(_result(str(tmp_path / "cache"))) == pytest.approx(0.5)  # 2 voxel edges
    assert occlusion_tolerance(_result(), cache=str(tmp_path / "cache"), margin_voxels=3) == pytest.approx(0.75)
    assert occlusion_tolerance(_result(), tolerance=0.1) == 0.1
    with pytest.raises(Exception, match="--depth-tolerance"):
        occlusion_tolerance(_result())


def test_without_a_stage_the_voxels_hide_as_before(tmp_path):
    from test_cmd_advect_render import uniform_cache

    uniform_cache(tmp_path / "cache", voxel=0.25)
    res = _result(str(tmp_path / "cache"))
    occ = result_occluders(res)
    assert isinstance(occ(2 / FPS), SparseGrid)
    a = render_frames(res, out_dir=tmp_path / "a", formats=["png"], occluders=occ)
    b = render_frames(res, out_dir=tmp_path / "b", formats=["png"], occluders=res.occluders())
    for pa, pb in zip(a["png"], b["png"]):
        assert Path(pa).read_bytes() == Path(pb).read_bytes()
    # with the stage: the meshes, at the result's canvas
    stage = _write_stage(tmp_path / "wall.usda")
    by_mesh = result_occluders(res, stage=stage)(2 / FPS)
    assert isinstance(by_mesh, DepthOccluder) and by_mesh.depth.shape == (H, W) and by_mesh.tolerance == 0.5


def test_render_command_occludes_by_the_stage(tmp_path, capsys):
    stage = _write_stage(tmp_path / "wall.usda")
    save_result(tmp_path / "r.npz", _result())
    args = ["render", str(tmp_path / "r.npz"), "--formats", "png", "--quiet", "--occlude", "--stage", str(stage)]
    assert main([*args, "--out", str(tmp_path / "f"), "--depth-tolerance", "0.5"]) == 0, capsys.readouterr().err
    img, _ = read_image(tmp_path / "f" / "strokes.0002.png")
    c = int(round(_columns(CAM, [0.0])[0]))
    assert img[_row(1.5, -3.0), c, 3] == 0 and img[_row(-1.5, 3.0), c, 3] > 0.5
    capsys.readouterr()
    # no cache to take the default tolerance from: a clear error
    assert main([*args, "--out", str(tmp_path / "g")]) == 1
    assert "--depth-tolerance" in capsys.readouterr().err
    # --stage says what --occlude hides behind
    assert main(["render", str(tmp_path / "r.npz"), "--out", str(tmp_path / "h"), "--stage", str(stage)]) == 1
    assert "add --occlude" in capsys.readouterr().err
    assert not (tmp_path / "h").exists()


def test_view_occludes_by_its_stage(tmp_path, capsys):
    from vdbflow.app.view import display_lists

    stage = _write_stage(tmp_path / "wall.usda")
    res = _result()
    frames, lists = display_lists(res, occluders=result_occluders(res, stage=stage, tolerance=0.5))
    at2 = lists[frames.index(2.0)]
    behind = [it for it in at2 if it[0] == 0]  # stroke 0, "behind": cut in two by the wall
    assert sum(len(it[4]) for it in behind) == 2
    assert sum(len(it[4]) for it in at2 if it[0] == 1) == 1  # "front": whole
    _, plain = display_lists(res)
    assert sum(len(it[4]) for it in plain[frames.index(2.0)] if it[0] == 0) == 1
    save_result(tmp_path / "r.npz", res)
    base = ["view", str(tmp_path / "r.npz"), "--stage", str(stage), "--depth-tolerance", "0.5"]
    assert main([*base, "--out", str(tmp_path / "v1"), "--occlude"]) == 0, capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "v0")]) == 0, capsys.readouterr().err
    assert (tmp_path / "v1" / "index.html").read_text() != (tmp_path / "v0" / "index.html").read_text()


def test_a_render_size_other_than_the_canvas_hides_the_same_part(tmp_path, capsys):
    """``render --size`` twice the canvas: the same part of the line is hidden behind the wall, scaled."""
    stage = _write_stage(tmp_path / "wall.usda")
    save_result(tmp_path / "r.npz", _result())
    base = ["render", str(tmp_path / "r.npz"), "--formats", "png", "--quiet", "--occlude", "--stage", str(stage)]
    assert main([*base, "--out", str(tmp_path / "a"), "--depth-tolerance", "0.5"]) == 0
    assert main([*base, "--out", str(tmp_path / "b"), "--depth-tolerance", "0.5", "--size", f"{2 * W}x{2 * H}"]) == 0
    small, _ = read_image(tmp_path / "a" / "strokes.0002.png")
    big, _ = read_image(tmp_path / "b" / "strokes.0002.png")
    row = _row(1.5, -3.0)
    gap_small = np.nonzero(small[row, :, 3] < 0.05)[0]
    gap_big = np.nonzero(big[2 * row + 1, :, 3] < 0.05)[0]
    inner = gap_small[(gap_small > 10) & (gap_small < W - 10)]
    inner_big = gap_big[(gap_big > 20) & (gap_big < 2 * W - 20)]
    assert len(inner) > 5 and abs(2 * len(inner) - len(inner_big)) <= 4
    assert abs(2 * inner.mean() - inner_big.mean()) <= 2


def test_render_occludes_by_the_stage_the_result_was_advected_with(tmp_path, capsys):
    """A result that records its stage (``advect --stage``) is hidden behind its meshes by ``--occlude``
    alone, as with ``--stage`` named; once the stage is gone, a note and the voxels' way (no cache: an error
    naming --cache)."""
    from dataclasses import replace

    from vdbflow.app.render import occluding_stage
    from vdbflow.io.result import load_result

    stage = _write_stage(tmp_path / "wall.usda")
    save_result(tmp_path / "r.npz", replace(_result(), stage=str(stage)))
    res = load_result(tmp_path / "r.npz")
    assert res.stage == str(stage)
    assert load_result(_saved(tmp_path / "plain.npz")).stage == ""  # none recorded
    said = []
    assert occluding_stage(res, say=said.append) == str(stage)
    assert occluding_stage(res, "other.usda") == "other.usda" and occluding_stage(res, cache="c") is None
    base = ["render", "--formats", "png", "--quiet", "--occlude", "--depth-tolerance", "0.5"]
    assert main([base[0], str(tmp_path / "r.npz"), *base[1:], "--out", str(tmp_path / "a")]) == 0
    named = [*base, "--stage", str(stage)]
    assert main([named[0], str(tmp_path / "r.npz"), *named[1:], "--out", str(tmp_path / "b")]) == 0
    a = (tmp_path / "a" / "strokes.0002.png").read_bytes()
    assert a == (tmp_path / "b" / "strokes.0002.png").read_bytes()
    img, _ = read_image(tmp_path / "a" / "strokes.0002.png")
    c = int(round(_columns(CAM, [0.0])[0]))
    assert img[_row(1.5, -3.0), c, 3] == 0 and img[_row(-1.5, 3.0), c, 3] > 0.5
    capsys.readouterr()
    stage.unlink()
    assert occluding_stage(res, say=said.append) is None and "is not there" in said[-1]
    assert main([base[0], str(tmp_path / "r.npz"), *base[1:], "--out", str(tmp_path / "c")]) == 1
    cap = capsys.readouterr()
    assert "is not there" in cap.out and "--cache" in cap.err


def _saved(path):
    save_result(path, _result())
    return path

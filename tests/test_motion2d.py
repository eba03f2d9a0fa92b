"""The 2D motion-vector path: EXR motion vectors -> one-layer cache -> 2D advection."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import SequenceError, UsageError
from vdbflow.field.integrate import advect_points
from vdbflow.draw.lift import lift_strokes
from vdbflow.io.manifest import read_manifest
from vdbflow.adapters.motion_vectors import import_motion_vectors
from vdbflow.export.motion2d import PLANE_DEPTH, find_frames, motion_grid, pixel_camera
from vdbflow.adapters.oiio import write_image
from vdbflow.core.strokes import Stroke2D
from vdbflow.io.vdb import read_grid

W, H = 40, 24


def write_mv(folder, frames, dx, dy):
    for f in frames:
        mv = np.zeros((H, W, 3), np.float32)
        mv[..., 0], mv[..., 1] = dx, dy
        write_image(folder / f"mv.{f:04d}.exr", mv, channels=("R", "G", "B"), dtype="float")


def test_pixel_camera_maps_the_plane():
    cam = pixel_camera(W, H)
    xyz = cam.pixel_to_world([[0, 0], [W, H], [10.5, 3.5]], PLANE_DEPTH, W, H)
    np.testing.assert_allclose(xyz, [[0, H, 0], [W, 0, 0], [10.5, H - 3.5, 0]], atol=1e-12)


def test_motion_grid_layout():
    mv = np.zeros((H, W, 2))
    mv[2, 5] = (1.0, 2.0)
    g = motion_grid(mv, fps=24, y_down=True)
    assert g.active_voxel_count == W * H
    ijk = g.coords()
    vals = g.values()
    k = np.nonzero(np.all(ijk == [5, H - 1 - 2, 0], axis=1))[0][0]
    np.testing.assert_allclose(vals[k], [24, -48, 0])  # pixels per second, y up
    # the voxel centre is the pixel centre, in world units = pixels (y up)
    np.testing.assert_allclose(g.transform.index_to_world([5, H - 3, 0]), [5.5, H - 2.5, 0])


@pytest.mark.parametrize("shape", [(270, 480), (13, 21), (8, 8), (1, 1), (20, 5)])
@pytest.mark.parametrize("y_down", [False, True])
def test_motion_grid_is_the_grid_of_its_finite_pixels(shape, y_down):
    """The leaf atlas cut out of the image is SparseGrid.from_coords of the finite pixels, bit for bit:
    leaves in order, leaves of no finite pixel left out, the background in inactive voxels."""
    from vdbflow.core.grid import SparseGrid

    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    h, w = shape
    mv = (rng.normal(size=(h, w, 2)) * 3).astype(np.float32)
    mv[rng.random((h, w)) < 0.2] = np.nan
    mv[: min(h, 8) if h > 8 else 0] = np.inf  # the image's top: a row of leaves with no finite pixel
    g = motion_grid(mv, fps=24, scale=0.7, y_down=y_down)
    rows, cols = np.nonzero(np.all(np.isfinite(mv), axis=2))
    v = mv.astype(np.float64)[rows, cols] * (0.7 * 24.0)
    if y_down:
        v[:, 1] = -v[:, 1]
    ref = SparseGrid.from_coords(
        np.stack([cols, h - 1 - rows, np.zeros_like(rows)], axis=1),
        np.concatenate([v, np.zeros((len(v), 1))], axis=1).astype(np.float32),
        transform=g.transform,
        name="vel",
        vector_type="contravariant relative",
    )
    assert g.active_voxel_count == len(rows) and (h <= 8 or g.leaf_count < -(-w // 8) * -(-h // 8))
    for f in ("leaf_origins", "leaf_values", "leaf_masks", "background"):
        a, b = getattr(g, f), getattr(ref, f)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), f
    assert (g.value_type, g.grid_class, g.vector_type) == (ref.value_type, ref.grid_class, ref.vector_type)


def test_import_and_advect_in_2d(tmp_path):
    write_mv(tmp_path, range(1, 4), 3.0, -1.0)  # 3 px right, 1 px down per frame (y up storage: -1 = down)
    man = import_motion_vectors(str(tmp_path / "mv.%04d.exr"), tmp_path / "cache", fps=24)
    assert man.frames == (1, 3) and man.substeps == 1
    back = read_manifest(tmp_path / "cache")
    assert back.extra["image_size"] == [W, H] and len(back.samples) == 3
    g = read_grid(back.samples[0].path)
    assert g.metadata["vdbflow_frame"] == 1
    s = Stroke2D(np.array([[10.0, 10], [12, 11], [14, 10], [16, 12]]), canvas=(W, H), depth=PLANE_DEPTH, name="s")
    (lifted,) = lift_strokes([s], pixel_camera(W, H))
    np.testing.assert_allclose(lifted.points[:, 2], 0, atol=1e-12)
    out = advect_points(g, lifted.points, 1 / 24 / 4, 4, order=4, method="active")
    px, _ = pixel_camera(W, H).world_to_pixel(out, W, H)
    np.testing.assert_allclose(px, s.points + [3, 1], atol=1e-5)  # one frame later: right 3, down 1


def test_frame_patterns(tmp_path):
    write_mv(tmp_path, [1, 2, 4], 0, 0)
    assert [f for f, _ in find_frames(str(tmp_path / "mv.####.exr"))] == [1, 2, 4]
    with pytest.raises(SequenceError, match="missing"):
        import_motion_vectors(str(tmp_path / "mv.%04d.exr"), tmp_path / "c")
    with pytest.raises(UsageError, match="placeholder"):
        find_frames(str(tmp_path / "mv.exr"))
    with pytest.raises(SequenceError, match="no files match"):
        find_frames(str(tmp_path / "nope.%04d.exr"))
    (tmp_path / "odd").mkdir()
    write_image(tmp_path / "odd" / "mv.0001.exr", np.zeros((4, 4, 1)), channels=("Q",))
    with pytest.raises(SequenceError, match="no motion-vector channels"):
        import_motion_vectors(str(tmp_path / "odd" / "mv.%04d.exr"), tmp_path / "c2")


def test_import_mv_command(tmp_path, capsys):
    from vdbflow.cli import main

    write_mv(tmp_path, range(5, 7), 1.0, 0.0)
    rc = main(["import-mv", str(tmp_path / "mv.%04d.exr"), "--out", str(tmp_path / "c"), "--quiet"])
    assert rc == 0 and "wrote 2 one-layer grids (40 x 24 pixels, frames 5..6)" in capsys.readouterr().out
    assert read_manifest(tmp_path / "c").frames == (5, 6)
    rc = main(["import-mv", str(tmp_path / "x.%04d.exr"), "--out", str(tmp_path / "d")])
    assert rc == 1 and "error: no files match" in capsys.readouterr().err


def test_render_motion_vectors_of_a_moving_square(tmp_path):
    from vdbflow.core.camera import Camera
    from vdbflow.adapters.motion_vectors import read_motion_vectors, write_motion_vectors
    from vdbflow.export.motion2d import render_motion_vectors
    from vdbflow.adapters.oiio import read_depth_exr

    cam = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=12)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]])
    far = quad * 3 + [0, 0, -10]  # a bigger square behind it, moving the other way
    pts0 = np.concatenate([quad, far])
    pts1 = np.concatenate([quad + [0.2, 0, 0], far - [0.2, 0, 0]])
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    mv, z = render_motion_vectors(pts0, pts1, tris, cam, cam, 200, 120)
    px_per_unit = 200 / (10 * 20 / 50)  # at depth 10
    np.testing.assert_allclose(mv[60, 100], [0.2 * px_per_unit, 0], atol=1e-4)  # the near square wins
    assert z[60, 100] == pytest.approx(10)
    np.testing.assert_allclose(mv[60, 40], [-0.2 * px_per_unit / 2, 0], atol=1e-4)  # the far one, at depth 20
    assert z[60, 40] == pytest.approx(20)
    assert np.isinf(z[2, 2]) and np.all(mv[2, 2] == 0)
    tmp = tmp_path / "mv.0001.exr"
    write_motion_vectors(tmp, mv, z)
    np.testing.assert_allclose(read_motion_vectors(tmp), mv)
    np.testing.assert_allclose(read_depth_exr(tmp)[60, 100], 10)


def test_depth_buffer_is_the_motion_vector_renderers_depth_and_exact_when_orthographic():
    from vdbflow.core.camera import Camera
    from vdbflow.export.motion2d import depth_buffer, render_motion_vectors

    quad = np.array([[-3.0, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]])
    quad[:, 2] = 0.8 * quad[:, 0]  # a tilted plane: z = 0.8 x
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    persp = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=35, horizontal_aperture=36, vertical_aperture=20)
    np.testing.assert_array_equal(
        depth_buffer(quad, tris, persp, W, H), render_motion_vectors(quad, quad, tris, persp, persp, W, H)[1]
    )
    ortho = Camera.look_at(
        (0, 0, 10), (0, 0, 0), projection="orthographic", horizontal_aperture=100, vertical_aperture=60
    )
    d = depth_buffer(quad, tris, ortho, W, H)
    ys, xs = np.nonzero(np.isfinite(d))
    assert len(xs) > 50
    # an orthographic pixel's centre sees x = its world x; depth 10 - 0.8 x, linear in screen space
    x_ws = ortho.pixel_to_world(np.stack([xs + 0.5, ys + 0.5], axis=1), np.full(len(xs), 10.0), W, H)[:, 0]
    np.testing.assert_allclose(d[ys, xs], 10 - 0.8 * x_ws, rtol=1e-5)
    with pytest.raises(SequenceError, match="triangles"):
        depth_buffer(quad, tris + 4, persp, W, H)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_depth_buffer_cuts_a_floor_that_reaches_behind_the_camera(projection):
    """A floor under the camera that runs from far in front to behind it: cut at the near plane, its
    part in view is in the buffer at its planar depth (before, its triangles were dropped whole)."""
    from vdbflow.core.camera import Camera
    from vdbflow.export.motion2d import depth_buffer, near_clipped

    opts = dict(horizontal_aperture=36, vertical_aperture=20, focal_length=35)
    if projection == "orthographic":
        opts = dict(horizontal_aperture=200, vertical_aperture=120)
    target = (0, 2, 0) if projection == "perspective" else (0, -2, 0)  # orthographic: looking down on it
    cam = Camera.look_at((0, 2, 10), target, projection=projection, clipping_range=(0.1, 1e4), **opts)
    floor = np.array([[-50.0, 0, -100], [50, 0, -100], [50, 0, 30], [-50, 0, 30]])  # z = 30: behind the eye
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    d = depth_buffer(floor, tris, cam, W, H)
    ys, xs = np.nonzero(np.isfinite(d))
    assert len(xs) > 0.2 * W * H  # the lower part of the image sees the floor
    # each pixel's depth is where its ray meets y = 0
    if projection == "perspective":
        far = cam.pixel_to_world(np.stack([xs + 0.5, ys + 0.5], axis=1), np.ones(len(xs)), W, H)
        eye = np.array([0.0, 2, 10])
        s = eye[1] / (eye[1] - far[:, 1])  # along eye -> (depth-1 point) to y = 0: depth s
        np.testing.assert_allclose(d[ys, xs], s, rtol=1e-4)
    else:  # orthographic: depth linear in the image, positive, and equal to the floor point's
        x_ws = cam.pixel_to_world(np.stack([xs + 0.5, ys + 0.5], axis=1), d[ys, xs].astype(np.float64), W, H)
        assert np.all(d[ys, xs] > 0)
        np.testing.assert_allclose(x_ws[:, 1], 0.0, atol=1e-3 * np.abs(x_ws).max())
    # the cut itself: new vertices on the edges at depth `near`, one triangle or two per crossing
    z = 10.0 - floor[:, 2]  # planar depth along -Z from the eye at z = 10
    pts, cut = near_clipped(floor, z, tris, 0.5)
    zz = 10.0 - pts[:, 2]
    assert np.all(zz[cut] >= 0.5 - 1e-12) and len(pts) == 4 + 4 and len(cut) == 3  # a quad (2) and a triangle (1)
    assert len(near_clipped(floor, z - 1000, tris, 0.5)[1]) == 0  # all behind: nothing

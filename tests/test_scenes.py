"""The demo bird: deterministic analytic motion, its USD file, the camera hiding the far wing."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from vdbflow import scenes
from vdbflow.export.stage_usd import camera_path, stage_motion


def test_topology_and_sizes():
    m = scenes.bird_mesh()
    assert 2000 <= m.point_count <= 5000
    assert len(m.offsets) == len(scenes.PRIMS) + 1
    assert m.triangles.max() < m.point_count
    assert m.offsets[3] <= m.tail_vertex < m.offsets[4]
    p = scenes.bird_points(70.0)
    assert p.shape == (m.point_count, 3) and np.isfinite(p).all()


def test_motion_is_deterministic_and_smooth():
    a = scenes.bird_points(33.3)
    b = scenes.bird_points(33.3)
    np.testing.assert_array_equal(a, b)
    # continuous in time: a tiny step moves every vertex a tiny amount
    d = np.linalg.norm(scenes.bird_points(33.3 + 1e-4) - a, axis=1).max()
    assert d < 0.05


def test_flight_spans_about_200_units_with_fast_motion_on_every_axis():
    frames = np.arange(1, scenes.FRAMES + 1)
    centres = np.array([scenes.bird_points(f).mean(axis=0) for f in frames])
    allp = np.concatenate([scenes.bird_points(f) for f in frames[::4]])
    ext = allp.max(axis=0) - allp.min(axis=0)
    assert 170 <= ext.max() <= 230
    speed = np.abs(np.diff(centres, axis=0)) * scenes.FPS   # units / s per axis
    assert (speed.max(axis=0) > 25).all(), speed.max(axis=0)
    # it dives: the lowest point comes late and far below the start
    assert centres[:, 1].argmin() > 100 and centres[0, 1] - centres[:, 1].min() > 60
    # the wings flap: the wing tips move much faster than the body
    v = scenes.bird_velocities(60.0)
    body = v[: scenes.bird_mesh().offsets[1]]
    wing = v[scenes.bird_mesh().offsets[1]: scenes.bird_mesh().offsets[3]]
    assert np.linalg.norm(wing, axis=1).max() > 1.5 * np.linalg.norm(body, axis=1).max()


def test_banks_into_the_turn():
    # the body's up axis (from the local frame) leans away from vertical while turning
    _, rot = scenes._frame(2.0)
    assert abs(rot[:, 1] @ [0, 1, 0]) < np.cos(np.radians(5))


def test_usd_file_matches_the_analytic_motion(tmp_path):
    path = scenes.write_bird_scene(tmp_path / "bird.usda", frames=12)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 12.0)
    assert UsdGeom.Camera(stage.GetPrimAtPath(scenes.CAMERA))
    m = stage_motion(stage)
    assert m.names == scenes.PRIMS
    for f in (1.0, 7.0, 12.0):
        np.testing.assert_allclose(m.positions(f), scenes.bird_points(f), atol=2e-4 * 100)
    # between frames the Hermite spline stays close to the analytic path
    err = np.linalg.norm(m.positions(6.5) - scenes.bird_points(6.5), axis=1).max()
    assert err < 0.2
    cam = camera_path(stage, scenes.CAMERA)
    np.testing.assert_allclose(cam.matrix(5.0), scenes.camera_matrix(5.0), atol=1e-6)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _occluded(eye, targets, tri_pts):
    """For each target: does the segment eye->target hit a triangle before it? (Moller-Trumbore)."""
    a, b, c = tri_pts[:, 0], tri_pts[:, 1], tri_pts[:, 2]
    e1, e2 = b - a, c - a
    d = targets - eye                                   # (R, 3)
    p = np.cross(d[:, None, :], e2[None])               # (R, T, 3)
    det = np.einsum("rtk,tk->rt", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = eye - a                                         # (T, 3)
    u = np.einsum("tk,rtk->rt", s, p) * inv
    q = np.cross(s, e1)                                 # (T, 3)
    v = np.einsum("rk,tk->rt", d, q) * inv
    t = np.einsum("tk,tk->t", e2, q)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t < 1 - 1e-6)
    return hit.any(axis=1)


def test_camera_hides_the_far_wing_behind_the_body_for_much_of_the_clip():
    m = scenes.bird_mesh()
    body_tris = m.triangles[(m.triangles < m.offsets[1]).all(axis=1)]
    far = slice(m.offsets[2], m.offsets[3])   # the right wing; the camera is on the left
    fractions = []
    for f in range(1, scenes.FRAMES + 1, 5):  # 5 is prime to the 8-frame flap period
        p = scenes.bird_points(f)
        eye = scenes.camera_matrix(f)[:3, 3]
        # the far wing is farther from the camera than the near one
        assert np.linalg.norm(p[far] - eye, axis=1).mean() > np.linalg.norm(
            p[m.offsets[1]:m.offsets[2]] - eye, axis=1).mean()
        hidden = _occluded(eye, p[far][::3], p[body_tris])
        fractions.append(hidden.mean())
    fractions = np.array(fractions)
    # at least half of the far wing is behind the body in most sampled frames
    assert np.mean(fractions >= 0.5) >= 0.5, fractions


@pytest.mark.parametrize("bad", [0, 1])
def test_write_needs_two_frames(tmp_path, bad):
    with pytest.raises(ValueError):
        scenes.write_bird_scene(tmp_path / "b.usda", frames=bad)

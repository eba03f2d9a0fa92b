"""The demo bird in its three shots: deterministic analytic motion, its USD file, the camera hiding the far wing,
wing-tip paths a contrail can follow."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from vdbflow.app import metrics, scenes
from vdbflow.adapters.usd.stage import camera_path, stage_motion


def test_topology_and_sizes():
    m = scenes.bird_mesh()
    assert 2000 <= m.point_count <= 5000
    assert len(m.offsets) == len(scenes.PRIMS) + 1
    assert m.triangles.max() < m.point_count
    assert m.offsets[3] <= m.tail_vertex < m.offsets[4]
    p = scenes.bird_points(70.0)
    assert p.shape == (m.point_count, 3) and np.isfinite(p).all()
    # the contrails' emitters: each wing's outermost trailing corner, the tail's tip
    o = m.offsets
    assert o[1] <= m.tips["wing_l"] < o[2] <= m.tips["wing_r"] < o[3] <= m.tips["tail"] == m.tail_vertex < o[4]
    for side in ("wing_l", "wing_r"):
        a, b = (o[1], o[2]) if side == "wing_l" else (o[2], o[3])
        centre = p[: o[1]].mean(axis=0)
        assert np.argmax(np.linalg.norm(p[a:b] - centre, axis=1)) + a == m.tips[side]
    assert set(scenes.CONTRAILS.values()) == set(m.tips)


def test_the_body_has_a_head_and_a_beak_in_front():
    p = scenes.bird_points(1.0, "glide")
    o = scenes.bird_mesh().offsets
    _, rot = scenes._frame(0.0, scenes.get_shot("glide"))
    along = (p - p[: o[1]].mean(axis=0)) @ rot[:, 0]  # along the flight direction
    body = along[: o[1]]
    # the beak's tip is the foremost point of the bird, well ahead of the wings and the tail
    assert body.max() > 12.0 and body.max() > along[o[1] :].max() + 8.0
    assert along[o[3] :].min() < -12.0


def test_unknown_shot_is_a_scene_error():
    from vdbflow import VdbflowError

    with pytest.raises(VdbflowError, match="no shot 'diving'.*flap, glide, banking"):
        scenes.bird_points(1.0, "diving")


@pytest.mark.parametrize("shot", list(scenes.SHOTS))
def test_motion_is_deterministic_and_smooth(shot):
    a = scenes.bird_points(33.3, shot)
    b = scenes.bird_points(33.3, shot)
    np.testing.assert_array_equal(a, b)
    # continuous in time: a tiny step moves every vertex a tiny amount
    d = np.linalg.norm(scenes.bird_points(33.3 + 1e-4, shot) - a, axis=1).max()
    assert d < 0.05
    for other in set(scenes.SHOTS) - {shot}:
        assert not np.allclose(a, scenes.bird_points(33.3, other))


def test_banking_flight_spans_about_200_units_with_fast_motion_on_every_axis():
    frames = np.arange(1, scenes.FRAMES + 1)
    centres = np.array([scenes.bird_points(f, "banking").mean(axis=0) for f in frames])
    allp = np.concatenate([scenes.bird_points(f, "banking") for f in frames[::4]])
    ext = allp.max(axis=0) - allp.min(axis=0)
    assert 170 <= ext.max() <= 230
    speed = np.abs(np.diff(centres, axis=0)) * scenes.FPS  # units / s per axis
    assert (speed.max(axis=0) > 25).all(), speed.max(axis=0)
    # it dives: the lowest point comes late and far below the start
    assert centres[:, 1].argmin() > 100 and centres[0, 1] - centres[:, 1].min() > 60
    # the wings flap: the wing tips move much faster than the body
    v = scenes.bird_velocities(60.0, "banking")
    body = v[: scenes.bird_mesh().offsets[1]]
    wing = v[scenes.bird_mesh().offsets[1] : scenes.bird_mesh().offsets[3]]
    assert np.linalg.norm(wing, axis=1).max() > 1.5 * np.linalg.norm(body, axis=1).max()


def test_banks_into_the_turn():
    # the body's up axis (from the local frame) leans away from vertical while turning
    _, rot = scenes._frame(2.0, scenes.get_shot("banking"))
    assert abs(rot[:, 1] @ [0, 1, 0]) < np.cos(np.radians(5))


@pytest.mark.parametrize("shot", ["flap", "glide"])
def test_tracking_camera_only_translates_and_stays_orthogonal_to_the_flight(shot):
    frames = np.arange(1, scenes.FRAMES + 1, 3.0)
    mats = np.array([scenes.camera_matrix(f, shot) for f in frames])
    np.testing.assert_allclose(mats[:, :3, :3], np.broadcast_to(mats[0, :3, :3], mats[:, :3, :3].shape), atol=1e-12)
    eyes = mats[:, :3, 3]
    centres = np.array([scenes.bird_points(f, shot).mean(axis=0) for f in frames])
    flight = centres[-1] - centres[0]
    assert np.linalg.norm(flight) > 250  # it really flies (56 units/s for 6 s)
    view = -mats[0, :3, 2]
    assert abs(view @ flight / np.linalg.norm(flight)) < 0.02  # the view is orthogonal to the flight
    # relative to the camera the bird keeps moving on all three axes (weave, bob, drift in depth),
    # gently: a few units, not tens
    rel = np.einsum("fij,fi->fj", mats[:, :3, :3], centres - eyes)  # camera coordinates
    span = rel.max(axis=0) - rel.min(axis=0)
    assert (span > 2.5).all() and (span < 20).all(), span


_camera = scenes.scene_camera


def _tip_path_cusp_frames(shot, seconds):
    """Frames whose wing tips' recent screen paths (``seconds`` of them) hold a cusp (vdbflow.app.metrics)."""
    em = scenes.emitter_paths(1 - 12, scenes.FRAMES, shot, samples_per_frame=5)
    out = []
    for f in range(1, scenes.FRAMES + 1):
        cam, t = _camera(f, shot), f / scenes.FPS
        for name in ("contrail_wing_l", "contrail_wing_r"):
            times, xyz = em[name]
            keep = (times <= t) & (times >= t - seconds)
            px = cam.world_to_pixel(xyz[keep], 960, 540)[0]
            if metrics.count_cusps(px, 960):
                out.append(f)
                break
    return out


def test_flap_is_the_default_and_flaps_hard_in_the_tracking_camera():
    sh = scenes.get_shot()
    assert sh.name == scenes.DEFAULT_SHOT == "flap" and sh.flap_hz >= 2.0
    tips = scenes.bird_mesh().tips
    period = scenes.FPS / sh.flap_hz  # frames
    # every whole flap in the clip, seen through the shot's camera at each instant: each wing tip's
    # screen path spans at least 40 % of the image height
    spans = {"wing_l": [], "wing_r": []}
    for start in np.arange(1.0, scenes.FRAMES - period, period / 3):
        tcs = np.linspace(start, start + period, 33)
        for part in spans:
            px = np.array(
                [
                    _camera(t, "flap").world_to_pixel(scenes.bird_points(t, "flap")[tips[part]][None], 960, 540)[0][0]
                    for t in tcs
                ]
            )
            spans[part].append(np.ptp(px[:, 1]) / 540)
    for part, s in spans.items():
        assert min(s) >= 0.4, (part, min(s))
    # and the whole bird stays in the picture
    allpx = np.concatenate(
        [_camera(f, "flap").world_to_pixel(scenes.bird_points(f, "flap"), 960, 540)[0] for f in range(1, 145, 2)]
    )
    assert (allpx > 0).all() and (allpx[:, 0] < 960).all() and (allpx[:, 1] < 540).all()


def test_glide_wing_tips_draw_gentle_waves_and_the_banking_ones_do_not():
    assert _tip_path_cusp_frames("glide", 0.45) == []
    assert len(_tip_path_cusp_frames("banking", 0.3)) >= 10


def test_glide_wings_are_seen_at_an_angle_not_edge_on():
    m = scenes.bird_mesh()
    o = m.offsets
    tris = m.triangles[(m.triangles >= o[2]).all(axis=1) & (m.triangles < o[3]).all(axis=1)]  # the near wing
    angles = []
    for f in range(1, 25):  # more than one flap (1.25 Hz at 24 fps: 19.2 frames)
        p = scenes.bird_points(f, "glide")
        a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
        n = np.cross(b - a, c - a).sum(axis=0)
        view = scenes.camera_matrix(f, "glide")[:3, 3] - p[o[2] : o[3]].mean(axis=0)
        angles.append(np.degrees(np.arcsin(abs(n @ view) / np.linalg.norm(n) / np.linalg.norm(view))))
    angles = np.array(angles)
    # the wing plane turns through a wide range of angles to the line of sight during a flap, and is
    # broadside enough to read (> 25 degrees) for a good part of it
    assert angles.max() - angles.min() > 30 and (angles > 25).mean() > 0.3, angles.round()


def test_emitter_paths_follow_the_tips():
    em = scenes.emitter_paths(-2, 3, "banking", samples_per_frame=4)
    assert set(em) == set(scenes.CONTRAILS)
    times, xyz = em["contrail_wing_r"]
    assert len(times) == 21 and times[0] == pytest.approx(-2 / scenes.FPS)  # a result's clock: frame / fps
    np.testing.assert_allclose(xyz[9], scenes.bird_points(0.25, "banking")[scenes.bird_mesh().tips["wing_r"]])
    with pytest.raises(scenes.SceneError, match="last > first"):
        scenes.emitter_paths(3, 3)


def test_bird_motion_holds_the_analytic_positions_at_its_substeps():
    from vdbflow.export.velocity import substep_time_codes

    motion, pts = scenes.bird_motion(2, 4, 3, "banking")
    tcs = substep_time_codes(2, 4, 3)
    mesh = scenes.bird_mesh()
    assert motion.names == scenes.PRIMS and motion.fps == scenes.FPS and pts.shape == (len(tcs), mesh.offsets[-1], 3)
    np.testing.assert_array_equal(motion.offsets, mesh.offsets)
    for k in (0, len(tcs) // 2, len(tcs) - 1):
        assert np.array_equal(pts[k], scenes.bird_points(tcs[k], "banking"))
        assert np.array_equal(motion.positions(tcs[k]), pts[k])  # at a time code it holds, its own positions


@pytest.mark.parametrize("shot", list(scenes.SHOTS))
def test_usd_file_matches_the_analytic_motion(tmp_path, shot):
    path = scenes.write_bird_scene(tmp_path / "bird.usda", frames=12, shot=shot)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 12.0)
    assert UsdGeom.Camera(stage.GetPrimAtPath(scenes.CAMERA))
    m = stage_motion(stage)
    assert m.names == scenes.PRIMS
    for f in (1.0, 7.0, 12.0):
        np.testing.assert_allclose(m.positions(f), scenes.bird_points(f, shot), atol=2e-4 * 100)
    # between frames the Hermite spline stays close to the analytic path
    err = np.linalg.norm(m.positions(6.5) - scenes.bird_points(6.5, shot), axis=1).max()
    assert err < 0.2
    cam = camera_path(stage, scenes.CAMERA)
    np.testing.assert_allclose(cam.matrix(5.0), scenes.camera_matrix(5.0, shot), atol=1e-6)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _occluded(eye, targets, tri_pts):
    """For each target: does the segment eye->target hit a triangle before it? (Moller-Trumbore)."""
    a, b, c = tri_pts[:, 0], tri_pts[:, 1], tri_pts[:, 2]
    e1, e2 = b - a, c - a
    d = targets - eye  # (R, 3)
    p = np.cross(d[:, None, :], e2[None])  # (R, T, 3)
    det = np.einsum("rtk,tk->rt", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = eye - a  # (T, 3)
    u = np.einsum("tk,rtk->rt", s, p) * inv
    q = np.cross(s, e1)  # (T, 3)
    v = np.einsum("rk,tk->rt", d, q) * inv
    t = np.einsum("tk,tk->t", e2, q)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t < 1 - 1e-6)
    return hit.any(axis=1)


def _far_wing_hidden(shot, far, near, step):
    m = scenes.bird_mesh()
    body_tris = m.triangles[(m.triangles < m.offsets[1]).all(axis=1)]
    fractions = []
    for f in range(1, scenes.FRAMES + 1, step):
        p = scenes.bird_points(f, shot)
        eye = scenes.camera_matrix(f, shot)[:3, 3]
        # the far wing is farther from the camera than the near one
        assert np.linalg.norm(p[far] - eye, axis=1).mean() > np.linalg.norm(p[near] - eye, axis=1).mean()
        fractions.append(_occluded(eye, p[far][::3], p[body_tris]).mean())
    return np.array(fractions)


def test_banking_camera_hides_the_far_wing_behind_the_body_for_much_of_the_clip():
    o = scenes.bird_mesh().offsets
    # the far wing is the right one (the camera is on the left); 5 is prime to the 8-frame flap period
    fractions = _far_wing_hidden("banking", slice(o[2], o[3]), slice(o[1], o[2]), 5)
    # at least half of the far wing is behind the body in most sampled frames
    assert np.mean(fractions >= 0.5) >= 0.5, fractions


def test_glide_camera_sees_the_far_wing_pass_behind_the_body_for_part_of_the_clip():
    o = scenes.bird_mesh().offsets
    # the far wing is the left one (the camera is on the right); 7 is prime to the 19.2-frame flap period
    fractions = _far_wing_hidden("glide", slice(o[1], o[2]), slice(o[2], o[3]), 7)
    # wholly behind the body in some frames, not in most; in some, most of it is in view
    assert 0.1 <= (fractions >= 0.95).mean() <= 0.6, fractions.round(2)
    assert fractions.min() < 0.4, fractions.round(2)


@pytest.mark.parametrize("bad", [0, 1])
def test_write_needs_two_frames(tmp_path, bad):
    with pytest.raises(ValueError):
        scenes.write_bird_scene(tmp_path / "b.usda", frames=bad)

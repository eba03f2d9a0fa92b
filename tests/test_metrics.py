"""Coherence measures on synthetic curves whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vdbflow import MetricsError

from vdbflow.app import metrics
from vdbflow.core.camera import Camera, CameraTrack
from vdbflow.core.strokes import Stroke

W, H = 1000.0, 500.0


def _zigzag(n_corners: int, leg: float = 40.0, angle_deg: float = 150.0) -> np.ndarray:
    """A polyline whose direction turns by ``angle_deg`` (alternately left and right) at each of its corners."""
    pts = [np.zeros(2)]
    heading = 0.0
    for i in range(n_corners + 1):
        pts.append(pts[-1] + leg * np.array([math.cos(heading), math.sin(heading)]))
        heading += math.radians(angle_deg) * (1 if i % 2 == 0 else -1)
    return np.array(pts)


def test_length_and_resampling():
    line = np.array([[0.0, 0.0], [30.0, 40.0], [30.0, 40.0], [30.0, 50.0]])
    assert metrics.polyline_length(line) == pytest.approx(60.0)
    q = metrics.resample_polyline(line, 7.0)
    steps = np.linalg.norm(np.diff(q, axis=0), axis=1)
    # points at arc lengths 0, 7, ..., 56 and the end (60): steps of 7 except the chord across the corner at 50
    np.testing.assert_allclose(np.delete(steps, 7)[:-1], 7.0, atol=1e-9, rtol=0)
    np.testing.assert_allclose(q[7:9], [[29.4, 39.2], [30.0, 46.0]], atol=1e-9)
    assert len(q) == 10 and steps[-1] == pytest.approx(4.0)
    np.testing.assert_array_equal(q[0], line[0])
    np.testing.assert_array_equal(q[-1], line[-1])
    # non-finite points (behind the camera) are dropped, not summed
    assert metrics.polyline_length(np.array([[0.0, 0.0], [np.nan, 1.0], [3.0, 4.0]])) == pytest.approx(5.0)


def test_a_straight_line_and_a_gentle_arc_have_no_cusp():
    assert metrics.count_cusps(np.array([[10.0, 10.0], [900.0, 400.0]]), W) == 0
    a = np.linspace(0, math.pi, 400)  # a half circle of radius 100 px: 180 degrees over 314 px
    assert metrics.count_cusps(np.stack([100 * np.cos(a), 100 * np.sin(a)], axis=1), W) == 0


@pytest.mark.parametrize("n", [1, 3, 7])
def test_a_zigzag_has_one_cusp_per_corner(n):
    assert metrics.count_cusps(_zigzag(n), W) == n


def test_turns_below_the_angle_are_not_cusps_and_hairpins_are_one():
    assert metrics.count_cusps(_zigzag(5, angle_deg=110.0), W) == 0
    hairpin = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 0.5], [0.0, 0.5]])
    assert metrics.count_cusps(hairpin, W) == 1
    # a tight loop (radius 2 px: 120 degrees over ~4 px) is a cusp; a wide one (radius 50 px) is not
    a = np.linspace(0, 2 * math.pi, 400)
    for r, want in ((2.0, 1), (50.0, 0)):
        loop = np.concatenate([[[-100.0, 0.0]], np.stack([r * np.sin(a), r * (1 - np.cos(a))], axis=1), [[100.0, 0.0]]])
        assert metrics.count_cusps(loop, W) == want, r


def test_the_window_decides_what_within_means():
    # two 90-degree corners 30 px apart make a 180-degree turn over 30 px: one cusp only if the
    # window (as a fraction of the width) spans them
    u = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 30.0], [0.0, 30.0]])
    assert metrics.count_cusps(u, W) == 0  # 1 % of 1000 px = 10 px < 30 px
    assert metrics.count_cusps(u, W, window=0.04) == 1  # 40 px


def test_recent_path_is_cut_to_length_from_now_backwards():
    t = np.arange(11.0)
    x = np.stack([t * 2.0, np.zeros(11), np.zeros(11)], axis=1)  # 2 units per second along x
    p = metrics.recent_path(t, x, 7.5, 5.0)
    np.testing.assert_allclose(p[0], [15.0, 0, 0])
    np.testing.assert_allclose(p[-1], [10.0, 0, 0])
    assert metrics.polyline_length(p) == pytest.approx(5.0)
    # shorter history than asked: all of it
    assert metrics.polyline_length(metrics.recent_path(t, x, 1.0, 50.0)) == pytest.approx(2.0)
    with pytest.raises(MetricsError, match="increasing"):
        metrics.recent_path(t[::-1], x, 1.0, 1.0)


def test_recent_path_over_seconds_and_the_seconds_a_length_takes():
    t = np.arange(11.0)
    x = np.stack([t * 2.0, np.zeros(11), np.zeros(11)], axis=1)  # 2 units per second along x
    p = metrics.recent_path_seconds(t, x, 7.5, 2.25)
    np.testing.assert_allclose(p[[0, -1]], [[15.0, 0, 0], [10.5, 0, 0]])
    assert np.all(np.diff(p[:, 0]) < 0)  # newest first
    assert metrics.seconds_for_length(t, x, 7.5, 5.0) == pytest.approx(2.5)
    assert metrics.seconds_for_length(t, x, 1.0, 50.0) == pytest.approx(1.0)  # all the path there is
    with pytest.raises(MetricsError, match="increasing"):
        metrics.recent_path_seconds(t[::-1], x, 1.0, 1.0)


def test_the_symmetric_distance_does_not_pass_a_short_trail():
    path = np.stack([np.linspace(100, 800, 50), np.full(50, 250.0)], axis=1)
    short = path[:10]  # on the path, a fifth of it
    sym, c2p, p2c = metrics.symmetric_trail_distance(short, path, W)
    assert c2p == pytest.approx(0.0, abs=1e-12)
    # the path's points are on average (700 - 129) / 2 * (571 / 700) px from the short trail's end
    assert sym == p2c == pytest.approx((800 - 228.6) ** 2 / 2 / 700 / W, rel=0.02)
    assert metrics.symmetric_trail_distance(path, path, W)[0] == pytest.approx(0.0, abs=1e-12)


def test_trail_distance_of_an_offset_curve_is_the_offset():
    path = np.stack([np.linspace(100, 800, 50), np.full(50, 250.0)], axis=1)
    curve = path[5:40] + [0.0, 10.0]
    assert metrics.trail_distance(curve, path, W) == pytest.approx(10.0 / W)
    assert metrics.trail_distance(path, path, W) == pytest.approx(0.0, abs=1e-12)
    d = metrics.distance_to_polyline(np.array([[0.0, 3.0], [1000.0, 250.0]]), path)
    np.testing.assert_allclose(d, [math.hypot(100, 247), 200.0])


# -- on strokes and a camera -------------------------------------------------------------------


def _ortho_camera(x_offset: float = 0.0) -> Camera:
    """An orthographic camera looking down -Z whose film maps world x, y in [0, 1000] x [0, 500]
    to pixels one to one (y flipped), shifted by ``x_offset`` world units."""
    m = np.eye(4)
    m[:3, 3] = [500.0 + x_offset, 250.0, 100.0]
    return Camera(m, projection="orthographic", horizontal_aperture=1000.0 / 0.1, vertical_aperture=500.0 / 0.1)


def _arc(scale: float, centre=(500.0, 250.0)) -> Stroke:
    """A polyline stroke (degree 1) on a quarter circle of radius 100 in the z = 0 plane, x scaled by ``scale``."""
    a = np.linspace(0, math.pi / 2, 65)
    pts = np.stack([centre[0] + 100 * scale * np.cos(a), centre[1] + 100 * np.sin(a), np.zeros(65)], axis=1)
    return Stroke(pts, degree=1, name="arc")


def test_the_camera_helper_maps_world_to_pixels_one_to_one():
    px = metrics.stroke_polyline(
        Stroke(np.array([[0.0, 0.0, 0.0], [1000.0, 500.0, 0.0]]), degree=1), _ortho_camera(), W, H, per_span=1
    )
    np.testing.assert_allclose(px, [[0.0, 500.0], [1000.0, 0.0]], atol=1e-6)


def test_coherence_metrics_on_a_stretched_arc_and_a_trail():
    key = _arc(1.0)
    stretched = key.with_points(np.array([[500.0, 250.0, 0.0]]) + (key.points - [500.0, 250.0, 0.0]) * [2, 2, 1])
    frames = [(1.0, 0.0, [key]), (2.0, 1.0, [stretched])]
    cam = CameraTrack([0.0, 1.0], (_ortho_camera(), _ortho_camera()))
    # the emitter's path: a concentric arc 10 world units (= 10 px) inside the key arc, longer than it
    a = np.linspace(math.pi / 2 + 0.3, 0.0, 200)
    ka = np.stack([500.0 + 90 * np.cos(a), 250.0 + 90 * np.sin(a), np.zeros_like(a)], axis=1)
    em = {"arc": (np.linspace(-1.0, 0.0, len(ka)), ka)}
    m = metrics.coherence_metrics(frames, cam, (W, H), key_time=0.0, fps=1.0, emitters=em)
    assert m.names == ("arc",)
    np.testing.assert_allclose(m.arc_ratio[:, 0], [1.0, 2.0], rtol=2e-3)  # both axes x2: length x2
    assert m.cusps.sum() == 0
    # at the key frame the stroke lies 10 px outside its emitter's path (chords within 0.01 px of it);
    # the path of T seconds (as long as the key arc in 3D, on a smaller radius: a wider angle) reaches
    # past the stroke's end, so the symmetric distance is a little larger
    assert m.curve_to_path[0, 0] == pytest.approx(10.0 / W, rel=0.01)
    assert m.trail_distance[0, 0] == m.path_to_curve[0, 0] > m.curve_to_path[0, 0]
    assert m.trail_distance[0, 0] < 1.1e-2
    # T: the emitter's time back from the key along the key arc's 3D length (157.1 of its 282.7 units)
    assert m.trail_seconds[0] == pytest.approx((math.pi / 2 * 100) / (90 * (math.pi / 2 + 0.3)), rel=0.01)
    s = m.summary()
    assert s["strokes"]["arc"]["arc_ratio_max"] == pytest.approx(2.0, rel=2e-3)
    assert s["frames_with_cusps"] == 0 and s["frames"] == 2


def test_a_camera_that_moves_with_a_stroke_keeps_its_ratio_and_distance():
    key = _arc(1.0)
    moved = key.with_points(key.points + [250.0, 0.0, 0.0])
    cam = CameraTrack([0.0, 1.0], (_ortho_camera(), _ortho_camera(250.0)))
    path_t = np.array([-1.0, 0.0, 1.0])
    path_x = np.array([[350.0, 250.0, 0.0], [600.0, 250.0, 0.0], [850.0, 250.0, 0.0]])  # 250 units/s
    m = metrics.coherence_metrics(
        [(1.0, 0.0, [key]), (2.0, 1.0, [moved])], cam, (W, H), key_time=0.0, fps=1.0, emitters={"arc": (path_t, path_x)}
    )
    np.testing.assert_allclose(m.arc_ratio[:, 0], 1.0, rtol=1e-9)
    np.testing.assert_allclose(m.trail_distance[1], m.trail_distance[0], rtol=1e-9)


def test_a_zigzag_stroke_counts_its_cusps_per_frame():
    z = _zigzag(4, leg=60.0)
    zz = np.concatenate([z + [200.0, 200.0], np.zeros((len(z), 1))], axis=1)
    zig = Stroke(zz, degree=1, name="zig")
    line = Stroke(np.array([[100.0, 100.0, 0.0], [300.0, 120.0, 0.0]]), degree=1, name="zig")
    m = metrics.coherence_metrics(
        [(1.0, 0.0, [line]), (2.0, 1.0, [zig])], _ortho_camera(), (W, H), key_time=0.0, fps=1.0
    )
    assert m.cusps[:, 0].tolist() == [0, 4]
    assert np.isnan(m.trail_distance).all()
    s = m.summary()
    assert s["frames_with_cusps"] == 1 and s["cusps"] == 4 and "trail_distance_mean" not in s["strokes"]["zig"]


def test_bad_input_is_a_metrics_error():
    key = _arc(1.0)
    with pytest.raises(MetricsError, match="no frames"):
        metrics.coherence_metrics([], _ortho_camera(), (W, H), key_time=0.0, fps=1.0)
    with pytest.raises(MetricsError, match="not in the result"):
        metrics.coherence_metrics(
            [(1.0, 0.0, [key])],
            _ortho_camera(),
            (W, H),
            key_time=0.0,
            fps=1.0,
            emitters={"nope": (np.zeros(1), np.zeros((1, 3)))},
        )
    other = key.replace(name="other")
    with pytest.raises(MetricsError, match="expected"):
        metrics.coherence_metrics(
            [(1.0, 0.0, [key]), (2.0, 1.0, [other])], _ortho_camera(), (W, H), key_time=0.0, fps=1.0
        )
    with pytest.raises(MetricsError, match="width must be positive"):
        metrics.count_cusps(np.zeros((3, 2)), 0.0)
    with pytest.raises(MetricsError, match=r"shape \(M, 2\)"):
        metrics.polyline_length(np.zeros(5))


def _line_stroke(x0, x1, y, name="trail"):
    return Stroke(np.array([[x0, y, 0.0], [x1, y, 0.0]]), degree=1, name=name)


def test_an_emitted_trail_is_measured_against_its_true_path_with_its_anchor_and_goals():
    # the emitter moves along +x at 100 units/s on y = 250; the trail (emitted from its start) lies on
    # the last 2 s of that path at t = 1 and 2, but its anchor lags 30 px behind the emitter at t = 2
    et = np.linspace(-3.0, 3.0, 601)
    ex = np.stack([500.0 + 100 * et, np.full_like(et, 250.0), np.zeros_like(et)], axis=1)
    key = Stroke(np.array([[500.0, 250.0, 0.0], [300.0, 250.0, 0.0]]), degree=1, name="trail")
    at1 = key.with_points(key.points + [100.0, 0.0, 0.0])
    at2 = Stroke(np.array([[670.0, 250.0, 0.0], [500.0, 250.0, 0.0]]), degree=1, name="trail")
    frames = [(1.0, 0.0, [key]), (2.0, 1.0, [at1]), (3.0, 2.0, [at2]), (4.0, 3.0, [at2])]
    drawing = {"trail": np.array([[500.0, 250.0], [300.0, 250.0]])}
    kw = dict(key_time=0.0, fps=1.0, emitters={"trail": (et, ex)}, drawing=drawing)
    m = metrics.coherence_metrics(
        frames, _ortho_camera(), (W, H), emit={"trail": "start"}, trail_seconds={"trail": 2.0}, **kw
    )
    assert m.emit == ("start",) and m.trail_seconds[0] == 2.0
    np.testing.assert_allclose(m.anchor_drift[:, 0], [0.0, 0.0, 30.0 / W, 130.0 / W], atol=1e-9)
    np.testing.assert_allclose(m.trail_distance[:2, 0], 0.0, atol=1e-9)
    # at t = 2 the path's newest 30 px are missed: on average 30 * 15 / 200 px from the trail
    assert m.curve_to_path[2, 0] == pytest.approx(0.0, abs=1e-9)
    assert m.trail_distance[2, 0] == m.path_to_curve[2, 0] == pytest.approx(2.25 / W, rel=0.15)
    # at t = 3 both ways: 100 px of trail off the path's end, 130 px of path past the anchor
    assert m.curve_to_path[3, 0] == pytest.approx(100 * 50 / 170 / W, rel=0.05)
    assert m.trail_distance[3, 0] == pytest.approx(130 * 65 / 200 / W, rel=0.05)
    assert m.key_error_px[0] == pytest.approx(0.0, abs=1e-9)
    assert m.emitter_cusps.sum() == 0
    s = m.summary()
    e = s["strokes"]["trail"]
    assert s["emitted"] == ["trail"] and e["emitted"] and e["emit"] == "start"
    # frames more than T = 2 s from the key: only t = 3
    assert e["frames_after_trail"] == 1 and e["trail_distance_max_after"] == pytest.approx(
        m.trail_distance[3, 0], abs=1e-6
    )
    assert e["anchor_drift_max"] == pytest.approx(0.13, abs=1e-6)
    g = e["goals"]
    assert g["key_frame"] and g["cusps"] and g["arc_ratio"]
    assert not g["trail_distance_max_after"] and not s["goals_met"]
    # carried (no emit): the attached end is the one nearer the emitter at the key, here the start too
    c = metrics.coherence_metrics(frames, _ortho_camera(), (W, H), **kw)
    assert c.emit == ("",) and not c.summary()["strokes"]["trail"]["emitted"]
    np.testing.assert_allclose(c.anchor_drift, m.anchor_drift)
    # T defaults to the time the emitter takes to travel the key's 200 units: 2 s
    assert c.trail_seconds[0] == pytest.approx(2.0)
    with pytest.raises(MetricsError, match="'start' or 'end'"):
        metrics.coherence_metrics(frames, _ortho_camera(), (W, H), emit={"trail": "tip"}, **kw)


def test_goal_checks():
    base = {"frames_with_cusps": 3, "arc_ratio_min": 0.6, "arc_ratio_max": 1.9}
    assert metrics.goal_checks(base) == {
        "trail_distance_mean": None,
        "trail_distance_max_after": None,
        "cusps": False,  # no emitter: at most 2 frames
        "arc_ratio": True,
        "key_frame": None,
    }
    e = dict(
        base, emitter_frames_with_cusps=1, trail_distance_mean=0.011, trail_distance_max_after=0.02, key_error_px=0.4
    )
    g = metrics.goal_checks(e)
    assert g["cusps"] and not g["trail_distance_mean"] and g["trail_distance_max_after"] and g["key_frame"]
    assert not metrics.goal_checks(dict(base, arc_ratio_max=2.1))["arc_ratio"]

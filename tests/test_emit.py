"""Emitted strokes' trail synthesis (vdbflow.draw.emit): the key, the path beyond T, the air, continuity."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import StrokeError
from vdbflow.core.camera import Camera
from vdbflow.core.strokes import Emission, Stroke, Stroke2D
from vdbflow.draw.emit import (
    TRAIL_RANGE,
    air_for,
    default_trail,
    drawn_at_ages,
    follow_trail,
    frame_air,
    path_trail,
    screen_speed,
    trail_positions,
    wind_air,
)

KEY, T = 1.0, 0.4
TIMES = np.linspace(0.0, 2.0, 401)  # 200 samples a second


def anchor(t):
    """A flapping emitter: forward at 1 unit/s, up and down twice a second."""
    t = np.asarray(t, dtype=np.float64)
    return np.stack([t, 0.3 * np.sin(4 * np.pi * t), 0.1 * t], axis=-1)


AGES = np.linspace(0.0, 1.0, 41)
# the drawing: a straight line back from the anchor at the key, off the path
DRAWN = anchor(KEY) + np.outer(AGES, [-0.5, 0.2, 0.0])


def trail(**kw):
    return trail_positions(TIMES, anchor(TIMES), DRAWN, AGES, AGES, key_time=KEY, trail=T, **kw)


def test_the_key_is_the_drawing():
    out = trail()
    k = int(np.argmin(np.abs(TIMES - KEY)))
    np.testing.assert_allclose(out[k], DRAWN, atol=1e-12)
    # the anchor end is the anchor at every time
    np.testing.assert_allclose(out[:, 0], anchor(TIMES), atol=1e-12)


def test_beyond_T_from_the_key_the_trail_is_the_path():
    out = trail()
    far = np.abs(TIMES - KEY) > T + 1e-9
    far &= TIMES - T >= TIMES[0]  # the whole trail inside the advected span
    assert far.sum() > 100
    tau = TIMES[far, None] - AGES[None, :] * T
    np.testing.assert_allclose(out[far], anchor(tau), atol=1e-4)  # linear between 5 ms samples
    # and in between it is neither
    mid = int(np.argmin(np.abs(TIMES - (KEY + T / 2))))
    assert np.abs(out[mid] - anchor(TIMES[mid] - AGES[:, None] * T)).max() > 0.05


def test_clamped_to_the_advected_span():
    out = trail()
    # at the first time the whole trail was emitted "before" the span: it sits at the first sample
    np.testing.assert_allclose(out[0], np.broadcast_to(anchor(TIMES[0]), (len(AGES), 3)), atol=1e-12)


def test_camera_air_moves_what_was_emitted_with_the_camera():
    cam_t = np.linspace(0.0, 2.0, 5)
    mats = np.stack([np.eye(4)] * len(cam_t))
    mats[:, 0, 3] = 2.0 * cam_t  # a camera translating at 2 units/s along x
    out = trail(air=frame_air(cam_t, mats))
    i = int(np.argmin(np.abs(TIMES - (KEY + 0.6))))
    tau = TIMES[i] - AGES * T
    expect = anchor(tau) + np.outer(TIMES[i] - tau, [2.0, 0.0, 0.0])
    np.testing.assert_allclose(out[i], expect, atol=1e-4)
    # after the key the drawn part moves with the camera from the key
    j = int(np.argmin(np.abs(TIMES - (KEY + 0.1))))
    old = AGES >= 0.25 + 1e-9  # emitted before the key
    f = (KEY - (TIMES[j] - AGES[old] * T)) / T
    d = np.stack([np.interp(f, AGES, DRAWN[:, k]) for k in range(3)], axis=-1)
    np.testing.assert_allclose(out[j, old], d + [2.0 * (TIMES[j] - KEY), 0, 0], atol=1e-9)


def test_wind_drifts_the_trail():
    w = np.array([0.0, 0.0, -1.5])
    out = trail(air=wind_air(w))
    i = int(np.argmin(np.abs(TIMES - 0.5)))  # more than T before the key
    tau = TIMES[i] - AGES * T
    np.testing.assert_allclose(out[i], anchor(tau) + np.outer(TIMES[i] - tau, w), atol=1e-4)
    k = int(np.argmin(np.abs(TIMES - KEY)))
    np.testing.assert_allclose(out[k], DRAWN, atol=1e-12)  # the key is still the drawing
    assert air_for(Emission("start", air="wind=0,0,-1.5"))(np.zeros(3), 0.0, 2.0).tolist() == [0, 0, -3]


def test_the_trail_never_writes_into_what_the_air_returns():
    # an air may return an array it keeps, or a read-only one: the trail is still air's, and what the
    # air returned is unchanged (the trail writes into its own copy)
    want = trail()
    kept = []

    def keeping(xyz, tau, t):  # still air that keeps what it returns
        kept.append((np.array(xyz, dtype=np.float64), np.asarray(xyz, dtype=np.float64)))
        return kept[-1][1]

    def frozen(xyz, tau, t):  # still air returning a read-only view
        return np.broadcast_to(np.asarray(xyz, dtype=np.float64), np.shape(xyz))

    np.testing.assert_array_equal(trail(air=keeping), want)
    assert kept and all(np.array_equal(a, b) for a, b in kept)
    np.testing.assert_array_equal(trail(air=frozen), want)


@pytest.mark.parametrize("air", [None, wind_air([0.3, 0, 0])])
def test_continuous_in_time_and_along_the_trail(air):
    fine = np.linspace(0.0, 2.0, 4001)
    ages = np.linspace(0.0, 1.0, 401)
    drawn = anchor(KEY) + np.outer(ages, [-0.5, -0.6, 0.0])
    out = trail_positions(fine, anchor(fine), drawn, ages, ages, key_time=KEY, trail=T, air=air, times=fine)
    # frame to frame: no pop (the anchor moves about 4 units/s at most, so 0.002 per 0.5 ms step)
    step_t = np.linalg.norm(np.diff(out, axis=0), axis=2).max()
    # along the trail: neighbouring ages 1 ms of emission apart
    step_s = np.linalg.norm(np.diff(out, axis=1), axis=2).max()
    assert step_t < 0.01 and step_s < 0.01
    # the rule without the shifted path before the drawn tail would jump there by |d(1) - a(t_key - T)|
    assert np.linalg.norm(drawn[-1] - anchor(KEY - T)) > 0.8


def test_drawn_at_ages_from_either_end():
    pts2 = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    s2 = Stroke2D(pts2, canvas=(100, 100))
    s3 = Stroke(np.c_[pts2, np.zeros(4)])
    u, xyz, length = drawn_at_ages(s2, s3, [0.0, 0.5, 1.0], "end")
    assert length == pytest.approx(30.0)
    assert np.all(np.diff(u) < 0)  # from the last point back: the parameters decrease
    np.testing.assert_allclose(xyz[:, 0], [30.0, 15.0, 0.0], atol=1e-6)
    u, xyz, _ = drawn_at_ages(s2, s3, [0.0, 0.5, 1.0], "start")
    np.testing.assert_allclose(xyz[:, 0], [0.0, 15.0, 30.0], atol=1e-6)
    with pytest.raises(StrokeError, match="emit must be"):
        drawn_at_ages(s2, s3, [0.0], "middle")


def test_default_trail_is_length_over_speed_clamped():
    assert default_trail(100.0, 250.0)[0] == pytest.approx(0.4)
    t, why = default_trail(100.0, 10.0)
    assert t == TRAIL_RANGE[1] and "clamped" in why
    assert default_trail(1.0, 1000.0)[0] == TRAIL_RANGE[0]
    assert default_trail(50.0, 0.0)[0] == TRAIL_RANGE[1]
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=20)
    # 1 unit/s across at 10 units in front: 50/20 * 100 px/unit-of-width... measured against the camera
    px = cam.world_to_pixel(np.array([[0.0, 0, 0], [1.0, 0, 0]]), 100, 100)[0]
    assert screen_speed(cam, [0, 0, 0], [1, 0, 0], 100, 100) == pytest.approx(px[1, 0] - px[0, 0], rel=1e-6)
    assert screen_speed(cam, [0, 0, 0], [0, 0, 1], 100, 100) == pytest.approx(0.0, abs=1e-9)


def test_path_trail_is_the_time_the_anchor_took_to_travel_the_drawn_length():
    t = np.linspace(0.0, 2.0, 201)
    k = 100  # the key at 1 s
    # steady: 250 px/s, the same as the length over the speed
    steady = np.stack([250.0 * t, np.zeros_like(t)], axis=-1)
    assert path_trail(100.0, t, steady, k)[0] == pytest.approx(default_trail(100.0, 250.0)[0])
    # nearly still at the key (a wing at the top of its stroke), 1000 px/s before 0.95 s: the drawn
    # 100 px were covered in about 0.05 + (100 - 1) / 1000 s, not 100 px / 20 px/s (clamped to 2 s)
    x = np.where(t < 0.95, 1000.0 * (t - 0.95), 20.0 * (t - 0.95))
    slow = np.stack([x, np.zeros_like(t)], axis=-1)
    trail, why = path_trail(100.0, t, slow, k)
    assert trail == pytest.approx(0.05 + 99.0 / 1000.0, rel=1e-6) and "mean screen speed before the key" in why
    # the key at the first sample: the stretch after it serves
    assert path_trail(100.0, t, steady, 0)[0] == pytest.approx(0.4)
    assert "after the key" in path_trail(100.0, t, steady, 0)[1]
    # a path shorter than the drawing: its mean speed (25 px/s over 2 s: 4 s, clamped to the longest)
    short = np.stack([25.0 * t, np.zeros_like(t)], axis=-1)
    trail, why = path_trail(100.0, t, short, k)
    assert trail == TRAIL_RANGE[1] and "whole advected span" in why
    # an anchor that does not move: the longest
    assert path_trail(100.0, t, np.zeros((len(t), 2)), k)[0] == TRAIL_RANGE[1]


def test_bad_inputs():
    with pytest.raises(StrokeError, match="positive number of seconds"):
        trail_positions(TIMES, anchor(TIMES), DRAWN, AGES, AGES, key_time=KEY, trail=0.0)
    with pytest.raises(StrokeError, match="increasing times"):
        trail_positions(TIMES[::-1], anchor(TIMES), DRAWN, AGES, AGES, key_time=KEY, trail=T)
    with pytest.raises(StrokeError, match="frame's air"):
        frame_air([0.0, 1.0], np.eye(4)[None])


def slowing(t):
    """An emitter that slows from 2 to 0.4 units/s over 2 s, bobbing a little."""
    t = np.asarray(t, dtype=np.float64)
    return np.stack([2.0 * t - 0.4 * t * t, 0.01 * np.sin(6 * np.pi * t), 0.0 * t], axis=-1)


def project(xyz, ts):  # a still orthographic camera, 100 px a unit
    return 100.0 * np.asarray(xyz)[..., :2]


def test_follow_trail_keeps_the_drawn_length_of_a_slowing_emitter():
    fine = np.linspace(0.0, 2.0, 801)
    tk, tkey = 0.6, 0.3
    ages = np.linspace(0.0, 1.0, 201)
    drawn = slowing(tk - ages * tkey)  # the drawing is the emitter's path over tkey before the key
    kw = {"key_time": tk, "key_trail": tkey, "air": None, "times": fine}
    ta, xa = (
        np.concatenate([[-2.0], fine]),
        np.concatenate([[slowing(0.0) - 2.0 * np.array([2.0, 0, 0])], slowing(fine)]),
    )
    sec = follow_trail(ta, xa, drawn, ages, project=project, **kw)
    k = int(np.argmin(np.abs(fine - tk)))
    assert sec[k] == pytest.approx(tkey, abs=1e-6)  # at the key: the drawn part's duration
    assert np.abs(np.diff(sec)).max() < 0.01  # no jump from one sample to the next (2.5 ms apart)
    # at the end the emitter moves at 0.4-1.0 units/s (1.64 on average over the drawn part): the drawn
    # 0.492 units take 0.716 s (0.4 T + 0.4 T^2 = 0.492), its bobbing aside
    assert sec[-1] == pytest.approx(0.716, abs=0.02)
    out = trail_positions(ta, xa, drawn, ages, ages, trail=sec, **{k_: v for k_, v in kw.items() if k_ != "air"})
    np.testing.assert_allclose(out[k], drawn, atol=1e-12)  # the key is still the drawing
    length = np.linalg.norm(np.diff(project(out, fine), axis=1), axis=2).sum(axis=1)
    key_len = length[k]
    ok = sec < TRAIL_RANGE[1] - 1e-9
    assert ok.sum() > 700
    assert np.all(np.abs(length[ok] / key_len - 1.0) < 0.02)  # the drawn length at every time
    # with the key's duration held, the trail would shrink with the emitter's speed
    held = trail_positions(ta, xa, drawn, ages, ages, trail=tkey, key_time=tk, times=fine)
    assert np.linalg.norm(np.diff(project(held, fine), axis=1), axis=2).sum(axis=1)[-1] / key_len < 0.45
    # more than T(t) after the key the trail is the emitter's path over T(t)
    far = fine - tk > sec + 1e-9
    assert far.sum() > 100
    tau = fine[far, None] - ages[None, :] * sec[far, None]
    np.testing.assert_allclose(out[far], slowing(tau), atol=2e-4)
    # and it moves on smoothly: frame to frame no pop (the emitter moves 5 mm in a 2.5 ms step)
    assert np.linalg.norm(np.diff(out, axis=0), axis=2).max() < 0.02


def _whole_rows(ta, xa, drawn, ages, *, key_time, key_trail, project, air, times):
    """follow_trail's rule measured over the whole clamp at every time, one time at a time (no blocks)."""
    from vdbflow.draw.emit import _trail

    tk, Tk, hi = key_time, key_trail, TRAIL_RANGE[1]
    dt = min(float(np.median(np.diff(ta))), Tk / 8)
    back = np.arange(int(np.ceil(max(hi, Tk) / dt)) + 1) * dt

    def cum(t):
        tt = np.full(len(back), t)
        px = np.asarray(project(_trail(ta, xa, drawn, ages, tt - back, tt, tk, Tk, air)[None], np.array([t])))[0]
        seg = np.linalg.norm(np.diff(px[:, :2], axis=0), axis=1)
        seg[~np.isfinite(seg)] = 0.0
        return np.concatenate([[0.0], np.cumsum(seg)])

    L = float(np.interp(Tk, back, cum(tk)))
    out = []
    for t in times:
        c = cum(t)
        j = int(np.searchsorted(c, L))
        out.append(
            hi if c[-1] < L else back[j - 1] + (L - c[j - 1]) / max(c[j] - c[j - 1], 1e-300) * (back[j] - back[j - 1])
        )
    return np.clip(np.array(out), TRAIL_RANGE[0], hi)


@pytest.mark.parametrize("camera", ["numpy", "stack"])
@pytest.mark.parametrize("chunk", [256, 7])
def test_follow_trail_measured_in_blocks_is_the_whole_rows_bit_for_bit(chunk, camera):
    # each time's length is summed back from the anchor only until it reaches the drawn one, in blocks:
    # the same sums, so the same durations as measuring the whole clamp, before and after the key, in
    # moving air, for an emitter that slows (T grows past the first block) and one that stops (clamped);
    # with elementwise numpy pixels, and with the emitted strokes' own projection (a camera track's
    # CameraStack, a batched BLAS product: each block of at least 2 points per row gives a row the bits
    # the whole row's product gives it)
    from vdbflow.core.camera import CameraStack, CameraTrack, world_to_pixel_each

    fine = np.linspace(0.0, 2.0, 321)
    tk, tkey = 0.6, 0.3
    ages = np.linspace(0.0, 1.0, 201)
    drawn = slowing(tk - ages * tkey) + np.outer(ages, [0.0, 0.05, 0.0])
    air = wind_air([0.3, -0.2, 0.0])

    def numpy_px(xyz, ts):  # a camera moving with time, pixels by perspective (0.5 units a second)
        p = np.asarray(xyz) - np.array([0.0, 0.0, -5.0]) - 0.5 * np.asarray(ts)[:, None, None] * np.array([1, 0, 0])
        return 100.0 * p[..., :2] / p[..., 2:]

    track = CameraTrack(  # the same move as a camera track, sampled at the output times
        fine,
        tuple(Camera.look_at((1.0 + 0.5 * x, 0.2, 5.0), (1.0 + 0.5 * x, 0.0, 0.0), focal_length=35) for x in fine),
    )

    widths = []

    def stack_px(xyz, ts):  # app.emitting's project: the track's cameras stacked, one product per camera
        widths.append(np.shape(xyz)[1])
        return world_to_pixel_each(CameraStack.at(track, ts), xyz, 960, 540)

    persp = numpy_px if camera == "numpy" else stack_px
    stops = np.where(fine[:, None] < 1.2, slowing(fine), slowing(np.full(len(fine), 1.2)))
    for xa in (slowing(fine), stops):
        kw = {"key_time": tk, "key_trail": tkey, "project": persp, "air": air, "times": fine}
        got = follow_trail(fine, xa, drawn, ages, chunk=chunk, **kw)
        want = _whole_rows(fine, xa, drawn, ages, **kw)
        assert np.array_equal(got, want)
        assert got.max() > 2 * tkey  # the slowing emitter's trail grows past the first block
    assert got.max() == TRAIL_RANGE[1]  # the stopped one's reaches the clamp
    assert camera == "numpy" or min(widths) >= 2  # every block projects 2 points or more a row


def test_follow_trail_between_key_and_t_when_it_outgrows_the_drawn_part():
    # a trail whose duration grows faster than the time since the key: the part older than the
    # drawing is the path shifted to the drawing's tail, continuous with it along the trail
    fine = np.linspace(0.0, 2.0, 801)
    tk, tkey = 0.6, 0.3
    ages = np.linspace(0.0, 1.0, 201)
    drawn = slowing(tk - ages * tkey) + np.outer(ages, [0.0, 0.1, 0.0])  # off the path toward its tail
    sec = np.full(len(fine), tkey)
    sec[fine > tk] = tkey + 2.0 * (fine[fine > tk] - tk)  # grows 2 s a second after the key
    out = trail_positions(fine, slowing(fine), drawn, ages, ages, key_time=tk, trail=sec, key_trail=tkey, times=fine)
    assert np.linalg.norm(np.diff(out, axis=1), axis=2).max() < 0.05  # no gap along the trail
    assert np.linalg.norm(np.diff(out, axis=0), axis=2).max() < 0.05  # nor from one time to the next


def test_follow_trail_does_not_follow_a_guess_before_the_known_path():
    # before known_from the anchor's positions are a guess: the duration grows no longer there than
    # the key's or the known span, and stays continuous
    fine = np.linspace(0.0, 2.0, 801)
    tk, tkey = 0.6, 0.3
    ages = np.linspace(0.0, 1.0, 201)
    drawn = slowing(tk - ages * tkey)
    ta, xa = np.concatenate([[-2.0], fine]), np.concatenate([[[-4.0, 0, 0]], slowing(fine)])
    kw = {"key_time": tk, "key_trail": tkey, "times": fine, "project": project}
    free = follow_trail(ta, xa, drawn, ages, **kw)
    held = follow_trail(ta, xa, drawn, ages, known_from=0.0, **kw)
    assert np.all(held <= np.maximum(tkey, fine - 0.0) + 1e-12) and np.all(held <= free + 1e-12)
    assert held[int(np.argmin(np.abs(fine - tk)))] == pytest.approx(tkey, abs=1e-6)
    assert np.abs(np.diff(held)).max() < 0.01
    late = fine - free > 0.0  # where the free duration stays within the known path, the same
    np.testing.assert_array_equal(held[late & (fine > tk)], free[late & (fine > tk)])

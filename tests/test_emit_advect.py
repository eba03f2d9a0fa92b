"""Emitted strokes through the advection use case: the key, the anchor's path, the air, the result file, --emit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vdbflow import StrokeError, advect_keyframe
from vdbflow.io.result import load_result, save_result
from vdbflow.core.camera import CameraTrack
from vdbflow.core.errors import SequenceError
from vdbflow.draw.refit import Refit
from vdbflow.field.options import Integration
from vdbflow.cli import main

from _emit_scene import CAM, FPS, H, W, bobbing_cache, contrail, keyframe

KEY_T = 7 / FPS


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("emit") / "cache"
    bobbing_cache(folder)
    return folder


def px(xyz, cam=CAM):
    return cam.world_to_pixel(np.asarray(xyz).reshape(-1, 3), W, H)[0]


def curve_px(res, i, m, n=300, cam=CAM):
    s = res.strokes_at(i)[m]
    return px(s.evaluate(np.linspace(*s.domain, n)), cam)


def path_px(res, m, t, T, cam=CAM, move=None):
    """The anchor's own path over [t - T, t], projected (moved by ``move(p, tau)`` first)."""
    a = res.xyz_ws[:, res.emit_anchors[m]]
    tau = np.linspace(t - T, t, 300)
    p = np.stack([np.interp(tau, res.times, a[:, k]) for k in range(3)], axis=-1)
    return px(p if move is None else move(p, tau), cam)


def sym_dist(a, b):
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    return max(d.min(axis=1).max(), d.min(axis=0).max())


def far_from_key(res, T):
    return [i for i, t in enumerate(res.times) if abs(t - KEY_T) > T + 1e-9 and t - T >= res.times[0] - 1e-9]


@pytest.fixture(scope="module")
def result(cache, tmp_path_factory):
    key = keyframe(
        tmp_path_factory.mktemp("key") / "key.json",
        [contrail("tip"), contrail("back", end="end", trail=0.15), contrail("free", end=None)],
    )
    return advect_keyframe(cache, key, CAM), key


def test_the_key_is_the_drawing_and_far_from_it_the_path(result):
    from vdbflow.io.keyframes import read_keyframe

    res, key = result
    drawn = {s.name: s for s in read_keyframe(key).strokes}
    k = int(np.argmin(np.abs(res.times - KEY_T)))
    assert res.emit_anchors.tolist() == [res.xyz_ws.shape[1] - 2, res.xyz_ws.shape[1] - 1, -1]
    assert res.sample_counts[:2].tolist() == [0, 0] and res.sample_counts[2] >= 16
    for m, name in enumerate(("tip", "back")):
        s = res.strokes_at(k)[m]
        u = np.linspace(*s.domain, 200)
        assert np.abs(px(s.evaluate(u)) - drawn[name].evaluate(u)).max() <= 0.5  # the drawing, <= 0.5 px
        T = res.emit_trail_seconds[:, m]  # the default follows the emitter; data-trail holds
        far = [i for i in range(len(T)) if i in far_from_key(res, T[i])]
        assert len(far) >= 2  # the clip is 0.53 s; the tip's default T (0.27 s) leaves two frames beyond it
        worst = max(sym_dist(curve_px(res, i, m), path_px(res, m, res.times[i], T[i])) for i in far)
        assert worst < 0.5, (name, worst)  # the trail lies on the anchor's path, both ways
    # the default T: the time the anchor takes to travel the drawn length on screen (after the key
    # here: the clip before it is shorter than the drawing)
    T0 = res.strokes[0].emission.trail
    a = res.xyz_ws[:, res.emit_anchors[0]]
    tau = np.linspace(KEY_T, KEY_T + T0, 400)
    path = px(np.stack([np.interp(tau, res.times, a[:, c]) for c in range(3)], axis=-1))
    tip = drawn["tip"].evaluate(np.linspace(*drawn["tip"].domain, 400))
    length = np.linalg.norm(np.diff(tip, axis=0), axis=1).sum()
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() == pytest.approx(length, rel=0.02)
    assert res.strokes[1].emission.trail == 0.15
    assert "by default" in res.emit_notes[0] and "from the key frame" in res.emit_notes[1]
    assert res.emit_notes[2] == ""


def test_the_anchor_stays_on_the_emitter(result):
    from _emit_scene import centre

    res, _ = result
    a = res.xyz_ws[:, res.emit_anchors[0]]
    assert res.inside[:, res.emit_anchors[0]].all()
    np.testing.assert_allclose(a[:, :2], centre(res.times)[:, :2], atol=0.05)
    # drawn without a depth: lifted onto the cube's front face, then to the middle of the cube along its ray
    np.testing.assert_allclose(a[:, 2], 0.0, atol=1e-9)


def test_an_explicit_depth_keeps_the_anchor(cache, tmp_path):
    from _emit_scene import HALF, VOXEL

    face = 20.0 - (HALF + 0.5) * VOXEL  # the cube's front face, where the ray enters the field
    res = advect_keyframe(cache, keyframe(tmp_path / "k.json", [contrail("tip", depth=face)]), CAM)
    np.testing.assert_allclose(res.xyz_ws[:, res.emit_anchors[0], 2], (HALF + 0.5) * VOXEL, atol=1e-9)


def test_continuous_frame_to_frame(result):
    res, _ = result
    for m in (0, 1):
        steps = [sym_dist(curve_px(res, i, m), curve_px(res, i + 1, m)) for i in range(len(res.times) - 1)]
        # the anchor moves about 175 px/s, 1.8 px a substep: no step is a pop
        assert max(steps) < 4.0, (m, max(steps))


def test_emit_end_keeps_the_drawn_direction(result):
    res, _ = result
    for i in (0, len(res.times) // 2, len(res.times) - 1):
        s = res.strokes_at(i)[1]
        a, b = s.evaluate(list(s.domain))
        np.testing.assert_allclose(b, res.xyz_ws[i, res.emit_anchors[1]], atol=2e-3)  # the anchor is the end
        s = res.strokes_at(i)[0]
        np.testing.assert_allclose(s.evaluate([s.domain[0]])[0], res.xyz_ws[i, res.emit_anchors[0]], atol=2e-3)


def test_carried_strokes_are_untouched_by_emitted_ones(result, cache, tmp_path):
    res, _ = result
    alone = advect_keyframe(cache, keyframe(tmp_path / "k.json", [contrail("free", end=None)]), CAM)
    n = int(res.sample_counts[2])
    np.testing.assert_array_equal(res.xyz_ws[:, :n], alone.xyz_ws)
    for i in range(len(res.times)):
        np.testing.assert_array_equal(res.curves.curve(i, 2)[0], alone.curves.curve(i, 0)[0])


def test_carried_results_equal_the_code_before_emitted_strokes(tmp_path):
    """The arrays of tests/data/carried_before_emit.npz were written by main's advect_keyframe
    before emitted strokes existed (commit 03cdf8a), on these inputs."""
    from test_cmd_advect_render import uniform_cache

    from vdbflow import HistoryWindow
    from vdbflow.field.options import Window
    from vdbflow.io.keyframes import read_keyframe

    from conftest import DATA

    uniform_cache(tmp_path / "cache", v=(24.0, 0.0, 0.0), step=(1, 0, 0), half=4, frames=(1, 4), substeps=2)
    key = tmp_path / "key.json"
    strokes = [
        {"name": "on", "points": [[44, 30], [47, 34], [50, 30], [53, 34]], "style": {"color": [1, 0, 0], "width": 3}},
        {"name": "off", "points": [[2, 2], [4, 2], [6, 2], [8, 2]], "depth": 30},
    ]
    key.write_text(
        json.dumps(
            {"schema": "vdbflow.strokes", "version": 1, "width": 96, "height": 64, "frame": 2, "strokes": strokes}
        )
    )
    cam = CAM.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    res = advect_keyframe(tmp_path / "cache", read_keyframe(key), cam, window=Window(HistoryWindow(), 1))
    with np.load(DATA / "carried_before_emit.npz") as z:
        for k in ("times", "xyz_ws", "inside", "sample_params", "sample_counts"):
            np.testing.assert_array_equal(getattr(res, k), z[k], err_msg=k)
        c = res.curves
        for k in ("counts", "points", "weights", "knots"):
            np.testing.assert_array_equal(getattr(c, k), z["curve_" + k], err_msg=k)
    assert res.emit_anchors is None


def test_camera_air_moves_with_the_camera_and_wind_drifts(cache, tmp_path):
    t = np.linspace(0, 14 / FPS, 15)
    cams = []
    for x in t:  # a camera that tracks the emitter along x (it only translates)
        m = CAM.camera_to_world.copy()
        m[0, 3] = 6.0 * (x - KEY_T)
        cams.append(CAM.replace(camera_to_world=m))
    track = CameraTrack(t, tuple(cams))
    wind = np.array([0.0, -3.0, 0.0])
    key = keyframe(
        tmp_path / "key.json",
        [contrail("cam", air="camera", trail=0.15), contrail("wind", air="wind=0,-3,0", trail=0.15)],
    )
    res = advect_keyframe(cache, key, track, integration=Integration(frame="world"))
    T = 0.15
    far = far_from_key(res, T)
    assert len(far) >= 10
    for i in far:
        ti = res.times[i]
        cam_i = track.at(ti)
        # camera air: emitted at tau, moved since with the camera (6 units/s along x)
        moved = path_px(res, 0, ti, T, cam_i, lambda p, tau, ti=ti: p + np.outer(ti - tau, [6.0, 0, 0]))
        assert sym_dist(curve_px(res, i, 0, cam=cam_i), moved) < 0.5
        drift = path_px(res, 1, ti, T, cam_i, lambda p, tau, ti=ti: p + np.outer(ti - tau, wind))
        assert sym_dist(curve_px(res, i, 1, cam=cam_i), drift) < 0.5
        # and not the still path
        assert sym_dist(curve_px(res, i, 1, cam=cam_i), path_px(res, 1, ti, T, cam_i)) > 2.0


def test_save_load_round_trip(result, cache, tmp_path):
    res, _ = result
    p = tmp_path / "r.npz"
    save_result(p, res)
    with np.load(p, allow_pickle=False) as z:
        assert int(z["version"]) == 3 and z["emit_end"].tolist() == ["start", "end", ""]
    back = load_result(p)
    assert [s.emission for s in back.strokes] == [s.emission for s in res.strokes]
    np.testing.assert_array_equal(back.emit_anchors, res.emit_anchors)
    assert back.emit_notes == res.emit_notes
    # each trail's duration per sample: the default follows the emitter (its key value the stroke's),
    # the key frame's data-trail holds, a carried stroke has none
    sec = res.emit_trail_seconds
    np.testing.assert_array_equal(back.emit_trail_seconds, sec)
    k = int(np.argmin(np.abs(res.times - KEY_T)))
    assert sec[k, 0] == pytest.approx(res.strokes[0].emission.trail, abs=1e-6)
    assert np.all(sec[:, 1] == 0.15) and np.all(np.isnan(sec[:, 2]))
    for i in (0, 20, len(res.times) - 1):
        for a, b in zip(back.strokes_at(i), res.strokes_at(i)):
            np.testing.assert_array_equal(a.points, b.points)
    # a version 2 file (no emit_* arrays) still loads, every stroke carried
    free = tmp_path / "free.npz"
    save_result(free, advect_keyframe(cache, keyframe(tmp_path / "k.json", [contrail("free", end=None)]), CAM))
    with np.load(free, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    assert not any(k.startswith("emit_") for k in d)
    d["version"] = np.array(2)
    v2 = tmp_path / "v2.npz"
    np.savez(v2, **d)
    old = load_result(v2)
    assert old.emit_anchors is None and old.strokes[0].emission is None and old.curves is not None
    # half the emit arrays: refused, naming the file
    d = dict(np.load(p, allow_pickle=False))
    del d["emit_air"]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **d)
    with pytest.raises(Exception, match="bad.npz.*emit_air"):
        load_result(bad)


def test_result_checks_the_anchors(result):
    import dataclasses

    res, _ = result
    with pytest.raises(SequenceError, match="anchors"):
        dataclasses.replace(res, emit_anchors=np.array([0, 1, -1]))


def test_result_derives_the_anchors_from_its_strokes(result):
    """The anchors' columns are the strokes' (io.result.anchor_columns): a result made without them has
    the same as the one advect_keyframe made; a file's are checked against them (above)."""
    import dataclasses

    from vdbflow.io.result import anchor_columns

    res, _ = result
    n = res.xyz_ws.shape[1] - 2  # two emitted strokes: their anchors are the last two columns
    assert anchor_columns(res.strokes, n).tolist() == [n, n + 1, -1]
    assert anchor_columns(res.strokes[::-1], 7).tolist() == [-1, 7, 8]
    np.testing.assert_array_equal(dataclasses.replace(res, emit_anchors=None).emit_anchors, res.emit_anchors)
    carried = [s.replace(emission=None) for s in res.strokes]
    assert anchor_columns(carried, 3).tolist() == [-1, -1, -1]


def test_auto_picks_strokes_with_one_end_on_the_field(cache, tmp_path):
    from _emit_scene import centre, key_pixel

    c = key_pixel(centre(KEY_T))[0]
    on_body = {"name": "body", "points": [list(c + [-3, -3]), list(c + [-1, -3]), list(c + [1, -3]), list(c + [3, -3])]}
    off = {"name": "away", "points": [[5, 5], [15, 5], [25, 5], [35, 5]], "depth": 20}
    key = keyframe(
        tmp_path / "key.json", [contrail("tip", end=None, dx=-0.8), contrail("back", end=None, dx=-0.8), on_body, off]
    )
    # "back" drawn toward the anchor: the same points reversed
    doc = json.loads(key.read_text())
    doc["strokes"][1]["points"] = doc["strokes"][1]["points"][::-1]
    key.write_text(json.dumps(doc))
    res = advect_keyframe(cache, key, CAM, emit="auto")
    ends = [s.emission.end if s.emission else None for s in res.strokes]
    assert ends == ["start", "end", None, None]
    assert "emitted from its start" in res.emit_notes[0] and "emitted from its end" in res.emit_notes[1]
    assert res.emit_notes[2].startswith("carried: both ends") and res.emit_notes[3].startswith("carried: neither")
    none = advect_keyframe(cache, keyframe(tmp_path / "k2.json", [contrail("tip")]), CAM, emit="none")
    assert none.emit_anchors is None and none.strokes[0].emission is None


def test_auto_notes_follow_each_stroke_not_its_name(cache, tmp_path):
    """``auto``'s choice is per stroke (emitting.EmitPick: its kind and why), so strokes that share a name
    each keep their own note: one emitted, one carried."""
    from _emit_scene import centre, key_pixel

    c = key_pixel(centre(KEY_T))[0]
    on_body = {"name": "line", "points": [list(c + [-3, -3]), list(c + [-1, -3]), list(c + [1, -3]), list(c + [3, -3])]}
    key = keyframe(tmp_path / "same.json", [contrail("line", end=None, dx=-0.8), on_body])
    res = advect_keyframe(cache, key, CAM, emit="auto")
    assert [s.emission.end if s.emission else None for s in res.strokes] == ["start", None]
    assert res.emit_notes[0].startswith("emitted from its start: that end is on the moving field"), res.emit_notes
    assert "screen speed after the key)" in res.emit_notes[0] and res.emit_notes[0].endswith("(follows the emitter)")
    assert res.emit_notes[1] == "carried: both ends on the moving field", res.emit_notes


def test_auto_judges_the_ends_on_the_character_not_on_its_wake(tmp_path):
    """With a history window pre-rolled from the first frame, a contrail drawn along a fast cube's
    past path ends on the cube's wake (the velocities the window remembers): ``auto`` still picks it,
    because it judges the ends on the key's own grid (the character), not on the window."""
    from test_cmd_advect_render import uniform_cache
    from _emit_scene import SUBSTEPS, VOXEL, key_pixel
    from vdbflow.app.emitting import _on_field
    from vdbflow.field.options import Window
    from vdbflow.field.sequence import MotionSequence, start_window
    from vdbflow.field.window import HistoryWindow

    speed = 24.0  # units/s along x: the cube (half-size 0.5) passed x = -4 at 0.125 s, after frame 1

    def offset(t):
        return np.round(np.array([speed * (t - KEY_T), 0.0, 0.0]) / VOXEL).astype(np.int64)

    cache = tmp_path / "fast"
    uniform_cache(cache, v=(speed, 0.0, 0.0), frames=(1, 13), substeps=SUBSTEPS, half=2, voxel=VOXEL, step=offset)
    pts = [key_pixel([-x, 0.0, 0.0])[0].tolist() for x in (0.4, 1.6, 2.8, 4.0)]
    key = keyframe(tmp_path / "key.json", [{"name": "trail", "points": pts}])
    win = Window(history=HistoryWindow(), window_from=1)
    res = advect_keyframe(cache, key, CAM, emit="auto", window=win)
    assert res.strokes[0].emission is not None and res.strokes[0].emission.end == "start", res.emit_notes
    # the far end does lie on the window's wake: judged there, both ends would be on the field
    wake = start_window(MotionSequence.open(cache), KEY_T, window=HistoryWindow(), window_from=1 / FPS).grid
    s = res.strokes[0]
    assert _on_field(wake, s.evaluate([s.domain[0], s.domain[1]])).all()


def test_emit_errors(cache, tmp_path):
    key = keyframe(tmp_path / "key.json", [contrail("tip")])
    with pytest.raises(StrokeError, match="emit must be one of attr, auto, none"):
        advect_keyframe(cache, key, CAM, emit="some")


def test_control_points_carry_the_carried_strokes_beside_emitted_ones(result, cache, tmp_path):
    """``samples="control"`` with emitted strokes: the carried strokes are their key strokes on their
    carried control points (as a result of control points alone draws them), the emitted ones their
    trails, the same as with dense samples; through the file and the command line."""
    import dataclasses

    dense, key = result
    res = advect_keyframe(cache, key, CAM, refit=Refit(samples="control"))
    assert res.sample_params is None and res.curves is not None
    n = sum(s.count for s in res.strokes)
    assert res.points_carried() == f"{n} control points and 2 anchors" and res.emit_anchors.tolist() == [n, n + 1, -1]
    carried_only = advect_keyframe(
        cache, keyframe(tmp_path / "c.json", [contrail("free", end=None)]), CAM, refit=Refit(samples="control")
    )
    for i in range(len(res.times)):
        tip, back, free = res.strokes_at(i)
        (alone,) = carried_only.strokes_at(i)
        np.testing.assert_array_equal(free.points, alone.points)  # the carried control points, as alone
        np.testing.assert_array_equal(free.knots, alone.knots)
        for a, b in zip((tip, back), dense.strokes_at(i)[:2]):  # the trails, as with dense samples
            np.testing.assert_allclose(a.points, b.points, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(a.knots, b.knots)
    p = tmp_path / "r.npz"
    save_result(p, res)
    back = load_result(p)
    assert back.sample_params is None and back.emit_anchors.tolist() == res.emit_anchors.tolist()
    for i in (0, len(res.times) - 1):
        for a, b in zip(back.strokes_at(i), res.strokes_at(i)):
            np.testing.assert_array_equal(a.points, b.points)
    with pytest.raises(SequenceError, match="emitted strokes need their curves"):
        dataclasses.replace(res, curves=None)


def test_two_keys_with_control_points_and_an_emitted_stroke(cache, tmp_path):
    """Two keys, ``samples="control"``: the carried stroke is what a two-key result of control points
    alone draws (bit for bit), the emitted one the blend of each key's trail, as with dense samples."""
    ta, tb, T = 1 / FPS, 13 / FPS, 0.1
    ka = keyframe(tmp_path / "a.json", [_drawn_at(ta, "tip", emit="start", trail=T), _drawn_at(ta, "free")], 1)
    kb = keyframe(tmp_path / "b.json", [_drawn_at(tb, "tip", emit="start", trail=T), _drawn_at(tb, "free")], 13)
    res = advect_keyframe(cache, ka, CAM, key_b=kb, refit=Refit(samples="control"))
    dense = advect_keyframe(cache, ka, CAM, key_b=kb)
    alone = advect_keyframe(
        cache,
        keyframe(tmp_path / "c.json", [_drawn_at(ta, "free")], 1),
        CAM,
        key_b=keyframe(tmp_path / "d.json", [_drawn_at(tb, "free")], 13),
        refit=Refit(samples="control"),
    )
    assert res.sample_params is None and res.curves is not None and alone.curves is None
    for i in range(len(res.times)):
        tip, free = res.strokes_at(i)
        np.testing.assert_array_equal(free.points, alone.strokes_at(i)[0].points)
        want = dense.strokes_at(i)[0]
        np.testing.assert_allclose(tip.points, want.points, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(tip.knots, want.knots)


def test_control_points_and_emitted_strokes_on_the_command_line(cache, tmp_path, capsys):
    key = keyframe(tmp_path / "key.json", [contrail("tip"), contrail("free", end=None)])
    cam = "eye=0,0,20;target=0,0,0;focal=50;aperture=36x24;clip=0.1,1000"
    args = ["advect", str(cache), "--keyframe", str(key), "--camera", cam, "--samples", "control"]
    assert main(args + ["--out", str(tmp_path / "a.npz")]) == 0
    assert "tip: emitted (data-emit); from its start" in capsys.readouterr().out
    res = load_result(tmp_path / "a.npz")
    assert res.strokes[0].emission is not None and res.sample_params is None
    assert main(["render", str(tmp_path / "a.npz"), "--out", str(tmp_path / "o"), "--formats", "png", "--quiet"]) == 0
    assert len(list((tmp_path / "o").glob("strokes.*.png"))) == 13


def test_cli_end_to_end(cache, tmp_path, capsys):
    key = keyframe(tmp_path / "key.json", [contrail("tip", end=None, dx=-0.8), contrail("free", end=None)])
    out = tmp_path / "r.npz"
    cam = "eye=0,0,20;target=0,0,0;focal=50;aperture=36x24;clip=0.1,1000"
    rc = main(["advect", str(cache), "--keyframe", str(key), "--camera", cam, "--emit", "auto", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "tip: emitted from its start" in text and "free: carried" in text and "trail 0.2" in text
    assert "samples and 1 anchor) over" in text
    res = load_result(out)
    assert res.strokes[0].emission is not None and res.strokes[1].emission is None
    o = tmp_path / "o"
    assert main(["render", str(out), "--out", str(o), "--formats", "png,exr,svg,usd", "--quiet"]) == 0
    assert len(list(o.glob("strokes.*.png"))) == len(list(o.glob("strokes.*.exr"))) == 13
    # the emitted trail is drawn like any stroke: in every SVG frame and as a USD curve
    assert all('data-stroke="tip"' in f.read_text() for f in o.glob("strokes.*.svg"))
    assert 'BasisCurves "tip"' in (o / "strokes.usda").read_text()  # (the default --usd-curves basis)


def test_the_trails_width_opacity_and_colour_are_the_drawings_read_as_age(cache, tmp_path):
    """A drawn profile (wide, opaque and red at the anchor, thin, faint and blue at the tail) on an
    emitted trail far from the key: where the trail is the anchor's path of ``age`` seconds ago, it is
    drawn as the drawing is at that arc-length fraction from its anchor; carried along a carried stroke
    by its parameter; and it survives the result file."""
    from vdbflow.draw.emit import drawn_at_ages
    from vdbflow.draw.render import display_list
    from vdbflow.io.keyframes import read_keyframe

    prof = [[0.0, 1.0, 1.0], [1.0, 0.1, 0.2]]  # u = 0 (the anchor of emit="start") .. 1 (the tail)
    strokes = [contrail("tip"), contrail("back", end="end"), contrail("free", end=None)]
    colors = [[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 1.0]]  # red at the anchor, blue at the tail
    for d in strokes:
        d["style"] = {"color": [1, 0, 0], "width": 6, "profile": prof, "color_profile": colors}
    strokes[1]["style"]["profile"] = [[0.0, 0.1, 0.2], [1.0, 1.0, 1.0]]  # its anchor is its end, u = 1
    strokes[1]["style"]["color_profile"] = [[0.0, 0.0, 0.0, 1.0], [1.0, 1.0, 0.0, 0.0]]
    key = keyframe(tmp_path / "k.json", strokes)
    res = advect_keyframe(cache, key, CAM)
    drawn = {s.name: s for s in read_keyframe(key).strokes}
    p = tmp_path / "r.npz"
    save_result(p, res)
    back = load_result(p)
    assert [s.style for s in back.strokes] == [s.style for s in res.strokes]
    assert back.strokes[0].style.profile == tuple(tuple(n) for n in prof)
    assert back.strokes[0].style.color_profile == tuple(tuple(n) for n in colors)
    for m, name in enumerate(("tip", "back")):
        T = res.strokes[m].emission.trail
        i = far_from_key(res, T)[-1]
        t = res.times[i]
        (item,) = display_list([back.strokes_at(i)[m]], CAM, W, H, per_span=64)
        poly, ws, ops, cs = item.polylines[0], item.widths[0], item.opacities[0], item.colors[0]
        end = res.strokes[m].emission.end
        for age in (0.0, 0.5, 1.0):
            where = path_px(res, m, t - age * T, 0.0)[0]  # the anchor's position age * T ago
            j = int(np.argmin(np.linalg.norm(poly - where, axis=1)))
            assert np.linalg.norm(poly[j] - where) < 1.0
            u, _, _ = drawn_at_ages(drawn[name], res.strokes[m], [age], end)
            wf, of = drawn[name].style.factors_at(u)
            assert ws[j] == pytest.approx(6 * wf[0], abs=0.15), (name, age)
            assert ops[j] == pytest.approx(of[0], abs=0.03), (name, age)
            np.testing.assert_allclose(cs[j], [1 - age, 0, age], atol=0.03, err_msg=f"{name} at age {age}")
        assert ws.max() == pytest.approx(6, abs=0.1) and ws.min() == pytest.approx(0.6, abs=0.1)
    # the carried stroke: by its samples' parameter, its start wide and its end thin wherever it goes
    (item,) = display_list([back.strokes_at(len(res.times) - 1)[2]], CAM, W, H, per_span=64)
    assert item.widths[0][0] == pytest.approx(6) and item.widths[0][-1] == pytest.approx(0.6)


def _drawn_at(t, name, **emit):
    """A contrail drawn behind the cube where it is at time ``t`` (4 points, emitted from its start)."""
    from _emit_scene import centre, key_pixel

    a = key_pixel(centre(t), t)[0]
    pts = [a, a + [-12, -6], a + [-24, -4], a + [-36, 2]]
    return {
        "name": name,
        "points": [list(map(float, p)) for p in pts],
        "style": {"color": [1, 0, 0], "width": 2},
        **emit,
    }


def test_two_keys_each_the_drawing_at_its_key_and_the_path_between(cache, tmp_path):
    """Two keys (frames 1 and 13): an emitted stroke is each key's single-key trail blended by the
    in-betweening weight, so it is drawing A at key A, drawing B at key B, and the anchor's path
    more than T from both."""
    from vdbflow.io.keyframes import read_keyframe

    ta, tb, T = 1 / FPS, 13 / FPS, 0.1
    ka = keyframe(tmp_path / "a.json", [_drawn_at(ta, "tip", emit="start", trail=T), _drawn_at(ta, "free")], 1)
    kb = keyframe(tmp_path / "b.json", [_drawn_at(tb, "tip", emit="start", trail=T), _drawn_at(tb, "free")], 13)
    res = advect_keyframe(cache, ka, CAM, key_b=kb)
    assert res.emit_anchors.tolist() == [res.xyz_ws.shape[1] - 1, -1] and res.strokes[0].emission.trail == T
    assert "key A's trail 0.1 s (from the key frame)" in res.emit_notes[0]
    for t, key in ((ta, ka), (tb, kb)):
        i = int(np.argmin(np.abs(res.times - t)))
        drawn = read_keyframe(key).strokes[0]
        s = res.strokes_at(i)[0]
        u = np.linspace(*s.domain, 200)
        assert np.abs(px(s.evaluate(u)) - drawn.evaluate(u)).max() <= 0.5  # the drawing at its key
    between = [i for i, t in enumerate(res.times) if t - T > ta + 1e-9 and t < tb - T - 1e-9]
    assert len(between) >= 20
    worst = max(sym_dist(curve_px(res, i, 0), path_px(res, 0, res.times[i], T)) for i in between)
    assert worst < 0.5, worst  # the anchor's path, both ways
    # no pop: frame to frame, as smooth as each key's own single-key trail with the same T (whose
    # transition from the drawing to the path over T is the documented one), plus the blend's small share

    def steps(r):
        return [sym_dist(curve_px(r, i, 0), curve_px(r, i + 1, 0)) for i in range(len(r.times) - 1)]

    single = max(max(steps(advect_keyframe(cache, k, CAM, frames=(1, 13)))) for k in (ka, kb))
    assert max(steps(res)) < single + 0.25, (max(steps(res)), single)  # measured 5.00 against 4.96
    # the anchor stays on the emitter all the way
    from _emit_scene import centre

    np.testing.assert_allclose(res.xyz_ws[:, res.emit_anchors[0], :2], centre(res.times)[:, :2], atol=0.05)
    # keys that disagree on the attached end are refused; auto needs a single key
    bad = keyframe(tmp_path / "c.json", [_drawn_at(tb, "tip", emit="end"), _drawn_at(tb, "free")], 13)
    with pytest.raises(StrokeError, match="emitted from its end, key A's is emitted from its start"):
        advect_keyframe(cache, ka, CAM, key_b=bad)
    plain = keyframe(tmp_path / "d.json", [_drawn_at(ta, "tip"), _drawn_at(ta, "free")], 1)
    with pytest.raises(StrokeError, match="emitted from its start, key A's is carried"):
        advect_keyframe(cache, plain, CAM, key_b=kb)
    with pytest.raises(StrokeError, match="single key"):
        advect_keyframe(cache, ka, CAM, key_b=kb, emit="auto")


def test_the_camera_stack_is_made_once_per_camera_and_times():
    """The emitted strokes' camera stack (app.emitting._cameras_at) is kept per camera, weakly: the same
    stack for the same camera and times, a new one for other times, the entry gone with the camera;
    a caller's camera that cannot be held weakly gets a stack made each call."""
    import gc
    import weakref

    from vdbflow.app.emitting import _CAMERA_STACKS, _cameras_at
    from vdbflow.core.camera import CameraStack

    t = np.linspace(0, 14 / FPS, 15)
    cams = []
    for x in t:  # a camera moving along x
        m = CAM.camera_to_world.copy()
        m[0, 3] = 6.0 * (x - KEY_T)
        cams.append(CAM.replace(camera_to_world=m))
    track = CameraTrack(t, tuple(cams))
    a = _cameras_at(track, t)
    assert _cameras_at(track, t) is a
    assert np.array_equal(a.world_to_camera, CameraStack.at(track, t).world_to_camera)
    b = _cameras_at(track, t[1:])  # other times: a new stack, kept in their place
    assert b is not a and len(b) == len(t) - 1 and _cameras_at(track, t[1:]) is b
    assert np.array_equal(b.world_to_camera, a.world_to_camera[1:])
    gc.collect()  # the entries of cameras earlier tests let go, gone first: n counts live ones
    n, held = len(_CAMERA_STACKS), weakref.ref(track)
    del track, cams
    gc.collect()
    assert held() is None and len(_CAMERA_STACKS) == n - 1  # the entry does not keep its camera

    class Slotted:  # a duck-typed camera without __weakref__
        __slots__ = ("cam",)

        def __init__(self, cam):
            self.cam = cam

        def at(self, time):
            return self.cam

    s = Slotted(CAM)
    x, y = _cameras_at(s, t), _cameras_at(s, t)
    assert x is not y and len(x) == len(t) and np.array_equal(x.world_to_camera, y.world_to_camera)

"""Which surface along its ray an emitted stroke's anchor takes (vdbflow.app.emitting.choose_anchors): the one whose
recent path matches the drawing, when a nearer moving part hides the emitter at the key."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vdbflow import advect_keyframe
from vdbflow.app.emitting import extended_back, onto_recent_path, recent_screen_path

from _emit_scene import CAM, FPS, H, VOXEL, W

KEY_FRAME = 7
KEY_T = KEY_FRAME / FPS
SPEED, AMP, FREQ = 6.0, 1.0, 2.0
BODY_Z, TIP_Z = 4.0, -4.0  # depths 16 and 24 from the camera at z = 20
BODY_HALF, TIP_HALF = 4, 2  # voxels


def body(t):
    t = np.asarray(t, dtype=np.float64)
    return np.stack([SPEED * (t - KEY_T), np.zeros_like(t), np.full_like(t, BODY_Z)], axis=-1)


def tip(t):
    """The emitter: straight behind the body's centre at the key, bobbing up and down as it goes."""
    t = np.asarray(t, dtype=np.float64)
    w = 2 * np.pi * FREQ
    return np.stack([SPEED * (t - KEY_T), AMP * np.sin(w * (t - KEY_T)), np.full_like(t, TIP_Z)], axis=-1)


def tip_velocity(t):
    w = 2 * np.pi * FREQ
    return np.array([SPEED, AMP * w * np.cos(w * (t - KEY_T)), 0.0])


def two_part_cache(folder, frames=(1, 13), substeps=4):
    """Every grid: a body cube (velocity along x) in front of a smaller bobbing tip cube, at whole voxels."""
    from test_cmd_advect_render import cubes_cache

    def at(path):
        return lambda n, t: np.round(path(t) / VOXEL).astype(np.int64)

    parts = [(BODY_HALF, at(body), lambda t: [SPEED, 0.0, 0.0]), (TIP_HALF, at(tip), tip_velocity)]
    return cubes_cache(folder, parts, frames=frames, substeps=substeps, voxel=VOXEL, prims="/body,/tip")


def px(xyz):
    return CAM.world_to_pixel(np.atleast_2d(xyz), W, H)[0]


def drawn_behind(path, seconds=0.2, n=7, **extra):
    """A plain stroke along ``path``'s projection over the last ``seconds`` before the key, from the emitter."""
    pts = px(path(np.linspace(KEY_T, KEY_T - seconds, n)))
    return {"points": [list(map(float, p)) for p in pts], "emit": "start", "style": {"width": 2}, **extra}


def key(tmp_path, strokes, name="key.json"):
    doc = {"schema": "vdbflow.strokes", "version": 2, "width": W, "height": H, "frame": KEY_FRAME}
    doc["strokes"] = strokes
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def depth_of(xyz):
    return 20.0 - np.asarray(xyz)[..., 2]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hidden") / "cache"
    two_part_cache(folder)
    return folder


CORNER = np.array([0.8, 0.8, 0.0])  # on the body, where no ray goes on to the tip


def carried():
    return {"name": "line", "points": [[90, 60], [96, 62], [102, 60], [108, 62]], "style": {"width": 2}}


@pytest.fixture(scope="module")
def result(cache, tmp_path_factory):
    d = tmp_path_factory.mktemp("k")
    strokes = [
        dict(drawn_behind(tip), name="hidden"),
        dict(drawn_behind(lambda t: body(t) + CORNER), name="front"),
        carried(),
    ]
    return advect_keyframe(cache, key(d, strokes), CAM)


def test_a_hidden_emitter_gets_its_own_depth(result):
    res = result
    a = res.xyz_ws[:, res.emit_anchors[0]]
    # the lift puts the anchor on the body (depth 16); its drawing is the tip's path: it goes to the tip (24)
    assert abs(depth_of(res.strokes[0].points[0]) - 24.0) < VOXEL
    np.testing.assert_allclose(a, tip(res.times), atol=0.1)
    note = res.emit_notes[0]
    assert "anchor at depth 24" in note and "2 surfaces" in note, note
    # the drawn points, lifted first onto the body in front (or its depth, off the field), are on the tip's
    # recent path: they are what it left behind
    np.testing.assert_allclose(depth_of(res.strokes[0].points), 24.0, atol=VOXEL)
    # the key still projects onto the drawing
    s = res.strokes_at(int(np.argmin(np.abs(res.times - KEY_T))))[0]
    np.testing.assert_allclose(px(s.evaluate([s.domain[0]]))[0], drawn_behind(tip)["points"][0], atol=1e-6)


def test_an_unhidden_emitter_keeps_the_front_surface(result):
    res = result
    a = res.xyz_ws[:, res.emit_anchors[1]]
    assert abs(depth_of(res.strokes[1].points[0]) - 16.0) < VOXEL  # the middle of the body along its ray
    np.testing.assert_allclose(a[:, :2], (body(res.times) + CORNER)[:, :2], atol=0.1)
    assert "depth" not in res.emit_notes[1]  # one surface: nothing to choose
    np.testing.assert_allclose(depth_of(res.strokes[1].points), 16.0, atol=VOXEL)  # on the body's path


def test_an_explicit_depth_is_kept(cache, tmp_path):
    res = advect_keyframe(cache, key(tmp_path, [dict(drawn_behind(tip), name="hidden", depth=16.0)]), CAM)
    np.testing.assert_allclose(depth_of(res.xyz_ws[:, res.emit_anchors[0]]), 16.0, atol=1e-9)


def test_a_depth_image_of_the_front_surface_does_not_hide_the_emitter(cache, tmp_path):
    """A plate's depth image holds only the nearest surface: the body in front of the tip.  The hidden
    emitter still gets its own depth; an unhidden one keeps the image's depth exactly, its drawing too."""
    from vdbflow.draw.lift import Lift

    front = 16.0 - BODY_HALF * VOXEL  # the body's near face, where the camera's rays meet it
    image = np.full((H, W), front)
    strokes = [dict(drawn_behind(tip), name="hidden"), dict(drawn_behind(lambda t: body(t) + CORNER), name="front")]
    res = advect_keyframe(cache, key(tmp_path, strokes), CAM, lift=Lift(depth=image))
    assert abs(depth_of(res.strokes[0].points[0]) - 24.0) < VOXEL
    np.testing.assert_allclose(res.xyz_ws[:, res.emit_anchors[0]], tip(res.times), atol=0.1)
    assert "anchor at depth 24" in res.emit_notes[0], res.emit_notes[0]
    np.testing.assert_allclose(depth_of(res.strokes[1].points), front, atol=1e-9)
    assert "depth" not in res.emit_notes[1]  # its own surface is the image's: nothing else along the ray


def test_the_key_at_the_first_sample_traces_the_candidates_back(cache, tmp_path):
    """Advected forward only from the key (frames=(7, 13)): the candidates are traced back alone."""
    res = advect_keyframe(cache, key(tmp_path, [dict(drawn_behind(tip), name="hidden")]), CAM, frames=(7, 13))
    assert res.times[0] == pytest.approx(KEY_T)
    np.testing.assert_allclose(res.xyz_ws[:, res.emit_anchors[0]], tip(res.times), atol=0.1)
    assert res.xyz_ws.shape[1] == 1  # only the anchor: the candidate that lost is not in the result


def test_carried_strokes_are_bit_for_bit_unchanged(result, cache, tmp_path):
    alone = advect_keyframe(cache, key(tmp_path, [carried()], "alone.json"), CAM)
    n = int(result.sample_counts[2])
    np.testing.assert_array_equal(result.xyz_ws[:, :n], alone.xyz_ws)
    np.testing.assert_array_equal(result.inside[:, :n], alone.inside)
    for i in range(len(result.times)):
        for a, b in zip(result.curves.curve(i, 2), alone.curves.curve(i, 0)):
            np.testing.assert_array_equal(a, b)
    assert result.xyz_ws.shape[1] == n + 2  # the samples and the two anchors, no candidates left over


def test_recent_screen_path_is_the_stretch_back_from_the_key():
    path = np.stack([np.arange(10.0), np.zeros(10)], axis=1)  # 1 px a sample, the key at sample 7
    got = recent_screen_path(path, 7, 2.5)
    np.testing.assert_allclose(got, [[7, 0], [6, 0], [5, 0], [4.5, 0]])
    np.testing.assert_allclose(recent_screen_path(path, 2, 10.0), [[2, 0], [1, 0], [0, 0]])  # all there is


def test_extended_back_continues_the_first_step():
    t = np.array([1.0, 1.5, 2.0])
    a = np.array([[0.0, 0, 0], [1.0, 2, 0], [3.0, 3, 0]])
    tt, aa = extended_back(t, a, 0.25)
    np.testing.assert_allclose(tt, [0.75, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(aa, [[-0.5, -1, 0], *a])
    assert extended_back(t[:1], a[:1], 0.25)[0].shape == (1,)


def test_a_trail_at_the_first_sample_is_not_a_point(tmp_path_factory):
    """The first sample is more than T before the key and the cache has nothing before it: the trail is
    what the anchor emitted on its first step's line, as long as the emitter's speed makes it."""
    from _emit_scene import bobbing_cache, contrail, keyframe

    folder = tmp_path_factory.mktemp("bob") / "cache"
    bobbing_cache(folder)
    res = advect_keyframe(folder, keyframe(tmp_path_factory.mktemp("k") / "k.json", [contrail("tip", trail=0.15)]), CAM)
    assert res.times[0] < KEY_T - 0.15
    k = int(np.argmin(np.abs(res.times - KEY_T)))
    curves = [res.strokes_at(i)[0] for i in (0, k)]
    length = [
        np.linalg.norm(np.diff(px(s.evaluate(np.linspace(*s.domain, 200))), axis=0), axis=1).sum() for s in curves
    ]
    assert length[0] > 0.5 * length[1], length


def test_onto_recent_path_keeps_the_pixels_and_the_anchor():
    from vdbflow.core.strokes import Emission, Stroke2D
    from vdbflow.draw.lift import lift_strokes

    s2 = Stroke2D(np.array([[96.0, 64], [80, 60], [64, 62], [48, 64]]), canvas=(W, H), emission=Emission("start"))
    (s,) = lift_strokes([s2], CAM, fallback_depth=10.0)
    stretch = np.array([[96.0, 64, 10], [72, 61, 14], [48, 64, 18]])  # pixels and depth, the key first
    out = onto_recent_path(s, s2, CAM, stretch)
    np.testing.assert_allclose(depth_of(out.points), [10, 14, 14, 18])
    np.testing.assert_array_equal(out.points[0], s.points[0])
    u = np.linspace(*s2.domain, 50)
    np.testing.assert_allclose(px(out.evaluate(u)), s2.evaluate(u), atol=1e-9)  # the key is still the drawing


def test_auto_judges_the_rest_behind_the_part_in_front(cache, tmp_path):
    # a plain trail drawn behind the hidden emitter: at the nearest surface most of it lies on the body
    # in front, but at the emitter's own depth it is off the field: --emit auto emits it from that end
    s = dict(drawn_behind(tip, seconds=0.4), name="hidden")
    del s["emit"]
    res = advect_keyframe(cache, key(tmp_path, [s, carried()]), CAM, emit="auto")
    note = res.emit_notes[0]
    assert res.strokes[0].emission is not None and res.strokes[0].emission.end == "start", note
    assert (
        "at depth 24, the middle of a run" in note
        and "at the nearest surface 97% of the rest lies on the field" in note
    )
    assert "anchor at depth 24" in note  # and its anchor takes the emitter's depth
    assert res.strokes[1].emission is None and res.emit_notes[1].startswith("carried: both ends")


def band_cache(folder, frames=(1, 13), substeps=4):
    """Every grid: the bobbing tip cube, and ahead of it (+x) a cube of the band the export puts around a
    part, moving with the tip but holding the body's velocity only (no bob)."""
    from test_cmd_advect_render import cubes_cache

    def at(path, dx=0):
        return lambda n, t: np.round(path(t) / VOXEL).astype(np.int64) + [dx, 0, 0]

    parts = [(TIP_HALF, at(tip), tip_velocity), (2, at(tip, 5), lambda t: [SPEED, 0.0, 0.0])]
    return cubes_cache(folder, parts, frames=frames, substeps=substeps, voxel=VOXEL, prims="/tip")


@pytest.fixture(scope="module")
def banded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("band") / "cache"
    band_cache(folder)
    return folder


def drawn_past_the_tip():
    """The tip's recent path drawn with its end 11 px past the tip's centre (4 px past its cube), on the band."""
    s = dict(drawn_behind(tip), name="past")
    s["points"][0] = list(map(float, px(tip(KEY_T) + [4 * VOXEL, 0.0, 0.0])[0]))
    return s


def test_an_end_drawn_beside_the_tip_takes_a_candidate_on_the_tip(banded, tmp_path, monkeypatch):
    """The drawn end lies on the band ahead of the moving tip: a candidate on a ray beside it, on the tip,
    has the drawing's recent path, and the anchor follows the tip; on its own ray it rides the band."""
    from vdbflow.app import emitting

    res = advect_keyframe(banded, key(tmp_path, [drawn_past_the_tip()]), CAM)
    a = res.xyz_ws[:, res.emit_anchors[0]]
    off = a - tip(res.times)
    assert np.abs(off[:, :2]).max() < 2.5 * TIP_HALF * VOXEL  # on the tip's cube throughout
    assert np.ptp(off, axis=0).max() < 0.1  # and moving with it
    note = res.emit_notes[0]
    assert "px from the drawn end" in note and "candidates on rays through pixels 3-9 px around" in note, note
    # the key is still the drawing: the anchor's control point is on the drawn end's ray
    s = res.strokes_at(int(np.argmin(np.abs(res.times - KEY_T))))[0]
    np.testing.assert_allclose(px(s.evaluate([s.domain[0]]))[0], drawn_past_the_tip()["points"][0], atol=1e-6)
    assert res.xyz_ws.shape[1] == 1  # the candidates that lost are not in the result

    monkeypatch.setattr(emitting, "RING_PX", ())
    alone = advect_keyframe(banded, key(tmp_path, [drawn_past_the_tip()], "own_ray.json"), CAM)
    off = alone.xyz_ws[:, alone.emit_anchors[0]] - tip(alone.times)
    assert np.ptp(off, axis=0).max() > 0.5  # on its own ray only the anchor rides the band, not the tip


def test_a_key_drawn_on_the_emitter_is_bit_for_bit_that_of_its_own_ray(result, cache, tmp_path, monkeypatch):
    """The candidates beside the drawn end do not change a key whose ends are drawn on their emitters."""
    from vdbflow.app import emitting

    monkeypatch.setattr(emitting, "RING_PX", ())
    strokes = [dict(drawn_behind(tip), name="hidden"), dict(drawn_behind(lambda t: body(t) + CORNER), name="front")]
    alone = advect_keyframe(cache, key(tmp_path, [*strokes, carried()], "own.json"), CAM)
    np.testing.assert_array_equal(result.xyz_ws, alone.xyz_ws)
    for i in range(len(result.times)):
        for m in range(3):
            for a, b in zip(result.curves.curve(i, m), alone.curves.curve(i, m)):
                np.testing.assert_array_equal(a, b)
    assert result.emit_notes == alone.emit_notes


def test_anchor_candidates_carry_their_points_and_candidate_points_gathers_them():
    # a ray through two cubes, one behind the other: the lifted anchor on the front one, a candidate in the
    # middle of each, more on rays beside the drawn end; their world points are computed once, with them
    # (each ring candidate's as one row: to rounding what one batch of them all gives, an ulp or so)
    from vdbflow.app.emitting import anchor_candidates, candidate_points
    from vdbflow.core.camera import Camera
    from vdbflow.core.grid import SparseGrid
    from vdbflow.core.strokes import Emission, Stroke, Stroke2D, StrokeStyle
    from vdbflow.core.transform import Transform

    r = np.arange(-3, 4)
    cube = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    ijk = np.concatenate([cube, cube + [0, 0, -12]])
    grid = SparseGrid.from_coords(ijk, np.zeros((len(ijk), 3), np.float32), transform=Transform.uniform(0.5), name="v")
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=20)
    drawn = np.array([[50.0, 50.0], [65.0, 50.0], [80.0, 50.0], [95.0, 50.0]])
    s2 = Stroke2D(drawn, canvas=(100, 100), style=StrokeStyle())
    lifted = Stroke(cam.pixel_to_world(drawn, np.full(4, 8.25), 100, 100), emission=Emission("start"))
    carried = Stroke(lifted.points)
    c = anchor_candidates([lifted, carried, lifted], [s2, s2, s2], cam, grid, voxel_size=0.5)
    assert c[1] is None and len(c[0]) > 3 and c[0].ring.any() and not c[0].ring[:3].any()
    np.testing.assert_allclose(c[0].depths[:3], [8.25, 10.0, 16.0])  # the front surface, the cubes' middles
    want = cam.pixel_to_world(c[0].pixels, c[0].depths, 100, 100)
    np.testing.assert_allclose(c[0].points, want, rtol=0, atol=1e-14)  # to rounding (the points are ~10)
    got = candidate_points(c)
    assert np.array_equal(got, np.concatenate([c[0].points[1:], c[2].points[1:]]))
    assert candidate_points([None]).shape == (0, 3)

"""``--emit auto`` on strokes with both ends on the field (vdbflow.app.emitting.settle_ends): a trail whose old
end crosses another part on screen is emitted from the end whose recent path is the drawing, either way it
was drawn; an arc whose ends both sit on a part and whose ends' paths are not the drawing stays carried."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vdbflow import advect_keyframe
from vdbflow.app.emitting import EmitPick, settle_ends

from _emit_scene import CAM, FPS, H, VOXEL, W

KEY_FRAME = 7
KEY_T = KEY_FRAME / FPS
SPEED, AMP, FREQ = 6.0, 1.0, 2.0
BACK = 0.2  # seconds of the emitter's path drawn
ROCK_Z = -3.0  # a still part behind the emitter's old path (depth 23 from the camera at z = 20)


def tip(t):
    t = np.asarray(t, dtype=np.float64)
    w = 2 * np.pi * FREQ
    return np.stack([SPEED * (t - KEY_T), AMP * np.sin(w * (t - KEY_T)), np.zeros_like(t)], axis=-1)


def tip_velocity(t):
    w = 2 * np.pi * FREQ
    return np.array([SPEED, AMP * w * np.cos(w * (t - KEY_T)), 0.0])


ROCK = tip(KEY_T - BACK) + [0.0, 0.0, ROCK_Z]


def px(xyz):
    return CAM.world_to_pixel(np.atleast_2d(xyz), W, H)[0]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A small emitter cube flying right and bobbing, and a still rock cube behind where it was BACK s ago."""
    from test_cmd_advect_render import cubes_cache

    folder = tmp_path_factory.mktemp("ends") / "cache"
    rock = np.round(ROCK / VOXEL).astype(np.int64)
    parts = [
        (2, lambda n, t: np.round(tip(t) / VOXEL).astype(np.int64), tip_velocity),
        (3, lambda n, t: rock, lambda t: [0.0, 0.0, 0.0]),
    ]
    cubes_cache(folder, parts, frames=(1, 13), substeps=4, voxel=VOXEL, prims="/tip,/rock")
    return folder


def trail(name="trail", reverse=False):
    """The emitter's path over the last BACK seconds as the camera sees it, from the emitter to the rock."""
    pts = px(tip(np.linspace(KEY_T, KEY_T - BACK, 9)))
    pts = pts[::-1] if reverse else pts
    return {"name": name, "points": [list(map(float, p)) for p in pts], "style": {"width": 2}}


def arc():
    """From the rock's left face up into the air and back down onto its right face."""
    c = px(ROCK)[0]
    pts = c + np.array([[-6.0, 0], [-8, -30], [8, -30], [6, 0]])
    return {"name": "arc", "points": [list(map(float, p)) for p in pts], "style": {"width": 2}}


def key(tmp_path, strokes):
    doc = {"schema": "vdbflow.strokes", "version": 2, "width": W, "height": H, "frame": KEY_FRAME, "strokes": strokes}
    p = tmp_path / "key.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.fixture(scope="module")
def result(cache, tmp_path_factory):
    k = key(tmp_path_factory.mktemp("k"), [trail(), trail("back", reverse=True), arc()])
    return advect_keyframe(cache, k, CAM, emit="auto")


def test_a_trail_ending_on_another_part_is_emitted_from_its_emitter(result):
    res = result
    assert [s.emission.end if s.emission else None for s in res.strokes] == ["start", "end", None], res.emit_notes
    for note in res.emit_notes[:2]:
        assert note.startswith("emitted from its "), note
        assert note.startswith("emitted from its ") and "both ends on the moving field, " in note, note
        # drawn over the rock behind: most of it on the field at the nearest surface, not at the emitter's depth
        assert "of the rest on it at the nearest surface and " in note and "% at depth 20, the middle of a run" in note
        assert ", but that end's recent path is the drawing (on average start " in note, note
        assert "1 % of the width, and the other end's more than 1 px further)" in note, note
    # the anchors follow the emitter, not the rock
    for a in res.emit_anchors[:2]:
        np.testing.assert_allclose(res.xyz_ws[:, a, :2], tip(res.times)[:, :2], atol=0.15)


def test_an_arc_with_both_ends_on_a_part_stays_carried(result):
    note = result.emit_notes[2]
    assert result.strokes[2].emission is None
    assert note.startswith("carried: both ends on the moving field"), note
    assert "neither end's recent path is the drawing" in note, note


def test_attr_and_none_ignore_the_ends(cache, tmp_path):
    k = key(tmp_path, [trail(), arc()])
    for emit in ("attr", "none"):
        res = advect_keyframe(cache, k, CAM, emit=emit)
        assert all(s.emission is None for s in res.strokes) and res.emit_anchors is None


def test_settle_ends_needs_a_match_and_a_margin():
    from vdbflow.core.strokes import Stroke

    s = Stroke(np.zeros((4, 3)) + np.arange(4)[:, None], name="s")
    pick = EmitPick("carried", "carried: both ends on the moving field", ("start", "end"))
    # the end's path within 1 % of the width (9.6 px of 960): emitted from it
    out, why = settle_ends([s], [pick], [{"start": [3.0, 20.0], "end": [40.0]}], width=960)
    assert out[0].emission.end == "start" and why[0].kind == "emitted"
    # both ends match as well (within CHOICE_MARGIN_PX): nothing tells them apart, carried
    out, why = settle_ends([s], [pick], [{"start": [3.0], "end": [3.5]}], width=960)
    assert out[0].emission is None and why[0].kind == "carried" and "neither end's recent path is" in why[0].why
    # the best path farther than 1 % of the width: carried
    out, why = settle_ends([s], [pick], [{"start": [12.0], "end": [80.0]}], width=960)
    assert out[0].emission is None and why[0].kind == "carried"


def slab_tip(t):
    return tip(np.asarray(t, dtype=np.float64) - SLAB_KEY_T + KEY_T)


SLAB_KEY_T, SLAB_BACK = 16 / FPS, 0.6
#: a still slab at the emitter's own depth, where the emitter was (what it left there is in front of the slab)
SLAB = np.array([-1.75, 0.0, 0.0])


@pytest.fixture(scope="module")
def slab_result(tmp_path_factory):
    """A trail over a still slab at the emitter's own depth on screen (one end on the field and most of the
    rest on it at every depth asked), and a line drawn on the slab that runs off it."""
    from test_cmd_advect_render import cubes_cache

    folder = tmp_path_factory.mktemp("slab") / "cache"
    slab = np.round(SLAB / VOXEL).astype(np.int64)
    parts = [  # the emitter last: where it flies through the slab, its velocity wins
        (4, lambda n, t: slab, lambda t: [0.0, 0.0, 0.0]),
        (
            2,
            lambda n, t: np.round(slab_tip(t) / VOXEL).astype(np.int64),
            lambda t: tip_velocity(t - SLAB_KEY_T + KEY_T),
        ),
    ]
    cubes_cache(folder, parts, frames=(1, 19), substeps=4, voxel=VOXEL, prims="/tip,/slab")
    pts = px(slab_tip(np.linspace(SLAB_KEY_T, SLAB_KEY_T - SLAB_BACK, 11)))
    c = px(SLAB)[0]
    line = c + np.array([[0.0, -4], [0, -9], [0, -14], [0, -20]])  # from the slab's middle up off it
    strokes = [{"name": "trail", "points": pts.tolist()}, {"name": "line", "points": line.tolist()}]
    doc = {"schema": "vdbflow.strokes", "version": 2, "width": W, "height": H, "frame": 16, "strokes": strokes}
    k = tmp_path_factory.mktemp("k") / "key.json"
    k.write_text(json.dumps(doc))
    return advect_keyframe(folder, k, CAM, emit="auto")


def test_a_trail_over_a_part_at_its_depth_is_emitted_by_its_path(slab_result):
    res = slab_result
    note = res.emit_notes[0]
    assert res.strokes[0].emission is not None and res.strokes[0].emission.end == "start", note
    assert note.startswith("emitted from its start: one end on the moving field, ") and "% of the rest on it" in note
    assert "but that end's recent path is the drawing" in note, note
    np.testing.assert_allclose(res.xyz_ws[:, res.emit_anchors[0], :2], slab_tip(res.times)[:, :2], atol=0.15)


def test_a_line_on_a_part_that_runs_off_it_stays_carried(slab_result):
    note = slab_result.emit_notes[1]
    assert slab_result.strokes[1].emission is None
    assert (
        note.startswith("carried: one end on the moving field") and "that end's recent path is not the drawing" in note
    )

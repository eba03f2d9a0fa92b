"""``vdbflow advect --watch`` (issue 22.2): a run now and one after each save of the key file, each
rewriting the result and its frames; a bad save prints an error and the loop keeps watching."""

from __future__ import annotations

import pickle
import re
import threading
import time

from pathlib import Path

import numpy as np

from vdbflow.app.watch import watch_files
from vdbflow.cli import main
from vdbflow.core.errors import StrokeError
from vdbflow.io.result import load_result

from test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache


def _wait_for(cond, seconds=120.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_watch_runs_again_after_each_save_and_survives_a_bad_one(tmp_path):
    f = tmp_path / "key.txt"
    f.write_text("1")
    seen, lines = [], []

    def run():
        text = f.read_text()
        seen.append(text)
        if text == "bad":
            raise StrokeError("key.txt: half-saved")
        return f"read {text}"

    t = threading.Thread(
        target=watch_files,
        args=([f], run),
        kwargs=dict(interval=0.02, settle=0.05, runs=3, say=lambda s, **k: lines.append(s)),
    )
    t.start()
    try:
        assert _wait_for(lambda: len(seen) == 1)
        time.sleep(0.1)
        assert len(seen) == 1  # nothing changed: no run
        f.write_text("bad")
        assert _wait_for(lambda: len(seen) == 2)
        tmp = tmp_path / "key.new"  # saved as Inkscape does: a new file renamed over the old one
        tmp.write_text("3")
        tmp.replace(f)
    finally:
        t.join(10)
    assert not t.is_alive() and seen == ["1", "bad", "3"]
    runs = [s for s in lines if s.startswith("[run")]
    assert len(runs) == 3 and runs[0].endswith("read 1") and "error: key.txt: half-saved" in runs[1]
    # a run after a save says how long after it its work was done
    after = [float(re.search(r"\(([\d.]+) s after the save\)", s).group(1)) for s in runs[1:]]
    assert "after the save" not in runs[0] and all(0 < a < 5 for a in after)


def test_advect_watch_rewrites_the_result_and_its_frames(tmp_path, capsys):
    uniform_cache(tmp_path / "cache")
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    out = tmp_path / "r.npz"
    argv = ["advect", str(tmp_path / "cache"), "--keyframe", str(key), "--camera", CAM_SPEC, "--out", str(out)]
    codes = []
    t = threading.Thread(target=lambda: codes.append(main([*argv, "--watch", "--watch-runs", "2"])))
    t.start()
    try:
        assert _wait_for(lambda: (tmp_path / "r_frames" / "strokes.0004.png").is_file())
        first = load_result(out)
        time.sleep(0.3)
        key.write_text(KEY_JSON.replace("[40, 30], [45, 34]", "[30, 30], [35, 34]"))  # a changed drawing
    finally:
        t.join(180)
    assert codes == [0]
    second = load_result(out)
    k = int(np.argmin(np.abs(second.times - second.key_time)))
    assert second.strokes[0].points[0, 0] < first.strokes[0].points[0, 0]  # moved left, as redrawn
    assert second.xyz_ws.shape == first.xyz_ws.shape and not np.allclose(second.xyz_ws[k], first.xyz_ws[k])
    text = capsys.readouterr().out
    assert text.count("[run ") == 2 and "rendered 4 files into" in text and "advected 2 strokes" in text
    # the frames (the fast PNG writer) hold the pixels of render_frames' of the same result
    import imageio.v3 as iio

    from vdbflow.app.render import render_frames

    ref = render_frames(second, out_dir=tmp_path / "ref", formats=["png"])["png"]
    assert len(ref) == 4 and sorted(p.name for p in (tmp_path / "r_frames").glob("*.png")) == [
        Path(p).name for p in ref
    ]
    for p in ref:
        np.testing.assert_array_equal(iio.imread(tmp_path / "r_frames" / Path(p).name), iio.imread(p))
    assert any(iio.imread(p)[..., 3].any() for p in ref)


def test_kept_fields_give_a_changed_drawing_bit_for_bit_without_reading_a_grid(tmp_path, monkeypatch):
    from vdbflow.app.advect import advect_keyframe
    from vdbflow.core.camera import Camera
    from vdbflow.field.options import Window
    from vdbflow.field.sequence import MotionSequence
    from vdbflow.field.window import HistoryWindow

    uniform_cache(tmp_path / "cache", step=(1, 0, 0))  # the cube moves: the window remembers where it was
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(KEY_JSON)
    b.write_text(KEY_JSON.replace("[40, 30], [45, 34]", "[38, 28], [44, 33]"))  # a changed drawing
    seq = MotionSequence.open(tmp_path / "cache")
    cam = Camera.from_spec(CAM_SPEC)
    opts = dict(window=Window(HistoryWindow(max_age=3)))
    cold = advect_keyframe(seq, b, cam, **opts)
    memo = {}
    advect_keyframe(seq, a, cam, fields_memo=memo, **opts)
    assert memo["bytes"] > 0 and len(memo) > 5
    reads = []
    real = MotionSequence._read
    monkeypatch.setattr(MotionSequence, "_read", lambda self, k: reads.append(k) or real(self, k))
    warm = advect_keyframe(seq, b, cam, fields_memo=memo, **opts)
    assert reads == []  # every field came from the memo
    np.testing.assert_array_equal(warm.xyz_ws, cold.xyz_ws)
    np.testing.assert_array_equal(warm.inside, cold.inside)
    np.testing.assert_array_equal(warm.times, cold.times)
    # without the memo the same call reads the grids again
    advect_keyframe(seq, b, cam, **opts)
    assert len(reads) >= 8


def test_a_moving_camera_s_frame_is_resolved_once_and_computes_nothing_again(tmp_path, monkeypatch):
    """--watch resolves the reference frame once: a re-run asks the camera track for nothing new (its
    states memoised in the one Frame) and its trajectories are a cold run's bit for bit."""
    from vdbflow.app.advect import advect_keyframe
    from vdbflow.cli.commands.advect import _kept_between_runs
    from vdbflow.core.camera import Camera, CameraTrack
    from vdbflow.field.frames import Frame
    from vdbflow.field.options import Integration, Window
    from vdbflow.field.sequence import MotionSequence
    from vdbflow.field.window import HistoryWindow

    uniform_cache(tmp_path / "cache", step=(1, 0, 0))
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    seq = MotionSequence.open(tmp_path / "cache")
    ts = seq.times
    cams = [Camera.look_at((0.3 * k, 0, 20), (0.3 * k, 0, 0), focal_length=50) for k in range(len(ts))]
    track = CameraTrack(ts, cams)  # pans along x
    groups = {"integration": Integration(frame="camera"), "window": Window(HistoryWindow(max_age=3))}
    kept = _kept_between_runs(groups, seq, track)
    assert isinstance(kept["integration"].frame, Frame) and groups["integration"].frame == "camera"
    cold = advect_keyframe(seq, key, track, **groups)
    memo = {}
    advect_keyframe(seq, key, track, fields_memo=memo, **kept)  # the first run of --watch
    frame = kept["integration"].frame
    rows = {k: len(v) for k, v in frame._maps.items()}  # the kernel's stage maps, kept with the frame
    assert rows and all(rows.values())
    asked = []
    real = Frame._track_state_of
    monkeypatch.setattr(Frame, "_track_state_of", lambda self, t, s: asked.append(t) or real(self, t, s))
    again = advect_keyframe(seq, key, track, fields_memo=memo, **kept)
    assert asked == [] and {k: len(v) for k, v in frame._maps.items()} == rows
    np.testing.assert_array_equal(again.xyz_ws, cold.xyz_ws)
    np.testing.assert_array_equal(again.inside, cold.inside)
    advect_keyframe(seq, key, track, **groups)  # a Frame made anew computes every state again
    assert len(asked) > 10


def test_the_depth_image_is_read_once_and_again_when_it_changes(tmp_path, monkeypatch):
    import os

    import vdbflow.adapters.oiio as oiio
    from vdbflow.adapters.oiio import write_image
    from vdbflow.cli.commands.advect import _depth_read
    from vdbflow.draw.lift import Lift

    path = tmp_path / "depth.exr"
    write_image(path, np.full((4, 6, 1), 7.0, np.float32), channels=["Z"], dtype="float")
    reads = []
    real = oiio.read_depth_exr
    monkeypatch.setattr(oiio, "read_depth_exr", lambda p: reads.append(p) or real(p))
    kept: dict = {}
    a = _depth_read(Lift(), str(path), kept)
    b = _depth_read(Lift(), str(path), kept)
    assert len(reads) == 1 and b.depth is a.depth and not a.depth.flags.writeable
    assert a.depth.shape == (4, 6) and np.all(a.depth == 7.0)
    write_image(path, np.full((4, 6, 1), 9.0, np.float32), channels=["Z"], dtype="float")
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a later save
    c = _depth_read(Lift(), str(path), kept)
    assert len(reads) == 2 and np.all(c.depth == 9.0)
    assert _depth_read(Lift(), None, kept).depth is None


def test_a_file_truncated_by_a_save_in_place_is_not_read_until_written(tmp_path):
    """An editor that saves in place truncates the file first, and the truncated file may keep its old
    modification time: the loop waits for the content, it never runs on an empty file."""
    import os

    f = tmp_path / "key.svg"
    f.write_text("<svg/>")
    seen = []
    t = threading.Thread(
        target=watch_files,
        args=([f], lambda: seen.append(f.read_text()) or "ok"),
        kwargs=dict(interval=0.02, settle=0.05, runs=2, say=lambda s, **k: None),
    )
    t.start()
    try:
        assert _wait_for(lambda: len(seen) == 1)
        old = os.stat(f).st_mtime_ns - 5 * 10**9
        f.write_text("")  # truncated, as if the rest were still to come ...
        os.utime(f, ns=(old, old))  # ... with its old modification time
        time.sleep(0.5)
        assert len(seen) == 1  # no run on the empty file
        f.write_text("<svg><path/></svg>")
    finally:
        t.join(10)
    assert seen == ["<svg/>", "<svg><path/></svg>"]


def test_the_lazy_window_s_kept_fields_give_a_changed_drawing_bit_for_bit(tmp_path):
    """--watch's memo (field.atlasmemo) on a cache with a history index, the window pre-rolled and a
    stroke emitted: a changed drawing, then the first one again, equal cold runs bit for bit, and the
    second run of a drawing merges nothing."""
    from vdbflow.app.advect import advect_keyframe
    from vdbflow.core.camera import Camera
    from vdbflow.field.atlasmemo import AtlasMemo
    from vdbflow.field.options import Window
    from vdbflow.field.sequence import MotionSequence
    from vdbflow.field.window import HistoryWindow

    uniform_cache(tmp_path / "cache", step=(1, 0, 0))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    emitted = KEY_JSON.replace('"name": "on",', '"name": "on", "emit": "start",').replace(
        '"version": 1', '"version": 2'
    )
    assert emitted != KEY_JSON
    a.write_text(emitted)
    b.write_text(emitted.replace("[40, 30], [45, 34]", "[40.3, 30], [45, 34.2]"))  # a changed drawing
    seq = MotionSequence.open(tmp_path / "cache").with_history()
    assert seq.history is not None
    cam = Camera.from_spec(CAM_SPEC)
    opts = dict(window=Window(HistoryWindow(max_age=3), window_from=1.0), key_frame=2.0)
    memo = AtlasMemo(whole=False)  # the lazy window's fields (this small cache's whole ones fit)
    for key in (a, b, a, b):
        cold = advect_keyframe(seq, key, cam, **opts)
        memo.hits = memo.misses = 0
        warm = advect_keyframe(seq, key, cam, fields_memo=memo, **opts)
        assert memo.hits + memo.misses > 0  # the lazy window, through the memo
        for f in ("xyz_ws", "inside", "times"):
            np.testing.assert_array_equal(getattr(warm, f), getattr(cold, f))
        assert pickle.dumps(warm.strokes) == pickle.dumps(cold.strokes) and warm.emit_notes == cold.emit_notes
        for f in ("counts", "points", "weights", "knots"):
            np.testing.assert_array_equal(getattr(warm.curves, f), getattr(cold.curves, f))
    assert memo.misses == 0 and memo.atlas_count() > 0  # the last drawing's second run: all kept
    assert cold.strokes[0].emission is not None


def test_watch_starts_frame_workers_only_when_render_frames_uses_them(monkeypatch):
    from vdbflow.app import framepool
    from vdbflow.cli.commands.advect import _watch_pool

    monkeypatch.setenv(framepool.ENV, "1")
    for formats in (["usd"], ["png", "preview"]):  # no frame drawn; a preview's frames drawn here
        assert _watch_pool(formats).workers == 0
    with _watch_pool(["svg", "usd"]) as pool:
        assert pool.workers == 1

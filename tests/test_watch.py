"""``vdbflow advect --watch`` (issue 22.2): a run now and one after each save of the key file, each
rewriting the result and its frames; a bad save prints an error and the loop keeps watching."""

from __future__ import annotations

import threading
import time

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

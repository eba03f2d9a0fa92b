from __future__ import annotations

import base64
import mmap
import re
import time

import numpy as np

from vdbflow.app import report


def test_stage_log_records_time_and_peak_memory():
    log = report.StageLog(interval=0.005)
    with log.stage("sleep"):
        time.sleep(0.05)
    with log.stage("allocate"):
        # 64 MiB of fresh anonymous pages, each touched: an allocator's cache of freed blocks
        # (already resident after a long test session) cannot serve it
        block = mmap.mmap(-1, 64 << 20)
        pages = np.frombuffer(block, np.uint8)
        pages[:: mmap.PAGESIZE] = 1
        time.sleep(0.03)
        del pages
        block.close()
    outer = time.process_time()
    with log.stage("spin"):
        c0 = time.process_time()
        while time.process_time() - c0 < 0.05:
            pass
    outer = time.process_time() - outer
    assert [s.name for s in log.stages] == ["sleep", "allocate", "spin"]
    assert log.stages[0].seconds >= 0.05
    # CPU time is the process's (every thread's, so other threads of a test session add to a sleep's):
    # a busy loop's is at least its own, and no more than the process's around the stage
    assert 0.05 <= log.stages[2].cpu_seconds <= outer and log.stages[0].cpu_seconds >= 0
    assert log.stages[1].peak_rss >= log.stages[0].peak_rss + (48 << 20)


def test_report_is_self_contained(tmp_path):
    log = report.StageLog()
    with log.stage("a"):
        pass
    png = report.error_plot_png(np.linspace(0, 1, 20), np.linspace(0, 0.1, 20), box=200.0)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    frag = report.accuracy_fragment(
        vertex_final=[1, 2, 3], point_final=[1.1, 2, 3], max_error=0.1, box=200.0, steps=1250
    )
    out = report.write_report(
        tmp_path / "r.html",
        title="t",
        sections=[
            ("stages", report.stages_fragment(log)),
            ("plot", report.image_fragment(png, "err")),
            ("accuracy", frag),
            ("disk", report.disk_fragment(1000, 64000, 3)),
        ],
    )
    text = out.read_text()
    assert "http" not in text and "src='data:image/png;base64," in text
    uri = re.search(r"base64,([A-Za-z0-9+/=]+)", text).group(1)
    assert base64.b64decode(uri) == png
    assert "0.0500 %" in text and "met" in text and "64.0x" in text
    assert not list(tmp_path.glob("*.tmp"))


def _metrics(ratio, cusps, dist, *, emitter_cusps=None, key_error=(0.1, 0.2)):
    from vdbflow.app.metrics import CoherenceMetrics

    f = np.arange(1.0, len(ratio) + 1)
    names = ("contrail_wing_l", "contrail_tail")
    return CoherenceMetrics(
        names=names,
        frames=f,
        times=(f - 1) / 24,
        arc_ratio=np.array(ratio, float),
        cusps=np.array(cusps, np.int64),
        trail_distance=np.array(dist, float),
        image_size=(960.0, 540.0),
        key_frame=1.0,
        curve_to_path=np.array(dist, float) / 2,
        path_to_curve=np.array(dist, float),
        anchor_drift=np.array(dist, float) / 4,
        emitter_cusps=np.zeros((len(ratio), 2), np.int64) if emitter_cusps is None else np.array(emitter_cusps),
        emit=("start", ""),
        trail_seconds=np.array([1 / 24, 1 / 24]),
        key_error_px=np.array(key_error, float),
    )


def test_a_duration_that_follows_the_emitter_shows_its_range():
    import dataclasses

    m = _metrics([[1.0, 1.0]] * 3, [[0, 0]] * 3, [[0.0, 0.0]] * 3)
    held = report.coherence_fragment({"camera": m.summary()}, goals=False)
    assert "<td>0.04</td>" in held and "0.04 (" not in held  # held: the key's only
    follows = dataclasses.replace(m, trail_seconds_t=np.array([[1 / 24, 1 / 24], [0.1, 1 / 24], [0.5, 1 / 24]]))
    g = report.coherence_fragment({"camera": follows.summary()}, goals=False)
    assert "0.04 (0.04-0.50)" in g  # the wing's, at the key and over the clip


def test_coherence_verdicts_follow_the_goals():
    good = _metrics(
        [[1.0, 1.0], [1.2, 0.9], [1.7, 0.7]], [[0, 0], [0, 1], [0, 0]], [[0.005, 0.005], [0.004, 0.004], [0.02, 0.003]]
    )
    g = report.coherence_fragment({"camera": good.summary()})
    # five goals, each met by both strokes (the frame 3 is the only one more than T = 1 frame from the key)
    assert g.count("&mdash; met") == 5 and "NOT met" not in g, g
    assert "1.00-1.70" in g and "from its start" in g and "no (carried)" in g
    assert "0.97 % / 2.00 %" in g  # the wing's mean and its worst frame after T
    # the wing's trail is 2.6 % at frame 3, its arc 2.5 x, the tail has 3 cusp frames where its emitter has 0,
    # the key frame is 0.7 px off
    bad = _metrics(
        [[1.0, 1.0], [2.5, 0.9], [1.7, 0.5]],
        [[0, 1], [0, 1], [0, 1]],
        [[0.0, 0.0], [0.0, 0.0], [0.026, 0.0]],
        key_error=(0.7, 0.1),
    )
    b = report.coherence_fragment({"world": bad.summary()})
    assert b.count("NOT met") == 4 and b.count("&mdash; met") == 1, b
    assert "NOT met (contrail_tail)" in b and "NOT met (contrail_wing_l)" in b
    # the emitter's own cusps raise the bar: with 1 cusp frame in its path the tail's 3 pass
    ok = _metrics([[1.0, 1.0]] * 3, [[0, 1]] * 3, [[0.0, 0.0]] * 3, emitter_cusps=[[0, 1], [0, 0], [0, 0]])
    assert ok.summary()["strokes"]["contrail_tail"]["goals"]["cusps"]
    # without goals no verdicts, the numbers only; two results give two tables
    both = report.coherence_fragment({"world": bad.summary(), "camera": good.summary()}, goals=False)
    assert "met" not in both and both.count("<table>") == 2 and "<b>world</b>" in both
    png = report.coherence_plot_png(good, title="t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_the_stage_table_has_cpu_time_and_says_what_ran_beside():
    log = report.StageLog()
    with log.stage("here"):
        pass
    log.stages.append(report.Stage("there", 2.5, 1 << 20, "a note", cpu_seconds=2.25, parallel=True))
    frag = report.stages_fragment(log)
    assert "CPU (s)" in frag and "2.25" in frag
    assert "beside the others (in a second process); a note" in frag
    # the total is the wall time of this process's stages, not a sum over the overlapping ones
    assert log.total_seconds < 2.5


def test_a_page_inline_in_the_report_comes_back_whole(tmp_path):
    import html
    import re

    page = """<!doctype html><p class="x">'quotes' & "more" </script></p>"""
    out = report.write_report(
        tmp_path / "r.html", title="t", sections=[("page", report.page_fragment(page, title="a & b", height=700))]
    )
    text = out.read_text()
    m = re.search(r"<iframe class='page' title='a &amp; b' height='700' onload=\"[^\"]*\" srcdoc='([^']*)'>", text)
    assert m and html.unescape(m.group(1)) == page

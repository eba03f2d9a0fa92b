from __future__ import annotations

import base64
import re
import time

import numpy as np

from vdbflow import report


def test_stage_log_records_time_and_peak_memory():
    log = report.StageLog(interval=0.005)
    with log.stage("sleep"):
        time.sleep(0.05)
    with log.stage("allocate"):
        block = np.ones(64 << 20, np.uint8)  # 64 MiB, touched
        time.sleep(0.03)
        del block
    assert [s.name for s in log.stages] == ["sleep", "allocate"]
    assert log.stages[0].seconds >= 0.05
    assert log.stages[1].peak_rss >= log.stages[0].peak_rss + (48 << 20)


def test_report_is_self_contained(tmp_path):
    log = report.StageLog()
    with log.stage("a"):
        pass
    png = report.error_plot_png(np.linspace(0, 1, 20), np.linspace(0, 0.1, 20), box=200.0)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    frag = report.accuracy_fragment(vertex_final=[1, 2, 3], point_final=[1.1, 2, 3],
                                    max_error=0.1, box=200.0, steps=1250)
    out = report.write_report(tmp_path / "r.html", title="t", sections=[
        ("stages", report.stages_fragment(log)), ("plot", report.image_fragment(png, "err")),
        ("accuracy", frag), ("disk", report.disk_fragment(1000, 64000, 3))])
    text = out.read_text()
    assert "http" not in text and "src='data:image/png;base64," in text
    uri = re.search(r"base64,([A-Za-z0-9+/=]+)", text).group(1)
    assert base64.b64decode(uri) == png
    assert "0.0500 %" in text and "met" in text and "64.0x" in text
    assert not list(tmp_path.glob("*.tmp"))

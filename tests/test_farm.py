"""Farm-ready command lines: frame specs, chunked exports and renders, progress lines, exit codes."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from vdbflow import VdbflowError
from vdbflow.cli import build_parser, join_dash_values, main
from vdbflow.core.framespec import parse_frames
from vdbflow.core.progress import Progress, progress_mode
from vdbflow import array_motion, export_motion
from vdbflow.io.manifest import read_manifest
from vdbflow.io.result import save_result

from test_cmd_advect_render import synthetic_result

FPS = 24.0


def _motion(frames=(1, 6), v=(24.0, 6.0, 0.0)):
    pts = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    times = np.arange(frames[0], frames[1] + 1, dtype=float)
    sec = (times - 1) / FPS
    P = pts[None] + np.asarray(v) * sec[:, None, None]
    P[:, :, 2] += 0.3 * np.sin(4 * sec)[:, None] * pts[None, :, 0]
    return array_motion(times, P, tris, fps=FPS)


# -- frame specs -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, frames",
    [
        ("1-10", list(range(1, 11))),
        ("1-3,5,7-20x2", [1, 2, 3, 5, 7, 9, 11, 13, 15, 17, 19]),
        ("-11-144", list(range(-11, 145))),
        ("-3--1", [-3, -2, -1]),
        ("7", [7]),
        ("5,1-2", [1, 2, 5]),
    ],
)
def test_farm_frame_specs_through_fileseq(text, frames):
    spec = parse_frames(text)
    assert list(spec.frames) == frames and spec.span is None
    assert (spec.first, spec.last) == (frames[0], frames[-1])


def test_colon_spans_keep_working_and_allow_fractions():
    spec = parse_frames("-11:144")
    assert spec.span == (-11.0, 144.0) and spec.frames is None
    assert parse_frames("1.5:3.25").span == (1.5, 3.25)
    assert parse_frames("2:4").runs() == [(2, 4)]


def test_runs_and_membership_of_whole_frames():
    spec = parse_frames("1-3,5,7-9")
    assert spec.runs() == [(1, 3), (5, 5), (7, 9)] and not spec.contiguous()
    assert spec.contains(3) and spec.contains(3.9) and not spec.contains(4.0) and not spec.contains(6.5)
    assert parse_frames("1-10").contiguous()


@pytest.mark.parametrize("text", ["abc", "1-", "3:1", "1.5-3", "1-3,x"])
def test_bad_frame_specs_are_vdbflow_errors(text):
    with pytest.raises(VdbflowError, match="frames"):
        parse_frames(text)


def test_negative_frames_need_no_equals_sign():
    argv = ["export", "s.usda", "--out", "c", "--voxel-size", "1", "--frames", "-11-144"]
    assert join_dash_values(argv)[-1] == "--frames=-11-144"
    args = build_parser().parse_args(join_dash_values(argv))
    assert args.frames.first == -11 and args.frames.last == 144
    args = build_parser().parse_args(join_dash_values(["render", "r.npz", "--out", "o", "--frames", "-11:-2"]))
    assert args.frames.span == (-11.0, -2.0)
    # other dash values stay options
    assert join_dash_values(["render", "--frames", "--quiet"]) == ["render", "--frames", "--quiet"]


# -- progress lines ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mode, lines",
    [
        ("deadline", ["Progress: 0%", "Progress: 25%", "Progress: 50%", "Progress: 75%", "Progress: 100%"]),
        (
            "tractor",
            ["ALF_PROGRESS 0%", "ALF_PROGRESS 25%", "ALF_PROGRESS 50%", "ALF_PROGRESS 75%", "ALF_PROGRESS 100%"],
        ),
        (
            "openjd",
            [
                "openjd_status: export: 4 substeps",
                "openjd_progress: 0",
                "openjd_progress: 25",
                "openjd_progress: 50",
                "openjd_progress: 75",
                "openjd_progress: 100",
                "openjd_status: export: done",
            ],
        ),
    ],
)
def test_farm_progress_lines(mode, lines):
    out = io.StringIO()
    with Progress(4, progress=mode, desc="export", unit="substep", stream=out) as bar:
        for _ in range(4):
            bar.update()
    assert out.getvalue().splitlines() == lines


def test_progress_lines_only_when_the_percentage_changes():
    out = io.StringIO()
    with Progress(1000, progress="deadline", stream=out) as bar:
        for _ in range(1000):
            bar.update()
    assert len(out.getvalue().splitlines()) == 101


def test_auto_draws_a_bar_only_on_a_terminal(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert progress_mode("auto") == "none" and progress_mode(None) == "none"
    monkeypatch.setattr(sys, "stderr", Tty())
    assert progress_mode("auto") == "bar"
    assert progress_mode(False) == "none" and progress_mode(True) == "bar"
    with pytest.raises(VdbflowError, match="progress"):
        progress_mode("loud")


def test_export_prints_deadline_progress_on_stdout(tmp_path, capsys):
    export_motion(_motion((1, 2)), tmp_path / "c", voxel_size=0.5, substeps=2, progress="deadline")
    out = capsys.readouterr()
    assert out.out.splitlines()[0] == "Progress: 0%" and out.out.splitlines()[-1] == "Progress: 100%"
    assert "Progress" not in out.err


# -- chunked exports -----------------------------------------------------------------------------


def _export(out, frames, **kw):
    return export_motion(_motion(), out, voxel_size=0.5, substeps=2, frames=frames, progress=False, **kw)


def _manifest_text(folder):
    return (folder / "motion.json").read_text(), (folder / "motion.usda").read_text()


def test_chunks_in_any_order_give_the_one_run_manifest(tmp_path):
    one = tmp_path / "one"
    _export(one, (1, 3))
    farm = tmp_path / "farm"
    s = _export(farm, (1, 1))
    assert read_manifest(farm).frames == (1, 1) and not s.pending
    s = _export(farm, (3, 3))
    assert s.pending == (2,) and "pending   frames 2 " in s.format()  # said, not dropped
    assert read_manifest(farm).frames == (3, 3)
    s = _export(farm, (2, 2))
    assert not s.pending
    assert read_manifest(farm).frames == (1, 3)
    assert _manifest_text(farm) == tuple(t.replace(str(one), str(farm)) for t in _manifest_text(one))


def test_a_farm_spec_with_holes_exports_only_its_frames(tmp_path):
    out = tmp_path / "c"
    s = _export(out, parse_frames("1,3-4"))
    assert s.files == 6 == s.written and sorted({int(f.split(".")[1]) for f in s.sample_boxes}) == [1, 3, 4]
    assert s.pending == (2,) and read_manifest(out).frames == (3, 4)
    assert not (out / "vel" / "vel.0002.00.vdb").exists()
    _export(out, parse_frames("2"))
    assert read_manifest(out).frames == (1, 4)


def test_concurrent_chunks_merge_under_the_lock(tmp_path):
    out = tmp_path / "c"
    errors = []

    def run(fr):
        try:
            _export(out, fr)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=((f, f),)) for f in (1, 2, 3, 4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors
    assert read_manifest(out).frames == (1, 4)
    doc = json.loads((out / ".vdbflow-frames.json").read_text())
    assert len(doc["files"]) == 8 and doc["export_digest"] == read_manifest(out).extra["export_digest"]


def test_other_settings_start_a_new_record(tmp_path):
    out = tmp_path / "c"
    _export(out, (1, 2))
    export_motion(_motion(), out, voxel_size=0.25, substeps=2, frames=(3, 3), progress=False)
    assert read_manifest(out).frames == (3, 3)  # the 0.5 files are not of these settings


def test_a_deleted_chunk_leaves_the_record(tmp_path):
    out = tmp_path / "c"
    _export(out, (1, 1))
    _export(out, (2, 2))
    (out / "vel" / "vel.0001.00.vdb").unlink()
    _export(out, (3, 3))
    assert read_manifest(out).frames == (2, 3)


# -- chunked renders -----------------------------------------------------------------------------


def _render(res_path, out, frames=None, formats="usd,preview,svg"):
    argv = ["render", str(res_path), "--out", str(out), "--formats", formats, "--quiet"]
    if frames:
        argv += ["--frames", frames]
    assert main(argv) == 0


def test_render_chunks_in_any_order_give_the_one_run_layer_and_preview(tmp_path):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    _render(p, tmp_path / "one")
    _render(p, tmp_path / "farm", "3-4")
    _render(p, tmp_path / "farm", "1-2")
    for name in ("strokes.usda", "strokes_contact.png", "strokes_preview.gif"):
        assert (tmp_path / "farm" / name).read_bytes() == (tmp_path / "one" / name).read_bytes(), name
    svgs = sorted(x.name for x in (tmp_path / "farm").glob("*.svg"))
    assert svgs == ["strokes.0001.svg", "strokes.0002.svg", "strokes.0003.svg", "strokes.0004.svg"]


def test_a_render_chunk_alone_covers_its_frames(tmp_path):
    from pxr import Usd

    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    _render(p, tmp_path / "o", "3-4", formats="usd")
    st = Usd.Stage.Open(str(tmp_path / "o" / "strokes.usda"))
    assert (st.GetStartTimeCode(), st.GetEndTimeCode()) == (3.0, 4.0)
    del st  # (USD keeps an open layer cached by its path)
    _render(p, tmp_path / "o", "1", formats="usd")
    st = Usd.Stage.Open(str(tmp_path / "o" / "strokes.usda"))
    assert (st.GetStartTimeCode(), st.GetEndTimeCode()) == (1.0, 4.0)


# -- exit codes ------------------------------------------------------------------------------------


def _cli(*argv, **kw):
    return subprocess.run([sys.executable, "-m", "vdbflow.cli", *argv], capture_output=True, text=True, **kw)


def test_exit_codes_ok_error_usage(tmp_path):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    r = _cli("render", str(p), "--out", str(tmp_path / "o"), "--formats", "svg", "--frames", "2-3")
    assert r.returncode == 0, r.stderr
    r = _cli("render", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o"))
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "missing.npz" in r.stderr
    r = _cli("render", str(p), "--out", str(tmp_path / "o"), "--frames", "1-x")
    assert r.returncode == 2 and "--frames" in r.stderr
    r = _cli("render", str(p), "--out", str(tmp_path / "o"), "--progress", "loud")
    assert r.returncode == 2


def test_keyboard_interrupt_is_exit_130(monkeypatch, capsys):
    import vdbflow.cli.commands.render as render_cmd

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(render_cmd, "run", interrupted)
    assert main(["render", "r.npz", "--out", "o"]) == 130
    assert "interrupted" in capsys.readouterr().err


_SLOW_EXPORT = """
import signal, sys, numpy as np
# Ctrl-C raises KeyboardInterrupt here even when the test process left SIGINT ignored for its children
signal.signal(signal.SIGINT, signal.default_int_handler)
from vdbflow.export import array_motion
from vdbflow import export_motion
times = np.arange(1, 401, dtype=float)  # far more work than the test waits for: SIGINT lands mid-export
g = np.stack(np.meshgrid(np.linspace(-6, 6, 40), np.linspace(-6, 6, 40)), -1).reshape(-1, 2)
pts = np.c_[g, np.zeros(len(g))]
n = 40
idx = np.arange(n * n).reshape(n, n)
tris = np.concatenate([np.c_[idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()],
                       np.c_[idx[:-1, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()]])
P = pts[None] + np.array([1.0, 0.5, 0.0]) * times[:, None, None]
try:
    export_motion(array_motion(times, P, tris, fps=24.0), sys.argv[1], voxel_size=0.1, substeps=4,
                  progress="deadline")
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_ctrl_c_leaves_nothing_half_written(tmp_path):
    out = tmp_path / "c"
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLOW_EXPORT, str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(list((out / "vel").glob("*.vdb"))) < 3:
            time.sleep(0.05)
        assert len(list((out / "vel").glob("*.vdb"))) >= 3, "the export did not start"
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130
    assert stdout.startswith("Progress: 0%")
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]  # no temporary left
    assert not (out / "motion.json").exists()  # no manifest of a half-done run
    from vdbflow import read_grid

    for p in (out / "vel").glob("*.vdb"):  # every file there is whole
        assert read_grid(p, "vel").active_voxel_count > 0


def test_advect_prints_farm_progress_in_process(tmp_path, capsys):
    from test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache

    uniform_cache(tmp_path / "cache")
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    rc = main(
        [
            "advect",
            str(tmp_path / "cache"),
            "--keyframe",
            str(key),
            "--camera",
            CAM_SPEC,
            "--out",
            str(tmp_path / "r.npz"),
            "--progress",
            "tractor",
        ]
    )
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:2] == ["ALF_PROGRESS 0%", "ALF_PROGRESS 100%"] and lines[2].startswith("advected")

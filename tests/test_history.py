"""The history index's disk bound (io.history.room_for, the build in field.sequence): an index over
its cap, or one that would leave its disk short, is not built, one warning says so, nothing is left
behind and the advection goes on with the window merged whole from the files."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest

from vdbflow.field.sequence import MotionSequence
from vdbflow.io import history
from vdbflow.io.history import HISTORY_DIR, HistorySkippedWarning, room_for

from test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache

GIB = 1 << 30
Usage = namedtuple("Usage", "total used free")


@pytest.fixture
def cache(tmp_path):
    uniform_cache(tmp_path / "cache", step=(1, 0, 0))
    return tmp_path / "cache"


def _index_bytes(cache) -> int:
    """The bytes of the index a build with room writes (built in a copy of the cache)."""
    copy = cache.parent / "roomy"
    shutil.copytree(cache, copy)
    built = MotionSequence.open(copy).with_history()
    return sum(f.stat().st_size for f in built.history.folder.iterdir() if f.suffix == ".bin")


def _nothing_left(cache) -> bool:
    root = cache / HISTORY_DIR
    return not root.exists() or not any(root.iterdir())


def _skipped(seq, **kw):
    with pytest.warns(HistorySkippedWarning) as got:
        out = seq.with_history(**kw)
    assert len(got) == 1  # one line
    return out, str(got[0].message)


def test_room_for_says_why_not(monkeypatch):
    monkeypatch.setattr(history.shutil, "disk_usage", lambda p: Usage(1000 * GIB, 0, 20 * GIB))
    assert room_for("/x", 2 * GIB, cap=4 * GIB) is None  # leaves 18 GiB, over the 1 % kept free
    assert "over its cap of 1.00 GiB" in room_for("/x", 2 * GIB, cap=GIB)
    why = room_for("/x", 12 * GIB, cap=16 * GIB)  # would leave 8 GiB, under 10 GiB (1 % of 1000)
    assert "leave 8.00 GiB free" in why and "under the 10.00 GiB kept free" in why
    assert room_for("/x", 12 * GIB, 6 * GIB, cap=16 * GIB) is None  # 6 of them written already
    monkeypatch.setattr(history.shutil, "disk_usage", lambda p: Usage(10 * GIB, 0, int(1.5 * GIB)))
    assert "under the 1.00 GiB kept free" in room_for("/x", GIB, cap=16 * GIB)  # at least 1 GiB


def test_a_disk_that_would_be_left_short_gets_no_index_and_the_advection_goes_on(cache, monkeypatch):
    from vdbflow.app.advect import advect_keyframe
    from vdbflow.core.camera import Camera
    from vdbflow.field.options import Window
    from vdbflow.field.window import HistoryWindow

    key = cache.parent / "a.json"
    key.write_text(KEY_JSON)
    opts = dict(window=Window(HistoryWindow(max_age=3)))
    cam = Camera.from_spec(CAM_SPEC)
    cold = advect_keyframe(MotionSequence.open(cache), key, cam, **opts)
    # a fake small disk: 2 GiB free of 10, the files' own size already too much to keep 1 GiB free
    monkeypatch.setattr(history.shutil, "disk_usage", lambda p: Usage(10 * GIB, 8 * GIB, GIB + 1000))
    seq = MotionSequence.open(cache)
    out, msg = _skipped(seq)
    assert out is seq and out.history is None and _nothing_left(cache)
    assert str(cache) in msg and "the history index is not built" in msg and "merged whole" in msg
    warm = advect_keyframe(out, key, cam, **opts)  # the window merged whole from the files
    np.testing.assert_array_equal(warm.xyz_ws, cold.xyz_ws)
    np.testing.assert_array_equal(warm.inside, cold.inside)


def test_a_disk_that_runs_short_during_the_build_drops_it_leaving_nothing(cache, monkeypatch):
    seq = MotionSequence.open(cache)
    files = sum(os.stat(s).st_size for s in seq.sources)
    writing = []
    real_add = history.HistoryWriter.add
    monkeypatch.setattr(history.HistoryWriter, "add", lambda self, g: writing.append(1) or real_add(self, g))
    # room for the index as the build starts (1 GiB kept free), then something else fills the disk
    calls = []

    def usage(path):
        calls.append(path)
        return Usage(10 * GIB, 8 * GIB, GIB + 2 * files - len(calls) * files // 2)

    monkeypatch.setattr(history.shutil, "disk_usage", usage)
    out, msg = _skipped(seq)
    assert out.history is None and _nothing_left(cache) and "leave" in msg and "kept free" in msg
    assert len(calls) >= 2 and len(writing) < len(seq)  # refused while building, before it wrote every grid
    assert len(writing) == len(calls) - 2  # each substep asked before it is written: the last one refused


@pytest.mark.parametrize("how", ["argument", "environment"])
def test_an_index_over_its_cap_is_not_built(cache, monkeypatch, how):
    need = _index_bytes(cache)
    cap = need - 1
    if how == "environment":
        monkeypatch.setenv("VDBFLOW_HISTORY_CAP", str(cap))
        out, msg = _skipped(MotionSequence.open(cache))
    else:
        out, msg = _skipped(MotionSequence.open(cache), max_bytes=cap)
    assert out.history is None and _nothing_left(cache) and "over its cap" in msg
    # under the cap (twice the index: the size is estimated, from the files' then from what is written)
    with warnings.catch_warnings():
        warnings.simplefilter("error", HistorySkippedWarning)
        monkeypatch.setenv("VDBFLOW_HISTORY_CAP", str(2 * need))
        assert MotionSequence.open(cache).with_history().history is not None


def _tiled_cache(folder, tiles: int = 64):
    """A cache whose grids also hold ``tiles`` active tiles of one leaf's size each (a dense part):
    a few bytes each in its files, a whole leaf each in the index."""
    import dataclasses

    from vdbflow.io.vdb import read_grid, write_grids

    uniform_cache(folder, step=(1, 0, 0))
    origins = np.stack([np.full(tiles, 800), 8 * np.arange(tiles), np.zeros(tiles)], axis=1).astype(np.int32)
    for path in MotionSequence.open(folder).sources:
        g = read_grid(path)
        sizes, values = np.full(tiles, 8, np.int32), np.tile(np.float32([2, 0, 0]), (tiles, 1))
        write_grids(path, [dataclasses.replace(g, tile_origins=origins, tile_sizes=sizes, tile_values=values)])
    return folder


def test_an_index_over_its_cap_but_not_its_files_writes_nothing(tmp_path, monkeypatch):
    """Files smaller than the index (active tiles, or compression) pass the cap by their size; the
    first substep's bytes, known before they are written, do not: nothing is written, where each new
    process wrote that substep and then gave up."""
    cache = _tiled_cache(tmp_path / "cache")
    need = _index_bytes(cache)
    files = sum(os.stat(s).st_size for s in MotionSequence.open(cache).sources)
    assert files < need // 4 and MotionSequence.open(cache).grid(0).tile_count == 64
    writing = []
    real_add = history.HistoryWriter.add
    monkeypatch.setattr(history.HistoryWriter, "add", lambda self, g: writing.append(1) or real_add(self, g))
    out, msg = _skipped(MotionSequence.open(cache), max_bytes=need // 2)
    assert out.history is None and _nothing_left(cache) and "over its cap" in msg
    assert writing == []
    with warnings.catch_warnings():
        warnings.simplefilter("error", HistorySkippedWarning)
        assert MotionSequence.open(cache).with_history(max_bytes=2 * need).history is not None
    assert len(writing) == len(out)


def test_a_substep_s_bytes_are_known_before_it_is_written(cache):
    from vdbflow.io.history import HistoryWriter

    seq = MotionSequence.open(cache)
    writer = HistoryWriter(cache, "d" * 64)
    try:
        for k in range(len(seq)):
            g = seq.grid(k)
            before = writer.nbytes()
            writer.add(g)
            assert writer.nbytes() - before == HistoryWriter.bytes_for(g) > 0
    finally:
        writer.close()
    assert _nothing_left(cache)


def test_the_command_says_so_in_one_line_and_advects_as_without_an_index(cache):
    from vdbflow.io.result import load_result

    key = cache.parent / "a.json"
    key.write_text(KEY_JSON)
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")])
    )
    argv = [sys.executable, "-m", "vdbflow.cli", "advect", str(cache), "--keyframe", str(key), "--camera", CAM_SPEC]
    argv += ["--window", "max_age=3"]
    small = subprocess.run(
        [*argv, "--out", str(cache.parent / "capped.npz")],
        env={**env, "VDBFLOW_HISTORY_CAP": "1K"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert small.returncode == 0, small.stderr
    lines = [ln for ln in small.stderr.splitlines() if "history index" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: ") and "over its cap of 1.00 KiB" in lines[0]
    assert _nothing_left(cache)
    cold = subprocess.run(
        [*argv, "--out", str(cache.parent / "cold.npz"), "--no-window-cache"], env=env, capture_output=True, timeout=600
    )
    assert cold.returncode == 0
    x, y = load_result(cache.parent / "capped.npz"), load_result(cache.parent / "cold.npz")
    np.testing.assert_array_equal(x.xyz_ws, y.xyz_ws)
    np.testing.assert_array_equal(x.inside, y.inside)

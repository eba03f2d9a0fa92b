"""Merged history-window fields on disk (issue 22.2): a new store (as a new process has) with a changed
drawing reuses them bit for bit; a changed cache or a damaged file recomputes; two processes writing
at once leave one valid store; storage that refuses writes just gets none."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vdbflow.app.advect import advect_keyframe
from vdbflow.core.camera import Camera
from vdbflow.field.options import Window
from vdbflow.field.sequence import MotionSequence
from vdbflow.field.window import HistoryWindow
from vdbflow.field.windowstore import STORE_DIR, WindowStore

from test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache

OPTS = dict(window=Window(HistoryWindow(max_age=3)))
CHANGED = KEY_JSON.replace("[40, 30], [45, 34]", "[38, 28], [44, 33]")


@pytest.fixture
def shot(tmp_path):
    uniform_cache(tmp_path / "cache", step=(1, 0, 0))  # the cube moves: the window remembers where it was
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(KEY_JSON)
    b.write_text(CHANGED)
    return tmp_path / "cache", a, b, Camera.from_spec(CAM_SPEC)


def _same(x, y) -> None:
    np.testing.assert_array_equal(x.xyz_ws, y.xyz_ws)
    np.testing.assert_array_equal(x.inside, y.inside)
    np.testing.assert_array_equal(x.times, y.times)


def _counting_reads(monkeypatch) -> list:
    reads = []
    real = MotionSequence._read
    monkeypatch.setattr(MotionSequence, "_read", lambda self, k: reads.append(k) or real(self, k))
    return reads


def _stores(cache: Path) -> list:
    return sorted(p for p in (cache / STORE_DIR).iterdir())


def test_a_new_store_gives_a_changed_drawing_the_cold_result_bit_for_bit(shot, monkeypatch):
    cache, a, b, cam = shot
    cold = advect_keyframe(MotionSequence.open(cache), b, cam, **OPTS)
    first = WindowStore(cache)
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=first, **OPTS)
    assert first.written > 5 and first.reused == 0
    stores = _stores(cache)
    assert stores and all((d / "index.json").is_file() and not d.name.startswith(".") for d in stores)
    reads = _counting_reads(monkeypatch)
    again = WindowStore(cache)  # what a new process makes
    warm = advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=again, **OPTS)
    assert reads == [] and again.reused == first.written and again.written == 0
    _same(warm, cold)
    assert _stores(cache) == stores  # nothing new written, no temporary folder left


def test_a_changed_cache_recomputes_and_a_damaged_file_is_refused(shot, monkeypatch):
    cache, a, b, cam = shot
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=WindowStore(cache), **OPTS)
    chains = _stores(cache)  # the backward pass's and the forward pass's
    assert len(chains) == 2
    old = max(chains, key=lambda d: len(list(d.glob("*.npz"))))
    # a damaged stored field (truncated): that one is read and merged again, the result unchanged
    victim = sorted(old.glob("*.npz"))[1]
    victim.write_bytes(victim.read_bytes()[:100])
    cold = advect_keyframe(MotionSequence.open(cache), b, cam, **OPTS)
    reads = _counting_reads(monkeypatch)
    st = WindowStore(cache)
    warm = advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=st, **OPTS)
    _same(warm, cold)
    assert 0 < len(reads) < 8 and st.reused > 0 and st.written > 0  # the rest reused, the store repaired
    idx = json.loads((old / "index.json").read_text())
    assert all((old / e["file"]).stat().st_size == e["size"] for e in idx["entries"].values())
    # a sample file rewritten (its mtime changes): another digest, everything recomputed
    sample = Path(MotionSequence.open(cache).sources[2])
    data = sample.read_bytes()
    sample.write_bytes(data)
    os.utime(sample, ns=(sample.stat().st_atime_ns, sample.stat().st_mtime_ns + 10**9))
    reads.clear()
    st = WindowStore(cache)
    advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=st, **OPTS)
    assert st.reused == 0 and len(reads) >= 8 and len(_stores(cache)) == 4


@pytest.mark.parametrize("damage", ["layout 1e400", "time not a number", "nested index"])
def test_a_damaged_index_of_stored_fields_is_a_miss_not_a_traceback(shot, monkeypatch, damage):
    cache, a, b, cam = shot
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=WindowStore(cache), **OPTS)
    for chain in _stores(cache):
        idx = json.loads((chain / "index.json").read_text())
        for e in idx["entries"].values():
            if damage == "layout 1e400":  # JSON's 1e400 is infinity: int() of it overflows
                e["layout"]["values"][1] = [float("inf")]
            else:
                e["time"] = "soon"
        text = json.dumps(idx)
        if damage == "nested index":
            text = text[:-1] + ', "x": ' + "[" * 10**5 + "]" * 10**5 + "}"
        (chain / "index.json").write_text(text.replace("Infinity", "1e400"))
    cold = advect_keyframe(MotionSequence.open(cache), b, cam, **OPTS)
    reads = _counting_reads(monkeypatch)
    st = WindowStore(cache)
    _same(cold, advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=st, **OPTS))
    assert st.reused == 0 and len(reads) >= 8 and st.written > 0  # every field read and merged again


def test_other_settings_are_other_stores(shot):
    cache, a, _, cam = shot
    st = WindowStore(cache)
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=st, **OPTS)
    n = len(_stores(cache))
    st = WindowStore(cache)
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=st, window=Window(HistoryWindow(max_age=2)))
    assert st.reused == 0 and len(_stores(cache)) == 2 * n


def test_storage_that_refuses_writes_gets_no_store(shot, monkeypatch):
    cache, a, _, cam = shot
    cold = advect_keyframe(MotionSequence.open(cache), a, cam, **OPTS)

    def refuse(*args, **kw):
        raise PermissionError(30, "Read-only file system")

    monkeypatch.setattr("tempfile.mkdtemp", refuse)
    st = WindowStore(cache)
    res = advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=st, **OPTS)
    _same(res, cold)
    assert st.written == 0
    assert not (cache / STORE_DIR).exists() or not any((cache / STORE_DIR).iterdir())


def test_the_store_is_bounded(shot):
    cache, a, _, cam = shot
    st = WindowStore(cache, max_bytes=1)  # room for nothing
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=st, **OPTS)
    assert st.written == 0


def _code_on_disk() -> tuple:
    """The digests of the code the stores are keyed by (the window's and the history index's), read
    from disk now (not the ones this process took when it first needed them)."""
    from vdbflow.field import windowstore
    from vdbflow.io import history

    return windowstore._source_digest.__wrapped__(), history._code_digest.__wrapped__()


@pytest.mark.parametrize("module", ["core/keys.py", "core/grid.py", "core/transform.py", "core/camera.py"])
def test_the_stores_digest_the_core_code_their_bits_depend_on(monkeypatch, module):
    from vdbflow.field import windowstore

    real = Path.read_bytes
    before = [windowstore._source_digest.__wrapped__(n) for n in (windowstore._SOURCES, windowstore._ATLAS_SOURCES)]
    # the leaf keys' packing, the grids' keys, the transform, the camera, edited: other stores
    monkeypatch.setattr(Path, "read_bytes", lambda p: real(p) + b"#" if p.resolve().match(module) else real(p))
    after = [windowstore._source_digest.__wrapped__(n) for n in (windowstore._SOURCES, windowstore._ATLAS_SOURCES)]
    assert before[0] != after[0] and before[1] != after[1]


def test_two_processes_writing_at_once_leave_one_valid_store(shot, tmp_path):
    # Every process here is one of its own, as the writers are: each digests the code it runs, read
    # from disk when it starts.  This test once saw its warm run (then in this process) re-read every
    # one of its 9 grids: this process keeps the digest it took of the code it imported, perhaps twenty
    # minutes before in a whole suite, while landings changed field/*.py on disk, and a store made by
    # other code is rightly not reused.  Should the code on disk change during the test itself, it is
    # run once more on a new cache.
    _again_on_new_code(_two_writers_then_a_reader, shot, tmp_path)


def _again_on_new_code(check, shot, tmp_path) -> None:
    """``check(cache, a, b)`` on the shot, and once more on a new cache should the code on disk have
    changed while it ran (see above)."""
    code = _code_on_disk()
    try:
        check(shot[0], shot[1], shot[2])
    except AssertionError:
        if _code_on_disk() == code:
            raise
        cache = tmp_path / "again" / "cache"
        uniform_cache(cache, step=(1, 0, 0))
        check(cache, shot[1], shot[2])


def _advect_process(cache, window: str, key, out, *extra):
    """``vdbflow advect`` of ``cache`` with ``--window window`` in a process of its own (started)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[1]), env_path()]))
    argv = [sys.executable, "-m", "vdbflow.cli", "advect", str(cache), "--keyframe", str(key)]
    argv += ["--camera", CAM_SPEC, "--window", window, "--out", str(cache.parent / out), *extra]
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True)


def _two_writers_then_a_reader(cache, a, b):
    from vdbflow.io import history
    from vdbflow.io.result import load_result

    def advect(key, out, *extra):
        return _advect_process(cache, "max_age=3;shift=1,0,0", key, out, *extra)  # merged whole: stored

    procs = [advect(a, f"p{i}.npz") for i in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert all("stored there" in o for o in outs)
    stores = _stores(cache)
    assert stores and not [d for d in stores if d.name.startswith(".")]  # no temporary folder left
    # a new process with the changed drawing reuses every field (it computes none: it stores none) and
    # gives a cold run's result bit for bit
    warm, cold = advect(b, "warm.npz"), advect(b, "cold.npz", "--no-window-cache")
    outs = [p.communicate(timeout=600)[0] for p in (warm, cold)]
    assert [p.returncode for p in (warm, cold)] == [0, 0], outs
    got = re.search(r"history window: (\d+) substep fields reused from \S+, (\d+) stored there", outs[0])
    assert got and int(got[1]) > 5 and int(got[2]) == 0, outs[0]
    _same(load_result(cache.parent / "warm.npz"), load_result(cache.parent / "cold.npz"))
    # the two built the cache's history index at once: one valid index, no temporary folder left
    assert [d.name.startswith(".") for d in (cache / history.HISTORY_DIR).iterdir()] == [False]
    history._code_digest.cache_clear()  # the reading code's digest as on disk now, as the writers took it
    assert MotionSequence.open(cache).history is not None


def env_path() -> str:
    return os.environ.get("PYTHONPATH", "")


def test_the_cli_stores_by_default_and_not_with_no_window_cache(shot, capsys):
    from vdbflow.cli import main
    from vdbflow.io.history import HISTORY_DIR
    from vdbflow.io.result import load_result

    cache, a, _, _ = shot
    out_dir = cache.parent
    # a window whose remembered voxels move is merged whole: its fields are stored
    argv = ["advect", str(cache), "--keyframe", str(a), "--camera", CAM_SPEC, "--window", "max_age=3;shift=1,0,0"]
    assert main([*argv, "--out", str(out_dir / "r.npz"), "--no-window-cache"]) == 0
    assert not (cache / STORE_DIR).exists() and not (cache / HISTORY_DIR).exists()
    assert "history window" not in capsys.readouterr().out
    assert main([*argv, "--out", str(out_dir / "r.npz")]) == 0
    assert "0 substep fields reused" in capsys.readouterr().out
    assert main([*argv, "--out", str(out_dir / "r2.npz")]) == 0
    out = capsys.readouterr().out
    assert "0 stored there" in out and "0 substep fields reused" not in out
    # one that stays put is merged only at the points' leaves, from the history index the first run built
    argv = ["advect", str(cache), "--keyframe", str(a), "--camera", CAM_SPEC, "--window", "max_age=3"]
    assert main([*argv, "--out", str(out_dir / "cold.npz"), "--no-window-cache"]) == 0
    assert main([*argv, "--out", str(out_dir / "lazy.npz")]) == 0
    assert "merged at the points' leaves from the history index" in capsys.readouterr().out
    x, y = load_result(out_dir / "cold.npz"), load_result(out_dir / "lazy.npz")
    assert np.array_equal(x.xyz_ws, y.xyz_ws) and np.array_equal(x.inside, y.inside)


def test_a_store_on_storage_that_refuses_writes_is_still_read(shot, monkeypatch):
    cache, a, b, cam = shot
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=WindowStore(cache), **OPTS)
    cold = advect_keyframe(MotionSequence.open(cache), b, cam, **OPTS)

    def refuse(*args, **kw):
        raise PermissionError(30, "Read-only file system")

    monkeypatch.setattr("os.utime", refuse)  # the recently-used stamp cannot be set
    monkeypatch.setattr("tempfile.mkdtemp", refuse)
    st = WindowStore(cache)
    warm = advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=st, **OPTS)
    assert st.reused > 5 and st.written == 0
    _same(warm, cold)


def _field(rng, *, inactive=0.0, ages_hi=13, leaves=5):
    from vdbflow.core.grid import SparseGrid
    from vdbflow.core.transform import Transform
    from vdbflow.field.window import WindowState

    masks = rng.random((leaves, 8, 8, 8)) < 0.4
    values = rng.normal(size=(leaves, 8, 8, 8, 3)).astype(np.float32)
    values[~masks] = inactive
    g = SparseGrid(
        name="v",
        transform=Transform.uniform(0.5),
        value_type="vec3s",
        leaf_origins=(np.arange(leaves * 3, dtype=np.int32).reshape(leaves, 3) * 8),
        leaf_values=values,
        leaf_masks=masks,
        background=np.zeros(3, np.float32),
    )
    ages = rng.integers(min(0, ages_hi), max(ages_hi, 1), size=masks.shape).astype(np.int32)
    return g, WindowState(grid=g, ages=ages, carry=np.array([0.25, 0, -0.5]), time=0.1, merges=4)


@pytest.mark.parametrize(
    "inactive, ages_hi, packed_as",
    [(0.0, 13, "|u1"), (-0.0, 300, "<u2"), (7.5, -3, "<i4")],  # -0.0 is not +0.0: every value is stored
)
def test_the_smaller_format_gives_the_arrays_back_bit_for_bit(inactive, ages_hi, packed_as):
    """Format 2: bits for the mask, the narrowest type for the ages, the active values alone when every
    inactive one is +0.0, blosc over each: decoded, every array is the computed one, bit for bit."""
    import io

    from vdbflow.field.windowstore import _packed, _unpacked

    g, st = _field(np.random.default_rng(7), inactive=inactive, ages_hi=ages_hi)
    arrays, layout = _packed(g, st)
    assert layout["sparse"] == (np.signbit(inactive) == 0 and inactive == 0.0)
    assert layout["ages"][2] == packed_as
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    in_memory = g.leaf_values.nbytes + g.leaf_masks.nbytes + st.ages.nbytes
    assert len(buf.getvalue()) < (0.5 if layout["sparse"] else 0.9) * in_memory  # random values: barely compress
    with np.load(io.BytesIO(buf.getvalue()), allow_pickle=False) as z:
        origins, values, masks, ages, background, carry = _unpacked(z, layout)
    for got, want in ((origins, g.leaf_origins), (values, g.leaf_values), (masks, g.leaf_masks), (ages, st.ages)):
        assert got.dtype == want.dtype and got.shape == want.shape
        np.testing.assert_array_equal(got.view(np.uint8), np.ascontiguousarray(want).view(np.uint8))
    np.testing.assert_array_equal(carry, st.carry)
    # a layout that does not fit its arrays (another shape, a hostile size) is a miss, not a crash
    bad = {**layout, "values": [layout["values"][0], [10**9, 8, 8, 8, 3]]}
    with np.load(io.BytesIO(buf.getvalue()), allow_pickle=False) as z:
        assert _unpacked(z, bad) is None
    bad = {**layout, "masks": [layout["masks"][0], [6, 8, 8, 8]], "values": [layout["values"][0], [6, 8, 8, 8, 3]]}
    bad["ages"] = [layout["ages"][0], [6, 8, 8, 8], layout["ages"][2]]
    with np.load(io.BytesIO(buf.getvalue()), allow_pickle=False) as z:
        assert _unpacked(z, bad) is None


def test_a_store_of_the_older_format_is_refused_and_replaced(shot, monkeypatch):
    """A store written by format 1 (the arrays as in memory) under today's digest is not read: its fields
    are merged again, the result is the cold one, and the folder is rewritten in today's format."""
    from vdbflow.field import windowstore

    cache, a, b, cam = shot
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=WindowStore(cache), **OPTS)
    sizes = {d: sum(f.stat().st_size for f in d.iterdir()) for d in _stores(cache)}
    raw = 0
    for d in _stores(cache):  # made into format 1's: its index says so, its files hold the raw arrays
        idx = json.loads((d / "index.json").read_text())
        idx["format"] = 1
        for e in idx["entries"].values():
            e.pop("layout")
        (d / "index.json").write_text(json.dumps(idx))
        raw += sum(f.stat().st_size for f in d.glob("*.npz"))
    cold = advect_keyframe(MotionSequence.open(cache), b, cam, **OPTS)
    reads = _counting_reads(monkeypatch)
    st = WindowStore(cache)
    warm = advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=st, **OPTS)
    _same(warm, cold)
    assert st.reused == 0 and len(reads) >= 8 and st.written > 5
    for d in _stores(cache):
        assert json.loads((d / "index.json").read_text())["format"] == windowstore._FORMAT
    assert set(sizes) == set(_stores(cache))  # the same digests, the folders replaced
    # and the format is part of the digest: a real store of format 1 lives in another folder, never read
    seq = MotionSequence.open(cache)
    kw = dict(window=HistoryWindow(max_age=3), frame=None, chain=("fields", False, (None, 0)), relative=False)
    today = windowstore.chain_digest(seq, **kw)
    monkeypatch.setattr(windowstore, "_FORMAT", 1)
    assert today is not None and windowstore.chain_digest(seq, **kw) != today


def test_a_smaller_store_put_in_place_during_a_swap_does_not_push_out_the_larger(shot, monkeypatch):
    import shutil

    cache, a, b, cam = shot
    shifted = dict(window=Window(HistoryWindow(max_age=3, shift=(1, 0, 0))))
    # a run over a shorter span: the forward chain's store holds fewer fields
    advect_keyframe(MotionSequence.open(cache), a, cam, frames=(1.0, 3.0), fields_memo=WindowStore(cache), **shifted)
    small = {d.name: len(json.loads((d / "index.json").read_text())["entries"]) for d in _stores(cache)}
    copies = {n: cache.parent / f"copy-{n}" for n in small}
    for n, c in copies.items():
        shutil.copytree(cache / STORE_DIR / n, c)
    n_copies = len(copies)
    # the whole span reuses them and swaps in larger stores; another process, between the two renames
    # of the swap, puts its copy of the smaller one back in place first (once a store)
    real = os.rename

    def rename(src, dst):
        real(src, dst)
        src = Path(src)
        if ".old-" in Path(dst).name and src.name in copies:  # once a store
            shutil.copytree(copies.pop(src.name), src)

    monkeypatch.setattr(os, "rename", rename)
    st = WindowStore(cache)
    advect_keyframe(MotionSequence.open(cache), a, cam, fields_memo=st, **shifted)
    monkeypatch.undo()
    assert st.reused > 0 and st.written > 0 and len(copies) < n_copies  # it did get in between
    after = {d.name: len(json.loads((d / "index.json").read_text())["entries"]) for d in _stores(cache)}
    assert after.keys() == small.keys() and all(after[n] >= small[n] for n in small)
    assert any(after[n] > small[n] for n in small)  # the larger store in place, not the one that got in between
    assert not [d for d in (cache / STORE_DIR).iterdir() if d.name.startswith(".")]  # no old or temporary left
    reads = _counting_reads(monkeypatch)
    again = WindowStore(cache)
    advect_keyframe(MotionSequence.open(cache), b, cam, fields_memo=again, **shifted)
    assert reads == [] and again.written == 0


# -- the lazy window's atlases on disk (a history index: the window merged at the points' leaves) -------
def _indexed(tmp_path, rng, *, staggered=False):
    """A cold sequence and the same one with a history index, opened "from a cache" (a ``motion.json``
    and a file per grid, whose sizes and times the digest takes)."""
    import dataclasses

    from test_lazy import FPS, S, _grids, _with_history

    grids = _grids(rng)
    if staggered:
        grids = [g.replace(grid_class="staggered") for g in grids]
    times = np.arange(S) / FPS
    whole, indexed = _with_history(tmp_path, grids, times, staggered=staggered)
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "motion.json").write_text('{"fps": 24}')
    sources = []
    for k in range(S):
        (cache / f"vel.{k:04d}.vdb").write_bytes(b"grid %d" % k)
        sources.append(str(cache / f"vel.{k:04d}.vdb"))
    return whole, dataclasses.replace(indexed, cache_dir=cache, sources=tuple(sources)), times


def _no_merge(monkeypatch) -> list:
    """Counts the lazy window's interval merges (none: every interval sampled from stored atlases)."""
    from vdbflow.field import lazy

    calls = []
    real = lazy.interval_kernel
    monkeypatch.setattr(lazy, "interval_kernel", lambda *a: calls.append(1) or real(*a))
    return calls


def _atlas_rows(folder: Path) -> np.ndarray:
    """An atlas folder's rows: per interval its first grid, keys' count and offset, its fields' offsets."""
    from vdbflow.field.windowstore import _ROW

    idx = json.loads((folder / "index.json").read_text())
    tables = np.fromfile(folder / "tables.bin", np.int64)
    return tables[idx["rows"] : idx["rows"] + idx["intervals"] * _ROW].reshape(-1, _ROW)


def _atlas_chains(cache: Path) -> list:
    """The atlas chains' folders (each a folder of segments)."""
    return [d for d in _stores(cache) if d.name[0] != "." and not (d / "index.json").exists()]


def _atlas_folders(cache: Path) -> list:
    """Every atlas chain's segments (each written by one call: the intervals it merged), oldest first."""
    return [s for d in _atlas_chains(cache) for s in sorted(d.iterdir())]


def _bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.iterdir())


@pytest.mark.parametrize(
    "order, steps, frame, backward, interp, staggered",
    [
        (1, 1, None, False, "linear", False),
        (2, 3, "turning", False, "linear", False),
        (3, 1, None, True, "linear", False),
        (4, 3, "turning", True, "hold", False),
        (4, 1, None, False, "linear", True),
        (2, 3, "turning", False, "hold", True),
    ],
)
def test_stored_atlases_give_a_new_process_the_cold_result_bit_for_bit(
    tmp_path, rng, monkeypatch, order, steps, frame, backward, interp, staggered
):
    from test_lazy import _points, _turning
    from test_lazy import _same as same
    from vdbflow.core.camera import CameraTrack
    from vdbflow.field.frames import Frame
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng, staggered=staggered)
    fr = None  # a frame that turns faster and faster: a camera track (a callable one has no digest)
    if frame is not None:
        ts = np.linspace(times[0], times[-1], 4 * len(times))
        fr = Frame.from_track(CameraTrack(ts, tuple(Camera(camera_to_world=_turning(t)) for t in ts)), name="turning")
    t0, t1 = (times[30] + 0.01, times[3]) if backward else (times[5] + 0.01, times[-1])
    kw = dict(window=HistoryWindow(max_age=8), frame=fr, order=order, steps_per_substep=steps, progress=False)
    kw.update(time_interpolation=interp, method="active", window_from=t0 + 0.2 if backward else t0 - 0.2)
    pts = _points(rng)
    cold = advect_sequence(whole, pts, t0, t1, **kw)
    assert cold.inside.mean() > 0.15  # the points do see the field
    first = WindowStore(indexed.cache_dir)
    same(cold, advect_sequence(indexed, pts, t0, t1, fields_memo=first, **kw))
    n = (len(cold.times) - 1) // steps
    assert first.merged == n and first.sampled == 0
    (folder,) = _atlas_folders(indexed.cache_dir)
    assert {"index.json", "tables.bin", "values.bin", "masks.bin"} == {f.name for f in folder.iterdir()}
    rows = _atlas_rows(folder)  # an interval's two fields (at the same leaves) share their lookup table
    assert (rows[:, 9] < 0).all() if interp == "hold" else (rows[:, 3] == rows[:, 9]).all()
    merges = _no_merge(monkeypatch)
    again = WindowStore(indexed.cache_dir)  # what a new process makes
    same(cold, advect_sequence(indexed, pts, t0, t1, fields_memo=again, **kw))
    assert again.sampled == n and again.merged == 0 and merges == []
    assert _atlas_folders(indexed.cache_dir) == [folder] and not [
        d for d in _stores(indexed.cache_dir) if d.name[0] == "."
    ]


def test_a_moved_drawing_merges_where_it_leaves_the_stored_leaves_and_stores_them(tmp_path, rng, monkeypatch):
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False, window_from=times[2])
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    # an interval's first field at the leaves of the last one's second, the same bytes: written once
    rows = _atlas_rows(_atlas_folders(indexed.cache_dir)[0])
    assert {tuple(r) for r in rows[:, 3:9]} & {tuple(r) for r in rows[:, 9:15]}
    (seg0,) = _atlas_folders(indexed.cache_dir)
    files0 = {f.name: (f.stat().st_ino, f.stat().st_size) for f in seg0.iterdir()}
    for shift, inside in ((0.05, True), (6.0, False)):  # a fraction of a voxel, then leaves away
        moved = pts + rng.normal(scale=shift, size=pts.shape) * (np.arange(len(pts))[:, None] < 5)
        st = WindowStore(indexed.cache_dir)
        same(advect_sequence(whole, moved, t0, t1, **kw), advect_sequence(indexed, moved, t0, t1, fields_memo=st, **kw))
        assert (st.merged == 0 and st.sampled > 0) if inside else st.merged > 0
        segs = _atlas_folders(indexed.cache_dir)
        if not inside:  # a new segment of the intervals merged alone; the stored one not rewritten
            assert len(segs) == 2 and segs[0] == seg0 and len(_atlas_rows(segs[1])) == st.merged
            assert {f.name: (f.stat().st_ino, f.stat().st_size) for f in seg0.iterdir()} == files0
        merges = _no_merge(monkeypatch)  # what it merged was stored: the same drawing again merges nothing
        st = WindowStore(indexed.cache_dir)
        same(advect_sequence(whole, moved, t0, t1, **kw), advect_sequence(indexed, moved, t0, t1, fields_memo=st, **kw))
        assert st.merged == 0 and merges == []
        monkeypatch.undo()
    # the first drawing again: its segment is still there, nothing merged
    merges = _no_merge(monkeypatch)
    st = WindowStore(indexed.cache_dir)
    same(advect_sequence(whole, pts, t0, t1, **kw), advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
    assert st.merged == 0 and merges == [] and len(_atlas_folders(indexed.cache_dir)) == 2
    monkeypatch.undo()
    # a shorter span reads the stored intervals it has, and leaves the others stored
    st = WindowStore(indexed.cache_dir)
    advect_sequence(indexed, moved, t0, times[20], fields_memo=st, **kw)
    assert st.merged == 0 and st.sampled > 0
    assert len(_atlas_rows(_atlas_folders(indexed.cache_dir)[0])) > st.sampled


def test_stored_atlases_are_refused_when_an_input_changed(tmp_path, rng):
    from test_lazy import _points
    from vdbflow.field.sequence import advect_sequence

    _, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    for change in ("max_age", "interp", "start", "index"):
        ch = dict(kw)
        if change == "max_age":
            ch["window"] = HistoryWindow(max_age=7)
        elif change == "interp":
            ch["time_interpolation"] = "hold"
        elif change == "start":
            ch["window_from"] = times[3]
        else:  # a sample file changed: the cache's history index is another (its digest: the files')
            indexed.history.meta["digest"] = "e" * 32
        store = WindowStore(indexed.cache_dir)
        advect_sequence(indexed, pts, t0, t1, fields_memo=store, **ch)
        assert store.sampled == 0 and store.merged > 0, change
    assert len(_atlas_folders(indexed.cache_dir)) == 5


@pytest.mark.parametrize(
    "damage",
    [
        "truncated values",
        "truncated masks",
        "truncated tables",
        "corrupt tables",
        "corrupt index",
        "rows",
        "sizes 1e400",
        "components 1e400",
        "nested index",
    ],
)
def test_a_damaged_atlas_folder_is_a_miss_and_is_written_again(tmp_path, rng, monkeypatch, damage):
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    (folder,) = _atlas_folders(indexed.cache_dir)
    if damage.startswith("truncated"):
        f = folder / f"{damage.split()[1]}.bin"
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    elif damage == "corrupt tables":
        data = bytearray((folder / "tables.bin").read_bytes())
        data[len(data) // 3] ^= 0x40  # a leaf table's entry: sampled, it would read out of its atlas
        (folder / "tables.bin").write_bytes(bytes(data))
    else:
        idx = json.loads((folder / "index.json").read_text())
        if damage == "corrupt index":
            (folder / "index.json").write_text(json.dumps(idx)[:-40])
        elif damage == "nested index":  # JSON nested deeper than the parser recurses
            (folder / "index.json").write_text(json.dumps(idx)[:-1] + ', "x": ' + "[" * 10**5 + "]" * 10**5 + "}")
        elif damage.endswith("1e400"):  # a number JSON reads as infinity: int() of it overflows
            text, field = json.dumps(idx), damage.split()[0]
            new = '"sizes": [1e400, ' if field == "sizes" else f'"{field}": 1e400, "_": '
            (folder / "index.json").write_text(
                text.replace('"sizes": [' if field == "sizes" else f'"{field}": ', new, 1)
            )
        else:  # the intervals' rows said to start elsewhere: other numbers read as offsets
            idx["rows"] -= 7
            (folder / "index.json").write_text(json.dumps(idx))
    st = WindowStore(indexed.cache_dir)
    same(advect_sequence(whole, pts, t0, t1, **kw), advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
    assert st.sampled == 0 and st.merged > 0
    merges = _no_merge(monkeypatch)  # written again whole
    st = WindowStore(indexed.cache_dir)
    advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw)
    assert st.merged == 0 and merges == []


def _one_segment(tmp_path, rng):
    """A drawing advected through an indexed cache, its atlases stored: the whole-field and indexed
    sequences, the advection's options, the points, the span, and the one segment written."""
    from test_lazy import _points
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    (folder,) = _atlas_folders(indexed.cache_dir)
    return whole, indexed, kw, pts, t0, t1, folder


@pytest.mark.parametrize("written", ['"soon"', "NaN", "1e400", "[1]"])
def test_a_segment_whose_written_time_is_not_a_number_is_still_read_as_the_oldest(tmp_path, rng, monkeypatch, written):
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, kw, pts, t0, t1, folder = _one_segment(tmp_path, rng)
    idx = json.loads((folder / "index.json").read_text())
    (folder / "index.json").write_text(json.dumps(idx).replace('"written": ', f'"written": {written}, "_": ', 1))
    merges = _no_merge(monkeypatch)  # ("written" is not in its SHA-256: the rest checks, so it is read)
    st = WindowStore(indexed.cache_dir)
    same(advect_sequence(whole, pts, t0, t1, **kw), advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
    assert st.merged == 0 and st.sampled > 0 and merges == []


def test_stored_atlases_are_bounded_and_mapped_only_within_the_cap(tmp_path, rng, monkeypatch):
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.core import limits
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    cold = advect_sequence(whole, pts, t0, t1, **kw)
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    (folder,) = _atlas_folders(indexed.cache_dir)
    full = _bytes(folder)
    n = len(_atlas_rows(folder))
    small = WindowStore(indexed.cache_dir, max_bytes=full // 3)  # the stored segment is over its bound: not read
    same(cold, advect_sequence(indexed, pts, t0, t1, fields_memo=small, **kw))
    assert small.sampled == 0
    (part,) = _atlas_folders(indexed.cache_dir)  # the bound removed it for one within it, of fewer intervals
    assert _bytes(part) <= full // 3 and part != folder
    assert 0 < len(_atlas_rows(part)) < n
    st = WindowStore(indexed.cache_dir)  # the rest merged and added as a second segment: both read after
    advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw)
    assert st.sampled == len(_atlas_rows(part)) and st.merged == n - st.sampled
    segs = _atlas_folders(indexed.cache_dir)
    assert len(segs) == 2 and sum(len(_atlas_rows(d)) for d in segs) == n
    sizes = [sum((d / f).stat().st_size for f in ("tables.bin", "values.bin", "masks.bin")) for d in segs]
    for cap, sampled in ((min(sizes) - 1, 0), (max(sizes), None), (sum(sizes), n)):
        # the segments mapped while their bytes fit the cap (the newest first): none, one, both
        monkeypatch.setattr(limits, "memory_cap", lambda cap=cap: cap)
        st = WindowStore(indexed.cache_dir)
        same(cold, advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
        newest = len(_atlas_rows(segs[1]))
        assert st.sampled == (newest if sampled is None else sampled), cap
        added = _atlas_folders(indexed.cache_dir)
        assert added[:2] == segs and len(added) == 2 + (st.merged > 0)
        for d in added[2:]:  # what it merged again, added: removed, so the next cap sees the two
            shutil.rmtree(d)


def test_a_longer_span_under_a_bound_between_one_and_two_stored_spans_stays_within_it_and_is_read(tmp_path, rng):
    # a short span stored, then the whole span with a bound of 1.3 times that segment: what this call
    # merges is added, the bound then removes the least recently used; every later process reads some
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0 = _points(rng), times[5] + 0.01
    advect_sequence(indexed, pts, t0, times[20], fields_memo=WindowStore(indexed.cache_dir), **kw)
    (first,) = _atlas_folders(indexed.cache_dir)
    bound = int(1.3 * _bytes(first))
    cold = advect_sequence(whole, pts, t0, times[-1], **kw)
    for process in range(3):
        st = WindowStore(indexed.cache_dir, max_bytes=bound)
        same(cold, advect_sequence(indexed, pts, t0, times[-1], fields_memo=st, **kw))
        stored = sum(f.stat().st_size for f in (indexed.cache_dir / STORE_DIR).rglob("*") if f.is_file())
        assert stored <= bound and st.sampled > 0 and st.merged > 0, process  # (the span needs more than it)


def test_two_calls_on_one_chain_with_other_points_both_settle(tmp_path, rng, monkeypatch):
    # --emit auto's probe (an end's ray, elsewhere, a shorter span) and then the main backward pass:
    # the same chain; each adds a segment of its own, and from the second process on both sample all
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    t_key = times[30] + 0.01
    calls = [(_points(rng, 8) + [0, 0, 9.0], times[20]), (_points(rng), times[3])]  # the probe, the pass
    for process in range(3):
        merges = _no_merge(monkeypatch)
        for pts, t1 in calls:
            st = WindowStore(indexed.cache_dir)
            got = advect_sequence(indexed, pts, t_key, t1, fields_memo=st, **kw)
            same(advect_sequence(whole, pts, t_key, t1, **kw), got)
            assert st.sampled > 0 and st.merged == 0 if process else st.merged > 0, process
        assert bool(merges) == (process == 0)
        monkeypatch.undo()
    assert len(_atlas_chains(indexed.cache_dir)) == 1 and len(_atlas_folders(indexed.cache_dir)) == 2


@pytest.mark.parametrize("when", ["while it is opened", "after it is mapped"])
def test_a_segment_the_bound_removes_under_a_reader(tmp_path, rng, monkeypatch, when):
    # removed while the reader opens its files: a miss, merged again; once mapped: still read (a
    # local file system keeps a map's pages after the unlink; docs/advection.md: not so over NFS)
    from test_lazy import _same as same
    from vdbflow.field import windowstore
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, kw, pts, t0, t1, folder = _one_segment(tmp_path, rng)
    real_files, real_reached = windowstore._folder_files, windowstore._Atlases.atlas_reached

    @contextlib.contextmanager
    def removed_after_the_index(path):
        with real_files(path) as fopen:

            def opened(name):
                if name != "index.json":
                    shutil.rmtree(path)
                return fopen(name)

            yield opened

    def removed_then_reached(self, *a):
        shutil.rmtree(folder, ignore_errors=True)
        return real_reached(self, *a)

    if when == "while it is opened":
        monkeypatch.setattr(windowstore, "_folder_files", removed_after_the_index)
    else:
        monkeypatch.setattr(windowstore._Atlases, "atlas_reached", removed_then_reached)
    st = WindowStore(indexed.cache_dir)
    same(advect_sequence(whole, pts, t0, t1, **kw), advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
    assert not folder.exists()
    if when == "while it is opened":
        assert st.sampled == 0 and st.merged > 0
    else:
        assert st.merged == 0 and st.sampled > 0


def test_two_processes_storing_atlases_at_once_leave_one_folder_a_third_reads(shot, tmp_path):
    _again_on_new_code(_two_atlas_writers_then_a_reader, shot, tmp_path)


def _two_atlas_writers_then_a_reader(cache, a, b):
    from vdbflow.io.result import load_result

    MotionSequence.open(cache).with_history()  # the index first: the writers sample the window lazily

    def advect(key, out, *extra):
        return _advect_process(cache, "max_age=3", key, out, *extra)

    procs = [advect(a, f"p{i}.npz") for i in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    # (one may start after the other has put its folder in place: then it samples some of it)
    assert all(re.search(r"\d+ intervals sampled from the atlases kept in \S+, \d+ merged", o) for o in outs), outs
    assert len(_atlas_chains(cache)) == 2  # the forward and the backward pass's chains
    assert 2 <= len(_atlas_folders(cache)) <= 4  # a segment of each writer's (unless it merged nothing)
    assert not [d for d in (cache / STORE_DIR).iterdir() if d.name.startswith(".")]  # no temporary folder left
    warm, cold = advect(a, "warm.npz"), advect(a, "cold.npz", "--no-window-cache")
    outs = [p.communicate(timeout=600)[0] for p in (warm, cold)]
    assert [p.returncode for p in (warm, cold)] == [0, 0], outs
    got = re.search(r"(\d+) intervals sampled from the atlases kept in \S+, (\d+) merged", outs[0])
    assert got and int(got[1]) > 5 and int(got[2]) == 0, outs[0]
    x, y = load_result(cache.parent / "warm.npz"), load_result(cache.parent / "cold.npz")
    _same(x, y)


def test_an_atlas_folder_is_read_from_the_folder_opened_even_when_another_is_swapped_in(tmp_path):
    from vdbflow.field.windowstore import _folder_files

    a = tmp_path / "store" / "d"
    a.mkdir(parents=True)
    (a / "index.json").write_text("old")
    with _folder_files(a) as fopen:
        with fopen("index.json") as fh:
            assert fh.read() == b"old"
        a.rename(tmp_path / "store" / ".d.old")  # another writer swaps its folder in
        a.mkdir()
        (a / "index.json").write_text("new")
        with fopen("index.json") as fh:
            assert fh.read() == b"old"  # the folder it opened, not the one now at its path


def _held_commits(monkeypatch) -> list:
    """Stops every atlas chain's commit (and close) of the calls made until undone, so two calls write
    at once: returns the chains held, each put in place later by ``_commit_held``."""
    from vdbflow.field.windowstore import _Atlases

    held = []
    monkeypatch.setattr(_Atlases, "commit", lambda self: held.append(self))
    monkeypatch.setattr(_Atlases, "close", lambda self: None)
    return held


def _commit_held(held: list) -> None:
    from vdbflow.field.windowstore import _Atlases

    for chain in held:
        _Atlases.commit(chain)


def _moved(rng, pts, shift):
    return pts + rng.normal(scale=shift, size=pts.shape) * (np.arange(len(pts))[:, None] < 5)


def test_two_writers_adding_segments_at_once_keep_both(tmp_path, rng, monkeypatch):
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    (seg0,) = _atlas_folders(indexed.cache_dir)
    drawings = [_moved(rng, pts, 6.0), _moved(rng, pts, 6.0)]
    held = _held_commits(monkeypatch)  # both open the stored segment, neither's segment in place yet
    for d in drawings:
        st = WindowStore(indexed.cache_dir)
        same(advect_sequence(whole, d, t0, t1, **kw), advect_sequence(indexed, d, t0, t1, fields_memo=st, **kw))
        assert held[-1].misses > 0  # (counted into the store when it closes)
    monkeypatch.undo()
    assert len(held) == 2 and all(h.tmp is not None for h in held)
    _commit_held(held)  # one after the other, each from what it opened: both segments kept beside the first
    segs = _atlas_folders(indexed.cache_dir)
    assert len(segs) == 3 and segs[0] == seg0 and not [d for d in _stores(indexed.cache_dir) if d.name[0] == "."]
    for d in (pts, *drawings):  # each drawing's intervals found in the segment its writer added
        merges = _no_merge(monkeypatch)
        st = WindowStore(indexed.cache_dir)
        same(advect_sequence(whole, d, t0, t1, **kw), advect_sequence(indexed, d, t0, t1, fields_memo=st, **kw))
        assert st.merged == 0 and merges == []
        monkeypatch.undo()


def test_a_reader_while_a_writer_adds_a_segment(tmp_path, rng, monkeypatch):
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field import windowstore
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    moved = _moved(rng, pts, 6.0)
    held = _held_commits(monkeypatch)
    advect_sequence(indexed, moved, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    monkeypatch.undo()
    # a reader of the first drawing opens the chain; the writer's segment goes in after its first interval
    real = windowstore._Atlases.atlas_reached

    def reached_then_add(self, *a):
        if held:
            _commit_held([held.pop()])
        return real(self, *a)

    monkeypatch.setattr(windowstore._Atlases, "atlas_reached", reached_then_add)
    st = WindowStore(indexed.cache_dir)
    same(advect_sequence(whole, pts, t0, t1, **kw), advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
    monkeypatch.undo()
    assert held == [] and st.merged == 0 and st.sampled > 0 and len(_atlas_folders(indexed.cache_dir)) == 2
    merges = _no_merge(monkeypatch)  # the next reader maps the added segment too
    st = WindowStore(indexed.cache_dir)
    same(advect_sequence(whole, moved, t0, t1, **kw), advect_sequence(indexed, moved, t0, t1, fields_memo=st, **kw))
    assert st.merged == 0 and merges == []


@pytest.mark.parametrize("damage", ["values", "masks", "tables", "index"])
def test_a_truncated_segment_is_a_miss_and_the_others_are_still_read(tmp_path, rng, monkeypatch, damage):
    from test_lazy import _points
    from test_lazy import _same as same
    from vdbflow.field.sequence import advect_sequence

    whole, indexed, times = _indexed(tmp_path, rng)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    advect_sequence(indexed, pts, t0, t1, fields_memo=WindowStore(indexed.cache_dir), **kw)
    moved = _moved(rng, pts, 6.0)
    st = WindowStore(indexed.cache_dir)
    advect_sequence(indexed, moved, t0, t1, fields_memo=st, **kw)
    merged = st.merged
    seg0, seg1 = _atlas_folders(indexed.cache_dir)
    f = seg1 / ("index.json" if damage == "index" else f"{damage}.bin")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    st = WindowStore(indexed.cache_dir)  # the first drawing: the first segment, whole
    same(advect_sequence(whole, pts, t0, t1, **kw), advect_sequence(indexed, pts, t0, t1, fields_memo=st, **kw))
    assert st.merged == 0 and st.sampled > 0
    st = WindowStore(indexed.cache_dir)  # the moved one: what the truncated segment held is merged again
    same(advect_sequence(whole, moved, t0, t1, **kw), advect_sequence(indexed, moved, t0, t1, fields_memo=st, **kw))
    assert st.merged == merged
    assert _atlas_folders(indexed.cache_dir)[:2] == [seg0, seg1] and len(_atlas_folders(indexed.cache_dir)) == 3

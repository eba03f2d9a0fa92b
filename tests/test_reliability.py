"""Issue 14: caches that lie are refused, memory is freed, failures are one clear line.

One test (or a few) per numbered defect of the issue; docs/reliability.md names them.
"""

from __future__ import annotations

import gc
import json
import os
import shutil
import tracemalloc

import numpy as np
import pytest

from conftest import SAMPLES
from test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache
from vdbflow import MotionSequence, SequenceError, read_grid, read_grids, write_grids
from vdbflow.cli import main
from vdbflow.io.manifest import DIGEST_KEY, write_manifest


def _advect(tmp_path, cache, capsys):
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    rc = main(["advect", str(cache), "--keyframe", str(key), "--camera", CAM_SPEC, "--out", str(tmp_path / "r.npz")])
    return rc, capsys.readouterr().err


def _with_digest(man, digest):
    """Stamp every file of a uniform cache and its manifest with an export digest."""
    import dataclasses

    for s in man.samples:
        g = read_grid(s.path)
        write_grids(s.path, [g.replace(metadata={**g.metadata, DIGEST_KEY: digest})])
    write_manifest(dataclasses.replace(man, extra={"export_digest": digest}))


# -- 1. files that do not belong to the cache ------------------------------------------------------


def test_a_file_of_another_time_is_refused_naming_it(tmp_path, capsys):
    man = uniform_cache(tmp_path / "c")
    a, b = man.samples[3].path, man.samples[4].path
    shutil.copyfile(a, b)  # the file of substep 3 put in place of substep 4
    with pytest.raises(SequenceError) as e:
        MotionSequence.open(tmp_path / "c")
    msg = str(e.value)
    assert str(b) in msg and repr(man.samples[3].time) in msg and repr(man.samples[4].time) in msg
    rc, err = _advect(tmp_path, tmp_path / "c", capsys)
    assert rc == 1 and err.startswith("error: ") and str(b) in err and "Traceback" not in err


def test_a_file_of_another_export_is_refused_naming_both_digests(tmp_path, capsys):
    man = uniform_cache(tmp_path / "c")
    _with_digest(man, "aaaa")
    MotionSequence.open(tmp_path / "c")  # consistent: fine
    s = man.samples[5]
    g = read_grid(s.path)
    write_grids(s.path, [g.replace(metadata={**g.metadata, DIGEST_KEY: "bbbb"})])
    rc, err = _advect(tmp_path, tmp_path / "c", capsys)
    assert rc == 1 and str(s.path) in err and "'bbbb'" in err and "'aaaa'" in err
    # a file with no digest at all, in a cache whose manifest has one
    write_grids(s.path, [g.replace(metadata={k: v for k, v in g.metadata.items() if k != DIGEST_KEY})])
    with pytest.raises(SequenceError, match="no export digest"):
        MotionSequence.open(tmp_path / "c")


# -- 3. NaN / Inf velocities -------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_velocity_is_refused_with_file_and_voxel(tmp_path, capsys, bad):
    man = uniform_cache(tmp_path / "c")
    s = man.samples[2]
    g = read_grid(s.path)
    vals = g.leaf_values.copy()
    ijk = g.coords()[17]
    leaf = int(np.flatnonzero((g.leaf_origins == (ijk // 8) * 8).all(axis=1))[0])
    x, y, z = ijk - g.leaf_origins[leaf]
    vals[leaf, x, y, z, 1] = bad
    write_grids(s.path, [g.replace(leaf_values=vals)])
    rc, err = _advect(tmp_path, tmp_path / "c", capsys)
    assert rc == 1 and "Traceback" not in err
    assert str(s.path) in err and f"voxel {tuple(int(v) for v in ijk)}" in err and "non-finite" in err
    assert not (tmp_path / "r.npz").exists()


def test_inspect_json_is_valid_json_with_null_for_nan(tmp_path, capsys):
    man = uniform_cache(tmp_path / "c")
    g = read_grid(man.samples[0].path)
    vals = g.leaf_values.copy()
    vals[g.leaf_masks] = np.nan
    p = tmp_path / "nan.vdb"
    write_grids(p, [g.replace(leaf_values=vals, metadata={**g.metadata, "vdbflow_time": float("inf")})])
    assert main(["inspect", str(p), "--json"]) == 0
    out = capsys.readouterr().out
    doc = json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))
    grid = doc["grids"][0]
    assert grid["value_range"]["min"] is None and grid["metadata"]["vdbflow_time"] is None


# -- 4. read_grids frees each file's bytes without the garbage collector -----------------------------


def test_reading_a_file_many_times_without_gc_does_not_grow_memory():
    path = SAMPLES / "mjurczyk-openvdb__sphere.vdb"
    size = path.stat().st_size
    read_grids(path)  # compile / import once
    gc.collect()
    gc.disable()
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for _ in range(10):
            grids = read_grids(path)
            del grids
            g = read_grid(path)
            del g
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
        gc.enable()
    # with the cycle, every read kept the file's bytes (and more): 20 reads >= 20 x size
    assert grown < 8 * size, f"memory grew by {grown / 2**20:.1f} MiB over 20 reads of a {size / 2**20:.2f} MiB file"


# -- 2. one export at a time in a cache folder -------------------------------------------------------


def _motion(frames=(1, 6), v=(24.0, 6.0, 0.0)):
    from test_export_writer import _motion as m

    return m(frames=frames, v=v)


def test_a_second_export_with_other_settings_is_refused_with_the_pid(tmp_path):
    from vdbflow import ExportError
    from vdbflow import export_motion
    from vdbflow.export.lock import CacheLock

    out = tmp_path / "c"
    out.mkdir()
    running = CacheLock(out, "another-digest")  # an export with other settings, still running
    try:
        assert running.alone
        with pytest.raises(ExportError, match=rf"another export is writing {out} \(pid {os.getpid()}\) with other"):
            export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)
        assert not (out / "vel").exists() and not (out / "motion.json").exists()
        # a chunk of the same export (same digest) shares the lock, and does not clean up its temporaries
        chunk = CacheLock(out, "another-digest")
        assert not chunk.alone
        chunk.release()
    finally:
        running.release()
    s = export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)  # released: fine
    assert s.written == s.files == 12


def _moving_stage(path):
    from test_export_usd import QUAD, _stage

    return _stage(path, points=lambda f: QUAD + [0.5 * f, 0.0, 0.0])


# -- 5. OSError / MemoryError at a command's edge: one line, exit 1 ------------------------------------


def _one_line_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_render_out_onto_an_existing_file_or_under_a_file(tmp_path, capsys):
    from test_cmd_advect_render import synthetic_result
    from vdbflow.io.result import save_result

    res = tmp_path / "r.npz"
    save_result(res, synthetic_result())
    taken = tmp_path / "taken"
    taken.write_text("x")
    err = _one_line_error(capsys, ["render", str(res), "--out", str(taken), "--formats", "svg", "--quiet"])
    assert f"{taken}: exists and is not a folder" in err
    err = _one_line_error(capsys, ["render", str(res), "--out", str(taken / "sub"), "--formats", "svg", "--quiet"])
    assert str(taken / "sub") in err
    assert taken.read_text() == "x"


def test_export_onto_a_read_only_or_impossible_folder(tmp_path, capsys, monkeypatch):
    import errno
    import pathlib

    scene = _moving_stage(tmp_path / "s.usda")
    taken = tmp_path / "taken"
    taken.write_text("x")
    err = _one_line_error(
        capsys, ["export", str(scene), "--out", str(taken / "c"), "--voxel-size", "0.5", "--quiet", "--no-usd"]
    )
    assert str(taken / "c") in err
    real_mkdir = pathlib.Path.mkdir

    def read_only(self, *a, **k):
        if self.name == "ro":
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(self))
        return real_mkdir(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "mkdir", read_only)
    err = _one_line_error(
        capsys, ["export", str(scene), "--out", str(tmp_path / "ro"), "--voxel-size", "0.5", "--quiet", "--no-usd"]
    )
    assert err == f"error: {tmp_path / 'ro'}: Read-only file system\n"


def test_memory_error_at_the_edge_is_one_line(tmp_path, capsys, monkeypatch):
    import vdbflow.io.result

    def no_memory(path):
        raise MemoryError()

    monkeypatch.setattr(vdbflow.io.result, "load_result", no_memory)
    err = _one_line_error(capsys, ["render", str(tmp_path / "r.npz"), "--out", str(tmp_path / "o")])
    assert "out of memory" in err and "vdbflow render" in err


# -- 6. bounds on the work asked for -----------------------------------------------------------------


def test_export_plans_over_the_limits_are_refused_before_writing(tmp_path):
    from vdbflow import ExportError
    from vdbflow import export_motion

    out = tmp_path / "c"
    with pytest.raises(ExportError, match=r"12,000,000 files, over the limit of 100,000.*--max-files"):
        export_motion(_motion(), out, voxel_size=0.5, substeps=2_000_000, progress=False)
    with pytest.raises(ExportError, match=r"12 files of about .* over the limit of 97.7 KiB.*--max-bytes"):
        export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False, max_bytes=100_000)
    assert not out.exists()
    s = export_motion(_motion(frames=(1, 2)), out, voxel_size=0.5, substeps=3, progress=False, max_files=6)
    assert s.written == 6
    with pytest.raises(ExportError, match="would write 9 files, over the limit of 6"):
        export_motion(_motion(frames=(1, 3)), tmp_path / "d", voxel_size=0.5, substeps=3, progress=False, max_files=6)


def test_export_command_refuses_two_million_substeps_at_once(tmp_path):
    import subprocess
    import sys

    scene = _moving_stage(tmp_path / "s.usda")
    # the timeout only guards against the old behaviour (writing for minutes); it is not a speed claim
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vdbflow.cli",
            "export",
            str(scene),
            "--out",
            str(tmp_path / "c"),
            "--voxel-size",
            "0.5",
            "--substeps",
            "2000000",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1 and r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "--max-files" in r.stderr and not (tmp_path / "c").exists()


# -- 8. reproducibility and durability ---------------------------------------------------------------


def _bytes_of(folder):
    return {p.relative_to(folder): p.read_bytes() for p in sorted((folder / "vel").glob("*.vdb"))}


def test_files_are_bit_equal_across_restarts_pieces_and_reruns(tmp_path):
    import random

    from vdbflow import export_motion

    m = _motion(frames=(1, 12))
    kw = dict(voxel_size=0.5, substeps=3, progress=False, write_usd=False)
    whole = export_motion(m, tmp_path / "whole", **kw)
    ref = _bytes_of(tmp_path / "whole")
    assert len(ref) == 36
    # an identical export gives byte-equal files (no random UUID)
    export_motion(m, tmp_path / "again", **kw)
    assert _bytes_of(tmp_path / "again") == ref
    # restarts: files lost at random, redone by resuming
    shutil.copytree(tmp_path / "whole", tmp_path / "restart")
    files = [tmp_path / "restart" / s.file for s in whole.manifest.samples]
    for p in random.Random(1).sample(files, 12):
        p.unlink()
    assert export_motion(m, tmp_path / "restart", **kw).written == 12
    assert _bytes_of(tmp_path / "restart") == ref
    # render-farm pieces
    for a, b in [(1, 3), (4, 7), (8, 12)]:
        export_motion(m, tmp_path / "farm", frames=(a, b), **kw)
    assert _bytes_of(tmp_path / "farm") == ref


def test_resume_removes_stale_temporary_files_only(tmp_path):
    from vdbflow import export_motion

    out = tmp_path / "c"
    export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False, write_usd=False)
    stale = [out / "vel" / "vel.0003.01.vdb.k2j3h4.tmp", out / ".motion.json.x8y9.tmp"]
    for p in stale:
        p.write_bytes(b"half a file")
    mine = out / "vel" / "notes.tmp"
    mine.write_text("not ours")
    export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False, write_usd=False)
    assert not any(p.exists() for p in stale) and mine.exists()


def test_every_vdb_and_the_folders_are_fsynced_before_the_manifest(tmp_path, monkeypatch):
    from vdbflow import export_motion

    synced = []
    real = os.fsync

    def record(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(os, "fsync", record)
    out = tmp_path / "c"
    s = export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False, write_usd=False)
    manifest_at = next(i for i, p in enumerate(synced) if ".motion.json." in p)
    before = synced[:manifest_at]
    assert len([p for p in before if p.endswith(".tmp") and "/vel/" in p]) == s.files
    assert str(out / "vel") in before and str(out) in before


# -- 7. silent drops and misleading messages ---------------------------------------------------------

BAD_SVG = """<svg xmlns="http://www.w3.org/2000/svg" width="96" height="64" data-frame="2">
<path id="good" d="M 40 30 C 45 34 50 30 55 34" stroke="black" fill="none"/>
<path id="cut" d="M 10 10 L 20 20 L abc" stroke="black" fill="none"/>
<path id="junk" d="garbage" stroke="black" fill="none"/>
</svg>
"""


def test_svg_malformed_paths_warn_by_name_or_are_refused_with_strict(tmp_path, capsys):
    from vdbflow import StrokeError
    from vdbflow.io.keyframes import DroppedElementWarning, read_svg

    p = tmp_path / "key.svg"
    p.write_text(BAD_SVG)
    with pytest.warns(DroppedElementWarning) as rec:
        k = read_svg(p)
    assert [s.name for s in k.strokes] == ["good"]
    msgs = [str(w.message) for w in rec]
    assert len(msgs) == 2 and "'cut'" in msgs[0] and "'junk'" in msgs[1] and all(str(p) in m for m in msgs)
    with pytest.raises(StrokeError, match=r"element 'cut': malformed path data"):
        read_svg(p, strict=True)
    man = uniform_cache(tmp_path / "c")
    base = ["advect", str(man.cache_dir), "--keyframe", str(p), "--camera", CAM_SPEC, "--out", str(tmp_path / "r.npz")]
    assert main(base) == 0
    err = capsys.readouterr().err
    assert err.count("warning: ") == 2 and "'cut'" in err and "'junk'" in err and "Traceback" not in err
    err = _one_line_error(capsys, base + ["--strict"])
    assert "'cut'" in err and "--strict" in err


def test_svg_with_too_many_points_is_refused_before_parsing_naming_the_file(tmp_path):
    from vdbflow import StrokeError
    from vdbflow.io.keyframes import MAX_POINTS, read_keyframe

    p = tmp_path / "huge.svg"
    pts = " ".join(f"{i % 90},{i % 60}" for i in range(MAX_POINTS + 1))
    p.write_text(
        f'<svg xmlns="http://www.w3.org/2000/svg" width="96" height="64">'
        f'<polyline points="{pts}" stroke="black" fill="none"/></svg>'
    )
    with pytest.raises(StrokeError, match=rf"{p}: the drawing holds about {MAX_POINTS + 1:,} points"):
        read_keyframe(p)
    j = tmp_path / "huge.json"
    j.write_text(
        json.dumps(
            {
                "schema": "vdbflow.strokes",
                "version": 1,
                "width": 96,
                "height": 64,
                "strokes": [{"points": [[1, 2]] * (MAX_POINTS + 1)}],
            }
        )
    )
    with pytest.raises(StrokeError, match=rf"{j}: the strokes hold"):
        read_keyframe(j)


def test_backward_frame_ranges_get_a_clear_message(capsys, tmp_path):
    for cmd in (["advect", "c", "--keyframe", "k.svg", "--out", "r.npz"], ["render", "r.npz", "--out", "o"]):
        with pytest.raises(SystemExit) as e:
            main(cmd + ["--frames", "4:1"])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "needs LAST >= FIRST" in err and "as many cameras" not in err


@pytest.mark.parametrize("kind", ["folder", "fifo", "loop", "dangling"])
def test_a_sample_that_is_not_a_file_is_named_for_what_it_is(tmp_path, kind):
    man = uniform_cache(tmp_path / "c")
    p = man.samples[2].path
    p.unlink()
    if kind == "folder":
        p.mkdir()
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "loop":
        os.symlink(p.name + ".b", p)
        os.symlink(p.name, str(p) + ".b")
    else:
        os.symlink(tmp_path / "nowhere.vdb", p)
    want = {
        "folder": "are folders",
        "fifo": "are FIFOs",
        "loop": "are symlink loops",
        "dangling": "are links to nothing",
    }[kind]
    with pytest.raises(SequenceError, match=rf"1 of {len(man.samples)} sample files {want}.*{man.samples[2].file}"):
        MotionSequence.open(tmp_path / "c")


def test_huge_positions_give_a_clean_message():
    from vdbflow import ExportError
    from vdbflow import array_motion, export_motion

    pts = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [1e30, 2, 0]], float)
    motion = array_motion(
        [1.0, 2.0, 3.0], np.stack([pts, pts + 1, pts + 2]), np.array([[0, 1, 2], [0, 2, 3]]), fps=24.0
    )
    with pytest.raises(ExportError) as e:
        export_motion(motion, "/nonexistent/never", voxel_size=0.5, progress=False)
    msg = str(e.value)
    assert "2e+30" in msg and "9223372036854775808" not in msg and "beyond" in msg


def test_render_shape_errors_name_the_npz(tmp_path, capsys):
    from test_cmd_advect_render import synthetic_result
    from vdbflow.io.result import save_result

    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    with np.load(p, allow_pickle=False) as z:
        d = dict(z)
    for change in (
        {"xyz_ws": d["xyz_ws"][:, :-1]},
        {"xyz_ws": np.full_like(d["xyz_ws"], np.nan)},
        {"times": d["times"] + np.r_[np.zeros(len(d["times"]) - 1), np.inf]},
        {"fps": np.float64(0)},
    ):
        bad = tmp_path / "bad.npz"
        np.savez(bad, **{**d, **change})
        err = _one_line_error(capsys, ["render", str(bad), "--out", str(tmp_path / "o"), "--formats", "svg"])
        assert err.startswith(f"error: {bad}: ")

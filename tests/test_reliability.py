"""Issue 14: caches that lie are refused, memory is freed, failures are one clear line.

One test (or a few) per numbered defect of the issue; docs/reliability.md names them.
"""

from __future__ import annotations

import gc
import json
import shutil
import tracemalloc

import numpy as np
import pytest

from conftest import SAMPLES
from test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache
from vdbflow import MotionSequence, SequenceError, read_grid, read_grids, write_grids
from vdbflow.cli import main
from vdbflow.manifest import DIGEST_KEY, write_manifest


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
        for _ in range(40):
            grids = read_grids(path)
            del grids
            g = read_grid(path)
            del g
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
        gc.enable()
    # with the cycle, every read kept the file's bytes (and more): 80 reads >= 80 x size
    assert grown < 8 * size, f"memory grew by {grown / 2**20:.1f} MiB over 80 reads of a {size / 2**20:.2f} MiB file"

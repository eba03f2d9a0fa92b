"""motion.json: round trip, naming, and the reader's clear errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vdbflow import SequenceError, Transform
from vdbflow.io.manifest import (
    MANIFEST_JSON,
    make_manifest,
    read_manifest,
    sample_file,
    write_manifest,
)


def _cache(tmp_path, *, touch=True, frames=(1, 3), substeps=4):
    m = make_manifest(
        tmp_path,
        fps=24.0,
        substeps=substeps,
        voxel_size=0.5,
        transform=Transform.uniform(0.5, (1.0, -2.0, 0.25)),
        frames=frames,
        prims=("/bird/body", "/bird/wing_l"),
        dilation=3,
    )
    if touch:
        for s in m.samples:
            s.path.parent.mkdir(parents=True, exist_ok=True)
            s.path.write_bytes(b"x")
    write_manifest(m)
    return m


def test_sample_file_names_are_time_codes():
    assert sample_file(1, 0) == "vel/vel.0001.00.vdb"
    assert sample_file(144, 9, substeps=10) == "vel/vel.0144.90.vdb"
    assert sample_file(7, 5, substeps=250) == "vel/vel.0007.020.vdb"
    assert sample_file(-1, 0, substeps=4) == "vel/vel.-001.00.vdb"  # Houdini's $F4 padding of -1
    assert sample_file(-1, 1, substeps=4) == "vel/vel.-000.75.vdb"  # time code -0.75
    names = [sample_file(f, s, substeps=12) for f in (9, 10) for s in range(12)]
    assert names == sorted(names) and len(set(names)) == 24


@pytest.mark.parametrize("substeps", [1, 3, 4, 10])
def test_sample_files_are_one_time_ordered_sequence_for_fileseq_and_index(tmp_path, substeps):
    """fileseq (subframes) and ``vdbflow index``'s $FF see one sequence, pre-roll first, in time order."""
    import random
    from decimal import Decimal

    import fileseq

    from vdbflow.io.patterns import find_sequence

    codes = [f + s / substeps for f in range(-2, 4) for s in range(substeps)]
    names = [sample_file(math.floor(tc), round((tc - math.floor(tc)) * substeps), substeps=substeps) for tc in codes]
    shuffled = names[:]
    random.Random(3).shuffle(shuffled)
    seqs = fileseq.findSequencesInList([n.split("/")[1] for n in shuffled], allow_subframes=True)
    assert len(seqs) == 1, seqs
    got = [float(x) for x in seqs[0].frameSet()]
    np.testing.assert_allclose(got, codes, atol=0.006)  # the names' decimals, in time order
    assert [Decimal(str(x)) for x in got] == sorted(Decimal(str(x)) for x in got)
    (tmp_path / "vel").mkdir()
    for n in names:
        (tmp_path / n).write_bytes(b"")
    found = find_sequence(tmp_path / "vel" / "vel.$FF.vdb", substeps=substeps)
    assert [f.path.name for f in found] == [n.split("/")[1] for n in names]


def test_round_trip(tmp_path):
    m = _cache(tmp_path)
    r = read_manifest(tmp_path)
    assert r.grid == "vel" and r.fps == 24.0 and r.substeps == 4
    assert r.dt == pytest.approx(1 / 96)
    assert r.voxel_size == 0.5
    assert r.transform == m.transform
    assert np.allclose(r.transform.translation, (1.0, -2.0, 0.25))
    assert r.frames == (1, 3)
    assert len(r.samples) == 12
    assert r.prims == ("/bird/body", "/bird/wing_l") and r.dilation == 3
    s = r.samples[5]
    assert (s.frame, s.substep) == (2, 1)
    assert s.time_code == pytest.approx(2.25)
    assert s.time == pytest.approx(2.25 / 24)
    assert s.path.is_absolute() and s.path == (tmp_path / "vel/vel.0002.25.vdb").absolute()
    assert np.all(np.diff(r.times) > 0)


def test_nearest_sample_is_the_one_closest_in_time(tmp_path):
    _cache(tmp_path)
    r = read_manifest(tmp_path)
    assert r.nearest(2.25 / 24) == r.samples[5]
    assert r.nearest(2.3 / 24) == r.samples[5] and r.nearest(2.4 / 24) == r.samples[6]
    assert r.nearest(-10.0) == r.samples[0] and r.nearest(10.0) == r.samples[-1]


def test_reader_accepts_the_json_file_path_and_sorts_samples(tmp_path):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    doc["samples"].reverse()
    doc["future_key"] = {"kept": True}
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    r = read_manifest(tmp_path / MANIFEST_JSON)
    assert [s.time for s in r.samples] == sorted(s.time for s in r.samples)
    assert r.extra == {"future_key": {"kept": True}}
    assert r.to_json()["future_key"] == {"kept": True}


def test_missing_manifest(tmp_path):
    with pytest.raises(SequenceError, match="no motion cache manifest"):
        read_manifest(tmp_path)


def test_not_json(tmp_path):
    (tmp_path / MANIFEST_JSON).write_text("{not json")
    with pytest.raises(SequenceError, match="not a readable JSON"):
        read_manifest(tmp_path)


@pytest.mark.parametrize("schema", ["other.thing", None, 3])
def test_unknown_schema(tmp_path, schema):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    doc["schema"] = schema
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match="unknown schema"):
        read_manifest(tmp_path)


def test_newer_version(tmp_path):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    doc["version"] = 2
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match="version 2 is newer"):
        read_manifest(tmp_path)


def test_missing_sample_files_are_named(tmp_path):
    m = _cache(tmp_path)
    m.samples[4].path.unlink()
    with pytest.raises(SequenceError, match=r"1 of 12 sample files are missing: vel/vel\.0002\.00\.vdb"):
        read_manifest(tmp_path)
    assert len(read_manifest(tmp_path, check_files=False).samples) == 12


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("fps", "24", "'fps' has the wrong type"),
        ("substeps", 0, "must be positive"),
        ("dt", 0.5, "does not equal"),
        ("transform", [[1, 0], [0, 1]], "transform"),
        ("frames", [1], "frames"),
        ("samples", [], "no samples"),
    ],
)
def test_bad_fields(tmp_path, key, value, message):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    doc[key] = value
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match=message):
        read_manifest(tmp_path)


def test_duplicate_times_and_escaping_paths(tmp_path):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    doc["samples"][1]["time"] = doc["samples"][0]["time"]
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match="share the time"):
        read_manifest(tmp_path)
    doc = json.loads(json.dumps(doc))
    doc["samples"][1]["time"] = 1.0
    doc["samples"][1]["file"] = "../elsewhere.vdb"
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match="must be relative"):
        read_manifest(tmp_path)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"frame": True}, r"sample 5: 'frame' has the wrong type \(bool\)"),
        ({"substep": 1.0}, r"sample 5: 'substep' has the wrong type \(float\)"),
        ({"time": "0.1"}, r"sample 5: 'time' has the wrong type \(str\)"),
        ({"time_code": None}, r"sample 5: 'time_code' has the wrong type"),
        ({"time": math.inf}, r"sample 5: non-finite time"),
        ({"time_code": 10**400}, r"sample 5: non-finite time"),  # an integer no float holds
        ({"file": 3}, r"sample 5: 'file' has the wrong type \(int\)"),
        ({"file": "/abs/vel.vdb"}, r"sample 5: file '/abs/vel.vdb' must be relative"),
        ({"file": "vel/../../x.vdb", "frame": True}, r"sample 5: file .* must be relative"),  # the first check
        (None, r"sample 5 is not an object"),
    ],
)
def test_a_bad_sample_is_named_with_what_is_wrong(tmp_path, change, message):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    if change is None:
        doc["samples"][5] = [1, 2]
    else:
        doc["samples"][5].update(change)
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match=message):
        read_manifest(tmp_path)


def test_a_sample_without_a_key_is_named(tmp_path):
    _cache(tmp_path)
    doc = json.loads((tmp_path / MANIFEST_JSON).read_text())
    del doc["samples"][5]["substep"]
    (tmp_path / MANIFEST_JSON).write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match="sample 5: missing key 'substep'"):
        read_manifest(tmp_path)


def test_the_files_are_checked_on_their_own_as_read_manifest_checks_them(tmp_path):
    from vdbflow.io.manifest import check_sample_files

    m = _cache(tmp_path)
    check_sample_files(read_manifest(tmp_path))
    m.samples[7].path.unlink()
    unchecked = read_manifest(tmp_path, check_files=False)
    with pytest.raises(SequenceError) as a:
        check_sample_files(unchecked)
    with pytest.raises(SequenceError) as b:
        read_manifest(tmp_path)
    assert str(a.value) == str(b.value) and "1 of 12 sample files are missing" in str(a.value)


def test_write_is_atomic_and_leaves_no_temporaries(tmp_path):
    _cache(tmp_path)
    before = (tmp_path / MANIFEST_JSON).read_text()
    _cache(tmp_path)
    assert (tmp_path / MANIFEST_JSON).read_text() == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_make_manifest_rejects_bad_settings(tmp_path):
    t = Transform.uniform(1.0)
    with pytest.raises(SequenceError, match="empty"):
        make_manifest(tmp_path, fps=24, substeps=2, voxel_size=1.0, transform=t, frames=(5, 4))
    with pytest.raises(SequenceError, match="substeps"):
        make_manifest(tmp_path, fps=24, substeps=0, voxel_size=1.0, transform=t, frames=(1, 2))


def test_caches_in_the_earlier_naming_are_still_read(tmp_path):
    """vel.FFFF.SS (substep index) names from earlier vdbflow: the manifest names them, so they read."""
    m = _cache(tmp_path)
    doc = json.loads((tmp_path / "motion.json").read_text())
    for s in doc["samples"]:
        old = f"vel/vel.{s['frame']:04d}.{s['substep']:02d}.vdb"
        (tmp_path / s["file"]).rename(tmp_path / old)
        s["file"] = old
    (tmp_path / "motion.json").write_text(json.dumps(doc))
    r = read_manifest(tmp_path)
    assert [s.file for s in r.samples][:2] == ["vel/vel.0001.00.vdb", "vel/vel.0001.01.vdb"]
    np.testing.assert_allclose(r.times, m.times)

"""The fuzz campaign's own checks: its reproducers stay fixed, and its runner tells failures apart."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import fuzz  # noqa: E402
import targets  # noqa: E402
from vdbflow import VdbflowError  # noqa: E402


def _inputs(folder):
    return [p for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix in (".vdb", ".svg", ".json", ".npz")]


@pytest.mark.parametrize("path", _inputs(HERE / "reproducers") + _inputs(HERE / "corpus"), ids=lambda p: p.name)
def test_reproducers_and_corpus_raise_only_vdbflow_errors(path):
    target = {".vdb": "vdb", ".svg": "svg", ".json": "json", ".npz": "npz"}[path.suffix]
    try:
        targets.run(target, path.read_bytes())
    except VdbflowError:
        pass


def test_the_corpus_covers_every_target():
    corpus = fuzz.load_corpus(list(targets.TARGETS))
    assert all(len(corpus[t]) >= 1 for t in targets.TARGETS) and len(corpus["vdb"]) >= 10


def test_mutations_are_reproducible_from_the_seed():
    import random

    corpus = fuzz.load_corpus(["vdb", "svg"])
    for t in ("vdb", "svg"):
        a = [fuzz.mutate(t, corpus[t][0][1], corpus[t], random.Random(5)) for _ in range(3)]
        b = [fuzz.mutate(t, corpus[t][0][1], corpus[t], random.Random(5)) for _ in range(3)]
        assert a == b and a[0][0] != corpus[t][0][1]


def _fake(kind):
    def f(data, path):
        if kind == "refuse":
            raise VdbflowError("refused")
        if kind == "bug":
            raise KeyError("a bug")
        if kind == "hang":
            time.sleep(60)
        if kind == "segv":
            os.kill(os.getpid(), signal.SIGSEGV)
        if kind == "hog":
            x = b"x" * (160 << 20)  # touched pages: RSS grows
            assert x
        if kind == "huge":
            bytearray(4 << 30)  # beyond the address-space cap

    return f


@pytest.mark.parametrize(
    "kind, outcome",
    [
        ("ok", "ok"),
        ("refuse", "VdbflowError"),
        ("bug", "exception:KeyError"),
        ("hang", "hang"),
        ("segv", "crash:SIGSEGV"),
        ("hog", "rss"),
        ("huge", "exception:MemoryError"),
    ],
)
def test_the_runner_classifies_each_outcome(monkeypatch, kind, outcome):
    monkeypatch.setitem(targets.TARGETS, "fake", ".bin")
    monkeypatch.setitem(targets._RUN, "fake", _fake(kind))
    # a short timeout only where a hang is wanted: the machine may be loaded
    runner = fuzz.Runner(timeout=2.0 if kind == "hang" else 60.0, as_headroom_mb=1024, rss_cap_mb=64)
    got, detail, seconds, growth = runner.run("fake", b"data")
    assert got == outcome, detail
    assert fuzz.is_failure(got) == (kind not in ("ok", "refuse"))

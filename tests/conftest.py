"""Shared fixtures: paths to test data, seeded RNGs, the libopenvdb oracle."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

DATA = pathlib.Path(__file__).parent / "data"
SAMPLES = DATA / "vdb-samples"


@pytest.fixture
def rng():
    return np.random.default_rng(20181213)


@pytest.fixture(scope="session")
def pyopenvdb():
    """libopenvdb's own Python module. Never skipped: tests marked ``pyopenvdb``
    are deselected explicitly where it cannot exist (the numpy-2 run)."""
    import pyopenvdb as vdb

    return vdb


def sample_files():
    files = sorted(SAMPLES.glob("*.vdb"))
    assert files, f"no sample .vdb files in {SAMPLES}"
    return files


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say how many libopenvdb cross-checks ran, so CI logs show they were not skipped."""
    ran = [r for r in terminalreporter.stats.get("passed", []) if "pyopenvdb" in r.keywords]
    failed = [r for r in terminalreporter.stats.get("failed", []) if "pyopenvdb" in r.keywords]
    terminalreporter.write_line(f"libopenvdb (pyopenvdb) cross-checks: {len(ran)} passed, {len(failed)} failed")

"""Shared fixtures: paths to test data, seeded RNGs, the libopenvdb oracle; each test's CPU time."""

from __future__ import annotations

import pathlib
import resource
import time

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


#: nodeid -> (wall seconds, CPU seconds) of each test run (setup, call and teardown)
_TIMES: dict[str, tuple[float, float]] = {}


def _cpu_seconds() -> float:
    """User + system time of this process's threads (numba's included) and of its waited-for children."""
    return sum(
        r.ru_utime + r.ru_stime for r in map(resource.getrusage, (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    )


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    w0, c0 = time.perf_counter(), _cpu_seconds()
    yield
    _TIMES[item.nodeid] = (time.perf_counter() - w0, _cpu_seconds() - c0)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say how many libopenvdb cross-checks ran, so CI logs show they were not skipped; with
    ``--durations=N``, also the N tests that took the most CPU time (on a shared machine their wall
    time says more about the load than about the test)."""
    n = config.getoption("durations", None)
    if n and _TIMES:
        terminalreporter.write_sep("=", f"{n} most CPU time (wall s, cpu s; the cpu of dask's workers is not counted)")
        for nodeid, (wall, cpu) in sorted(_TIMES.items(), key=lambda kv: -kv[1][1])[:n]:
            terminalreporter.write_line(f"{wall:8.2f} {cpu:8.2f}  {nodeid}")
        wall, cpu = map(sum, zip(*_TIMES.values()))
        terminalreporter.write_line(f"{wall:8.2f} {cpu:8.2f}  all {len(_TIMES)} tests")
    ran = [r for r in terminalreporter.stats.get("passed", []) if "pyopenvdb" in r.keywords]
    failed = [r for r in terminalreporter.stats.get("failed", []) if "pyopenvdb" in r.keywords]
    terminalreporter.write_line(f"libopenvdb (pyopenvdb) cross-checks: {len(ran)} passed, {len(failed)} failed")

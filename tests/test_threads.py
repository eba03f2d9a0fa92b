"""numpy's BLAS runs on one thread inside vdbflow's heavy calls (export, advection, render, the CLI),
and the caller's setting comes back afterwards."""

from __future__ import annotations

import os
import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import vdbflow
from vdbflow import MotionSequence, SparseGrid, Transform, advect_sequence
from vdbflow.core.threads import one_blas_thread


def _blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def _cores() -> int:
    """The cores this process may run on: OpenBLAS caps its threads at them (1 on a 1-core runner)."""
    return len(os.sched_getaffinity(0))


def _given_back(caller: dict) -> None:
    """Each BLAS library has the caller's threads again (one loaded since, scipy's: as many as it
    starts with, two where the cores allow)."""
    now = {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
    assert {p: n for p, n in now.items() if p in caller} == caller
    assert _cores() < 2 or set(now.values()) == {2}


@pytest.fixture
def two_blas_threads():
    """The caller's own setting: two BLAS threads (numpy's wheels bring OpenBLAS), as many as the
    cores allow; each library's threads under it (filepath -> threads)."""
    assert _blas_threads(), "numpy has no BLAS library threadpoolctl can see"
    with threadpool_limits(limits=2, user_api="blas"):
        caller = {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
        assert set(caller.values()) == {2} or _cores() < 2
        yield caller
        _given_back(caller)  # after the call


def test_the_limit_holds_inside_and_is_given_back(two_blas_threads):
    with one_blas_thread():
        assert set(_blas_threads()) == {1}
    _given_back(two_blas_threads)


def test_advection_runs_with_one_blas_thread(two_blas_threads):
    seen = []

    def frame(t):  # a callable reference frame is evaluated during the integration
        seen.append(_blas_threads())
        return np.eye(4)

    r = np.arange(-2, 3)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    g = SparseGrid.from_coords(ijk, np.tile(np.float32([1, 0, 0]), (len(ijk), 1)), transform=Transform.uniform(1.0))
    seq = MotionSequence.from_grids([g, g], np.array([0.0, 1.0]))
    tj = advect_sequence(seq, [[0.0, 0, 0]], 0.0, 1.0, frame=frame, progress=False)
    assert tj.xyz_ws[-1, 0, 0] == pytest.approx(1.0)
    assert seen and all(set(s) == {1} for s in seen)


def test_render_runs_with_one_blas_thread(two_blas_threads, tmp_path, monkeypatch):
    import vdbflow.app.render as render_app
    from vdbflow.core.camera import Camera
    from vdbflow.core.strokes import Stroke, StrokeStyle

    seen = []
    real = render_app.write_image

    def spy(*a, **k):
        seen.append(_blas_threads())
        return real(*a, **k)

    monkeypatch.setattr(render_app, "write_image", spy)
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=18)
    s = Stroke(cam.pixel_to_world([(5, 10), (40, 10)], [15, 15], 48, 24), degree=1, style=StrokeStyle(width=3))
    out = vdbflow.render_frames([(1, 0.0, [s])], cam, tmp_path, formats=["png"], width=48, height=24)
    assert len(out["png"]) == 1 and seen == [[1] * len(seen[0])]


def test_the_cli_runs_its_command_with_one_blas_thread(two_blas_threads, monkeypatch, capsys):
    from vdbflow import cli

    import argparse

    seen = []

    class Parser:  # build_parser(only) stand-in
        def __init__(self, only=None):
            self.only = only

        def parse_args(self, argv):
            return argparse.Namespace(command="probe", _run=lambda args: seen.append(_blas_threads()) or 0)

    monkeypatch.setattr(cli, "build_parser", Parser)
    assert cli.main(["probe"]) == 0
    assert seen and set(seen[0]) == {1}


def test_scipys_blas_that_numba_loads_at_its_first_kernel_is_limited_too():
    """numba's set-up at its first kernel imports scipy.linalg (``numba.np.linalg.ensure_blas``), which
    brings scipy's own OpenBLAS: a limit set before it loads misses it (the control: threadpoolctl's
    own limit), so one_blas_thread loads it first.  Each in a new process, where nothing has imported
    scipy yet, the first kernel loaded inside the limit."""
    import subprocess
    import sys
    from pathlib import Path

    code = """
import sys
import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits
from vdbflow.core.threads import one_blas_thread
assert 'scipy' not in sys.modules
limit = one_blas_thread() if sys.argv[1] == 'vdbflow' else threadpool_limits(limits=1, user_api='blas')
with limit:
    from vdbflow.field._kernels import first_non_finite
    first_non_finite(np.zeros(3))
    assert 'scipy.linalg' in sys.modules
    print(sorted((i['filepath'], i['num_threads']) for i in threadpool_info() if i['user_api'] == 'blas'))
"""
    env = dict(PYTHONPATH=str(Path(__file__).resolve().parents[1]), PATH="/usr/bin:/bin", OPENBLAS_NUM_THREADS="2")
    got = {}
    for how in ("vdbflow", "control"):
        out = subprocess.run([sys.executable, "-c", code, how], env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        got[how] = eval(out.stdout.strip().splitlines()[-1])
    scipys = [p for p, _ in got["control"] if "scipy" in p]
    assert len(got["control"]) >= 2 and scipys  # numpy's OpenBLAS and scipy's own
    if _cores() >= 2:  # OpenBLAS caps its threads at the cores it sees: 1 on 1 core
        assert dict(got["control"])[scipys[0]] == 2  # loaded inside the limit: not limited by it
    assert [p for p, _ in got["vdbflow"]] == [p for p, _ in got["control"]]
    assert {n for _, n in got["vdbflow"]} == {1}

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

from _child import child_json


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
    # the kernels loaded (or, with numba's cache cold, compiled) first: a compile in a reader thread
    # imports scipy.linalg there, whose OpenBLAS threadpoolctl then leaves to its controlling thread
    # (core.threads' docstring); the call below limits every BLAS loaded by then
    advect_sequence(seq, [[0.0, 0, 0]], 0.0, 1.0, progress=False)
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


_CHILD = """
import json, sys
from threadpoolctl import threadpool_info, threadpool_limits
from vdbflow.core.threads import one_blas_thread

def blas():
    return sorted((i['filepath'], i['num_threads']) for i in threadpool_info() if i['user_api'] == 'blas')

assert 'scipy' not in sys.modules and 'numpy' not in sys.modules  # as in the CLI: its parser imports no numpy
limit = one_blas_thread() if sys.argv[1] == 'vdbflow' else threadpool_limits(limits=1, user_api='blas')
finders = list(sys.meta_path)
with limit:
    same_finders = sys.meta_path == finders
    import numpy as np
    if sys.argv[2] == 'numpy':
        np.ones((64, 64)) @ np.ones((64, 64))
    elif sys.argv[2] == 'scipy':
        import scipy.spatial  # as the camera code loads it: scipy.linalg and its OpenBLAS with it
        scipy.spatial.transform.Rotation.from_matrix(np.eye(3))
    elif sys.argv[2] == 'ndimage':
        import scipy.ndimage  # scipy.special, and scipy's OpenBLAS with it, without scipy.linalg
    else:
        from vdbflow.field._kernels import first_non_finite
        first_non_finite(np.zeros(3))
    inside = blas()
same_finders = same_finders and sys.meta_path == finders
print(json.dumps(dict(inside=inside, after=blas(), scipy='scipy.linalg' in sys.modules, same_finders=same_finders)))
"""


def _child(how: str, what: str, cache=None) -> dict:
    env = dict(PATH="/usr/bin:/bin", OPENBLAS_NUM_THREADS="2")
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    return child_json(_CHILD, how, what, env=env, timeout=300)


def test_numpys_blas_is_limited_when_numpy_is_imported_after_the_call_began():
    """The CLI enters one_blas_thread before anything imports numpy (its parser imports none): the limit
    still reaches numpy's OpenBLAS (the control: threadpoolctl's own limit, set before numpy loads, misses
    it; on the demo, numpy's BLAS on two threads changed the refit curves' last bits)."""
    got = {how: _child(how, "numpy") for how in ("vdbflow", "control")}
    assert got["control"]["inside"] and not got["control"]["scipy"]
    if _cores() >= 2:
        assert {n for _, n in got["control"]["inside"]} == {2}  # loaded after the limit: not limited by it
    assert [p for p, _ in got["vdbflow"]["inside"]] == [p for p, _ in got["control"]["inside"]]
    assert {n for _, n in got["vdbflow"]["inside"]} == {1}


def test_scipys_blas_loaded_inside_the_limit_is_limited_too():
    """scipy brings its own OpenBLAS when ``scipy.linalg`` is first imported (scipy.spatial, the camera
    code's, imports it): a limit set before it loads misses it (the control: threadpoolctl's own limit);
    inside one_blas_thread it is limited as it loads, and has its own threads again after.  Each in a new
    process, where nothing has imported scipy yet."""
    got = {how: _child(how, "scipy") for how in ("vdbflow", "control")}
    scipys = [p for p, _ in got["control"]["inside"] if "scipy" in p]
    assert len(got["control"]["inside"]) >= 2 and scipys  # numpy's OpenBLAS and scipy's own
    if _cores() >= 2:  # OpenBLAS caps its threads at the cores it sees: 1 on 1 core
        assert dict(got["control"]["inside"])[scipys[0]] == 2  # loaded inside the limit: not limited by it
        assert {n for _, n in got["vdbflow"]["after"]} == {2}  # each library's own threads given back
    assert [p for p, _ in got["vdbflow"]["inside"]] == [p for p, _ in got["control"]["inside"]]
    assert {n for _, n in got["vdbflow"]["inside"]} == {1}
    assert got["vdbflow"]["same_finders"]  # the hook installed once, before: sys.meta_path never changed


def test_scipys_blas_loaded_by_scipy_special_without_scipy_linalg_is_limited_too():
    """``scipy.ndimage`` imports ``scipy.special``, which loads scipy's OpenBLAS without ``scipy.linalg``."""
    got = {how: _child(how, "ndimage") for how in ("vdbflow", "control")}
    scipys = [p for p, _ in got["control"]["inside"] if "scipy" in p]
    assert scipys and not got["control"]["scipy"]  # scipy's OpenBLAS, no scipy.linalg
    if _cores() >= 2:
        assert dict(got["control"]["inside"])[scipys[0]] == 2  # loaded inside the limit: not limited by it
        assert {n for _, n in got["vdbflow"]["after"]} == {2}
    assert [p for p, _ in got["vdbflow"]["inside"]] == [p for p, _ in got["control"]["inside"]]
    assert {n for _, n in got["vdbflow"]["inside"]} == {1}


def test_a_kernel_compiled_inside_the_limit_limits_scipys_blas_and_a_cached_one_loads_no_scipy(tmp_path):
    """numba's compiler imports scipy.linalg (its registries check scipy's BLAS): a first kernel compiled
    inside one_blas_thread has scipy's OpenBLAS limited like numpy's.  Loaded from numba's cache
    (vdbflow.core.jit), the same kernel imports no scipy.linalg at all."""
    compiled = _child("vdbflow", "kernel", cache=tmp_path)  # an empty cache: compiled here
    assert compiled["scipy"] and any("scipy" in p for p, _ in compiled["inside"])
    assert {n for _, n in compiled["inside"]} == {1}
    loaded = _child("vdbflow", "kernel", cache=tmp_path)
    assert not loaded["scipy"] and {n for _, n in loaded["inside"]} == {1}

"""numpy's BLAS runs on one thread inside vdbflow's heavy calls (export, advection, render, the CLI),
and the caller's setting comes back afterwards."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

import vdbflow
from vdbflow import MotionSequence, SparseGrid, Transform, advect_sequence
from vdbflow.core.threads import one_blas_thread


def _blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


@pytest.fixture
def two_blas_threads():
    """The caller's own setting: two BLAS threads (numpy's wheels bring OpenBLAS)."""
    assert _blas_threads(), "numpy has no BLAS library threadpoolctl can see"
    with threadpool_limits(limits=2, user_api="blas"):
        assert set(_blas_threads()) == {2}
        yield
        assert set(_blas_threads()) == {2}  # given back after the call


def test_the_limit_holds_inside_and_is_given_back(two_blas_threads):
    with one_blas_thread():
        assert set(_blas_threads()) == {1}
    assert set(_blas_threads()) == {2}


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

"""The demo's second process (vdbflow.app.beside): its tasks run with BLAS on one thread."""

from __future__ import annotations

import sys

from vdbflow.app.beside import Beside


def _blas_threads_with_scipy() -> tuple:
    from threadpoolctl import threadpool_info

    up_front = "scipy.linalg" in sys.modules
    import scipy.spatial  # noqa: F401  (scipy.linalg and scipy's own OpenBLAS with it)

    blas = {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}
    return up_front, blas


def test_the_worker_runs_its_tasks_with_one_blas_thread_and_imports_no_scipy_up_front():
    beside = Beside()
    try:
        assert beside.submit("probe", _blas_threads_with_scipy)
        rec, (up_front, blas) = beside.take("probe")
    finally:
        beside.close()
    assert rec.name == "probe" and rec.parallel
    assert not up_front  # scipy.linalg imported by the task that needs it, not by the worker's start
    assert any("scipy" in p for p in blas) and set(blas.values()) == {1}  # numpy's and scipy's OpenBLAS

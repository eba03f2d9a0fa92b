"""Threads of the libraries vdbflow calls: numpy's BLAS runs on one thread inside vdbflow's work.

vdbflow's parallel work is its own (numba kernels, Dask workers) and the image
libraries'; the BLAS calls numpy makes along the way (small matrix products:
camera projections, transforms) gain nothing from more threads.  OpenBLAS's
idle threads spin between those calls, though: measured on the demo, they
doubled the CPU time of a render (most of it kernel time in ``sched_yield``)
and took cores from the advection's numba threads, for no gain in wall time.
:func:`one_blas_thread` limits BLAS to one thread for the length of a call,
through threadpoolctl, for numpy's and scipy's OpenBLAS, and gives the
caller's setting back afterwards (an API user's own numpy work outside vdbflow
keeps its threads).  Dask's workers are
already started with one BLAS thread.
"""

from __future__ import annotations

import contextlib

__all__ = ["one_blas_thread"]


@contextlib.contextmanager
def one_blas_thread():
    """Run the body (or the decorated function) with numpy's BLAS limited to one thread."""
    # threadpoolctl limits the libraries loaded now; scipy brings its own OpenBLAS, which numba's set-up
    # at its first kernel (numba.np.linalg.ensure_blas imports scipy.linalg) and scipy's interpolation
    # load later, so it is loaded first (0.08-0.1 s, once: what numba's first kernel would pay for it
    # anyway; threadpoolctl's enter itself is about 2 ms); tests/test_threads.py shows the need
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield

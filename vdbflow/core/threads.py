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

scipy brings its own OpenBLAS, loaded when ``scipy.linalg`` or ``scipy.special``
is first imported (every scipy module that loads it imports one of the two:
``scipy.spatial`` and ``scipy.interpolate`` both, ``scipy.ndimage`` and
``scipy.fft`` the second; so does numba's compiler, whose registries check
scipy's BLAS).  threadpoolctl limits only the libraries loaded when the limit is
set, so :func:`one_blas_thread` imports numpy before it sets its limit, and
while it is active an import hook (in ``sys.meta_path`` from this module's
import on) limits scipy's OpenBLAS too as soon as either module loads it, until
the outermost call returns (then scipy's gets the threads it started with).  A process that never needs ``scipy.linalg`` never imports it:
the second ``vdbflow advect`` process of the demo's loop does not (its cached
kernels load without numba's registries, :mod:`vdbflow.core.jit`), 0.1 s of
its start-up.  ``tests/test_threads.py`` shows both.

One load is not limited: threadpoolctl lets one thread control OpenBLAS's process-wide setting (the
first to set a limit, here the caller's) and ignores the others' limits, so a scipy loaded by an
import in another thread keeps its own threads for that call.  The one such import in vdbflow is
numba's compiler's, when a kernel is compiled in a reader thread (a first run after an install or a
change of the kernels, with numba's cache cold); the next call limits it, and a cached kernel's load
imports no scipy (measured: with an empty ``NUMBA_CACHE_DIR``, scipy's OpenBLAS on 2 threads during
the compiling call, on 1 after).
"""

from __future__ import annotations

import contextlib
import importlib.machinery
import sys
import threading

__all__ = ["one_blas_thread"]

#: the scipy modules whose first import loads scipy's OpenBLAS (each other scipy module that loads
#: it imports one of them first)
_LOADS_BLAS = frozenset({"scipy.linalg", "scipy.special"})
_LOCK = threading.Lock()
_ACTIVE: list[contextlib.ExitStack] = []  # the active calls' limits, outermost first


class _ScipyBlasHook:
    """A ``sys.meta_path`` finder, installed once (at this module's import, never removed: importlib
    iterates ``sys.meta_path`` itself, so an entry inserted or removed while another thread's import
    is between finders could make that import skip one): while a one_blas_thread is active, the
    first import of ``scipy.linalg`` or ``scipy.special`` (:data:`_LOADS_BLAS`), when done, limits
    the OpenBLAS it loaded (for the outermost call's length); otherwise it finds nothing."""

    def find_spec(self, name, path=None, target=None):
        if name not in _LOADS_BLAS or not _ACTIVE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is None or not hasattr(spec.loader, "exec_module"):
            return None
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            from threadpoolctl import threadpool_limits

            with _LOCK:
                if _ACTIVE:
                    _ACTIVE[0].enter_context(threadpool_limits(limits=1, user_api="blas"))

        spec.loader.exec_module = exec_module
        return spec


_HOOK = _ScipyBlasHook()
sys.meta_path.insert(0, _HOOK)


@contextlib.contextmanager
def one_blas_thread():
    """Run the body (or the decorated function) with numpy's BLAS limited to one thread."""
    # threadpoolctl limits the libraries loaded when the limit is set: numpy (its OpenBLAS) first, so a
    # caller that has not imported it yet (the CLI: its parser imports no numpy) has it limited too
    import numpy  # noqa: F401
    from threadpoolctl import threadpool_limits

    with contextlib.ExitStack() as limits:
        limits.enter_context(threadpool_limits(limits=1, user_api="blas"))  # about 2 ms
        with _LOCK:
            _ACTIVE.append(limits)
        try:
            yield
        finally:
            with _LOCK:
                _ACTIVE.remove(limits)

"""A second process for the demo's stages that need not wait for the ones before them.

This module owns :class:`Beside`: one worker process (``spawn``ed, so it shares no threads or
locks with this one) that runs the demo's tasks in the order they are given, while this process
goes on with its own stages.  ``vdbflow demo`` is a chain of stages of which most are single
threaded; on a machine with two cores, half of the export, the Table 7.1 test, the 2D
motion-vector path, the world-relative comparison and the previews run beside the chain
(``docs/demo.md``, "Two processes").  Each task is a plain function of picklable arguments whose
outputs are files (or small values handed back); :meth:`Beside.take` waits for one and gives its
:class:`~vdbflow.app.report.Stage` record (wall and CPU time and peak memory in the worker) and
its value.  An error in a task is raised again by :meth:`Beside.take`.

The worker runs numpy's BLAS and numba's kernels on one thread each (this process has the other
core).  With fewer than two cores, or ``VDBFLOW_DEMO_PROCESSES=1``, there is no worker and the
demo runs every stage in this process (``VDBFLOW_DEMO_PROCESSES=2`` asks for the worker whatever the
cores); the outputs are the same either way.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass

__all__ = ["Beside", "ENV", "Noted", "wanted"]

#: ``VDBFLOW_DEMO_PROCESSES=1`` keeps the demo in one process
ENV = "VDBFLOW_DEMO_PROCESSES"


def wanted() -> bool:
    """Whether the demo runs a second process: ``VDBFLOW_DEMO_PROCESSES`` (1 or 2) when set, else
    when this process may run on two cores or more."""
    v = os.environ.get(ENV, "").strip()
    if v in ("1", "2"):
        return v == "2"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores >= 2


#: the worker's :func:`~vdbflow.core.threads.one_blas_thread`, entered for its life
_LIMITS = contextlib.ExitStack()


def _init() -> None:
    """The worker's set-up: one BLAS thread (``one_blas_thread`` for its life, as the frame workers':
    scipy's OpenBLAS is limited if a task loads it) and one numba thread (the demo's own process has
    the other core)."""
    from ..core.threads import one_blas_thread

    _LIMITS.enter_context(one_blas_thread())
    try:
        from ..core.jit import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover
        pass


def _warm() -> None:
    """Import what the tasks use while this process writes the scene."""
    from . import advect, distributed, metrics, render, scenes  # noqa: F401
    from ..field import sequence  # noqa: F401


@dataclass(frozen=True)
class Noted:
    """What a task returns to give its stage record a note: ``Noted(note, value)``."""

    note: str
    value: object = None


def _timed(name: str, fn, args: tuple, kwargs: dict):
    from .report import StageLog

    log = StageLog()
    with log.stage(name) as rec:
        value = fn(*args, **kwargs)
        if isinstance(value, Noted):
            rec.note, value = value.note, value.value
    rec.parallel = True
    return rec, value


class Beside:
    """The demo's second process (or none: every method then does nothing and :meth:`take` gives None)."""

    def __init__(self, enabled: bool = True):
        self.pool: ProcessPoolExecutor | None = None
        self.futures: dict[str, Future] = {}
        if enabled:
            import multiprocessing

            self.pool = ProcessPoolExecutor(
                max_workers=1, mp_context=multiprocessing.get_context("spawn"), initializer=_init
            )
            self.pool.submit(_warm)

    def __bool__(self) -> bool:
        return self.pool is not None

    def submit(self, name: str, fn, *args, **kwargs) -> bool:
        """Queue ``fn(*args, **kwargs)`` under ``name`` (a stage's name); False when there is no worker.

        A function that returns a :class:`Noted` gives its stage record that note."""
        if self.pool is None:
            return False
        self.futures[name] = self.pool.submit(_timed, name, fn, args, kwargs)
        return True

    def take(self, name: str):
        """``(Stage record, value)`` of the task ``name`` once it is done (None: none was queued)."""
        fut = self.futures.pop(name, None)
        return None if fut is None else fut.result()

    def close(self) -> None:
        """Stop the worker (tasks not yet started are dropped)."""
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
            self.futures.clear()

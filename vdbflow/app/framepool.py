"""Processes kept across the runs of ``vdbflow advect --watch`` that draw part of each run's frames.

This module owns :class:`FramePool`: worker processes (``spawn``ed, so they share no threads or
locks with this one) started once, which import the renderer and load its compiled kernel while the
first run advects, and are kept for every later run.  :func:`vdbflow.app.render.render_frames`
(``pool=``) hands each of them every n-th frame and draws the others itself, then waits for them:
the same functions on the same inputs, so the same files.  By default there is one worker fewer
than the cores this process may run on, at most 3 (none on one core; ``VDBFLOW_FRAME_WORKERS=N``
sets N).  A worker that dies leaves its frames to this process, which then draws every frame itself;
an error in a frame (a :class:`~vdbflow.VdbflowError`) is raised here as it would be in one process.
The workers ignore Ctrl-C (this process stops them).
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

__all__ = ["FramePool", "ENV", "default_workers"]

#: ``VDBFLOW_FRAME_WORKERS=N``: the number of worker processes (0: none)
ENV = "VDBFLOW_FRAME_WORKERS"


def default_workers() -> int:
    """``VDBFLOW_FRAME_WORKERS`` when set, else one fewer than this process's cores, at most 3."""
    v = os.environ.get(ENV, "").strip()
    if v.isdigit():
        return int(v)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(0, min(cores - 1, 3))


def _init() -> None:
    """A worker's set-up: Ctrl-C is this process's to handle; numba's kernels on one thread."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover
        pass


def _warm() -> int:
    """Import the renderer and load the PNG writer's kernel (once, before the first frames)."""
    import numpy as np

    from ..draw.render import skia_module
    from ..io.png import scanlines
    from . import render  # noqa: F401

    skia_module()
    scanlines(np.ones((1, 1, 4), np.float32), (0, 0, 1, 1))
    return os.getpid()


class FramePool:
    """Worker processes for :func:`vdbflow.app.render.render_frames` (see the module docstring).

    Parameters
    ----------
    workers : int or None
        How many (None: :func:`default_workers`); 0 makes an empty pool (false), which
        ``render_frames`` does not use.
    """

    def __init__(self, workers: int | None = None):
        self.workers = default_workers() if workers is None else max(0, int(workers))
        self._pool: ProcessPoolExecutor | None = None
        if self.workers:
            import multiprocessing

            self._pool = ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init
            )
            for _ in range(self.workers):
                self._pool.submit(_warm)

    def __bool__(self) -> bool:
        return self._pool is not None

    def map(self, fn, shares: list, kwargs: dict) -> list:
        """``[fn(share, **kwargs) for share in shares]``: ``shares[0]`` here, the others in the workers
        at the same time; the results in order.  ``fn`` and the shares must pickle."""
        futures = []
        for share in shares[1:] if self._pool is not None else ():
            try:
                futures.append(self._pool.submit(fn, share, **kwargs))
            except BrokenProcessPool:  # a worker died since the last run
                self.close(wait=False)
                break
        out = [fn(shares[0], **kwargs)]
        for share, fut in zip(shares[1:], futures):
            try:
                out.append(fut.result())
            except BrokenProcessPool:  # a worker died: its share here, and every share from now on
                self.close(wait=False)
                out.append(fn(share, **kwargs))
        for share in shares[1 + len(futures) :]:
            out.append(fn(share, **kwargs))
        return out

    def close(self, *, wait: bool = True) -> None:
        """Stop the workers."""
        if self._pool is not None:
            pool, self._pool = self._pool, None
            pool.shutdown(wait=wait, cancel_futures=True)
            self.workers = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""Processes kept across the runs of ``vdbflow advect --watch`` that draw part of each run's frames.

This module owns :class:`FramePool`: worker processes (``spawn``ed, so they share no threads or
locks with this one) started once, which import the renderer and load its compiled kernel while the
first run advects, and are kept for every later run.  :func:`vdbflow.app.render.render_frames`
(``pool=``) hands them runs of a few frames and draws runs itself, who is free taking the next:
the same functions on the same inputs, so the same files.  By default there is one worker fewer
than the cores this process may run on, at most 3 (none on one core; ``VDBFLOW_FRAME_WORKERS=N``
sets N).  A worker that dies leaves its frames to this process, which then draws every frame itself;
an error in a frame (a :class:`~vdbflow.VdbflowError`) is raised here as it would be in one process.
The workers ignore Ctrl-C (this process stops them).
"""

from __future__ import annotations

import os
import pickle

from ..core.errors import RenderError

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


def _serve(conn) -> None:
    """A worker: ``(fn, share, kwargs)`` from the pipe, ``("ok", fn(share, **kwargs))`` or
    ``("error", exception)`` back, until None or the pipe's end."""
    _init()
    try:
        _warm()
    except Exception:  # pragma: no cover  (a job then says what is missing)
        pass
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        fn, share, kwargs = job
        try:
            out = ("ok", fn(share, **kwargs))
        except Exception as exc:
            out = ("error", exc)
        try:
            conn.send(out)
        except (pickle.PicklingError, TypeError, AttributeError):  # an exception that does not pickle
            conn.send(("error", RenderError(f"a frame worker failed: {out[1]!r}")))
        except (EOFError, OSError):
            return


class FramePool:
    """Worker processes for :func:`vdbflow.app.render.render_frames` (see the module docstring).

    Each worker has a pipe of its own: :meth:`map` sends each its share (pickled in this thread, so
    the worker starts on it at once) before drawing its own.

    Parameters
    ----------
    workers : int or None
        How many (None: :func:`default_workers`); 0 makes an empty pool (false), which
        ``render_frames`` does not use.
    """

    def __init__(self, workers: int | None = None):
        n = default_workers() if workers is None else max(0, int(workers))
        self._conns: list = []
        self._procs: list = []
        if n:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            for _ in range(n):
                here, there = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(there,), daemon=True, name="vdbflow-frames")
                proc.start()
                there.close()
                self._conns.append(here)
                self._procs.append(proc)

    @property
    def workers(self) -> int:
        """The number of worker processes (0 once closed)."""
        return len(self._conns)

    @property
    def pids(self) -> list[int]:
        """The workers' process ids."""
        return [p.pid for p in self._procs]

    def __bool__(self) -> bool:
        return bool(self._conns)

    def map(self, fn, shares: list, kwargs: dict) -> list:
        """``[fn(share, **kwargs) for share in shares]``, the results in order: the workers take
        shares from the front (two each at a time, sent from this thread, so a worker starts on one
        at once and has the next while this one reads its answer), this process takes them from the
        back and between two of its own passes the workers their next; who is done first does more
        (a worker slowed by the machine's load takes fewer).  ``fn`` (a module's function) and the
        shares must pickle.  A worker that dies leaves its shares to this process (and the pool is
        closed); the first error of any share is raised once every worker has answered."""
        from collections import deque

        out: list = [None] * len(shares)
        todo = deque(range(len(shares)))
        sent: dict = {conn: deque() for conn in self._conns}
        errors: list = []
        broken = stop = False

        def give(conn) -> None:
            nonlocal broken
            if not todo or broken or stop:
                return
            i = todo.popleft()
            try:
                conn.send((fn, shares[i], kwargs))
            except (OSError, EOFError, ValueError):  # it died since the last run
                todo.appendleft(i)
                broken = True
                return
            sent[conn].append(i)

        def take(conn, *, wait: bool) -> None:
            nonlocal broken
            while sent[conn] and not broken and (wait or conn.poll()):
                try:
                    kind, value = conn.recv()
                except (OSError, EOFError):
                    broken = True
                    return
                i = sent[conn].popleft()
                if kind == "error":
                    errors.append(value)
                else:
                    out[i] = value
                give(conn)
                wait = False

        for conn in self._conns:
            give(conn)
            give(conn)
        try:
            while todo:
                for conn in self._conns:
                    take(conn, wait=False)
                if todo:
                    i = todo.pop()
                    out[i] = fn(shares[i], **kwargs)
        finally:
            stop = True
            for conn in self._conns:  # every answer read, so that the next run's are its own
                while sent[conn] and not broken:
                    take(conn, wait=True)
            if broken:  # no pool from now on (and no answer of this run left in a pipe)
                self.close(wait=False)
        if broken:  # what was sent to a worker and not answered is drawn here
            for q in sent.values():
                for i in q:
                    out[i] = fn(shares[i], **kwargs)
        if errors:
            raise errors[0]
        return out

    def close(self, *, wait: bool = True) -> None:
        """Stop the workers."""
        conns, procs, self._conns, self._procs = self._conns, self._procs, [], []
        for conn in conns:
            try:
                conn.send(None)
            except (OSError, EOFError, ValueError):
                pass
            conn.close()
        for proc in procs:
            proc.join(timeout=5.0 if wait else 0.1)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=1.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

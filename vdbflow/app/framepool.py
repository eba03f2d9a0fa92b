"""Processes kept across the runs of ``vdbflow advect --watch`` that draw part of each run's frames.

This module owns :class:`FramePool`: worker processes (``spawn``ed, so they share no threads or
locks with this one) started once, which import the renderer and load its compiled kernel while the
first run advects, and are kept for every later run.  :func:`vdbflow.app.render.render_frames`
(``pool=``) hands them runs of a few frames and draws runs itself, who is free taking the next:
the same functions on the same inputs, so the same files.  By default there is one worker fewer
than the cores this process may run on, at most 3 (none on one core; ``VDBFLOW_FRAME_WORKERS=N``
sets N).  A worker that dies or does not answer in time (``VDBFLOW_FRAME_TIMEOUT``) is dropped with
one warning line and its frames are drawn here, the other workers kept; an error in a frame is
raised here as it would be in one process (a worker's with its traceback).  The workers ignore
Ctrl-C (this process stops them).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import threading

from ..core.errors import RenderError

__all__ = ["FramePool", "warm", "FrameWorkerWarning", "RemoteTraceback", "ENV", "TIMEOUT_ENV", "default_workers"]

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
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from ..core.jit import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover
        pass


def warm() -> int:
    """Import the renderer and load the PNG writer's kernel (once, before the first frames; a worker's
    start, and tools/bootstrap.sh's warm-up of the kernels): the specialization a frame uses, a part
    that is a slice of the kept canvas (numba's layout ``'A'``)."""
    import numpy as np

    from ..draw.render import skia_module
    from ..io.png import scanlines
    from . import render  # noqa: F401

    skia_module()
    canvas = np.zeros((2, 2, 4), np.float32)
    scanlines(canvas[:, :1], (0, 0, 2, 2), clear=True)  # not contiguous
    return os.getpid()


def _serve(conn) -> None:
    """A worker: ``(fn, share, kwargs)`` from the pipe, ``("ok", fn(share, **kwargs), None)`` or
    ``("error", exception, its traceback's text)`` back, until None or the pipe's end."""
    from ..core.threads import one_blas_thread

    _init()
    with one_blas_thread():  # as render_frames here: OpenBLAS's idle threads spin (core.threads)
        try:
            warm()
        except Exception:  # pragma: no cover  (a job then says what is missing)
            pass
        _answer(conn)


def _answer(conn) -> None:
    """:func:`_serve`'s loop, once the worker is ready."""
    import traceback

    try:
        conn.send(("ready", None, None))  # the deadline of its answers starts now
    except (EOFError, OSError):
        return
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        fn, share, kwargs = job
        try:
            out = ("ok", fn(share, **kwargs), None)
        except Exception as exc:
            out = ("error", exc, traceback.format_exc())
        try:
            conn.send(out)
        except (pickle.PicklingError, TypeError, AttributeError):  # an exception that does not pickle
            conn.send(("error", RenderError(f"a frame worker failed: {out[1]!r}"), out[2]))
        except (EOFError, OSError):
            return


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored in this process while the body starts the workers (the main thread only; a Ctrl-C
    in those few milliseconds is lost): a spawned process inherits the disposition, and Python keeps an
    ignored SIGINT ignored, so no worker prints a KeyboardInterrupt from its imports."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


class FrameWorkerWarning(UserWarning):
    """A frame worker was dropped (it died, or did not answer in time): its frames are drawn here."""


class RemoteTraceback(Exception):
    """A worker's traceback, the ``__cause__`` of the exception it raised (as ``concurrent.futures``)."""

    def __init__(self, tb: str):
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return f'\n"""\n{self.tb}"""'


#: ``VDBFLOW_FRAME_TIMEOUT=S``: seconds a worker may take over a share beyond ten times the slowest
#: share this process drew (then it is dropped, its frames drawn here)
TIMEOUT_ENV = "VDBFLOW_FRAME_TIMEOUT"
TIMEOUT = 30.0
#: the largest job (pickled) sent to a worker that is still busy with another or starting (a larger one
#: waits for its answer, or its "ready"); render_frames sizes its shares' jobs under it (job_bytes)
PIPE_BYTES = 64 << 10
#: seconds more a worker has for its answers before it said it is ready (its start: imports, kernels)
STARTUP = 120.0


class FramePool:
    """Worker processes for :func:`vdbflow.app.render.render_frames` (see the module docstring).

    Each worker has a pipe of its own: :meth:`map` sends each its share (pickled in this thread, so
    the worker starts on it at once) before drawing its own.

    Parameters
    ----------
    workers : int or None
        How many (None: :func:`default_workers`); 0 makes an empty pool (false), which
        ``render_frames`` does not use.
    timeout : float or None
        Seconds a worker may take over a share (None: ``VDBFLOW_FRAME_TIMEOUT``, else 30) beyond ten
        times the slowest share this process has drawn; a worker that takes longer is stopped and
        its shares drawn here.  The attribute ``timeout`` may be changed between runs.
    """

    def __init__(self, workers: int | None = None, *, timeout: float | None = None):
        n = default_workers() if workers is None else max(0, int(workers))
        if timeout is None:
            try:
                timeout = float(os.environ.get(TIMEOUT_ENV, "") or TIMEOUT)
            except ValueError:
                timeout = TIMEOUT
        self.timeout = float(timeout)
        self._slowest = 0.0  # seconds, the slowest share drawn here
        self._ready: set = set()  # the workers that have started (their "ready" read)
        self._conns: list = []
        self._procs: list = []
        if n:
            import multiprocessing

            ctx = multiprocessing.get_context("spawn")
            with _sigint_ignored():  # inherited through exec: a Ctrl-C during a worker's start is not its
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
    def job_bytes(self) -> int:
        """The largest job (its function, share and options pickled) :meth:`map` sends to a worker
        that is busy or starting (:data:`PIPE_BYTES`; a larger one waits for it to be free), which
        :func:`vdbflow.app.render.render_frames` sizes its shares by."""
        return PIPE_BYTES

    @property
    def pids(self) -> list[int]:
        """The workers' process ids."""
        return [p.pid for p in self._procs]

    def __bool__(self) -> bool:
        return bool(self._conns)

    def map(self, fn, shares: list, kwargs: dict, *, done=None) -> list:
        """``[fn(share, **kwargs) for share in shares]``, the results in order: the workers take
        shares from the front (two each at a time, sent from this thread, so a worker starts on one
        at once and has the next while this one reads its answer), this process takes them from the
        back and between two of its own passes the workers their next; who is done first does more
        (a worker slowed by the machine's load takes fewer).  ``fn`` (a module's function) and the
        shares must pickle.  A worker that dies, does not answer in time or sends an answer that
        cannot be read is dropped from the pool with one warning (:class:`FrameWorkerWarning`), and
        its shares are drawn here; the first error of any share is raised once every worker has
        answered, a worker's with its traceback as ``__cause__``.  ``done(i)`` (if given) is called
        here as share ``i``'s result comes in (a progress bar's step).  A KeyboardInterrupt (Ctrl-C)
        stops every worker at once, their answers unread, and leaves the pool empty."""
        import time
        from collections import deque

        out: list = [None] * len(shares)
        todo = deque(range(len(shares)))
        mine: deque = deque()  # a dropped worker's shares: drawn here, never given to another worker
        sent: dict = {conn: deque() for conn in self._conns}
        since: dict = {}  # when each worker started on the share it answers next
        errors: list = []
        jobs: dict = {}  # share index -> its job pickled (kept while it waits for a free worker)
        stop = False

        def give(conn) -> None:
            if not todo or stop or conn not in sent:
                return
            i = todo[0]
            if i not in jobs:
                jobs[i] = pickle.dumps((fn, shares[i], kwargs), pickle.HIGHEST_PROTOCOL)
            if (sent[conn] or conn not in self._ready) and len(jobs[i]) > PIPE_BYTES:  # given once it
                return  # answers (or is ready): a send that does not fit in the pipe's buffer would wait
                # for a busy, hung or still starting worker, with no deadline looked at
            todo.popleft()
            try:
                conn.send_bytes(jobs.pop(i))  # what conn.send sends
            except (OSError, EOFError, ValueError):  # it died since the last answer
                todo.appendleft(i)  # never received: any process may draw it
                self._drop(conn, sent, mine, "died")
                return
            if not sent[conn]:
                since[conn] = time.monotonic()
            sent[conn].append(i)

        def take(conn, *, wait: bool) -> None:
            if conn in sent and not sent[conn] and conn not in self._ready:  # starting, nothing sent:
                try:  # its "ready" read when it has come (a large share waits for it, give above)
                    if conn.poll(0.0) and conn.recv()[0] == "ready":
                        self._ready.add(conn)
                        give(conn)
                except (OSError, EOFError):
                    self._drop(conn, sent, mine, "died")
                    return
            while conn in sent and sent[conn]:
                allowed = self.timeout + 10.0 * self._slowest
                left = since[conn] + allowed + (0.0 if conn in self._ready else STARTUP) - time.monotonic()
                if not conn.poll(max(0.0, left) if wait else 0.0):
                    if left <= 0.0:
                        self._drop(conn, sent, mine, f"did not answer in {allowed:.1f} s")
                    return
                try:
                    kind, value, tb = conn.recv()
                except (OSError, EOFError):
                    self._drop(conn, sent, mine, "died")
                    return
                except Exception as exc:  # an answer that does not unpickle: drawn here, where it raises
                    self._drop(conn, sent, mine, f"sent an answer that cannot be read ({exc!r})")
                    return
                since[conn] = time.monotonic()
                if kind == "ready":
                    self._ready.add(conn)
                    continue
                i = sent[conn].popleft()
                if kind == "error":
                    if tb:
                        value.__cause__ = RemoteTraceback(tb)
                    errors.append(value)
                else:
                    out[i] = value
                    if done is not None:
                        done(i)
                give(conn)
                wait = False

        def here(i: int) -> None:
            t = time.monotonic()
            out[i] = fn(shares[i], **kwargs)
            self._slowest = max(self._slowest, time.monotonic() - t)
            if done is not None:
                done(i)

        for conn in list(sent):
            give(conn)
            give(conn)
        try:
            while todo or mine:
                for conn in list(sent):
                    take(conn, wait=False)
                if mine:
                    here(mine.popleft())
                elif todo:
                    here(todo.pop())
        except KeyboardInterrupt:  # no answer read after it: a read it cut between a message's length
            stop = True  # and its bytes leaves that pipe out of step (the next read, of a garbage size,
            sent.clear()  # could wait forever); every worker stopped now, and the pool is empty
            self._stop_now()
            raise
        finally:
            stop = True
            for conn in list(sent):  # every answer read, so that the next run's are its own
                while sent.get(conn):
                    take(conn, wait=True)
        while mine or todo:  # what a dropped worker had and did not answer
            here(mine.popleft() if mine else todo.pop())
        if errors:
            raise errors[0]
        return out

    def _drop(self, conn, sent: dict, mine, why: str) -> None:
        """Stop the worker of ``conn`` (``why``: what it did), warn once, and put its shares in ``mine``
        (drawn in this process: a share that killed one worker is given to no other)."""
        import warnings

        k = self._conns.index(conn)
        proc = self._procs[k]
        del self._conns[k], self._procs[k]
        mine.extend(sent.pop(conn))
        self._ready.discard(conn)
        conn.close()
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=1.0)
            if proc.is_alive():  # pragma: no cover  (SIGTERM ignored in a native call)
                proc.kill()
        proc.join(timeout=1.0)
        code = proc.exitcode
        how = ""
        if why == "died" and code:
            how = f" (signal {-code})" if code < 0 else f" (exit status {code})"
        left = f"{len(self._conns)} left" if self._conns else "every frame drawn in this process from now on"
        warnings.warn(
            f"a frame worker (pid {proc.pid}) {why}{how}; its frames drawn here, {left}",
            FrameWorkerWarning,
            stacklevel=3,
        )

    def _stop_now(self) -> None:
        """Terminate every worker, reading nothing from its pipe (a Ctrl-C in :meth:`map`)."""
        conns, procs, self._conns, self._procs = self._conns, self._procs, [], []
        self._ready.clear()
        for conn in conns:
            conn.close()
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=1.0)
            if proc.is_alive():  # pragma: no cover  (SIGTERM ignored in a native call)
                proc.kill()
                proc.join(timeout=1.0)

    def close(self) -> None:
        """Stop the workers (each has 5 s to end after its pipe's None, then is terminated)."""
        conns, procs, self._conns, self._procs = self._conns, self._procs, [], []
        for conn in conns:
            try:
                conn.send(None)
            except (OSError, EOFError, ValueError):
                pass
            conn.close()
        for proc in procs:
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=1.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

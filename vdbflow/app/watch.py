"""An artist's loop: run something now and again each time a file is saved (``vdbflow advect --watch``).

Owns :func:`watch_files`: it polls the files' modification time and size (no inotify: it works the
same on network file systems and under every editor, including those that save by writing a new file
and renaming it over the old one, as Inkscape does), waits until a changed file has stopped changing,
then runs again.  A run that fails with a :class:`~vdbflow.VdbflowError` (a drawing saved half-way, a
path with nothing in it) prints ``error: ...`` and the loop keeps watching; Ctrl-C stops it.
"""

from __future__ import annotations

import os
import time

from ..core.errors import VdbflowError

__all__ = ["watch_files"]


def _stamp(paths) -> tuple:
    out = []
    for p in paths:
        try:
            st = os.stat(p)
        except OSError:
            out.append(None)  # being replaced: not there for a moment
        else:
            out.append((st.st_mtime_ns, st.st_size))
    return tuple(out)


def _complete(stamp) -> bool:
    """Every file is there and has something in it."""
    return None not in stamp and all(size > 0 for _, size in stamp)


def _saved_ago(stamp) -> float | None:
    """Seconds since the newest of the files was written (by their modification times), or None."""
    if not stamp or None in stamp:
        return None
    return max(0.0, (time.time_ns() - max(s[0] for s in stamp)) / 1e9)


def watch_files(paths, run, *, interval: float = 0.05, settle: float = 0.1, runs: int | None = None, say=print) -> int:
    """Call ``run()`` now and after each change of ``paths``; print one line a run; returns the runs made.

    A run after a change prints how long after the save its work was done (from the newest file's
    modification time to the end of the run: what the artist waits for, the look and the settle
    included).

    Parameters
    ----------
    paths : sequence of path
    run : callable
        ``run() -> str``: what the run did (printed after the run's number and wall time).
    interval : float
        Seconds between looks at the files.
    settle : float
        A change is acted on once the files have not changed for this long, and all exist and are
        not empty.
    runs : int or None
        Stop after this many runs (None: until interrupted).
    """
    paths = [os.fspath(p) for p in paths]
    n = 0
    while True:
        seen = _stamp(paths)
        n += 1
        t0 = time.perf_counter()
        try:
            line = run()
        except VdbflowError as exc:
            line = f"error: {exc}"
        took = time.perf_counter() - t0
        ago = _saved_ago(seen) if n > 1 else None  # now, after the run
        after = "" if ago is None else f" ({ago:.2f} s after the save)"
        say(f"[run {n}] {took:.2f} s{after}: {line}", flush=True)
        if runs is not None and n >= runs:
            return n
        say(f"watching {', '.join(paths)} (Ctrl-C stops)", flush=True)
        while True:
            time.sleep(interval)
            now = _stamp(paths)
            if now == seen:
                continue
            # changed: wait until it holds still for ``settle`` and every file is there and not empty
            # (an editor that saves in place truncates the file first, and a truncated file may keep
            # its old modification time: only a second look tells it from a saved one)
            while True:
                time.sleep(settle)
                later = _stamp(paths)
                if later == now and _complete(later):
                    break
                now = later
            break

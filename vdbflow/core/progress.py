"""Progress reports: a tqdm bar, or the lines render farms read from a task's stdout.

Owns :class:`Progress` and the ``--progress`` modes (:data:`MODES`):

* ``bar`` -- a tqdm bar on stderr; ``auto`` -- the bar only when stderr is a
  terminal, else nothing; ``none`` -- nothing.
* ``deadline`` -- ``Progress: N%`` (Thinkbox Deadline's command-line plugin),
* ``tractor`` -- ``ALF_PROGRESS N%`` (Pixar Tractor),
* ``openjd`` -- ``openjd_progress: N`` and ``openjd_status: TEXT`` (Open Job
  Description's stdout messages),

each on its own line on stdout, flushed, and only when the whole percentage
changes (a farm's log stays short).  Library functions take
``progress: bool | str | None``: ``True`` is ``bar``, ``False`` is ``none``,
``None`` is ``auto``, a string one of :data:`MODES`.
"""

from __future__ import annotations

import sys

from .errors import VdbflowError

MODES = ("auto", "bar", "deadline", "tractor", "openjd", "none")
#: the modes that print farm lines on stdout
FARM_MODES = ("deadline", "tractor", "openjd")


def progress_mode(progress) -> str:
    """``progress`` (bool, str or None) as one of :data:`MODES` (``auto`` resolved to ``bar`` or ``none``)."""
    if progress is None:
        mode = "auto"
    elif isinstance(progress, bool):
        mode = "bar" if progress else "none"
    else:
        mode = str(progress).strip().lower()
        if mode not in MODES:
            raise VdbflowError(f"progress must be one of {', '.join(MODES)}; got {progress!r}")
    if mode == "auto":
        err = sys.stderr
        mode = "bar" if err is not None and hasattr(err, "isatty") and err.isatty() else "none"
    return mode


class Progress:
    """A progress report over ``total`` steps (a context manager).

    Parameters
    ----------
    total : int
        Steps in all.
    progress : bool, str or None
        The mode (see the module docstring).
    desc, unit : str
        What is counted, e.g. ``"export"`` and ``"substep"``.
    stream : file or None
        Where farm lines go (default ``sys.stdout``).
    """

    def __init__(self, total: int, *, progress=None, desc: str = "", unit: str = "it", stream=None, leave: bool = True):
        self.total = max(int(total), 0)
        self.mode = progress_mode(progress)
        self.desc = desc
        self.unit = unit
        self.n = 0
        self._pct = -1
        self._stream = stream
        self._bar = None
        self._closed = False
        if self.mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, leave=leave)
        elif self.mode in FARM_MODES:
            self.status(f"{desc}: {self.total} {unit}s" if desc else f"{self.total} {unit}s")
            self._report()

    # -- farm lines -------------------------------------------------------------------------------
    def _line(self, text: str) -> None:
        out = self._stream if self._stream is not None else sys.stdout
        out.write(text + "\n")
        out.flush()

    def _report(self) -> None:
        pct = 100 if self.total == 0 else min(100, (100 * self.n) // self.total)
        if pct == self._pct:
            return
        self._pct = pct
        if self.mode == "deadline":
            self._line(f"Progress: {pct}%")
        elif self.mode == "tractor":
            self._line(f"ALF_PROGRESS {pct}%")
        elif self.mode == "openjd":
            self._line(f"openjd_progress: {pct}")

    def status(self, text: str) -> None:
        """A status line (``openjd_status: TEXT`` in ``openjd`` mode; nothing in the others)."""
        if self.mode == "openjd":
            self._line(f"openjd_status: {text}")

    # -- the interface ------------------------------------------------------------------------------
    def update(self, n: int = 1) -> None:
        self.n += int(n)
        if self._bar is not None:
            self._bar.update(n)
        elif self.mode in FARM_MODES:
            self._report()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.mode in FARM_MODES and self.n >= self.total:
            self.status(f"{self.desc}: done" if self.desc else "done")

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""The export lock on a cache folder: exports with other settings never interleave.

Owns :class:`CacheLock`, held by an export while it writes substep files into
``CACHE``.  It is an advisory ``flock`` on ``CACHE/.vdbflow-export.lock``, whose
content names the settings digest and the pid of the export that took it:

* the first export takes it, writes its digest and pid, and holds it *shared*;
* a chunk of the *same* export (same digest: ``--frames`` pieces run at once,
  distributed chunks) joins, sharing it -- their frames are disjoint and each
  file is written atomically;
* an export with *other* settings (another digest) is refused at once with
  "another export is writing CACHE (pid N)".

Deciding and taking happen under the short exclusive lock
``CACHE/.vdbflow-export.state`` (:func:`vdbflow.io.folderlock.folder_lock`), so two
starts cannot race.  The last chunk to let go of the lock removes its file (under the state lock,
so no start can be opening it then).  The kernel drops every lock when its process ends, however
it ends: a crash or SIGKILL leaves no stale lock (the files stay, are free, and are reused).
Readers (``advect``) take no lock; they check each file's time and export digest
against the manifest instead.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

from ..core.errors import ExportError
from ..io.folderlock import folder_lock

LOCK_FILE = ".vdbflow-export.lock"
STATE_LOCK = ".vdbflow-export.state"


class CacheLock:
    """The export lock of ``folder`` (which must exist) for settings ``digest``, held until :meth:`release`.

    Attributes
    ----------
    alone : bool
        No other export held it when it was taken (then this export may clean up
        what an interrupted run left, e.g. stale temporary files).

    Raises
    ------
    ExportError
        An export with another digest holds it: "another export is writing CACHE (pid N)".
    """

    def __init__(self, folder, digest: str):
        self.path = Path(folder) / LOCK_FILE
        with folder_lock(folder, STATE_LOCK, timeout=60.0, error=ExportError):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    self.alone = True
                except BlockingIOError:  # held (shared) by a running export
                    held_digest, _, pid = os.pread(fd, 200, 0).decode("ascii", "replace").strip().partition(" ")
                    if held_digest != digest:
                        raise ExportError(
                            f"another export is writing {folder} (pid {pid or 'unknown'}) with other "
                            "settings; wait for it to end, or export into another folder"
                        ) from None
                    self.alone = False
                if self.alone:
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, f"{digest} {os.getpid()}\n".encode("ascii"), 0)
                fcntl.flock(fd, fcntl.LOCK_SH)  # (a downgrade when alone; other starts wait on the state lock)
            except BaseException:
                os.close(fd)
                raise
        self._fd: int | None = fd

    def release(self) -> None:
        """Let go of the lock (idempotent); the last export chunk to hold it removes the lock file."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            # under the state lock no export can be opening the file: if no other chunk shares it, remove it
            with folder_lock(self.path.parent, STATE_LOCK, timeout=60.0, error=ExportError):
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    pass  # another chunk of this export still holds it
                else:
                    with contextlib.suppress(OSError):
                        os.unlink(self.path)
        except ExportError:
            pass  # the state lock is busy for a minute: leave the file, the next export reuses it
        finally:
            os.close(fd)  # closing the last descriptor drops the flock

"""A blocking advisory lock on an output folder, held while chunks merge their records.

Owns :func:`folder_lock`: an exclusive ``flock`` on ``FOLDER/NAME`` for the
``with`` block, waiting (up to ``timeout`` seconds) while another process holds
it.  Chunks of one export or render (``--frames 1-10``, ``--frames 11-20``, run
in any order, even at once) take it only around the read-merge-write of their
shared record (the manifest, the ``strokes.usda`` layer), so none drops
another's frames.  The kernel releases the lock when a process ends, however it
ends.  ``flock`` on a network filesystem is only as good as the filesystem's
lock support (NFSv4 and most cluster filesystems have it).

The lock file exists only while the lock is held: the holder removes it before it lets go, and a
process that was waiting on the removed file (it opened it before the removal) sees, once it has
the lock, that the name no longer leads to the file it locked, and takes the lock again on the
name.  So a finished run leaves no lock file; one a crash leaves (the process died holding it) is
free, and is reused and removed by the next run.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import time
from pathlib import Path

from ..core.errors import VdbflowError


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the file open as ``fd``."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return False
    mine = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (mine.st_dev, mine.st_ino)


def _unlink(path: Path) -> None:
    with contextlib.suppress(OSError):  # gone already, or a folder that refuses: the next run reuses it
        os.unlink(path)


@contextlib.contextmanager
def folder_lock(folder, name: str, *, timeout: float = 600.0, error=VdbflowError):
    """Hold the exclusive lock ``folder/name`` (``folder`` must exist) for the ``with`` block.

    The lock file is removed when the block ends (see the module docstring).

    Raises ``error`` (a VdbflowError subclass) naming the folder when the lock
    is not free within ``timeout`` seconds or cannot be taken at all.
    """
    path = Path(folder) / name
    deadline = time.monotonic() + float(timeout)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise error(f"{path}: cannot open the lock file: {exc.strerror}") from None
        try:
            _take(fd, folder, name, deadline, timeout, error)
        except BaseException:
            os.close(fd)
            raise
        if _same_file(fd, path):
            break
        os.close(fd)  # the holder before removed it while this process waited: lock the name again
    try:
        yield path
    finally:
        _unlink(path)  # still holding it: no one can have locked the file this name leads to
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _take(fd: int, folder, name: str, deadline: float, timeout: float, error) -> None:
    pause = 0.01
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise error(f"{folder}: another vdbflow process has held {name} for over {timeout:g} s") from None
            time.sleep(pause)
            pause = min(pause * 2, 0.25)
        except OSError as exc:
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP):
                raise error(
                    f"{folder}: the filesystem does not support file locks ({exc.strerror}); "
                    "run the chunks into a local folder or one after another"
                ) from None
            raise

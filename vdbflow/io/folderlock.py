"""A blocking advisory lock on an output folder, held while chunks merge their records.

Owns :func:`folder_lock`: an exclusive ``flock`` on ``FOLDER/NAME`` for the
``with`` block, waiting (up to ``timeout`` seconds) while another process holds
it.  Chunks of one export or render (``--frames 1-10``, ``--frames 11-20``, run
in any order, even at once) take it only around the read-merge-write of their
shared record (the manifest, the ``strokes.usda`` layer), so none drops
another's frames.  The kernel releases the lock when a process ends, however it
ends.  ``flock`` on a network filesystem is only as good as the filesystem's
lock support (NFSv4 and most cluster filesystems have it).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import time
from pathlib import Path

from ..core.errors import VdbflowError


@contextlib.contextmanager
def folder_lock(folder, name: str, *, timeout: float = 600.0, error=VdbflowError):
    """Hold the exclusive lock ``folder/name`` (``folder`` must exist) for the ``with`` block.

    Raises ``error`` (a VdbflowError subclass) naming the folder when the lock
    is not free within ``timeout`` seconds or cannot be taken at all.
    """
    path = Path(folder) / name
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise error(f"{path}: cannot open the lock file: {exc.strerror}") from None
    try:
        deadline = time.monotonic() + float(timeout)
        pause = 0.01
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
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
        try:
            yield path
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)

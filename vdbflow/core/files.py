"""Output files as any other program makes them: the user's umask, written whole or not at all.

``tempfile.mkstemp`` creates its file with mode 0600 whatever the umask is, so a file written to a
temporary name and renamed would stay private to its owner (another account or a farm node could not
open a manifest or a scene). :func:`publish` gives the temporary file the mode ``open()`` would have
given it (``0o666 & ~umask``) just before it is renamed into place.
"""

from __future__ import annotations

import os
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

_LOCK = threading.Lock()


def umask() -> int:
    """The process's current umask (read without changing it where the OS allows)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _LOCK:  # no /proc: the classic set-and-restore
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a new regular file gets from ``open()`` under the current umask."""
    return 0o666 & ~umask()


def publish(tmp, path) -> None:
    """Give ``tmp`` the umask's file mode, then rename it to ``path`` (atomic on one file system)."""
    os.chmod(tmp, file_mode())
    os.replace(tmp, path)


@contextmanager
def replacing(path, *, suffix: str = ".tmp"):
    """Write ``path`` whole or not at all: yields a temporary name beside it (ending in ``suffix``);
    when the block ends normally that file gets the umask's mode and replaces ``path``, when it
    raises the temporary file is removed."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        publish(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_text(path, text: str, *, suffix: str = ".tmp") -> None:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (:func:`replacing`)."""
    with replacing(path, suffix=suffix) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")

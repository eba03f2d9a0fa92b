"""Output files as any other program makes them: the user's umask, written whole or not at all.

``tempfile.mkstemp`` creates its file with mode 0600 whatever the umask is, so a file written to a
temporary name and renamed would stay private to its owner (another account or a farm node could not
open a manifest or a scene). :func:`publish` gives the temporary file the mode ``open()`` would have
given it (``0o666 & ~umask``) just before it is renamed into place; :func:`replacing` (and
:func:`write_text` on it) is the way every output is written.  :func:`least_recently_used` is what a
bounded store of kept files (the history-window store, the camera memo) removes first;
:func:`prune_files` removes it from a folder's files of one kind (several kinds may share a folder).
"""

from __future__ import annotations

import os
import re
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


def least_recently_used(entries, *, max_count: int | None = None, max_bytes: int | None = None, keep=None) -> list:
    """What to remove from a bounded store so that what is left holds at most ``max_count`` entries and
    ``max_bytes`` bytes (None: no bound): the least recently used first, never ``keep``.

    Parameters
    ----------
    entries : iterable of (float, int, path)
        Each entry's last use (a modification time), its size in bytes and its path.
    max_count, max_bytes : int or None
    keep : path or None
        An entry that stays whatever it costs (the one just written).

    Returns
    -------
    list of path
        In the order to remove them (ties in last use by path).
    """
    entries = sorted(entries, key=lambda e: (e[0], str(e[2])))
    count, total = len(entries), sum(size for _, size, _ in entries)
    out = []
    for _, size, path in entries:
        if (max_count is None or count <= max_count) and (max_bytes is None or total <= max_bytes):
            break
        if keep is not None and path == keep:
            continue
        out.append(path)
        count, total = count - 1, total - size
    return out


def prune_files(folder, name_pattern: str, *, max_count: int, keep=None) -> None:
    """Keep the ``max_count`` most recently used (modified) files of ``folder`` whose names match
    ``name_pattern`` (a regular expression, matched whole) and never ``keep``; other files of the
    folder are not counted and not removed (:func:`least_recently_used` picks what goes)."""
    pattern = re.compile(name_pattern)
    try:
        listed = list(Path(folder).iterdir())
    except OSError:  # no folder (or not readable): nothing to prune
        return
    files = []
    for f in listed:
        if pattern.fullmatch(f.name):
            try:
                files.append((f.stat().st_mtime, 0, f))
            except OSError:
                pass
    for f in least_recently_used(files, max_count=max_count, keep=None if keep is None else Path(keep)):
        try:
            f.unlink()
        except OSError:
            pass

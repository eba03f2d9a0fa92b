"""The history index of a motion cache: every substep's leaves in one place, read with mmap.

Owns :class:`HistoryIndex` (open one with :func:`open_history`), :class:`HistoryWriter` (built
once, streamed leaf by leaf, published whole) and :func:`history_digest`.  A process that samples
the history window only where its points are (:mod:`vdbflow.field.lazy`) touches only the leaves it
needs instead of reading and decoding every ``.vdb`` file of the window.

    CACHE/.vdbflow-history/<digest>/meta.json     (the layout, written last)
    CACHE/.vdbflow-history/<digest>/keys.bin      (L,) int64: each leaf's packed key, sorted per substep
    CACHE/.vdbflow-history/<digest>/starts.bin    (S + 1,) int64: substep s's leaves are rows starts[s]:starts[s+1]
    CACHE/.vdbflow-history/<digest>/origins.bin   (L, 3) int32
    CACHE/.vdbflow-history/<digest>/values.bin    (L, 8, 8, 8, C) of the grids' value type
    CACHE/.vdbflow-history/<digest>/masks.bin     (L, 8, 8, 8) bool

The grids are stored as the sequence reads them (re-expressed in its canonical index space, active
tiles expanded into leaves), so a leaf taken from here is the leaf the window's merge would see.
``meta.json`` also records what a sequence needs to open without reading the 1 500 file headers
(the transform, the offsets, the grid's names and class) and whether every inactive voxel of every
grid, and every background, is +0.0 bit for bit (``zero_inactive``): the lazy window relies on it.

The key (:func:`history_digest`) is a SHA-256 of ``motion.json``'s bytes, every sample file's name,
size and ``st_mtime_ns``, the grid read, the format and vdbflow's version and the code that reads the
grids: a changed or touched file is a new digest, and a stale index is never read.  Writes are whole
or not at all (a private temporary folder renamed into place; a folder another process put there
first is kept).  Bounded: a cache keeps one index (the one just written replaces those of other
digests, and the temporary folders of builds killed more than a day before); it takes the bytes
of the cache's leaves uncompressed (about four times the ``.vdb`` files
of a blosc-compressed cache).

The disk it takes is bounded too (:func:`room_for`, asked by the build before it starts and before
each substep it writes, :meth:`HistoryWriter.bytes_for`): an index is not built when it would be larger than its cap
(:data:`MAX_BYTES`, ``VDBFLOW_HISTORY_CAP``) or leave its disk with less free than
:data:`RESERVE_BYTES` and :data:`RESERVE_FRACTION` of the disk; the build then says so in one
:class:`HistorySkippedWarning` and the history window is merged whole from the files, as without one.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.files import file_mode, umask
from ..core.limits import parse_size

__all__ = [
    "HISTORY_DIR",
    "HistoryIndex",
    "HistoryWriter",
    "HistorySkippedWarning",
    "open_history",
    "history_digest",
    "history_cap",
    "room_for",
    "MAX_BYTES",
]

#: the folder of a motion cache that holds its history index
HISTORY_DIR = ".vdbflow-history"
_FORMAT = 1
_META = "meta.json"
_ARRAYS = ("keys", "starts", "origins", "values", "masks")
#: the most bytes a cache's history index may take (``VDBFLOW_HISTORY_CAP`` sets another cap)
MAX_BYTES = 16 << 30
#: the free bytes an index must leave on its disk, and at least this fraction of the disk's size
RESERVE_BYTES = 1 << 30
RESERVE_FRACTION = 0.01  # (5 % would keep 12.6 GiB of a 252 GiB disk from the index)


class HistorySkippedWarning(UserWarning):
    """A cache's history index was not built (over its cap, or its disk would be left short): the
    history window is merged whole from the files, as without an index."""


def history_cap() -> int:
    """The cap on a history index's bytes: ``VDBFLOW_HISTORY_CAP`` (bytes, or K/M/G/T), else
    :data:`MAX_BYTES`."""
    env = os.environ.get("VDBFLOW_HISTORY_CAP")
    return parse_size(env, "VDBFLOW_HISTORY_CAP") if env else MAX_BYTES


def _size(n: float) -> str:
    for unit, b in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= b:
            return f"{n / b:.2f} {unit}"
    return f"{int(n)} bytes"


def room_for(cache_dir, total: int, more: int | None = None, *, cap: int | None = None) -> str | None:
    """Why a history index of ``total`` bytes may not be written into ``cache_dir``, of which ``more``
    (default ``total``) are still to be written; None when it may: it fits under ``cap`` (default
    :func:`history_cap`) and leaves the disk at least :data:`RESERVE_BYTES` and
    :data:`RESERVE_FRACTION` of its size free."""
    cap = history_cap() if cap is None else int(cap)
    more = total if more is None else more
    if total > cap:
        return f"it would take about {_size(total)}, over its cap of {_size(cap)} (VDBFLOW_HISTORY_CAP)"
    try:
        disk = shutil.disk_usage(cache_dir)
    except OSError:
        return None  # the write itself then says whether there is room
    keep = max(RESERVE_BYTES, int(RESERVE_FRACTION * disk.total))
    if disk.free - more < keep:
        return (
            f"it would take about {_size(total)} and leave {_size(max(0, disk.free - more))} free on the "
            f"cache's disk, under the {_size(keep)} kept free"
        )
    return None


@functools.cache
def _code_digest() -> str:
    """The code that decides what a stored grid holds: this module and the VDB reader."""
    here = Path(__file__).parent
    h = hashlib.sha256()
    for p in (here / "history.py", *sorted((here / "vdb").glob("*.py"))):
        with contextlib.suppress(OSError):
            h.update(p.read_bytes())
    return h.hexdigest()


def history_digest(manifest_bytes: bytes, paths, grid: str | None) -> str | None:
    """The digest of a cache's history index: ``motion.json``'s bytes, every file's name, size and
    ``st_mtime_ns`` (stat only), the grid read, the format, vdbflow's version and the reading code.
    None when a file cannot be stat'ed."""
    from .. import __version__

    h = hashlib.sha256()
    h.update(hashlib.sha256(manifest_bytes).digest())
    try:
        for p in paths:
            st = os.stat(p)
            h.update(f"{os.path.basename(p)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    except (OSError, TypeError):
        return None
    h.update(json.dumps([_FORMAT, __version__, _code_digest(), grid]).encode())
    return h.hexdigest()[:32]


class HistoryIndex:
    """One cache's history index, its arrays memory-mapped (read-only).

    Attributes
    ----------
    meta : dict
        ``meta.json``: ``digest``, ``format``, ``substeps`` (S), ``leaves`` (L), ``dtype``,
        ``components``, per-grid ``name`` / ``value_type`` / ``grid_class`` / ``vector_type`` /
        ``background``, ``zero_inactive``, and what the sequence opened with (``sequence``).
    keys, starts, origins, values, masks : ndarray (memory-mapped)
        See the module docstring.
    """

    def __init__(self, folder: Path, meta: dict, arrays: dict):
        self.folder = folder
        self.meta = meta
        self.keys = arrays["keys"]
        self.starts = np.array(arrays["starts"])  # small: kept in memory
        self.origins = arrays["origins"]
        self.values = arrays["values"]
        self.masks = arrays["masks"]
        self.zero_inactive = bool(meta.get("zero_inactive"))
        self._key_cache: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return int(self.meta["substeps"])

    def __reduce__(self):
        # sent to another process (a Dask worker) as its folder, opened again there: not its arrays
        return (_reopen, (str(self.folder), self.meta["digest"]))

    def substep_keys(self, s: int) -> np.ndarray:
        """The sorted leaf keys of substep ``s`` (an in-memory copy, kept)."""
        got = self._key_cache.get(s)
        if got is None:
            a, b = int(self.starts[s]), int(self.starts[s + 1])
            got = self._key_cache[s] = np.array(self.keys[a:b])
        return got

    def rows(self, s: int, keys: np.ndarray) -> np.ndarray:
        """The index rows of substep ``s``'s leaves among ``keys`` (sorted int64), in ``keys``' order."""
        mine = self.substep_keys(s)
        if not len(mine) or not len(keys):
            return np.zeros(0, np.int64)
        pos = np.searchsorted(mine, keys)
        pos[pos >= len(mine)] = len(mine) - 1
        hit = mine[pos] == keys
        return pos[hit] + int(self.starts[s])


def _memmaps(folder: Path, meta: dict) -> dict | None:
    L, S, C = int(meta["leaves"]), int(meta["substeps"]), int(meta["components"])
    vdt = np.dtype(meta["dtype"])
    vshape = (L, 8, 8, 8) if C == 1 else (L, 8, 8, 8, C)
    layout = {
        "keys": (np.int64, (L,)),
        "starts": (np.int64, (S + 1,)),
        "origins": (np.int32, (L, 3)),
        "values": (vdt, vshape),
        "masks": (np.bool_, (L, 8, 8, 8)),
    }
    out = {}
    for name, (dt, shape) in layout.items():
        p = folder / f"{name}.bin"
        n = int(np.prod(shape)) * np.dtype(dt).itemsize
        if p.stat().st_size != n:
            return None
        out[name] = np.memmap(p, dtype=dt, mode="r", shape=shape) if n else np.zeros(shape, dt)
    st = out["starts"]
    if len(st) != S + 1 or int(st[0]) != 0 or int(st[-1]) != L or np.any(np.diff(st) < 0):
        return None
    return out


def _reopen(folder: str, digest: str) -> HistoryIndex | None:
    return open_history(Path(folder).parent.parent, digest)


def open_history(cache_dir, digest: str | None) -> HistoryIndex | None:
    """The cache's history index of ``digest``, or None (none there, another digest, a bad layout)."""
    if digest is None:
        return None
    folder = Path(cache_dir) / HISTORY_DIR / digest
    try:
        meta = json.loads((folder / _META).read_text())
        if meta.get("format") != _FORMAT or meta.get("digest") != digest:
            return None
        arrays = _memmaps(folder, meta)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if arrays is None:
        return None
    return HistoryIndex(folder, meta, arrays)


#: a temporary index folder untouched for this long is a killed build's, removed by the next commit
STALE_BUILD_SECONDS = 86400.0


def _newest_mtime(folder: Path) -> float:
    """The latest modification time of ``folder`` and the files in it (a build appends to its files)."""
    return max([folder.stat().st_mtime, *(f.stat().st_mtime for f in folder.iterdir())])


class HistoryWriter:
    """Builds a cache's history index substep by substep (:meth:`add`), then publishes it
    (:meth:`commit`) or drops it (:meth:`close` without a commit).  None of it is visible to a
    reader until the commit's rename."""

    def __init__(self, cache_dir, digest: str):
        self.root = Path(cache_dir) / HISTORY_DIR
        self.digest = digest
        self.root.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{digest}.", dir=self.root))
        self.files = {n: open(self.tmp / f"{n}.bin", "wb") for n in _ARRAYS}
        self.starts = [0]
        self.grids: list[dict] = []
        self.zero_inactive = True
        self.dtype = None
        self.components = None

    def nbytes(self) -> int:
        """The bytes written into the index so far."""
        return sum(fh.tell() for fh in self.files.values())

    @staticmethod
    def bytes_for(grid) -> int:
        """The bytes :meth:`add` writes for ``grid``, known before it writes them (pass the grid
        with its tiles expanded, as :meth:`add` then takes it, to expand them once)."""
        g = grid.expand_tiles()
        return len(g.leaf_origins) * (8 + 3 * 4) + g.leaf_values.nbytes + g.leaf_masks.nbytes

    def add(self, grid) -> None:
        """The next substep's grid (a :class:`vdbflow.core.grid.SparseGrid` on the canonical
        transform; its active tiles are expanded here)."""
        from ..core.grid import leaf_keys

        g = grid.expand_tiles()
        if self.dtype is None:
            self.dtype, self.components = g.dtype, g.components
        elif g.dtype != self.dtype or g.components != self.components:
            raise ValueError(f"grid {g.name!r} holds {g.value_type}, the index {self.dtype}")
        keys = leaf_keys(g.leaf_origins.astype(np.int64) >> 3)
        order = np.argsort(keys, kind="stable")
        if np.any(keys[order][1:] == keys[order][:-1]):
            raise ValueError(f"grid {g.name!r} has two leaves at one origin")
        vals = np.ascontiguousarray(g.leaf_values[order])
        masks = np.ascontiguousarray(g.leaf_masks[order])
        bits = vals.view(np.dtype(f"u{vals.dtype.itemsize}"))
        bg = np.asarray(g.background)
        if np.any(bits[~masks]) or np.any(bg.view(np.dtype(f"u{bg.dtype.itemsize}"))):
            self.zero_inactive = False
        self.files["keys"].write(np.ascontiguousarray(keys[order], np.int64).tobytes())
        self.files["origins"].write(np.ascontiguousarray(g.leaf_origins[order], np.int32).tobytes())
        self.files["values"].write(vals.tobytes())
        self.files["masks"].write(masks.tobytes())
        self.starts.append(self.starts[-1] + len(keys))
        self.grids.append(
            {
                "name": g.name,
                "value_type": g.value_type,
                "grid_class": g.grid_class,
                "vector_type": g.vector_type,
                "background": bg.tolist(),
            }
        )

    def commit(self, sequence: dict) -> Path | None:
        """Publish the index (``sequence``: what the sequence opens with, kept in ``meta.json``);
        returns its folder, or None when another process's complete one is already there."""
        self.files["starts"].write(np.asarray(self.starts, np.int64).tobytes())
        for fh in self.files.values():
            fh.close()
        meta = {
            "format": _FORMAT,
            "digest": self.digest,
            "substeps": len(self.grids),
            "leaves": self.starts[-1],
            "dtype": np.dtype(self.dtype or np.float32).str,
            "components": int(self.components or 3),
            "grids": self.grids,
            "zero_inactive": bool(self.zero_inactive),
            "sequence": sequence,
        }
        (self.tmp / _META).write_text(json.dumps(meta))
        mode = file_mode()
        for p in self.tmp.iterdir():
            os.chmod(p, mode)
        os.chmod(self.tmp, 0o777 & ~umask())
        final = self.root / self.digest
        try:
            os.rename(self.tmp, final)
        except OSError:  # another process published the same index first: keep it
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None
            return None
        self.tmp = None
        self._drop_others()
        return final

    def close(self) -> None:
        """Drop an index that was not committed."""
        for fh in self.files.values():
            with contextlib.suppress(OSError):
                fh.close()
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def _drop_others(self) -> None:
        """The bound: one index per cache (another digest's is stale: its inputs changed), and no
        temporary folder a killed build left (one older than :data:`STALE_BUILD_SECONDS`; a younger
        one may be another process's build under way)."""
        now = time.time()
        for d in self.root.iterdir():
            if d.name == self.digest:
                continue
            if d.name.startswith("."):
                with contextlib.suppress(OSError):
                    if now - _newest_mtime(d) <= STALE_BUILD_SECONDS:
                        continue
            shutil.rmtree(d, ignore_errors=True)

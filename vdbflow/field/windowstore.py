"""Merged history-window fields kept on disk, so a new process with a changed drawing reuses them.

Owns :class:`WindowStore`, handed to :func:`vdbflow.advect_sequence` as ``fields_memo``.  The field
each substep is sampled in (its grid after the frame's velocity is taken off and the window merged,
with the window's state) depends on the cache, the window's settings and start, the reference frame
and the direction of integration, never on the points.  A store keeps them in

    CACHE/.vdbflow-windows/<digest>/index.json   (written last)
    CACHE/.vdbflow-windows/<digest>/<k>.npz      (one per substep k: the merged leaves and the ages)

keyed by a SHA-256 digest of everything they depend on (:func:`chain_digest`): ``motion.json``'s
bytes, every sample file's size and ``st_mtime_ns``, the sequence's times, transform and grid
choices, the window (``max_age``, a constant ``shift``, ``anchor``), where its chain starts (the
first grid and ``window_from``), the direction, the frame (a camera track's times and matrices),
vdbflow's version and the source of the modules that compute the fields.  A window whose ``shift``
or frame is an arbitrary callable has no digest: nothing is stored for it.

A stored field is the computed one bit for bit -- values (inactive voxels' too), active mask, leaf
origins, background, ages, the carried shift -- in a smaller form (format 2; :func:`_packed`): the
active mask as bits, the ages in the narrowest unsigned type that holds them, the values of the
active voxels only when every inactive one is +0.0 (as the window's merge leaves them), each
compressed with blosc (lz4, byte shuffle: it decodes at memory speed), in a ``numpy.savez`` file
(no pickles).  The index records each file's size and SHA-256, checked when it is read, and each
array's shape and type, checked against the blosc header and the memory cap before anything is
decoded.  Anything that does not match (a missing, truncated or corrupt file, an index of another
digest or format) is a miss: the field is read and merged again, as without a store.  The format is
part of the digest: the stores of an older format (1: the arrays as they are in memory) are not
read, and go when the bound needs their room.

Writes are whole or not at all: a run writes its new fields into a private temporary folder beside
the store and renames the folder into place at the end (``os.rename`` of a folder is atomic); if
another process put one there first, the one already there is kept (both are the same fields) unless
it is incomplete, in which case it is swapped out (and, should another writer put a smaller one there
between the two renames of the swap, looked at again).  A reader therefore sees an old folder, a new
one, or none, never half of one.  Stores are bounded (:data:`MAX_BYTES` in all, per cache; the least
recently used go first), and a cache on read-only storage simply gets none.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.arrays import frozen
from ..core.errors import MemoryCapError
from ..core.files import file_mode, least_recently_used, replacing, umask
from ..core.grid import SparseGrid

__all__ = ["WindowStore", "chain_digest", "STORE_DIR", "MAX_BYTES"]

#: the folder of a motion cache that holds the stores
STORE_DIR = ".vdbflow-windows"
#: the stores of one cache take at most this many bytes together (least recently used removed first)
MAX_BYTES = 4 << 30
_FORMAT = 2
#: blosc's settings for a stored array (lz4 at level 5 with byte shuffle: fast both ways)
_BLOSC = {"cname": "lz4", "clevel": 5}
_INDEX = "index.json"
#: how many times a commit tries to put its folder in place while other writers swap theirs in
_SWAP_TRIES = 4
# the modules whose code decides the merged fields: a change to any of them is a new digest
_SOURCES = ("window.py", "frames.py", "sequence.py", "windowstore.py", "_kernels.py", "integrate.py")


@functools.cache
def _source_digest() -> str:
    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in _SOURCES:
        h.update((here / name).read_bytes())
    return h.hexdigest()


def _frame_part(fr):
    """What the frame contributes to the digest (None: it has none)."""
    if fr is None:
        return "world"
    track = getattr(fr, "_track", None)
    if track is None:
        return None  # a callable frame: nothing to key it by
    h = hashlib.sha256(np.ascontiguousarray(track.times, np.float64).tobytes())
    for c in track.cameras:
        h.update(np.ascontiguousarray(c.camera_to_world, np.float64).tobytes())
    return {"name": fr.name, "track": h.hexdigest()}


def chain_digest(seq, *, window, frame, chain, relative: bool) -> str | None:
    """The digest a chain of merged fields is stored under (None: not storable).

    Parameters
    ----------
    seq : MotionSequence
        Opened from a motion cache (a sequence of in-memory grids or loose files has no digest).
    window : HistoryWindow
    frame : Frame or None
        The advection's reference frame, as :func:`vdbflow.field.frames.as_frame` gives it.
    chain : tuple
        Where the chain starts: ``("fields", backward, (window_from, first grid))``.
    relative : bool
        Whether each grid gets the frame's velocity taken off before the merge.
    """
    from .. import __version__

    if seq.cache_dir is None or window is None or callable(window.shift):
        return None
    fpart = _frame_part(frame)
    if fpart is None:
        return None
    try:
        files = []
        for src in seq.sources:
            st = os.stat(src)
            files.append([os.path.basename(src), st.st_size, st.st_mtime_ns])
        manifest = hashlib.sha256((Path(seq.cache_dir) / "motion.json").read_bytes()).hexdigest()
    except (OSError, TypeError):
        return None
    key = {
        "format": _FORMAT,
        "vdbflow": __version__,
        "code": _source_digest(),
        "manifest": manifest,
        "files": files,
        "times": hashlib.sha256(np.ascontiguousarray(seq.times, np.float64).tobytes()).hexdigest(),
        "transform": seq.transform.matrix.tolist(),
        "grid": [seq.grid_name, seq.split, seq.staggered, seq.camera_relative],
        "offsets": [None if o is None else np.asarray(o).tolist() for o in seq.offsets],
        "window": [window.max_age, None if window.shift is None else list(window.shift), window.anchor],
        "chain": [chain[1], None if chain[2] is None else [None if x is None else float(x) for x in chain[2]]],
        "frame": fpart,
        "relative": bool(relative),
    }
    text = json.dumps(key, sort_keys=True, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _sha(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _json_meta(meta: dict):
    try:
        return json.loads(json.dumps(meta, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))
    except (TypeError, ValueError):
        return {}


def _narrowest(a: np.ndarray) -> np.dtype:
    """The narrowest unsigned integer type holding every value of the integer array ``a`` (its own
    type when it has negative values or none fits)."""
    if a.size == 0 or a.dtype.kind not in "iu":
        return a.dtype
    lo, hi = int(a.min()), int(a.max())
    for t in (np.uint8, np.uint16, np.uint32):
        if lo >= 0 and hi <= np.iinfo(t).max and np.dtype(t).itemsize < a.dtype.itemsize:
            return np.dtype(t)
    return a.dtype


def _squeezed(a: np.ndarray) -> np.ndarray:
    """``a``'s bytes compressed with blosc, as a uint8 array (``typesize``: ``a``'s item size)."""
    import blosc

    raw = np.ascontiguousarray(a)
    blob = blosc.compress(raw.tobytes(), typesize=max(1, raw.dtype.itemsize), shuffle=blosc.SHUFFLE, **_BLOSC)
    return np.frombuffer(blob, np.uint8)


def _packed(g: SparseGrid, st) -> tuple[dict, dict]:
    """A merged field as format 2's arrays and their layout (for the index): ``(arrays, layout)``."""
    masks = np.ascontiguousarray(g.leaf_masks, np.bool_)
    values = np.ascontiguousarray(g.leaf_values)
    bits = values.view(np.dtype(f"u{values.dtype.itemsize}"))
    # the window's merge leaves inactive voxels at +0.0: then only the active ones need storing
    sparse = not np.any(bits[~masks])
    ages = np.asarray(st.ages)
    narrow = _narrowest(ages)
    arrays = {
        "origins": np.ascontiguousarray(g.leaf_origins),
        "masks": _squeezed(np.packbits(masks.reshape(-1))),
        "values": _squeezed(values[masks] if sparse else values),
        "ages": _squeezed(ages.astype(narrow)),
        "background": np.asarray(g.background),
        "carry": np.asarray(st.carry),
    }
    layout = {
        "values": [values.dtype.str, list(values.shape)],
        "masks": [masks.dtype.str, list(masks.shape)],
        "ages": [ages.dtype.str, list(ages.shape), narrow.str],
        "sparse": bool(sparse),
    }
    return arrays, layout


def _unsqueezed(blob: np.ndarray, dtype, count: int, what: str) -> np.ndarray:
    """``count`` items of ``dtype`` from a blosc blob, its header checked first (None: it does not hold them)."""
    import blosc

    from ..core.limits import check_allocation

    dt = np.dtype(dtype)
    nbytes = count * dt.itemsize
    data = blob.tobytes()
    try:
        size, cbytes, _ = blosc.get_cbuffer_sizes(data)
    except Exception:  # the blosc module raises several types
        return None
    if size != nbytes or cbytes != len(data):
        return None
    check_allocation(nbytes, f"a stored window field's {what}")
    try:
        out = blosc.decompress(data)
    except Exception:
        return None
    if len(out) != nbytes:
        return None
    return np.frombuffer(out, dt)


def _unpacked(z, layout: dict):
    """Format 2's arrays back as they were in memory: ``(origins, values, masks, ages, background,
    carry)``, or None when they do not fit their layout."""
    vdt, vshape = np.dtype(layout["values"][0]), tuple(int(x) for x in layout["values"][1])
    mshape = tuple(int(x) for x in layout["masks"][1])
    adt, ashape, anarrow = np.dtype(layout["ages"][0]), tuple(int(x) for x in layout["ages"][1]), layout["ages"][2]
    n_vox = math.prod(mshape)
    origins = z["origins"]
    if len(vshape) < 1 or vshape[: len(mshape)] != mshape or ashape != mshape or len(origins) != mshape[0]:
        return None
    bits = _unsqueezed(z["masks"], np.uint8, (n_vox + 7) // 8, "active mask")
    if bits is None:
        return None
    masks = np.unpackbits(bits, count=n_vox).view(np.bool_).reshape(mshape)
    per = math.prod(vshape[len(mshape) :])
    if layout["sparse"]:
        active = _unsqueezed(z["values"], vdt, int(np.count_nonzero(masks)) * per, "values")
        if active is None:
            return None
        values = np.zeros(vshape, vdt)  # +0.0 in every inactive voxel, as stored
        # a voxel's components as one record, placed by flat index: 7x faster than a boolean mask
        rec = np.dtype((np.void, per * vdt.itemsize))
        flat = values.reshape(n_vox, per).view(rec).reshape(n_vox)
        flat[np.flatnonzero(masks)] = active.reshape(-1, per).view(rec).reshape(-1)
    else:
        values = _unsqueezed(z["values"], vdt, math.prod(vshape), "values")
        if values is None:
            return None
        values = values.reshape(vshape)
    ages = _unsqueezed(z["ages"], anarrow, n_vox, "ages")
    if ages is None:
        return None
    return origins, values, masks, ages.astype(adt).reshape(ashape), z["background"], z["carry"]


class WindowStore:
    """The on-disk stores of one motion cache's merged history-window fields.

    Pass it as ``fields_memo=`` to :func:`vdbflow.advect_sequence` (or
    :func:`vdbflow.advect_keyframe`); each call opens the store of its own chain
    (:meth:`chain`).  ``max_bytes`` bounds the stores of the cache together.
    """

    def __init__(self, cache_dir, *, max_bytes: int = MAX_BYTES):
        self.root = Path(cache_dir) / STORE_DIR
        self.max_bytes = int(max_bytes)
        self.reused = 0  # fields read from disk, over the calls made with this store
        self.written = 0  # fields written

    def chain(self, seq, *, window, frame, chain, relative):
        """The store of one chain (a :class:`_Chain`), or None when it cannot be keyed."""
        if Path(seq.cache_dir or "") / STORE_DIR != self.root:
            return None
        digest = chain_digest(seq, window=window, frame=frame, chain=chain, relative=relative)
        if digest is None:
            return None
        return _Chain(self, digest, seq.transform)


class _Chain:
    """One chain's store: the ``fields_memo`` protocol of :func:`advect_sequence` (``(chain, k) in``,
    ``get``, item assignment) over the folder of its digest."""

    def __init__(self, store: WindowStore, digest: str, transform):
        self.store, self.digest, self.transform = store, digest, transform
        self.folder = store.root / digest
        self.entries: dict[int, dict] = {}
        self.bad: set[int] = set()
        self.tmp: Path | None = None
        self.new: dict[int, dict] = {}
        self.disabled = False
        self.budget = store.max_bytes
        self.used = 0
        try:
            idx = json.loads((self.folder / _INDEX).read_text())
            if idx.get("format") == _FORMAT and idx.get("digest") == digest:
                self.entries = {int(k): v for k, v in idx["entries"].items()}
                with contextlib.suppress(OSError):  # read-only storage: still read
                    os.utime(self.folder / _INDEX)  # recently used (the bound removes the least)
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            self.entries = {}

    # -- the memo protocol -------------------------------------------------------------
    def __contains__(self, key) -> bool:
        return key[1] in self.entries and key[1] not in self.bad

    def get(self, key, default=None):
        k = key[1]
        if k not in self.entries or k in self.bad:
            return default
        try:
            out = self._load(k, self.entries[k])
        except (OSError, ValueError, KeyError, TypeError, IndexError, EOFError, MemoryCapError):
            out = None  # a miss: the field is read and merged again
        if out is None:
            self.bad.add(k)
            return default
        self.store.reused += 1
        return out

    def _load(self, k: int, e: dict):
        from .window import WindowState

        path = self.folder / e["file"]
        if not np.array_equal(np.asarray(e["transform"]), self.transform.matrix) or path.stat().st_size != e["size"]:
            return None
        data = path.read_bytes()  # read once: checked, then decoded from memory
        if hashlib.sha256(data).hexdigest() != e["sha256"]:
            return None
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            got = _unpacked(z, e["layout"])
        if got is None:
            return None
        a = dict(zip(("origins", "values", "masks", "ages", "background", "carry"), got))
        g = SparseGrid(
            name=e["name"],
            transform=self.transform,
            value_type=e["value_type"],
            leaf_origins=a["origins"],
            leaf_values=a["values"],
            leaf_masks=a["masks"],
            background=a["background"],
            grid_class=e["grid_class"],
            vector_type=e["vector_type"],
            metadata=e["metadata"],
        )
        st = WindowState(grid=g, ages=frozen(a["ages"]), carry=frozen(a["carry"]), time=e["time"], merges=e["merges"])
        return g, st

    def __setitem__(self, key, value) -> None:
        if self.disabled:
            return
        k = key[1]
        g, st = value
        size = g.leaf_values.nbytes + g.leaf_masks.nbytes + g.leaf_origins.nbytes + st.ages.nbytes
        if self.used + size > self.budget:
            return
        try:
            if self.tmp is None:
                self.store.root.mkdir(exist_ok=True)
                self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.digest}.", suffix=".tmp", dir=self.store.root))
            name = f"{k}.npz"
            path = self.tmp / name
            arrays, layout = _packed(g, st)
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            data = buf.getvalue()
            path.write_bytes(data)  # digested from memory: not read back
            os.chmod(path, file_mode())
        except OSError:  # read-only or full storage: no store, the run goes on
            self.disabled = True
            self.close()
            return
        self.used += size
        self.new[k] = {
            "file": name,
            "size": len(data),
            "sha256": hashlib.sha256(data).hexdigest(),
            "name": g.name,
            "value_type": g.value_type,
            "grid_class": g.grid_class,
            "vector_type": g.vector_type,
            "metadata": _json_meta(dict(g.metadata)),
            "transform": g.transform.matrix.tolist(),
            "time": None if st.time is None else float(st.time),
            "merges": int(st.merges),
            "layout": layout,
        }

    # -- the end of a call --------------------------------------------------------------
    def commit(self) -> None:
        """Put the fields written by this call into place (with the stored ones still good)."""
        if self.tmp is None or not self.new or self.disabled:
            self.close()
            return
        try:
            entries = dict(self.new)
            for k, e in self.entries.items():  # the stored ones this call reused: carried over
                if k in entries or k in self.bad:
                    continue
                src, dst = self.folder / e["file"], self.tmp / e["file"]
                try:
                    os.link(src, dst)
                except OSError:
                    with contextlib.suppress(OSError):
                        shutil.copyfile(src, dst)
                if dst.exists():
                    entries[k] = e
            index = {
                "format": _FORMAT,
                "digest": self.digest,
                "written": time.time(),
                "entries": {str(k): v for k, v in sorted(entries.items())},
            }
            with replacing(self.tmp / _INDEX) as t:
                Path(t).write_text(json.dumps(index))
            os.chmod(self.tmp, 0o777 & ~umask())
            self._swap_in()
            self.store.written += len(self.new)
        except OSError:
            pass
        finally:
            self.close()
        _prune(self.store.root, self.store.max_bytes, keep=self.folder)

    def _swap_in(self) -> None:
        """Put this call's folder in place, unless the one there holds every field ours does (and
        none of it was found bad).  Another writer may swap its own in at the same moment, between
        our two renames: then the one it put there is looked at again, a few times
        (:data:`_SWAP_TRIES`), so a smaller store that got in between does not push out ours."""
        mine = json.loads((self.tmp / _INDEX).read_text())["entries"]
        olds = []
        try:
            for attempt in range(_SWAP_TRIES):
                try:
                    os.rename(self.tmp, self.folder)
                    self.tmp = None
                    return
                except OSError:
                    pass
                # a folder is there: another process's (the same fields), an older, smaller one, or
                # one of another format (none: another writer is between its renames)
                try:
                    idx = json.loads((self.folder / _INDEX).read_text())
                    ok = idx.get("format") == _FORMAT and idx.get("digest") == self.digest
                    there = idx["entries"] if ok else {}
                except (OSError, ValueError, KeyError, TypeError, AttributeError):
                    there = {}
                # (what this call found bad was in the folder it read, which the first try sees)
                if set(mine) <= set(there) and not (self.bad and attempt == 0):
                    return  # as good as ours: keep it (close() removes ours)
                old = self.store.root / f".{self.digest}.old-{os.getpid()}-{time.monotonic_ns()}"
                try:
                    os.rename(self.folder, old)
                    olds.append(old)
                except OSError:
                    pass  # gone meanwhile: ours goes in at the next try
        finally:
            for old in olds:
                shutil.rmtree(old, ignore_errors=True)

    def close(self) -> None:
        """Remove what this call wrote and did not put into place."""
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None


def _prune(root: Path, max_bytes: int, *, keep: Path) -> None:
    """Remove the least recently used stores of ``root`` until they take at most ``max_bytes``."""
    try:
        folders = []
        for d in root.iterdir():
            if d.name.startswith("."):  # another run's temporary folder; one a crash left goes after a day
                with contextlib.suppress(OSError):
                    if time.time() - d.stat().st_mtime > 86400:
                        shutil.rmtree(d, ignore_errors=True)
                continue
            size = sum(f.stat().st_size for f in d.iterdir())
            try:
                used = (d / _INDEX).stat().st_mtime
            except OSError:
                used = 0.0
            folders.append((used, size, d))
    except OSError:
        return
    for d in least_recently_used(folders, max_bytes=max_bytes, keep=keep):
        shutil.rmtree(d, ignore_errors=True)

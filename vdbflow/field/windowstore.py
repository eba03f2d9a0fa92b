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

Where the window is sampled lazily (a history index: :mod:`vdbflow.field.lazy`), what a chain keeps
is not whole fields but each substep interval's sampler atlases at the leaves its points could
reach, with :data:`ATLAS_MARGIN` voxels around them (:class:`_Atlases`, the on-disk form of
:class:`vdbflow.field.atlasmemo.AtlasMemo`), under a digest of the same inputs and of the lazy
window's code, its atlas layout and whether an interval's second field is kept (and the history
index's digest in place of ``motion.json``'s and the files': it is of them).  The chain's folder
holds segments, each the intervals one call merged, named by the time it was written and the writer:

    CACHE/.vdbflow-windows/<digest>/<segment>/index.json    (written last: the layout, the files' sizes)
    CACHE/.vdbflow-windows/<digest>/<segment>/tables.bin    int64: the leaf keys, lookup tables, a row per interval
    CACHE/.vdbflow-windows/<digest>/<segment>/values.bin    (n, C) of the value type: the padded atlases, backgrounds
    CACHE/.vdbflow-windows/<digest>/<segment>/masks.bin     bool: the atlases' active masks

A later process maps every segment's values and masks (read only, nothing copied; the newest first,
while their bytes fit the memory cap and the store's bound) and samples an interval from the newest
atlas whose leaves hold its points' reach, as it is (bit for bit: a sample reads only leaves inside
its reach), merging lazily elsewhere.  A call that merged any interval writes those intervals alone
as a new segment (a temporary folder renamed into the chain's: atomic; two writers add two
segments), and nothing stored is rewritten: a drawing moved past the margin costs the intervals it
merged, not the whole chain, and the drawings before it stay stored.  A segment an interval was
sampled from has its index's time renewed: the bound removes the least recently used segments
(:func:`_prune`).  Each index records its files' sizes, checked before the map, and a SHA-256 of
``tables.bin`` and of its own layout: a truncated file, a corrupt table or offset, is a miss of that
segment only, and an offset is checked against the files before it is used (the values' and masks'
bytes are not digested, as the history index's are not: reading them all would cost what the map
saves).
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
from ..core.limits import check_allocation
from ._kernels import PAD
from .atlasmemo import reached
from .frames import _track_digest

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
# the modules whose code decides the merged fields: a change to any of them is a new digest (core's:
# the leaf keys' packing and the grids' leaf keys, what the stored keys and tables mean; the transform
# and the camera, what a field in the camera's frame is)
_SOURCES = ("window.py", "frames.py", "sequence.py", "windowstore.py", "_kernels.py", "integrate.py")
_SOURCES += ("../core/keys.py", "../core/grid.py", "../core/transform.py", "../core/camera.py")
# and the lazy window's atlases (and the history index they are merged from)
_ATLAS_SOURCES = (*_SOURCES, "lazy.py", "sampling.py", "atlasmemo.py", "../io/history.py")
_ATLAS_FORMAT = 2  # 2: a chain's folder of segments (1: one folder, rewritten whole)
#: voxels of reach kept around the points' in stored atlases (a drawing moved by less samples them):
#: the demo's key frame's take 641 MB at 1 (docs/advection.md, at ecfe319); 1.10 GB at --watch's 2
#: (field.atlasmemo.MARGIN) and 0.53 GB at none were measured at c17172b (0.78 GB at 1 then), before
#: the shared lookup tables and first fields written once, so are high
ATLAS_MARGIN = 1.0
#: an atlas folder's files: int64 (leaf keys, lookup tables, the intervals' rows), the values
#: ((n, C) rows of the value type: atlases and backgrounds) and the active masks (bool)
_ATLAS_FILES = ("tables.bin", "values.bin", "masks.bin")
#: an interval's row: its first grid, its keys' count and offset, its fields' offsets (6 each, the
#: second's -1 when it has none), its speed (float64 bits)
_ROW = 16


#: what converting a damaged index's numbers and fields raises (``int(1e400)``: OverflowError); with
#: RecursionError (deeply nested JSON) and OSError, a miss, never a traceback
_BAD_INDEX = (ValueError, KeyError, TypeError, AttributeError, OverflowError)


def _time(t) -> float | None:
    """A stored field's time: None or a finite float (else ValueError, a miss)."""
    if t is None:
        return None
    if not math.isfinite(t := float(t)):
        raise ValueError("a non-finite time")
    return t


def _written(t) -> float:
    """When a segment was written, as its index says (not covered by its SHA-256): 0 (the oldest)
    when that is not a finite number."""
    try:
        t = float(t)
    except (TypeError, ValueError, OverflowError):
        return 0.0
    return t if math.isfinite(t) else 0.0


@functools.cache
def _source_digest(names: tuple = _SOURCES) -> str:
    """The SHA-256 of the source of ``names`` (paths relative to this package's folder)."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in names:
        h.update((here / name).read_bytes())
    return h.hexdigest()


def _frame_part(fr):
    """What the frame contributes to the digest (None: it has none)."""
    if fr is None:
        return "world"
    track = getattr(fr, "_track", None)
    if track is None:
        return None  # a callable frame: nothing to key it by
    return {"name": fr.name, "track": _track_digest(track).hex()}  # (hashed once per track)


def chain_digest(seq, *, window, frame, chain, relative: bool, kind: dict | None = None) -> str | None:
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
    kind : dict or None
        What else the stored form depends on (:class:`_Atlases`': the lazy window's atlas format,
        the code that makes them, whether the interval's second field is kept); None: merged fields.
    """
    from .. import __version__

    if seq.cache_dir is None or window is None or callable(window.shift):
        return None
    fpart = _frame_part(frame)
    if fpart is None:
        return None
    hist = getattr(seq, "history", None)
    if kind is not None and hist is not None and isinstance(hist.meta.get("digest"), str):
        # the lazy window's atlases are merged from the history index, whose digest is of motion.json's
        # bytes and every sample file's name, size and st_mtime_ns (stat'ed when the sequence opened)
        inputs = {"history": hist.meta["digest"]}
    else:
        try:
            files = []
            for src in seq.sources:
                st = os.stat(src)
                files.append([os.path.basename(src), st.st_size, st.st_mtime_ns])
            manifest = hashlib.sha256((Path(seq.cache_dir) / "motion.json").read_bytes()).hexdigest()
        except (OSError, TypeError):
            return None
        inputs = {"manifest": manifest, "files": files}
    key = {
        "format": _FORMAT,
        "vdbflow": __version__,
        "code": _source_digest(),
        **inputs,
        "times": hashlib.sha256(np.ascontiguousarray(seq.times, np.float64).tobytes()).hexdigest(),
        "transform": seq.transform.matrix.tolist(),
        "grid": [seq.grid_name, seq.split, seq.staggered, seq.camera_relative],
        "offsets": [None if o is None else np.asarray(o).tolist() for o in seq.offsets],
        "window": [window.max_age, None if window.shift is None else list(window.shift), window.anchor],
        "chain": [chain[1], None if chain[2] is None else [None if x is None else float(x) for x in chain[2]]],
        "frame": fpart,
        "relative": bool(relative),
    }
    if kind is not None:
        key["kind"] = kind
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
        self.sampled = 0  # lazy windows' intervals sampled from stored atlases
        self.merged = 0  # lazy windows' intervals merged again (and stored)

    def chain(self, seq, *, window, frame, chain, relative):
        """The store of one chain (a :class:`_Chain`), or None when it cannot be keyed."""
        if Path(seq.cache_dir or "") / STORE_DIR != self.root:
            return None
        digest = chain_digest(seq, window=window, frame=frame, chain=chain, relative=relative)
        if digest is None:
            return None
        return _Chain(self, digest, seq.transform)

    def atlases(self, seq, *, window, frame, chain, relative, linear: bool, margin: float = ATLAS_MARGIN):
        """The stored atlases of one chain of a lazily sampled window (an :class:`_Atlases`), or
        None when it cannot be keyed; ``linear``: the intervals' second fields are kept too (time
        interpolation ``"linear"``)."""
        if Path(seq.cache_dir or "") / STORE_DIR != self.root:
            return None
        kind = {"atlases": _ATLAS_FORMAT, "linear": bool(linear), "pad": PAD, "code": _source_digest(_ATLAS_SOURCES)}
        digest = chain_digest(seq, window=window, frame=frame, chain=chain, relative=relative, kind=kind)
        if digest is None:
            return None
        return _Atlases(self, digest, margin=margin)


class _Folder:
    """One digest's folder of a store, written whole or not at all: what a call writes goes into a
    private temporary folder beside it (:meth:`_tmpdir`), put into place by :meth:`_publish` (with
    :data:`_INDEX` written last) or removed by :meth:`close`.  :meth:`_as_good` says whether a folder
    another process put there first is kept instead of ours."""

    def __init__(self, store: "WindowStore", digest: str):
        self.store, self.digest = store, digest
        self.folder = store.root / digest
        self.tmp: Path | None = None

    def _index(self, folder: Path) -> dict | None:
        """``folder``'s index when it is of this format and digest, else None."""
        try:
            idx = json.loads((folder / _INDEX).read_text())
            return idx if idx.get("format") == _FORMAT and idx.get("digest") == self.digest else None
        except (OSError, RecursionError, *_BAD_INDEX):
            return None

    def _tmpdir(self) -> Path:
        if self.tmp is None:
            self.store.root.mkdir(exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.digest}.", suffix=".tmp", dir=self.store.root))
        return self.tmp

    def _as_good(self, there: dict | None, mine: dict, attempt: int) -> bool:
        raise NotImplementedError

    def _publish(self, index: dict) -> None:
        """Write ``index`` (the format and digest added) into the temporary folder, put it in place
        (:meth:`_swap_in`) and bound the stores (:func:`_prune`); an OSError leaves none."""
        try:
            index = {"format": _FORMAT, "digest": self.digest, "written": time.time(), **index}
            with replacing(self.tmp / _INDEX) as t:
                Path(t).write_text(json.dumps(index))
            os.chmod(self.tmp, 0o777 & ~umask())
            self._swap_in(index)
        finally:
            self.close()
        _prune(self.store.root, self.store.max_bytes, keep=self.folder)

    def _swap_in(self, mine: dict) -> None:
        """Put this call's folder in place, unless the one there is as good (:meth:`_as_good`).
        Another writer may swap its own in at the same moment, between our two renames: then the
        one it put there is looked at again, a few times (:data:`_SWAP_TRIES`), so a smaller store
        that got in between does not push out ours."""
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
                if self._as_good(self._index(self.folder), mine, attempt):
                    return  # keep it (close() removes ours)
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


class _Chain(_Folder):
    """One chain's store: the ``fields_memo`` protocol of :func:`advect_sequence` (``(chain, k) in``,
    ``get``, item assignment) over the folder of its digest."""

    def __init__(self, store: WindowStore, digest: str, transform):
        super().__init__(store, digest)
        self.transform = transform
        self.entries: dict[int, dict] = {}
        self.bad: set[int] = set()
        self.new: dict[int, dict] = {}
        self.disabled = False
        self.budget = store.max_bytes
        self.used = 0
        idx = self._index(self.folder)
        try:
            if idx is not None:
                self.entries = {int(k): v for k, v in idx["entries"].items() if isinstance(v, dict)}
                with contextlib.suppress(OSError):  # read-only storage: still read
                    os.utime(self.folder / _INDEX)  # recently used (the bound removes the least)
        except _BAD_INDEX:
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
        except (OSError, IndexError, EOFError, MemoryCapError, *_BAD_INDEX):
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
        st = WindowState(
            grid=g, ages=frozen(a["ages"]), carry=frozen(a["carry"]), time=_time(e["time"]), merges=int(e["merges"])
        )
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
            name = f"{k}.npz"
            path = self._tmpdir() / name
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
                try:
                    src, dst = self.folder / e["file"], self.tmp / e["file"]
                except TypeError:
                    continue  # (a damaged entry: not carried)
                try:
                    os.link(src, dst)
                except OSError:
                    with contextlib.suppress(OSError):
                        shutil.copyfile(src, dst)
                if dst.exists():
                    entries[k] = e
            self._publish({"entries": {str(k): v for k, v in sorted(entries.items())}})
            self.store.written += len(self.new)
        except OSError:
            self.close()

    def _as_good(self, there, mine, attempt) -> bool:
        """The folder there holds every field ours does (and none of it was found bad: what this
        call found bad was in the folder it read, which the first try sees)."""
        have = there.get("entries") if there is not None else None
        return isinstance(have, dict) and set(mine["entries"]) <= set(have) and not (self.bad and attempt == 0)


class _Segment:
    """One segment of an atlas chain, mapped: its folder, when it was written, its tables (int64),
    intervals' rows, values and masks (maps of its files), and interval (its first grid) -> row."""

    __slots__ = ("path", "written", "tables", "rows", "values", "masks", "entries", "nbytes", "used")

    def __init__(self, path, written, tables, rows, values, masks, nbytes):
        self.path, self.written, self.nbytes = path, written, nbytes
        self.tables, self.rows, self.values, self.masks = tables, rows, values, masks
        self.entries = dict(zip(rows[:, 0].tolist(), range(len(rows))))
        self.used = False  # whether an interval was sampled from it (its stamp renewed once)


class _Atlases(_Folder):
    """One chain's lazy-window atlases on disk: the ``atlases`` protocol of :func:`advect_sequence`
    (:class:`vdbflow.field.atlasmemo.AtlasMemo`'s ``atlas_reached``, ``room``, ``keep_atlas``,
    ``maps``, ``margin``), for a later process (format in the module docstring).  The chain's folder
    holds segments, each the intervals one call merged; every segment is mapped when opened (its
    sizes and the SHA-256 of its tables checked first, the bytes of all against the memory cap and
    the store's bound, newest first); an interval whose reach stays inside one of its stored
    atlases (the newest first) is sampled from the map as it is.  Intervals merged again (a moved
    drawing, a longer span) are written to a temporary folder as they are made, which becomes a new
    segment at the end of the call: nothing stored is copied."""

    def __init__(self, store: WindowStore, digest: str, *, margin: float):
        super().__init__(store, digest)
        self.margin = float(margin)
        self.hits = 0  # intervals sampled from the stored atlases
        self.misses = 0  # intervals merged (and written)
        self.segments: list[_Segment] = []  # newest first
        self.entries: dict[int, list] = {}  # interval (its first grid) -> [(segment, row)], newest first
        self._layout: tuple | None = None  # (value dtype, components) of the atlases
        self._views: dict[int, list] = {}  # interval -> its stored [(keys, fields, segment)]
        self._hit: _Segment | None = None  # the segment the last interval was sampled from
        self._new: dict[int, list] = {}  # interval -> its row (written to this call's segment)
        self._files = None
        self._sizes = [0, 0, 0]  # items written to tables.bin, values.bin (rows) and masks.bin
        self._last = None  # the last interval written: its keys, second field and that field's offsets
        self.disabled = False
        self._open()

    def _open(self) -> None:
        try:
            names = sorted((d for d in os.listdir(self.folder) if not d.startswith(".")), reverse=True)
        except OSError:
            return  # none stored
        mapped = 0
        for name in names:  # (named by the time they were written: the newest first)
            try:
                with _folder_files(self.folder / name) as fopen:
                    seg = self._map(fopen, self.folder / name, mapped)
            except (OSError, RecursionError, MemoryCapError, *_BAD_INDEX):
                seg = None  # a miss: its intervals are merged again where asked
            if seg is not None:
                mapped += seg.nbytes
                self.segments.append(seg)
        self.segments.sort(key=lambda g: -g.written)
        for seg in self.segments:
            for first, row in seg.entries.items():
                self.entries.setdefault(first, []).append((seg, row))

    def _map(self, fopen, path: Path, mapped: int) -> _Segment | None:
        """Map one segment's files, each opened by ``fopen(name)`` in the one folder it opened (one a
        writer or the bound removes meanwhile is not mixed with another); ``mapped``: the bytes of
        the segments mapped before it.  None: not of this chain, format or layout, or a damaged one."""
        with fopen(_INDEX) as fh:
            idx = json.loads(fh.read())
        if idx.get("format") != _FORMAT or idx.get("digest") != self.digest or idx.get("kind") != "atlases":
            return None
        if idx.get("pad") != PAD:
            return None
        dt, C, n = np.dtype(idx["dtype"]), int(idx["components"]), int(idx["intervals"])
        if self._layout is not None and (dt, C) != self._layout:
            return None
        sizes = [int(x) for x in idx["sizes"]]
        nbytes = [sizes[0] * 8, sizes[1] * C * dt.itemsize, sizes[2]]
        if mapped + sum(nbytes) > self.store.max_bytes:
            return None
        check_allocation(mapped + sum(nbytes), "a stored lazy window's atlases")
        files = []
        try:
            files.extend(fopen(f) for f in _ATLAS_FILES)
            if [os.fstat(fh.fileno()).st_size for fh in files] != nbytes:
                return None  # truncated
            raw = files[0].read()
            if _atlas_sha(raw, idx) != idx["sha256"]:
                return None  # corrupt tables, offsets or layout
            values, masks = (
                np.memmap(fh, np.uint8, mode="r").view(np.ndarray) if b else np.zeros(0, np.uint8)
                for fh, b in zip(files[1:], nbytes[1:])
            )
        finally:
            for fh in files:
                fh.close()  # (a map outlives its file)
        tables = np.frombuffer(raw, np.int64)
        rows = tables[int(idx["rows"]) : int(idx["rows"]) + n * _ROW].reshape(n, _ROW)
        self._layout = (dt, C)
        values, masks = values.view(dt).reshape(-1, C), masks.view(np.bool_)
        return _Segment(path, _written(idx.get("written")), tables, rows, values, masks, sum(nbytes))

    def _stored(self, first: int) -> list:
        """The stored ``(keys, (fa, fb, speed), segment)`` of interval ``first``, the newest first, as
        views of the maps (a row that does not fit its files left out)."""
        got = self._views.get(first)
        if got is None:
            got = []
            for seg, i in self.entries.get(first, ()):
                row = seg.rows[i]
                one = _unpacked_row(seg, row.tolist(), float(row[_ROW - 1 :].view(np.float64)[0]))
                if one is not None:
                    got.append((*one, seg))
            self._views[first] = got
        return got

    # -- the atlases protocol -------------------------------------------------------------
    def atlas_reached(self, key, xyz_is: np.ndarray, maps, radius: float):
        """The stored ``(fa, fb, speed)`` of interval ``key`` (``(chain, first grid)``) whose leaves hold
        the reach of ``xyz_is`` (:func:`vdbflow.field.atlasmemo.reached`; the last interval's segment's
        first, then the newest), else None."""
        got = self._stored(key[1])
        if len(got) > 1 and got[0][2] is not self._hit:  # the segment of the last hit first (the same drawing)
            got = sorted(got, key=lambda c: c[2] is not self._hit)
        for keys, fields, seg in got:
            if reached(keys, xyz_is, maps, radius):
                self._hit = seg
                if not seg.used:  # recently used (the bound removes the least)
                    seg.used = True
                    with contextlib.suppress(OSError):  # (read-only storage: still read)
                        os.utime(seg.path / _INDEX)
                return fields
        return None

    def room(self, key, leaves: int, field: tuple) -> bool:
        """Whether interval ``key``'s two fields at ``leaves`` leaves fit in the store's bound."""
        row = field[1].shape[1] * field[1].dtype.itemsize + 1
        used = 8 * self._sizes[0] + self._sizes[1] * row + self._sizes[2]
        return not self.disabled and used + 2 * leaves * (PAD * row + 8) <= self.store.max_bytes

    def keep_atlas(self, key, keys: np.ndarray, fields: tuple) -> bool:
        """Write interval ``key``'s ``fields`` ``(fa, fb, speed)``, made at the sorted leaves
        ``keys``, into this call's segment; whether written."""
        if self.disabled:
            return False
        fa, fb, speed = fields
        layout = (fa[1].dtype, fa[1].shape[1])
        if self._layout is not None and layout != self._layout or fa[0].dtype != np.int64:
            return False
        try:
            if self._files is None:
                tmp = self._tmpdir()
                self._files = tuple(open(tmp / f, "wb") for f in _ATLAS_FILES)
            self._layout = layout
            row = [int(key[1]), len(keys), self._put(0, np.asarray(keys, np.int64))]
            last = self._last
            # an interval's first field is the window where the last one's second is: at the same leaves,
            # the same bytes (a third of the demo's intervals), written once
            same = last is not None and np.array_equal(last[0], keys) and _same_bits(last[1], fa)
            a = last[2] if same else self._put_field(fa)
            b = [-1] * 6 if fb is fa else self._put_field(fb, like=(fa[0], a[0]))
            self._last = (np.asarray(keys), fb, a if fb is fa else b)
        except OSError:  # read-only or full storage: none written, the run goes on
            self.disabled = True
            self.close()
            return False
        self._new[int(key[1])] = [*row, *a, *b, int(np.float64(speed).view(np.int64))]
        return True

    def maps(self, key, make):
        """The frame's stage maps (not stored: ``make()``)."""
        return make()

    def _put(self, which: int, a: np.ndarray) -> int:
        """Append ``a`` to file ``which`` (its items: int64, value rows, bools); its offset in items."""
        a = np.ascontiguousarray(a)
        self._files[which].write(a.data if a.size else b"")
        off = self._sizes[which]
        self._sizes[which] += len(a)
        return off

    def _put_field(self, f: tuple, like: tuple | None = None) -> list:
        """Write one field tuple; ``like``: another's table and its offset, taken when it is the same
        table (the two fields of an interval are at the same leaves: one lookup table)."""
        table, vals, msk, extra = f
        same = like is not None and (like[0] is table or np.array_equal(like[0], table))
        return [
            like[1] if same else self._put(0, table),
            len(table),
            self._put(1, vals),
            len(vals) // PAD,
            self._put(2, msk),
            self._put(1, extra),
        ]

    def _shut(self) -> None:
        if self._files is not None:
            for fh in self._files:
                with contextlib.suppress(OSError):
                    fh.close()
            self._files = None

    # -- the end of a call --------------------------------------------------------------
    def commit(self) -> None:
        """Put the intervals this call merged into place as a new segment of the chain (the stored
        segments stay as they are); nothing is written when it merged none."""
        if self.disabled or not self._new:
            self.close()
            return
        try:
            rows = self._put(0, np.array([self._new[k] for k in sorted(self._new)], np.int64).reshape(-1, _ROW).ravel())
            self._shut()
            dt, C = self._layout
            index = {"format": _FORMAT, "digest": self.digest, "written": time.time(), "kind": "atlases"}
            index.update(pad=PAD, dtype=dt.str, components=C, intervals=len(self._new), rows=rows, sizes=self._sizes)
            index["sha256"] = _atlas_sha((self.tmp / _ATLAS_FILES[0]).read_bytes(), index)
            with replacing(self.tmp / _INDEX) as t:
                Path(t).write_text(json.dumps(index))
            os.chmod(self.tmp, 0o777 & ~umask())
            seg = self._add_segment()
        except OSError:
            seg = None
        finally:
            self.close()
        if seg is not None:
            _prune(self.store.root, self.store.max_bytes, keep=seg)

    def _add_segment(self) -> Path | None:
        """Rename this call's folder into the chain's as a segment of its own name (the time and the
        process: another writer's segment is another name); retried when the chain's folder went
        meanwhile (the bound removed its last segment) or the name was taken.  None: not put there."""
        for _ in range(_SWAP_TRIES):
            seg = self.folder / f"{time.time_ns():020d}-{os.getpid()}"
            try:
                self.folder.mkdir(exist_ok=True)
                os.rename(self.tmp, seg)
            except OSError:
                continue
            self.tmp = None
            return seg
        return None

    def close(self) -> None:
        self._shut()
        super().close()
        self.store.sampled, self.store.merged = self.store.sampled + self.hits, self.store.merged + self.misses
        self.hits = self.misses = 0


def _unpacked_row(seg: _Segment, r: list, speed: float):
    """Interval row ``r`` of segment ``seg`` as ``(keys, (fa, fb, speed))``, views of its maps (the keys
    copied: writable, as in memory), or None when an offset does not fit its file."""
    T, V, M = seg.tables, seg.values, seg.masks

    def one(t_off, t_n, v_off, L, m_off, x_off):
        n = L * PAD
        f = T[t_off : t_off + t_n], V[v_off : v_off + n], M[m_off : m_off + n], V[x_off : x_off + 1]
        return f if min(t_off, v_off, m_off, x_off, L) >= 0 and [len(a) for a in f] == [t_n, n, n, 1] else None

    keys = T[r[2] : r[2] + r[1]]
    fa = one(*r[3:9])
    fb = fa if r[9] < 0 else one(*r[9:15])
    if fa is None or fb is None or r[1] < 0 or len(keys) != r[1]:
        return None
    return keys.copy(), (fa, fb, speed)


def _same_bits(f: tuple, g: tuple) -> bool:
    """Whether two sampler field tuples hold the same bytes (NaNs and signed zeros too)."""
    for a, b in zip(f, g):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        u = np.dtype(f"u{a.dtype.itemsize}") if a.dtype.itemsize in (1, 2, 4, 8) else None
        if not np.array_equal(a.view(u) if u else a, b.view(u) if u else b):
            return False
    return True


@contextlib.contextmanager
def _folder_files(folder: Path):
    """Yields ``fopen(name)``: a file of ``folder`` opened for reading, binary; where the system can,
    relative to the folder opened once (``dir_fd``), so every file is of that folder even when another
    is renamed into its place meanwhile."""
    if os.open not in os.supports_dir_fd or not hasattr(os, "O_DIRECTORY"):
        yield lambda name: open(folder / name, "rb")
        return
    dfd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        yield lambda name: os.fdopen(os.open(name, os.O_RDONLY, dir_fd=dfd), "rb")
    finally:
        os.close(dfd)


def _atlas_sha(tables: bytes, index: dict) -> str:
    """The SHA-256 an atlas folder's index records: of ``tables.bin`` and of the index's layout."""
    h = hashlib.sha256(tables)
    layout = [index[k] for k in ("kind", "pad", "dtype", "components", "intervals", "rows", "sizes")]
    h.update(json.dumps(layout).encode())
    return h.hexdigest()


def _prune(root: Path, max_bytes: int, *, keep: Path) -> None:
    """Remove the least recently used stores of ``root`` until they take at most ``max_bytes``: a
    chain's folder of whole fields, or one segment of an atlas chain (the chain's folder goes with
    its last segment)."""
    units = []
    try:
        chains = list(root.iterdir())
    except OSError:
        return
    for d in chains:
        try:
            if d.name.startswith("."):  # another run's temporary folder; one a crash left goes after a day
                if time.time() - d.stat().st_mtime > 86400:
                    shutil.rmtree(d, ignore_errors=True)
                continue
            items = list(d.iterdir())
            segments = [s for s in items if s.is_dir() and not s.name.startswith(".")]
            for u in segments or [d]:  # an atlas chain's segments, or a chain of whole fields
                units.append((_used(u), sum(f.stat().st_size for f in u.iterdir()), u))
        except OSError:
            continue  # removed meanwhile (by another process's bound)
    for u in least_recently_used(units, max_bytes=max_bytes, keep=keep):
        shutil.rmtree(u, ignore_errors=True)
        if u.parent != root:
            with contextlib.suppress(OSError):
                os.rmdir(u.parent)  # (only when no segment is left: a writer adding one retries)


def _used(folder: Path) -> float:
    """When a store's folder was last used: its index's time (0: none)."""
    try:
        return (folder / _INDEX).stat().st_mtime
    except OSError:
        return 0.0

"""Motion sequences on one stable index space, and streamed advection through them.

This module owns

* :class:`MotionSequence` -- the substep grids of a motion cache (or any list
  of files or in-memory grids) with their times and one canonical transform.
  Opening checks every file's transform from its header (no tree is read);
  grids that differ by whole voxels are re-expressed exactly in the canonical
  index space, any other difference is a :class:`TransformMismatchError`
  unless ``resample=True`` (then the grid is resampled, with a
  :class:`ResampleWarning`);
* :func:`advect_sequence` and its result :class:`Trajectory`;
* :func:`start_window` -- the history window an advection starts with (its
  pre-roll), built once and handed to :func:`advect_sequence` and to others
  that need it (the lift's support in :func:`vdbflow.advect_keyframe`), and
  :func:`start_voxels` -- its active voxels merged from the history index only at
  the leaves the lift asks for;

Streaming: grids are read when first needed, one ahead on a background
thread, and dropped as soon as the integration has passed them, so memory
holds the grids of the current step, the next one, and the history window.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.errors import FrameError, SequenceError, TransformMismatchError, VdbflowError
from ..core.grid import SparseGrid
from ..core.limits import check_allocation, memory_cap
from ..core.transform import Transform
from ..core.threads import one_blas_thread
from ..io.manifest import Manifest
from .frames import Frame, as_frame, frame_relative, stage_maps, world_motions
from ._kernels import STAGGERED, inside_kernel
from .integrate import NO_FRAME, TABLEAUX, advect, clock, frame_maps, record, scheme, space, velocity_field
from .options import Integration
from .sampling import as_points, check_finite, method_code
from . import lazy as _lazy
from .window import HistoryWindow, WindowState

__all__ = [
    "MotionSequence",
    "Trajectory",
    "advect_sequence",
    "samples_lazily",
    "start_voxels",
    "start_window",
    "ResampleWarning",
]


class ResampleWarning(UserWarning):
    """A grid of a sequence was resampled onto the sequence's transform (values interpolated)."""


# ----------------------------------------------------------------------------------------
# re-expressing grids in the canonical index space
# ----------------------------------------------------------------------------------------
def reindex(grid: SparseGrid, offset, transform: Transform) -> SparseGrid:
    """``grid`` re-expressed on ``transform``, whose index space is ``grid``'s moved by
    the whole-voxel ``offset`` (see :meth:`Transform.index_offset_to`).  Exact: the
    voxels keep their values; a multiple of 8 moves leaf origins only."""
    d = np.asarray(offset, np.int64).reshape(3)
    if not np.any(d):
        return grid if grid.transform == transform else grid.replace(transform=transform)
    if not np.any(d & 7):
        t_ok = grid.tile_count == 0 or not np.any(d[None, :] % grid.tile_sizes[:, None])
        g = grid if t_ok else grid.expand_tiles()
        return g.replace(
            transform=transform,
            leaf_origins=(g.leaf_origins.astype(np.int64) + d).astype(np.int32),
            tile_origins=(g.tile_origins.astype(np.int64) + d).astype(np.int32) if g.tile_count else None,
        )
    return SparseGrid.from_coords(
        grid.coords().astype(np.int64) + d,
        grid.values(),
        transform=transform,
        name=grid.name,
        background=grid.background,
        metadata=dict(grid.metadata),
        grid_class=grid.grid_class,
        vector_type=grid.vector_type,
        value_type=grid.value_type,
    )


def resample_grid(grid: SparseGrid, transform: Transform) -> SparseGrid:
    """``grid`` resampled onto ``transform``: every voxel of the new index space whose
    cell touches the old active region gets the ``"active"`` trilinear value there."""
    from .sampling import sample

    c = grid.coords()
    check_allocation(len(c) * 8 * 3 * 8 * 3, f"resampling grid {grid.name!r}")
    base = np.floor(transform.world_to_index(grid.transform.index_to_world(c))).astype(np.int64)
    corners = np.array([[a, b, cc] for a in (0, 1) for b in (0, 1) for cc in (0, 1)], np.int64)
    ijk = np.unique((base[:, None, :] + corners[None]).reshape(-1, 3), axis=0)
    vals, inside = sample(grid, transform.index_to_world(ijk), method="active")
    return SparseGrid.from_coords(
        ijk[inside],
        vals[inside].astype(grid.dtype),
        transform=transform,
        name=grid.name,
        background=grid.background,
        metadata=dict(grid.metadata),
        grid_class=grid.grid_class,
        vector_type=grid.vector_type,
        value_type=grid.value_type,
    )


# ----------------------------------------------------------------------------------------
# the sequence
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MotionSequence:
    """Substep velocity grids on one transform, loaded on demand (frozen).

    Build with :meth:`open` (a motion cache), :meth:`from_files` or
    :meth:`from_grids`.

    Attributes
    ----------
    times : ndarray of shape (S,), float64
        Strictly increasing substep times in seconds.
    transform : Transform
        The canonical transform every grid is expressed on.
    sources : tuple
        Per substep a file path or an in-memory :class:`SparseGrid`.
    grid_name : str or None
        The grid read from each file (None: the first grid).
    offsets : tuple of (ndarray of shape (3,) or None)
        Whole-voxel re-expression per substep (None: resample; zeros: as is).
    cache_dir : Path or None
        The motion cache folder, when opened from one.
    camera_relative : str or None
        The camera (prim path) the velocities are relative to, for a
        ``--camera-relative`` cache (its manifest's ``camera_relative``);
        None for world velocities.
    manifest : Manifest or None
        The cache's ``motion.json``, when opened from one (read once, kept for the callers).
    """

    times: np.ndarray
    transform: Transform
    sources: tuple
    grid_name: str | None = None
    offsets: tuple = ()
    cache_dir: Path | None = None
    camera_relative: str | None = None
    split: bool = False
    #: the grids are staggered (MAC; class ``staggered``): sampled as OpenVDB's StaggeredBoxSampler
    staggered: bool = False
    manifest: Manifest | None = None
    #: the cache's history index (:class:`vdbflow.io.history.HistoryIndex`) when it has a valid one:
    #: the window's merges read their grids from it, and an advection samples the window lazily
    #: (:mod:`vdbflow.field.lazy`); None: the files are read
    history: object = None

    def __post_init__(self) -> None:
        t = np.array(self.times, dtype=np.float64).reshape(-1)
        t.setflags(write=False)
        object.__setattr__(self, "times", t)
        if len(t) != len(self.sources):
            raise SequenceError(f"{len(self.sources)} grids but {len(t)} times")
        if not len(t):
            raise SequenceError("a motion sequence needs at least one grid")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise SequenceError("sequence times must be finite and strictly increasing")
        if not self.offsets:
            object.__setattr__(self, "offsets", tuple(np.zeros(3, np.int64) for _ in t))

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def open(cls, cache, *, resample: bool = False, manifest: Manifest | None = None) -> "MotionSequence":
        """The sequence of a motion cache folder (its ``motion.json`` manifest, read here unless
        ``manifest`` is given; kept as :attr:`manifest`)."""
        from ..io.manifest import check_sample_files, read_manifest

        # the sample files are stat'ed once: a valid history index's digest has stat'ed them all (its
        # key holds every file's size and mtime, as it was built from them), else they are checked here
        man = read_manifest(cache, check_files=False) if manifest is None else manifest
        digest = man.extra.get("export_digest")
        digest = digest if isinstance(digest, str) else None
        resample = resample or man.extra.get("resample") is True  # an index made with --resample
        hist = None if resample else _valid_history(man)
        if hist is None and manifest is None:
            check_sample_files(man)  # (read_manifest's check: the same error)
        if hist is not None:  # the files' headers were checked when the index was built
            seq = cls._from_history(man, hist)
        else:
            seq = cls._checked_files(
                [s.path for s in man.samples],
                man.times,
                grid=man.grid,
                transform=man.transform,
                resample=resample,
                expect=[(s.time, digest) for s in man.samples],
            )
        object.__setattr__(seq, "cache_dir", Path(man.cache_dir))
        object.__setattr__(seq, "camera_relative", man.camera_relative)
        object.__setattr__(seq, "manifest", man)
        return seq

    @classmethod
    def _from_history(cls, man: Manifest, hist) -> "MotionSequence":
        """The sequence of a cache whose history index is valid: what the headers gave, from the index."""
        m = hist.meta["sequence"]
        return cls(
            times=man.times,
            transform=man.transform,
            sources=tuple(s.path for s in man.samples),
            grid_name=man.grid,
            offsets=tuple(np.asarray(o, np.int64) for o in m["offsets"]),
            split=bool(m["split"]),
            staggered=bool(m["staggered"]),
            history=hist,
        )

    def with_history(self, *, build: bool = True, max_bytes: int | None = None) -> "MotionSequence":
        """This sequence with its cache's history index (:mod:`vdbflow.io.history`), built here
        (every grid read once) when it has none and ``build``; itself when it cannot have one (not
        opened from a cache, a resampled grid, a cache on read-only storage, an index over its cap
        ``max_bytes`` (default :func:`vdbflow.io.history.history_cap`) or one that would leave the
        disk short: then a :class:`~vdbflow.io.history.HistorySkippedWarning` says so)."""
        if self.history is not None or self.manifest is None or any(o is None for o in self.offsets):
            return self
        hist = _valid_history(self.manifest)
        if hist is None and build:
            hist = _build_history(self, max_bytes=max_bytes)
        if hist is None or len(hist) != len(self):
            return self
        return dataclasses.replace(self, history=hist)

    def window_grid(self, k: int) -> SparseGrid:
        """Grid ``k`` as the window's merge takes it (active tiles expanded): from the history
        index when there is one (no file read), else :meth:`grid`."""
        h = self.history
        if h is None:
            return self.grid(k)
        a, b = int(h.starts[k]), int(h.starts[k + 1])
        g = h.meta["grids"][k]
        return SparseGrid(
            name=g["name"],
            transform=self.transform,
            value_type=g["value_type"],
            leaf_origins=np.array(h.origins[a:b]),
            leaf_values=np.array(h.values[a:b]),
            leaf_masks=np.array(h.masks[a:b]),
            background=np.asarray(g["background"], h.values.dtype),
            grid_class=g["grid_class"],
            vector_type=g["vector_type"],
        )

    @classmethod
    def from_files(
        cls,
        paths: Sequence,
        times,
        *,
        grid: str | None = None,
        resample: bool = False,
        camera_relative: str | None = None,
    ) -> "MotionSequence":
        """A sequence of ``.vdb`` files (one velocity grid each) at ``times`` (seconds).

        The first file's transform is the canonical one.  ``grid`` names the grid to
        read from each file (default: the first grid).  ``camera_relative`` names the
        camera the velocities are relative to (None: world velocities).
        """
        paths = [Path(os.fspath(p)) for p in paths]
        seq = cls._checked_files(paths, times, grid=grid, transform=None, resample=resample)
        object.__setattr__(seq, "camera_relative", _relative_name(camera_relative))
        return seq

    @classmethod
    def from_grids(
        cls, grids: Sequence[SparseGrid], times, *, resample: bool = False, camera_relative: str | None = None
    ) -> "MotionSequence":
        """A sequence of in-memory grids; the first grid's transform is the canonical one.
        ``camera_relative`` as for :meth:`from_files`."""
        grids = list(grids)
        if not grids:
            raise SequenceError("a motion sequence needs at least one grid")
        for k, g in enumerate(grids):
            if not isinstance(g, SparseGrid) or g.components != 3:
                raise SequenceError(f"grid {k} of the sequence is not a 3-vector SparseGrid")
        canon = grids[0].transform
        offsets = tuple(
            _offset_or_resample(canon, g.transform, f"grid {k} ({g.name!r})", resample) for k, g in enumerate(grids)
        )
        stag = _one_class([g.grid_class == "staggered" for g in grids], "grids")
        return cls(
            times=_times(times, len(grids)),
            transform=canon,
            sources=tuple(grids),
            offsets=offsets,
            camera_relative=_relative_name(camera_relative),
            staggered=stag,
        )

    @classmethod
    def _checked_files(cls, paths, times, *, grid, transform, resample, expect=None):
        """``expect``: per file the manifest's (time, export digest or None), checked
        against the file's header (:func:`vdbflow.io.manifest.check_sample_header`)."""
        from ..io.manifest import check_sample_header
        from ..io.vdb import read_header

        if not paths:
            raise SequenceError("a motion sequence needs at least one file")
        times = _times(times, len(paths))
        canon = transform
        offsets = []
        split = False
        classes = []
        for i, p in enumerate(paths):
            headers = read_header(p)
            h = next((h for h in headers if grid is None or h.name == grid), None)
            if h is None and grid is not None:
                h = split_header(headers, grid, p)
                split = split or h is not None
            if h is None:
                raise SequenceError(f"{p}: no grid named {grid!r} (grids: {[x.name for x in headers]})")
            if split:
                pass  # three scalar grids: checked by split_header
            elif h.value_type not in ("vec3s", "vec3d"):
                raise SequenceError(
                    f"{p}: grid {h.name!r} holds {h.value_type or h.grid_type}, not a vec3s/vec3d velocity"
                )
            if h.transform is None:
                raise SequenceError(f"{p}: grid {h.name!r} uses a transform the codec does not read ({h.map_type})")
            if expect is not None:
                check_sample_header(p, h.metadata, time=expect[i][0], digest=expect[i][1])
            if canon is None:
                canon = h.transform
            offsets.append(_offset_or_resample(canon, h.transform, str(p), resample))
            classes.append(h.grid_class == "staggered")
        return cls(
            times=times,
            transform=canon,
            sources=tuple(paths),
            grid_name=grid,
            offsets=tuple(offsets),
            split=split,
            staggered=_one_class(classes, f"files ({paths[0]} ...)"),
        )

    # -- access --------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.times)

    def grid(self, k: int) -> SparseGrid:
        """Grid ``k`` on the canonical transform (read from its file if needed)."""
        return self._finish(k, self._read(k))

    def _finish(self, k: int, g: SparseGrid) -> SparseGrid:
        # resampling runs numba's parallel sampler: keep it on the calling thread
        return resample_grid(g, self.transform) if self.offsets[k] is None else g

    def _read(self, k: int) -> SparseGrid:
        """Grid ``k`` read and re-expressed by whole voxels (not yet resampled);
        safe to run on a background thread."""
        k = int(k)
        if not 0 <= k < len(self):
            raise SequenceError(f"grid index {k} out of range for a sequence of {len(self)}")
        src = self.sources[k]
        if isinstance(src, SparseGrid):
            g, where = src, f"grid {k} ({src.name!r})"
        else:
            from ..io.vdb import read_grid, read_grids

            where = str(src)
            if self.split:
                g = vector_from_components(read_grids(src), self.grid_name, where)
            else:
                g = read_grid(src, self.grid_name)
            if g.components != 3:
                raise SequenceError(f"{where}: grid {g.name!r} holds {g.value_type}, not a velocity")
        check_finite(g, where)
        off = self.offsets[k]
        if off is None:
            return g
        if g.transform != self.transform and not np.any(off):
            # the header said equal up to a zero offset; keep one exact transform object
            g = g.replace(transform=self.transform)
        return reindex(g, off, self.transform)

    def __repr__(self) -> str:
        where = f" in {self.cache_dir}" if self.cache_dir else ""
        return (
            f"MotionSequence({len(self)} grids, t={self.times[0]:.6g}..{self.times[-1]:.6g} s{where}, "
            f"{self.transform.describe()})"
        )


def split_header(headers, name: str, where):
    """The header of ``name.x`` when a file holds a velocity as three scalar grids ``name.x/.y/.z``
    (Houdini's split vector), else None; the three must share their transform."""
    parts = [next((h for h in headers if h.name == f"{name}.{c}"), None) for c in "xyz"]
    if not all(parts):
        return None
    for h in parts:
        if h.value_type not in ("float", "double"):
            raise SequenceError(f"{where}: grid {h.name!r} holds {h.value_type}, not a scalar velocity component")
        if h.transform is None or h.transform != parts[0].transform:
            raise SequenceError(f"{where}: the grids {name}.x/.y/.z do not share one transform")
    return parts[0]


def vector_from_components(grids, name: str, where) -> SparseGrid:
    """One vec3s grid from the scalar grids ``name.x``, ``name.y``, ``name.z`` (active where any is;
    a component inactive there takes its grid's background)."""
    comps = []
    for c in "xyz":
        g = next((g for g in grids if g.name == f"{name}.{c}"), None)
        if g is None:
            raise SequenceError(f"{where}: no grid {name}.{c}")
        comps.append(g)
    coords = [g.coords().astype(np.int64) for g in comps]
    allc = np.concatenate(coords)
    uniq, inv = np.unique(allc, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    vals = np.empty((len(uniq), 3), np.float32)
    start = 0
    for j, (g, c) in enumerate(zip(comps, coords)):
        vals[:, j] = np.float32(g.background if np.ndim(g.background) == 0 else 0.0)
        vals[inv[start : start + len(c)], j] = g.values().astype(np.float32).reshape(-1)
        start += len(c)
    meta = dict(comps[0].metadata)
    return SparseGrid.from_coords(
        uniq.astype(np.int32),
        vals,
        transform=comps[0].transform,
        name=name,
        vector_type="contravariant relative",
        metadata=meta,
    )


def _one_class(staggered: list, what: str) -> bool:
    """Whether every grid is staggered; a sequence mixing staggered and collocated grids is refused."""
    if any(staggered) and not all(staggered):
        k = staggered.index(not staggered[0])
        raise SequenceError(
            f"the sequence's {what} mix staggered and collocated velocity grids (grid 0 is "
            f"{'' if staggered[0] else 'not '}staggered, grid {k} is {'' if staggered[k] else 'not '}"
            "staggered)"
        )
    return bool(staggered and staggered[0])


def _relative_name(name) -> str | None:
    if name is not None and not isinstance(name, str):
        raise SequenceError(f"camera_relative must be the camera's name (a string) or None, got {name!r}")
    return name or None


def _times(times, n: int) -> np.ndarray:
    try:
        t = np.asarray(times, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SequenceError(f"times must be numbers, got {times!r}") from None
    if len(t) != n:
        raise SequenceError(f"{n} grids but {len(t)} times")
    return t


def _offset_or_resample(canon: Transform, tr: Transform, where: str, resample: bool):
    if tr == canon:
        return np.zeros(3, np.int64)
    try:
        return canon.index_offset_to(tr)
    except TransformMismatchError as e:
        if not resample:
            raise TransformMismatchError(
                f"{where}: transform {tr.describe()} does not match the sequence's {canon.describe()} "
                f"({e}); pass resample=True to resample it"
            ) from None
        warnings.warn(
            f"{where}: resampling from {tr.describe()} onto {canon.describe()}", ResampleWarning, stacklevel=4
        )
        return None


def _history_key(man: Manifest):
    from ..io.history import history_digest

    try:
        text = (Path(man.cache_dir) / "motion.json").read_bytes()
    except OSError:
        return None
    return history_digest(text, [s.path for s in man.samples], man.grid)


def _valid_history(man: Manifest):
    """The cache's history index when one of today's digest is there (the files only stat'ed)."""
    from ..io.history import open_history

    hist = open_history(man.cache_dir, _history_key(man))
    if hist is None:
        return None
    m = hist.meta.get("sequence") or {}
    if len(hist) != len(man.samples) or not np.array_equal(np.asarray(m.get("times", ())), man.times):
        return None
    return hist


def _build_history(seq: "MotionSequence", *, max_bytes: int | None = None):
    """Write the cache's history index (every grid read once, the next one ahead); None when the
    cache's folder cannot take it, or when the index would be over its cap or leave the disk short
    (:func:`vdbflow.io.history.room_for`: asked before anything is written, with the files' sizes
    as the index's least, and before each substep is written, with what it will have written then,
    scaled by the files' sizes, for the rest): then one warning says so and nothing is left."""
    from ..io.history import HistorySkippedWarning, HistoryWriter, open_history, room_for

    digest = _history_key(seq.manifest)
    if digest is None:
        return None
    try:
        sizes = np.array([os.stat(s).st_size for s in seq.sources], np.float64)
    except (OSError, TypeError):
        sizes = np.ones(len(seq))
    sizes = np.maximum(sizes, 1.0)
    ahead = np.concatenate([np.cumsum(sizes[::-1])[::-1][1:], [0.0]])  # the files' bytes after each k

    def skip(why: str) -> None:
        warnings.warn(
            f"{seq.cache_dir}: the history index is not built: {why}; the history window is merged "
            "whole from the files (free some space, set VDBFLOW_HISTORY_CAP, or pass --no-window-cache)",
            HistorySkippedWarning,
            stacklevel=3,
        )

    why = room_for(seq.cache_dir, int(sizes.sum()), cap=max_bytes)  # uncompressed, at least the files
    if why is not None:
        skip(why)
        return None
    try:
        writer = HistoryWriter(seq.cache_dir, digest)
    except OSError:
        return None
    loader = _Loader(seq, list(range(len(seq))))
    try:
        for k in range(len(seq)):
            g = loader.get(k).expand_tiles()  # (as add takes it)
            step = writer.bytes_for(g)  # refused before it is written: an index over its cap writes nothing
            done = writer.nbytes() + step
            more = int(done / sizes[: k + 1].sum() * ahead[k])
            why = room_for(seq.cache_dir, done + more, more + step, cap=max_bytes)
            if why is not None:
                skip(why)
                return None  # (the writer's folder removed below)
            writer.add(g)
        writer.commit(
            {
                "times": [float(t) for t in seq.times],
                "offsets": [np.asarray(o).tolist() for o in seq.offsets],
                "split": bool(seq.split),
                "staggered": bool(seq.staggered),
            }
        )
    except (OSError, ValueError):
        return None
    finally:
        writer.close()
        loader.close()
    return open_history(seq.cache_dir, digest)


# ----------------------------------------------------------------------------------------
# trajectories
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Trajectory:
    """Points carried through a sequence (frozen).

    Attributes
    ----------
    times : ndarray of shape (S + 1,), float64
        Step times in seconds, from ``t0`` to ``t1`` (decreasing when backward).
    xyz_ws : ndarray of shape (S + 1, N, 3), float64
        World positions at each time; ``xyz_ws[0]`` is the start.
    inside : ndarray of shape (S + 1, N), bool
        Whether each point saw an active voxel there.
    """

    times: np.ndarray
    xyz_ws: np.ndarray
    inside: np.ndarray

    def __post_init__(self) -> None:
        for k in ("times", "xyz_ws", "inside"):
            a = np.ascontiguousarray(getattr(self, k))
            a.setflags(write=False)
            object.__setattr__(self, k, a)

    @property
    def final(self) -> np.ndarray:
        """Positions at the last time, shape (N, 3)."""
        return self.xyz_ws[-1]

    def at(self, t: float) -> np.ndarray:
        """Positions at time ``t`` (linear between steps), shape (N, 3)."""
        ts = self.times
        fwd = ts[-1] >= ts[0]
        tt = ts if fwd else ts[::-1]
        xx = self.xyz_ws if fwd else self.xyz_ws[::-1]
        if not (tt[0] - 1e-12 <= t <= tt[-1] + 1e-12):
            raise SequenceError(f"time {t} is outside the trajectory's {tt[0]}..{tt[-1]}")
        k = int(np.clip(np.searchsorted(tt, t, side="right") - 1, 0, max(len(tt) - 2, 0)))
        if len(tt) == 1 or tt[k + 1] == tt[k]:
            return xx[k].copy()
        a = (t - tt[k]) / (tt[k + 1] - tt[k])
        return xx[k] + (xx[k + 1] - xx[k]) * a


# ----------------------------------------------------------------------------------------
# advection
# ----------------------------------------------------------------------------------------
def step_plan(times: np.ndarray, t0: float, t1: float):
    """The integration intervals from ``t0`` to ``t1``: a list of ``(a, b, k)`` with
    each ``[a, b]`` inside substep interval ``[times[k], times[k+1]]``."""
    ts = times
    tol = _snap_tolerance(ts)
    if not (ts[0] - tol <= min(t0, t1) and max(t0, t1) <= ts[-1] + tol):
        raise SequenceError(f"times {t0:.9g}..{t1:.9g} s are outside the sequence's {ts[0]:.9g}..{ts[-1]:.9g} s")
    a0, a1 = _snap(ts, float(t0), tol), _snap(ts, float(t1), tol)
    if a0 == a1:
        return [], a0, a1
    lo, hi = min(a0, a1), max(a0, a1)
    inner = [t for t in ts if lo < t < hi]
    knots = [lo, *inner, hi]
    if a1 < a0:
        knots = knots[::-1]
    plan = []
    for a, b in zip(knots[:-1], knots[1:]):
        m = 0.5 * (a + b)
        k = int(np.clip(np.searchsorted(ts, m, side="right") - 1, 0, len(ts) - 2))
        plan.append((a, b, k))
    return plan, a0, a1


def _snap_tolerance(ts: np.ndarray) -> float:
    return 1e-9 * max(ts[-1] - ts[0], 1e-300) if len(ts) > 1 else 0.0


def _snap(ts: np.ndarray, t: float, tol: float):
    """``t``, or the sample time within ``tol`` of it."""
    k = int(np.argmin(np.abs(ts - t)))
    return ts[k] if abs(ts[k] - t) <= tol else t


def _relative_grids(seq: "MotionSequence", fr: Frame | None) -> bool:
    """Whether each grid of ``seq`` gets ``fr``'s velocity subtracted (a world sequence advected in a
    frame); refuses a camera-relative sequence in another camera's frame."""
    if (
        fr is not None
        and seq.camera_relative is not None
        and fr.name.startswith("/")
        and fr.name != seq.camera_relative
    ):
        raise FrameError(
            f"the cache's velocities are relative to {seq.camera_relative!r}, not to the frame "
            f"{fr.name!r}; export it without --camera-relative or advect in that camera's frame"
        )
    return fr is not None and seq.camera_relative is None


def _pre_roll(ts, t0: float, window_from: float, backward: bool) -> list:
    """The grids a window pre-rolled from ``window_from`` merges before ``t0``, in merge order."""
    wf = float(window_from)
    eps = 1e-9 * max(1.0, abs(t0))
    if backward:
        return [k for k in range(len(ts)) if t0 + eps < ts[k] <= wf + eps][::-1]
    return [k for k in range(len(ts)) if wf - eps <= ts[k] < t0 - eps]


def _start_window(seq, window, t0: float, window_from: float, first: int, backward: bool, relative, fr):
    """The window pre-rolled from ``window_from`` (the grids before ``t0`` in the direction of
    integration, but the one the integration starts with), then merged with grid ``first``:
    what the integration samples over its first interval."""
    ts = seq.times
    pre = _pre_roll(ts, t0, window_from, backward)
    state = None
    for k in [*(k for k in pre if k != first), first]:
        g = seq.window_grid(k)
        if relative:
            g = frame_relative(g, fr, float(ts[k]))
        state = window.merge(state, g, time=float(ts[k]), frame=fr)
    return state


def start_window(
    seq: "MotionSequence", t0: float, *, window: HistoryWindow, window_from: float, backward: bool = False, frame=None
) -> WindowState:
    """The history window an advection from ``t0`` starts with: pre-rolled from ``window_from``
    and merged with the grid it starts in.

    This is the window :func:`advect_sequence` (with the same ``window``, ``window_from``,
    ``frame`` and direction) samples over its first substep interval; pass it as that
    function's ``window_state`` to merge the pre-roll once for several uses.

    Parameters
    ----------
    seq : MotionSequence
    t0 : float
        Start time in seconds.
    window : HistoryWindow
    window_from : float
        Start of the pre-roll (see :func:`advect_sequence`).
    backward : bool
        The direction of the integration (``t1 < t0``).
    frame : None, "world", Frame, CameraTrack or callable
        The reference frame of the integration (see :func:`advect_sequence`).

    Returns
    -------
    WindowState
        Its ``time`` is the time of the grid the integration starts in: the last
        sample at or before ``t0`` (forward), at or after it (backward).
    """
    t0, wf, first, fr = _start_of("start_window", seq, t0, window, window_from, backward, frame)
    return _start_window(seq, window, t0, wf, first, bool(backward), _relative_grids(seq, fr), fr)


def samples_lazily(
    seq: "MotionSequence",
    window: HistoryWindow | None,
    *,
    frame=None,
    outside: str | None = None,
    fields_memo=None,
    window_from: float | None = None,
    window_state: "WindowState | None" = None,
) -> bool:
    """Whether :func:`advect_sequence` with these arguments samples the history window lazily (merged
    only at the leaves the points reach, :mod:`vdbflow.field.lazy`): where the merge is per voxel
    (:func:`vdbflow.field.lazy.applies`), a given ``window_state`` comes with its ``window_from``,
    and ``fields_memo`` is none, a :class:`~vdbflow.field.windowstore.WindowStore` or an
    :class:`~vdbflow.field.atlasmemo.AtlasMemo` whose whole fields would not surely fit
    (a plain dict keeps whole merged fields)."""
    if not _lazy.applies(seq, window, as_frame(frame), outside or "frame"):
        return False
    if window_state is not None and window_from is None:
        return False
    if fields_memo is None or hasattr(fields_memo, "chain"):
        return True
    return hasattr(fields_memo, "keep_atlas") and not fields_memo.whole_fits(seq, window)


def start_voxels(
    seq: "MotionSequence", t0: float, *, window: HistoryWindow, window_from: float, backward: bool = False, frame=None
):
    """The active voxels of :func:`start_window`'s window, merged from the sequence's history
    index only at the leaves asked (:class:`vdbflow.field.lazy.WindowVoxels`, for
    :meth:`vdbflow.draw.lift.ActiveSet.of_leaves`), or None where the lazy window does not apply
    (no index, or a merge that is not per voxel: :func:`vdbflow.field.lazy.applies`).  The same
    parameters as :func:`start_window`."""
    t0, wf, first, fr = _start_of("start_voxels", seq, t0, window, window_from, backward, frame)
    if not _lazy.applies(seq, window, fr, "frame"):
        return None
    pre = [k for k in _pre_roll(seq.times, t0, wf, bool(backward)) if k != first]
    lw = _lazy.LazyWindow(seq, window, fr, _relative_grids(seq, fr), [*pre, first])
    return _lazy.WindowVoxels(lw, len(pre))


def _start_of(what: str, seq, t0, window, window_from, backward, frame):
    """``t0``, ``window_from``, the grid the integration from ``t0`` starts in and the frame, checked."""
    if not isinstance(seq, MotionSequence):
        raise VdbflowError(f"{what} needs a MotionSequence, got {type(seq).__name__}")
    if not isinstance(window, HistoryWindow):
        raise VdbflowError(f"window must be a HistoryWindow, got {type(window).__name__}")
    t0, wf = float(t0), float(window_from)
    ts = seq.times
    tol = _snap_tolerance(ts)
    if not (np.isfinite(t0) and np.isfinite(wf) and ts[0] - tol <= t0 <= ts[-1] + tol):
        raise SequenceError(f"start time {t0:.9g} s is outside the sequence's {ts[0]:.9g}..{ts[-1]:.9g} s")
    a0 = _snap(ts, t0, tol)
    if backward:
        first = min(int(np.searchsorted(ts, a0, side="left")), len(ts) - 1)
    else:
        first = max(int(np.searchsorted(ts, a0, side="right")) - 1, 0)
    return t0, wf, first, as_frame(frame)


class _Loader:
    """Grids of a sequence in their order of use, the next one read ahead on a
    background thread.  A grid handed out is forgotten by the loader."""

    def __init__(self, seq: MotionSequence, order_of_use: list[int]):
        self.seq = seq
        self.order = order_of_use
        self.pos = {k: n for n, k in enumerate(order_of_use)}
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vdbflow-read")
        self.futures: dict = {}

    def get(self, k: int) -> SparseGrid:
        f = self.futures.pop(k, None)
        if f is None:
            f = self.pool.submit(self.seq._read, k)
        n = self.pos.get(k)
        if n is not None and n + 1 < len(self.order):
            nxt = self.order[n + 1]
            if nxt not in self.futures:
                self.futures[nxt] = self.pool.submit(self.seq._read, nxt)
        return self.seq._finish(k, f.result())

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)
        self.futures.clear()


@one_blas_thread()
def advect_sequence(
    seq: MotionSequence,
    xyz_ws,
    t0: float,
    t1: float,
    *,
    integration: Integration | None = None,
    window: HistoryWindow | None = None,
    progress: bool | None = None,
    window_from: float | None = None,
    window_state: WindowState | None = None,
    fields_memo: dict | None = None,
    **options,
) -> Trajectory:
    """Carry points through a motion sequence from time ``t0`` to ``t1``.

    Parameters
    ----------
    seq : MotionSequence
    xyz_ws : ndarray of shape (N, 3)
        World positions at ``t0``.
    t0, t1 : float
        Start and end times in seconds, within the sequence; ``t1 < t0``
        integrates backward in time.
    integration : Integration or None
        How the points are integrated (:class:`vdbflow.field.options.Integration`: ``order``
        1-4 = Euler, RK2, RK3, RK4; ``steps_per_substep``; ``time_interpolation``
        ``"linear"``, blending the two substep grids around each RK stage's time, or
        ``"hold"``, the grid at the start of each substep interval in the direction of
        integration, like a static field; ``method`` and ``frame`` and ``outside`` below).
        Default ``Integration()``.
    **options
        The fields of ``integration`` one by one (``order=``, ``steps_per_substep=``,
        ``time_interpolation=``, ``method=``, ``frame=``, ``outside=``), replacing its own.
    window : HistoryWindow or None
        Integrate through the history window ``merge(window, grid_t)`` (merged
        in the direction of integration, starting at ``t0``) instead of the raw grids.
    progress : bool or None
        Show a tqdm progress bar (None: when stderr is a terminal).
    window_from : float or None
        Pre-roll of the history window: the grids from this time up to ``t0``
        (before ``t0`` in the direction of integration) are merged into the
        window first, so points start in the wake of motion that happened
        before ``t0``.  None starts the window at ``t0``.
    integration.method : {"active", "trilinear"}
        Sampling method (see :func:`vdbflow.sample`).
    integration.frame : None, "world", Frame, CameraTrack or callable
        The reference frame to integrate in (see :mod:`vdbflow.field.frames`): positions
        follow ``dx_f/dt = L(t)^-1 u(F(t) x_f, t)`` in the frame's coordinates, with
        ``u`` the velocity relative to the frame.  From a camera-relative sequence
        (``seq.camera_relative``) ``u`` is used as stored; from a world sequence each
        grid gets the frame's rigid velocity subtracted at its active voxels, at its
        own time, before the window merge.  None (the world) is today's integration.
    integration.outside : {"frame", "world"} or None
        What a point that finds no velocity does: ride with the frame (``"frame"``,
        the default) or stay where it is in the world (``"world"``).  In the world
        frame both are the same.
    window_state : WindowState or None
        The window to start with, as :func:`start_window` gives it for the same
        sequence, ``t0``, direction, ``window``, ``window_from`` and ``frame``: used
        as it is instead of merging the pre-roll again (a state of another start
        grid is refused).
    fields_memo : dict or None
        Kept by the caller between calls that differ only in their points and their span
        (``vdbflow advect --watch``: the same sequence, ``integration``, ``window`` and
        ``window_from`` every time): the field each substep is sampled in -- its grid after the
        frame's velocity is taken off and the window merged, with the window's state -- is kept
        here (their leaves and ages up to a quarter of the memory cap,
        :func:`vdbflow.core.limits.memory_cap`; the sampling indexes kept with them take about as
        much again; entries of other starts stay until the dict is dropped) and a
        later call that integrates from the same first grid in the same direction reuses it
        instead of reading and merging again: the same objects, so the same result bit for bit.
        A :class:`vdbflow.field.windowstore.WindowStore` keeps them on disk instead, in the
        cache's folder, for a later *process* (``vdbflow advect`` without ``--no-window-cache``):
        keyed by a digest of everything they depend on, checked when read, written at the end
        of the call (whole or not at all); a window without a digest (a callable ``shift`` or
        frame) or a sequence not opened from a cache is advected as without a memo.  Where the
        window is sampled lazily (:func:`samples_lazily`), an :class:`~vdbflow.field.atlasmemo.AtlasMemo`
        keeps each interval's sampler atlases at the leaves the points reached (and a margin), and a
        ``WindowStore`` keeps them on disk, mapped by a later process: an interval whose points'
        reach is inside them is sampled there, the others merged at the points' leaves.

    Returns
    -------
    Trajectory
        ``S = intervals * steps_per_substep`` steps; ``times`` runs from ``t0`` to ``t1``;
        ``xyz_ws`` are world positions whatever the frame.
    """
    if not isinstance(seq, MotionSequence):
        raise VdbflowError(f"advect_sequence needs a MotionSequence, got {type(seq).__name__}")
    ig = Integration.of(integration, **options)
    order, steps_per_substep, time_interpolation = ig.order, ig.steps_per_substep, ig.time_interpolation
    frame, outside = ig.frame, ig.outside
    code = method_code(ig.method)
    if window is not None and not isinstance(window, HistoryWindow):
        raise VdbflowError(f"window must be a HistoryWindow or None, got {type(window).__name__}")
    if window_state is not None and (window is None or not isinstance(window_state, WindowState)):
        raise VdbflowError("window_state needs a window, and must be a WindowState (from start_window)")
    try:
        t0, t1 = float(t0), float(t1)
    except (TypeError, ValueError):
        raise VdbflowError(f"t0 and t1 must be numbers, got {t0!r}, {t1!r}") from None
    if not (np.isfinite(t0) and np.isfinite(t1)):
        raise VdbflowError(f"t0 and t1 must be finite, got {t0}, {t1}")
    fr = as_frame(frame)
    if outside is None:
        outside = "frame"
    relative = _relative_grids(seq, fr)  # subtract v_F from each grid
    pts = as_points(xyz_ws)
    n = len(pts)
    ts = seq.times
    if len(ts) < 2:
        if t0 != t1:
            raise SequenceError("advecting through time needs a sequence of at least two grids")
    sps = int(steps_per_substep)
    plan, a0, a1 = step_plan(ts, t0, t1) if len(ts) >= 2 else ([], t0, t1)
    S = len(plan) * sps
    check_allocation((S + 1) * n * 25 + (S + 1) * 8, f"a trajectory of {n} points x {S + 1} steps")
    times = np.empty(S + 1)
    traj = np.empty((S + 1, n, 3))
    inside = np.zeros((S + 1, n), np.bool_)
    traj[0] = pts
    tr = seq.transform
    sp = space(tr.linear)
    if seq.staggered:
        code |= STAGGERED
    rk = scheme(order, code)
    anchor_is = np.ascontiguousarray(tr.world_to_index(pts))
    xyz_is = anchor_is.copy()
    times[0] = t0
    if not plan:
        if n:
            f = velocity_field(seq.grid(0 if len(ts) == 1 else int(np.argmin(np.abs(ts - t0)))))
            inside_kernel((f, f), xyz_is, 0.0, code, sp, inside[0])
        return Trajectory(times=times, xyz_ws=traj, inside=inside)

    backward = a1 < a0
    hold = -1.0 if time_interpolation == "linear" else (1.0 if backward else 0.0)
    # grids in the order of use
    use: list[int] = []
    for _a, _b, k in plan:
        pair = (k + 1, k) if backward else (k, k + 1)
        for g in pair if hold < 0 else pair[:1]:
            if g not in use:
                use.append(g)
    # the fields of an earlier call (fields_memo) are keyed by where their window's chain starts
    chain = ("fields", backward, None if window is None else (window_from, use[0] if use else None))
    lazy = atlases = None
    if samples_lazily(
        seq,
        window,
        frame=fr,
        outside=outside,
        fields_memo=fields_memo,
        window_from=window_from,
        window_state=window_state,
    ):
        # the window merged only at the leaves the points reach (field.lazy), its fields per interval
        # kept by --watch's AtlasMemo in memory, by a WindowStore on disk (field.windowstore)
        if hasattr(fields_memo, "keep_atlas"):
            atlases = fields_memo
        elif fields_memo is not None:
            atlases = fields_memo.atlases(seq, window=window, frame=fr, chain=chain, relative=relative, linear=hold < 0)
        pre = [] if window_from is None else [k for k in _pre_roll(ts, t0, window_from, backward) if k != use[0]]
        lazy = _lazy.LazyWindow(seq, window, fr, relative, [*pre, *use], start=window_state, start_pos=len(pre))
        fields_memo = None
    on_disk = atlases if hasattr(atlases, "commit") else None
    store = None
    if fields_memo is not None and hasattr(fields_memo, "chain"):  # a WindowStore: this chain's on disk
        store = fields_memo = fields_memo.chain(seq, window=window, frame=fr, chain=chain, relative=relative)
    memo_budget = getattr(fields_memo, "budget", memory_cap() // 4)
    loader = _Loader(
        seq, [] if lazy is not None else [k for k in use if fields_memo is None or (chain, k) not in fields_memo]
    )
    fields: dict[int, object] = {}  # grid index -> the SparseGrid sampled (raw or window)
    state = None
    show = sys.stderr.isatty() if progress is None else bool(progress)
    bar = None
    if show:
        from tqdm import tqdm

        bar = tqdm(total=len(plan), desc="advect", unit="substep", leave=False)

    def field_of(k: int) -> SparseGrid:
        nonlocal state
        if k in fields:
            return fields[k]
        hit = None if fields_memo is None else fields_memo.get((chain, k))
        if hit is not None:
            g, kept = hit
            state = kept if window is not None else state
            fields[k] = g
            return g
        g = loader.get(k)
        if relative:
            g = frame_relative(g, fr, float(ts[k]))
        if window is not None:
            state = window.merge(state, g, time=float(ts[k]), frame=fr)
            g = state.grid
        fields[k] = g
        if fields_memo is not None:
            size = g.leaf_values.nbytes + g.leaf_masks.nbytes + (state.ages.nbytes if window is not None else 0)
            used = getattr(fields_memo, "used", None)
            used = fields_memo.get("bytes", 0) if used is None else used
            if used + size <= memo_budget:
                fields_memo[(chain, k)] = (g, state if window is not None else None)
                if store is None:
                    fields_memo["bytes"] = used + size
        return g

    held = None  # the lazy window at the grid the interval starts in, at the leaves held

    def lazy_fields(first: int, rows, G, h: float, span: float, gain: float):
        """The lazy window's field tuples for one interval (its first grid's, and its second's
        unless the field is held) at the leaves the points' stages can reach (see field.lazy):
        ``rows`` (M, 33) the frame's stage maps the reach is mapped by and ``G`` (M, 3, 4) their
        state-to-index maps (None: the identity), ``gain`` the largest stretch of a velocity into
        the integrator's state (:func:`_gains`)."""
        nonlocal held
        p = lazy.pos[first]
        geo = _stage_reach(reach, span, h) * stretch
        r = radius[0]
        while True:
            kept = None if atlases is None else atlases.atlas_reached((chain, first), xyz_is, rows, r)
            if kept is not None:  # an earlier call's fields at these leaves and more (field.atlasmemo)
                fa, fb, speed = kept
                r_new = speed * gain * geo * (1.0 + 1e-6) + 1e-6
                if r_new <= r:
                    radius[0] = 1.25 * r_new
                    atlases.hits += 1
                    return fa, fb
                r = 1.25 * r_new
                continue
            # with a memo, made at a margin around the reach, to be kept for a later call
            keys = held.skeys if held is not None else np.zeros(0, np.int64)  # none held yet
            sel, ok = _lazy.reach(keys, xyz_is, G, r if atlases is None else r + atlases.margin)
            if ok:  # the held leaves' slots
                sel = held.sslot[sel]
            else:  # leaves the held set does not have: it grows
                held = lazy.grow(held, p, sel)
                sel = held.slots_of(sel)
            fa, fb, speed = lazy.fields(held, sel, p, hold < 0)  # (the next interval starts from fb's window)
            # every sample inside the reach is a blend of these leaves' voxels: the reach holds
            # when the speed they allow keeps the stages inside it
            r_new = speed * gain * geo * (1.0 + 1e-6) + 1e-6
            if r_new <= r:
                radius[0] = 1.25 * r_new
                if atlases is not None:
                    atlases.misses += 1
                    if atlases.room((chain, first), len(sel), fa):  # the atlases are rewritten next interval
                        atlases.keep_atlas((chain, first), held.keys[sel], (*lazy.compact(held, sel, hold < 0), speed))
                return fa, fb
            r = 1.25 * r_new

    radius = [0.0]
    reach = _stage_terms(TABLEAUX[order])
    # a staggered sample blends each component with its own weights: its norm is within sqrt(3) of
    # the largest voxel's (a collocated one's within the voxel's)
    stretch = np.sqrt(3.0) if seq.staggered else 1.0
    # the frame's stage maps of every interval, and of the end time (the inside flags), made at once
    all_maps = end_map = None
    key = (a0, a1, sps, order, len(plan))  # the plan's (the sequence's times are the memo's)
    if n and fr is not None:

        def make_maps():
            return _plan_maps(fr, tr, a0, plan, sps, order)

        # the frame's maps are the drawing's too: an AtlasMemo keeps them with the fields
        all_maps = make_maps() if atlases is None else atlases.maps(("maps", *key), make_maps)
        a_end, b_end = plan[-1][:2]
        end_map = stage_maps(fr, tr, a0, [b_end], [-1 if b_end > a_end else 1])
    gains = all_G = None
    if lazy is not None and n and all_maps is not None:  # the reach's state-to-index maps, contiguous
        all_G = np.ascontiguousarray(all_maps[..., :12]).reshape(len(plan), -1, 3, 4)
    if lazy is not None and n:

        def make_gains():
            return _gains(all_maps, end_map, sp.to_index, len(plan))

        gains = make_gains() if atlases is None else atlases.maps(("gains", *key), make_gains)
    try:
        if lazy is not None:
            pass  # the window is merged at the points' leaves, interval by interval
        elif window_state is not None or (window is not None and window_from is not None):
            first = use[0]  # the grid the integration starts in
            if window_state is None:
                window_state = _start_window(seq, window, t0, float(window_from), first, backward, relative, fr)
            elif window_state.time != float(ts[first]):
                raise VdbflowError(
                    f"window_state is the window at t={window_state.time} s, not at the grid the "
                    f"integration from t0={t0:.9g} s starts in (t={float(ts[first]):.9g} s)"
                )
            state = window_state
            fields[first] = state.grid
        if lazy is not None and window_state is not None and window_state.time != float(ts[use[0]]):
            raise VdbflowError(
                f"window_state is the window at t={window_state.time} s, not at the grid the "
                f"integration from t0={t0:.9g} s starts in (t={float(ts[use[0]]):.9g} s)"
            )
        s0 = 0
        for n_int, (a, b, k) in enumerate(plan):
            first, second = (k + 1, k) if backward else (k, k + 1)
            h = (b - a) / sps
            maps = None if all_maps is None else all_maps[n_int]
            if lazy is not None:
                fa = fb = None
                if n:
                    reach_maps = G = None
                    if maps is not None:
                        reach_maps, G = maps.reshape(-1, maps.shape[-1]), all_G[n_int]
                        if n_int == len(plan) - 1:  # and the end time's (the inside flags)
                            reach_maps = np.concatenate([reach_maps, end_map])
                            G = np.ascontiguousarray(reach_maps[:, :12].reshape(-1, 3, 4))
                    fa, fb = lazy_fields(first, reach_maps, G, h, b - a, float(gains[n_int]))
                    if backward and hold < 0:
                        fa, fb = fb, fa
            elif hold >= 0:  # the grid at the interval's start, as a static field
                fa = fb = velocity_field(field_of(first))
            else:  # fa at ts[k], fb at ts[k + 1]
                g_first = field_of(first)
                g_second = field_of(second)
                ga, gb = (g_second, g_first) if backward else (g_first, g_second)
                if ga.dtype != gb.dtype:
                    raise SequenceError(
                        f"the sequence mixes {ga.value_type} and {gb.value_type} grids "
                        f"(substeps {k} and {k + 1}); export them with one value type"
                    )
                fa, fb = velocity_field(ga), velocity_field(gb)
                del g_first, g_second, ga, gb
            times[s0 + 1 : s0 + sps + 1] = a + h * np.arange(1, sps + 1)
            times[s0 + sps] = b
            if n:
                fm = NO_FRAME if fr is None else frame_maps(maps, outside == "world")
                advect(
                    (fa, fb),
                    xyz_is,
                    clock(a, h, sps, ts[k], ts[k + 1], -1.0 if hold < 0 else 0.0),
                    rk,
                    sp,
                    record(anchor_is, pts, traj, inside, s0),
                    fm,
                )
                if n_int == len(plan) - 1:  # inside flags at the end time
                    alpha = 0.0 if hold >= 0 else float(np.clip((b - ts[k]) / (ts[k + 1] - ts[k]), 0.0, 1.0))
                    if fr is None:
                        inside_kernel((fa, fb), xyz_is, alpha, code, sp, inside[S])
                    else:  # the frame state at the end time -> index positions
                        G = end_map[0, :12].reshape(3, 4)
                        inside_kernel(
                            (fa, fb), np.ascontiguousarray(xyz_is @ G[:, :3].T + G[:, 3]), alpha, code, sp, inside[S]
                        )
            s0 += sps
            # let go of what the next interval does not need before it reads ahead
            del fa, fb
            for kk in [x for x in fields if x != second]:
                del fields[kk]
            if bar is not None:
                bar.update(1)
        for st in (store, on_disk):
            if st is not None:
                st.commit()
    finally:
        for st in (store, on_disk):
            if st is not None:
                st.close()
        loader.close()
        if bar is not None:
            bar.close()
    if fr is not None and n:
        # the kernel recorded where each point would be were the frame frozen at t0: carry it along
        H = world_motions(fr, a0, times[1:])
        traj[1:] = np.einsum("sij,snj->sni", H[:, :3, :3], traj[1:]) + H[:, None, :3, 3]
    return Trajectory(times=times, xyz_ws=traj, inside=inside)


def _stage_reach(terms: tuple, span: float, h: float) -> float:
    """How far the integrator's state can go from an interval's start, per unit of the speed that
    bounds every sample (its stages' and its end's): over an interval of ``span`` in steps of ``h``
    of a scheme (``terms``: its :func:`_stage_terms`), a step's end lies within ``|h| B`` of its start (``B = sum_i |b_i|``) and a
    stage within ``|h| A`` (``A = max_i sum_j |a_ij|``), so every stage, and the end, within
    ``(|span| - |h|) B + |h| max(A, B)`` (``B`` and ``max(A, B)``: :func:`_stage_terms`)."""
    B, AB = terms
    return (abs(span) - abs(h)) * B + abs(h) * AB


def _stage_terms(tab) -> tuple:
    """``(B, max(A, B))`` of :func:`_stage_reach` for the scheme ``tab``."""
    B = sum(abs(x) for x in tab.b)
    A = max((sum(abs(x) for x in row) for row in tab.a), default=0.0)
    return B, max(A, B)


def _plan_maps(fr: Frame, tr: Transform, t_ref: float, plan: list, steps: int, order: int) -> np.ndarray:
    """Stage maps (P, steps, order, 33) of the ``P`` intervals of ``plan`` (``(a, b, k)``, see
    :func:`step_plan`), ``steps`` RK steps of ``h = (b - a) / steps`` each; derivatives at a stage on
    a step's end are taken from inside the step.  One call of
    :func:`~vdbflow.field.frames.stage_maps` for them all (each interval's times as it alone would
    give them)."""
    c = np.asarray(TABLEAUX[order].c, dtype=np.float64)
    ab = np.array([(a, b) for a, b, _k in plan], np.float64).reshape(-1, 2)
    check_allocation(len(ab) * steps * len(c) * 33 * 8 * 3, f"the frame's maps of {len(ab)} substep intervals")
    a = ab[:, 0, None, None]
    h = (ab[:, 1] - ab[:, 0])[:, None, None] / steps
    t = a + h * (np.arange(steps)[None, :, None] + c[None, None, :])
    fwd = np.where(h > 0, 1, -1)
    sides = np.where(c == 0.0, fwd, np.where(c == 1.0, -fwd, 0))
    return np.ascontiguousarray(
        stage_maps(fr, tr, t_ref, t.ravel(), np.broadcast_to(sides, t.shape).ravel()).reshape(len(ab), steps, order, -1)
    )


def _gains(maps, end: np.ndarray | None, to_index: np.ndarray, count: int) -> np.ndarray:
    """(P,): per interval the largest stretch of a velocity into the integrator's state, the
    spectral norm of ``G_l^-1 A^-1`` over the interval's stage maps ``maps`` (P, steps, order, 33),
    and for the last interval those and the end time's ``end`` (1, 33) as well (None: the
    identity's for every interval).  One batched call (the same LAPACK routine per matrix)."""
    if maps is None:
        return np.full(count, float(np.linalg.norm(to_index, 2)))
    rows = np.concatenate([maps.reshape(-1, maps.shape[-1]), end])[:, 12:21].reshape(-1, 3, 3)
    norms = np.linalg.norm(rows @ to_index, 2, axis=(1, 2))
    per = norms[:-1].reshape(count, -1).max(axis=1)
    per[-1] = max(per[-1], norms[-1])
    return per

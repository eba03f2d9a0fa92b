"""The cache writer: from a :class:`~vdbflow.export.motion.MeshMotion` to a motion cache folder.

Owns :func:`export_motion` -- the loop over substeps (positions, central
differences, optional camera-relative velocities, band rasterization,
interior fill, dilation, one ``.vdb`` per substep written atomically), the
pre-flight checks that run before anything is written (frame range, finite
positions, index range, memory cap), resuming (a file is kept when it reads
back with the same settings digest, time and transform; missing or broken
ones are redone), the manifests, the progress bar and the
:class:`ExportSummary`.  The format is ``docs/cache-format.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time as _time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..core.errors import ExportError, MemoryCapError, VdbflowError
from ..core.grid import SparseGrid
from ..core.limits import MAX_EXPORT_BYTES, MAX_EXPORT_FILES, memory_cap
from ..core.files import replacing
from ..core.framespec import FrameSpec, runs_of
from ..core.progress import Progress
from ..io.folderlock import folder_lock
from ..io.manifest import DIGEST_KEY, GRID_NAME, Manifest, make_manifest, read_manifest, sample_file, write_manifest
from ..core.transform import Transform
from ..core.threads import one_blas_thread
from .dilate import dilate, dilation_iterations
from .lock import CacheLock
from .motion import CameraPath, MeshMotion
from .rasterize import MeshTopology, estimate_voxels, fill_interior, rasterize_band, surface_area
from .velocity import TIME_EPS, central_difference, difference_kind
from .voxels import BYTES_PER_VOXEL, VoxelTable, check_index_range

VECTOR_TYPE = "contravariant relative"


@dataclass(frozen=True)
class ExportSummary:
    """What an export produced.

    Attributes
    ----------
    cache_dir : Path
    files : int
        Substep files in the cache (written + kept).
    written, kept : int
        Files written by this run / valid files kept from an earlier run.
    active_voxels : ndarray of shape (files,)
        Active voxels per file, in time order.
    dilation : ndarray of shape (files,)
        Dilation iterations per file.
    bytes_on_disk : int
        Total size of the substep files.
    dense_bytes : int
        What dense Vec3f arrays over each file's active bounding box would take, summed.
    seconds : float
        Wall time of the run.
    manifest : Manifest
    stage_seconds : dict
        Seconds spent per stage: ``check`` (validating existing files), ``positions``
        (positions and velocities), ``rasterize`` (band and interior), ``dilate``,
        ``grid`` (building the leaf atlas) and ``write`` (waiting for the files to be encoded
        and written, which a thread does while the next substeps are made).
    """

    cache_dir: Path
    files: int
    written: int
    kept: int
    active_voxels: np.ndarray
    dilation: np.ndarray
    bytes_on_disk: int
    dense_bytes: int
    seconds: float
    manifest: Manifest = field(repr=False)
    stage_seconds: dict = field(default_factory=dict, repr=False)
    #: file (cache-relative) -> its index bbox (2, 3) or None, for this run's files (what :func:`finish_export` merges)
    sample_boxes: dict = field(default_factory=dict, repr=False)
    digest: str = ""
    #: frames missing between chunks already in the folder (the manifest covers one run of frames until they come)
    pending: tuple = ()

    def format(self) -> str:
        """A few lines for the terminal."""
        a = self.active_voxels
        lines = [
            f"cache     {self.cache_dir}",
            f"files     {self.files} ({self.written} written, {self.kept} kept from an earlier run) "
            f"in {self.seconds:.1f} s",
            f"voxels    active per file min {int(a.min()):,} / median {int(np.median(a)):,} / max {int(a.max()):,}",
            f"dilation  {int(self.dilation.min())}..{int(self.dilation.max())} iterations",
            f"disk      {_size(self.bytes_on_disk)} (dense equivalent {_size(self.dense_bytes)}, "
            f"{self.dense_bytes / max(self.bytes_on_disk, 1):.0f}x larger)",
        ]
        m = self.manifest
        lines.append(f"manifest  frames {m.frames[0]}..{m.frames[1]}")
        if self.pending:
            lines.append(
                f"pending   frames {_runs_text(self.pending)} are not exported yet; the chunks around "
                "them are kept and join the manifest when they are"
            )
        return "\n".join(lines)


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return str(n)  # pragma: no cover


#: what a band voxel holds (see :func:`export_motion`)
EXTENSIONS = ("nearest", "linear")


def _settings_digest(
    motion: MeshMotion,
    *,
    voxel_size,
    origin,
    band,
    interior,
    dilation,
    substeps,
    camera: CameraPath | None,
    extension: str = "nearest",
) -> str:
    h = hashlib.blake2b(digest_size=12)
    settings = {
        "format": 1,
        "voxel_size": float(voxel_size),
        "origin": [float(x) for x in origin],
        "band": float(band),
        "interior": bool(interior),
        "dilation": dilation,
        "substeps": int(substeps),
        "camera": None if camera is None else [camera.path, camera.fingerprint],
    }
    if extension != "nearest":  # caches written before the option keep their digest
        settings["extension"] = extension
    h.update(json.dumps(settings, sort_keys=True).encode())
    h.update(motion.fingerprint().encode())
    return h.hexdigest()


def default_frames(motion: MeshMotion) -> tuple[int, int]:
    """The frame range covering the source's samples: ``floor(first)..floor(last)``."""
    lo, hi = motion.time_range
    return int(math.floor(lo + TIME_EPS)), int(math.floor(hi + TIME_EPS))


def time_code_of(index: int, substeps: int) -> float:
    """The time code of global substep ``index`` (``frame * substeps + substep``):
    ``frame + substep / substeps``, computed as the manifest computes it.

    Every position and camera matrix of an export is taken at such a time code,
    whatever substep a run starts at, so a file's arithmetic never depends on
    where the run started, was resumed or was split (bit-equal files).
    """
    f, sub = divmod(int(index), int(substeps))
    return f + sub / substeps


class _Positions:
    """World positions by global substep index, with a small cache (each is used up to three times)."""

    def __init__(self, motion: MeshMotion, substeps: int):
        self.motion = motion
        self.substeps = substeps
        self.cache: dict[int, np.ndarray] = {}

    def __call__(self, index: int) -> np.ndarray:
        p = self.cache.get(index)
        if p is None:
            if len(self.cache) > 6:
                for k in sorted(self.cache, key=lambda k: abs(k - index))[4:]:
                    del self.cache[k]
            p = self.motion.positions(time_code_of(index, self.substeps))
            self.cache[index] = p
        return p


def _camera_velocity(camera: CameraPath, points_ws, index, substeps, kind, delta_s):
    """Velocity (N, 3) that points rigidly attached to the camera would have at ``points_ws``."""
    tc = time_code_of(index, substeps)
    c = np.asarray(camera.matrix(tc), np.float64)
    try:
        cinv = np.linalg.inv(c)
    except np.linalg.LinAlgError:
        raise ExportError(f"camera {camera.path}: singular matrix at frame {tc:g}") from None

    def moved(i):
        m = np.asarray(camera.matrix(time_code_of(i, substeps)), np.float64) @ cinv
        return points_ws @ m[:3, :3].T + m[:3, 3]

    here = points_ws
    minus = moved(index - 1) if kind != "forward" else here
    plus = moved(index + 1) if kind != "backward" else here
    return central_difference(minus, here, plus, kind=kind, delta_seconds=delta_s)


def _remove_stale_temporaries(out: Path) -> None:
    """Delete the temporary files an interrupted export left (our own names only:
    ``vel/*.vdb.*.tmp`` and ``.motion.*.tmp``); called holding the export lock alone."""
    for pattern in (f"{GRID_NAME}/*.vdb.*.tmp", ".motion.json.*.tmp", ".motion.usda.*.tmp"):
        for p in out.glob(pattern):
            try:
                p.unlink()
            except FileNotFoundError:
                pass


def _fsync_dir(folder: Path) -> None:
    """Make the names in ``folder`` (renames included) durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _file_ok(
    path: Path, *, digest: str, sample, transform: Transform, full: bool = False
) -> tuple[bool, int, int, int, np.ndarray | None]:
    """(valid, active voxels, dilation, dense bytes, index bbox (2, 3)) of an existing file.

    Invalid when anything differs.

    By default only the header is read (the grid's settings digest, time, frame,
    substep, transform, and that the grid's data end inside the file -- which a
    truncated file fails); ``full`` decodes the whole tree as well.
    """
    if not path.is_file():
        return False, 0, 0, 0, None
    from ..io.vdb import read_grid, read_header

    try:
        heads = read_header(path)
    except VdbflowError:
        return False, 0, 0, 0, None
    g = next((h for h in heads if h.name == GRID_NAME), None)
    if g is None or g.transform is None or g.transform != transform or g.value_type != "vec3s":
        return False, 0, 0, 0, None
    md = g.metadata
    fmd = g.file_metadata
    try:
        ok = (
            str(md.get(DIGEST_KEY)) == digest
            and int(md.get("vdbflow_frame")) == sample.frame
            and int(md.get("vdbflow_substep")) == sample.substep
            and abs(float(md.get("vdbflow_time")) - sample.time) < 1e-12
        )
        dil = int(md.get("vdbflow_dilation"))
        count = int(fmd.get("file_voxel_count"))
        lo = np.asarray(fmd.get("file_bbox_min"), np.int64).reshape(3)
        hi = np.asarray(fmd.get("file_bbox_max"), np.int64).reshape(3)
    except (TypeError, ValueError):
        return False, 0, 0, 0, None
    dense = int(np.prod(hi - lo + 1)) * 12 if count else 0
    if ok and full:
        try:
            grid = read_grid(path, GRID_NAME)
        except VdbflowError:
            return False, 0, 0, 0, None
        ok = grid.active_voxel_count == count
    return ok, count, dil, dense, (np.stack([lo, hi]) if count else None)


@dataclass(frozen=True)
class Sampling:
    """Where and when an export samples the motion: the voxel grid and the substeps of its frames.

    Attributes
    ----------
    voxel_size : float
        Voxel edge ``H`` in world units.
    origin : ndarray of shape (3,)
        World position of index (0, 0, 0).
    substeps : int
        Substeps per frame ``N``.
    frames : tuple of int
        The whole frames written, sorted.
    """

    voxel_size: float
    origin: np.ndarray
    substeps: int
    frames: tuple[int, ...]

    @property
    def transform(self) -> Transform:
        return Transform.uniform(self.voxel_size, self.origin)

    def index(self, sample) -> int:
        """The global substep index (``frame * substeps + substep``) of a manifest sample."""
        return sample.frame * self.substeps + sample.substep


@dataclass(frozen=True)
class Halo:
    """Which voxels around the surfaces are active, and what a band voxel holds.

    Attributes
    ----------
    band : float
        Band radius in voxels around the surfaces.
    interior : bool
        Also fill the inside of closed meshes.
    dilation : int or None
        Dilation iterations; None: ``1 + ceil(max|v| dt / H)`` per substep.
    extension : {"nearest", "linear"}
        See :func:`export_motion`.
    """

    band: float = 2.0
    interior: bool = False
    dilation: int | None = None
    extension: str = "nearest"

    def iterations(self, speed: float, delta_s: float, h: float) -> int:
        """Dilation iterations of a substep whose fastest point moves at ``speed``."""
        return self.dilation if self.dilation is not None else dilation_iterations(speed, delta_s, h)

    def reach(self, iterations: int) -> float:
        """How far (voxels) the active voxels reach beyond the points, with a margin of 2."""
        return self.band + iterations + 2


@dataclass(frozen=True)
class Output:
    """How an export writes its files: resuming, compression, the manifests, limits and progress.

    The attributes are :func:`export_motion`'s parameters of the same names
    (``max_files`` and ``max_bytes`` resolved to numbers).
    """

    resume: bool = True
    verify: bool = False
    progress: bool | str | None = True
    compression: str = "blosc"
    sidecar: Callable[[Manifest, list], None] | None = None
    finish: bool = True
    max_files: int = MAX_EXPORT_FILES
    max_bytes: int = MAX_EXPORT_BYTES


@one_blas_thread()
def export_motion(
    motion: MeshMotion,
    out,
    *,
    voxel_size: float,
    substeps: int = 10,
    frames: tuple[int, int] | None = None,
    band: float = 2.0,
    interior: bool = False,
    dilation: int | None = None,
    origin: Sequence[float] = (0.0, 0.0, 0.0),
    camera: CameraPath | None = None,
    resume: bool = True,
    verify: bool = False,
    progress: bool | str | None = True,
    compression: str = "blosc",
    sidecar: Callable[[Manifest, list], None] | None = None,
    finish: bool = True,
    extension: str = "nearest",
    max_files: int | None = None,
    max_bytes: int | None = None,
) -> ExportSummary:
    """Export the motion of ``motion`` as a vdbflow motion cache in folder ``out``.

    Parameters
    ----------
    motion : MeshMotion
        The animated prims (see :func:`vdbflow.export.array_motion` and
        :func:`vdbflow.adapters.usd.stage.stage_motion`).
    out : path
        The cache folder (created).
    voxel_size : float, keyword-only
        Voxel edge ``H`` in world units.
    substeps : int, keyword-only
        Substeps per frame ``N``; substep ``s`` of frame ``f`` is at time code ``f + s/N``.
    frames : (int, int), FrameSpec or sequence of int, keyword-only
        First and last frame (inclusive), or the frames of a farm spec
        (:func:`vdbflow.core.framespec.parse_frames`); default: the source's sampled frames.
    band : float, keyword-only
        Band radius in voxels around the surfaces.
    interior : bool, keyword-only
        Also fill the inside of closed meshes.
    dilation : int, keyword-only
        Dilation iterations; default ``1 + ceil(max|v| dt / H)`` per substep.
    origin : (3,) floats, keyword-only
        World position of index (0, 0, 0).
    camera : CameraPath, keyword-only
        Store velocities relative to this camera (minus the velocity a point
        rigidly attached to the camera would have at the same place and time).
    resume : bool, keyword-only
        Keep valid files from an earlier run with the same settings (default).
    verify : bool, keyword-only
        When resuming, decode every kept file completely (default: its header,
        which catches missing, truncated or differently made files).
    progress : bool, str or None, keyword-only
        A progress bar on stderr (True), none (False), ``None`` (a bar on a
        terminal only) or a farm's lines on stdout (``"deadline"``,
        ``"tractor"``, ``"openjd"``; see :mod:`vdbflow.core.progress`).
    compression : str, keyword-only
        ``"blosc"`` (default), ``"zip"`` or ``"none"``.
    sidecar : callable or None, keyword-only
        ``sidecar(manifest, extents)``, called with the manifest written and its samples' world boxes
        under the folder's merge lock, to write a file beside ``motion.json`` (``motion.usda``:
        :func:`vdbflow.export_motion`, i.e. :func:`vdbflow.adapters.usd.export.export_motion`,
        passes one).
    finish : bool, keyword-only
        Merge this run's frames into the folder's record and write the
        manifests (default).  ``False`` writes the substep files only (a chunk
        of a distributed export; :func:`finish_export` is called once at the end).
    extension : {"nearest", "linear"}, keyword-only
        What a band voxel holds: the velocity of its closest surface point
        (``"nearest"``, default), or that plus the surface's velocity gradient
        times the offset from that point to the voxel centre (``"linear"``: the
        field is the local affine motion of the surface, which trilinear sampling
        reproduces exactly; see :func:`vdbflow.export.rasterize.velocity_gradients`).
    max_files, max_bytes : int, keyword-only
        Refuse, before writing anything, an export that plans more substep files
        or more bytes (estimated, uncompressed) than this; defaults
        :data:`vdbflow.core.limits.MAX_EXPORT_FILES` and :data:`~vdbflow.core.limits.MAX_EXPORT_BYTES`.

    Returns
    -------
    ExportSummary

    Raises
    ------
    ExportError
        Bad settings or geometry (non-finite positions, out-of-range indices,
        changing topology), a plan over ``max_files`` / ``max_bytes``, or another
        export writing into ``out`` -- detected before any file is written where possible.
    MemoryCapError
        The voxel size would need more memory than the cap allows.

    Notes
    -----
    The steps: :func:`_settings` checks the options and groups them (:class:`Sampling`,
    :class:`Halo`, :class:`Output`), :func:`_plan` makes the run's manifest and settings
    digest, :func:`_preflight` checks the geometry and the size before anything is written,
    :func:`_write_samples` writes (or keeps) one file per substep, each made by
    :func:`_velocities` and :func:`_substep_grid`, and :func:`finish_export` writes the manifests.
    """
    t_start = _time.perf_counter()
    out, sampling, halo, output = _settings(
        motion,
        out,
        voxel_size=voxel_size,
        substeps=substeps,
        frames=frames,
        band=band,
        interior=interior,
        dilation=dilation,
        origin=origin,
        extension=extension,
        output=Output(
            resume=resume,
            verify=verify,
            progress=progress,
            compression=compression,
            sidecar=sidecar,
            finish=finish,
            max_files=MAX_EXPORT_FILES if max_files is None else int(max_files),
            max_bytes=MAX_EXPORT_BYTES if max_bytes is None else int(max_bytes),
        ),
    )
    plan = _plan(motion, out, sampling, halo, camera)
    positions = _Positions(motion, sampling.substeps)
    est = _preflight(motion, plan, positions, output)
    done = _write_samples(motion, plan, positions, output, est)
    manifest = plan.manifest
    full, pending = manifest, ()
    mine = {s.file: b for s, b in zip(manifest.samples, done.boxes)}
    if output.finish:
        full, pending = finish_export(manifest, plan.digest, mine, sidecar=output.sidecar)
    sizes = sum(s.path.stat().st_size for s in manifest.samples)
    return ExportSummary(
        cache_dir=out,
        files=len(manifest.samples),
        written=done.written,
        kept=done.kept,
        active_voxels=done.counts,
        dilation=done.dilation,
        bytes_on_disk=int(sizes),
        dense_bytes=int(done.dense.sum()),
        seconds=_time.perf_counter() - t_start,
        manifest=full,
        stage_seconds=done.stage_seconds,
        sample_boxes=mine,
        digest=plan.digest,
        pending=pending,
    )


def _settings(
    motion: MeshMotion, out, *, voxel_size, substeps, frames, band, interior, dilation, origin, extension, output
) -> tuple[Path, Sampling, Halo, Output]:
    """The export's options checked (an :class:`ExportError` naming the bad one) and grouped."""
    h = float(voxel_size)
    if not (math.isfinite(h) and h > 0):
        raise ExportError(f"voxel size must be a positive number, got {voxel_size!r}")
    if extension not in EXTENSIONS:
        raise ExportError(f"extension must be one of {', '.join(EXTENSIONS)}, got {extension!r}")
    n_sub = int(substeps)
    if n_sub < 1:
        raise ExportError(f"substeps must be at least 1, got {substeps!r}")
    band = float(band)
    if not (math.isfinite(band) and band > 0):
        raise ExportError(f"band must be a positive number of voxels, got {band!r}")
    if dilation is not None and int(dilation) < 0:
        raise ExportError(f"dilation must be >= 0 iterations, got {dilation!r}")
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    if not np.isfinite(origin).all():
        raise ExportError(f"origin must be finite, got {origin.tolist()}")
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    wanted = export_frames(frames, default_frames(motion))
    n_files = len(wanted) * n_sub
    if n_files > output.max_files:
        raise ExportError(
            f"{len(wanted)} frames at {n_sub} substeps would write {n_files:,} files, over the "
            f"limit of {output.max_files:,} (use fewer --substeps or frames, or raise --max-files)"
        )
    sampling = Sampling(voxel_size=h, origin=origin, substeps=n_sub, frames=tuple(wanted))
    halo = Halo(
        band=band, interior=bool(interior), dilation=None if dilation is None else int(dilation), extension=extension
    )
    return out, sampling, halo, output


@dataclass(frozen=True)
class _Plan:
    """One run of an export: its settings, the files it makes (``manifest``) and their digest."""

    out: Path
    sampling: Sampling
    halo: Halo
    camera: CameraPath | None
    transform: Transform
    fps: float
    #: the substep interval in seconds
    delta_s: float
    #: the source's full substep range (time codes): differences are one-sided only at its ends
    ends: tuple[float, float]
    manifest: Manifest
    digest: str


def _plan(motion: MeshMotion, out: Path, sampling: Sampling, halo: Halo, camera: CameraPath | None) -> _Plan:
    """The run's manifest (only the frames wanted) and settings digest."""
    n_sub = sampling.substeps
    wanted = sampling.frames
    f0, f1 = wanted[0], wanted[-1]
    fps = float(motion.fps)
    transform = sampling.transform
    manifest = make_manifest(
        out,
        fps=fps,
        substeps=n_sub,
        voxel_size=sampling.voxel_size,
        transform=transform,
        frames=(f0, f1),
        prims=motion.names,
        dilation=halo.dilation,
        camera_relative=None if camera is None else camera.path,
        meters_per_unit=motion.meters_per_unit,
        up_axis=motion.up_axis,
    )
    if len(wanted) != f1 - f0 + 1:  # a farm spec with holes or steps: only its frames
        keep = set(wanted)
        manifest = dataclasses.replace(manifest, samples=tuple(s for s in manifest.samples if s.frame in keep))
    digest = _settings_digest(
        motion,
        voxel_size=sampling.voxel_size,
        origin=sampling.origin,
        band=halo.band,
        interior=halo.interior,
        dilation=halo.dilation,
        substeps=n_sub,
        camera=camera,
        extension=halo.extension,
    )
    return _Plan(
        out=out,
        sampling=sampling,
        halo=halo,
        camera=camera,
        transform=transform,
        fps=fps,
        delta_s=1.0 / n_sub / fps,
        ends=(motion.time_range[0], default_frames(motion)[1] + (n_sub - 1) / n_sub),
        manifest=manifest,
        digest=digest,
    )


def _preflight(motion: MeshMotion, plan: _Plan, positions: _Positions, output: Output) -> int:
    """Everything that can fail on the input, before a byte is written: the interior's closed
    meshes, the index range at each frame, the memory cap and ``max_bytes``.

    Returns the estimated active voxels per substep.
    """
    sampling, halo = plan.sampling, plan.halo
    n_sub = sampling.substeps
    tris = motion.triangles
    if halo.interior and not any(p.closed for p in motion.prims):
        raise ExportError("--interior: none of the prims " + ", ".join(motion.names) + " is a closed mesh")
    last = plan.manifest.samples[-1]
    check_at = sorted(set([f * n_sub for f in sampling.frames] + [sampling.index(last)]))
    max_area = 0.0
    max_speed = 0.0
    prev = None
    for gi in check_at:
        tc = time_code_of(gi, n_sub)
        p = positions(gi)
        p_is = plan.transform.world_to_index(p)
        reach = halo.reach(halo.dilation or 0)
        check_index_range(p_is.min(axis=0) - reach, p_is.max(axis=0) + reach, f"frame {tc:g}")
        max_area = max(max_area, surface_area(p_is, tris))
        if prev is not None:
            max_speed = max(max_speed, float(np.linalg.norm(p - prev[1], axis=1).max()) * plan.fps / (tc - prev[0]))
        prev = (tc, p)
    h = sampling.voxel_size
    est = estimate_voxels(
        max_area, band=halo.band, dilation=halo.iterations(max_speed, plan.delta_s, h), triangles=len(tris)
    )
    per_voxel = BYTES_PER_VOXEL + 2 * (12 + 1) + 16  # table + leaf atlas (~half full) + coords
    if est * per_voxel > memory_cap():
        raise MemoryCapError(
            f"voxel size {h:g} would make about {est:,} voxels per substep "
            f"({est * per_voxel / 2**30:.2f} GiB), over the memory cap of {memory_cap() / 2**30:.2f} GiB; "
            "use a larger --voxel-size (or set VDBFLOW_MEMORY_CAP)"
        )
    n_files = len(plan.manifest.samples)
    planned = n_files * est * 12  # Vec3f values, before compression
    if planned > output.max_bytes:
        raise ExportError(
            f"{n_files:,} files of about {est:,} voxels would be about {_size(planned)} "
            f"(uncompressed), over the limit of {_size(output.max_bytes)} "
            "(use a larger --voxel-size, fewer --substeps or frames, or raise --max-bytes)"
        )
    return est


#: the stages of :attr:`ExportSummary.stage_seconds`, in order
STAGES = ("check", "positions", "rasterize", "dilate", "grid", "write")
#: files being written (on the writer thread) while the next substep is made
_IN_FLIGHT = 2


class _Stopwatch:
    """Seconds per stage, summed over the substeps: ``with watch("rasterize"): ...``."""

    def __init__(self):
        self.seconds = dict.fromkeys(STAGES, 0.0)

    @contextmanager
    def __call__(self, stage: str):
        t0 = _time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += _time.perf_counter() - t0


@dataclass
class _Written:
    """Per substep file of a run (in time order): active voxels, dilation iterations, dense
    bytes and index bbox; how many were written and kept; the seconds per stage."""

    counts: np.ndarray
    dilation: np.ndarray
    dense: np.ndarray
    boxes: list
    written: int = 0
    kept: int = 0
    stage_seconds: dict = field(default_factory=dict)

    def record(self, si: int, count: int, iterations: int, dense: int, box) -> None:
        self.counts[si], self.dilation[si], self.dense[si] = count, iterations, dense
        self.boxes[si] = box


def _write_samples(motion: MeshMotion, plan: _Plan, positions: _Positions, output: Output, est: int) -> _Written:
    """One ``.vdb`` per substep of the plan, written atomically under the folder's export lock, or
    kept from an earlier run when it reads back with the same settings (``output.resume``)."""
    out, manifest, digest = plan.out, plan.manifest, plan.digest
    out.mkdir(parents=True, exist_ok=True)
    from ..io.vdb import write_grids

    n = len(manifest.samples)
    done = _Written(np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64), [None] * n)
    watch = _Stopwatch()
    topology = MeshTopology(motion.triangles)
    closed = [i for i, p in enumerate(motion.prims) if p.closed]
    table = VoxelTable(max(4096, est), what=f"velocity grid at voxel size {plan.sampling.voxel_size:g}")
    bar = Progress(n, progress=output.progress, desc="export", unit="substep")
    lock = CacheLock(out, digest)  # exports with other settings never interleave (see .lock)
    # each file is encoded, written and fsynced on a thread of its own while the next substep is
    # rasterized (the write waits on the disk, the rasterization on the CPU); at most _IN_FLIGHT wait
    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vdbflow-write")
    in_flight: deque = deque()
    try:
        (out / GRID_NAME).mkdir(exist_ok=True)
        if lock.alone:  # chunks of this export running at once have temporaries of their own
            _remove_stale_temporaries(out)
        for si, sample in enumerate(manifest.samples):
            if output.resume:
                with watch("check"):
                    ok, *kept = _file_ok(
                        sample.path, digest=digest, sample=sample, transform=plan.transform, full=output.verify
                    )
                if ok:
                    done.record(si, *kept)
                    done.kept += 1
                    bar.update(1)
                    continue
            with watch("positions"):
                p, vel = _velocities(plan, positions, sample)
            grid, iters = _substep_grid(motion, plan, sample, table, p, vel, topology, closed, watch)
            done.record(si, table.n, iters, grid.dense_nbytes(), grid.index_bbox)
            with watch("write"):
                in_flight.append(writer.submit(write_grids, sample.path, [grid], compression=output.compression))
                while len(in_flight) > _IN_FLIGHT:
                    in_flight.popleft().result()
            done.written += 1
            bar.update(1)
        with watch("write"):
            while in_flight:
                in_flight.popleft().result()
        # every .vdb (each fsynced by write_grids) and its name are on disk before a manifest names them
        _fsync_dir(out / GRID_NAME)
        _fsync_dir(out)
    finally:
        writer.shutdown(wait=True, cancel_futures=True)
        lock.release()
        bar.close()
    done.stage_seconds = watch.seconds
    return done


def _velocities(plan: _Plan, positions: _Positions, sample) -> tuple[np.ndarray, np.ndarray]:
    """World positions (N, 3) and velocities (N, 3) at a substep: central differences of the
    positions (one-sided at the source's ends), relative to the camera when there is one."""
    n_sub = plan.sampling.substeps
    gi = plan.sampling.index(sample)
    kind = difference_kind(sample.time_code, 1.0 / n_sub, *plan.ends)
    p = positions(gi)
    p_minus = positions(gi - 1) if kind != "forward" else p
    p_plus = positions(gi + 1) if kind != "backward" else p
    vel = central_difference(p_minus, p, p_plus, kind=kind, delta_seconds=plan.delta_s)
    if plan.camera is not None:
        vel = vel - _camera_velocity(plan.camera, p, gi, n_sub, kind, plan.delta_s)
    return p, vel


def _substep_grid(
    motion: MeshMotion, plan: _Plan, sample, table: VoxelTable, p, vel, topology, closed, watch: _Stopwatch
) -> tuple[SparseGrid, int]:
    """The velocity grid of one substep and its dilation iterations: the band around the
    surfaces (and the closed meshes' interiors) rasterized into ``table``, dilated, as a leaf atlas."""
    halo = plan.halo
    h = plan.sampling.voxel_size
    with watch("positions"):
        p_is = plan.transform.world_to_index(p)
        speed = float(np.sqrt((vel * vel).sum(axis=1)).max()) if len(vel) else 0.0
        iters = halo.iterations(speed, plan.delta_s, h)
        # the band and the halo must stay inside the packable index range
        reach = halo.reach(iters)
        check_index_range(p_is.min(axis=0) - reach, p_is.max(axis=0) + reach, f"frame {sample.time_code:g}")
    with watch("rasterize"):
        table.clear()
        rasterize_band(
            table,
            p_is,
            vel,
            motion.triangles,
            band=halo.band,
            reserve=False,
            topology=topology,
            extension=halo.extension,
        )
        if halo.interior:
            for i in closed:
                fill_interior(table, p_is, vel, motion.prim_triangles(i))
    with watch("dilate"):
        dilate(table, iters)
    with watch("grid"):
        origins, leaf_values, leaf_masks = table.leaf_atlas()
        md = {
            "vdbflow_time": np.float64(sample.time),
            "vdbflow_frame": np.int32(sample.frame),
            "vdbflow_substep": np.int32(sample.substep),
            "vdbflow_dt": np.float64(plan.delta_s),
            "vdbflow_fps": np.float64(plan.fps),
            "vdbflow_voxel_size": np.float64(h),
            "vdbflow_dilation": np.int32(iters),
            "vdbflow_prims": ",".join(motion.names),
            DIGEST_KEY: plan.digest,
        }
        if plan.camera is not None:
            md["vdbflow_camera_relative"] = plan.camera.path
        grid = SparseGrid(
            name=GRID_NAME,
            transform=plan.transform,
            value_type="vec3s",
            leaf_origins=origins,
            leaf_values=leaf_values,
            leaf_masks=leaf_masks,
            vector_type=VECTOR_TYPE,
            metadata=md,
        )
    return grid, iters


def header_world_box(path: Path, grid: str = GRID_NAME) -> np.ndarray | None:
    """World box (2, 3) of the active voxels a file's header records for grid ``grid`` (or ``grid.x``
    of a split vector), through the file's own transform; None when empty or unreadable."""
    from ..io.vdb import read_header

    try:
        h = next((h for h in read_header(path) if h.name in (grid, f"{grid}.x")), None)
        fmd = h.file_metadata if h is not None else {}
        if h is None or h.transform is None or not int(fmd.get("file_voxel_count", 0)):
            return None
        box = np.stack(
            [
                np.asarray(fmd["file_bbox_min"], np.int64).reshape(3),
                np.asarray(fmd["file_bbox_max"], np.int64).reshape(3),
            ]
        )
    except (VdbflowError, KeyError, TypeError, ValueError):
        return None
    return world_box(h.transform, box)


def world_box(transform: Transform, index_bbox) -> np.ndarray | None:
    """World box (2, 3) around the voxels of an inclusive index bbox: centres +- half a voxel, all 8 corners."""
    if index_bbox is None:
        return None
    b = np.asarray(index_bbox, np.float64)
    lo, hi = b[0] - 0.5, b[1] + 0.5
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    w = transform.index_to_world(corners)
    return np.stack([w.min(axis=0), w.max(axis=0)])


#: the folder's record of every exported frame (what chunks merge), next to motion.json
LEDGER = ".vdbflow-frames.json"
#: held only while a run merges its frames into the record and writes the manifests
MERGE_LOCK = ".vdbflow-merge.lock"


def export_frames(frames, default: tuple[int, int]) -> list[int]:
    """The whole frames an export writes: ``frames`` as (A, B), a FrameSpec or a sequence of
    frames, sorted and checked against the animation's ``default`` range."""
    f_lo, f_hi = default
    if frames is None:
        wanted = list(range(f_lo, f_hi + 1))
    elif isinstance(frames, FrameSpec):
        wanted = [f for a, b in frames.runs() for f in range(a, b + 1)]
    elif isinstance(frames, tuple) and len(frames) == 2:
        a, b = int(frames[0]), int(frames[1])
        if b < a:
            raise ExportError(f"frame range {a}:{b} is empty")
        wanted = list(range(a, b + 1))
    else:
        wanted = sorted({int(f) for f in frames})
    if not wanted:
        raise ExportError("no frames to export")
    wanted = sorted(set(wanted))
    if wanted[0] < f_lo or wanted[-1] > f_hi:
        raise ExportError(f"frames {wanted[0]}:{wanted[-1]} lie outside the animation's frames {f_lo}:{f_hi}")
    return wanted


def _runs_text(frames) -> str:
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs_of(frames))


def _read_ledger(out: Path, digest: str) -> dict[str, np.ndarray | None] | None:
    """file -> index bbox from the folder's record, or None when there is none for these settings."""
    try:
        doc = json.loads((out / LEDGER).read_text(encoding="utf-8"))
        if doc.get("export_digest") != digest:
            return None
        return {str(f): (None if b is None else np.asarray(b, np.int64).reshape(2, 3)) for f, b in doc["files"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _write_ledger(out: Path, digest: str, files: dict) -> None:
    doc = {
        "schema": "vdbflow.export-record",
        "version": 1,
        "export_digest": digest,
        "files": {f: (None if b is None else np.asarray(b).tolist()) for f, b in sorted(files.items())},
    }
    with replacing(out / LEDGER) as tmp, open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f)
        f.write("\n")


def finish_export(
    manifest: Manifest,
    digest: str,
    sample_boxes: dict,
    *,
    sidecar: Callable[[Manifest, list], None] | None = None,
) -> tuple[Manifest, tuple[int, ...]]:
    """Merge a run's files into the cache folder's record and write ``motion.json`` (and a sidecar).

    Chunks of one export (``--frames 1-10``, ``11-20``, ... on the same
    settings) may finish in any order, even at once (a lock serialises this
    step): the record ``.vdbflow-frames.json`` holds every file any of them
    wrote, and the manifest covers all of them when their frames join up --
    the same manifest one run over all the frames writes.  While a gap
    remains, the manifest covers the longest run of whole frames (on a tie the
    one holding this run's frames, then the latest) and the gap is returned as
    ``pending``: nothing is dropped.  Files of other settings (another digest)
    are forgotten, and resuming redoes them.

    Parameters
    ----------
    manifest : Manifest
        This run's (its samples are the run's files).
    digest : str
        The settings digest of the run.
    sample_boxes : dict of str -> ndarray of shape (2, 3) or None
        Cache-relative file name -> the index bounding box of its active voxels.
    sidecar : callable or None
        ``sidecar(manifest, extents)`` after ``motion.json`` is written, still under the lock
        (e.g. ``motion.usda``; see :func:`export_motion`).

    Returns
    -------
    (Manifest, tuple of int)
        The manifest written, and the frames pending between the chunks.
    """
    out = Path(manifest.cache_dir)
    n_sub = manifest.substeps

    def files_of(f):
        return [sample_file(f, i, substeps=n_sub, grid=manifest.grid) for i in range(n_sub)]

    with folder_lock(out, MERGE_LOCK, error=ExportError):
        files = _read_ledger(out, digest)
        if files is None:
            files = {}
            try:  # an earlier run on the same settings, from before the record existed
                old = read_manifest(out, check_files=False)
            except VdbflowError:
                old = None
            if old is not None and old.extra.get("export_digest") == digest and old.grid == manifest.grid:
                for s in old.samples:
                    ok, _, _, _, box = _file_ok(s.path, digest=digest, sample=s, transform=manifest.transform)
                    if ok:
                        files[s.file] = box
        files.update(sample_boxes)
        files = {f: b for f, b in files.items() if (out / f).is_file()}
        # a frame is done when all its substep files are (names: vel/vel.FRAME.SUBSTEP.vdb)
        frames = sorted(
            f for f in {int(name.rsplit(".", 3)[-3]) for name in files} if all(x in files for x in files_of(f))
        )
        _write_ledger(out, digest, files)
        if not frames:
            raise ExportError(f"{out}: no complete frame to write a manifest for")
        runs = runs_of(frames)
        mine = {s.frame for s in manifest.samples}
        a, b = max(runs, key=lambda r: (r[1] - r[0], bool(mine & set(range(r[0], r[1] + 1))), r[0]))
        have = set(frames)
        pending = tuple(f for f in range(runs[0][0], runs[-1][1] + 1) if f not in have)
        full = make_manifest(
            out,
            fps=manifest.fps,
            substeps=n_sub,
            voxel_size=manifest.voxel_size,
            transform=manifest.transform,
            frames=(a, b),
            prims=manifest.prims,
            dilation=manifest.dilation,
            camera_relative=manifest.camera_relative,
            grid=manifest.grid,
            meters_per_unit=manifest.meters_per_unit,
            up_axis=manifest.up_axis,
        )
        full = dataclasses.replace(full, extra={"export_digest": digest})
        write_manifest(full)
        if sidecar is not None:
            sidecar(full, [world_box(manifest.transform, files[s.file]) for s in full.samples])
    return full, pending

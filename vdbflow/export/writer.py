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

import hashlib
import json
import math
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.errors import ExportError, MemoryCapError, VdbflowError
from ..core.grid import SparseGrid
from ..core.limits import memory_cap
from ..io.manifest import DIGEST_KEY, GRID_NAME, Manifest, make_manifest, read_manifest, write_manifest
from ..core.transform import Transform
from .dilate import dilate, dilation_iterations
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
        ``grid`` (building the leaf atlas) and ``write`` (encoding and writing files).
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
        return "\n".join(lines)


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return str(n)  # pragma: no cover


def _settings_digest(motion: MeshMotion, *, voxel_size, origin, band, interior, dilation, substeps,
                     camera: CameraPath | None) -> str:
    h = hashlib.blake2b(digest_size=12)
    h.update(json.dumps({
        "format": 1, "voxel_size": float(voxel_size), "origin": [float(x) for x in origin],
        "band": float(band), "interior": bool(interior), "dilation": dilation, "substeps": int(substeps),
        "camera": None if camera is None else [camera.path, camera.fingerprint],
    }, sort_keys=True).encode())
    h.update(motion.fingerprint().encode())
    return h.hexdigest()


def default_frames(motion: MeshMotion) -> tuple[int, int]:
    """The frame range covering the source's samples: ``floor(first)..floor(last)``."""
    lo, hi = motion.time_range
    return int(math.floor(lo + TIME_EPS)), int(math.floor(hi + TIME_EPS))


class _Positions:
    """World positions by time code, with a small cache (each is used up to three times)."""

    def __init__(self, motion: MeshMotion):
        self.motion = motion
        self.cache: dict[float, np.ndarray] = {}

    def __call__(self, tc: float) -> np.ndarray:
        key = round(tc, 9)
        p = self.cache.get(key)
        if p is None:
            if len(self.cache) > 6:
                for k in sorted(self.cache)[:-4]:
                    del self.cache[k]
            p = self.motion.positions(tc)
            self.cache[key] = p
        return p


def _camera_velocity(camera: CameraPath, points_ws, tc, step, kind, delta_s):
    """Velocity (N, 3) that points rigidly attached to the camera would have at ``points_ws``."""
    c = np.asarray(camera.matrix(tc), np.float64)
    try:
        cinv = np.linalg.inv(c)
    except np.linalg.LinAlgError:
        raise ExportError(f"camera {camera.path}: singular matrix at frame {tc:g}") from None

    def moved(t):
        m = np.asarray(camera.matrix(t), np.float64) @ cinv
        return points_ws @ m[:3, :3].T + m[:3, 3]

    here = points_ws
    minus = moved(tc - step) if kind != "forward" else here
    plus = moved(tc + step) if kind != "backward" else here
    return central_difference(minus, here, plus, kind=kind, delta_seconds=delta_s)


def _file_ok(path: Path, *, digest: str, sample, transform: Transform,
             full: bool = False) -> tuple[bool, int, int, int, np.ndarray | None]:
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
        ok = (str(md.get(DIGEST_KEY)) == digest
              and int(md.get("vdbflow_frame")) == sample.frame
              and int(md.get("vdbflow_substep")) == sample.substep
              and abs(float(md.get("vdbflow_time")) - sample.time) < 1e-12)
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


def export_motion(motion: MeshMotion, out, *, voxel_size: float, substeps: int = 10,
                  frames: tuple[int, int] | None = None, band: float = 2.0, interior: bool = False,
                  dilation: int | None = None, origin: Sequence[float] = (0.0, 0.0, 0.0),
                  camera: CameraPath | None = None, resume: bool = True, verify: bool = False,
                  progress: bool = True,
                  compression: str = "blosc", write_usd: bool = True) -> ExportSummary:
    """Export the motion of ``motion`` as a vdbflow motion cache in folder ``out``.

    Parameters
    ----------
    motion : MeshMotion
        The animated prims (see :func:`vdbflow.export.array_motion` and
        :func:`vdbflow.export.stage_usd.stage_motion`).
    out : path
        The cache folder (created).
    voxel_size : float, keyword-only
        Voxel edge ``H`` in world units.
    substeps : int, keyword-only
        Substeps per frame ``N``; substep ``s`` of frame ``f`` is at time code ``f + s/N``.
    frames : (int, int), keyword-only
        First and last frame (inclusive); default: the source's sampled frames.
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
    progress : bool, keyword-only
        Show a progress bar on stderr.
    compression : str, keyword-only
        ``"blosc"`` (default), ``"zip"`` or ``"none"``.
    write_usd : bool, keyword-only
        Also write ``motion.usda`` (needs ``usd-core``).

    Returns
    -------
    ExportSummary

    Raises
    ------
    ExportError
        Bad settings or geometry (non-finite positions, out-of-range indices,
        changing topology), detected before any file is written where possible.
    MemoryCapError
        The voxel size would need more memory than the cap allows.
    """
    t_start = _time.perf_counter()
    h = float(voxel_size)
    if not (math.isfinite(h) and h > 0):
        raise ExportError(f"voxel size must be a positive number, got {voxel_size!r}")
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
    fps = float(motion.fps)
    lo, hi = motion.time_range
    f_lo, f_hi = default_frames(motion)
    if frames is None:
        frames = (f_lo, f_hi)
    f0, f1 = int(frames[0]), int(frames[1])
    if f1 < f0:
        raise ExportError(f"frame range {f0}:{f1} is empty")
    if f0 < f_lo or f1 > f_hi:
        raise ExportError(f"frames {f0}:{f1} lie outside the animation's frames {f_lo}:{f_hi}")
    transform = Transform.uniform(h, origin)
    step = 1.0 / n_sub                       # substep interval in time codes
    delta_s = step / fps                     # ... in seconds
    # one-sided differences only at the ends of the source's full substep range
    d_lo, d_hi = lo, f_hi + (n_sub - 1) / n_sub
    manifest = make_manifest(out, fps=fps, substeps=n_sub, voxel_size=h, transform=transform,
                             frames=(f0, f1), prims=motion.names,
                             dilation=None if dilation is None else int(dilation),
                             camera_relative=None if camera is None else camera.path)
    digest = _settings_digest(motion, voxel_size=h, origin=origin, band=band, interior=interior,
                              dilation=None if dilation is None else int(dilation), substeps=n_sub,
                              camera=camera)
    positions = _Positions(motion)

    # -- pre-flight: everything that can fail on the input, before a byte is written --------
    tris = motion.triangles
    closed = [i for i, p in enumerate(motion.prims) if p.closed]
    if interior and not closed:
        raise ExportError("--interior: none of the prims " + ", ".join(motion.names) + " is a closed mesh")
    check_tc = sorted(set([float(f) for f in range(f0, f1 + 1)] + [manifest.samples[-1].time_code]))
    max_area = 0.0
    max_speed = 0.0
    prev = None
    for tc in check_tc:
        p = positions(tc)
        p_is = transform.world_to_index(p)
        reach = band + 2 + (int(dilation) if dilation is not None else 0)
        check_index_range(p_is.min(axis=0) - reach, p_is.max(axis=0) + reach, f"frame {tc:g}")
        max_area = max(max_area, surface_area(p_is, tris))
        if prev is not None:
            max_speed = max(max_speed, float(np.linalg.norm(p - prev[1], axis=1).max()) * fps / (tc - prev[0]))
        prev = (tc, p)
    est_dil = int(dilation) if dilation is not None else dilation_iterations(max_speed, delta_s, h)
    est = estimate_voxels(max_area, band=band, dilation=est_dil, triangles=len(tris))
    per_voxel = BYTES_PER_VOXEL + 2 * (12 + 1) + 16   # table + leaf atlas (~half full) + coords
    if est * per_voxel > memory_cap():
        raise MemoryCapError(
            f"voxel size {h:g} would make about {est:,} voxels per substep "
            f"({est * per_voxel / 2**30:.2f} GiB), over the memory cap of {memory_cap() / 2**30:.2f} GiB; "
            "use a larger --voxel-size (or set VDBFLOW_MEMORY_CAP)")

    out.mkdir(parents=True, exist_ok=True)
    (out / GRID_NAME).mkdir(exist_ok=True)
    from ..io.vdb import write_grids

    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        tqdm = None
    bar = None
    if progress and tqdm is not None:
        bar = tqdm(total=len(manifest.samples), desc="export", unit="substep", file=sys.stderr,
                   dynamic_ncols=True, leave=True)
    topology = MeshTopology(tris)
    table = VoxelTable(max(4096, est), what=f"velocity grid at voxel size {h:g}")
    counts = np.zeros(len(manifest.samples), np.int64)
    dils = np.zeros(len(manifest.samples), np.int64)
    dense = np.zeros(len(manifest.samples), np.int64)
    boxes: list = [None] * len(manifest.samples)    # index bbox of each file, for the Volume's extent
    written = kept = 0
    prim_list = ",".join(motion.names)
    clock = _time.perf_counter
    st = dict.fromkeys(("check", "positions", "rasterize", "dilate", "grid", "write"), 0.0)
    try:
        for si, sample in enumerate(manifest.samples):
            path = sample.path
            if resume:
                c0 = clock()
                ok, n_act, d_it, d_b, box = _file_ok(path, digest=digest, sample=sample, transform=transform,
                                                     full=verify)
                st["check"] += clock() - c0
                if ok:
                    counts[si], dils[si], dense[si] = n_act, d_it, d_b
                    boxes[si] = box
                    kept += 1
                    if bar is not None:
                        bar.update(1)
                    continue
            c0 = clock()
            tc = sample.time_code
            kind = difference_kind(tc, step, d_lo, d_hi)
            p = positions(tc)
            p_minus = positions(tc - step) if kind != "forward" else p
            p_plus = positions(tc + step) if kind != "backward" else p
            vel = central_difference(p_minus, p, p_plus, kind=kind, delta_seconds=delta_s)
            if camera is not None:
                vel = vel - _camera_velocity(camera, p, tc, step, kind, delta_s)
            p_is = transform.world_to_index(p)
            speed = float(np.sqrt((vel * vel).sum(axis=1)).max()) if len(vel) else 0.0
            iters = int(dilation) if dilation is not None else dilation_iterations(speed, delta_s, h)
            # the band and the halo must stay inside the packable index range
            reach = band + iters + 2
            check_index_range(p_is.min(axis=0) - reach, p_is.max(axis=0) + reach, f"frame {tc:g}")
            c1 = clock()
            table.clear()
            rasterize_band(table, p_is, vel, tris, band=band, reserve=False, topology=topology)
            if interior:
                for i in closed:
                    fill_interior(table, p_is, vel, motion.prim_triangles(i))
            c2 = clock()
            dilate(table, iters)
            c3 = clock()
            origins, leaf_values, leaf_masks = table.leaf_atlas()
            md = {
                "vdbflow_time": np.float64(sample.time),
                "vdbflow_frame": np.int32(sample.frame),
                "vdbflow_substep": np.int32(sample.substep),
                "vdbflow_dt": np.float64(delta_s),
                "vdbflow_fps": np.float64(fps),
                "vdbflow_voxel_size": np.float64(h),
                "vdbflow_dilation": np.int32(iters),
                "vdbflow_prims": prim_list,
                DIGEST_KEY: digest,
            }
            if camera is not None:
                md["vdbflow_camera_relative"] = camera.path
            grid = SparseGrid(name=GRID_NAME, transform=transform, value_type="vec3s", leaf_origins=origins,
                              leaf_values=leaf_values, leaf_masks=leaf_masks, vector_type=VECTOR_TYPE,
                              metadata=md)
            c4 = clock()
            write_grids(path, [grid], compression=compression)
            c5 = clock()
            st["positions"] += c1 - c0
            st["rasterize"] += c2 - c1
            st["dilate"] += c3 - c2
            st["grid"] += c4 - c3
            st["write"] += c5 - c4
            counts[si], dils[si], dense[si] = table.n, iters, grid.dense_nbytes()
            boxes[si] = grid.index_bbox
            written += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()

    full = _merged(manifest, digest)
    write_manifest(full)
    if write_usd:
        from ..adapters.usd.manifest import write_usd_manifest

        mine = {s.path: b for s, b in zip(manifest.samples, boxes)}
        extents = [_world_box(transform, mine[s.path] if s.path in mine else _header_box(s.path))
                   for s in full.samples]
        write_usd_manifest(full, extent=extents, meters_per_unit=motion.meters_per_unit, up_axis=motion.up_axis)
    sizes = sum(s.path.stat().st_size for s in manifest.samples)
    return ExportSummary(cache_dir=out, files=len(manifest.samples), written=written, kept=kept,
                         active_voxels=counts, dilation=dils, bytes_on_disk=int(sizes),
                         dense_bytes=int(dense.sum()), seconds=_time.perf_counter() - t_start,
                         manifest=full, stage_seconds=st)


def _header_box(path: Path) -> np.ndarray | None:
    """The index bbox (2, 3) a file's header records for its velocity grid (None: empty or unreadable)."""
    from ..io.vdb import read_header

    try:
        g = next((h for h in read_header(path) if h.name == GRID_NAME), None)
        fmd = g.file_metadata if g is not None else {}
        if not int(fmd.get("file_voxel_count", 0)):
            return None
        return np.stack([np.asarray(fmd["file_bbox_min"], np.int64).reshape(3),
                         np.asarray(fmd["file_bbox_max"], np.int64).reshape(3)])
    except (VdbflowError, KeyError, TypeError, ValueError):
        return None


def _world_box(transform: Transform, index_bbox) -> np.ndarray | None:
    """World box (2, 3) around the voxels of an inclusive index bbox: centres +- half a voxel, all 8 corners."""
    if index_bbox is None:
        return None
    b = np.asarray(index_bbox, np.float64)
    lo, hi = b[0] - 0.5, b[1] + 0.5
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    w = transform.index_to_world(corners)
    return np.stack([w.min(axis=0), w.max(axis=0)])


def _merged(manifest: Manifest, digest: str) -> Manifest:
    """This run's manifest, joined with an earlier run's on the same settings when the frames join up.

    So render-farm pieces (``--frames A:B``) written into one folder end with a
    manifest covering all of them; re-running the full range makes it complete
    in any case (every valid file is kept).
    """
    import dataclasses

    extra = {"export_digest": digest}
    mine = dataclasses.replace(manifest, extra=extra)
    try:
        old = read_manifest(manifest.cache_dir, check_files=False)
    except VdbflowError:
        return mine
    if old.extra.get("export_digest") != digest or old.grid != manifest.grid:
        return mine
    by_file = {s.file: s for s in old.samples if s.path.is_file()}
    by_file.update({s.file: s for s in manifest.samples})
    frames = sorted({s.frame for s in by_file.values()})
    if frames != list(range(frames[0], frames[-1] + 1)):
        return mine
    samples = tuple(sorted(by_file.values(), key=lambda s: s.time))
    if len(samples) != len(frames) * manifest.substeps:
        return mine
    return dataclasses.replace(mine, samples=samples, frames=(frames[0], frames[-1]))

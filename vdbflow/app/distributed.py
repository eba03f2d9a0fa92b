"""Export, advection and rendering as Dask tasks (``dask.distributed``), on a local or an existing cluster.

Owns :func:`dask_client` (``workers=N`` starts a ``LocalCluster`` of N worker
processes on the loopback interface; ``scheduler=ADDRESS`` or the
``DASK_SCHEDULER_ADDRESS`` environment variable connects to a running one),
and the three distributed use cases:

* :func:`export_stage` -- frame chunks of one export as tasks; each task writes
  its substep files atomically (as a single-process export does, resuming what
  is valid), nothing is merged until every task has succeeded, then the
  manifests are written once (:func:`vdbflow.export.writer.finish_export`).
  Failed tasks are retried (``retries``), and a killed worker's task is
  rescheduled by Dask.
* :func:`advect_keyframe` -- :func:`vdbflow.app.advect.advect_keyframe` with
  its point advection split into point chunks; each task streams the
  sequence with its own history window (:func:`vdbflow.advect_sequence`), and
  the chunks are joined in order.
* :func:`render_result` -- frame chunks of a render as tasks (PNG/EXR/SVG per
  frame); the USD curves layer and the preview are made once at the end.

Workers read the cache, the scene and the result file **by path** (a shared
filesystem is assumed); only paths, options and small arrays (points, bounding
boxes, counts) travel through the scheduler.  :class:`Transfer` counts the
pickled bytes of every task's arguments and result.  Nothing here is imported
unless asked for: the default of every command stays in-process, without Dask.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import os
import pickle
from pathlib import Path

import numpy as np

from ..core.errors import VdbflowError

#: the environment variable naming a running scheduler (Dask's own name)
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


class DistributedError(VdbflowError):
    """A Dask cluster cannot be reached or started, or a task failed for good."""


@dataclasses.dataclass
class Transfer:
    """Bytes of task arguments sent and of task results received (pickled), and the task count."""

    sent: int = 0
    received: int = 0
    tasks: int = 0

    @property
    def total(self) -> int:
        return self.sent + self.received

    def add(self, args, result=None) -> None:
        self.sent += len(_dumps(args))
        if result is not None:
            self.received += len(_dumps(result))


def _dumps(obj) -> bytes:
    try:
        import cloudpickle

        return cloudpickle.dumps(obj)
    except ImportError:  # pragma: no cover - cloudpickle comes with distributed
        return pickle.dumps(obj)


def wants_dask(workers=None, scheduler=None) -> bool:
    """Is a cluster asked for (``workers``, ``scheduler`` or ``DASK_SCHEDULER_ADDRESS``)?"""
    return bool(workers) or bool(scheduler) or bool(os.environ.get(SCHEDULER_ENV))


@contextlib.contextmanager
def dask_client(*, workers: int | None = None, scheduler: str | None = None, client=None):
    """A ``dask.distributed.Client`` for the ``with`` block, or None for in-process.

    Parameters
    ----------
    workers : int or None
        Start a ``LocalCluster`` of this many single-threaded worker processes,
        listening on 127.0.0.1 only (its dashboard too, on a free port); closed at the end.
    scheduler : str or None
        Connect to this scheduler (``tcp://host:8786``); default
        ``$DASK_SCHEDULER_ADDRESS``.  Ignored when ``workers`` is given.
    client : Client or None
        Use this one (not closed here).
    """
    if client is not None:
        yield client
        return
    scheduler = scheduler or os.environ.get(SCHEDULER_ENV) or None
    if not workers and not scheduler:
        yield None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - a dependency
        raise DistributedError(
            "--workers / --scheduler need dask.distributed: pip install 'dask[distributed]'"
        ) from exc
    if workers:
        n = int(workers)
        if n < 1:
            raise DistributedError(f"--workers must be at least 1, got {workers!r}")
        try:
            with _worker_environment():
                cluster = LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address="127.0.0.1:0",
                    silence_logs=logging.ERROR,
                )
        except Exception as exc:
            raise DistributedError(f"could not start a local Dask cluster of {n} workers: {exc}") from None
        try:
            with Client(cluster) as c:
                from ._dask_plugins import OneImageThread

                c.register_plugin(OneImageThread())
                yield c
        finally:
            cluster.close()
        return
    try:
        c = Client(scheduler, timeout="10s")
    except Exception as exc:  # OSError, TimeoutError
        raise DistributedError(f"could not connect to the Dask scheduler at {scheduler}: {exc}") from None
    try:
        yield c
    finally:
        c.close()


def _worker_environment():
    """Dask's configuration for the worker processes a ``LocalCluster`` spawns (the nanny hands its
    configuration to each worker), with three of Dask's defaults changed for a batch of numeric tasks:

    - without the ``MALLOC_TRIM_THRESHOLD_`` its nanny sets (65536; the thread limits of OpenMP,
      MKL and OpenBLAS stay).  Any fixed trim threshold switches off glibc's adaptive mmap
      threshold, so every frame-sized array (8-66 MB in a render) was a fresh mapping whose pages
      the kernel zeroed again: the workers rendered at half the speed of one process.
    - without the worker's statistical profiler (``distributed.worker.profile.enabled``), which
      walks every thread's stack each 10 ms for the dashboard's profile page: about 7 % of a
      render worker's CPU time on two cores.
    - with the event loop's health check (``distributed.admin.tick.interval``) each second, not
      each 20 ms: each tick takes the GIL from the task's thread, 2-3 % of a worker's time on a
      task that keeps the GIL; a loop blocked for longer than ``tick.limit`` (3 s) is still reported.

    (docs/farm.md, "Workers")."""
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return dask.config.set(
        {
            "distributed.nanny.pre-spawn-environ": env,
            "distributed.worker.profile.enabled": False,
            "distributed.admin.tick.interval": "1s",
        }
    )


def _n_workers(client) -> int:
    try:
        return max(1, len(client.scheduler_info(n_workers=-1)["workers"]))
    except TypeError:  # older distributed: no n_workers argument
        return max(1, len(client.scheduler_info()["workers"]))


def _gather_in_order(client, futures, *, progress, desc: str, unit: str, transfer: Transfer | None, args):
    """Results of ``futures`` in submission order; one progress report over all of them."""
    from distributed import as_completed

    from ..core.progress import Progress

    results = {}
    index = {f.key: i for i, f in enumerate(futures)}
    with Progress(len(futures), progress=progress, desc=desc, unit=unit) as bar:
        try:
            for fut in as_completed(futures):
                try:
                    results[index[fut.key]] = fut.result()
                except VdbflowError:
                    raise
                except Exception as exc:
                    raise DistributedError(f"{desc}: a task failed for good: {type(exc).__name__}: {exc}") from exc
                bar.update(1)
        except BaseException:
            client.cancel(futures)
            raise
    out = [results[i] for i in range(len(futures))]
    if transfer is not None:
        for a, r in zip(args, out):
            transfer.add(a, r)
            transfer.tasks += 1
    return out


def _chunks(items: list, n: int) -> list[list]:
    """``items`` in ``n`` consecutive chunks of nearly equal length (fewer when there are fewer items)."""
    n = max(1, min(int(n), len(items)))
    cut = [round(i * len(items) / n) for i in range(n + 1)]
    return [items[cut[i] : cut[i + 1]] for i in range(n)]


# -- export ---------------------------------------------------------------------------------------


def scene_inputs(scene, prims=None, camera_relative: str | None = None):
    """``(MeshMotion, CameraPath or None)`` of a USD scene file, read once per process and version of
    the file (:func:`vdbflow.app.plate.stage_read`; see :func:`export_chunk`)."""
    from .plate import stage_read

    return stage_read(scene, prims=prims, camera_relative=camera_relative)


def export_chunk(scene: str, out: str, frames: list, prims, camera_relative, options: dict) -> dict:
    """Export ``frames`` of a USD scene into ``out`` without finishing the folder (a chunk of an export
    run in several processes; :func:`combine_chunks` finishes it): a dict of what it wrote."""
    from ..export.writer import export_motion

    motion, camera = scene_inputs(scene, prims, camera_relative)
    s = export_motion(motion, out, camera=camera, frames=list(frames), progress=False, finish=False, **options)
    return {
        "samples": [x.file for x in s.manifest.samples],
        "boxes": s.sample_boxes,
        "digest": s.digest,
        "written": s.written,
        "kept": s.kept,
        "active_voxels": s.active_voxels,
        "dilation": s.dilation,
        "dense_bytes": s.dense_bytes,
        "stage_seconds": s.stage_seconds,
    }


def export_stage(
    scene,
    out,
    *,
    prims=None,
    camera_relative: str | None = None,
    frames=None,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    tasks: int | None = None,
    retries: int = 2,
    progress=None,
    transfer: Transfer | None = None,
    write_usd: bool = True,
    **options,
):
    """:func:`vdbflow.adapters.usd.stage.export_stage` with frame chunks as Dask tasks.

    Parameters
    ----------
    scene : path
        The USD stage (workers open it by path).
    frames, prims, camera_relative, write_usd, **options
        As for the single-process export (``voxel_size`` required).
    workers, scheduler, client
        Where the tasks run (see :func:`dask_client`); all None: in this process.
    tasks : int or None
        Chunks (default four per worker, at most one per frame).
    retries : int
        Times a failed task is run again.
    progress : bool, str or None
        One report over the tasks (see :mod:`vdbflow.core.progress`).
    transfer : Transfer or None
        Counts the bytes of the tasks' arguments and results.

    Returns
    -------
    ExportSummary
        Of the whole export; ``seconds`` is the wall time.
    """
    import time

    from ..adapters.usd.stage import export_stage as export_local
    from ..export.writer import default_frames, export_frames

    t_start = time.perf_counter()
    if not wants_dask(workers, scheduler) and client is None:
        return export_local(
            scene,
            out,
            prims=prims,
            camera_relative=camera_relative,
            frames=frames,
            progress=progress,
            write_usd=write_usd,
            **options,
        )
    scene = os.path.abspath(os.fspath(scene))
    if not os.path.isfile(scene):
        raise VdbflowError(f"{scene}: no such scene file")
    out = Path(out).absolute()
    prims_t = tuple(prims) if prims is not None else None
    motion, camera = scene_inputs(scene, prims_t, camera_relative)
    wanted = export_frames(frames, default_frames(motion))
    with dask_client(workers=workers, scheduler=scheduler, client=client) as c:
        n = tasks or 4 * _n_workers(c)
        parts = _chunks(wanted, n)
        args = [(scene, str(out), part, prims_t, camera_relative, dict(options)) for part in parts]
        futures = [c.submit(export_chunk, *a, retries=int(retries), pure=False) for a in args]
        results = _gather_in_order(
            c, futures, progress=progress, desc="export", unit="chunk", transfer=transfer, args=args
        )
    return combine_chunks(
        out, motion, camera, wanted, results, options, write_usd=write_usd, seconds=time.perf_counter() - t_start
    )


def combine_chunks(
    out, motion, camera, wanted, results, options: dict, *, write_usd: bool = True, seconds: float = 0.0
):
    """The :class:`~vdbflow.export.writer.ExportSummary` of an export run as chunks (each a result of
    :func:`export_chunk`, in frame order), with the folder's record and manifests written
    (:func:`vdbflow.adapters.usd.export.finish_export`): the manifest the single-process export makes."""
    from ..adapters.usd.export import finish_export
    from ..export.writer import ExportSummary

    out = Path(out).absolute()
    digests = {r["digest"] for r in results}
    if len(digests) != 1:  # pragma: no cover - one scene, one set of settings
        raise DistributedError(f"{out}: the export tasks disagree on their settings digest")
    boxes = {}
    for r in results:
        boxes.update(r["boxes"])
    # the manifest of the whole run, as the single-process export makes it
    from ..core.transform import Transform
    from ..io.manifest import make_manifest

    h = float(options["voxel_size"])
    n_sub = int(options.get("substeps", 10))
    man = make_manifest(
        out,
        fps=motion.fps,
        substeps=n_sub,
        voxel_size=h,
        transform=Transform.uniform(h, options.get("origin", (0.0, 0.0, 0.0))),
        frames=(wanted[0], wanted[-1]),
        prims=motion.names,
        dilation=None if options.get("dilation") is None else int(options["dilation"]),
        camera_relative=None if camera is None else camera.path,
        meters_per_unit=motion.meters_per_unit,
        up_axis=motion.up_axis,
    )
    keep = set(wanted)
    man = dataclasses.replace(man, samples=tuple(s for s in man.samples if s.frame in keep))
    full, pending = finish_export(man, digests.pop(), boxes, write_usd=write_usd)
    sizes = sum(s.path.stat().st_size for s in man.samples)
    cat = np.concatenate
    stage = {}
    for r in results:
        for k, v in r["stage_seconds"].items():
            stage[k] = stage.get(k, 0.0) + v
    return ExportSummary(
        cache_dir=out,
        files=len(man.samples),
        written=sum(r["written"] for r in results),
        kept=sum(r["kept"] for r in results),
        active_voxels=cat([r["active_voxels"] for r in results]),
        dilation=cat([r["dilation"] for r in results]),
        bytes_on_disk=int(sizes),
        dense_bytes=int(sum(r["dense_bytes"] for r in results)),
        seconds=seconds,
        manifest=full,
        stage_seconds=stage,
        sample_boxes=boxes,
        digest=full.extra["export_digest"],
        pending=pending,
    )


# -- advection ------------------------------------------------------------------------------------


def _advect_task(seq, xyz_ws, t0: float, t1: float, options: dict):
    from ..field.sequence import advect_sequence

    tr = advect_sequence(seq, xyz_ws, t0, t1, progress=False, **options)
    return np.asarray(tr.times), np.asarray(tr.xyz_ws), np.asarray(tr.inside)


class DaskAdvect:
    """A stand-in for :func:`vdbflow.advect_sequence` that runs point chunks as tasks on ``client``.

    The sequence must be read from files (a cache), which workers open by path.
    """

    def __init__(
        self, client, *, tasks: int | None = None, progress=None, transfer: Transfer | None = None, retries: int = 2
    ):
        self.client = client
        self.tasks = tasks
        self.progress = progress
        self.transfer = transfer
        self.retries = retries

    def __call__(self, seq, xyz_ws, t0, t1, **options):
        from ..field.sequence import Trajectory

        if any(not isinstance(s, (str, os.PathLike)) for s in seq.sources):
            raise DistributedError(
                "a distributed advection needs a sequence of files (a motion cache), not grids in memory"
            )
        options.pop("progress", None)
        try:
            _dumps(options)
        except Exception as exc:  # what cloudpickle cannot carry (e.g. a frame of an in-memory USD stage)
            raise DistributedError(
                f"a distributed advection sends its options to the workers, and these cannot be sent ({exc}); "
                "give a reference frame from a USD file (or a camera track), or advect in process"
            ) from None
        xyz = np.asarray(xyz_ws, np.float64)
        n = self.tasks or 4 * _n_workers(self.client)
        idx = _chunks(list(range(len(xyz))), n)
        seq_f = self.client.scatter(seq, broadcast=True, hash=False)
        args = [(xyz[i[0] : i[-1] + 1], float(t0), float(t1), dict(options)) for i in idx]
        futures = [self.client.submit(_advect_task, seq_f, *a, retries=self.retries, pure=False) for a in args]
        parts = _gather_in_order(
            self.client, futures, progress=self.progress, desc="advect", unit="chunk", transfer=self.transfer, args=args
        )
        if self.transfer is not None:
            self.transfer.sent += len(_dumps(seq))  # scattered once per worker
        times = parts[0][0]
        return Trajectory(
            times, np.concatenate([p[1] for p in parts], axis=1), np.concatenate([p[2] for p in parts], axis=1)
        )


def advect_keyframe(
    cache,
    keyframe,
    camera=None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    tasks: int | None = None,
    progress=None,
    transfer: Transfer | None = None,
    **options,
):
    """:func:`vdbflow.app.advect.advect_keyframe` with the points carried in chunks as Dask tasks.

    ``options`` are that function's.  The result equals the in-process one
    (each point's path does not depend on the others); with two keys
    (``key_b``), both passes (forward from key A, backward from key B) run as tasks.
    """
    from .advect import advect_keyframe as advect_local

    with dask_client(workers=workers, scheduler=scheduler, client=client) as c:
        if c is None:
            from ..core.progress import FARM_MODES, Progress

            if progress not in FARM_MODES:  # (a terminal gets the advection's own bar)
                return advect_local(cache, keyframe, camera, **options)
            with Progress(1, progress=progress, desc="advect", unit="pass") as bar:  # a farm sees start and end
                res = advect_local(cache, keyframe, camera, **options)
                bar.update(1)
            return res
        return advect_local(
            cache, keyframe, camera, advect=DaskAdvect(c, tasks=tasks, progress=progress, transfer=transfer), **options
        )


# -- render ---------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=2)
def _result(path: str, mtime_ns: int):
    from ..io.result import load_result

    return load_result(path)


def _occluders(path: str, mtime_ns: int, occlude_cache: str):
    """The result's occluders once per worker process and cache: its manifest read once, and the
    last grid read kept from one task to the next (consecutive chunks meet at a sample)."""
    from ..io.manifest import MANIFEST_JSON

    folder = occlude_cache or _result(path, mtime_ns).cache or ""
    try:
        cache_mtime = os.stat(os.path.join(folder, MANIFEST_JSON)).st_mtime_ns
    except OSError:
        cache_mtime = 0  # occluders() names the problem
    return _occluders_of(path, mtime_ns, occlude_cache, cache_mtime)


@functools.lru_cache(maxsize=2)
def _occluders_of(path: str, mtime_ns: int, occlude_cache: str, cache_mtime_ns: int):
    return _result(path, mtime_ns).occluders(occlude_cache or None)


def _stage_occluders(path: str, mtime_ns: int, stage: str, tolerance: float, width: int, height: int):
    """The stage's occluders once per worker process and version of the stage file (its meshes read
    once, the last z-buffer kept): a stage edited between renders is read again."""
    try:
        st = os.stat(stage)
        stamp = (st.st_mtime_ns, st.st_size)
    except OSError:
        stamp = None  # stage_occluders says what is wrong with it
    return _stage_occluders_of(path, mtime_ns, stage, stamp, tolerance, width, height)


@functools.lru_cache(maxsize=2)
def _stage_occluders_of(path: str, mtime_ns: int, stage: str, stamp, tolerance: float, width: int, height: int):
    from .render import stage_occluders

    return stage_occluders(stage, _result(path, mtime_ns).camera, width, height, tolerance=tolerance)


def _render_task(
    result_path: str, out: str, frames: list, every_sample: bool, occlude_cache, options: dict, occlude_stage=None
):
    from .render import render_frames

    mtime = os.stat(result_path).st_mtime_ns
    res = _result(result_path, mtime)
    want = set(frames)
    # the strokes of this chunk's span only (a chunk is consecutive frames)
    span = (min(frames), max(frames)) if frames else None
    chunk = [c for c in res.frame_list(every_sample=every_sample, frames=span) if float(c[0]) in want]
    if occlude_stage is not None:  # (stage, tolerance): the meshes' z-buffer at each frame
        occ = _stage_occluders(result_path, mtime, *occlude_stage, options["width"], options["height"])
    else:
        occ = _occluders(result_path, mtime, occlude_cache) if occlude_cache is not None else None
    written = render_frames(chunk, res.camera, out, occluders=occ, progress=False, **options)
    return {k: [os.path.basename(p) for p in v] for k, v in written.items()}


def chosen_frames(res, frames, every_sample: bool) -> tuple[list, list]:
    """(the clip, the frames of it to render): ``res.frame_list`` restricted to ``frames`` (a FrameSpec)."""
    clip = res.frame_list(every_sample=every_sample)
    chosen = clip if frames is None else [c for c in clip if frames.contains(c[0])]
    return clip, chosen


def render_result(
    result,
    out,
    *,
    frames=None,
    every_sample: bool = False,
    formats=("png",),
    occlude_cache=None,
    occlude_stage=None,
    depth_tolerance: float | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    tasks: int | None = None,
    progress=None,
    transfer: Transfer | None = None,
    loaded=None,
    **options,
) -> dict:
    """Render a result file (.npz) with frame chunks as Dask tasks.

    Parameters
    ----------
    result : path
        An advection result (workers read it by path).
    frames : FrameSpec or None
        Only these frames (default: all whole frames; ``every_sample``: every sample).
    formats : sequence of str
        As :func:`vdbflow.draw.render.render_frames`; ``png``, ``exr``, ``svg``
        are made by the tasks, ``usd`` once here while they run, ``preview`` here after them.
    occlude_cache : path, "" or None
        Hide strokes behind the motion field of this cache ("" : the one the
        result was advected through; None: no occlusion).
    occlude_stage : path or None
        Hide strokes behind this USD stage's meshes instead (their z-buffer at each frame,
        :func:`vdbflow.app.render.stage_occluders`); ``occlude_cache`` then only gives the depth
        tolerance's voxel size.
    depth_tolerance : float or None
        With ``occlude_stage``: world units (None: ``margin_voxels`` voxel edges of the motion cache,
        :func:`vdbflow.app.render.occlusion_tolerance`).
    loaded : AdvectResult or None
        ``result`` already loaded (saves reading it again here).
    options
        ``width``, ``height``, ``plate``, ``tolerance``, ``prefix``,
        ``margin_voxels``, ``preview``, ... of ``render_frames``; ``meters_per_unit`` and ``up_axis``
        (the USD layer's stage metrics) default to those of the result's motion cache
        (:meth:`AdvectResult.stage_metrics`).

    Returns
    -------
    dict
        format -> list of written paths.
    """
    from .render import render_frames
    from ..io.result import load_result

    result = os.path.abspath(os.fspath(result))
    res = load_result(result) if loaded is None else loaded
    clip, chosen = chosen_frames(res, frames, every_sample)
    if not chosen:
        raise VdbflowError(f"{result}: no frames to render in that range")
    options.setdefault("width", int(round(res.image_size[0])))
    options.setdefault("height", int(round(res.image_size[1])))
    options.setdefault("fps", res.fps)
    if options.get("meters_per_unit") is None or options.get("up_axis") is None:  # the scene's, by default
        mpu, up = res.stage_metrics(occlude_cache or None)
        options["meters_per_unit"] = mpu if options.get("meters_per_unit") is None else options["meters_per_unit"]
        options["up_axis"] = up if options.get("up_axis") is None else options["up_axis"]
    fm = [f.strip().lower() for f in formats]
    stage = None
    if occlude_stage is not None:  # (the stage, the depth tolerance) for the tasks
        from .render import DEPTH_TOLERANCE_VOXELS, occlusion_tolerance

        margin = options.get("margin_voxels", DEPTH_TOLERANCE_VOXELS)
        tol = occlusion_tolerance(res, tolerance=depth_tolerance, cache=occlude_cache or None, margin_voxels=margin)
        stage = (os.path.abspath(os.fspath(occlude_stage)), tol)

    def occluders():
        from .render import result_occluders

        if stage is None and occlude_cache is None:
            return None
        return result_occluders(
            res,
            stage=None if stage is None else stage[0],
            cache=occlude_cache,
            tolerance=None if stage is None else stage[1],
            width=options["width"],
            height=options["height"],
        )

    with dask_client(workers=workers, scheduler=scheduler, client=client) as c:
        if c is None:
            return render_frames(
                chosen, res.camera, out, formats=fm, occluders=occluders(), progress=progress, clip=clip, **options
            )
        per_frame = [f for f in fm if f in ("png", "exr", "svg")]
        rest = [f for f in fm if f in ("usd", "preview")]
        os.makedirs(out, exist_ok=True)
        written: dict = {f: [] for f in fm}

        def whole_clip(which):  # the files of the whole clip, here (the preview draws its thumbnails again)
            if which:
                more = render_frames(
                    chosen, res.camera, out, formats=which, occluders=occluders(), progress=False, clip=clip, **options
                )
                written.update(more)

        if not per_frame:
            whole_clip(rest)
            return written
        n = tasks or 4 * _n_workers(c)
        parts = _chunks([float(f) for f, _, _ in chosen], n)
        task_opts = {k: v for k, v in options.items() if k not in ("preview", "usd_frames", "usd_velocities")}
        args = [
            (result, os.path.abspath(out), part, every_sample, occlude_cache, dict(task_opts, formats=per_frame), stage)
            for part in parts
        ]
        futures = [c.submit(_render_task, *a, retries=2, pure=False) for a in args]
        # the USD curves (quick) while the workers render the frames; the preview (as long as a
        # render of its own) after them, so that the progress of the frames shows from the start
        whole_clip([f for f in rest if f == "usd"])
        done = _gather_in_order(
            c, futures, progress=progress, desc="render", unit="chunk", transfer=transfer, args=args
        )
        for d in done:
            for k, v in d.items():
                written[k] += [os.path.join(os.fspath(out), x) for x in v]
        whole_clip([f for f in rest if f != "usd"])
    return written

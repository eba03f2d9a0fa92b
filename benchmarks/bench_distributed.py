"""The demo's export and render in one process against a 2-worker Dask LocalCluster, in the same run;
the per-task overhead and the bytes through the scheduler.

    .venv/bin/python benchmarks/bench_distributed.py [--frames 144] [--workers 2] [--render-runs 3] [--json OUT.json]

Both sides run the same code on the same inputs into fresh folders: the
export of the demo bird (``--frames`` frames plus the demo's pre-roll, 10
substeps, voxel 0.5) and the render of the demo's advection result (PNG, EXR,
SVG per frame, the USD curves layer once).  The cluster is started and its
workers warmed (numba kernels loaded, the scene opened once) before timing,
as a farm's long-lived workers would be; before the render they load its
writers and the .vdb reader once, as this process has after its export and
advection.  The render (about 10 s) runs ``--render-runs`` times on each side,
interleaved, each run on a fresh copy of the result file (a file neither side has
read: the workers' cache of it does not carry over); the figure is the median of
the runs' ratios (each pair back to back, while the machine's speed drifts from
run to run), the ratio of the medians is printed beside it; the export (about
50 s a pair) runs once.  The target on a 2-core machine is a speed-up of at
least 1.6x for each; the machine's load average is printed
with the figures, because other processes on a shared machine take cores
from both sides unequally.  So are the CPU seconds of each side (the one
process; the workers plus the client), which other processes change much
less: their ratio is what the cluster costs on top of the work.  (Both sides
run numpy's BLAS on one thread: vdbflow's calls limit it, Dask's workers start
with it.)
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pathlib
import shutil
import statistics
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _noop(x):
    return x


def _cpu(client=None) -> float:
    """CPU seconds (user + system, every thread) of this process, plus of every worker with ``client``."""
    own = time.process_time()
    return own if client is None else own + sum(client.run(time.process_time).values())


def _timed(fn, client=None) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of ``fn()``: this process's CPU, plus the workers' with ``client``.
    The CPU time does not depend on what else runs on the machine the way the wall time does: the
    cluster's CPU over the one process's says what the workers cost on top of the work itself."""
    c0, t0 = _cpu(client), time.perf_counter()
    fn()
    return time.perf_counter() - t0, _cpu(client) - c0


def _warm_worker(scene: str, voxel: float) -> int:
    """On a worker: compile/load the export kernels and the render path once."""
    from vdbflow.app import distributed as dd

    motion, _ = dd.scene_inputs(scene)
    from vdbflow import export_motion

    with tempfile.TemporaryDirectory() as td:
        export_motion(motion, td, voxel_size=voxel, substeps=2, frames=(1, 1), progress=False, write_usd=False)
    return os.getpid()


def _warm_render(cache: str) -> int:
    """On a worker: load the render path once (the image, SVG and USD writers; the strokes' B-spline
    evaluation; the .vdb reader's kernels through one substep grid of the cache, which the occlusion
    reads), as the process that exported and advected has it loaded before its own render."""
    import scipy.interpolate  # noqa: F401  (the strokes' B-splines: the advection loaded it in this process)

    import vdbflow.adapters.oiio  # noqa: F401
    import vdbflow.adapters.usd.curves  # noqa: F401
    import vdbflow.app.render  # noqa: F401
    from vdbflow import read_grid
    from vdbflow.io.manifest import read_manifest

    man = read_manifest(cache)
    read_grid(man.samples[0].path, man.grid)
    return os.getpid()


def main(argv=None) -> int:
    from vdbflow.adapters.usd.camera import read_usd_camera
    from vdbflow.app import distributed as dd
    from vdbflow.app import scenes
    from vdbflow.app.demo import KEYFRAME, DemoSettings
    from vdbflow.app.advect import advect_keyframe
    from vdbflow.draw.lift import Lift
    from vdbflow.field.options import Window
    from vdbflow.io.result import save_result
    from vdbflow.field.window import HistoryWindow
    from vdbflow.io.manifest import read_manifest

    d = DemoSettings()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=d.frames)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--overhead-tasks", type=int, default=200)
    ap.add_argument(
        "--render-runs",
        type=int,
        default=3,
        help="interleaved render runs of each side; the median of their ratios is the figure",
    )
    ap.add_argument("--json", metavar="OUT.json", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    first, last = scenes.FIRST_FRAME, scenes.FIRST_FRAME + args.frames - 1
    frames = (first - d.preroll, last)
    fig: dict = {
        "frames": args.frames,
        "preroll": d.preroll,
        "substeps": d.substeps,
        "voxel_size": d.voxel_size,
        "workers": args.workers,
        "cpus": os.cpu_count(),
        "load_before": _load(),
    }
    print(
        f"demo bird: {args.frames} frames + {d.preroll} pre-roll x {d.substeps} substeps, voxel {d.voxel_size}; "
        f"{os.cpu_count()} CPUs; load average {fig['load_before']}",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as td:
        td = pathlib.Path(td)
        scene = scenes.write_bird_scene(
            td / "bird.usdc", frames=args.frames, preroll=d.preroll, samples_per_frame=d.substeps
        )
        opts = dict(voxel_size=d.voxel_size, substeps=d.substeps, frames=frames, progress=False)
        with dd.dask_client(workers=args.workers) as client:
            client.wait_for_workers(args.workers, timeout=300)
            # warm: the kernels in this process and in each worker
            t = time.perf_counter()
            _warm_worker(str(scene), d.voxel_size)
            pids = client.run(_warm_worker, str(scene), d.voxel_size)
            print(f"warm-up                 : {time.perf_counter() - t:6.2f} s ({len(pids)} workers)", flush=True)

            # -- per-task overhead: empty tasks through the scheduler -------------------------------
            n = args.overhead_tasks
            client.gather(client.map(_noop, range(10), pure=False))
            t = time.perf_counter()
            client.gather(client.map(_noop, range(n), pure=False))
            per_task = (time.perf_counter() - t) / n
            t = time.perf_counter()
            for i in range(20):
                client.submit(_noop, i, pure=False).result()
            round_trip = (time.perf_counter() - t) / 20
            fig.update(task_overhead_s=per_task, task_round_trip_s=round_trip)
            print(
                f"per-task overhead       : {per_task * 1e3:6.2f} ms a task in a batch of {n}; "
                f"{round_trip * 1e3:.2f} ms for one task's round trip",
                flush=True,
            )

            # -- export -----------------------------------------------------------------------------
            out: dict = {}
            t_one, c_one = _timed(lambda: out.update(one=dd.export_stage(scene, td / "cache1", **opts)))
            tr = dd.Transfer()
            t_many, c_many = _timed(
                lambda: out.update(many=dd.export_stage(scene, td / "cache2", client=client, transfer=tr, **opts)),
                client,
            )
            one, many = out["one"], out["many"]
            grid_bytes = sum(s.path.stat().st_size for s in one.manifest.samples)
            fig["export"] = {
                "files": one.files,
                "one_process_s": t_one,
                "cluster_s": t_many,
                "speedup": t_one / t_many,
                "one_process_cpu_s": c_one,
                "cluster_cpu_s": c_many,
                "tasks": tr.tasks,
                "scheduler_bytes": tr.total,
                "bytes_sent": tr.sent,
                "bytes_received": tr.received,
                "grid_bytes": grid_bytes,
            }
            print(
                f"export 1 process        : {t_one:7.2f} s  ({one.files} substep files, {grid_bytes / 2**20:.1f} MiB)",
                flush=True,
            )
            print(
                f"export {args.workers} workers        : {t_many:7.2f} s  -> {t_one / t_many:.2f}x; "
                f"{tr.tasks} tasks, {tr.total / 1024:.1f} KiB through the scheduler "
                f"({tr.sent / 1024:.1f} sent, {tr.received / 1024:.1f} received)",
                flush=True,
            )
            print(
                f"export CPU seconds      : {c_one:7.2f} s in 1 process, {c_many:.2f} s on the cluster "
                f"(workers + client) = {c_many / c_one:.2f}x",
                flush=True,
            )
            assert many.files == one.files

            # -- the advection the render draws (in process; not compared here) ----------------------
            man = read_manifest(td / "cache1")
            cam = read_usd_camera(scene, scenes.CAMERA, times=man.times)
            t = time.perf_counter()
            res = advect_keyframe(
                td / "cache1",
                KEYFRAME,
                cam,
                key_frame=first,
                frames=(first, last + (d.substeps - 1) / d.substeps),
                window=Window(HistoryWindow(max_age=d.window_max_age), first - d.preroll),
                lift=Lift(inset_voxels=d.inset_voxels),
            )
            print(f"advect (in process)     : {time.perf_counter() - t:7.2f} s", flush=True)
            result = td / "result.npz"
            save_result(result, res)

            # -- render: interleaved runs, each of a fresh copy of the result (a new file to each side:
            # no worker keeps it from the run before), the median of the runs' ratios ---------------
            client.run(_warm_render, str(td / "cache1"))
            ropts = dict(
                formats=("png", "exr", "svg", "usd"), width=d.width, height=d.height, occlude_cache="", progress=False
            )
            runs = []
            for k in range(args.render_runs):
                rk = td / f"result{k}.npz"
                shutil.copyfile(result, rk)
                one = functools.partial(dd.render_result, rk, td / f"frames1_{k}", **ropts)
                r_one, rc_one = _timed(one)
                tr = dd.Transfer()
                many = functools.partial(dd.render_result, rk, td / f"frames2_{k}", client=client, transfer=tr, **ropts)
                r_many, rc_many = _timed(many, client)
                runs.append((r_one, r_many, rc_one, rc_many))
                print(
                    f"render run {k + 1}            : {r_one:7.2f} s in 1 process, {r_many:.2f} s on {args.workers} "
                    f"workers -> {r_one / r_many:.2f}x (CPU {rc_one:.2f} s, {rc_many:.2f} s)",
                    flush=True,
                )
            r_one, r_many, rc_one, rc_many = (statistics.median(x) for x in zip(*runs))
            # each run's pair is measured back to back, and the machine's speed drifts from one run
            # to the next: the median of the pairs' ratios is the figure (the ratio of the medians,
            # which mixes runs, is printed beside it)
            paired = statistics.median(a / b for a, b, _, _ in runs)
            n_frames = len(list((td / "frames1_0").glob("*.png")))
            fig["render"] = {
                "frames": n_frames,
                "runs": [
                    dict(zip(("one_process_s", "cluster_s", "one_process_cpu_s", "cluster_cpu_s"), r)) for r in runs
                ],
                "one_process_s": r_one,
                "cluster_s": r_many,
                "speedup": paired,
                "ratio_of_medians": r_one / r_many,
                "one_process_cpu_s": rc_one,
                "cluster_cpu_s": rc_many,
                "tasks": tr.tasks,
                "scheduler_bytes": tr.total,
            }
            med = f"median of {len(runs)}" if len(runs) > 1 else "1 run"
            print(
                f"render 1 process        : {r_one:7.2f} s  ({n_frames} frames at {d.width} x {d.height}: "
                f"PNG, EXR, SVG, USD; {med})",
                flush=True,
            )
            print(
                f"render {args.workers} workers        : {r_many:7.2f} s  -> {paired:.2f}x (the runs' ratios' median; "
                f"the medians' ratio {r_one / r_many:.2f}x); {tr.tasks} tasks, {tr.total / 1024:.1f} KiB through the "
                "scheduler",
                flush=True,
            )
            print(
                f"render CPU seconds      : {rc_one:7.2f} s in 1 process, {rc_many:.2f} s on the cluster "
                f"(workers + client) = {rc_many / rc_one:.2f}x",
                flush=True,
            )
    fig["load_after"] = _load()
    print(f"load average after      : {fig['load_after']}")
    ok = fig["export"]["speedup"] >= 1.6 and fig["render"]["speedup"] >= 1.6
    print(f"target >= 1.6x each     : {'met' if ok else 'NOT met'}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(fig, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""RK point advection on a static grid: vdbflow.advect_points vs OpenVDB's C++ tools::PointAdvect.

Builds a sparse swirling velocity field (a ball of active voxels), seeds points
inside it, runs both on the same grid, same order, dt and steps, and prints
positions agreement and throughput ratios measured in this run, at equal thread
counts: vdbflow with one numba thread against the unthreaded peer, and with all
cores against the peer's TBB run.  Each of ``--rounds`` rounds runs the peer and
then vdbflow, so a round's ratio compares the two under the same load; the
spread (min/median/max over rounds) is printed with the load average.  Then
``advect_sequence`` is timed on a streamed sequence of ``--files`` copies of the
grid (the read-ahead thread decodes the next file while the kernel runs)
against ``advect_points`` on the static grid for the same work.

    .venv/bin/python benchmarks/bench_advect.py [--points 100000] [--steps 100] [--rounds 4]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from vdbflow import MotionSequence, SparseGrid, Transform, advect_sequence
from vdbflow.field.integrate import advect_points
from vdbflow.io.vdb import write_grids

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _peer  # noqa: E402  (benchmarks/_peer.py)

PEER = _peer.BUILD / "point_advect"


def build_peer() -> pathlib.Path:
    return _peer.build_peer("point_advect")


def swirl_grid(radius_vox: int, voxel: float) -> SparseGrid:
    """A ball of active voxels holding a smooth swirl (rotation about z, varying with height)."""
    r = np.arange(-radius_vox, radius_vox + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    ijk = ijk[np.sum(ijk.astype(np.int64) ** 2, axis=1) <= radius_vox**2]
    tr = Transform.uniform(voxel, (0.25, -0.5, 1.0))
    xyz = tr.index_to_world(ijk) - tr.translation
    R = radius_vox * voxel
    w = 1.0 + 0.5 * np.sin(np.pi * xyz[:, 2] / R)
    vel = np.stack([-w * xyz[:, 1], w * xyz[:, 0], 0.2 * R * np.cos(np.pi * xyz[:, 0] / R)], 1)
    return SparseGrid.from_coords(ijk, vel.astype(np.float32), transform=tr, name="vel"), R


def run_peer(grid: SparseGrid, pts: np.ndarray, order: int, dt: float, steps: int, tmp: pathlib.Path):
    ijk = grid.coords().astype(np.int32)
    vel = grid.values().astype(np.float32)
    inp, out = tmp / "in.bin", tmp / "out.bin"
    with open(inp, "wb") as f:
        np.array([len(ijk), len(pts), order, steps], np.int32).tofile(f)
        np.array([dt], np.float32).tofile(f)
        grid.transform.matrix.astype(np.float64).tofile(f)
        ijk.tofile(f)
        vel.tofile(f)
        pts.astype(np.float64).tofile(f)
    res = subprocess.run([str(PEER), str(inp), str(out)], check=True, capture_output=True, text=True)
    timing = json.loads(res.stdout.strip().splitlines()[-1])
    xyz = np.fromfile(out, np.float32).reshape(-1, 3).astype(np.float64)
    return xyz, timing


def timed(fn, repeat=1):
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--radius", type=int, default=48, help="ball radius in voxels")
    ap.add_argument("--repeat", type=int, default=1, help="timings per side per round (best taken)")
    ap.add_argument("--rounds", type=int, default=4, help="rounds alternating the C++ peer and vdbflow")
    ap.add_argument("--files", type=int, default=10, help="files of the streamed sequence")
    args = ap.parse_args(argv)

    build_peer()
    grid, R = swirl_grid(args.radius, 0.5)
    rng = np.random.default_rng(7)
    c = grid.transform.translation
    d = rng.normal(size=(args.points, 3))
    d *= (0.6 * R * rng.uniform(0, 1, args.points) ** (1 / 3) / np.linalg.norm(d, axis=1))[:, None]
    pts = c + d
    dt = 0.25 * 0.5 / (1.5 * 0.6 * R)  # about a quarter voxel per step at the fastest
    print(
        f"grid: {grid.active_voxel_count} active voxels in {grid.leaf_count} leaves; "
        f"{args.points} points x {args.steps} steps, dt={dt:.4g}"
    )

    # compile once on a few points (numba caches to disk)
    advect_points(grid, pts[:10], dt, 2, order=4)
    for order in (1, 2, 3, 4):
        advect_points(grid, pts[:10], dt, 1, order=order)

    rows = []
    with tempfile.TemporaryDirectory() as td:
        tmp = pathlib.Path(td)
        # agreement for every order on a subset
        n_check = min(args.points, 20_000)
        print("\nagreement with PointAdvect (float32 peer) after", args.steps, "steps:")
        for order in (1, 2, 3, 4):
            ours = advect_points(grid, pts[:n_check], dt, args.steps, order=order)
            theirs, _ = run_peer(grid, pts[:n_check], order, dt, args.steps, tmp)
            diff = np.abs(ours - theirs).max()
            scale = np.abs(theirs).max()
            print(
                f"  order {order}: max |diff| = {diff:.3g} world units = {diff / 0.5:.3g} voxels "
                f"= {diff / (scale * np.finfo(np.float32).eps):.1f} float32 ulps of the largest coordinate"
            )
            rows.append((order, diff))

        n_threads = numba.config.NUMBA_NUM_THREADS
        cpp1, cppN, py1, pyN = [], [], [], []
        work = args.points * args.steps
        for _ in range(args.rounds):
            timing = None
            for _ in range(args.repeat):
                theirs, t = run_peer(grid, pts, 4, dt, args.steps, tmp)
                timing = t if timing is None else {k: min(v, t[k]) for k, v in timing.items()}
            numba.set_num_threads(1)
            ours1, t1 = timed(lambda: advect_points(grid, pts, dt, args.steps, order=4), args.repeat)
            numba.set_num_threads(n_threads)
            _, t2 = timed(lambda: advect_points(grid, pts, dt, args.steps, order=4), args.repeat)
            cpp1.append(work / timing["single_s"])
            cppN.append(work / timing["threaded_s"])
            py1.append(work / t1)
            pyN.append(work / t2)
        cpp1, cppN, py1, pyN = (np.array(x) for x in (cpp1, cppN, py1, pyN))

        # a streamed sequence: the same grid in --files files, one substep apart
        paths = []
        for k in range(args.files):
            paths.append(tmp / f"vel.{k:04d}.vdb")
            write_grids(
                paths[-1], [grid.replace(metadata={"vdbflow_time": float(k) * dt * args.steps / (args.files - 1)})]
            )
        times = np.arange(args.files) * dt * args.steps / (args.files - 1)
        seq = MotionSequence.from_files(paths, times)
        spf = max(1, round(args.steps / (args.files - 1)))
        advect_sequence(
            seq, pts[:10], times[0], times[1], steps_per_substep=1, time_interpolation="hold", progress=False
        )
        seq_work = args.points * spf * (args.files - 1)
        t_seq, t_static = [], []
        for _ in range(max(1, args.rounds // 2)):
            _, t = timed(
                lambda: advect_sequence(
                    seq, pts, times[0], times[-1], steps_per_substep=spf, time_interpolation="hold", progress=False
                )
            )
            t_seq.append(t)
            _, t = timed(lambda: advect_points(grid, pts, dt, spf * (args.files - 1), order=4))
            t_static.append(t)
        seq_rate, static_rate = seq_work / np.array(t_seq), seq_work / np.array(t_static)

    def spread(a, fmt="{:.2f}"):
        return "/".join(fmt.format(x) for x in (a.min(), np.median(a), a.max()))

    print(
        f"\nRK4, {args.points} points x {args.steps} steps, {args.rounds} rounds "
        f"(point-steps per second, min/median/max; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores):"
    )
    print(f"  OpenVDB PointAdvect, 1 thread     : {spread(cpp1 / 1e6)} M/s")
    print(
        f"  vdbflow advect_points, 1 thread   : {spread(py1 / 1e6)} M/s   ratio vs C++ 1 thread: "
        f"{spread(py1 / cpp1)}x  (target >= 1.3x in every round)"
    )
    print(f"  OpenVDB PointAdvect, TBB threads  : {spread(cppN / 1e6)} M/s")
    print(
        f"  vdbflow advect_points, {n_threads} threads  : {spread(pyN / 1e6)} M/s   ratio vs C++ threaded: "
        f"{spread(pyN / cppN)}x  (target >= 1.3x in every round)"
    )
    print(
        f"  advect_sequence, {args.files} streamed files, {spf} steps/substep, {n_threads} threads: "
        f"{spread(seq_rate / 1e6)} M/s = {spread(seq_rate / static_rate)}x advect_points on the static grid"
    )
    diff = np.abs(ours1 - theirs).max()
    print(f"  max |position difference| (RK4, all points): {diff:.3g} world units ({diff / 0.5:.3g} voxels)")
    agree = all(d / 0.5 < 1e-3 for _, d in rows)
    fast = (py1 / cpp1).min() >= 1.3 and (pyN / cppN).min() >= 1.3
    print(
        "\nagreement < 1e-3 voxel:",
        "yes" if agree else "NO",
        "; >= 1.3x C++ at both thread counts in every round:",
        "yes" if fast else "no",
    )
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())

"""RK point advection on a static grid: vdbflow.advect_points vs OpenVDB's C++ tools::PointAdvect.

Builds a sparse swirling velocity field (a ball of active voxels), seeds points
inside it, runs both on the same grid, same order, dt and steps, and prints
positions agreement and throughput ratios measured in this run.

    .venv/bin/python benchmarks/bench_advect.py [--points 100000] [--steps 100]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from vdbflow import SparseGrid, Transform
from vdbflow.integrate import advect_points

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
    ijk = ijk[np.sum(ijk.astype(np.int64) ** 2, axis=1) <= radius_vox ** 2]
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
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)

    build_peer()
    grid, R = swirl_grid(args.radius, 0.5)
    rng = np.random.default_rng(7)
    c = grid.transform.translation
    d = rng.normal(size=(args.points, 3))
    d *= (0.6 * R * rng.uniform(0, 1, args.points) ** (1 / 3) / np.linalg.norm(d, axis=1))[:, None]
    pts = c + d
    dt = 0.25 * 0.5 / (1.5 * 0.6 * R)  # about a quarter voxel per step at the fastest
    print(f"grid: {grid.active_voxel_count} active voxels in {grid.leaf_count} leaves; "
          f"{args.points} points x {args.steps} steps, dt={dt:.4g}")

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
            print(f"  order {order}: max |diff| = {diff:.3g} world units = {diff / 0.5:.3g} voxels "
                  f"= {diff / (scale * np.finfo(np.float32).eps):.1f} float32 ulps of the largest coordinate")
            rows.append((order, diff))

        theirs, timing = run_peer(grid, pts, 4, dt, args.steps, tmp)
        for _ in range(args.repeat - 1):  # best of several runs, like ours
            _, again = run_peer(grid, pts, 4, dt, args.steps, tmp)
            timing = {k: min(v, again[k]) for k, v in timing.items()}
        numba.set_num_threads(1)
        ours1, t1 = timed(lambda: advect_points(grid, pts, dt, args.steps, order=4), args.repeat)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        ours2, t2 = timed(lambda: advect_points(grid, pts, dt, args.steps, order=4), args.repeat)
    work = args.points * args.steps
    cpp1, cppN = work / timing["single_s"], work / timing["threaded_s"]
    py1, pyN = work / t1, work / t2
    print(f"\nRK4, {args.points} points x {args.steps} steps (point-steps per second):")
    print(f"  OpenVDB PointAdvect, 1 thread : {cpp1 / 1e6:8.2f} M/s")
    print(f"  OpenVDB PointAdvect, threaded : {cppN / 1e6:8.2f} M/s")
    print(f"  vdbflow advect_points, 1 thread: {py1 / 1e6:8.2f} M/s   ratio vs C++ 1 thread: {py1 / cpp1:.2f}x")
    print(f"  vdbflow advect_points, {numba.config.NUMBA_NUM_THREADS} threads: {pyN / 1e6:8.2f} M/s   "
          f"ratio vs C++ 1 thread: {pyN / cpp1:.2f}x, vs C++ threaded: {pyN / cppN:.2f}x")
    diff = np.abs(ours1 - theirs).max()
    print(f"  max |position difference| (RK4, all points): {diff:.3g} world units ({diff / 0.5:.3g} voxels)")
    ok = py1 / cpp1 >= 0.5 and all(d / 0.5 < 1e-3 for _, d in rows)
    print("\nPASS" if ok else "\nBELOW TARGET (0.5x of C++ single thread, agreement < 1e-3 voxel)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

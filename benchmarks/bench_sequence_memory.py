"""Streaming memory: a motion sequence whose grids span a 4000^3-voxel bounding box.

Two swirling blobs sit at opposite corners of the box (about 1M active voxels
per grid); the grids are written to .vdb files one at a time, then points are
carried through the whole sequence with the history window on.  Prints the
peak RSS of the whole run next to what a dense array of the bounding box would
need.

    .venv/bin/python benchmarks/bench_sequence_memory.py [--grids 16] [--points 20000]
"""

from __future__ import annotations

import argparse
import pathlib
import resource
import sys
import tempfile
import time

import numpy as np

import vdbflow
from vdbflow import HistoryWindow, MotionSequence, SparseGrid, Transform, advect_sequence

EDGE = 4000
VOXEL = 0.05


def peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def blob_grid(t: float, radius: int, tr: Transform) -> SparseGrid:
    r = np.arange(-radius, radius + 1, dtype=np.int64)
    ball = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    ball = ball[np.sum(ball**2, axis=1) <= radius**2]
    drift = int(round(4 * t))  # the blobs move a few voxels over the sequence
    parts, vels = [], []
    for sign in (-1, 1):
        centre = np.array([sign * (EDGE // 2 - radius - 8)] * 3, np.int64) + drift
        ijk = ball + centre
        p = (ball * VOXEL).astype(np.float64)
        w = 1.0 + 0.3 * np.sin(2.0 * t)
        v = np.stack([-w * p[:, 1], w * p[:, 0], 0.2 * np.cos(p[:, 0] + t)], 1) + [4 * VOXEL, 4 * VOXEL, 4 * VOXEL]
        parts.append(ijk)
        vels.append(v.astype(np.float32))
    return SparseGrid.from_coords(
        np.concatenate(parts), np.concatenate(vels), transform=tr, name="vel", metadata={"vdbflow_time": float(t)}
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", type=int, default=16)
    ap.add_argument("--points", type=int, default=20_000)
    ap.add_argument("--radius", type=int, default=49, help="blob radius in voxels (49: ~0.5M voxels per blob)")
    ap.add_argument("--steps-per-substep", type=int, default=2)
    args = ap.parse_args(argv)

    tr = Transform.uniform(VOXEL)
    times = np.linspace(0.0, 1.0, args.grids)
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        paths = []
        active = []
        for k, t in enumerate(times):
            g = blob_grid(float(t), args.radius, tr)
            active.append(g.active_voxel_count)
            bbox = g.index_bbox
            p = pathlib.Path(td) / f"vel.{k:04d}.vdb"
            vdbflow.write_grids(p, [g])
            paths.append(p)
            del g
        file_mb = sum(p.stat().st_size for p in paths) / 2**20
        t_write = time.perf_counter() - t_start
        rss_after_write = peak_rss_bytes()

        seq = MotionSequence.from_files(paths, times)
        rng = np.random.default_rng(3)
        centres = np.array([[-1, -1, -1], [1, 1, 1]]) * (EDGE // 2 - args.radius - 8) * VOXEL
        d = rng.normal(size=(args.points, 3))
        d *= (0.6 * args.radius * VOXEL * rng.uniform(0, 1, args.points) ** (1 / 3) / np.linalg.norm(d, axis=1))[
            :, None
        ]
        pts = centres[rng.integers(0, 2, args.points)] + d
        t0 = time.perf_counter()
        tj = advect_sequence(
            seq,
            pts,
            times[0],
            times[-1],
            steps_per_substep=args.steps_per_substep,
            window=HistoryWindow(max_age=4),
            progress=False,
        )
        t_adv = time.perf_counter() - t0

    span = (bbox[1] - bbox[0] + 1).astype(np.int64)
    dense_grid = int(np.prod(span)) * 12
    peak = peak_rss_bytes()
    print(
        f"{args.grids} grids, {np.mean(active) / 1e6:.2f}M active voxels each, index bbox {tuple(span)} voxels; "
        f"{file_mb:.1f} MB of .vdb files (written in {t_write:.1f} s)"
    )
    print(
        f"advected {args.points} points x {len(tj.times) - 1} steps with a history window in {t_adv:.2f} s; "
        f"{tj.inside[-1].mean() * 100:.1f}% inside at the end"
    )
    print(
        f"peak RSS of the whole run: {peak / 2**20:.0f} MiB (after writing the files: {rss_after_write / 2**20:.0f} MiB)"
    )
    print(
        f"a dense Vec3f array of the bounding box: {dense_grid / 2**30:,.0f} GiB per grid, "
        f"{dense_grid * args.grids / 2**40:,.1f} TiB for the sequence "
        f"({dense_grid / peak:,.0f}x the peak RSS)"
    )
    ok = peak < 1 << 30
    print("PASS (peak RSS < 1 GiB)" if ok else "FAIL (peak RSS >= 1 GiB)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

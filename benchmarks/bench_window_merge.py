"""History-window merge of two ~1M-voxel grids, timed against reading one grid from disk.

.venv/bin/python benchmarks/bench_window_merge.py [--radius 62]
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

import vdbflow
from vdbflow import HistoryWindow, SparseGrid, Transform


def ball_grid(radius: int, centre, seed: int) -> SparseGrid:
    r = np.arange(-radius, radius + 1, dtype=np.int64)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    ijk = ijk[np.sum(ijk**2, axis=1) <= radius**2] + np.asarray(centre, np.int64)
    vals = np.random.default_rng(seed).normal(size=(len(ijk), 3)).astype(np.float32)
    return SparseGrid.from_coords(ijk, vals, transform=Transform.uniform(0.1), name="vel")


def best(fn, repeat=5):
    t = np.inf
    out = None
    for _ in range(repeat):
        s = time.perf_counter()
        out = fn()
        t = min(t, time.perf_counter() - s)
    return out, t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=int, default=62, help="ball radius in voxels (62: ~1M voxels)")
    args = ap.parse_args(argv)
    a = ball_grid(args.radius, (0, 0, 0), 1)
    b = ball_grid(args.radius, (20, -12, 5), 2)  # overlaps most of a: the character moved a little
    print(
        f"grids: {a.active_voxel_count / 1e6:.2f}M and {b.active_voxel_count / 1e6:.2f}M active voxels "
        f"({a.leaf_count} / {b.leaf_count} leaves)"
    )
    with tempfile.TemporaryDirectory() as td:
        p = pathlib.Path(td) / "b.vdb"
        vdbflow.write_grids(p, [b])
        _, t_read = best(lambda: vdbflow.read_grid(p))
    w = HistoryWindow()
    s = w.start(a)
    merged, t_merge = best(lambda: w.merge(s, b))
    ws = HistoryWindow(shift=(3, 0, 0))  # shifted by a non-multiple of 8: voxels re-bucketed
    _, t_shift = best(lambda: ws.merge(s, b))
    wl = HistoryWindow(shift=(8, -16, 0))  # whole leaves: origins move
    _, t_leaf = best(lambda: wl.merge(s, b))
    print(f"merged window: {merged.grid.active_voxel_count / 1e6:.2f}M active voxels")
    print(f"read_grid (one grid, blosc)      : {t_read * 1e3:7.1f} ms")
    print(f"merge                            : {t_merge * 1e3:7.1f} ms  ({t_merge / t_read:.2f}x a read)")
    print(f"merge with a whole-leaf shift    : {t_leaf * 1e3:7.1f} ms  ({t_leaf / t_read:.2f}x a read)")
    print(f"merge with a 3-voxel shift       : {t_shift * 1e3:7.1f} ms  ({t_shift / t_read:.2f}x a read)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Reading and writing a blosc Vec3f grid of ~1.1M active voxels: vdbflow vs OpenVDB.

Builds a velocity band around a sphere (a surface band as the motion exporter
writes), saves it with blosc, then measures in this run:

* read: ``vdbflow.read_grid`` into a SparseGrid (and + ``coords()``/``values()``,
  target <= 1.5x) vs the C++ peer (``openvdb::io::File::readGrid`` + a walk copying every active
  voxel into flat arrays, benchmarks/peers/vdb_read_walk.cpp) and vs pyopenvdb
  (``read`` + iterating the active values); rounds alternate the C++ peer and
  vdbflow, each round's ratio compares the two under the same load, and the
  spread (min/median/max) over the rounds is printed;
* peak Python-heap memory of the read (tracemalloc) vs the size of the result;
* write: ``vdbflow.write_grids`` vs ``pyopenvdb.write`` (and the C++ peer's write).

    .venv/bin/python benchmarks/bench_vdb_io.py [--radius 105] [--repeat 5] [--rounds 5]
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
import tracemalloc

import numpy as np

from vdbflow import SparseGrid, Transform
from vdbflow.io.vdb import read_grid, write_grids

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _peer  # noqa: E402  (benchmarks/_peer.py)

PEER = _peer.BUILD / "vdb_read_walk"


def build_peer() -> pathlib.Path:
    return _peer.build_peer("vdb_read_walk")


def band_grid(radius: int, half_width: float = 4.0) -> SparseGrid:
    """Active voxels within ``half_width`` of a sphere, holding a swirling velocity."""
    r = np.arange(-radius - 5, radius + 6, dtype=np.int32)
    out_ijk, out_v = [], []
    for x in r:  # slab by slab, to stay small
        yz = np.stack(np.meshgrid(r, r, indexing="ij"), -1).reshape(-1, 2)
        d = np.sqrt(float(x) ** 2 + np.sum(yz.astype(np.float64) ** 2, axis=1))
        keep = np.abs(d - radius) < half_width
        ijk = np.column_stack([np.full(int(keep.sum()), x, np.int32), yz[keep]])
        p = ijk.astype(np.float64)
        v = np.column_stack([-p[:, 1], p[:, 0], 0.1 * p[:, 2]]) * 0.05
        out_ijk.append(ijk)
        out_v.append(v.astype(np.float32))
    ijk = np.concatenate(out_ijk)
    vel = np.concatenate(out_v)
    return SparseGrid.from_coords(
        ijk,
        vel,
        transform=Transform.uniform(0.02, (0.1, 0.2, 0.3)),
        name="vel",
        vector_type="contravariant relative",
        metadata={"vdbflow_time": 0.5},
    )


def best_of(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=int, default=105, help="sphere radius in voxels (105 -> ~1.1M voxels)")
    ap.add_argument("--repeat", type=int, default=5, help="timings per side per round (best taken)")
    ap.add_argument("--rounds", type=int, default=5, help="rounds alternating C++ and vdbflow")
    ap.add_argument("--skip-pyopenvdb-walk", action="store_true", help="skip the slow pyopenvdb iteration")
    args = ap.parse_args(argv)

    import pyopenvdb

    peer = build_peer()
    grid = band_grid(args.radius)
    n = grid.active_voxel_count
    with tempfile.TemporaryDirectory() as td:
        path = pathlib.Path(td) / "vel.vdb"
        write_grids(path, [grid], compression="blosc")
        print(f"grid: {n} active voxels in {grid.leaf_count} leaves; blosc file {path.stat().st_size / 2**20:.1f} MiB")

        # -- read: rounds alternating the C++ peer and vdbflow, so each ratio compares runs
        # made under the same load; each side takes its best of --repeat per round ---------
        cpp_t, rd_t, flat_t, part = [], [], [], {"read": [], "coords": [], "values": []}
        for _ in range(args.rounds):
            res = subprocess.run(
                [str(peer), "read", str(path), "vel", str(args.repeat)], check=True, capture_output=True, text=True
            )
            cpp = json.loads(res.stdout.strip().splitlines()[-1])
            assert cpp["voxels"] == n, (cpp, n)
            cpp_t.append(cpp["best_s"])
            g, t_read = best_of(lambda: read_grid(path, "vel"), args.repeat)
            rd_t.append(t_read)
            best = (np.inf, 0, 0, 0)
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                gg = read_grid(path, "vel")
                t1 = time.perf_counter()
                c = gg.coords()
                t2 = time.perf_counter()
                v = gg.values()
                t3 = time.perf_counter()
                best = min(best, (t3 - t0, t1 - t0, t2 - t1, t3 - t2))
            flat_t.append(best[0])
            for k, x in zip(("read", "coords", "values"), best[1:]):
                part[k].append(x)
            assert len(c) == n and np.array_equal(np.sort(v[:, 0]), np.sort(grid.values()[:, 0]))
        t_read = float(np.median(rd_t))
        ratio_read = np.array(rd_t) / np.array(cpp_t)
        ratio_flat = np.array(flat_t) / np.array(cpp_t)

        tracemalloc.start()
        g2 = read_grid(path, "vel")
        _cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        result = g2.leaf_values.nbytes + g2.leaf_masks.nbytes + g2.leaf_origins.nbytes + g2.tile_values.nbytes
        del g2

        if args.skip_pyopenvdb_walk:
            t_py = float("nan")
        else:

            def py_walk():
                pg = pyopenvdb.read(str(path), "vel")
                return [(it.min, it.value) for it in pg.citerOnValues()]

            items, t_py = best_of(py_walk, 1)
            assert len(items) == n

        # -- write ----------------------------------------------------------------------
        out = pathlib.Path(td) / "out.vdb"
        pg = pyopenvdb.read(str(path), "vel")
        _, t_wpy = best_of(lambda: pyopenvdb.write(str(out), grids=[pg]), args.repeat)
        _, t_wus = best_of(lambda: write_grids(out, [g], compression="blosc"), args.repeat)
        res = subprocess.run(
            [str(peer), "write", str(path), "vel", str(out), str(args.repeat)],
            check=True,
            capture_output=True,
            text=True,
        )
        cpp_w = json.loads(res.stdout.strip().splitlines()[-1])

    def spread(a, scale=1.0, fmt="{:.2f}"):
        a = np.asarray(a) * scale
        return "/".join(fmt.format(x) for x in (a.min(), np.median(a), a.max()))

    ms = dict(scale=1e3, fmt="{:.1f}")
    load = os.getloadavg()[0]
    print()
    print(
        f"{args.rounds} rounds, best of {args.repeat} per side per round; min/median/max over rounds;"
        f" load average {load:.1f} on {os.cpu_count()} cores"
    )
    print(f"read  C++ readGrid + walk to flat arrays : {spread(cpp_t, **ms):>20} ms")
    print(
        f"read  vdbflow read_grid -> SparseGrid    : {spread(rd_t, **ms):>20} ms   ratio to C++ "
        f"{spread(ratio_read)}x   (target <= 3x)"
    )
    print(
        f"read  vdbflow read_grid + coords/values  : {spread(flat_t, **ms):>20} ms   ratio to C++ "
        f"{spread(ratio_flat)}x   (target <= 1.5x)"
    )
    print(
        f"        of which read / coords / values  : {np.median(part['read']) * 1e3:.1f} / "
        f"{np.median(part['coords']) * 1e3:.1f} / {np.median(part['values']) * 1e3:.1f} ms (medians)"
    )
    print(
        f"read  pyopenvdb read + iterate           : {t_py * 1e3:8.1f} ms   vdbflow is {t_py / t_read:5.1f}x faster"
        f" (target >= 15x)"
    )
    print(
        f"peak  Python heap during read_grid       : {peak / 2**20:8.1f} MiB  result {result / 2**20:.1f} MiB"
        f"  ratio {peak / result:4.2f}"
    )
    print(f"write pyopenvdb.write                    : {t_wpy * 1e3:8.1f} ms")
    print(
        f"write vdbflow.write_grids                : {t_wus * 1e3:8.1f} ms   ratio to pyopenvdb {t_wus / t_wpy:5.2f}x"
        f"   (target <= 3x)"
    )
    print(f"write C++ io::File::write                : {cpp_w['best_s'] * 1e3:8.1f} ms")
    ok = (
        ratio_read.max() <= 3
        and ratio_flat.max() <= 1.5
        and (np.isnan(t_py) or t_py / t_read >= 15)
        and t_wus / t_wpy <= 3
    )
    print("\nall targets met" if ok else "\nsome targets missed")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Averaging dilation (vdbflow) against OpenVDB's C++ tools::dilateActiveValues(tree, k, NN_FACE).

    .venv/bin/python benchmarks/bench_dilate.py [--iterations 3] [--repeat 5]

OpenVDB only grows the topology; vdbflow also averages the active
6-neighbours into every new voxel, so it does strictly more work.  Both run on
the same voxels: a band of the demo bird (voxel size 0.25) and a spherical
shell of ~0.9 M voxels.  The active counts after dilation must agree.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import _peer  # noqa: E402  (benchmarks/_peer.py)

PEER = _peer.BUILD / "export_peer"


def build_peer() -> pathlib.Path:
    return _peer.build_peer("export_peer")


def bird_band(voxel_size: float):
    from vdbflow.app import scenes
    from vdbflow.export.rasterize import rasterize_band
    from vdbflow.export.voxels import VoxelTable

    p = scenes.bird_points(60.0) / voxel_size
    v = scenes.bird_velocities(60.0)
    t = VoxelTable()
    rasterize_band(t, p, v, scenes.bird_mesh().triangles, band=2.0)
    return t.coords(), t.vectors()


def shell(radius: float, band: float = 2.0):
    r = int(radius + band + 1)
    ax = np.arange(-r, r + 1)
    out = []
    for i in ax:  # slab by slab: never the whole cube at once
        j, k = np.meshgrid(ax, ax, indexing="ij")
        d = np.sqrt(i * i + j * j + k * k)
        m = np.abs(d - radius) <= band
        out.append(np.stack([np.full(m.sum(), i), j[m], k[m]], axis=1))
    ijk = np.concatenate(out).astype(np.int32)
    vals = np.random.default_rng(1).normal(size=(len(ijk), 3))
    return ijk, vals


def time_vdbflow(ijk, vals, iterations: int, repeat: int):
    from vdbflow.export.dilate import dilate
    from vdbflow.export.voxels import VoxelTable, find_or_insert, pack

    keys = pack(ijk)
    base = VoxelTable(len(keys) * (1 + iterations))
    for m, k in enumerate(keys):
        find_or_insert(base.slot_keys, base.slot_idx, base.bits, int(k), m)
    base.keys[: len(keys)] = keys
    base.values[: len(keys)] = vals
    base.n = len(keys)
    best = np.inf
    n = 0
    for _ in range(repeat + 1):  # the first run compiles / warms up
        t = VoxelTable(8)
        for name in ("bits", "capacity"):
            setattr(t, name, getattr(base, name))
        for name in ("slot_keys", "slot_idx", "keys", "values", "dist2", "gen"):
            setattr(t, name, getattr(base, name).copy())
        t.n = base.n
        s = time.perf_counter()
        n = dilate(t, iterations)
        best = min(best, time.perf_counter() - s)
    return best, n


def time_peer(ijk, iterations: int, repeat: int):
    with tempfile.TemporaryDirectory() as td:
        f = pathlib.Path(td) / "in.bin"
        with open(f, "wb") as fh:
            np.array([len(ijk), iterations, repeat], np.int32).tofile(fh)
            np.ascontiguousarray(ijk, np.int32).tofile(fh)
        out = subprocess.run([str(PEER), "dilate", str(f)], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    build_peer()
    cases = [("bird band, voxel 0.25", *bird_band(0.25)), ("shell r=120 voxels", *shell(120.0))]
    print(f"dilation, {args.iterations} iterations, NN_FACE; best of {args.repeat}")
    print(
        f"{'grid':24s} {'voxels in':>10s} {'out':>10s} {'vdbflow':>10s} {'openvdb 1t':>11s} "
        f"{'openvdb mt':>11s} {'ratio 1t':>9s}"
    )
    worst = 0.0
    for name, ijk, vals in cases:
        t_ours, n_ours = time_vdbflow(ijk, vals, args.iterations, args.repeat)
        peer = time_peer(ijk, args.iterations, args.repeat)
        if peer["active"] != n_ours:
            print(f"  MISMATCH: openvdb {peer['active']} active voxels, vdbflow {n_ours}", file=sys.stderr)
            return 1
        ratio = t_ours / peer["serial_s"]
        worst = max(worst, ratio)
        print(
            f"{name:24s} {len(ijk):10,d} {n_ours:10,d} {t_ours * 1e3:8.1f}ms {peer['serial_s'] * 1e3:9.1f}ms "
            f"{peer['threaded_s'] * 1e3:9.1f}ms {ratio:8.2f}x"
        )
    print(f"worst ratio vdbflow / openvdb single-threaded: {worst:.2f}x (aim: within 10x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Export throughput on the demo bird at the demo settings, peak memory, and the rasterization
against OpenVDB's C++ meshToUnsignedDistanceField on the same mesh.

    .venv/bin/python benchmarks/bench_export.py [--frames 144] [--voxel-size 0.5] [--substeps 10]

The whole export (positions, central differences, band rasterization with
nearest-surface velocities, averaging dilation, leaf atlas, blosc .vdb writing,
manifests) is timed end to end.  The peer builds only an unsigned distance
band (no velocity, no dilation, no file) with OpenVDB, single-threaded and
threaded; the ratio compares it with vdbflow's rasterization stage alone.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_dilate import PEER, build_peer  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_peer_mesh(points_is, tris, band, repeat=5):
    with tempfile.TemporaryDirectory() as td:
        f = pathlib.Path(td) / "in.bin"
        with open(f, "wb") as fh:
            np.array([len(points_is), len(tris), repeat], np.int32).tofile(fh)
            np.array([band], np.float32).tofile(fh)
            np.ascontiguousarray(points_is, np.float32).tofile(fh)
            np.ascontiguousarray(tris, np.int32).tofile(fh)
        out = subprocess.run([str(PEER), "mesh", str(f)], check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def main(argv=None) -> int:
    from vdbflow.app import scenes
    from vdbflow.export.rasterize import MeshTopology, rasterize_band
    from vdbflow.adapters.usd.stage import export_stage
    from vdbflow.export.voxels import VoxelTable

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=scenes.FRAMES)
    ap.add_argument("--voxel-size", type=float, default=scenes.DEMO_VOXEL_SIZE)
    ap.add_argument("--substeps", type=int, default=scenes.DEMO_SUBSTEPS)
    args = ap.parse_args(argv)
    build_peer()
    with tempfile.TemporaryDirectory() as td:
        scene = scenes.write_bird_scene(pathlib.Path(td) / "bird.usda", frames=args.frames)
        # warm the numba cache on a tiny export so compilation is not timed
        export_stage(
            scene,
            pathlib.Path(td) / "warm",
            voxel_size=args.voxel_size,
            substeps=2,
            frames=(1, 2),
            progress=False,
            write_usd=False,
        )
        base = peak_rss_mib()
        t0 = time.perf_counter()
        c0 = time.process_time()
        s = export_stage(
            scene, pathlib.Path(td) / "cache", voxel_size=args.voxel_size, substeps=args.substeps, progress=False
        )
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        peak = peak_rss_mib()
        t1 = time.perf_counter()
        s2 = export_stage(
            scene, pathlib.Path(td) / "cache", voxel_size=args.voxel_size, substeps=args.substeps, progress=False
        )
        resume = time.perf_counter() - t1
    print(f"demo bird: {args.frames} frames x {args.substeps} substeps, voxel size {args.voxel_size}, band 2")
    print(s.format())
    print(
        f"export                : {wall:7.2f} s  = {s.files / wall:6.1f} substeps/s "
        f"({wall / s.files * 1e3:.1f} ms per substep); CPU {cpu:.2f} s = {s.files / cpu:.1f} substeps/s "
        "(the machine is shared: CPU time is the load-independent figure)"
    )
    for k, v in s.stage_seconds.items():
        print(f"  {k:20s}: {v:7.2f} s  ({v / s.files * 1e3:5.2f} ms per substep)")
    print(f"re-run (all kept)     : {resume:7.2f} s  ({s2.kept} files validated)")
    print(f"peak RSS              : {peak:7.1f} MiB (before the export: {base:.1f} MiB)")
    # rasterization alone vs OpenVDB's unsigned distance band on the same mesh
    tc = 60.0
    pts = scenes.bird_points(tc) / args.voxel_size
    vel = scenes.bird_velocities(tc)
    tris = scenes.bird_mesh().triangles
    table = VoxelTable()
    topo = MeshTopology(tris)  # fixed per export, as in the writer
    best = np.inf
    for _ in range(6):
        table.clear()
        a = time.perf_counter()
        rasterize_band(table, pts, vel, tris, band=2.0, topology=topo)
        best = min(best, time.perf_counter() - a)
    peer = time_peer_mesh(pts, tris, 2.0)
    print(f"rasterize one substep : vdbflow {best * 1e3:6.2f} ms ({table.n:,} voxels, velocities, nearest wins)")
    print(
        f"  openvdb meshToUnsignedDistanceField band 2: {peer['serial_s'] * 1e3:6.2f} ms single-threaded, "
        f"{peer['threaded_s'] * 1e3:6.2f} ms threaded ({peer['active']:,} voxels)"
    )
    print(f"  ratio vdbflow / openvdb single-threaded: {best / peer['serial_s']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())

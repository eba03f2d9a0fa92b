"""`vdbflow advect`'s wall time on a small cache, as a user waits for it, against a peer source tree.

    .venv/bin/python benchmarks/bench_advect_cli.py [--peer-tree DIR] [--rounds 5] [--frames 24]

Exports a small cache (a quad moving and turning over ``--frames`` frames, 4 substeps, voxel 0.25)
and a key drawing of three strokes once, then runs ``vdbflow advect`` on it (dense samples and
refit, history window on, pre-rolled) in its own process, ``--rounds`` times for this tree and, given
``--peer-tree`` (another checkout of vdbflow, e.g. ``git worktree add /tmp/old main~3``), as many
times for that one, alternating.  Prints each run, the median of the paired ratios (this / peer,
robust to a shared machine's load) and the load average.  Both trees need their numba cache warm
(one untimed run each comes first).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parents[1]
CAMERA = "eye=0,2,30;target=0,0,0;focal=35;aperture=36x24"


def _scene(td: pathlib.Path, frames: int) -> None:
    sys.path.insert(0, str(HERE))
    from vdbflow import array_motion, export_motion

    quad = np.array([[-3, -2, 0], [3, -2, 0], [3, 2, 0], [-3, 2, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    codes = np.arange(1, frames + 1, dtype=float)
    pts = []
    for f in codes:
        a = 0.05 * (f - 1)
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        pts.append(quad @ rot.T + [0.25 * (f - 1), 0.05 * (f - 1), 0])
    motion = array_motion(codes, np.stack(pts), tris, fps=24.0, prim_names=["/quad"])
    export_motion(motion, td / "cache", voxel_size=0.25, substeps=4, progress=False)
    strokes = [
        {"name": f"s{i}", "points": [[30 + 10 * i + 6 * k, 40 + 4 * k + 3 * i] for k in range(7)]} for i in range(3)
    ]
    doc = {"schema": "vdbflow.strokes", "version": 1, "width": 128, "height": 96, "frame": 4, "strokes": strokes}
    (td / "key.json").write_text(json.dumps(doc))


def _run(tree: pathlib.Path, td: pathlib.Path, frames: int) -> float:
    cmd = [sys.executable, "-m", "vdbflow.cli", "advect", str(td / "cache"), "--keyframe", str(td / "key.json")]
    cmd += ["--camera", CAMERA, "--out", str(td / "r.npz"), "--window", "on", "--window-from", "1"]
    cmd += ["--fallback-depth", "30", "--frames", f"2-{frames}"]
    env = dict(os.environ, PYTHONPATH=str(tree))
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode:
        raise SystemExit(f"{tree}: vdbflow advect failed:\n{r.stderr}")
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer-tree", type=pathlib.Path, help="another vdbflow checkout to compare with")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--frames", type=int, default=24)
    args = ap.parse_args(argv)
    trees = [("this", HERE)] + ([("peer", args.peer_tree.resolve())] if args.peer_tree else [])
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_advect_cli.") as td:
        td = pathlib.Path(td)
        _scene(td, args.frames)
        for _, tree in trees:  # warm each tree's numba cache
            _run(tree, td, args.frames)
        times: dict[str, list[float]] = {name: [] for name, _ in trees}
        for i in range(args.rounds):
            for name, tree in trees if i % 2 == 0 else trees[::-1]:
                times[name].append(_run(tree, td, args.frames))
    load1 = os.getloadavg()[0]
    for name, ts in times.items():
        print(
            f"vdbflow advect ({name}): " + " ".join(f"{t:.2f}" for t in ts) + f" s, median {statistics.median(ts):.2f}"
        )
    if args.peer_tree:
        ratio = statistics.median(a / b for a, b in zip(times["this"], times["peer"]))
        print(f"this / peer, median of {args.rounds} paired runs: {ratio:.3f}")
    print(f"load average {load0:.1f} before, {load1:.1f} after, {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())

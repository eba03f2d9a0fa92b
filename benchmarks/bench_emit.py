"""Emitted strokes against the same strokes carried as dense samples: advect + refit time, same run.

.venv/bin/python benchmarks/bench_emit.py [--strokes 6] [--frames 24] [--rounds 3]

The scene is tests/_emit_scene.py's bobbing cube (a flapping emitter) over ``--frames`` frames, with
``--strokes`` contrails drawn from it; each round advects the key once with ``emit="attr"`` (each
stroke carries only its anchor and is made from its trail) and once with ``emit="none"`` (each
stroke carried as dense samples and refit), interleaved; the best of the rounds is compared.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from _emit_scene import CAM, bobbing_cache, contrail, keyframe  # noqa: E402

from vdbflow import advect_keyframe  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strokes", type=int, default=6, help="contrails in the key frame")
    ap.add_argument("--frames", type=int, default=24, help="frames of the cache (the key is frame 7)")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as td:
        cache = pathlib.Path(td) / "cache"
        bobbing_cache(cache, frames=(1, max(8, args.frames)))
        strokes = [contrail(f"c{i}", dx=-0.1 * i, trail=0.3) for i in range(args.strokes)]
        key = keyframe(pathlib.Path(td) / "key.json", strokes)
        advect_keyframe(cache, key, CAM)  # compile and warm the caches
        best = {"attr": float("inf"), "none": float("inf")}
        points = {}
        for _ in range(args.rounds):
            for emit in ("attr", "none"):
                t = time.perf_counter()
                res = advect_keyframe(cache, key, CAM, emit=emit)
                best[emit] = min(best[emit], time.perf_counter() - t)
                points[emit] = res.xyz_ws.shape[1]
    load = os.getloadavg()[0]
    print(f"{args.strokes} strokes, {len(res.times)} samples, load {load:.1f}")
    print(f"emitted (attr): {best['attr']:.3f} s, {points['attr']} points advected")
    print(f"carried (none): {best['none']:.3f} s, {points['none']} points advected")
    print(f"emitted / carried: {best['attr'] / best['none']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())

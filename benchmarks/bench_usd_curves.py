"""The USD strokes layer: ``--usd-curves basis`` (cubic Bézier BasisCurves within 0.5 px as Blender draws
them) against ``nurbs`` (the strokes' own NurbsCurves), write time, same run.

.venv/bin/python benchmarks/bench_usd_curves.py [--strokes 20] [--samples 120] [--width 1920] [--rounds 3]

The strokes are tests/test_usd_curves.py's rational circle and cubic, repeated, growing and moving over
``--samples`` samples, seen by its camera on a ``--width`` px render; each round writes the layer once
of each kind, interleaved; the best of the rounds is compared.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from tests.test_usd_curves import CAM, strokes  # noqa: E402

from vdbflow.adapters.usd.curves import write_usd_curves  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strokes", type=int, default=20)
    ap.add_argument("--samples", type=int, default=120)
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    base = [s.replace(name=f"s{i}") for i, s in enumerate(strokes() * ((args.strokes + 1) // 2))][: args.strokes]
    frames = [
        (f / 24.0, [s.with_points(s.points * (1 + 0.01 * f) + [0.02 * f, 0, 0]) for s in base])
        for f in range(args.samples)
    ]
    best = {"nurbs": float("inf"), "basis": float("inf")}
    with tempfile.TemporaryDirectory() as td:
        for _ in range(args.rounds):
            for kind in best:
                t = time.perf_counter()
                write_usd_curves(
                    pathlib.Path(td) / f"{kind}.usda", frames, fps=24, camera=CAM, image_width=args.width, kind=kind
                )
                best[kind] = min(best[kind], time.perf_counter() - t)
    print(f"{args.strokes} strokes, {args.samples} samples, {args.width} px, load {os.getloadavg()[0]:.1f}")
    for kind, t in best.items():
        print(f"{kind}: {t:.2f} s")
    print(f"basis / nurbs: {best['basis'] / best['nurbs']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Width, opacity and colour along strokes (``StrokeStyle.profile``, ``color_profile``) against uniform
strokes: render time, same run.

    .venv/bin/python benchmarks/bench_profile_render.py [--strokes 12] [--size 1920x1080] [--rounds 5]

The same ``--strokes`` wavy curves (each about half the frame wide) are drawn once with uniform
styles (skia's stroker, the code before profiles) and once with a profile that tapers their width
and fades their opacity (one fill of discs and trapezoids and an opacity strip in a layer:
:mod:`vdbflow.draw.render`), once with a profile of width only (no layer), and once with width,
opacity and a colour along them (the strip carries colour too, drawn in the outline's place); each round renders
the frame (display list and raster) in each way, interleaved; the best of the rounds is compared.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from vdbflow.core.camera import Camera
from vdbflow.core.strokes import Stroke, StrokeStyle
from vdbflow.draw.render import render_frame


def strokes(n: int, w: int, h: int, cam) -> list:
    out = []
    for i in range(n):
        x = np.linspace(0.2 * w, 0.7 * w, 9)
        y = (0.1 + 0.8 * i / max(n - 1, 1)) * h + 0.05 * h * np.sin(np.arange(9) + i)
        pts = cam.pixel_to_world(np.c_[x, y], np.full(9, 20.0), w, h)
        st = StrokeStyle(color=(1, 0.5 * (i % 2), 0), opacity=0.9, width=8, canvas_width=w)
        out.append(Stroke(pts, degree=3, style=st, name=f"s{i}"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strokes", type=int, default=12)
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=36 * h / w)
    plain = strokes(args.strokes, w, h, cam)

    def with_profile(nodes, colors=None):
        return [
            dataclasses.replace(s, style=dataclasses.replace(s.style, profile=nodes, color_profile=colors))
            for s in plain
        ]

    ways = {
        "uniform": plain,
        "width and opacity": with_profile(((0.0, 1.0, 1.0), (1.0, 0.1, 0.2))),
        "width only": with_profile(((0.0, 1.0, 1.0), (1.0, 0.1, 1.0))),
        "with colour": with_profile(((0.0, 1.0, 1.0), (1.0, 0.1, 0.2)), ((0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 1.0))),
    }
    for ss in ways.values():
        render_frame(ss, cam, w, h)  # warm
    best = {k: float("inf") for k in ways}
    for _ in range(args.rounds):
        for k, ss in ways.items():
            t0 = time.perf_counter()
            render_frame(ss, cam, w, h)
            best[k] = min(best[k], time.perf_counter() - t0)
    print(f"{args.strokes} strokes at {w} x {h}, best of {args.rounds} (load average {os.getloadavg()[0]:.1f}):")
    for k, v in best.items():
        print(f"  {k:<18} {1000 * v:8.1f} ms  {v / best['uniform']:5.2f}x uniform")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Occlusion by the stage's meshes against occlusion by the motion field's voxels, on a demo's output.

    .venv/bin/python benchmarks/bench_occlusion.py [--demo DIR] [--frames 1:144] [--rounds 1]

``DIR`` is what ``vdbflow demo --out DIR`` wrote (its ``result.npz``, ``cache/`` and ``scene/*.usd*``;
the wasp's ``wasp.usdc``); by default ``benchmarks/build/occlusion_demo``, where the quick demo
(``vdbflow demo --quick``) is run first if it is not there.  The figures quoted in
docs/rendering.md are the full flap demo's (``--demo`` a ``vdbflow demo`` output).
At every whole frame, the strokes are drawn as ``vdbflow render --occlude`` draws them, once hidden by
the voxels (``AdvectResult.occluders``: the grid nearest the frame, its halo eroded) and once by the
stage's meshes (:func:`vdbflow.app.render.stage_occluders`: their z-buffer at the frame, tolerance 2
voxels), in the same run, alternating.  It prints

* the time a frame's occluder costs each way (making it: reading and eroding the grid / posing and
  rasterizing the meshes; and testing every stroke sample against it), the best of ``--rounds``;
* per emitted stroke, the hidden length (pixels, along the drawn curve) of the run of samples hidden
  from its anchor on -- the trail starting short of the tip that emits it -- mean and worst over the
  frames, and the frames where it is more than 2 px; and the total hidden length.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

from vdbflow.app.render import occlusion_tolerance, stage_occluders
from vdbflow.draw.lift import DepthOccluder, depth_occluded, occluded, occluding_voxels
from vdbflow.draw.render import sample_stroke
from vdbflow.io.result import load_result


def hidden_lengths(u, px, hidden, anchor_at_start: bool) -> tuple[float, float]:
    """(length of the hidden run touching the anchor's end, total hidden length), pixels."""
    seg = np.hypot(*np.diff(px, axis=0).T)
    seg = np.where(np.isfinite(seg), seg, 0.0)
    both = hidden[:-1] & hidden[1:]
    total = float(seg[both].sum())
    h = hidden if anchor_at_start else hidden[::-1]
    s = seg if anchor_at_start else seg[::-1]
    n = int(np.argmin(h)) if not h.all() else len(h)
    return float(s[: max(n - 1, 0)].sum()), total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", default=None)
    ap.add_argument("--stage", default=None, help="the stage (default: DIR/scene/*.usd* or DIR/*.usd*)")
    ap.add_argument("--frames", default=None, help="first:last (default: all)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--depth-tolerance", type=float, default=None, help="world units (default: 2 voxel edges)")
    args = ap.parse_args(argv)
    if args.demo is None:
        args.demo = os.path.join(os.path.dirname(os.path.abspath(__file__)), "build", "occlusion_demo")
        if not os.path.exists(os.path.join(args.demo, "result.npz")):
            from vdbflow.cli import main as vdbflow

            print(f"the quick demo into {args.demo} first", flush=True)
            if vdbflow(["demo", "--quick", "--out", args.demo, "--quiet"]):
                return 1
    res = load_result(os.path.join(args.demo, "result.npz"))
    stages = [args.stage] if args.stage else sorted(glob.glob(os.path.join(args.demo, "scene", "*.usd*")))
    stages = stages or sorted(glob.glob(os.path.join(args.demo, "*.usd*")))
    if not stages:
        print(f"{args.demo}: no scene/*.usd*", file=sys.stderr)
        return 1
    w, h = (int(round(v)) for v in res.image_size)
    tol = occlusion_tolerance(res, tolerance=args.depth_tolerance)
    frames = res.frame_list()
    if args.frames:
        a, b = (float(x) for x in args.frames.split(":"))
        frames = [f for f in frames if a <= f[0] <= b]
    emitted = [(j, s.emission.end == "start") for j, s in enumerate(res.strokes) if s.emission is not None]
    ways = ("voxels", "meshes")
    cost = {k: [] for k in ways}
    near = {k: np.zeros((len(frames), len(emitted))) for k in ways}
    total = {k: 0.0 for k in ways}
    for r in range(args.rounds):
        vox = res.occluders()
        mesh = stage_occluders(stages[0], res.camera, w, h, tolerance=tol)
        for fi, (_frame, t, strokes) in enumerate(frames):
            cam = res.camera.at(t)
            sampled = [sample_stroke(s, cam, w, h, tolerance=0.25) for s in strokes]
            for way in ways if (fi + r) % 2 == 0 else ways[::-1]:
                t0 = time.perf_counter()
                if way == "voxels":
                    act = occluding_voxels(vox(t))
                    hid = [occluded(act, cam, s.evaluate(u)) for s, (u, _, _) in zip(strokes, sampled)]
                else:
                    occ = mesh(t)
                    assert isinstance(occ, DepthOccluder)
                    hid = [depth_occluded(occ, px, z, w, h) for u, px, z in sampled]
                dt = time.perf_counter() - t0
                if r == 0:
                    cost[way].append(dt)
                else:
                    cost[way][fi] = min(cost[way][fi], dt)
                if r:
                    continue
                for k, (j, at_start) in enumerate(emitted):
                    u, px, _ = sampled[j]
                    run, tot = hidden_lengths(u, px, hid[j], at_start)
                    near[way][fi, k] = run
                for (u, px, _), hd in zip(sampled, hid):
                    total[way] += hidden_lengths(u, px, hd, True)[1]
    print(
        f"{args.demo}: {len(frames)} frames at {w} x {h}, depth tolerance {tol:g} world units, load {os.getloadavg()[0]:.1f}"
    )
    for way in ways:
        c = np.array(cost[way])
        print(f"  {way:7s} occluder + test: {1e3 * np.median(c):7.1f} ms a frame (median; total {c.sum():.2f} s)")
    for k, (j, _) in enumerate(emitted):
        name = res.strokes[j].name
        for way in ways:
            x = near[way][:, k]
            print(
                f"  {name:18s} {way:7s} hidden beside its anchor: mean {x.mean():5.1f} px, worst {x.max():5.1f} px "
                f"(frame {frames[int(np.argmax(x))][0]:g}), > 2 px in {int((x > 2).sum())} of {len(x)} frames"
            )
    for way in ways:
        print(f"  all strokes {way:7s} hidden length over the clip: {total[way]:.0f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())

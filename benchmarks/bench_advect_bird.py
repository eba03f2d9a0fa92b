"""The thesis's Table 7.1 on the demo bird: advect a tail vertex through the exported cache.

A point is seeded at the vertex on the back edge of the bird's tail at frame 1
and advected for 125 frames x 10 substeps (1250 substeps) through the velocity
cache that vdbflow's exporter writes from the analytic motion; at every
substep it is compared with where the vertex really is.  Writes the
error-over-time plot and a table of the final positions to --out, and prints
the maximum deviation as a percentage of the bird's motion bounding box (the
thesis reports 1.42 units in 200, 0.71%; the target here is 0.07%, the moonshot
0.02% through the demo's own 0.5 cache).

``--breakdown`` finds where the error comes from: it repeats the run with one
term of the exported field changed at a time -- the integrator (4 RK4 steps per
substep), time (20 substeps per frame: half the central-difference interval and
of the linear interpolation in time between grids), the band (3 voxels instead
of 2, so trilinear stencils near the surface never reach the halo's averages),
and what a band voxel holds (``extension``: the closest surface point's
velocity, or that extended by the surface's velocity gradient) -- and prints
each variant's deviation, export time and cache size.

    .venv/bin/python benchmarks/bench_advect_bird.py [--voxel-size 0.5] [--shot glide|banking|all]
        [--extension linear|nearest] [--breakdown [--breakdown-frames 125]] [--out benchmarks/out/bird]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np

from vdbflow import MotionSequence, advect_sequence

from vdbflow.app import scenes
from vdbflow import export_motion

HERE = pathlib.Path(__file__).resolve().parent
FRAMES = 125
SUBSTEPS = 10
TARGET_PCT = 0.07
MOONSHOT_PCT = 0.02
#: --breakdown: (label, export options, steps per substep), the first is the reference
VARIANTS = (
    ("nearest (closest-point velocity), RK4 1 step/substep", dict(extension="nearest"), 1),
    ("  integrator: RK4 4 steps/substep", dict(extension="nearest"), 4),
    ("  time: 20 substeps/frame", dict(extension="nearest", substeps=20), 1),
    ("  band: 3 voxels (stencils off the halo)", dict(extension="nearest", band=3.0), 1),
    ("linear (closest point + velocity gradient)", dict(extension="linear"), 1),
    ("  integrator: RK4 4 steps/substep", dict(extension="linear"), 4),
    ("  time: 20 substeps/frame", dict(extension="linear", substeps=20), 1),
    ("  band: 3 voxels", dict(extension="linear", band=3.0), 1),
)


def run(
    cache: pathlib.Path,
    voxel_size: float,
    *,
    frames: int = FRAMES,
    substeps: int = SUBSTEPS,
    steps_per_substep: int = 1,
    progress: bool = False,
    shot: str = scenes.DEFAULT_SHOT,
    **export_options,
) -> dict:
    first = scenes.FIRST_FRAME
    last = first + frames  # the substep after the last advected one lives in frame first + frames
    motion, pts = scenes.bird_motion(first, last + 1, substeps, shot)
    t = time.perf_counter()
    export_motion(
        motion,
        cache,
        voxel_size=voxel_size,
        substeps=substeps,
        frames=(first, last),
        progress=progress,
        write_usd=False,
        resume=True,
        **export_options,
    )
    t_export = time.perf_counter() - t
    seq = MotionSequence.open(cache)
    n_sub = frames * substeps
    t0, t1 = seq.times[0], seq.times[n_sub]
    tv = scenes.bird_mesh().tail_vertex
    p0 = scenes.bird_points(t0 * scenes.FPS, shot)[tv][None]
    t = time.perf_counter()
    tj = advect_sequence(seq, p0, t0, t1, steps_per_substep=steps_per_substep, progress=progress)
    t_adv = time.perf_counter() - t
    truth = np.array([scenes.bird_points(x * scenes.FPS, shot)[tv] for x in tj.times])
    err = np.linalg.norm(tj.xyz_ws[:, 0] - truth, axis=1)
    box = pts[: n_sub + 1].reshape(-1, 3)
    extent = box.max(axis=0) - box.min(axis=0)
    mib = sum(f.stat().st_size for f in pathlib.Path(cache).rglob("*.vdb")) / 2**20
    return dict(
        times=tj.times,
        frames=tj.times * scenes.FPS,
        err=err,
        advected=tj.xyz_ws[:, 0],
        truth=truth,
        extent=extent,
        pct=100 * err.max() / extent.max(),
        t_export=t_export,
        t_adv=t_adv,
        inside=tj.inside[:, 0],
        steps=len(tj.times) - 1,
        mib=mib,
        shot=shot,
        extension=export_options.get("extension", "nearest"),
    )


def write_outputs(res: dict, out: pathlib.Path, voxel_size: float) -> tuple[pathlib.Path, pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=120)
    ax.plot(res["frames"], res["err"], lw=1.2, label="|advected - vertex|")
    ax.axhline(
        res["extent"].max() * TARGET_PCT / 100,
        color="tab:red",
        ls="--",
        lw=1,
        label=f"target {TARGET_PCT}% of the motion box",
    )
    ax.set_xlabel("frame")
    ax.set_ylabel("deviation (world units)")
    ax.set_title(
        f"Tail vertex, {res['shot']} shot, through the exported cache (H = {voxel_size}, "
        f"{res['extension']}, RK4, {res['steps']} substeps)",
        fontsize=9,
    )
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    png = out / f"table71_error_{res['shot']}.png"
    tmp = png.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(png)
    a, v = res["advected"][-1], res["truth"][-1]
    lines = [
        f"# Table 7.1 (demo bird, {res['shot']} shot, extension {res['extension']}): final positions after "
        f"{res['steps']} substeps ({res['steps'] // SUBSTEPS} frames x {SUBSTEPS})",
        "",
        "| | x | y | z |",
        "|---|---:|---:|---:|",
        f"| tail vertex | {v[0]:.4f} | {v[1]:.4f} | {v[2]:.4f} |",
        f"| advected point | {a[0]:.4f} | {a[1]:.4f} | {a[2]:.4f} |",
        f"| difference | {a[0] - v[0]:.4f} | {a[1] - v[1]:.4f} | {a[2] - v[2]:.4f} |",
        "",
        f"motion bounding box: {' x '.join(f'{e:.1f}' for e in res['extent'])} units",
        f"maximum deviation: {res['err'].max():.4f} units at frame {res['frames'][np.argmax(res['err'])]:.1f} "
        f"= {res['pct']:.3f}% of the box's longest side (thesis: 1.42 in 200 = 0.71%; target {TARGET_PCT}%)",
        f"final deviation: {res['err'][-1]:.4f} units",
        f"voxel size {voxel_size}; export {res['t_export']:.1f} s ({res['mib']:.0f} MiB), "
        f"advection {res['t_adv']:.2f} s",
    ]
    md = out / f"table71_{res['shot']}.md"
    tmp = md.with_suffix(".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(md)
    return png, md


def breakdown(out: pathlib.Path, voxel_size: float, shot: str, frames: int) -> list[dict]:
    """Run every :data:`VARIANTS` entry (one export each, kept in ``out`` for re-runs) and print the table."""
    rows = []
    print(
        f"\nbreakdown, {shot} shot, H = {voxel_size:g}, {frames} frames "
        f"(load average {os.getloadavg()[0]:.1f}: export times are noisy)"
    )
    print(f"{'variant':56s} {'max dev %':>9s} {'vs ref':>7s} {'export s':>9s} {'MiB':>6s}")
    for label, opts, steps in VARIANTS:
        opts = dict(opts)
        substeps = opts.pop("substeps", SUBSTEPS)
        tag = "_".join(f"{k}{v}" for k, v in sorted(opts.items())) + f"_s{substeps}"
        res = run(
            out / f"cache_{shot}_H{voxel_size:g}_{tag}_f{frames}",
            voxel_size,
            frames=frames,
            substeps=substeps,
            steps_per_substep=steps,
            shot=shot,
            **opts,
        )
        rows.append(dict(label=label, **{k: res[k] for k in ("pct", "t_export", "mib", "t_adv")}))
        print(
            f"{label:56s} {res['pct']:9.4f} {res['pct'] / rows[0]['pct']:6.2f}x {res['t_export']:9.1f} "
            f"{res['mib']:6.0f}",
            flush=True,
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxel-size", type=float, default=scenes.DEMO_VOXEL_SIZE)
    ap.add_argument("--shot", default="all", help=f"one of {', '.join(scenes.SHOTS)}, or all (default)")
    ap.add_argument("--extension", default="linear", choices=("linear", "nearest"))
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out" / "bird")
    ap.add_argument("--steps-per-substep", type=int, default=1)
    ap.add_argument("--breakdown", action="store_true", help="also run the error breakdown (8 exports a shot)")
    ap.add_argument("--breakdown-frames", type=int, default=FRAMES)
    args = ap.parse_args(argv)
    shots = list(scenes.SHOTS) if args.shot == "all" else [args.shot]
    ok = True
    for shot in shots:
        cache = args.out / f"cache_{shot}_H{args.voxel_size:g}_{args.extension}"
        res = run(
            cache,
            args.voxel_size,
            steps_per_substep=args.steps_per_substep,
            progress=sys.stderr.isatty(),
            shot=shot,
            extension=args.extension,
        )
        png, md = write_outputs(res, args.out, args.voxel_size)
        print(md.read_text())
        print(f"plot: {png}")
        good = res["pct"] <= TARGET_PCT
        ok = ok and good
        print(
            "PASS" if good else "ABOVE TARGET",
            f"({res['pct']:.4f}% vs {TARGET_PCT}%; moonshot {MOONSHOT_PCT}%:"
            f" {'met' if res['pct'] <= MOONSHOT_PCT else 'not met'})\n",
        )
        if args.breakdown:
            breakdown(args.out, args.voxel_size, shot, args.breakdown_frames)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

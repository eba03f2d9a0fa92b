"""``vdbflow demo``: the whole pipeline on the embedded bird scene, with a report."""

from __future__ import annotations

import argparse

#: ``vdbflow demo --quick``: few frames, coarse voxels, small images (what the wheel test runs)
QUICK = dict(
    frames=6,
    preroll=2,
    substeps=2,
    voxel_size=1.0,
    width=320,
    height=180,
    accuracy_substeps=8,
    accuracy_voxel_size=0.5,
    contact_every=2,
)

HELP = "run the end-to-end demo on the embedded bird scene (scene, export, advect, render, report)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ...app.demo import DemoSettings

    d = DemoSettings()
    p.add_argument("--out", default="demo_out", metavar="DIR", help="output folder (default demo_out)")
    p.add_argument(
        "--character",
        choices=("bird", "wasp"),
        default="bird",
        help="bird: the embedded procedural bird (default); wasp: the Quaternius glTF wasp, "
        "contrails from its wing tips (uses --out, --frames, --substeps, --size, --quiet)",
    )
    p.add_argument(
        "--shot",
        choices=("flap", "glide", "banking"),
        default=d.shot,
        help=f"the scene's shot: a hard-flapping flight with a translating camera, a gentle one, or a "
        f"banked dive with a rotating camera (default {d.shot})",
    )
    p.add_argument(
        "--keyframe",
        metavar="KEY.svg",
        help="key-frame drawing (default the shot's: data/bird_contrails_flap.svg, data/bird_contrails.svg, "
        "data/bird_contrails_banking.svg)",
    )
    p.add_argument("--frames", type=int, default=d.frames, metavar="N", help=f"frames of the clip (default {d.frames})")
    p.add_argument(
        "--substeps", type=int, default=d.substeps, metavar="N", help=f"substeps per frame (default {d.substeps})"
    )
    p.add_argument(
        "--voxel-size",
        type=float,
        default=d.voxel_size,
        metavar="H",
        help=f"voxel edge in world units (default {d.voxel_size:g})",
    )
    p.add_argument(
        "--size",
        default=f"{d.width}x{d.height}",
        metavar="WxH",
        help=f"frame size in pixels (default {d.width}x{d.height})",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a short demo in about a minute: 6 frames, coarse voxels, small images (overrides the sizes)",
    )
    p.add_argument(
        "--accuracy-substeps",
        type=int,
        default=d.accuracy_substeps,
        metavar="N",
        help=f"substeps of the vertex-tracking test (default {d.accuracy_substeps})",
    )
    from . import add_dask

    add_dask(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", help="print nothing, no progress bars")
    g.add_argument("-v", "--verbose", action="store_true", help="print more detail")


def run(args) -> int:
    from ...app.demo import DemoSettings, run_demo
    from ...core.errors import VdbflowError

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise VdbflowError(f"--size must be WIDTHxHEIGHT, e.g. 960x540, got {args.size!r}") from None
    if args.character == "wasp":
        return _run_wasp(args, w, h)
    if args.quick:
        st = DemoSettings(**QUICK, shot=args.shot)
    else:
        st = DemoSettings(
            frames=args.frames,
            substeps=args.substeps,
            voxel_size=args.voxel_size,
            width=w,
            height=h,
            accuracy_substeps=args.accuracy_substeps,
            shot=args.shot,
        )
    summary = run_demo(
        args.out,
        settings=st,
        keyframe=args.keyframe,
        quiet=args.quiet,
        verbose=args.verbose,
        workers=args.workers,
        scheduler=args.scheduler,
    )
    if not args.quiet:
        print(summary["report"])
    return 0


def _run_wasp(args, w: int, h: int) -> int:
    from ...app.wasp import WaspSettings, run_wasp_demo

    d = WaspSettings()
    frames = min(args.frames, d.frames)
    st = WaspSettings(frames=frames, substeps=args.substeps, width=w, height=h, key_frame=min(d.key_frame, frames - 1))
    summary = run_wasp_demo(args.out, settings=st, quiet=args.quiet)
    if not args.quiet:
        print(summary["report"])
    return 0

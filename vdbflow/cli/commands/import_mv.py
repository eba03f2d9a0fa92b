"""``vdbflow import-mv``: screen-space motion-vector EXRs -> a one-layer motion cache (the 2D path)."""

from __future__ import annotations

import argparse

from . import FRAMES_HELP, frames

HELP = "turn screen-space motion-vector EXRs into a one-layer 2D motion cache (the 2D path, for comparison)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "pattern",
        metavar="PATTERN",
        help="motion-vector images, with a frame placeholder: mv.%%04d.exr, mv.####.exr or mv.$F4.exr",
    )
    p.add_argument("--out", required=True, metavar="CACHE", help="cache folder to write")
    p.add_argument("--fps", type=float, default=24.0, help="frames per second (default 24)")
    p.add_argument(
        "--frames",
        type=frames,
        metavar="SPEC",
        help=f"frame range, inclusive, no holes ({FRAMES_HELP}; default: every file)",
    )
    p.add_argument(
        "--channels",
        metavar="X,Y",
        help="the two motion channels (default: motion.x/y, motionvector.x/y, mv.x/y, vel.x/y, x/y or R/G)",
    )
    p.add_argument(
        "--scale", type=float, default=1.0, help="multiplier turning stored values into pixels per frame (default 1)"
    )
    p.add_argument("--y-down", action="store_true", help="stored y motion is positive downwards")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from ...core.errors import UsageError
    from ...adapters.motion_vectors import import_motion_vectors

    channels = None
    if args.channels:
        channels = [c.strip() for c in args.channels.split(",")]
        if len(channels) != 2 or not all(channels):
            raise UsageError(f"--channels needs two names, e.g. R,G; got {args.channels!r}")
    span = None
    if args.frames is not None:
        runs = args.frames.runs()
        if len(runs) != 1:
            raise UsageError(f"--frames {args.frames.text}: import-mv reads one continuous range of frames")
        span = runs[0]
    man = import_motion_vectors(
        args.pattern,
        args.out,
        fps=args.fps,
        frames=span,
        channels=channels,
        scale=args.scale,
        y_down=args.y_down,
        progress=not args.quiet,
    )
    w, h = man.extra["image_size"]
    print(
        f"wrote {len(man.samples)} one-layer grids ({w} x {h} pixels, frames {man.frames[0]}..{man.frames[1]}) "
        f"to {man.cache_dir}"
    )
    return 0

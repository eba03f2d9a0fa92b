"""``vdbflow index``: write a motion cache manifest for an existing VDB sequence."""

from __future__ import annotations

from . import add_stage_metrics

HELP = "write motion.json / motion.usda for an existing VDB velocity sequence (Houdini, pyro/FLIP, mantaflow)"


def add_arguments(p) -> None:
    p.add_argument(
        "pattern",
        metavar="PATTERN",
        help="the files, with one frame token: $F4 / $F, $FF (fractional frames), $SF (simulation "
        "frames), %%04d or ####; quote it for the shell",
    )
    p.add_argument("--fps", type=float, required=True, metavar="F", help="frames per second of the sequence")
    p.add_argument(
        "--substeps",
        type=int,
        default=1,
        metavar="N",
        help="samples per frame (default 1); $SF counts one number a substep",
    )
    p.add_argument(
        "--grid",
        metavar="NAME",
        help="velocity grid (default vel, velocity or v; vel.x/.y/.z scalar grids count as one vector)",
    )
    p.add_argument(
        "--out",
        metavar="CACHE",
        help="cache folder for the manifests (default: the files' folder; elsewhere, e.g. when that folder is "
        "read-only, the manifests name the files by relative paths through ..)",
    )
    p.add_argument(
        "--resample",
        action="store_true",
        help="accept files whose transform is not a whole-voxel shift of the first (resampled on read)",
    )
    p.add_argument("--no-usd", action="store_true", help="write motion.json only, not motion.usda")
    add_stage_metrics(p, default="1 and Y")


def run(args) -> int:
    from ...app.index import index_sequence

    man = index_sequence(
        args.pattern,
        args.out,
        fps=args.fps,
        substeps=args.substeps,
        grid=args.grid,
        resample=args.resample,
        write_usd=not args.no_usd,
        meters_per_unit=1.0 if args.meters_per_unit is None else args.meters_per_unit,
        up_axis=args.up_axis or "Y",
    )
    how = ", resampled on read" if man.extra.get("resample") else ""
    print(
        f"indexed {len(man.samples)} files of grid {man.grid!r}, frames {man.frames[0]}-{man.frames[1]} at "
        f"{man.fps:g} fps, {man.transform.describe()}{how}: {man.cache_dir / 'motion.json'}"
    )
    return 0

"""``vdbflow export``: write a motion cache from the animated meshes of a USD stage."""

from __future__ import annotations

import argparse

from ...core.errors import ExportError, VdbflowError
from ...core.limits import MAX_EXPORT_BYTES, MAX_EXPORT_FILES, parse_size
from . import FRAMES_HELP, add_dask, add_progress, frames, progress_of

HELP = "export the motion of animated USD meshes as a sparse velocity cache (one .vdb per substep)"


def _origin(text: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got {text!r}")
    return v


def _bytes(text: str) -> int:
    try:
        return parse_size(text, "--max-bytes")
    except VdbflowError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", metavar="SCENE.usd", help="USD stage with animated Mesh / PointBased prims")
    p.add_argument("--out", required=True, metavar="CACHE", help="cache folder (created; re-running resumes)")
    p.add_argument("--voxel-size", type=float, required=True, metavar="H", help="voxel edge in world units")
    p.add_argument("--substeps", type=int, default=10, metavar="N", help="substeps per frame (default 10)")
    p.add_argument(
        "--frames",
        type=frames,
        metavar="SPEC",
        help=f"frames to export ({FRAMES_HELP}; default: all). Chunks exported into one folder, in "
        "any order or at once, merge into one manifest",
    )
    p.add_argument(
        "--prims",
        metavar="PATTERNS",
        help="comma-separated prim path patterns (fnmatch; a pattern selects its descendants); "
        "default: every animated point-based prim",
    )
    p.add_argument(
        "--band",
        type=float,
        default=2.0,
        metavar="VOXELS",
        help="band radius around the surfaces in voxels (default 2)",
    )
    p.add_argument("--interior", action="store_true", help="also fill the inside of closed meshes")
    p.add_argument(
        "--extension",
        choices=("nearest", "linear"),
        default="nearest",
        help="what a band voxel holds: its closest surface point's velocity (nearest, default) or "
        "that extended by the surface's velocity gradient to the voxel centre (linear: more "
        "accurate advection at a coarse voxel size)",
    )
    p.add_argument(
        "--dilation", type=int, metavar="K", help="dilation iterations (default per substep: 1 + ceil(max|v| dt / H))"
    )
    p.add_argument(
        "--origin",
        type=_origin,
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="world position of voxel (0,0,0) (default 0,0,0; write --origin=-1,0,0 for negatives)",
    )
    p.add_argument("--camera-relative", metavar="CAMERA_PRIM", help="store velocities relative to this (moving) camera")
    p.add_argument(
        "--compression",
        choices=("blosc", "zip", "none"),
        default="blosc",
        help="block compression of the .vdb files (default blosc)",
    )
    p.add_argument("--no-resume", action="store_true", help="rewrite every file even if a valid one exists")
    p.add_argument(
        "--verify",
        action="store_true",
        help="when resuming, decode every existing file completely (default: check its header)",
    )
    p.add_argument("--no-usd", action="store_true", help="write motion.json only, not motion.usda")
    p.add_argument(
        "--max-files",
        type=int,
        metavar="N",
        help=f"refuse to plan more substep files than this (default {MAX_EXPORT_FILES:,})",
    )
    p.add_argument(
        "--max-bytes",
        type=_bytes,
        metavar="SIZE",
        help=f"refuse to plan more bytes than this, estimated uncompressed "
        f"(default {MAX_EXPORT_BYTES >> 30}G; K/M/G/T suffixes)",
    )
    p.add_argument(
        "--dcc-sequence",
        action="store_true",
        help="also write dcc/vel.FFFF.vdb (each frame's first substep, hard-linked) and motion_dcc.usda "
        "at integer time codes, which DCCs play (see `vdbflow dcc-sequence`)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress report (--progress none)")
    add_progress(p)
    add_dask(p)


def run(args) -> int:
    from ...app.distributed import export_stage

    prims = [x for x in args.prims.split(",") if x.strip()] if args.prims else None
    if args.prims is not None and not prims:
        raise ExportError("--prims needs at least one pattern")
    summary = export_stage(
        args.scene,
        args.out,
        prims=prims,
        camera_relative=args.camera_relative,
        voxel_size=args.voxel_size,
        substeps=args.substeps,
        frames=args.frames,
        band=args.band,
        interior=args.interior,
        dilation=args.dilation,
        origin=args.origin,
        resume=not args.no_resume,
        verify=args.verify,
        progress=progress_of(args),
        compression=args.compression,
        write_usd=not args.no_usd,
        workers=args.workers,
        scheduler=args.scheduler,
        extension=args.extension,
        max_files=args.max_files,
        max_bytes=args.max_bytes,
    )
    print(summary.format())
    if args.dcc_sequence:
        from ...app.dcc import DCC_DIR, write_dcc_sequence

        man, _ = write_dcc_sequence(args.out, write_usd=not args.no_usd)
        print(f"{len(man.samples)} whole-frame files for DCCs in {man.cache_dir / DCC_DIR}")
    return 0

"""``vdbflow render``: draw an advection result as PNG/EXR/SVG frames, a USD curves layer and previews."""

from __future__ import annotations

import argparse

from . import FRAMES_HELP, add_dask, add_depth_tolerance, add_progress, add_stage_metrics, frames, progress_of

HELP = "render an advection result (.npz) as PNG/EXR/SVG frames, a USD curves layer and a preview"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 1920x1080, got {text!r}") from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("result", metavar="RESULT.npz", help="written by `vdbflow advect`")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument(
        "--formats",
        default="png,exr,svg,usd,preview",
        help="comma-separated: png, exr, svg, usd, preview (default: all)",
    )
    p.add_argument("--size", type=_size, metavar="WxH", help="image size (default: the key frame's canvas)")
    p.add_argument(
        "--frames",
        type=frames,
        metavar="SPEC",
        help=f"only these frames ({FRAMES_HELP}); chunks rendered into one folder, in any order or "
        "at once, merge into one USD layer and preview",
    )
    p.add_argument("--every-substep", action="store_true", help="render every sample, not only whole frames")
    p.add_argument(
        "--usd-every-substep",
        action="store_true",
        help="write the USD curves layer at every sample (substep) while images stay whole frames",
    )
    p.add_argument(
        "--usd-velocities",
        action="store_true",
        help="the USD curves layer also carries control-point `velocities` (world units per second; "
        "with --usd-curves nurbs)",
    )
    p.add_argument(
        "--usd-curves",
        choices=("basis", "nurbs"),
        default="basis",
        help="the USD layer's curves: basis (BasisCurves, cubic Bezier within 0.5 px as Blender draws them, "
        "widths per vertex: what Blender and usdview draw as vdbflow does; default) or nurbs (NurbsCurves, "
        "vdbflow's curves exactly; needed for --usd-velocities)",
    )
    add_stage_metrics(p, default="the motion cache's, else 1 and Y")
    p.add_argument("--plate", metavar="IMAGE", help="background plate for PNG/EXR (same size)")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.25,
        metavar="PX",
        help="adaptive curve sampling tolerance in pixels (default 0.25)",
    )
    p.add_argument(
        "--occlude",
        action="store_true",
        help="hide the parts of strokes behind the character: the meshes of --stage, or of the stage the result "
        "was advected with (advect --stage) unless --cache is given, else the motion field's active voxels",
    )
    p.add_argument("--cache", metavar="CACHE", help="motion cache for --occlude (default: the one advected through)")
    p.add_argument(
        "--stage",
        metavar="SCENE.usd",
        help="with --occlude: hide the parts of strokes behind this USD stage's meshes (their z-buffer at "
        "each frame, seen by the result's camera; default: the stage the result was advected with)",
    )
    add_depth_tolerance(p, default="--occlusion-margin voxel edges of the motion cache, 2")
    p.add_argument(
        "--occlusion-margin",
        type=float,
        default=2.0,
        metavar="VOXELS",
        help="lines closer than this to the field's surface are not hidden by it (default 2); with --stage, "
        "the default depth tolerance in voxel edges of the motion cache",
    )
    p.add_argument("--preview", choices=("gif", "mp4"), default="gif", help="animated preview format (default gif)")
    p.add_argument("--prefix", default="strokes", help="file name prefix (default 'strokes')")
    p.add_argument("--quiet", action="store_true", help="no progress report (--progress none)")
    add_progress(p)
    add_dask(p)


def run(args) -> int:
    from ...app.distributed import chosen_frames, render_result
    from ...app.render import occluding_stage
    from ...core.errors import UsageError
    from ...io.result import load_result

    if (args.stage or args.depth_tolerance is not None) and not args.occlude:
        raise UsageError("--stage and --depth-tolerance say what --occlude hides strokes behind: add --occlude")
    res = load_result(args.result)
    w, h = args.size or (int(round(res.image_size[0])), int(round(res.image_size[1])))
    formats = [f for f in args.formats.split(",") if f.strip()]
    # every sample of the clip: render_frames keeps those of the frames this run (and earlier chunks) drew
    usd_frames = res.frame_list(every_sample=True) if args.usd_every_substep else None
    out = render_result(
        args.result,
        args.out,
        frames=args.frames,
        every_sample=args.every_substep,
        formats=formats,
        width=w,
        height=h,
        plate=args.plate,
        tolerance=args.tolerance,
        prefix=args.prefix,
        progress=progress_of(args),
        occlude_cache=(args.cache or "") if args.occlude else None,
        occlude_stage=occluding_stage(res, args.stage, args.cache) if args.occlude else None,
        depth_tolerance=args.depth_tolerance,
        margin_voxels=args.occlusion_margin,
        preview=args.preview,
        usd_frames=usd_frames,
        usd_velocities=args.usd_velocities,
        usd_curves=args.usd_curves,
        meters_per_unit=args.meters_per_unit,
        up_axis=args.up_axis,
        workers=args.workers,
        scheduler=args.scheduler,
        loaded=res,
    )
    total = sum(len(v) for v in out.values())
    n = len(chosen_frames(res, args.frames, args.every_substep)[1])
    print(f"rendered {n} frames at {w} x {h}: {total} files in {args.out}")
    return 0

"""``vdbflow view``: a self-contained HTML page to scrub an advection result (no server)."""

from __future__ import annotations

from . import add_depth_tolerance

HELP = "write a self-contained HTML page to scrub a result: slider, play, plates, onion skins, toggles, plots"


def add_arguments(p) -> None:
    p.add_argument("result", metavar="RESULT.npz", help="written by `vdbflow advect`")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created); the page is DIR/index.html")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--stage", metavar="SCENE.usd", help="draw the stage's meshes under the strokes, frame by frame")
    g.add_argument(
        "--plates", metavar="PATTERN", help="an image sequence under the strokes: plate.%%04d.png, plate.####.png"
    )
    p.add_argument("--onion", type=int, default=2, metavar="N", help="onion skins shown at first (default 2)")
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.25,
        metavar="PX",
        help="curve sampling tolerance in pixels, as for `vdbflow render` (default 0.25)",
    )
    p.add_argument(
        "--occlude",
        action="store_true",
        help="hide strokes behind the character, as `render --occlude`: behind the meshes of --stage, or of the "
        "stage the result was advected with unless --cache is given, else behind the field's voxels",
    )
    p.add_argument("--cache", metavar="CACHE", help="motion cache for --occlude (default: the one advected through)")
    add_depth_tolerance(p)


def run(args) -> int:
    from ...app.render import occluding_stage, result_occluders
    from ...app.view import write_view
    from ...io.result import load_result

    res = load_result(args.result)
    occ = None
    if args.occlude:
        stage = occluding_stage(res, args.stage, args.cache)
        occ = result_occluders(res, stage=stage, cache=args.cache, tolerance=args.depth_tolerance)
    path = write_view(
        res,
        args.out,
        stage=args.stage,
        plates=args.plates,
        onion=args.onion,
        tolerance=args.tolerance,
        occluders=occ,
        title=args.result,
    )
    print(f"wrote {path} ({len(res.frame_list())} frames); open it in a browser (file://, no server needed)")
    return 0

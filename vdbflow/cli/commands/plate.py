"""``vdbflow plate``: a plate, a depth image and an Inkscape template to draw a key frame on."""

from __future__ import annotations

from . import CAMERA_HELP

HELP = "write plate.png, depth.exr and an Inkscape key.svg template for drawing a key frame of a USD stage"


def add_arguments(p) -> None:
    from .render import _size

    p.add_argument("stage", metavar="STAGE.usd", help="the USD stage (e.g. written by `vdbflow import-gltf`)")
    p.add_argument("--camera", metavar="PRIM|PARAMS", help=CAMERA_HELP.format(stage="STAGE"))
    p.add_argument("--frame", type=float, required=True, metavar="F", help="the key frame (a time code of the stage)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--size", type=_size, default=(960, 540), metavar="WxH", help="image size (default 960x540)")
    p.add_argument("--onion", type=int, default=0, metavar="N", help="draw the N previous frames faded (default 0)")
    p.add_argument(
        "--trails",
        type=int,
        default=0,
        metavar="N",
        help="draw the paths of the N points that moved furthest over the last --trail-seconds (default 0)",
    )
    p.add_argument(
        "--trail-prims",
        metavar="PATTERN",
        action="append",
        help="choose the trails among the points of these prims (fnmatch on the prim path; repeatable)",
    )
    p.add_argument(
        "--trail-seconds", type=float, default=1.0, metavar="S", help="how far back the trails go (default 1)"
    )


def run(args) -> int:
    from ...app.plate import write_plate
    from . import camera_of

    cam = camera_of(args.camera, args.stage)
    r = write_plate(
        args.stage,
        cam,
        args.frame,
        args.out,
        size=args.size,
        onion=args.onion,
        trails=args.trails,
        trail_seconds=args.trail_seconds,
        trail_prims=args.trail_prims,
    )
    w, h = args.size
    print(
        f"frame {args.frame:g} at {w}x{h}: wrote {r['plate']}, {r['depth']} (meshes cover {r['coverage']:.0%} "
        f"of the picture) and {r['key']}; draw in its layer 'strokes', then "
        f"`vdbflow advect CACHE --keyframe {r['key']} --depth {r['depth']} ...`"
    )
    return 0

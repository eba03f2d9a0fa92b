"""``vdbflow import-gltf``: bake a skinned, animated glTF clip into a USD stage that ``vdbflow export`` reads."""

from __future__ import annotations

from . import frame_range

HELP = "bake a glTF 2.0 clip (skins, morph targets) into a USD stage of time-sampled mesh points"


def add_arguments(p) -> None:
    p.add_argument("model", metavar="MODEL.glb", help="a glTF 2.0 file (.glb, or .gltf with its buffers)")
    p.add_argument("--out", required=True, metavar="SCENE.usdc", help="the USD stage to write (.usda/.usdc/.usd)")
    p.add_argument("--clip", metavar="NAME", help="animation clip (default: the only one; the error lists them)")
    p.add_argument(
        "--frames",
        type=frame_range,
        metavar="A:B",
        help="first and last frame (default 1 to the clip's end); frame A is the clip's start",
    )
    p.add_argument(
        "--substeps",
        type=int,
        default=1,
        metavar="N",
        help="time samples per frame (default 1); match `vdbflow export --substeps` for exact points",
    )
    p.add_argument("--fps", type=float, default=24.0, metavar="F", help="frames per second (default 24)")
    p.add_argument("--path", default="/character", metavar="PRIM", help="root prim of the meshes (default /character)")
    p.add_argument(
        "--repair-weights",
        action="store_true",
        help="give vertices with all-zero skin weights their nearest weighted neighbour's weights",
    )
    p.add_argument(
        "--camera",
        metavar="side|PARAMS",
        help="also write a camera prim /camera: 'side' (from the character's side, following it, every frame "
        "in view) or 'eye=X,Y,Z;target=X,Y,Z[;focal=F;...]' as for `advect --camera`",
    )


def run(args) -> int:
    from ...adapters.gltf import import_gltf
    from ...core.camera import Camera

    camera = args.camera
    if camera is not None and camera.strip().lower() != "side":
        camera = Camera.from_spec(camera)
    elif camera is not None:
        camera = "side"
    s = import_gltf(
        args.model,
        args.out,
        clip=args.clip,
        frames=args.frames,
        substeps=args.substeps,
        fps=args.fps,
        prim_path=args.path,
        repair_weights=args.repair_weights,
        camera=camera,
    )
    fixed = f", {s['repaired_vertices']} vertices' weights repaired" if s["repaired_vertices"] else ""
    print(
        f"wrote {s['path']}: clip {s['clip']!r} ({s['seconds']:g} s), frames {s['frames'][0]:g}-{s['frames'][1]:g}, "
        f"{s['samples']} time samples, {s['meshes']} meshes, {s['points']} points{fixed}"
        + (f"; camera {s['camera']}" if s["camera"] else "")
    )
    return 0

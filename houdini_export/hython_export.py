"""hython script: write a vdbflow motion cache from a SOP of a .hip file.

    hython houdini_export/hython_export.py SCENE.hip /obj/bird/OUT --out CACHE \
        --voxel-size 0.75 --substeps 10 [--frames 1:144] [--band 2] [--interior]
        [--dilation K] [--origin X,Y,Z] [--no-usd]

The SOP is cooked at every substep time (plus one substep before and after
the range) with ``SopNode.geometryAtFrame``; its points (in world space, via
the object's world transform) and polygons go to vdbflow's exporter, which
writes the same files, motion.json and motion.usda as ``vdbflow export``.
Named pieces (a ``name`` or ``path`` primitive attribute) become separate
prims in the metadata.  vdbflow must be importable from hython (see README.md).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from vdbflow_houdini import export_sampled, sop_sampler  # noqa: E402


def main(argv=None) -> int:
    import hou  # noqa: F401  (fails early outside Houdini)

    p = argparse.ArgumentParser(prog="hython_export.py", description=__doc__.splitlines()[0])
    p.add_argument("hip")
    p.add_argument("sop", help="path of the SOP whose geometry moves, e.g. /obj/bird/OUT")
    p.add_argument("--out", required=True)
    p.add_argument("--voxel-size", type=float, required=True)
    p.add_argument("--substeps", type=int, default=10)
    p.add_argument("--frames", help="FIRST:LAST (default: the playbar range)")
    p.add_argument("--band", type=float, default=2.0)
    p.add_argument("--interior", action="store_true")
    p.add_argument("--dilation", type=int)
    p.add_argument("--origin", default="0,0,0")
    p.add_argument("--no-usd", action="store_true")
    a = p.parse_args(argv)

    hou.hipFile.load(a.hip, suppress_save_prompt=True, ignore_load_warnings=True)
    if a.frames:
        first, last = (int(x) for x in a.frames.split(":"))
    else:
        first, last = (int(round(x)) for x in hou.playbar.frameRange())
    from vdbflow import VdbflowError

    try:
        summary = export_sampled(
            sop_sampler(a.sop),
            a.out,
            fps=hou.fps(),
            first=first,
            last=last,
            voxel_size=a.voxel_size,
            substeps=a.substeps,
            default_name=a.sop,
            band=a.band,
            interior=a.interior,
            dilation=a.dilation,
            origin=tuple(float(x) for x in a.origin.split(",")),
            write_usd=not a.no_usd,
        )
    except (VdbflowError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(summary.format())
    return 0


if __name__ == "__main__":
    sys.exit(main())

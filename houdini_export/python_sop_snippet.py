# Paste into a Python SOP (or a shelf tool) wired after the animated geometry.
# It passes its input through unchanged; when the spare toggle "vdbflow_export"
# is on, cooking it writes a vdbflow motion cache of the INPUT's motion
# (frames from the spare parms "vdbflow_first"/"vdbflow_last", or the playbar).
# Spare parms used (all optional except the toggle): vdbflow_out (string),
# vdbflow_voxel_size (float, default 0.75), vdbflow_substeps (int, default 10).
import os
import sys

import hou

node = hou.pwd()
geo = node.geometry()
geo.merge(node.inputs()[0].geometry())


def _parm(name, default):
    p = node.parm(name)
    return p.eval() if p is not None else default


if _parm("vdbflow_export", 0):
    here = hou.text.expandString("$HIP")
    try:  # vdbflow installed (the wheel carries these scripts as vdbflow.houdini)
        from vdbflow.houdini.vdbflow_houdini import export_sampled, sop_sampler
    except ImportError:  # a copy of houdini_export/ beside the .hip file
        sys.path.insert(0, os.path.join(here, "houdini_export"))
        from vdbflow_houdini import export_sampled, sop_sampler

    first, last = (int(round(x)) for x in hou.playbar.frameRange())
    first = int(_parm("vdbflow_first", first))
    last = int(_parm("vdbflow_last", last))
    summary = export_sampled(
        sop_sampler(node.inputs()[0].path()),
        _parm("vdbflow_out", os.path.join(here, "cache")),
        fps=hou.fps(),
        first=first,
        last=last,
        voxel_size=float(_parm("vdbflow_voxel_size", 0.75)),
        substeps=int(_parm("vdbflow_substeps", 10)),
        default_name=node.inputs()[0].path(),
        progress=False,
    )
    print(summary.format())
    node.parm("vdbflow_export").set(0)  # one export per click

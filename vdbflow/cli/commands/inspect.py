"""``vdbflow inspect FILE.vdb [--json]``: what a .vdb file holds, grid by grid.

Owns the summary of a file (names, types, class, vector type, transform, active
voxels, leaves, tiles, bounding boxes, value range, metadata) as text or JSON.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

HELP = "describe the grids of a .vdb file (types, transform, active voxels, bounds, value range, metadata)"


def add_arguments(parser) -> None:
    parser.add_argument("file", help="an OpenVDB file")
    parser.add_argument("--json", action="store_true", help="print JSON instead of text")


def _plain(v):
    """A JSON-safe copy of a metadata or numpy value."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def json_safe(v):
    """``v`` with every NaN or infinity replaced by None (JSON has no such numbers)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    return v


def _type_name(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "bool"
    if isinstance(v, str):
        return "string"
    if isinstance(v, np.ndarray):
        return f"{v.dtype} {v.shape}"
    if isinstance(v, np.generic):
        return str(v.dtype)
    return type(v).__name__


def value_range(grid) -> dict | None:
    """Min and max of the active values (of their magnitudes for vectors), tiles included."""
    leaf = grid.leaf_values[grid.leaf_masks]
    c = grid.components
    vals = np.concatenate([leaf.reshape(len(leaf), c), grid.tile_values.reshape(grid.tile_count, c)])
    if not len(vals):
        return None
    if grid.components == 3:
        mag = np.linalg.norm(vals.astype(np.float64), axis=1)
        return {"of": "magnitude", "min": float(mag.min()), "max": float(mag.max())}
    v = vals[:, 0]
    if v.dtype == np.bool_:
        return {"of": "value", "min": bool(v.min()), "max": bool(v.max())}
    return {"of": "value", "min": _plain(v.min()), "max": _plain(v.max())}


def describe(path) -> dict:
    """The summary of a file as a JSON-safe dict."""
    from ...io.vdb import read_grids, read_header

    headers = read_header(path)
    grids = iter(read_grids(path, skip_unsupported=True))
    out = []
    for h in headers:
        entry = {
            "name": h.name,
            "unique_name": h.unique_name,
            "grid_type": h.grid_type,
            "value_type": h.value_type,
            "class": h.grid_class,
            "vector_type": h.vector_type,
            "saved_as_half": h.saved_as_half,
            "instance_of": h.instance_parent or None,
            "compression": h.compression,
            "transform": None,
            "metadata": {k: _plain(v) for k, v in h.metadata.items()},
            "metadata_types": {k: _type_name(v) for k, v in h.metadata.items()},
        }
        if h.transform is not None:
            t = h.transform
            entry["transform"] = {
                "map_type": t.map_type,
                "voxel_size": t.voxel_size.tolist(),
                "translation": t.translation.tolist(),
                "matrix": t.matrix.tolist(),
            }
        else:
            entry["transform"] = {"map_type": h.map_type}
        if h.value_type is None or h.transform is None:
            entry["supported"] = False
        else:
            g = next(grids)
            ib, wb = g.index_bbox, g.world_bbox
            entry.update(
                {
                    "supported": True,
                    "active_voxels": g.active_voxel_count,
                    "leaves": g.leaf_count,
                    "tiles": g.tile_count,
                    "background": _plain(g.background),
                    "index_bbox": None if ib is None else ib.tolist(),
                    "world_bbox": None if wb is None else wb.tolist(),
                    "value_range": value_range(g),
                }
            )
        out.append(entry)
    version = headers[0].file_version if headers else None
    return {"file": str(path), "format_version": version, "grids": out}


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    return str(v)


def format_text(info: dict) -> str:
    lines = [f"{info['file']}: {len(info['grids'])} grid(s), file format {info['format_version']}"]
    for g in info["grids"]:
        head = f"grid {g['name']!r}: {g['value_type'] or g['grid_type']}"
        if g["saved_as_half"]:
            head += " (saved as half)"
        lines.append(head)
        lines.append(f"  class          {g['class']}")
        if g["vector_type"] is not None:
            lines.append(f"  vector type    {g['vector_type']}")
        t = g["transform"]
        if "voxel_size" in t:
            lines.append(
                f"  transform      {t['map_type']}, voxel size {_fmt(t['voxel_size'])}, "
                f"translation {_fmt(t['translation'])}"
            )
        else:
            lines.append(f"  transform      {t['map_type']} (not read by vdbflow)")
        if g["instance_of"]:
            lines.append(f"  instance of    {g['instance_of']!r}")
        lines.append(f"  compression    {g['compression']}")
        if not g["supported"]:
            lines.append("  (this grid type is not read by vdbflow)")
        else:
            lines.append(f"  active voxels  {g['active_voxels']} ({g['leaves']} leaves, {g['tiles']} active tiles)")
            lines.append(f"  background     {_fmt(g['background'])}")
            if g["index_bbox"] is not None:
                lines.append(f"  index bbox     {_fmt(g['index_bbox'][0])} .. {_fmt(g['index_bbox'][1])}")
                lines.append(f"  world bbox     {_fmt(g['world_bbox'][0])} .. {_fmt(g['world_bbox'][1])}")
            vr = g["value_range"]
            if vr is not None:
                label = "|value| range " if vr["of"] == "magnitude" else "value range   "
                lines.append(f"  {label} {_fmt(vr['min'])} .. {_fmt(vr['max'])}")
        if g["metadata"]:
            lines.append("  metadata")
            for k, v in g["metadata"].items():
                lines.append(f"    {k} = {_fmt(v)} ({g['metadata_types'][k]})")
    return "\n".join(lines)


def run(args) -> int:
    info = describe(args.file)
    if args.json:
        json.dump(json_safe(info), sys.stdout, indent=2, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(format_text(info))
    return 0

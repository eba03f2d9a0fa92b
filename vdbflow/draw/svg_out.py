"""SVG frames out: a display list as one editable, z-ordered SVG file per frame.

This module owns writing :class:`~vdbflow.draw.render.DrawItem` lists as SVG.
Items appear in draw order (far to near), so later elements cover earlier
ones exactly as in the raster frames; each is a ``<path>`` of the projected
polyline (a perspective projection of a NURBS is not a polynomial Bézier, so
the samples are written), with ``data-stroke`` naming its stroke and
``data-depth`` its mean depth.  Written to a temporary name, then renamed.
"""

from __future__ import annotations

import os
from xml.sax.saxutils import quoteattr

import numpy as np

from ..core.errors import RenderError
from ..core.files import replacing

__all__ = ["write_svg", "svg_text"]


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(round(c * 255)):02x}" for c in rgb)


def _d(polylines, close: bool) -> str:
    parts = []
    for p in polylines:
        pts = np.asarray(p)
        coords = " ".join(f"{x:.3f},{y:.3f}" for x, y in pts)
        parts.append(f"M {coords.split(' ', 1)[0]} L {coords.split(' ', 1)[1]}" if len(pts) > 1 else f"M {coords}")
        if close:
            parts.append("Z")
    return " ".join(parts)


def svg_text(items, width: float, height: float) -> str:
    """The SVG document for a display list (a string)."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:g}" height="{height:g}" '
        f'viewBox="0 0 {width:g} {height:g}">',
    ]
    for i, it in enumerate(items):
        st = it.style
        common = f'data-stroke={quoteattr(it.name)} data-depth="{it.depth:.6g}"'
        if it.kind == "fill":
            lines.append(
                f'  <path id="item{i}" {common} d="{_d(it.polylines, True)}" fill="{_hex(st.fill)}" '
                f'fill-opacity="{st.fill_opacity:.4g}" stroke="none"/>'
            )
        else:
            lines.append(
                f'  <path id="item{i}" {common} d="{_d(it.polylines, False)}" fill="none" '
                f'stroke="{_hex(st.color)}" stroke-opacity="{st.opacity:.4g}" '
                f'stroke-width="{it.width_px:.4g}" stroke-linecap="round" stroke-linejoin="round"/>'
            )
    lines.append("</svg>")
    return "\n".join(lines) + "\n"


def write_svg(path, items, width: float, height: float) -> None:
    """Write a display list to ``path`` (temporary name, then rename)."""
    p = os.fspath(path)
    try:
        with replacing(p, suffix=".svg") as tmp, open(tmp, "w", encoding="utf-8") as f:
            f.write(svg_text(items, width, height))
    except OSError as exc:
        raise RenderError(f"{p}: cannot write SVG ({exc})") from None

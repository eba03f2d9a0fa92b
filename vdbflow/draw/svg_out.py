"""SVG frames out: a display list as one editable, z-ordered SVG file per frame.

This module owns writing :class:`~vdbflow.draw.render.DrawItem` lists as SVG.
Items appear in draw order (far to near), so later elements cover earlier
ones exactly as in the raster frames; each is a ``<path>`` of the projected
polyline (a perspective projection of a NURBS is not a polynomial Bézier, so
the samples are written), with ``data-stroke`` naming its stroke and
``data-depth`` its mean depth.  An outline with per-point widths and opacities (a style's
``profile``) is one filled ``<path>`` of a disc per point and a trapezoid between neighbours, all
clockwise (with ``fill-rule="nonzero"`` their union: the outline, anti-aliased once), masked by a ``<mask>`` of opaque grey segments whose luminance is each segment's mean opacity
(in 1/255 steps; neighbours overlap, and an opaque grey overwrites, so there is no seam), so it is
composited once and its overlaps do not darken.  With colours along it (a ``color_profile``) that
shape is a white ``<mask>`` instead, masking the grey segments of the opacity mask (so that mask is
the outline's coverage times its opacity), and what the opacity mask masks is a ``<g>`` of the same
segments filled with each segment's mean colour (masks, unlike clip paths, are anti-aliased by
every renderer: skia's SVG renderer clips without, 1.3 % of the coverage lost at the edges).
Written to a temporary name, then renamed.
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


def _pts(q) -> str:
    return " ".join(f"{x:.3f},{y:.3f}" for x, y in q)


def _varying(i: int, it, common: str, width: float, height: float) -> list[str]:
    """The SVG of an outline with per-point widths and opacities (see the module docstring)."""
    shape, mask, paint = [], [], []
    colors = getattr(it, "colors", None)
    for poly, ws, ops, cs in zip(it.polylines, it.widths, it.opacities, colors or (None,) * len(it.polylines)):
        p = np.asarray(poly, np.float64)
        keep = np.concatenate([[True], np.any(np.diff(p, axis=0) != 0, axis=1)])
        p = p[keep]
        r = 0.5 * np.maximum(np.nan_to_num(np.asarray(ws, np.float64)[keep]), 0.0)
        a = np.clip(np.asarray(ops, np.float64)[keep], 0.0, 1.0)
        c = None if cs is None else np.clip(np.asarray(cs, np.float64)[keep], 0.0, 1.0)
        # one path, every part clockwise, filled nonzero: the exact union, anti-aliased once
        shape += [
            f"M {x - rr:.3f},{y:.3f} a {rr:.3f},{rr:.3f} 0 1 1 {2 * rr:.3f},0 a {rr:.3f},{rr:.3f} 0 1 1 {-2 * rr:.3f},0 Z"
            for (x, y), rr in zip(p, r)
            if rr > 0
        ]
        if len(p) < 2:  # one point (a piece seen end on): a dot of its width, in a square of the masks
            if len(p) and r[0] > 0:
                x, y, e = p[0, 0], p[0, 1], r[0] + 1.0
                m = [(x - e, y - e), (x + e, y - e), (x + e, y + e), (x - e, y + e)]
                mask.append(f'   <polygon points="{_pts(m)}" fill="{_hex((a[0],) * 3)}"/>')
                if c is not None:
                    paint.append(f'   <polygon points="{_pts(m)}" fill="{_hex(c[0])}"/>')
            continue
        d = np.diff(p, axis=0)
        t = d / np.linalg.norm(d, axis=1, keepdims=True)
        n = np.stack([-t[:, 1], t[:, 0]], axis=1)
        reach = r + 1.0
        for k in range(len(p) - 1):
            q = [p[k] + n[k] * r[k], p[k + 1] + n[k] * r[k + 1], p[k + 1] - n[k] * r[k + 1], p[k] - n[k] * r[k]]
            x, y = np.array(q).T
            if float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) < 0:
                q = q[::-1]
            shape.append(f"M {_pts(q[:1])} L {_pts(q[1:])} Z")
            # the mask: the segment 1 px wider on each side, the end segments pushed out past the caps
            # (overlapping its neighbours by 0.5 px: opaque greys overwrite, so no seam and no sum)
            a0 = p[k] - t[k] * (reach[k] if k == 0 else 0.5)
            b0 = p[k + 1] + t[k] * (reach[k + 1] if k == len(p) - 2 else 0.5)
            m = [a0 + n[k] * reach[k], b0 + n[k] * reach[k + 1], b0 - n[k] * reach[k + 1], a0 - n[k] * reach[k]]
            g = 0.5 * (a[k] + a[k + 1])
            mask.append(f'   <polygon points="{_pts(m)}" fill="{_hex((g, g, g))}"/>')
            if c is not None:
                paint.append(f'   <polygon points="{_pts(m)}" fill="{_hex(0.5 * (c[k] + c[k + 1]))}"/>')
    if colors is not None:
        box = f'maskUnits="userSpaceOnUse" x="0" y="0" width="{width:g}" height="{height:g}"'
        return [
            f'  <mask id="item{i}-shape" {box}><path fill="#ffffff" fill-rule="nonzero" stroke="none" '
            f'd="{" ".join(shape)}"/></mask>',
            f'  <mask id="item{i}-opacity" {box} stroke="none">',
            f'   <g mask="url(#item{i}-shape)">',
            *mask,
            "   </g>",
            "  </mask>",
            f'  <g id="item{i}" {common} mask="url(#item{i}-opacity)" stroke="none">',
            *paint,
            "  </g>",
        ]
    return [
        f'  <mask id="item{i}-opacity" maskUnits="userSpaceOnUse" x="0" y="0" width="{width:g}" height="{height:g}" '
        'stroke="none">',
        *mask,
        "  </mask>",
        f'  <path id="item{i}" {common} mask="url(#item{i}-opacity)" fill="{_hex(it.style.color)}" '
        f'fill-rule="nonzero" stroke="none" d="{" ".join(shape)}"/>',
    ]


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
        elif getattr(it, "widths", None) is not None:
            lines += _varying(i, it, common, width, height)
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

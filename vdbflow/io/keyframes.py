"""Key frames in: SVG drawings and the JSON stroke format, as :class:`Stroke2D` lists.

This module owns reading a key-frame drawing into pixel-space NURBS strokes.

**SVG** is parsed by ``svgelements`` (transforms, units, viewBox, arcs and the
CSS cascade are its job).  Every ``path``, ``polyline``, ``polygon``, ``line``,
``circle``, ``ellipse`` and ``rect`` becomes one stroke per subpath, in document
order: lines and quadratic/cubic Béziers are converted exactly to degree-3
NURBS pieces, arcs (and so circles, ellipses and rounded corners) to exact
rational pieces.  Coordinates are the SVG viewport's pixels (the viewBox is
mapped onto ``width`` x ``height``).  Style: ``stroke`` colour, ``stroke-width``
(scaled by the element's transform), ``opacity`` x ``stroke-opacity``,
``fill`` / ``fill-opacity`` (SVG's default fill is black; only closed subpaths
are filled).  The element ``id`` names the stroke (``id``, ``id.1``, ``id.2``
for further subpaths; ``stroke-N`` when there is no id).  ``data-depth`` gives
an explicit depth (world units along the camera axis) for the element, or a
list of depths (space- or comma-separated) for a one-subpath element: one per
node of its path (the start and the end of each segment) or one per control
point (three per segment, plus one); handles between two nodes take depths
in between,
``data-depth-hint`` a rough depth that picks which part of the motion field
along each ray the element is lifted onto, and
``data-frame`` on the root ``<svg>`` the key frame's frame number.
``data-taper`` (width factors) and ``data-fade`` (opacity factors) vary the outline along the
stroke: two numbers (start, end) or one per node of a one-subpath element, linear between nodes
in the curve's parameter (:attr:`~vdbflow.core.strokes.StrokeStyle.profile`).
``data-emit="start|end"`` makes the element an *emitted* stroke (a trail whose
named end is attached to the character), with optional ``data-trail`` (its
duration: ``"0.45s"`` or a bare number of seconds) and ``data-air``
(``world``, ``camera`` or ``wind=X,Y,Z``); see :class:`~vdbflow.core.strokes.Emission`.

Nothing is dropped silently: an element whose path data are malformed
(``d`` that does not follow the SVG path grammar -- svgelements would keep
only the part before the error), that has nothing to draw or whose transform
flattens it (not invertible: SVG renders none of it) is left out with
a :class:`DroppedElementWarning` naming it, or refused with ``strict=True``.
A drawing of more than :data:`MAX_POINTS` coordinates pairs is refused before
it is parsed, and one with a nested ``<svg>`` (its own viewport and viewBox) when it is.

**JSON** (schema ``vdbflow.strokes``, version 2; version 1, which has no
emitted strokes, still read and written when no stroke is emitted) is
documented in ``docs/strokes.md`` and written by :func:`write_strokes_json`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import warnings
from dataclasses import dataclass

import numpy as np

from ..core.deps import require
from ..core.errors import StrokeError
from ..core.strokes import (
    Emission,
    Stroke2D,
    StrokeStyle,
    arc_pieces,
    bezier_nurbs,
    cubic_piece,
    line_piece,
    quadratic_piece,
)

__all__ = [
    "KeyFrame",
    "load_keyframe",
    "read_keyframe",
    "read_svg",
    "read_strokes_json",
    "write_strokes_json",
    "JSON_SCHEMA",
    "JSON_VERSION",
    "DroppedElementWarning",
    "MAX_POINTS",
]

JSON_SCHEMA = "vdbflow.strokes"
JSON_VERSION = 2
MAX_FILE_BYTES = 64 << 20
#: the most points (coordinate pairs) a key-frame drawing may hold
MAX_POINTS = 200_000


class DroppedElementWarning(UserWarning):
    """An element of a key-frame drawing was left out (malformed or nothing to draw)."""


@dataclass(frozen=True)
class KeyFrame:
    """A key-frame drawing: its strokes, canvas size and frame number.

    Attributes
    ----------
    strokes : tuple of Stroke2D
    width, height : float
        Canvas size in pixels.
    frame : float or None
        The frame the drawing was made on (``data-frame`` / JSON ``frame``).
    path : str
        The file it came from.
    """

    strokes: tuple
    width: float
    height: float
    frame: float | None = None
    path: str = ""


def load_keyframe(path) -> list[Stroke2D]:
    """Strokes of a key-frame file (``.svg`` or ``.json``), in drawing order.

    Kept for compatibility (deprecated): it is ``list(read_keyframe(path).strokes)``; use
    :func:`read_keyframe`, which also gives the canvas size and frame of the drawing.
    """
    return list(read_keyframe(path).strokes)


def read_keyframe(path, *, strict: bool = False) -> KeyFrame:
    """Read a key-frame file (``.svg`` or ``.json``, by suffix); ``strict``: see :func:`read_svg`."""
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    if ext == ".svg":
        return read_svg(p, strict=strict)
    if ext == ".json":
        return read_strokes_json(p)
    raise StrokeError(f"{p}: unknown key-frame format {ext!r} (expected .svg or .json)")


def _check_file(p: str) -> None:
    if not os.path.isfile(p):
        raise StrokeError(f"{p}: no such key-frame file")
    if os.path.getsize(p) > MAX_FILE_BYTES:
        raise StrokeError(f"{p}: larger than {MAX_FILE_BYTES >> 20} MiB, not a key-frame drawing")


# -- SVG ------------------------------------------------------------------------------------

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_PATH_TOKEN = re.compile(r"[\s,]*([MmLlHhVvCcSsQqTtAaZz]|" + _NUMBER + ")")
_PATH_ARGS = {"m": 2, "l": 2, "h": 1, "v": 1, "c": 6, "s": 4, "q": 4, "t": 2, "a": 7, "z": 0}
_POINT_ATTR = re.compile(rb"""\s(?:d|points)\s*=\s*("[^"]*"|'[^']*')""")
_NUMBER_B = re.compile(_NUMBER.encode())


def path_data_problem(d: str) -> str | None:
    """What is wrong with SVG path data ``d`` (the path grammar), or None."""
    pos, cmd, count, n = 0, None, 0, len(d)

    def check():
        if cmd is None:
            return None
        need = _PATH_ARGS[cmd.lower()]
        if need == 0 and count:
            return f"'{cmd}' takes no numbers, got {count}"
        if need and (count == 0 or (cmd.lower() != "a" and count % need)):
            return f"'{cmd}' needs a multiple of {need} numbers, got {count}"
        return None

    while pos < n:
        m = _PATH_TOKEN.match(d, pos)
        if m is None:
            if not d[pos:].strip(" \t\r\n,"):
                break
            return f"unexpected {d[pos : pos + 12].strip()!r} at character {pos}"
        tok = m.group(1)
        if tok[0].isalpha():
            if cmd is None and tok not in "Mm":
                return f"path data must start with a moveto (M or m), not {tok!r}"
            bad = check()
            if bad:
                return bad
            cmd, count = tok, 0
        else:
            if cmd is None:
                return "path data must start with a moveto (M or m), not a number"
            count += 1
        pos = m.end()
    return check()


def _count_points(p: str) -> int:
    """Coordinate pairs in the ``d`` and ``points`` attributes of a file (a cheap first pass)."""
    with open(p, "rb") as f:
        data = f.read()
    return sum(len(_NUMBER_B.findall(m.group(1))) for m in _POINT_ATTR.finditer(data)) // 2


def _drop(p: str, name: str, why: str, strict: bool) -> None:
    msg = f"{p}: element {name!r}: {why}"
    if strict:
        raise StrokeError(msg + " (refused: --strict)")
    warnings.warn(msg + "; left out of the drawing", DroppedElementWarning, stacklevel=3)


def _svg_color(c):
    """(rgb 0..1, alpha 0..1) of an svgelements Color, or None for 'none'."""
    if c is None or c.value is None:
        return None
    return (c.red / 255.0, c.green / 255.0, c.blue / 255.0), c.alpha / 255.0


def _label(el) -> str:
    return repr(el.id) if getattr(el, "id", None) else f"<{type(el).__name__.lower()}>"


def _float_attr(el, key, p, default=None):
    v = el.values.get(key)
    if v is None:
        return default
    try:
        x = float(str(v).strip().rstrip("%")) / (100.0 if str(v).strip().endswith("%") else 1.0)
    except ValueError:
        raise StrokeError(f"{p}: element {_label(el)}: {key}={v!r} is not a number") from None
    if not math.isfinite(x):
        raise StrokeError(f"{p}: element {_label(el)}: {key}={v!r} is not finite")
    return x


def _numbers_attr(el, key: str, p, base):
    """The attribute ``key`` as a float array of its numbers (spaces or commas), or None when absent."""
    v = el.values.get(key)
    if v is None:
        return None, v
    parts = [x for x in re.split(r"[\s,]+", str(v).strip()) if x]
    try:
        return np.array([float(x) for x in parts], dtype=np.float64), v
    except ValueError:
        raise StrokeError(f"{p}: element {base!r}: {key}={v!r} is not a number or a list of numbers") from None


def _depth_attr(el, p, base):
    """``data-depth``: None, or its depths (1 or more positive numbers) as a float array."""
    z, v = _numbers_attr(el, "data-depth", p, base)
    if z is not None and (not len(z) or not np.all(np.isfinite(z) & (z > 0))):
        raise StrokeError(f"{p}: element {base!r}: data-depth must be positive numbers, got {v!r}")
    return z


def _factors_attr(el, key: str, p, base):
    """``data-taper`` / ``data-fade``: None, or 2 or more factors >= 0 as a float array."""
    f, v = _numbers_attr(el, key, p, base)
    if f is not None and (len(f) < 2 or not np.all(np.isfinite(f) & (f >= 0))):
        raise StrokeError(f"{p}: element {base!r}: {key} needs two or more numbers >= 0 (start .. end), got {v!r}")
    return f


def _node_profile(taper, fade, n_pieces: int, p, base):
    """A style profile from ``data-taper`` (width factors) and ``data-fade`` (opacity factors), each
    two numbers (the path's start and end) or one per node of its path (node ``i`` at parameter ``i``:
    each segment is one knot span); None when neither is given."""
    if taper is None and fade is None:
        return None
    u = np.arange(n_pieces + 1, dtype=np.float64)

    def at_nodes(f, key):
        if f is None:
            return np.ones(len(u))
        if len(f) == 2:
            return np.interp(u, [0.0, float(n_pieces)], f)
        if len(f) == len(u):
            return f
        raise StrokeError(
            f"{p}: element {base!r}: {key} lists {len(f)} numbers; give 2 (start, end) or one per node ({len(u)})"
        )

    return tuple(zip(u, at_nodes(taper, "data-taper"), at_nodes(fade, "data-fade")))


def _node_depths(z, n_pieces: int, p, base):
    """A stroke's depth from ``data-depth``: one number, or one per control point (3n+1) from one per
    node (n+1: each handle takes the depth a third and two thirds of the way between its nodes)."""
    if len(z) == 1:
        return float(z[0])
    k = 3 * n_pieces + 1
    if len(z) == k:
        return z
    if len(z) == n_pieces + 1:
        f = np.arange(k) / 3.0
        return np.interp(f, np.arange(n_pieces + 1, dtype=np.float64), z)
    raise StrokeError(
        f"{p}: element {base!r}: data-depth lists {len(z)} depths; its path has {n_pieces + 1} nodes "
        f"and {k} control points"
    )


def _emission(values, where: str, keys=("data-emit", "data-trail", "data-air")):
    """The :class:`Emission` an element (or JSON stroke) declares with ``keys`` (emit, trail, air), or
    None; a StrokeError names ``where`` and the attribute."""
    emit, trail, air = (values.get(k) for k in keys)
    if emit is None:
        extra = [k for k, v in zip(keys[1:], (trail, air)) if v is not None]
        if extra:
            raise StrokeError(f"{where}: {extra[0]} needs {keys[0]}='start' or 'end' (the attached end)")
        return None
    try:
        return Emission.parse(emit, trail, air)
    except StrokeError as exc:
        raise StrokeError(f"{where}: {exc}") from None


def _pt(q) -> np.ndarray:
    return np.array([float(q.x), float(q.y)])


def _subpaths(path, p, name):
    """Yield (pieces, closed) for every subpath of an svgelements Path."""
    from svgelements import Arc, Close, CubicBezier, Line, Move, QuadraticBezier

    pieces, closed, start = [], False, None
    for seg in path.segments():
        if isinstance(seg, Move):
            if pieces:
                yield pieces, closed
            pieces, closed, start = [], False, _pt(seg.end)
            continue
        a = _pt(seg.start) if seg.start is not None else start
        if a is None or seg.end is None:  # a segment before any moveto
            continue
        b = _pt(seg.end)
        if isinstance(seg, Close):
            if np.abs(a - b).max() > 1e-9 * max(1.0, np.abs(a).max()):
                pieces.append(line_piece(a, b))
            closed = True
            if pieces:
                yield pieces, closed
            pieces, closed = [], False
            continue
        if isinstance(seg, Line):
            if np.abs(a - b).max() > 0:
                pieces.append(line_piece(a, b))
        elif isinstance(seg, QuadraticBezier):
            pieces.append(quadratic_piece(a, _pt(seg.control), b))
        elif isinstance(seg, CubicBezier):
            pieces.append(cubic_piece(a, _pt(seg.control1), _pt(seg.control2), b))
        elif isinstance(seg, Arc):
            if seg.sweep is None or abs(seg.sweep) < 1e-12 or seg.center is None:
                pieces.append(line_piece(a, b))
                continue
            c = _pt(seg.center)
            arc = arc_pieces(c, _pt(seg.prx) - c, _pt(seg.pry) - c, float(seg.get_start_t()), float(seg.sweep))
            scale = max(1.0, float(np.abs(_pt(seg.prx) - c).max()), float(np.abs(_pt(seg.pry) - c).max()))
            if max(np.abs(arc[0][0, :2] - a).max(), np.abs(arc[-1][3, :2] - b).max()) > 1e-6 * scale:
                raise StrokeError(f"{p}: element {name!r}: an arc's end points do not lie on its ellipse")
            # snap the computed ends onto the segment's own end points (rounding only)
            arc[0][0, :2], arc[-1][3, :2] = a, b
            pieces.extend(arc)
        else:  # pragma: no cover - svgelements has no other segment kinds
            raise StrokeError(f"{p}: element {name!r}: unsupported segment {type(seg).__name__}")
        if pieces:
            start = b
    if pieces:
        yield pieces, closed


# -- gradient strokes ---------------------------------------------------------------------------

_XLINK_HREF = "{http://www.w3.org/1999/xlink}href"
_GRADIENT_KEYS = ("x1", "y1", "x2", "y2", "cx", "cy", "r", "fx", "fy", "fr", "gradientUnits", "gradientTransform")
#: samples per knot span a gradient is read at (then thinned to the nodes that matter)
GRADIENT_SAMPLES = 32
#: the largest colour (or opacity) error, 0..1, of thinning a gradient's samples to profile nodes
GRADIENT_TOLERANCE = 0.5 / 255


def _paint_ref(el) -> str | None:
    """The id of the paint server a ``stroke: url(#id)`` names, or None."""
    m = re.match(r"\s*url\(\s*['\"]?#([^'\")\s]+)['\"]?\s*\)", str(el.values.get("stroke", "")))
    return m.group(1) if m else None


def _xml_root(p: str):
    """``(root element, None)`` of the file parsed as XML, once for :func:`_nested_svg` and
    :func:`_svg_ids`; ``(None, the error)`` when it is not XML (svgelements then says so)."""
    import xml.etree.ElementTree as ET

    try:
        return ET.parse(p).getroot(), None
    except (ET.ParseError, ValueError) as exc:
        return None, exc


def _svg_ids(root) -> dict:
    """The elements under the file's XML ``root`` (:func:`_xml_root`) with an id, by id (the paint
    servers' source): the first of each id, a gradient before any other element (ids should be
    unique; drawings do repeat them)."""
    out: dict = {}
    for e in root.iter():
        k = e.get("id")
        if k and (k not in out or (_tag(e).endswith("Gradient") and not _tag(out[k]).endswith("Gradient"))):
            out[k] = e
    return out


def _nested_svg(root) -> str | None:
    """The id ('' without one) of the first shown ``<svg>`` element inside ``root`` (the file's,
    :func:`_xml_root`) -- not inside an element with ``display: none`` or one whose content is drawn
    only by reference (``<defs>``, ``<symbol>``, ...) -- None when there is none (or ``root`` is None:
    the file is not XML, svgelements then says so)."""
    if root is None:
        return None
    stack = [iter(root)]
    while stack:  # depth first, not into what is never drawn where it is (its content is not read)
        e = next(stack[-1], None)
        if e is None:
            stack.pop()
            continue
        if _tag(e) in _NOT_DRAWN or _style_value(e, "display") == "none":
            continue
        if _tag(e) == "svg":
            return e.get("id") or ""
        stack.append(iter(e))
    return None


# elements whose content is drawn only by reference (or not at all): a nested <svg> there is not refused
_NOT_DRAWN = frozenset({"defs", "symbol", "pattern", "mask", "clipPath", "marker", "metadata"})


def _tag(e) -> str:
    return str(e.tag).rsplit("}", 1)[-1]


def _style_value(e, key: str):
    """A presentation attribute of an XML element, its ``style`` declaration first."""
    for decl in str(e.get("style") or "").split(";"):
        k, _, v = decl.partition(":")
        if k.strip() == key:
            return v.strip()
    return e.get(key)


def _offset(text, where: str, what: str = "offset") -> float:
    t = str(text if text is not None else "0").strip()
    try:
        v = float(t[:-1]) / 100.0 if t.endswith("%") else float(t)
    except ValueError:
        raise StrokeError(f"{where}: a gradient stop's {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise StrokeError(f"{where}: a gradient stop's {what} {text!r} is not a finite number")
    return min(1.0, max(0.0, v))


def _gradient(ids: dict, ref: str, where: str):
    """``(kind, attributes, stops (n, 5) of offset, r, g, b, alpha)`` of the gradient ``ref``, its
    ``href`` chain followed (attributes and stops come from the first gradient along it that has them)."""
    from svgelements import Color

    kind, attrs, stops, seen, cur = None, {}, None, set(), ref
    while cur is not None:
        if cur in seen:
            raise StrokeError(f"{where}: the gradient #{ref} refers to itself (through #{cur})")
        seen.add(cur)
        e = ids.get(cur)
        if e is None:
            raise StrokeError(f"{where}: stroke url(#{cur}) names no element of the file")
        if _tag(e) not in ("linearGradient", "radialGradient"):
            raise StrokeError(f"{where}: stroke url(#{cur}) is a <{_tag(e)}>; only gradients are read")
        kind = kind or _tag(e)
        for k in _GRADIENT_KEYS + ("spreadMethod",):
            if e.get(k) is not None:
                attrs.setdefault(k, e.get(k))
        found = [c for c in e if _tag(c) == "stop"]
        if stops is None and found:
            stops, last, here = [], 0.0, f"{where}: gradient #{cur}"
            for c in found:
                col = Color(_style_value(c, "stop-color") or "black")
                a = _offset(_style_value(c, "stop-opacity") or "1", here, "stop-opacity")
                last = max(last, _offset(c.get("offset"), here))  # SVG: offsets never decrease
                rgb = (0.0, 0.0, 0.0) if col.value is None else (col.red / 255, col.green / 255, col.blue / 255)
                stops.append((last, *rgb, a * (1.0 if col.value is None else col.alpha / 255)))
        href = e.get(_XLINK_HREF) or e.get("href")
        cur = href[1:] if href and href.startswith("#") else None
    return kind, attrs, None if stops is None else np.array(stops, np.float64)


def _length(text, default: str, extent: float, bbox: bool, where: str) -> float:
    """A gradient coordinate; a percentage of ``extent`` (the user space's width, height or their
    normalised diagonal) or, in ``objectBoundingBox`` units, of the box's 1."""
    t = str(default if text is None else text).strip()
    try:
        v = float(t[:-1]) / 100.0 * (1.0 if bbox else extent) if t.endswith("%") else float(t)
    except ValueError:
        raise StrokeError(f"{where}: gradient coordinate {text!r} is not a number") from None
    if not math.isfinite(v):
        raise StrokeError(f"{where}: gradient coordinate {text!r} is not a finite number")
    return v


def _gradient_t(kind: str, attrs: dict, g: np.ndarray, bbox: bool, canvas, where: str) -> np.ndarray:
    """The gradient's parameter (before spreading) at points ``g`` (N, 2) of its own space; ``canvas``
    is the user space's size (the viewBox's, else the viewport's) that percentages measure."""
    cw, ch = canvas
    if kind == "linearGradient":
        x1, x2 = (_length(attrs.get(k), d, cw, bbox, where) for k, d in (("x1", "0%"), ("x2", "100%")))
        y1, y2 = (_length(attrs.get(k), "0%", ch, bbox, where) for k in ("y1", "y2"))
        d = np.array([x2 - x1, y2 - y1])
        dd = float(d @ d)
        if dd == 0:  # SVG: the area takes the last stop's colour
            return np.ones(len(g))
        return ((g - [x1, y1]) @ d) / dd
    diag = math.hypot(cw, ch) / math.sqrt(2.0)
    cx = _length(attrs.get("cx"), "50%", cw, bbox, where)
    cy = _length(attrs.get("cy"), "50%", ch, bbox, where)
    r = _length(attrs.get("r"), "50%", diag, bbox, where)
    fx = _length(attrs.get("fx"), str(cx), cw, bbox, where) if attrs.get("fx") is not None else cx
    fy = _length(attrs.get("fy"), str(cy), ch, bbox, where) if attrs.get("fy") is not None else cy
    if _length(attrs.get("fr"), "0", diag, bbox, where) != 0:
        raise StrokeError(f"{where}: a radial gradient with a focal radius (fr) is not read")
    if not r > 0:  # SVG: the area takes the last stop's colour
        return np.ones(len(g))
    # the point lies on the circle of centre f + t (c - f) and radius t r: the larger root
    d = g - [fx, fy]
    e = np.array([cx - fx, cy - fy])
    a = float(e @ e) - r * r
    b = d @ e
    c = np.einsum("ij,ij->i", d, d)
    if abs(a) < 1e-12 * r * r:
        return np.where(b != 0, c / np.where(b != 0, 2 * b, 1.0), 0.0)
    disc = np.sqrt(np.maximum(b * b - a * c, 0.0))
    return np.maximum((b + disc) / a, (b - disc) / a) if a > 0 else (b - disc) / a


def _spread(t: np.ndarray, method) -> np.ndarray:
    m = str(method or "pad").strip()
    if m == "repeat":
        return t - np.floor(t)
    if m == "reflect":
        return 1.0 - np.abs(np.mod(t, 2.0) - 1.0)
    return np.clip(t, 0.0, 1.0)


def _thin(u: np.ndarray, v: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the samples (u (N,), values (N, C)) to keep so that linear interpolation between them
    is within ``tol`` of every sample (Douglas-Peucker on the parameter)."""
    keep = np.zeros(len(u), bool)
    keep[[0, -1]] = True
    todo = [(0, len(u) - 1)]
    while todo:
        a, b = todo.pop()
        if b - a < 2:
            continue
        f = ((u[a + 1 : b] - u[a]) / (u[b] - u[a]))[:, None] if u[b] > u[a] else 0.0
        err = np.abs(v[a + 1 : b] - (v[a] + f * (v[b] - v[a]))).max(axis=1)
        k = int(np.argmax(err))
        if err[k] > tol:
            keep[a + 1 + k] = True
            todo += [(a, a + 1 + k), (a + 1 + k, b)]
    return np.flatnonzero(keep)


def _flattens(ctm) -> bool:
    """Whether an element's transform ``ctm`` is not invertible (it maps the element to a line or a
    point: SVG does not render it) or not finite."""
    from svgelements import Matrix

    m = Matrix(ctm)
    v = (m.a, m.b, m.c, m.d, m.e, m.f)
    return not all(math.isfinite(x) for x in v) or m.a * m.d - m.b * m.c == 0


class _GradientPaint:
    """A ``stroke: url(#id)`` gradient of one element, read at points of its curves (viewport pixels).

    ``ctm`` is the element's transform (invertible: see :func:`_flattens`), ``canvas`` the size of
    its user space (the viewBox's) that ``userSpaceOnUse`` percentages measure."""

    def __init__(self, ids: dict, ref: str, ctm, canvas, where: str):
        self.kind, self.attrs, self.stops = _gradient(ids, ref, where)
        where = f"{where}: gradient #{ref}"
        self.where, self.canvas = where, canvas
        self.bbox = str(self.attrs.get("gradientUnits", "objectBoundingBox")).strip() != "userSpaceOnUse"
        from svgelements import Matrix

        inv = ~Matrix(ctm)
        self.to_user = np.array([[inv.a, inv.c, inv.e], [inv.b, inv.d, inv.f]])
        gt = self.attrs.get("gradientTransform")
        if gt and re.search(r"nan|inf", str(gt), re.IGNORECASE):  # svgelements skips such a number
            raise StrokeError(f"{where}: gradientTransform {gt!r} holds a number that is not finite")
        try:
            m = ~Matrix(gt) if gt else Matrix()
        except Exception:  # svgelements raises ValueError, ZeroDivisionError, ...
            raise StrokeError(f"{where}: gradientTransform {gt!r} is not an invertible transform") from None
        self.to_gradient = np.array([[m.a, m.c, m.e], [m.b, m.d, m.f]])
        if not np.all(np.isfinite(self.to_gradient)):  # e.g. 1e400
            raise StrokeError(f"{where}: gradientTransform {gt!r} holds a number that is not finite")
        self.box = None

    @property
    def none(self) -> bool:
        """No stops: SVG paints nothing."""
        return self.stops is None

    def fit_box(self, curves) -> None:
        """The element's bounding box in its user space (for ``objectBoundingBox`` units), from its curves."""
        pts = np.concatenate([self._user(c.evaluate(c.sample_params(GRADIENT_SAMPLES))) for c in curves])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if self.bbox and len(self.stops) > 1 and np.any(hi - lo <= 0):  # SVG: then a bbox gradient paints nothing
            raise StrokeError(
                f"{self.where}: a gradient in objectBoundingBox units on a shape of no width or height "
                "paints nothing (SVG's rule); give the gradient gradientUnits='userSpaceOnUse'"
            )
        self.box = lo, hi

    def _user(self, xy):
        return xy @ self.to_user[:, :2].T + self.to_user[:, 2]

    def rgba(self, xy: np.ndarray) -> np.ndarray:
        """The gradient's colour and alpha (N, 4) at viewport points ``xy`` (N, 2)."""
        q = self._user(xy)
        if self.bbox:
            lo, hi = self.box
            q = (q - lo) / np.where(hi > lo, hi - lo, 1.0)  # (one stop: any box)
        g = q @ self.to_gradient[:, :2].T + self.to_gradient[:, 2]
        t = _spread(
            _gradient_t(self.kind, self.attrs, g, self.bbox, self.canvas, self.where), self.attrs.get("spreadMethod")
        )
        s = self.stops
        return np.stack([np.interp(t, s[:, 0], s[:, c]) for c in range(1, 5)], axis=1)


def _gradient_style(paint: _GradientPaint, curve, profile):
    """``(color, color_profile, profile, alpha)`` of a subpath stroked with ``paint``: its colours sampled
    along the curve and thinned to the nodes that matter (:data:`GRADIENT_TOLERANCE`), its stops'
    opacities multiplied into the opacity factors of ``profile`` (the taper and fade) at the union of
    their nodes, or, where they are one opacity all along, returned as ``alpha`` for the style's opacity
    (a uniform stroke: one stop is one colour)."""
    u = curve.sample_params(GRADIENT_SAMPLES)
    c = paint.rgba(curve.evaluate(u))
    keep = _thin(u, c, GRADIENT_TOLERANCE)
    color = tuple(float(x) for x in c[:, :3].mean(axis=0))
    cp = None
    if np.ptp(c[:, :3], axis=0).max() > GRADIENT_TOLERANCE:
        cp = tuple(zip(u[keep], *c[keep, :3].T))
    alpha = float(c[:, 3].mean())
    if np.ptp(c[:, 3]) <= GRADIENT_TOLERANCE:
        return color, cp, profile, alpha
    ka = _thin(u, c[:, 3:], GRADIENT_TOLERANCE)
    n = None if profile is None else np.asarray(profile, np.float64)
    uu = u[ka] if n is None else np.union1d(u[ka], n[:, 0])
    wf = np.ones(len(uu)) if n is None else np.interp(uu, n[:, 0], n[:, 1])
    of = np.interp(uu, u, c[:, 3]) * (1.0 if n is None else np.interp(uu, n[:, 0], n[:, 2]))
    return color, cp, tuple(zip(uu, wf, of)), 1.0


def read_svg(path, *, strict: bool = False) -> KeyFrame:
    """Read an SVG drawing; see the module docstring for what is kept.

    An element with malformed path data or nothing to draw is left out with a
    :class:`DroppedElementWarning` naming it, or, with ``strict``, refused
    (:class:`StrokeError`).  More than :data:`MAX_POINTS` points are refused
    before parsing.
    """
    p = os.fspath(path)
    _check_file(p)
    npts = _count_points(p)
    if npts > MAX_POINTS:
        raise StrokeError(
            f"{p}: the drawing holds about {npts:,} points, more than the {MAX_POINTS:,} a key "
            "frame may have (simplify the drawing)"
        )
    root, not_xml = _xml_root(p)  # parsed once: for nested <svg> elements and the paint servers
    nested = _nested_svg(root)  # before svgelements, which takes a zero-size one for the root
    if nested is not None:
        raise StrokeError(
            f"{p}: a nested <svg> element{'' if not nested else f' {nested!r}'} is not read (its viewport "
            "would clip what it holds, and lengths in it measure its own viewBox, not the root's); put "
            "its content in a <g transform=...> of the root"
        )
    svgelements = require("svgelements", "reading SVG")
    SVG, Path, Shape = svgelements.SVG, svgelements.Path, svgelements.Shape
    try:
        svg = SVG.parse(p, reify=True)
    except Exception as exc:  # svgelements raises ElementTree.ParseError, ValueError, ...
        raise StrokeError(f"{p}: not a readable SVG file ({type(exc).__name__}: {exc})") from None
    try:
        width, height = float(svg.width), float(svg.height)
    except (TypeError, ValueError, AttributeError):  # AttributeError: the root is not an <svg>
        raise StrokeError(f"{p}: the <svg> element has no usable width/height") from None
    if not (width > 0 and height > 0 and math.isfinite(width) and math.isfinite(height)):
        raise StrokeError(f"{p}: the <svg> element has no usable width/height ({width} x {height})")
    frame = _float_attr(svg, "data-frame", p)
    canvas = (width, height)
    vb = svg.viewbox  # userSpaceOnUse percentages measure the user space: the viewBox, else the viewport
    user_size = (float(vb.width), float(vb.height)) if vb is not None and vb.width and vb.height else canvas
    strokes: list[Stroke2D] = []
    used: set[str] = set()
    try:
        elements = list(svg.elements())
    except Exception as exc:
        raise StrokeError(f"{p}: cannot read the SVG elements ({type(exc).__name__}: {exc})") from None
    plain = ids = None  # for gradient strokes: the elements' own transforms and the paint servers
    for index, el in enumerate(elements):
        if not isinstance(el, Shape):
            continue
        if el.values.get("visibility") == "hidden" or el.values.get("display") == "none":
            continue
        base = el.id or f"stroke-{len(strokes)}"
        d = el.values.get("d") if type(el).__name__ == "Path" else None
        bad = path_data_problem(str(d)) if d is not None else None
        if bad:
            _drop(p, base, f"malformed path data ({bad})", strict)
            continue
        try:
            path = Path(el)
        except Exception as exc:
            raise StrokeError(f"{p}: element {base!r} has bad geometry ({type(exc).__name__}: {exc})") from None
        opacity = _float_attr(el, "opacity", p, 1.0)
        sc = _svg_color(el.stroke)
        fc = _svg_color(el.fill)
        # a gradient stroke is read along the curve (below); a fill's paint server is not drawn
        paint, twin = None, None
        # the element's own transform, from svgelements' unreified pass: for a gradient, and to
        # check one that may flatten it (its stroke width reified to 0, or one that does not scale)
        rw = el.stroke_width
        if _paint_ref(el) is not None or not (rw is not None and rw > 0) or "vector-effect" in el.values:
            if plain is None:
                if root is None:  # (svgelements read what ElementTree did not)
                    raise StrokeError(f"{p}: not a readable SVG file ({not_xml})")
                plain, ids = list(SVG.parse(p, reify=False).elements()), _svg_ids(root)
            twin = plain[index] if index < len(plain) else None
            if twin is None or type(twin) is not type(el) or twin.id != el.id:  # pragma: no cover - svgelements' order
                raise StrokeError(f"{p}: element {base!r}: cannot find its own transform")
            if _flattens(twin.transform):  # SVG renders neither its stroke nor its fill
                _drop(p, base, "its transform flattens it (not invertible: SVG does not render it)", strict)
                continue
        if _paint_ref(el) is not None:
            paint = _GradientPaint(ids, _paint_ref(el), twin.transform, user_size, f"{p}: element {base!r}")
            if paint.none:
                sc, paint = None, None
        elif str(el.values.get("stroke", "")).strip().startswith("url("):
            sc = None
        if str(el.values.get("fill", "")).strip().startswith("url("):
            fc = None
        # the 8-bit alpha of a parsed colour loses precision: prefer the attributes
        if sc and el.values.get("stroke-opacity") is not None:
            sc = sc[0], _float_attr(el, "stroke-opacity", p)
        if fc and el.values.get("fill-opacity") is not None:
            fc = fc[0], _float_attr(el, "fill-opacity", p)
        sw = el.stroke_width if el.stroke_width is not None else 1.0
        try:
            sw = float(sw)
        except (TypeError, ValueError):
            raise StrokeError(f"{p}: element {base!r}: stroke-width {sw!r} is not a number") from None
        if str(el.values.get("stroke-width", "")).strip().endswith("%"):
            # SVG: a percentage of the viewport's normalised diagonal, sqrt((w^2 + h^2) / 2);
            # svgelements takes it of the diagonal itself
            sw /= math.sqrt(2.0)
        style_kw = dict(
            color=sc[0] if sc else (0.0, 0.0, 0.0),
            opacity=min(1.0, max(0.0, (sc[1] if sc else 0.0) * opacity)),
            width=sw if sc else 0.0,
            fill=fc[0] if fc else None,
            fill_opacity=min(1.0, max(0.0, (fc[1] if fc else 1.0) * opacity)),
            canvas_width=width,
        )
        depth = _depth_attr(el, p, base)
        taper, fade = _factors_attr(el, "data-taper", p, base), _factors_attr(el, "data-fade", p, base)
        hint = _float_attr(el, "data-depth-hint", p)
        if hint is not None and hint <= 0:
            raise StrokeError(f"{p}: element {base!r}: data-depth-hint must be positive, got {hint}")
        try:
            subs = list(_subpaths(path, p, base))
        except StrokeError as exc:
            raise StrokeError(f"{p}: element {base!r}: {exc}") from None
        if not subs:
            _drop(p, base, "has nothing to draw (no segment)", strict)
            continue
        emission = _emission(el.values, f"{p}: element {base!r}")
        if emission is not None and any(c for _, c in subs):
            raise StrokeError(f"{p}: element {base!r}: data-emit needs an open path (a closed one has no free end)")
        if depth is not None and len(depth) > 1 and len(subs) > 1:
            raise StrokeError(
                f"{p}: element {base!r}: a data-depth list needs a path of one subpath, this one has {len(subs)}"
            )
        made = []
        for n, (pieces, closed) in enumerate(subs):
            name = base if n == 0 else f"{base}.{n}"
            while name in used:
                name += "_"
            used.add(name)
            pts, w, knots = bezier_nurbs(pieces, tol=1e-6)
            if any(f is not None and len(f) > 2 for f in (taper, fade)) and len(subs) > 1:
                raise StrokeError(
                    f"{p}: element {base!r}: a data-taper or data-fade per node needs a path of one subpath, "
                    f"this one has {len(subs)}"
                )
            st = StrokeStyle(
                **{
                    **style_kw,
                    "fill": style_kw["fill"] if closed else None,
                    "profile": _node_profile(taper, fade, len(pieces), p, base),
                }
            )
            made.append(
                Stroke2D(
                    pts,
                    weights=w,
                    degree=3,
                    knots=knots,
                    closed=closed,
                    style=st,
                    name=name,
                    depth=None if depth is None else _node_depths(depth, len(pieces), p, base),
                    canvas=canvas,
                    depth_hint=hint,
                    emission=emission,
                )
            )
        if paint is not None and sc:
            paint.fit_box(made)
            for k, c in enumerate(made):
                color, cp, prof, alpha = _gradient_style(paint, c, c.style.profile)
                st = dataclasses.replace(
                    c.style, color=color, color_profile=cp, profile=prof, opacity=c.style.opacity * alpha
                )
                made[k] = c.replace(style=st)
        strokes += made
    if not strokes:
        raise StrokeError(
            f"{p}: the drawing has no strokes (path, line, polyline, polygon, circle, ellipse or rect elements)"
        )
    return KeyFrame(tuple(strokes), width, height, frame, p)


# -- JSON -----------------------------------------------------------------------------------


def _stroke_to_json(s) -> dict:
    d = {
        "name": s.name,
        "degree": s.degree,
        "points": s.points.tolist(),
        "weights": s.weights.tolist(),
        "knots": s.knots.tolist(),
        "closed": s.closed,
        "style": s.style.to_dict(),
    }
    if getattr(s, "depth", None) is not None:
        d["depth"] = s.depth.tolist() if isinstance(s.depth, np.ndarray) else s.depth
    if getattr(s, "depth_hint", None) is not None:
        d["depth_hint"] = s.depth_hint
    e = getattr(s, "emission", None)
    if e is not None:
        d["emit"] = e.end
        if e.trail is not None:
            d["trail"] = e.trail
        d["air"] = e.air
    return d


def write_strokes_json(path, strokes, *, width: float, height: float, frame: float | None = None) -> None:
    """Write 2D strokes in the ``vdbflow.strokes`` JSON format (temporary name, then rename): version 1
    when no stroke is emitted (readable by older vdbflow), else :data:`JSON_VERSION`."""
    p = os.fspath(path)
    strokes = list(strokes)
    doc = {
        "schema": JSON_SCHEMA,
        "version": JSON_VERSION if any(getattr(s, "emission", None) is not None for s in strokes) else 1,
        "width": float(width),
        "height": float(height),
        "frame": frame,
        "strokes": [_stroke_to_json(s) for s in strokes],
    }
    tmp = p + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=1)
    os.replace(tmp, p)


def read_strokes_json(path) -> KeyFrame:
    """Read a ``vdbflow.strokes`` JSON file (see ``docs/strokes.md``)."""
    p = os.fspath(path)
    _check_file(p)
    try:
        with open(p, "rb") as f:
            doc = json.loads(f.read().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StrokeError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != JSON_SCHEMA:
        raise StrokeError(
            f"{p}: not a {JSON_SCHEMA!r} file (schema {doc.get('schema') if isinstance(doc, dict) else None!r})"
        )
    version = doc.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise StrokeError(f"{p}: bad version {version!r}")
    if version > JSON_VERSION:
        raise StrokeError(f"{p}: version {version} is newer than this vdbflow reads ({JSON_VERSION})")
    try:
        width, height = float(doc["width"]), float(doc["height"])
    except (KeyError, TypeError, ValueError):
        raise StrokeError(f"{p}: needs numeric 'width' and 'height'") from None
    if not (width > 0 and height > 0 and math.isfinite(width) and math.isfinite(height)):
        raise StrokeError(f"{p}: 'width' and 'height' must be positive")
    frame = doc.get("frame")
    if frame is not None and (isinstance(frame, bool) or not isinstance(frame, (int, float))):
        raise StrokeError(f"{p}: 'frame' must be a number or null")
    items = doc.get("strokes")
    if not isinstance(items, list) or not items:
        raise StrokeError(f"{p}: 'strokes' must be a non-empty list")
    known = {"name", "degree", "points", "weights", "knots", "closed", "style", "depth", "depth_hint"}
    if version >= 2:
        known |= {"emit", "trail", "air"}
    npts = sum(len(s["points"]) for s in items if isinstance(s, dict) and isinstance(s.get("points"), list))
    if npts > MAX_POINTS:
        raise StrokeError(f"{p}: the strokes hold {npts:,} points, more than the {MAX_POINTS:,} a key frame may have")
    strokes = []
    for i, s in enumerate(items):
        where = f"{p}: stroke {i}"
        if not isinstance(s, dict):
            raise StrokeError(f"{where}: must be an object")
        extra = set(s) - known
        if extra:
            raise StrokeError(f"{where}: unknown keys {sorted(extra)}")
        if "points" not in s:
            raise StrokeError(f"{where}: has no 'points'")
        try:
            pts = np.asarray(s["points"], dtype=np.float64)
            w = None if s.get("weights") is None else np.asarray(s["weights"], dtype=np.float64)
            kn = None if s.get("knots") is None else np.asarray(s["knots"], dtype=np.float64)
        except (TypeError, ValueError):
            raise StrokeError(f"{where}: points, weights and knots must be numbers") from None
        name = s.get("name", f"stroke-{i}")
        if not isinstance(name, str):
            raise StrokeError(f"{where}: 'name' must be a string")
        degree = s.get("degree", 3)
        closed = s.get("closed", False)
        if not isinstance(closed, bool):
            raise StrokeError(f"{where}: 'closed' must be true or false")
        emission = _emission(s, f"{where} ({name!r})", ("emit", "trail", "air"))
        try:
            style = StrokeStyle.from_dict(s.get("style", {}) or {})
            if style.canvas_width is None:
                style = StrokeStyle(**{**style.to_dict(), "canvas_width": width})
            strokes.append(
                Stroke2D(
                    pts,
                    weights=w,
                    degree=degree,
                    knots=kn,
                    closed=closed,
                    style=style,
                    name=name,
                    depth=s.get("depth"),
                    canvas=(width, height),
                    depth_hint=s.get("depth_hint"),
                    emission=emission,
                )
            )
        except StrokeError as exc:
            raise StrokeError(f"{where} ({name!r}): {exc}") from None
        except (TypeError, ValueError) as exc:
            raise StrokeError(f"{where} ({name!r}): {exc}") from None
    return KeyFrame(tuple(strokes), width, height, None if frame is None else float(frame), p)

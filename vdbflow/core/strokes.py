"""Strokes: frozen rational NURBS curves with a drawing style.

This module owns

* :class:`StrokeStyle` -- colour, opacity, width and fill of a stroke, and how they vary along it;
* :class:`Emission` -- what makes a stroke *emitted* (a trail): its attached end,
  its duration and the air that moves what it left behind (``docs/strokes.md``);
* :class:`Stroke` -- a NURBS curve in world space, control points ``(K, 3)``;
* :class:`Stroke2D` -- the same in the pixel space of a key-frame drawing,
  control points ``(K, 2)``, with an optional explicit depth;
* :func:`strokes_over_time` -- key-frame strokes with their control points
  replaced by advected positions, one list per time;
* :func:`evaluate_nurbs` -- vectorised rational NURBS evaluation,
  ``C(u) = sum_i N_ip(u) w_i P_i / sum_i N_ip(u) w_i`` (thesis eq. 5.1),
  done on homogeneous coordinates with :func:`bspline_basis` (de Boor's recursion, bit for bit
  :class:`scipy.interpolate.BSpline`'s values);
* exact constructors: lines, quadratic and cubic Béziers become degree-3
  pieces of one clamped NURBS with knots of multiplicity 3 at the joins
  (:func:`bezier_nurbs`); elliptical arcs and circles become *rational*
  pieces (quarter arcs as rational quadratics, degree-elevated exactly to
  cubics) with weights (:func:`arc_pieces`, :func:`circle_nurbs`).

A curve is *clamped* (first and last knots repeated ``degree + 1`` times), so
it starts at its first control point and ends at its last; a ``closed``
stroke ends where it starts (its last control point repeats the first).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import ClassVar, Sequence

import numpy as np

from .errors import RenderError, StrokeError
from .limits import check_allocation

__all__ = [
    "StrokeStyle",
    "Emission",
    "EMIT_ENDS",
    "AIRS",
    "Stroke",
    "Stroke2D",
    "evaluate_nurbs",
    "bspline_basis",
    "greville",
    "line_piece",
    "quadratic_piece",
    "cubic_piece",
    "arc_pieces",
    "bezier_nurbs",
    "circle_nurbs",
    "strokes_over_time",
    "profile_at_points",
    "color_profile_at_points",
    "linear_from_srgb",
    "srgb_from_linear",
]

#: the largest number of control points a stroke may have
MAX_CONTROL_POINTS = 1_000_000


#: the ends an emitted stroke may be attached by
EMIT_ENDS = ("start", "end")
#: the kinds of air (``"wind=X,Y,Z"`` carries its velocity)
AIRS = ("world", "camera", "wind")


def _color(value, what: str) -> tuple[float, float, float]:
    try:
        c = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise StrokeError(f"{what} must be three numbers in 0..1, got {value!r}") from None
    if len(c) != 3 or not all(0.0 <= x <= 1.0 for x in c):
        raise StrokeError(f"{what} must be three numbers in 0..1, got {value!r}")
    return c


def _positive_field(obj, name: str, message: str) -> None:
    """Check that the optional field ``name`` of a frozen dataclass is None or a finite number > 0,
    and store it as a float; else raise StrokeError(``message``, got ...)."""
    value = getattr(obj, name)
    if value is None:
        return
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v <= 0:
        raise StrokeError(f"{message}, got {value!r}")
    object.__setattr__(obj, name, v)


@dataclass(frozen=True)
class Emission:
    """What makes a stroke *emitted*: a trail left behind by its attached end (frozen).

    Parameters
    ----------
    end : {"start", "end"}
        The end of the curve attached to the character (the anchor).
    trail : float or None
        The trail's duration in seconds (> 0); None: chosen at the key from the
        drawn length and the time the anchor took to travel it on screen (see ``docs/strokes.md``).
    air : str
        What the air does with what was emitted: ``"world"`` (it stays), ``"camera"``
        (rigid with the camera) or ``"wind=X,Y,Z"`` (drifts at that world velocity,
        world units per second).  Stored normalised (``"wind=1,0,0"``).
    """

    end: str
    trail: float | None = None
    air: str = "world"

    def __post_init__(self) -> None:
        if self.end not in EMIT_ENDS:
            raise StrokeError(f"emit must be 'start' or 'end', got {self.end!r}")
        if self.trail is not None:
            _positive_field(self, "trail", "the trail's duration must be a positive number of seconds")
        object.__setattr__(self, "air", _air(self.air))

    @property
    def air_kind(self) -> str:
        """``"world"``, ``"camera"`` or ``"wind"``."""
        return self.air.split("=", 1)[0]

    @property
    def wind(self) -> np.ndarray | None:
        """The wind's world velocity (3,), or None when the air is not wind."""
        if self.air_kind != "wind":
            return None
        return np.array([float(x) for x in self.air.split("=", 1)[1].split(",")])

    @classmethod
    def parse(cls, emit, trail=None, air=None) -> "Emission":
        """From the key frame's text: ``emit`` ("start"/"end"), ``trail`` (``"0.45s"``, ``"0.45"`` or a
        number, seconds) and ``air`` ("world", "camera", "wind=X,Y,Z"); StrokeError on bad values."""
        e = str(emit).strip().lower() if isinstance(emit, str) else emit
        return cls(e, _trail_seconds(trail), "world" if air is None else air)


def _trail_seconds(value) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool):
        raise StrokeError(f"trail must be a duration in seconds (e.g. 0.45s), got {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    text = str(value).strip().lower()
    num = text[:-1].strip() if text.endswith("s") else text
    try:
        return float(num)
    except ValueError:
        raise StrokeError(f"trail must be a duration in seconds (e.g. 0.45s), got {value!r}") from None


def _air(value) -> str:
    """The normalised air of an :class:`Emission` (StrokeError when it is none of the kinds)."""
    text = str(value).strip().lower() if isinstance(value, str) else None
    if text in ("world", "camera"):
        return text
    if text is not None and text.startswith("wind="):
        parts = [x for x in re.split(r"[\s,]+", text[5:].strip()) if x]
        try:
            w = [float(x) for x in parts]
        except ValueError:
            w = []
        if len(w) == 3 and all(math.isfinite(x) for x in w):
            return "wind=" + ",".join(repr(x) for x in w)
    raise StrokeError(f"air must be 'world', 'camera' or 'wind=X,Y,Z' (world units/s), got {value!r}")


def _check_emission(obj) -> None:
    e = obj.emission
    if e is not None and not isinstance(e, Emission):
        raise StrokeError(f"stroke {obj.name!r}: emission must be an Emission or None, got {e!r}")
    if e is not None and obj.closed:
        raise StrokeError(f"stroke {obj.name!r}: a closed stroke cannot be emitted (it has no free end)")


@dataclass(frozen=True)
class StrokeStyle:
    """How a stroke is drawn.

    Parameters
    ----------
    color : tuple of 3 float
        Stroke colour, sRGB-encoded, each in 0..1.
    opacity : float
        Stroke opacity 0..1 (0 draws no outline).
    width : float
        Outline width in pixels of the key-frame canvas (scaled by
        ``render width / canvas_width`` when rendered at another size).
    fill : tuple of 3 float or None
        Fill colour of a closed stroke, or None for no fill.
    fill_opacity : float
        Fill opacity 0..1.
    canvas_width : float or None
        Width in pixels of the canvas ``width`` is measured on; None means
        "the render width".
    width_depth : float or None
        If given, ``width`` is the width at this depth and the drawn width
        scales as ``width_depth / depth`` (lines thin out as they recede, as
        a world-space width would); None keeps the width constant on screen.
    profile : tuple of (u, width factor, opacity factor) or None
        Width and opacity along the stroke: nodes at increasing curve parameters ``u`` (the
        stroke's own, so they stay on the same material as it is carried and refit; an emitted
        stroke's trail has at age ``s`` the drawn stroke's parameter at arc fraction ``s``, so
        its profile is read as age), interpolated linearly between them and held beyond them.
        At ``u`` the outline is ``width * factor`` wide and ``opacity * factor`` opaque (at most
        1); factors are finite and >= 0.  None (the default): the same width and opacity all
        along.  :func:`profile_at_points` makes one from per-control-point values.
    color_profile : tuple of (u, r, g, b) or None
        Colour along the stroke: nodes at increasing curve parameters ``u`` (read as the
        ``profile`` is: material, and age on an emitted trail), sRGB-encoded colours in 0..1,
        interpolated linearly (in sRGB, as an SVG gradient) and held beyond them; where given it
        replaces ``color`` on the outline (``color`` stays the stroke's one colour where one is
        needed, e.g. a Grease Pencil material).  None (the default): ``color`` all along.
    """

    color: tuple = (0.0, 0.0, 0.0)
    opacity: float = 1.0
    width: float = 1.0
    fill: tuple | None = None
    fill_opacity: float = 1.0
    canvas_width: float | None = None
    width_depth: float | None = None
    profile: tuple | None = None
    color_profile: tuple | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "color", _color(self.color, "stroke colour"))
        object.__setattr__(self, "profile", _profile(self.profile))
        object.__setattr__(self, "color_profile", _color_profile(self.color_profile))
        if self.fill is not None:
            object.__setattr__(self, "fill", _color(self.fill, "fill colour"))
        for name in ("opacity", "fill_opacity"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise StrokeError(f"{name} must be in 0..1, got {v}")
            object.__setattr__(self, name, v)
        w = float(self.width)
        if not math.isfinite(w) or w < 0:
            raise StrokeError(f"stroke width must be a finite number >= 0, got {self.width!r}")
        object.__setattr__(self, "width", w)
        _positive_field(self, "canvas_width", "canvas width must be positive")
        _positive_field(self, "width_depth", "width depth must be positive")

    def to_dict(self) -> dict:
        """A JSON-ready dict (the ``style`` object of the stroke file format)."""
        return {
            "color": list(self.color),
            "opacity": self.opacity,
            "width": self.width,
            "fill": None if self.fill is None else list(self.fill),
            "fill_opacity": self.fill_opacity,
            "canvas_width": self.canvas_width,
            "width_depth": self.width_depth,
            **({} if self.profile is None else {"profile": [list(n) for n in self.profile]}),
            **({} if self.color_profile is None else {"color_profile": [list(n) for n in self.color_profile]}),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "StrokeStyle":
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`StrokeError`."""
        if not isinstance(d, dict):
            raise StrokeError(f"a stroke style must be an object, got {type(d).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - known
        if extra:
            raise StrokeError(f"unknown style keys {sorted(extra)}; known: {sorted(known)}")
        return cls(**d)

    def factors_at(self, u) -> tuple[np.ndarray, np.ndarray]:
        """``(width factors (M,), opacity factors (M,))`` of the :attr:`profile` at parameters ``u``
        (M,); ones without a profile."""
        uu = np.asarray(u, dtype=np.float64).reshape(-1)
        if self.profile is None:
            return np.ones(len(uu)), np.ones(len(uu))
        n = np.asarray(self.profile, dtype=np.float64)
        return np.interp(uu, n[:, 0], n[:, 1]), np.interp(uu, n[:, 0], n[:, 2])

    def colors_at(self, u) -> np.ndarray:
        """The outline's colours (M, 3) at parameters ``u`` (M,): the :attr:`color_profile`
        interpolated, or ``color`` everywhere without one."""
        uu = np.asarray(u, dtype=np.float64).reshape(-1)
        if self.color_profile is None:
            return np.tile(np.asarray(self.color, np.float64), (len(uu), 1))
        n = np.asarray(self.color_profile, dtype=np.float64)
        return np.stack([np.interp(uu, n[:, 0], n[:, c]) for c in (1, 2, 3)], axis=1)

    @property
    def varies(self) -> bool:
        """True when width, opacity or colour vary along the stroke."""
        return self.profile is not None or self.color_profile is not None


def _nodes(value, what: str, columns: str, values: str, top: float, rows: str = "nodes"):
    """A style's nodes along the stroke (``what``: its name; ``columns``: what a row holds) checked and
    stored as a tuple of float tuples: finite, increasing parameters, values in ``values``
    (0..``top``); None stays None."""
    if value is None:
        return None
    k = columns.count(",") + 1
    try:
        n = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise StrokeError(f"a style's {what} must be ({columns}) {rows}, got {value!r}") from None
    if n.ndim != 2 or n.shape[1] != k or len(n) < 1:
        raise StrokeError(f"a style's {what} must be ({columns}) {rows}, got shape {n.shape}")
    if not np.all(np.isfinite(n)) or np.any(n[:, 1:] < 0) or np.any(n[:, 1:] > top):
        raise StrokeError(f"a style's {what} needs finite parameters and {values}")
    if np.any(np.diff(n[:, 0]) < 0):
        raise StrokeError(f"a style's {what} needs increasing parameters")
    return tuple(tuple(float(x) for x in row) for row in n)


def _profile(value):
    """A style's ``profile`` checked and stored as a tuple of float triples (None stays None)."""
    return _nodes(value, "profile", "u, width factor, opacity factor", "factors >= 0", math.inf, "triples")


def _color_profile(value):
    """A style's ``color_profile`` checked and stored as a tuple of float quadruples (None stays None)."""
    return _nodes(value, "colour profile", "u, r, g, b", "colours in 0..1", 1.0)


def profile_at_points(knots, degree: int, widths=None, opacities=None) -> tuple | None:
    """A :attr:`StrokeStyle.profile` from values at a curve's control points (a Grease Pencil
    stroke's per-point radius and opacity), each at the point's Greville abscissa (its parameter on a
    degree-1 curve), as factors of their mean.

    Parameters
    ----------
    knots : ndarray of shape (K + degree + 1,)
    degree : int
    widths, opacities : ndarray of shape (K,) or None
        Per-point values (None: uniform).

    Returns
    -------
    tuple or None
        The profile, and None when both are uniform (to 1e-9 of their mean), so a uniform stroke
        keeps the uniform style.
    """
    u = greville(knots, degree)
    k = len(u)

    def factors(v):
        if v is None:
            return np.ones(k), True
        a = np.asarray(v, dtype=np.float64).reshape(-1)
        if len(a) != k:
            raise StrokeError(f"{len(a)} values for a curve of {k} control points")
        m = float(a.mean())
        if not (m > 0 and math.isfinite(m)):
            return np.ones(k), True
        f = a / m
        return f, bool(np.all(np.abs(f - 1.0) <= 1e-9))

    wf, w_flat = factors(widths)
    of, o_flat = factors(opacities)
    if w_flat and o_flat:
        return None
    return _profile(np.stack([u, wf, of], axis=1))


def color_profile_at_points(knots, degree: int, colors) -> tuple | None:
    """A :attr:`StrokeStyle.color_profile` from colours (K, 3) at a curve's control points (a Grease
    Pencil stroke's vertex colours), each at the point's Greville abscissa; None when they are all the
    same (to 1e-9), so a one-colour stroke keeps the uniform style."""
    u = greville(knots, degree)
    c = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    if len(c) != len(u):
        raise StrokeError(f"{len(c)} colours for a curve of {len(u)} control points")
    if np.all(np.abs(c - c[:1]) <= 1e-9):
        return None
    return _color_profile(np.concatenate([u[:, None], np.clip(c, 0.0, 1.0)], axis=1))


def linear_from_srgb(c) -> np.ndarray:
    """sRGB-encoded colours in 0..1 (a style's, any shape) -> linear sRGB (the rendering colour space
    of USD's ``displayColor`` and Blender's colours), the sRGB transfer function decoded."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def srgb_from_linear(c) -> np.ndarray:
    """Linear sRGB colours (any shape) -> sRGB-encoded in 0..1, clipped: :func:`linear_from_srgb`'s inverse."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


# -- NURBS evaluation -----------------------------------------------------------------------


def clamped_uniform_knots(count: int, degree: int) -> np.ndarray:
    """Clamped knots on 0..1 with uniform interior knots for ``count`` control points."""
    if count < degree + 1:
        raise StrokeError(f"a degree-{degree} curve needs at least {degree + 1} control points, got {count}")
    inner = np.linspace(0.0, 1.0, count - degree + 1)
    return np.concatenate([np.zeros(degree), inner, np.ones(degree)])


def _check_nurbs(points, weights, degree, knots, dim: int, name: str):
    p = np.array(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != dim:
        raise StrokeError(f"stroke {name!r}: control points must have shape (K, {dim}), got {p.shape}")
    k = len(p)
    if k > MAX_CONTROL_POINTS:
        raise StrokeError(f"stroke {name!r}: {k} control points is more than {MAX_CONTROL_POINTS}")
    if not np.all(np.isfinite(p)):
        raise StrokeError(f"stroke {name!r}: control points must be finite")
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or not 1 <= degree <= 9:
        raise StrokeError(f"stroke {name!r}: degree must be an integer 1..9, got {degree!r}")
    degree = int(degree)
    if k < degree + 1:
        raise StrokeError(
            f"stroke {name!r}: a degree-{degree} curve needs at least {degree + 1} control points, got {k}"
        )
    w = np.ones(k) if weights is None else np.array(weights, dtype=np.float64).reshape(-1)
    if w.shape != (k,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise StrokeError(f"stroke {name!r}: weights must be {k} positive finite numbers")
    t = clamped_uniform_knots(k, degree) if knots is None else np.array(knots, dtype=np.float64).reshape(-1)
    if t.shape != (k + degree + 1,):
        raise StrokeError(
            f"stroke {name!r}: {k} control points of degree {degree} need {k + degree + 1} knots, got {t.size}"
        )
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise StrokeError(f"stroke {name!r}: knots must be finite and non-decreasing")
    if t[degree] >= t[k]:
        raise StrokeError(f"stroke {name!r}: the knot vector has an empty domain")
    for a in (p, w, t):
        a.setflags(write=False)
    return p, w, degree, t


def greville(knots, degree: int, count: int | None = None) -> np.ndarray:
    """The Greville abscissae of a B-spline's control points: each the mean of the ``degree`` knots
    after its first (its parameter on a degree-1 curve); degree 0: the knots themselves.

    Parameters
    ----------
    knots : ndarray of shape (K + degree + 1,)
    degree : int
    count : int or None
        The control points ``K`` (default: from the knots).

    Returns
    -------
    ndarray of shape (K,)
    """
    kn = np.asarray(knots, dtype=np.float64).reshape(-1)
    p = int(degree)
    k = len(kn) - p - 1 if count is None else int(count)
    if p == 0:
        return kn[:k].copy()
    return kn[np.arange(k)[:, None] + np.arange(1, p + 1)[None, :]].mean(axis=1)


def bspline_basis(knots, degree: int, u) -> tuple[np.ndarray, np.ndarray]:
    """The B-spline basis functions that are non-zero at parameters ``u`` (de Boor's recursion).

    The same arithmetic, in the same order, as :class:`scipy.interpolate.BSpline` (its
    ``_deBoor_D``, with ``extrapolate=True``): the values equal scipy's bit for bit
    (``tests/test_strokes.py``), without importing ``scipy.interpolate`` (0.3-0.6 s of a new
    process's start-up).

    Parameters
    ----------
    knots : ndarray of shape (K + degree + 1,)
        Non-decreasing knot vector.
    degree : int
    u : ndarray of shape (M,)
        Parameters inside the domain ``[knots[degree], knots[K]]`` (or NaN).

    Returns
    -------
    basis : ndarray of shape (M, degree + 1)
        ``basis[m, a]`` is ``N_{first[m] + a}(u[m])``.
    first : ndarray of shape (M,) int64
        The index of the first of them: the span ``knots[first + degree] <= u < knots[first + degree + 1]``
        (the last span for the domain's upper end).
    """
    t = np.asarray(knots, dtype=np.float64)
    x = np.asarray(u, dtype=np.float64).reshape(-1)
    k = int(degree)
    n = len(t) - k - 1
    ell = np.clip(np.searchsorted(t, x, side="right") - 1, k, n - 1)
    h = np.zeros((len(x), k + 1))
    h[:, 0] = 1.0
    for j in range(1, k + 1):
        saved = np.zeros(len(x))
        for i in range(1, j + 1):
            xb, xa = t[ell + i], t[ell + i - j]
            same = xb == xa
            w = h[:, i - 1] / np.where(same, 1.0, xb - xa)
            h[:, i - 1] = np.where(same, saved, saved + w * (xb - x))
            saved = np.where(same, 0.0, w * (x - xa))
        h[:, j] = saved
    h[np.isnan(x)] = np.nan  # scipy's value for a NaN parameter
    return h, ell - k


def nurbs_basis(knots, degree: int, count: int, u) -> tuple[np.ndarray, np.ndarray]:
    """The basis :func:`evaluate_nurbs` evaluates a curve of ``count`` control points with at ``u``
    (clipped to its domain): :func:`bspline_basis`'s ``(basis, first)``, for ``basis=`` of curves that
    share the knots (the same curve at other times)."""
    t = np.asarray(knots, dtype=np.float64)
    if t.ndim != 1 or len(t) != int(count) + int(degree) + 1:
        raise StrokeError(
            f"{int(count)} control points of degree {degree} need {int(count) + int(degree) + 1} knots, got {t.shape}"
        )
    return bspline_basis(t, degree, np.clip(np.asarray(u, dtype=np.float64).reshape(-1), t[degree], t[int(count)]))


def evaluate_nurbs(points, weights, knots, degree: int, u, *, basis=None) -> np.ndarray:
    """Evaluate a rational NURBS curve at parameters ``u``, or many curves that share its knots (the
    same curve at many times: leading axes of ``points`` and ``weights``) at once.

    Parameters
    ----------
    points : ndarray of shape (..., K, D)
        Control points.
    weights : ndarray of shape (..., K)
        Positive weights.
    knots : ndarray of shape (K + degree + 1,)
        Non-decreasing knot vector.
    degree : int
    u : array_like of shape (M,)
        Parameters; clipped to the domain ``[knots[degree], knots[K]]``.
    basis : (ndarray of shape (M, degree + 1), ndarray of shape (M,)) or None
        :func:`nurbs_basis` of these knots, degree, K and ``u``, computed once for many curves
        (None: computed here); the same values either way.

    Returns
    -------
    ndarray of shape (..., M, D)
        Each curve's values the same, bit for bit, whether it is evaluated alone or with others.
    """
    p = np.asarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    t = np.asarray(knots, dtype=np.float64)
    lead = p.shape[:-2]
    uu = np.clip(np.asarray(u, dtype=np.float64).reshape(-1), t[degree], t[p.shape[-2]])
    check_allocation(math.prod(lead) * uu.size * (p.shape[-1] + 1) * 8 * (degree + 4), "evaluating a curve")
    h = np.concatenate([p * w[..., None], w[..., None]], axis=-1)
    # the upper end of the domain belongs to the last non-empty span (as scipy's BSpline with
    # extrapolate=True: that span's polynomial there); summed in scipy's order, bit for bit its value
    basis, first = bspline_basis(t, degree, uu) if basis is None else basis
    if np.shape(basis) != (uu.size, degree + 1) or np.shape(first) != (uu.size,):
        raise StrokeError(
            f"basis= of shapes {np.shape(basis)} and {np.shape(first)} is not that of {uu.size} parameters"
            f" of degree {degree} (nurbs_basis of these knots and u)"
        )
    val = np.zeros((*lead, uu.size, h.shape[-1]))
    for a in range(degree + 1):
        val += h[..., first + a, :] * basis[:, a : a + 1]
    return val[..., :-1] / val[..., -1:]


@dataclass(frozen=True, eq=False)
class _Curve:
    """The fields and behaviour :class:`Stroke` and :class:`Stroke2D` share (their control points
    have ``DIM`` coordinates)."""

    DIM: ClassVar[int]

    points: np.ndarray
    weights: np.ndarray | None = None
    degree: int = 3
    knots: np.ndarray | None = None
    closed: bool = False
    style: StrokeStyle = field(default_factory=StrokeStyle)
    name: str = ""

    def __post_init__(self) -> None:
        p, w, d, t = _check_nurbs(self.points, self.weights, self.degree, self.knots, self.DIM, self.name)
        for k, v in (("points", p), ("weights", w), ("degree", d), ("knots", t)):
            object.__setattr__(self, k, v)
        object.__setattr__(self, "closed", bool(self.closed))
        if not isinstance(self.style, StrokeStyle):
            raise StrokeError(f"stroke {self.name!r}: style must be a StrokeStyle")

    @property
    def count(self) -> int:
        """Number of control points ``K``."""
        return len(self.points)

    @property
    def order(self) -> int:
        """``degree + 1`` (USD's ``order``)."""
        return self.degree + 1

    @property
    def domain(self) -> tuple[float, float]:
        """Parameter range ``(knots[degree], knots[K])``."""
        return float(self.knots[self.degree]), float(self.knots[self.count])

    @property
    def is_rational(self) -> bool:
        """True when the weights are not all equal."""
        return bool(np.ptp(self.weights) > 0)

    def span_breaks(self) -> np.ndarray:
        """Distinct knots inside the domain, shape (S+1,) for S non-empty spans."""
        a, b = self.domain
        t = self.knots[(self.knots >= a) & (self.knots <= b)]
        return np.unique(t)

    def evaluate(self, u) -> np.ndarray:
        """Points on the curve at parameters ``u`` (M,): shape (M, D)."""
        return evaluate_nurbs(self.points, self.weights, self.knots, self.degree, u)

    def sample_params(self, per_span: int = 16) -> np.ndarray:
        """Parameters with ``per_span`` equal steps in every span, shape (S*per_span+1,)."""
        n = int(per_span)
        if n < 1:
            raise StrokeError(f"samples per span must be >= 1, got {per_span!r}")
        br = self.span_breaks()
        check_allocation((len(br) - 1) * n * 8 * 8, f"sampling stroke {self.name!r}")
        f = np.arange(n) / n
        u = (br[:-1, None] + (br[1:] - br[:-1])[:, None] * f[None, :]).reshape(-1)
        return np.concatenate([u, br[-1:]])

    def with_points(self, points):
        """A copy with new control points of the same shape (e.g. advected)."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape != self.points.shape:
            raise StrokeError(f"stroke {self.name!r}: new points have shape {p.shape}, expected {self.points.shape}")
        return dataclasses.replace(self, points=p)

    def replace(self, **changes):
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, eq=False)
class Stroke(_Curve):
    """A NURBS stroke in world space (frozen).

    Parameters
    ----------
    points : ndarray of shape (K, 3)
        Control points, world space.
    weights : ndarray of shape (K,) or None
        Positive weights (None: all 1, a non-rational curve).
    degree : int
        Polynomial degree (order = degree + 1).
    knots : ndarray of shape (K + degree + 1,) or None
        Knot vector (None: clamped uniform).
    closed : bool
        The curve ends where it starts and may be filled.
    style : StrokeStyle
    name : str
        The stroke's name (the SVG element id).
    emission : Emission or None
        None: a carried stroke; else an emitted one (a trail; see :class:`Emission`).
    """

    DIM: ClassVar[int] = 3

    emission: Emission | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_emission(self)


@dataclass(frozen=True, eq=False)
class Stroke2D(_Curve):
    """A NURBS stroke in the pixel space of a key-frame drawing (frozen).

    Pixel coordinates have their origin at the top-left corner of the canvas,
    x to the right, y down (as in SVG); pixel (i, j) covers ``[i, i+1) x [j, j+1)``.

    Parameters
    ----------
    points : ndarray of shape (K, 2)
        Control points in pixels.
    weights, degree, knots, closed, style, name
        As for :class:`Stroke`.
    depth : float, ndarray of shape (K,) or None
        Explicit depth (distance along the camera's viewing axis, world units):
        one for every control point, or one per control point (a read-only
        array); None lets :func:`vdbflow.draw.lift.lift_strokes` find it.
    canvas : tuple of 2 float
        ``(width, height)`` of the drawing in pixels.
    depth_hint : float or None
        Roughly how far the stroke is: lifting onto the motion field then takes,
        along each ray, the run of active voxels whose entry is nearest this
        depth instead of the first (for lines on a part behind another).
    emission : Emission or None
        As for :class:`Stroke` (SVG ``data-emit``, ``data-trail``, ``data-air``).
    """

    DIM: ClassVar[int] = 2

    depth: float | np.ndarray | None = None
    canvas: tuple = (1920.0, 1080.0)
    depth_hint: float | None = None
    emission: Emission | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_emission(self)
        if self.depth is not None and not isinstance(self.depth, str) and np.ndim(self.depth) == 1:
            z = np.array(self.depth, dtype=np.float64)
            if z.shape != (len(self.points),):
                raise StrokeError(
                    f"stroke {self.name!r}: a depth per control point needs {len(self.points)} values, got {len(z)}"
                )
            if not np.all(np.isfinite(z) & (z > 0)):
                raise StrokeError(f"stroke {self.name!r}: every control point's depth must be a positive number")
            z.setflags(write=False)
            object.__setattr__(self, "depth", z)
        else:
            _positive_field(self, "depth", f"stroke {self.name!r}: depth must be a positive number")
        _positive_field(self, "depth_hint", f"stroke {self.name!r}: depth hint must be a positive number")
        try:
            cw, ch = (float(x) for x in self.canvas)
        except (TypeError, ValueError):
            raise StrokeError(f"stroke {self.name!r}: canvas must be (width, height), got {self.canvas!r}") from None
        if not (cw > 0 and ch > 0 and math.isfinite(cw) and math.isfinite(ch)):
            raise StrokeError(f"stroke {self.name!r}: canvas must be positive, got {self.canvas!r}")
        object.__setattr__(self, "canvas", (cw, ch))


# -- exact constructors -------------------------------------------------------------------------
# A "piece" is one cubic rational Bézier in homogeneous coordinates: shape (4, D+1),
# rows (w*x, w*y[, w*z], w).  End weights are 1 so that pieces join exactly.


def _h(p, w=1.0) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return np.append(p * w, w)


def line_piece(p0, p1) -> np.ndarray:
    """A straight line as a cubic piece (control points at thirds), shape (4, D+1)."""
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    return np.stack([_h(a), _h(a + (b - a) / 3), _h(a + 2 * (b - a) / 3), _h(b)])


def quadratic_piece(p0, p1, p2) -> np.ndarray:
    """A quadratic Bézier degree-elevated (exactly) to a cubic piece, shape (4, D+1)."""
    a, b, c = (np.asarray(x, float) for x in (p0, p1, p2))
    return np.stack([_h(a), _h(a + 2 * (b - a) / 3), _h(c + 2 * (b - c) / 3), _h(c)])


def cubic_piece(p0, p1, p2, p3) -> np.ndarray:
    """A cubic Bézier as a piece, shape (4, D+1)."""
    return np.stack([_h(p) for p in (p0, p1, p2, p3)])


def _rational_quadratic_to_cubic(h0, h1, h2) -> np.ndarray:
    # degree elevation is linear in homogeneous coordinates, hence exact
    return np.stack([h0, (h0 + 2 * h1) / 3, (2 * h1 + h2) / 3, h2])


def arc_pieces(center, u_axis, v_axis, start: float, sweep: float) -> list[np.ndarray]:
    """The elliptical arc ``center + u cos(t) + v sin(t)``, t from ``start`` to ``start + sweep``.

    Split into pieces of at most 90 degrees, each an exact rational quadratic
    (middle weight ``cos(half angle)``) elevated to a rational cubic.  The
    axes need not be orthogonal, so any affine image of a circle is exact.

    Returns
    -------
    list of ndarray of shape (4, D+1)
    """
    c, u, v = (np.asarray(x, float) for x in (center, u_axis, v_axis))
    if not (math.isfinite(start) and math.isfinite(sweep)) or sweep == 0:
        raise StrokeError(f"an arc needs a finite non-zero sweep, got {sweep!r}")
    n = max(1, int(math.ceil(abs(sweep) / (math.pi / 2) - 1e-9)))
    d = sweep / n
    w = math.cos(d / 2)
    pieces = []
    for i in range(n):
        a = start + i * d
        m = a + d / 2
        p0 = c + u * math.cos(a) + v * math.sin(a)
        p2 = c + u * math.cos(a + d) + v * math.sin(a + d)
        p1 = c + (u * math.cos(m) + v * math.sin(m)) / w
        pieces.append(_rational_quadratic_to_cubic(_h(p0), _h(p1, w), _h(p2)))
    return pieces


def bezier_nurbs(pieces: Sequence[np.ndarray], *, tol: float = 1e-9):
    """Join cubic pieces into one clamped degree-3 NURBS, exactly.

    Parameters
    ----------
    pieces : sequence of ndarray of shape (4, D+1)
        Homogeneous cubic pieces whose end weights are 1; each piece must
        start where the previous one ended (within ``tol`` relative).

    Returns
    -------
    points : ndarray of shape (3n+1, D)
    weights : ndarray of shape (3n+1,)
    knots : ndarray of shape (3n+5,)
        ``[0,0,0,0, 1,1,1, 2,2,2, ..., n,n,n,n]``: piece ``i`` is the span ``[i, i+1]``.
    """
    if not pieces:
        raise StrokeError("a curve needs at least one segment")
    rows = [pieces[0][0]]
    scale = max(1.0, max(float(np.abs(p).max()) for p in pieces))
    for i, pc in enumerate(pieces):
        pc = np.asarray(pc, dtype=np.float64)
        if pc.shape[0] != 4 or abs(pc[0, -1] - 1) > 1e-12 or abs(pc[3, -1] - 1) > 1e-12:
            raise StrokeError("a cubic piece needs 4 homogeneous rows with end weights 1")
        if np.abs(pc[0] - rows[-1]).max() > tol * scale:
            raise StrokeError(f"segment {i} does not start where segment {i - 1} ends")
        rows.extend(pc[1:])
    h = np.array(rows)
    n = len(pieces)
    knots = np.concatenate([[0.0], np.repeat(np.arange(n + 1, dtype=np.float64), 3), [float(n)]])
    w = h[:, -1]
    return h[:, :-1] / w[:, None], w, knots


def circle_nurbs(center, radius: float):
    """A full 2D circle as a rational degree-3 NURBS (four exact quarter arcs).

    Returns ``(points (13, 2), weights (13,), knots (17,))``; the curve starts
    and ends at ``center + (radius, 0)`` and runs counter-clockwise (y up).
    """
    r = float(radius)
    if not math.isfinite(r) or r <= 0:
        raise StrokeError(f"a circle needs a positive radius, got {radius!r}")
    return bezier_nurbs(arc_pieces(center, (r, 0.0), (0.0, r), 0.0, 2 * math.pi))


def strokes_over_time(strokes, xyz_ws) -> list[list[Stroke]]:
    """Strokes whose control points follow advected positions.

    Parameters
    ----------
    strokes : sequence of Stroke
        The key-frame strokes; their control points, concatenated in order,
        are the ``N`` advected points.
    xyz_ws : ndarray of shape (S, N, 3)
        Positions per time.

    Returns
    -------
    list (length S) of list of Stroke
    """
    x = np.asarray(xyz_ws, dtype=np.float64)
    n = sum(s.count for s in strokes)
    if x.ndim != 3 or x.shape[1:] != (n, 3):
        raise RenderError(f"advected points have shape {x.shape}, expected (S, {n}, 3) for these strokes")
    cuts = np.cumsum([0] + [s.count for s in strokes])
    return [[s.with_points(x[t, cuts[i] : cuts[i + 1]]) for i, s in enumerate(strokes)] for t in range(len(x))]

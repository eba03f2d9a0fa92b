"""Strokes: exact Bézier/arc conversion, rational evaluation, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vdbflow import StrokeError
from vdbflow.core.strokes import (
    linear_from_srgb,
    srgb_from_linear,
    Stroke,
    Stroke2D,
    StrokeStyle,
    arc_pieces,
    bezier_nurbs,
    bspline_basis,
    circle_nurbs,
    cubic_piece,
    evaluate_nurbs,
    line_piece,
    profile_at_points,
    color_profile_at_points,
    greville,
    quadratic_piece,
)


def bernstein_cubic(p, s):
    s = s[:, None]
    return (1 - s) ** 3 * p[0] + 3 * (1 - s) ** 2 * s * p[1] + 3 * (1 - s) * s**2 * p[2] + s**3 * p[3]


def test_cubic_beziers_convert_exactly(rng):
    ctrl = rng.normal(size=(3 * 5 + 1, 3)) * 10
    pieces = [cubic_piece(*ctrl[3 * i : 3 * i + 4]) for i in range(5)]
    pts, w, knots = bezier_nurbs(pieces)
    assert np.array_equal(knots, [0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4, 5, 5, 5, 5])
    assert np.all(w == 1)
    s = rng.uniform(0, 1, 500)
    for i in range(5):
        want = bernstein_cubic(ctrl[3 * i : 3 * i + 4], s)
        got = evaluate_nurbs(pts, w, knots, 3, i + s)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)


def test_quadratic_and_line_are_exact(rng):
    a, b, c = rng.normal(size=(3, 2))
    pts, w, knots = bezier_nurbs([quadratic_piece(a, b, c), line_piece(c, a)])
    s = np.linspace(0, 1, 101)[:, None]
    quad = (1 - s) ** 2 * a + 2 * (1 - s) * s * b + s**2 * c
    np.testing.assert_allclose(evaluate_nurbs(pts, w, knots, 3, s[:, 0]), quad, atol=1e-13)
    line = c + (a - c) * s
    np.testing.assert_allclose(evaluate_nurbs(pts, w, knots, 3, 1 + s[:, 0]), line, atol=1e-13)


def test_rational_circle_is_exact():
    pts, w, knots = circle_nurbs((3.0, -2.0), 5.0)
    assert pts.shape == (13, 2) and knots.shape == (17,)
    assert w.min() < 1  # rational
    u = np.linspace(0, 4, 4001)
    p = evaluate_nurbs(pts, w, knots, 3, u)
    r = np.hypot(p[:, 0] - 3, p[:, 1] + 2)
    np.testing.assert_allclose(r, 5.0, rtol=0, atol=1e-12)
    ang = np.unwrap(np.arctan2(p[:, 1] + 2, p[:, 0] - 3))
    assert np.all(np.diff(ang) > 0) and ang[-1] - ang[0] == pytest.approx(2 * math.pi)
    np.testing.assert_allclose(p[0], p[-1], atol=1e-14)


def test_elliptical_arc_under_affine_map_is_exact(rng):
    c = np.array([1.0, 2.0])
    u, v = np.array([4.0, 1.0]), np.array([-0.5, 2.0])  # non-orthogonal axes
    pieces = arc_pieces(c, u, v, 0.3, 4.0)
    assert len(pieces) == 3
    pts, w, knots = bezier_nurbs(pieces)
    p = evaluate_nurbs(pts, w, knots, 3, rng.uniform(0, 3, 300))
    # back to the unit circle through the inverse of [u v]
    q = np.linalg.solve(np.stack([u, v], axis=1), (p - c).T).T
    np.testing.assert_allclose(np.hypot(q[:, 0], q[:, 1]), 1.0, atol=1e-12)
    ends = evaluate_nurbs(pts, w, knots, 3, [0, 3])
    np.testing.assert_allclose(ends[1], c + u * math.cos(4.3) + v * math.sin(4.3), atol=1e-12)


def test_stroke_sampling_and_with_points():
    pts, w, knots = circle_nurbs((0, 0), 1)
    s = Stroke(np.c_[pts, np.zeros(len(pts))], weights=w, knots=knots, closed=True, name="c")
    assert s.count == 13 and s.order == 4 and s.is_rational and s.domain == (0.0, 4.0)
    u = s.sample_params(8)
    assert len(u) == 33 and u[0] == 0 and u[-1] == 4
    moved = s.with_points(s.points + [0, 0, 5])
    np.testing.assert_allclose(moved.evaluate(u)[:, 2], 5.0)
    assert s.points[0, 2] == 0  # the original is unchanged
    with pytest.raises(AttributeError):
        s.degree = 2
    with pytest.raises(ValueError):
        s.points[0, 0] = 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(points=np.zeros((3, 3))), "at least 4 control points"),
        (dict(points=np.zeros((5, 2))), r"shape \(K, 3\)"),
        (dict(points=np.zeros((5, 3)), weights=[1, 1, 0, 1, 1]), "weights"),
        (dict(points=np.zeros((5, 3)), knots=np.arange(8)), "need 9 knots"),
        (dict(points=np.zeros((5, 3)), knots=[0, 0, 0, 0, 2, 1, 1, 1, 1]), "non-decreasing"),
        (dict(points=np.full((5, 3), np.nan)), "finite"),
        (dict(points=np.zeros((5, 3)), degree=0), "degree"),
    ],
)
def test_bad_strokes_raise(kwargs, match):
    with pytest.raises(StrokeError, match=match):
        Stroke(**kwargs)


def test_style_validation_and_roundtrip():
    st = StrokeStyle(color=(1, 0.5, 0), opacity=0.5, width=3, fill=(0, 0, 1))
    assert StrokeStyle.from_dict(st.to_dict()) == st
    with pytest.raises(StrokeError, match="0..1"):
        StrokeStyle(color=(2, 0, 0))
    with pytest.raises(StrokeError, match="unknown style keys"):
        StrokeStyle.from_dict({"colour": [1, 1, 1]})


def test_style_profile_validation_factors_and_roundtrip():
    st = StrokeStyle(width=4, opacity=0.8, profile=[(0, 1, 1), (2, 0.25, 0.5)])
    assert st.profile == ((0.0, 1.0, 1.0), (2.0, 0.25, 0.5))  # stored as float triples: hashable, frozen
    assert hash(st) == hash(StrokeStyle(width=4, opacity=0.8, profile=st.profile))
    wf, of = st.factors_at([-1, 0, 1, 2, 3])
    np.testing.assert_allclose(wf, [1, 1, 0.625, 0.25, 0.25])  # linear between nodes, held beyond them
    np.testing.assert_allclose(of, [1, 1, 0.75, 0.5, 0.5])
    assert StrokeStyle.from_dict(st.to_dict()) == st
    # a uniform style writes no profile key (its JSON is as before)
    assert "profile" not in StrokeStyle(width=4).to_dict()
    np.testing.assert_array_equal(StrokeStyle().factors_at([0, 1])[0], [1, 1])
    for bad, match in (
        ([(0, 1)], "triples"),
        ([(1, 1, 1), (0, 1, 1)], "increasing"),
        ([(0, -1, 1)], ">= 0"),
        ([(0, float("nan"), 1)], "finite"),
        ("thin", "triples"),
    ):
        with pytest.raises(StrokeError, match=match):
            StrokeStyle(profile=bad)


def test_profile_from_per_point_values():
    # a degree-1 stroke of 3 points: each point at its own parameter; factors of the mean
    knots = np.array([0, 0, 0.5, 1, 1.0])
    prof = profile_at_points(knots, 1, widths=[1, 2, 3], opacities=[0.5, 0.5, 0.5])
    np.testing.assert_allclose(np.array(prof), [[0, 0.5, 1], [0.5, 1, 1], [1, 1.5, 1]])
    # a cubic's control points sit at their Greville abscissae
    prof3 = profile_at_points([0, 0, 0, 0, 1, 1, 1, 1], 3, opacities=[1, 1, 0, 0])
    np.testing.assert_allclose(np.array(prof3)[:, 0], [0, 1 / 3, 2 / 3, 1])
    assert profile_at_points(knots, 1, widths=[2, 2, 2], opacities=None) is None  # uniform: no profile
    with pytest.raises(StrokeError, match="3 control points"):
        profile_at_points(knots, 1, widths=[1, 2])


def test_greville_abscissae():
    # each control point's parameter: the mean of the degree knots after its first
    knots = np.array([0, 0, 0, 0, 0.25, 0.5, 1, 1, 1, 1.0])
    want = [np.mean(knots[i + 1 : i + 4]) for i in range(6)]
    np.testing.assert_array_equal(greville(knots, 3), want)
    np.testing.assert_array_equal(greville(knots, 3, 6), want)
    assert greville(knots, 3)[[0, -1]].tolist() == [0.0, 1.0]  # clamped: the ends at the domain's ends
    assert greville([0, 0.5, 1.0], 1).tolist() == [0.5]
    assert greville([0, 0.5, 1.0], 0).tolist() == [0.0, 0.5]  # degree 0: the knots


def test_style_colour_profile_validation_colours_and_roundtrip():
    st = StrokeStyle(color=(0.5, 0, 0.5), color_profile=[(0, 1, 0, 0), (2, 0, 0, 1)])
    assert st.color_profile == ((0.0, 1.0, 0.0, 0.0), (2.0, 0.0, 0.0, 1.0)) and st.varies
    np.testing.assert_allclose(
        st.colors_at([-1, 0, 1, 2, 3]), [[1, 0, 0], [1, 0, 0], [0.5, 0, 0.5], [0, 0, 1], [0, 0, 1]]
    )
    assert StrokeStyle.from_dict(st.to_dict()) == st
    assert "color_profile" not in StrokeStyle().to_dict() and not StrokeStyle().varies
    np.testing.assert_array_equal(StrokeStyle(color=(0, 1, 0)).colors_at([0, 1]), [[0, 1, 0], [0, 1, 0]])
    for bad, match in (
        ([(0, 1, 0)], r"\(u, r, g, b\)"),
        ([(1, 1, 1, 1), (0, 1, 1, 1)], "increasing"),
        ([(0, 1.5, 0, 0)], "0..1"),
        ([(0, float("nan"), 0, 0)], "finite"),
    ):
        with pytest.raises(StrokeError, match=match):
            StrokeStyle(color_profile=bad)


def test_colour_profile_from_per_point_colours():
    knots = np.array([0, 0, 0.5, 1, 1.0])
    np.testing.assert_allclose(greville(knots, 1), [0, 0.5, 1])
    np.testing.assert_allclose(greville([0, 0, 0, 0, 1, 1, 1, 1], 3), [0, 1 / 3, 2 / 3, 1])
    cp = color_profile_at_points(knots, 1, [(1, 0, 0), (0, 1, 0), (0, 0, 1)])
    np.testing.assert_allclose(np.array(cp), [[0, 1, 0, 0], [0.5, 0, 1, 0], [1, 0, 0, 1]])
    assert color_profile_at_points(knots, 1, [(0.2, 0.3, 0.4)] * 3) is None  # one colour: uniform
    with pytest.raises(StrokeError, match="3 control points"):
        color_profile_at_points(knots, 1, [(1, 0, 0)])


def test_stroke2d_depth_and_canvas():
    s = Stroke2D(np.zeros((4, 2)), depth=3, canvas=(640, 480))
    assert s.depth == 3.0 and s.canvas == (640.0, 480.0)
    with pytest.raises(StrokeError, match="depth"):
        Stroke2D(np.zeros((4, 2)), depth=-1)


def _random_knots(rng, trial):
    """Clamped knots of a random degree and count: some with repeated and coinciding interior knots."""
    k = int(rng.integers(1, 6))
    count = int(rng.integers(k + 1, 20))
    inner = np.sort(rng.uniform(0, 1, count - k - 1))
    if trial % 3 == 0 and len(inner) > 2:
        inner[1], inner[-1] = inner[0], inner[-2]
    if trial % 5 == 0:
        inner = np.round(inner * 4) / 4  # knots of multiplicity up to the degree, some on the ends
    t = np.concatenate([np.zeros(k + 1), inner, np.ones(k + 1)]) * rng.uniform(0.1, 100) + rng.uniform(-5, 5)
    return t, k, count


def test_the_basis_and_the_curves_are_scipys_bit_for_bit(rng):
    """bspline_basis does scipy's de Boor arithmetic in its order: the curves (and so the carried
    strokes' refits) are what scipy.interpolate.BSpline gave, bit for bit, zeros' signs included."""
    from scipy.interpolate import BSpline

    for trial in range(600):
        t, k, count = _random_knots(rng, trial)
        u = np.concatenate([rng.uniform(t[k], t[count], 60), t[k : count + 1]])
        pts, w = rng.normal(size=(count, 3)), rng.uniform(0.2, 3, count)
        h = np.concatenate([pts * w[:, None], w[:, None]], axis=1)
        with np.errstate(invalid="ignore"):  # an empty last span: 0/0 in both
            want = BSpline(t, h, k, extrapolate=True)(u)
            want = want[:, :-1] / want[:, -1:]
            got = evaluate_nurbs(pts, w, t, k, u)
        assert np.array_equal(got, want, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(want))
        b, first = bspline_basis(t, k, u)
        full = np.zeros((len(u), count))
        for a in range(k + 1):
            full[np.arange(len(u)), first + a] = b[:, a]
        assert np.array_equal(full, BSpline(t, np.eye(count), k, extrapolate=True)(u))
    assert np.isnan(bspline_basis(t, k, [np.nan])[0]).all()


def test_srgb_colours_decode_to_linear_and_back():
    c = np.array([0.0, 0.04045, 0.5, 1.0])
    # the sRGB transfer function: 0.5 is 0.2140 linear, the toe is linear below 0.04045
    np.testing.assert_allclose(linear_from_srgb(c), [0.0, 0.04045 / 12.92, 0.21404114, 1.0], atol=1e-8)
    g = np.linspace(0, 1, 101).reshape(-1, 1) * [1, 0.5, 0.25]
    np.testing.assert_allclose(srgb_from_linear(linear_from_srgb(g)), g, atol=1e-12)
    np.testing.assert_allclose(srgb_from_linear([1.5, -0.1]), [1.0, 0.0], atol=1e-12)  # clipped


def test_evaluate_nurbs_checks_a_given_basis_s_shape():
    from vdbflow.core.strokes import evaluate_nurbs, nurbs_basis

    s = Stroke(np.array([[0.0, 0, 0], [1, 2, 0], [3, 1, 0], [4, 0, 1], [5, 2, 2]]), degree=3)
    u = np.linspace(s.knots[3], s.knots[5], 7)
    basis = nurbs_basis(s.knots, s.degree, s.count, u)
    want = evaluate_nurbs(s.points, s.weights, s.knots, s.degree, u)
    np.testing.assert_array_equal(evaluate_nurbs(s.points, s.weights, s.knots, s.degree, u, basis=basis), want)
    other = nurbs_basis(s.knots, s.degree, s.count, u[:5])  # of other parameters
    with pytest.raises(StrokeError, match=r"basis= of shapes \(5, 4\) and \(5,\) is not that of 7 parameters"):
        evaluate_nurbs(s.points, s.weights, s.knots, s.degree, u, basis=other)
    with pytest.raises(StrokeError, match="4 control points of degree 3 need 8 knots"):
        nurbs_basis(s.knots, s.degree, 4, u)


def test_evaluate_nurbs_of_many_curves_is_each_curve_s_own(monkeypatch):
    """Curves that share a knot vector, on leading axes of points and weights: each one's values bit
    for bit those of it alone; the memory cap counts them all."""
    from vdbflow import MemoryCapError

    rng = np.random.default_rng(4)
    knots = np.array([0, 0, 0, 0, 0.3, 1.2, 2, 2, 2, 2], float)
    p = rng.uniform(-3, 3, size=(2, 3, 6, 3))
    w = rng.uniform(0.5, 2, size=(2, 3, 6))
    u = np.linspace(-0.1, 2.1, 41)
    got = evaluate_nurbs(p, w, knots, 3, u)
    assert got.shape == (2, 3, 41, 3)
    for i in range(2):
        for j in range(3):
            np.testing.assert_array_equal(got[i, j], evaluate_nurbs(p[i, j], w[i, j], knots, 3, u))
    one = 41 * 4 * 8 * 7  # the bytes one curve's evaluation is checked for
    monkeypatch.setenv("VDBFLOW_MEMORY_CAP", str(3 * one))
    evaluate_nurbs(p[0], w[0], knots, 3, u)  # three curves: under the cap
    with pytest.raises(MemoryCapError, match="evaluating a curve"):
        evaluate_nurbs(p, w, knots, 3, u)  # six: over it

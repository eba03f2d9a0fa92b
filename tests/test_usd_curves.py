"""The USD curves layer, re-opened with pxr and validated."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from vdbflow import RenderError
from vdbflow.core.camera import Camera
from vdbflow.core.strokes import Stroke, StrokeStyle, circle_nurbs, linear_from_srgb, srgb_from_linear
from vdbflow.adapters.usd.curves import write_usd_curves

CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=18)


def strokes():
    pts, w, knots = circle_nurbs((0, 0), 2.0)
    ring = Stroke(
        np.c_[pts, np.zeros(len(pts))],
        weights=w,
        knots=knots,
        closed=True,
        name="wing tip.L",
        style=StrokeStyle(color=(1, 0.5, 0), opacity=0.75, width=10, canvas_width=1000),
    )
    tail = Stroke(
        np.array([[0, 0, 0], [1, 1, 0], [2, 0, 0], [3, 1, 0.0]]),
        name="tail",
        style=StrokeStyle(color=(0, 0, 1), width=2),
    )
    return [ring, tail]


def test_layer_validates(tmp_path):
    base = strokes()
    frames = [(t / 24.0, [s.with_points(s.points + [t, 0, 0]) for s in base]) for t in range(1, 5)]
    path = tmp_path / "strokes.usda"
    write_usd_curves(path, frames, fps=24, camera=CAM, image_width=1000)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == 24 and stage.GetStartTimeCode() == 1 and stage.GetEndTimeCode() == 4
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.NurbsCurves)]
    assert [p.GetName() for p in prims] == ["wing_tip_L", "tail"]
    for prim, s in zip(prims, base):
        c = UsdGeom.NurbsCurves(prim)
        counts = list(c.GetCurveVertexCountsAttr().Get())
        order = list(c.GetOrderAttr().Get())
        knots = np.array(c.GetKnotsAttr().Get())
        assert counts == [s.count] and order == [s.order]
        assert len(knots) == counts[0] + order[0]  # the NurbsCurves rule
        np.testing.assert_array_equal(knots, s.knots)
        np.testing.assert_allclose(np.array(c.GetPointWeightsAttr().Get()), s.weights)
        assert c.GetPointsAttr().GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
        np.testing.assert_allclose(np.array(c.GetPointsAttr().Get(3.0)), s.points + [3, 0, 0], atol=1e-6)
        col = c.GetDisplayColorPrimvar()
        assert col.GetInterpolation() == UsdGeom.Tokens.constant
        # linear (USD's rendering colour space), the style's sRGB-encoded colour decoded; back again
        np.testing.assert_allclose(np.array(col.Get())[0], linear_from_srgb(s.style.color), atol=1e-7)
        np.testing.assert_allclose(srgb_from_linear(np.array(col.Get())[0]), s.style.color, atol=1e-6)
        assert c.GetWidthsInterpolation() == UsdGeom.Tokens.constant
        ext = np.array(c.GetExtentAttr().Get(2.0))
        assert np.all(ext[0] <= s.points.min(axis=0) + [2, 0, 0]) and np.all(ext[1] >= s.points.max(axis=0) + [2, 0, 0])
        assert prim.GetCustomDataByKey("vdbflow:closed") == s.closed
    # the ring's width: 10 px at canvas 1000 -> at depth 20 with a 36/50 window over 1000 px
    ring = UsdGeom.NurbsCurves(prims[0])
    assert ring.GetWidthsAttr().Get()[0] == pytest.approx(10 * 20 * 0.72 / 1000, rel=1e-6)
    # the schema-derived extent agrees with the written one
    pts = ring.GetPointsAttr().Get(1.0)
    computed = UsdGeom.Curves.ComputeExtent(pts, ring.GetWidthsAttr().Get())
    np.testing.assert_allclose(np.array(computed), np.array(ring.GetExtentAttr().Get(1.0)), atol=1e-5)


def test_varying_control_point_counts_stay_valid(tmp_path):
    from vdbflow.draw.refit import _insert_knot

    _, tail = strokes()
    frames = []
    cur = tail
    for t in range(1, 4):
        frames.append((t / 24.0, [cur.with_points(cur.points + [t, 0, 0])]))
        h = np.c_[cur.points * cur.weights[:, None], cur.weights]
        kn, h = _insert_knot(cur.knots, cur.degree, h, 0.5 * (cur.domain[0] + cur.domain[1]) + 0.01 * t)
        cur = cur.replace(points=h[:, :3] / h[:, 3:], weights=h[:, 3], knots=kn)
    path = tmp_path / "grow.usda"
    write_usd_curves(path, frames, fps=24, velocities=True)
    stage = Usd.Stage.Open(str(path))
    c = UsdGeom.NurbsCurves(stage.GetPrimAtPath("/Strokes/tail"))
    assert c.GetCurveVertexCountsAttr().GetTimeSamples() == [1.0, 2.0, 3.0]
    for code, (_, (s,)) in zip((1.0, 2.0, 3.0), frames):
        n = c.GetCurveVertexCountsAttr().Get(code)[0]
        knots = np.array(c.GetKnotsAttr().Get(code))
        assert n == s.count == len(c.GetPointsAttr().Get(code)) == len(c.GetPointWeightsAttr().Get(code))
        assert len(knots) == n + c.GetOrderAttr().Get()[0]  # the NurbsCurves rule, at every time code
        np.testing.assert_array_equal(knots, s.knots)
        np.testing.assert_allclose(np.array(c.GetPointsAttr().Get(code)), s.points, atol=1e-6)
    assert [f[1][0].count for f in frames] == [4, 5, 6]
    # velocities exist at every time code and match its point count (here no two neighbours share
    # knots, so they are zero rather than differences of different control points)
    for code, (_, (s,)) in zip((1.0, 2.0, 3.0), frames):
        assert len(c.GetVelocitiesAttr().Get(code)) == s.count


def test_mismatched_frames_and_bad_names(tmp_path):
    a, b = strokes()
    with pytest.raises(RenderError, match="do not match"):
        write_usd_curves(tmp_path / "x.usda", [(0.0, [a, b]), (1.0, [a])])
    with pytest.raises(RenderError, match=r"\.usda"):
        write_usd_curves(tmp_path / "x.txt", [(0.0, [a])])
    assert not list(tmp_path.iterdir())  # nothing half-written left behind


def _styled(s, **style):
    import dataclasses

    return s.replace(style=dataclasses.replace(s.style, **style))


@pytest.mark.parametrize("kind", ["nurbs", "basis"])
@pytest.mark.parametrize("grow", [False, True])
def test_width_opacity_and_colour_along_a_stroke_per_vertex(tmp_path, kind, grow):
    """A stroke whose style varies along it: per-vertex widths, displayOpacity and displayColor at the
    vertices' curve parameters (a NURBS control point's Greville abscissa), on both kinds of curves,
    read back with UsdGeom; as the knots change too (every time code its own)."""
    from tests.test_usd_validation import _errors
    from vdbflow.adapters.usd.basis import vertex_params
    from vdbflow.draw.refit import _insert_knot

    _, tail = strokes()
    tail = _styled(
        tail,
        width=4,
        canvas_width=1000,
        opacity=0.8,
        profile=((0, 1, 1), (1, 0.25, 0.5)),
        color_profile=((0, 1, 0, 0), (1, 0, 0, 1)),
    )
    plain = strokes()[1]
    frames, cur = [], tail
    for t in range(1, 4):
        frames.append((t / 24.0, [cur.with_points(cur.points + [t, 0, 0]), plain]))
        if grow:
            h = np.c_[cur.points * cur.weights[:, None], cur.weights]
            kn, h = _insert_knot(cur.knots, cur.degree, h, 0.3 + 0.1 * t)
            cur = cur.replace(points=h[:, :3] / h[:, 3:], weights=h[:, 3], knots=kn)
    path = tmp_path / "s.usda"
    write_usd_curves(path, frames, fps=24, camera=CAM, image_width=1000, kind=kind)
    stage = Usd.Stage.Open(str(path))
    schema = UsdGeom.NurbsCurves if kind == "nurbs" else UsdGeom.BasisCurves
    c = schema(stage.GetPrimAtPath("/Strokes/tail"))
    api = UsdGeom.PrimvarsAPI(c)
    col, op = api.GetPrimvar("displayColor"), api.GetPrimvar("displayOpacity")
    assert col.GetInterpolation() == op.GetInterpolation() == c.GetWidthsInterpolation() == UsdGeom.Tokens.vertex
    w0 = None
    for code, (_, (s, _)) in zip((1.0, 2.0, 3.0), frames):
        pts = np.array(c.GetPointsAttr().Get(code))
        if kind == "nurbs":
            assert len(pts) == s.count
            u = np.array([s.knots[j + 1 : j + 4].mean() for j in range(s.count)])  # Greville abscissae
        else:
            u = vertex_params(s, len(pts))
        w = np.array(c.GetWidthsAttr().Get(code))
        a = np.array(op.Get(code))
        rgb = np.array(col.Get(code))
        assert len(w) == len(a) == len(rgb) == len(pts)  # one per vertex, at every time code
        np.testing.assert_allclose(a, 0.8 * (1 - 0.5 * u), atol=1e-6)
        np.testing.assert_allclose(rgb, linear_from_srgb(np.c_[1 - u, 0 * u, u]), atol=1e-6)  # linear
        np.testing.assert_allclose(srgb_from_linear(rgb), np.c_[1 - u, 0 * u, u], atol=1e-5)
        if kind == "nurbs":  # the first frame's world width times the width factor
            w0 = w0 or 4 * 20 * 0.72 / 1000 * float(np.mean(CAM.world_to_screen(frames[0][1][0].points)[1])) / 20
            np.testing.assert_allclose(w, w0 * (1 - 0.75 * u), rtol=1e-5)
        else:
            assert w[0] > 3.5 * w[-1]
    # the uniform stroke beside it keeps constant primvars and width
    q = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Strokes/tail_"))
    assert q.GetPrimvar("displayColor").GetInterpolation() == UsdGeom.Tokens.constant
    assert q.GetPrimvar("displayOpacity").GetInterpolation() == UsdGeom.Tokens.constant
    assert _errors(path) == []  # every UsdValidation validator passes

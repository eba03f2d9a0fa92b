"""vdbflow.adapters.usd.basis: strokes as cubic Bézier BasisCurves within 0.5 px (`--usd-curves basis`)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from tests.test_cmd_advect_render import CAM, W, synthetic_result
from vdbflow import RenderError
from vdbflow.adapters.usd.basis import bezier_of
from vdbflow.adapters.usd.curves import write_usd_curves
from vdbflow.cli import main
from vdbflow.core.strokes import Stroke, circle_nurbs


def _px(x):
    return CAM.world_to_pixel(x, W, W / CAM.aspect)[0]


def _drawn_error(stroke, cv) -> float:
    """Largest pixel distance from the Bézier chain (50 points a segment) to the stroke (5,000 samples)."""
    t = np.linspace(0, 1, 50)[:, None, None]
    p0, p1, p2, p3 = cv[0:-1:3], cv[1::3], cv[2::3], cv[3::3]
    b = ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3).reshape(-1, 3)
    a, z = stroke.domain
    ref = _px(stroke.evaluate(np.linspace(a, z, 20000)))
    got = _px(b)
    d = np.sqrt(((got[:, None, :] - ref[None, ::4, :]) ** 2).sum(-1)).min(axis=1)  # to every 4th: 5,000 points
    return float(d.max())


def test_a_rational_circle_comes_within_half_a_pixel():
    pts, w, knots = circle_nurbs((0, 0), 2.0)
    ring = Stroke(np.c_[pts, np.zeros(len(pts))], weights=w, knots=knots, closed=True, name="ring")
    k, (cv,) = bezier_of([ring], tolerance=0.5, projections=[_px])
    assert k >= 1 and len(cv) == 3 * k * (len(ring.span_breaks()) - 1) + 1
    assert _drawn_error(ring, cv) <= 0.5
    k2, (cv2,) = bezier_of([ring], tolerance=0.01, projections=[_px])  # a tighter tolerance, more pieces
    assert k2 > k and _drawn_error(ring, cv2) <= 0.05


def test_a_polynomial_cubic_is_exact_with_one_piece_a_span(rng):
    s = Stroke(rng.normal(size=(7, 3)), name="c")
    k, (cv,) = bezier_of([s], tolerance=1e-6)
    assert k == 1
    t = np.linspace(0, 1, 9)[:, None, None]
    p0, p1, p2, p3 = cv[0:-1:3], cv[1::3], cv[2::3], cv[3::3]
    b = ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3).transpose(1, 0, 2)
    br = s.span_breaks()
    u = (br[:-1, None] + (br[1:] - br[:-1])[:, None] * np.linspace(0, 1, 9)[None, :]).reshape(-1)
    np.testing.assert_allclose(b.reshape(-1, 3), s.evaluate(u), atol=1e-7)


def test_render_command_writes_basis_curves(tmp_path, capsys):
    from tests.test_usd_validation import _errors
    from vdbflow.io.result import save_result

    save_result(tmp_path / "r.npz", synthetic_result())
    args = ["render", str(tmp_path / "r.npz"), "--out", str(tmp_path / "o"), "--formats", "usd", "--quiet"]
    assert main(args + ["--usd-curves", "basis"]) == 0, capsys.readouterr().err
    path = tmp_path / "o" / "strokes.usda"
    assert _errors(path) == []
    stage = Usd.Stage.Open(str(path))
    ring = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Strokes/ring"))
    tail = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Strokes/tail"))
    assert ring and tail
    assert (ring.GetTypeAttr().Get(), ring.GetBasisAttr().Get()) == ("cubic", "bezier")
    assert ring.GetWrapAttr().Get() == "periodic" and tail.GetWrapAttr().Get() == "nonperiodic"
    for c in (ring, tail):
        n = np.array(c.GetPointsAttr().Get(2.0))
        assert c.GetWidthsInterpolation() == "vertex" and len(c.GetWidthsAttr().Get(2.0)) == len(n)
        assert c.GetCurveVertexCountsAttr().Get()[0] == len(n)
    assert len(tail.GetPointsAttr().Get(2.0)) % 3 == 1  # nonperiodic: 3 per segment + 1
    assert len(ring.GetPointsAttr().Get(2.0)) % 3 == 0  # periodic: 3 per segment
    # the tail is 2 px wide at every vertex: width / (depth * span / W)
    pts = np.array(tail.GetPointsAttr().Get(2.0))
    _, z = CAM.world_to_screen(pts)
    span = CAM.window()[1, 0] - CAM.window()[0, 0]
    np.testing.assert_allclose(np.array(tail.GetWidthsAttr().Get(2.0)) * W / (z * span), 2.0, rtol=1e-5)


def test_basis_curves_carry_the_width_along_a_stroke(tmp_path, capsys):
    import dataclasses

    from vdbflow.adapters.usd.basis import vertex_params
    from vdbflow.io.result import save_result

    res = synthetic_result()
    tail = res.strokes[1]
    # 2 px at the tail's start, 0.5 px at its end (u over 0..1), linear in the curve's parameter
    styled = dataclasses.replace(tail, style=dataclasses.replace(tail.style, profile=((0, 1, 1), (1, 0.25, 1))))
    save_result(tmp_path / "r.npz", dataclasses.replace(res, strokes=(res.strokes[0], styled)))
    args = ["render", str(tmp_path / "r.npz"), "--out", str(tmp_path / "o"), "--formats", "usd", "--quiet"]
    assert main(args + ["--usd-curves", "basis"]) == 0, capsys.readouterr().err
    stage = Usd.Stage.Open(str(tmp_path / "o" / "strokes.usda"))
    c = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Strokes/tail"))
    pts = np.array(c.GetPointsAttr().Get(2.0))
    _, z = CAM.world_to_screen(pts)
    span = CAM.window()[1, 0] - CAM.window()[0, 0]
    px = np.array(c.GetWidthsAttr().Get(2.0)) * W / (z * span)
    u = vertex_params(res.strokes_at(0)[1], len(pts))
    assert u[0] == 0 and u[-1] == 1 and np.all(np.diff(u) > 0)
    np.testing.assert_allclose(px, 2.0 * (1 - 0.75 * u), rtol=1e-5)


def test_basis_curves_refuse_velocities(tmp_path):
    res = synthetic_result()
    frames = [(t, s) for _, t, s in res.frame_list()]
    with pytest.raises(RenderError, match="velocities are written on NurbsCurves only"):
        write_usd_curves(tmp_path / "x.usda", frames, camera=CAM, kind="basis", velocities=True)
    with pytest.raises(RenderError, match="'nurbs' or 'basis'"):
        write_usd_curves(tmp_path / "x.usda", frames, camera=CAM, kind="bspline")

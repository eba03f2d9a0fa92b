"""Adapter: the animated strokes as a USD layer of ``UsdGeom.NurbsCurves``.

This module owns writing one ``NurbsCurves`` prim per stroke under
``/Strokes``: ``points`` time-sampled (time code = seconds x fps),
``curveVertexCounts`` ``[K]``, ``order`` ``[degree + 1]``, ``knots``
(``K + order`` values), ``pointWeights``, ``ranges`` (the knot domain),
``widths`` (in world units: the stroke's pixel width at the first frame,
converted at its mean depth through the camera; one constant value, or with a
style ``profile`` one per control point, ``vertex`` interpolation, times the
profile's width factor at the point's Greville abscissa, its parameter on the
curve), and the ``displayColor`` / ``displayOpacity`` primvars (constant, or
per control point, ``vertex``, where the style's ``color_profile`` / ``profile``
vary them along the stroke: :func:`~vdbflow.adapters.usd.look.vertex_look`), ``extent`` per time sample.  A stroke whose curve changes its control point count or
knots over time (a refit with dynamic control points) gets
``curveVertexCounts``, ``knots``, ``pointWeights`` and ``ranges``
time-sampled too, at every time code, so each time code is a valid curve on
its own (USD holds rather than interpolates arrays whose sizes differ), and
so do its per-vertex widths and primvars.  The stage's ``timeCodesPerSecond`` and
``framesPerSecond`` are the clip's fps; the up axis is Y.

``pxr`` is imported lazily (:class:`DependencyError` when missing).  The
layer is written to a temporary name and renamed.
"""

from __future__ import annotations

import os

import numpy as np

from ...core.deps import require_pxr
from ...core.errors import RenderError
from ...core.strokes import greville, linear_from_srgb
from .look import vertex_look

__all__ = ["write_usd_curves", "world_width"]


def _pxr():
    return require_pxr("writing USD curves", "Gf", "Sdf", "Tf", "Usd", "UsdGeom", "Vt")


def world_width(stroke, camera, image_width: float) -> float:
    """The stroke's pixel width in world units at its mean depth (first control points' camera)."""
    from ...draw.render import stroke_width_px

    px = stroke_width_px(stroke.style, image_width)
    w = camera.window()
    span = w[1, 0] - w[0, 0]
    if camera.projection == "perspective":
        _, z = camera.world_to_screen(stroke.points)
        z = z[z > 0]
        depth = float(np.mean(z)) if len(z) else 1.0
        return px * depth * span / image_width
    return px * span / image_width


def _look(curve, s) -> None:
    """A curve prim's constant colour and opacity (those that do not vary along the stroke:
    :func:`~vdbflow.adapters.usd.look.vertex_look` writes the others), and the stroke's custom data."""
    Gf, _, _, _, UsdGeom, Vt = _pxr()
    if s.style.color_profile is None:
        rgb = linear_from_srgb(s.style.color).tolist()  # linear, as USD's displayColor is (.look)
        curve.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*rgb)]))
    if s.style.profile is None:
        curve.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.constant).Set(Vt.FloatArray([s.style.opacity]))
    prim = curve.GetPrim()
    prim.SetCustomDataByKey("vdbflow:closed", bool(s.closed))
    prim.SetCustomDataByKey("vdbflow:name", s.name)


def _point_velocities(curves, seconds) -> list:
    """Control-point velocities per time sample (second-order differences, as ``np.gradient``),
    taken only between neighbouring samples whose curves share their knots: where a refit curve
    gains control points, that side is one-sided (or zero if neither neighbour matches)."""
    same = [a.count == b.count and np.array_equal(a.knots, b.knots) for a, b in zip(curves, curves[1:])]
    if all(same):
        return list(np.gradient(np.stack([c.points for c in curves]), seconds, axis=0))
    out = []
    for k, c in enumerate(curves):
        lo = k > 0 and same[k - 1]
        hi = k < len(curves) - 1 and same[k]
        if lo and hi:
            v = (curves[k + 1].points - curves[k - 1].points) / (seconds[k + 1] - seconds[k - 1])
        elif hi:
            v = (curves[k + 1].points - c.points) / (seconds[k + 1] - seconds[k])
        elif lo:
            v = (c.points - curves[k - 1].points) / (seconds[k] - seconds[k - 1])
        else:
            v = np.zeros_like(c.points)
        out.append(v)
    return out


def write_usd_curves(
    path,
    frames,
    *,
    fps: float = 24.0,
    camera=None,
    image_width: float = 1920.0,
    root: str = "/Strokes",
    velocities: bool = False,
    meters_per_unit: float = 1.0,
    up_axis: str = "Y",
    kind: str = "nurbs",
    tolerance: float = 0.5,
) -> None:
    """Write animated strokes as NurbsCurves (or, ``kind="basis"``, cubic Bézier BasisCurves).

    Parameters
    ----------
    path : path
        ``.usda`` / ``.usdc`` / ``.usd``.
    frames : sequence of (time, list of Stroke)
        Times in seconds; every list has the same strokes (names, degrees) in
        the same order; points, and with them counts, knots and weights, may change.
    fps : float
        Time codes per second.
    camera : Camera, CameraTrack or None
        For converting pixel widths to world widths (None: widths are the
        pixel widths, unconverted).
    image_width : float
        The render width in pixels that the widths refer to.
    velocities : bool
        Also author each curve's ``velocities`` (control-point velocities in world units per second,
        the time derivative of the points over the given frames, second order; needs two frames or more).
    meters_per_unit, up_axis : float, str
        The layer's stage metrics (those of the scene the strokes were drawn in; default 1 m, Y up).
    kind : {"nurbs", "basis"}
        ``"basis"``: ``UsdGeom.BasisCurves``, cubic Bézier within ``tolerance`` pixels of the curves
        (:mod:`vdbflow.adapters.usd.basis`), widths per vertex; no ``velocities``.
    tolerance : float
        For ``kind="basis"``: the largest distance in pixels (through ``camera``) between the written
        segments and vdbflow's curves.
    """
    Gf, Sdf, Tf, Usd, UsdGeom, Vt = _pxr()
    frames = list(frames)
    if not frames:
        raise RenderError("no frames to write as USD curves")
    first_t, first = frames[0]
    for t, strokes in frames:
        if len(strokes) != len(first) or any(a.name != b.name or a.degree != b.degree for a, b in zip(strokes, first)):
            raise RenderError(f"the strokes at time {t} do not match those at time {first_t}")
    if velocities and len(frames) < 2:
        raise RenderError("velocities of USD curves need two frames or more")
    if kind not in ("nurbs", "basis"):
        raise RenderError(f"USD curves are 'nurbs' or 'basis', got {kind!r}")
    if kind == "basis" and velocities:
        raise RenderError("velocities are written on NurbsCurves only (--usd-curves nurbs)")
    if up_axis not in ("Y", "Z") or not (float(meters_per_unit) > 0 and np.isfinite(meters_per_unit)):
        raise RenderError(f"bad USD stage metrics: up axis {up_axis!r}, metersPerUnit {meters_per_unit!r}")
    p = os.fspath(path)
    root_, ext = os.path.splitext(p)
    if ext not in (".usda", ".usdc", ".usd"):
        raise RenderError(f"{p}: a USD layer needs a .usda, .usdc or .usd name")
    tmp = f"{root_}.tmp{os.getpid()}{ext}"
    try:
        layer = Sdf.Layer.CreateNew(tmp)
        stage = Usd.Stage.Open(layer)
        codes = [float(t) * fps for t, _ in frames]
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        stage.SetStartTimeCode(min(codes))
        stage.SetEndTimeCode(max(codes))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
        UsdGeom.Xform.Define(stage, root)
        stage.SetDefaultPrim(stage.GetPrimAtPath(root))
        used: set[str] = set()
        cam0 = camera.at(first_t) if camera is not None else None
        if kind == "basis":
            from .basis import check_tolerance, write_basis_curves

            made = write_basis_curves(
                stage, root, frames, codes, camera=camera, image_width=image_width, tolerance=check_tolerance(tolerance)
            )
            for curve, _name, i in made:
                s = first[i]
                _look(curve, s)
                ext_attr = curve.CreateExtentAttr()
                pts_attr, w_attr = curve.GetPointsAttr(), curve.GetWidthsAttr()
                for code in codes:
                    pts, w = np.array(pts_attr.Get(code)), np.array(w_attr.Get(code))
                    lo, hi = (pts - w[:, None] / 2).min(axis=0), (pts + w[:, None] / 2).max(axis=0)
                    ext_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]), code)
        for i, s in enumerate(first if kind == "nurbs" else ()):
            name = Tf.MakeValidIdentifier(s.name or f"stroke_{i}")
            while name in used:
                name += "_"
            used.add(name)
            curve = UsdGeom.NurbsCurves.Define(stage, f"{root}/{name}")
            curve.CreateOrderAttr(Vt.IntArray([s.order]))
            varying = any(
                f[1][i].count != s.count
                or not np.array_equal(f[1][i].knots, s.knots)
                or not np.array_equal(f[1][i].weights, s.weights)
                for f in frames
            )
            topo = (
                curve.CreateCurveVertexCountsAttr(),
                curve.CreateKnotsAttr(),
                curve.CreatePointWeightsAttr(),
                curve.CreateRangesAttr(),
            )
            for code, (_, strokes) in zip(codes, frames) if varying else [(None, frames[0])]:
                c = strokes[i]
                vals = (
                    Vt.IntArray([c.count]),
                    Vt.DoubleArray(c.knots.tolist()),
                    Vt.DoubleArray(c.weights.tolist()),
                    Vt.Vec2dArray([Gf.Vec2d(*c.domain)]),
                )
                for attr, v in zip(topo, vals):
                    if code is None:
                        attr.Set(v)
                    else:
                        attr.Set(v, code)
            w = world_width(s, cam0, image_width) if cam0 is not None else s.style.width
            w_attr = curve.CreateWidthsAttr()
            if s.style.profile is None:
                w_attr.Set(Vt.FloatArray([float(w)]))
                curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            else:  # per control point, at its Greville abscissa (every time code when the knots change)
                curve.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
            _look(curve, s)
            reach = float(w) * (1.0 if s.style.profile is None else max(1.0, max(n[1] for n in s.style.profile)))
            if s.style.varies:
                for code, (_, strokes) in zip(codes, frames) if varying else [(None, frames[0])]:
                    c = strokes[i]
                    u = greville(c.knots, c.degree)
                    if s.style.profile is not None:
                        wv = Vt.FloatArray.FromNumpy((float(w) * s.style.factors_at(u)[0]).astype(np.float32))
                        if code is None:
                            w_attr.Set(wv)
                        else:
                            w_attr.Set(wv, code)
                    vertex_look(curve, s.style, u, code)
            pts_attr = curve.CreatePointsAttr()
            ext_attr = curve.CreateExtentAttr()
            if velocities:
                vel_attr = curve.CreateVelocitiesAttr()
                seconds = np.array([float(t) for t, _ in frames])
                vel = _point_velocities([st[i] for _, st in frames], seconds)
            for k, (code, (_, strokes)) in enumerate(zip(codes, frames)):
                pts = strokes[i].points
                pts_attr.Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)), code)
                if velocities:
                    vel_attr.Set(Vt.Vec3fArray.FromNumpy(vel[k].astype(np.float32)), code)
                lo, hi = pts.min(axis=0) - reach / 2, pts.max(axis=0) + reach / 2
                ext_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]), code)
        layer.Save()
        del stage, layer
        os.replace(tmp, p)
    except RenderError:
        raise
    except Exception as exc:  # pxr raises Tf.ErrorException
        raise RenderError(f"{p}: writing the USD layer failed: {exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)

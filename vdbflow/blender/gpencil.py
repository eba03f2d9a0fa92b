"""Grease Pencil v3 in and out: a vdbflow result as an animated Grease Pencil object, a Grease Pencil
layer's strokes at a frame as a vdbflow key frame.

Owns :func:`import_result`, :func:`export_keyframe`, :func:`advect_layer` (a layer's drawing carried
through a motion cache by vdbflow and brought back) and :func:`scene_camera` / :func:`scene_camera_track`.

**Import.**  One Grease Pencil v3 object (``bpy.data.grease_pencils_v3``) with one layer; at every
whole frame of the result a key frame of that layer holds one stroke per vdbflow stroke: the stroke's
curve (the refit curve at that sample) evaluated at ``per_span`` points a span, as a poly stroke
(closed strokes cyclic).  The points are in vdbflow world units and the object's matrix is
:func:`vdbflow.blender.units.to_blender` of the scene's stage metrics (the result's motion cache's,
:meth:`vdbflow.io.result.AdvectResult.stage_metrics`), the same transform Blender's USD importer gives
the scene, so the strokes sit where they are beside the imported character and render from the scene
camera with it (and behind it).  Colour: one material per distinct colour / fill (Blender's linear
colour from vdbflow's sRGB); opacity: the points' opacity; width: each point's radius is the stroke's
pixel width (``vdbflow.draw.render.stroke_width_px`` at the stroke's mean depth, on the result's canvas)
at that point's depth, so the drawn width on screen is vdbflow's; both times the style's ``profile``
factors at the point's curve parameter (width and opacity along the stroke).  A style with a
``color_profile`` gives every point a vertex colour (``vertex_color``, Blender's linear colour, alpha
1: it replaces the material's) of the profile at the point's parameter.  Per stroke (curve attributes):
``vdbflow_stroke`` (index of the key stroke, its name in the data-block's ``vdbflow_names``),
``vdbflow_emit`` (0 carried, 1 emitted from its start, 2 from its end), ``vdbflow_trail`` (seconds, 0:
chosen at the key), ``vdbflow_air`` (0 world, 1 camera, 2 wind) and ``vdbflow_wind`` (the wind's velocity).

**Export.**  The strokes of a layer's drawing at a frame (the key frame at or before it), each as a
degree-1 :class:`~vdbflow.core.strokes.Stroke2D` through its points projected by the camera, with a
depth per point (the points' distance along the camera's viewing axis): lifting then needs no
depth guess.  The same attributes give the emission back (``emit``/``trail``/``air`` of the JSON);
a stroke drawn in Blender without them is carried.  Style: the material's stroke colour (mixed with
the points' vertex colour by its alpha), the points' mean opacity times the colour's alpha, the
width in pixels from the points' radii at their depths (their mean), and where the points' radii or
opacities vary, a ``profile`` of them along the stroke (:func:`vdbflow.core.strokes.profile_at_points`:
factors of the means at the points' parameters), where the points' mixed colours (vertex colour over
the material's by its alpha) vary, a ``color_profile`` of them (sRGB, at the points' parameters:
:func:`vdbflow.core.strokes.color_profile_at_points`), a fill when the material shows one on a cyclic
stroke.  Strokes of fewer than two points (dots) are left out with a :class:`BlenderWarning`.
"""

from __future__ import annotations

import os
import warnings

import bpy
import numpy as np
from mathutils import Matrix

from ..core.errors import BlenderError
from ..core.strokes import (
    Emission,
    Stroke2D,
    StrokeStyle,
    clamped_uniform_knots,
    color_profile_at_points,
    linear_from_srgb,
    profile_at_points,
    srgb_from_linear,
)
from .units import apply, from_blender, to_blender

__all__ = [
    "import_result",
    "export_keyframe",
    "advect_layer",
    "scene_camera",
    "scene_camera_track",
    "BlenderWarning",
    "EMIT_CODES",
    "AIR_CODES",
]

#: ``vdbflow_emit`` attribute values
EMIT_CODES = {None: 0, "start": 1, "end": 2}
#: ``vdbflow_air`` attribute values
AIR_CODES = {"world": 0, "camera": 1, "wind": 2}


class BlenderWarning(UserWarning):
    """Something of a Grease Pencil drawing was left out of a key frame."""


# -- attributes ---------------------------------------------------------------------------------


def _attr(drawing, name: str, kind: str, domain: str):
    a = drawing.attributes.get(name)
    if a is None:
        a = drawing.attributes.new(name, kind, domain)
    return a


def _set(drawing, name: str, kind: str, domain: str, values, key: str = "value") -> None:
    _attr(drawing, name, kind, domain).data.foreach_set(key, np.ascontiguousarray(values).ravel())


def _get(drawing, name: str, n: int, *, width: int = 1, key: str = "value", dtype=np.float32):
    a = drawing.attributes.get(name)
    if a is None:
        return None
    out = np.zeros(n * width, dtype=dtype)
    a.data.foreach_get(key, out)
    return out.reshape(n, width) if width > 1 else out


# -- import ---------------------------------------------------------------------------------------


def _material(gp, style: StrokeStyle, closed: bool, cache: dict) -> int:
    fill = style.fill if closed else None
    key = (style.color, fill, style.fill_opacity if fill else None)
    if key in cache:
        return cache[key]
    mat = bpy.data.materials.new(f"vdbflow {len(cache)}")
    bpy.data.materials.create_gpencil_data(mat)
    g = mat.grease_pencil
    g.color = (*linear_from_srgb(style.color).tolist(), 1.0)
    g.show_stroke = True
    g.show_fill = fill is not None
    if fill is not None:
        g.fill_color = (*linear_from_srgb(fill).tolist(), float(style.fill_opacity))
    gp.materials.append(mat)
    cache[key] = len(gp.materials) - 1
    return cache[key]


def _samples(stroke, per_span: int) -> np.ndarray:
    xyz = stroke.evaluate(stroke.sample_params(per_span))
    if stroke.closed and len(xyz) > 2 and np.allclose(xyz[0], xyz[-1]):
        xyz = xyz[:-1]  # cyclic: the end is the start
    return xyz


def import_result(
    result,
    *,
    name: str | None = None,
    scene=None,
    per_span: int = 8,
    layer: str = "vdbflow",
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
):
    """Add a vdbflow result to a Blender scene as an animated Grease Pencil v3 object.

    Parameters
    ----------
    result : path or AdvectResult
        The ``.npz`` of ``vdbflow advect`` (:func:`vdbflow.load_result`), or a loaded result.
    name : str, optional, keyword-only
        The object's name (default: the file's stem, or ``"vdbflow"``).
    scene : bpy.types.Scene, optional, keyword-only
        Default the context's scene; the object is linked to its collection.
    per_span : int, keyword-only
        Points per NURBS span of each stroke.
    layer : str, keyword-only
        The Grease Pencil layer's name.
    meters_per_unit, up_axis : float, str, optional, keyword-only
        The scene's stage metrics; default those of the result's motion cache, else 1 and ``"Y"``.

    Returns
    -------
    bpy.types.Object
        Its data a ``GreasePencilv3``; custom properties ``vdbflow_result`` (the file, when given as
        one), ``vdbflow_meters_per_unit``, ``vdbflow_up_axis``.
    """
    from ..io.result import AdvectResult, load_result

    path = None
    if not isinstance(result, AdvectResult):
        path = os.path.abspath(os.fspath(result))
        result = load_result(path)
    if result.space != "world":
        raise BlenderError(f"{path or 'the result'}: a {result.space!r} result has no 3D strokes to import")
    mpu, up = result.stage_metrics()
    mpu = mpu if meters_per_unit is None else float(meters_per_unit)
    up = up if up_axis is None else up_axis
    m = to_blender(mpu, up)
    scene = scene or bpy.context.scene
    title = name or (os.path.splitext(os.path.basename(path))[0] if path else "vdbflow")
    gp = bpy.data.grease_pencils_v3.new(title)
    obj = bpy.data.objects.new(title, gp)
    scene.collection.objects.link(obj)
    obj.matrix_world = Matrix(m.tolist())
    if path:
        obj["vdbflow_result"] = path
    obj["vdbflow_meters_per_unit"] = mpu
    obj["vdbflow_up_axis"] = up
    gp["vdbflow_names"] = [s.name for s in result.strokes]
    lay = gp.layers.new(layer)
    mats: dict = {}
    from ..draw.render import stroke_width_px

    image_w = float(result.image_size[0])
    for frame, time, strokes in result.frame_list():
        cam = result.camera.at(time)
        span = float(cam.window()[1, 0] - cam.window()[0, 0])
        drawing = lay.frames.new(int(round(frame))).drawing
        pts = [_samples(s, per_span) for s in strokes]
        drawing.add_strokes([len(p) for p in pts])
        radius, opacity, colors = [], [], []
        for s, p in zip(strokes, pts):
            _, z = cam.world_to_screen(p)
            z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
            zm = float(np.nanmean(z)) if np.any(np.isfinite(z)) else 1.0
            px = stroke_width_px(s.style, image_w, zm)
            if cam.projection == "perspective":
                r = 0.5 * px * np.nan_to_num(z, nan=zm) * span / image_w
            else:
                r = np.full(len(p), 0.5 * px * span / image_w)
            # width and opacity along the stroke (the style's profile, at the points' parameters)
            u = s.sample_params(per_span)[: len(p)]
            wf, of = s.style.factors_at(u)
            radius.append(r * wf)
            opacity.append(np.clip(s.style.opacity * of, 0.0, 1.0))
            # colour along the stroke: vertex colours (alpha 1, replacing the material's); alpha 0 (the
            # material's colour) on a stroke of one colour
            c = linear_from_srgb(s.style.colors_at(u))
            colors.append(np.c_[c, np.full(len(p), 1.0 if s.style.color_profile is not None else 0.0)])
        _set(drawing, "position", "FLOAT_VECTOR", "POINT", np.concatenate(pts).astype(np.float32), "vector")
        _set(drawing, "radius", "FLOAT", "POINT", np.concatenate(radius).astype(np.float32))
        _set(drawing, "opacity", "FLOAT", "POINT", np.concatenate(opacity).astype(np.float32))
        if any(s.style.color_profile is not None for s in strokes):
            _set(drawing, "vertex_color", "FLOAT_COLOR", "POINT", np.concatenate(colors).astype(np.float32), "color")
        emit = [getattr(k, "emission", None) for k in result.strokes]  # the key strokes' (refits may drop it)
        _set(drawing, "cyclic", "BOOLEAN", "CURVE", np.array([s.closed for s in strokes], bool))
        _set(
            drawing,
            "material_index",
            "INT",
            "CURVE",
            np.array([_material(gp, s.style, s.closed, mats) for s in strokes], np.int32),
        )
        _set(drawing, "vdbflow_stroke", "INT", "CURVE", np.arange(len(strokes), dtype=np.int32))
        _set(drawing, "vdbflow_emit", "INT", "CURVE", np.array([EMIT_CODES[e and e.end] for e in emit], np.int32))
        trail = [e.trail if e is not None and e.trail is not None else 0.0 for e in emit]
        _set(drawing, "vdbflow_trail", "FLOAT", "CURVE", np.array(trail, np.float32))
        _set(
            drawing,
            "vdbflow_air",
            "INT",
            "CURVE",
            np.array([AIR_CODES[e.air_kind] if e else 0 for e in emit], np.int32),
        )
        wind = [e.wind if e is not None and e.wind is not None else np.zeros(3) for e in emit]
        _set(drawing, "vdbflow_wind", "FLOAT_VECTOR", "CURVE", np.array(wind, np.float32), "vector")
    return obj


# -- export ----------------------------------------------------------------------------------------


def scene_camera(scene=None, *, meters_per_unit: float = 1.0, up_axis: str = "Z", camera_object=None):
    """The scene's camera (or ``camera_object``) now, as a vdbflow :class:`~vdbflow.core.camera.Camera` in
    vdbflow world coordinates (the inverse of :func:`vdbflow.blender.units.to_blender` of the metrics).

    Lens: ``focal_length`` = the lens in mm and the film in mm (the sensor fitted as Blender fits it to the
    render's aspect), shifts as film offsets; an orthographic camera's ``ortho_scale`` as its window.
    """
    from ..core.camera import Camera

    scene = scene or bpy.context.scene
    ob = camera_object or scene.camera
    if ob is None or ob.type != "CAMERA":
        raise BlenderError(f"scene {scene.name!r} has no camera to project the strokes with")
    cam = ob.data
    rx = scene.render.resolution_x * scene.render.pixel_aspect_x
    ry = scene.render.resolution_y * scene.render.pixel_aspect_y
    fit = cam.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if rx >= ry else "VERTICAL"
    m = from_blender(meters_per_unit, up_axis) @ np.array(ob.matrix_world, dtype=np.float64)
    r = m[:3, :3]
    scale = np.linalg.norm(r, axis=0)
    m[:3, :3] = r / scale  # a rigid camera: distances along the view stay world units
    if cam.type == "ORTHO":
        # USD's orthographic film is in tenths of a world unit
        size = cam.ortho_scale / float(np.mean(scale)) * 10.0
        projection, focal = "orthographic", 50.0
    else:
        size = cam.sensor_width if fit == "HORIZONTAL" else cam.sensor_height
        projection, focal = "perspective", cam.lens
    ha, va = (size, size * ry / rx) if fit == "HORIZONTAL" else (size * rx / ry, size)
    big = max(ha, va)
    s_unit = float(np.mean(scale))
    return Camera(
        m,
        projection=projection,
        focal_length=focal,
        horizontal_aperture=ha,
        vertical_aperture=va,
        horizontal_aperture_offset=cam.shift_x * big,
        vertical_aperture_offset=cam.shift_y * big,
        clipping_range=(cam.clip_start / s_unit, cam.clip_end / s_unit),
    )


def _f32(x) -> float:
    """A float32 attribute's value as the decimal it was written from (7 significant digits)."""
    return float(f"{float(x):.7g}")


def _gp_object(obj):
    if obj is None or getattr(obj, "type", None) != "GREASEPENCIL" or not hasattr(obj.data, "layers"):
        raise BlenderError(f"{getattr(obj, 'name', obj)!r} is not a Grease Pencil (v3) object")
    return obj.data


def _style_of(
    obj, drawing, sl: slice, mat_index: int, z, px_w: float, span: float, ortho: bool, radius_scale, closed=False
):
    """The StrokeStyle of the points ``sl`` of ``drawing`` (material ``mat_index``) at depths ``z``: the
    mean width and opacity, and where the points' radii or opacities vary, a profile of them along the
    degree-1 stroke through the points (``closed``: with the first point repeated at the end)."""
    mats = [s.material for s in obj.material_slots] or list(obj.data.materials)
    mat = mats[mat_index] if 0 <= mat_index < len(mats) else None
    g = mat.grease_pencil if mat is not None and mat.grease_pencil is not None else None
    color = np.array(g.color[:3]) if g is not None else np.zeros(3)
    alpha = float(g.color[3]) if g is not None else 1.0
    n = sl.stop - sl.start
    cols = drawing.attributes.get("vertex_color")
    point_colors = None
    if cols is not None:
        allc = np.zeros(len(cols.data) * 4, np.float32)
        cols.data.foreach_get("color", allc)
        c = allc.reshape(-1, 4)[sl].astype(np.float64)
        # each point's colour as Blender mixes it: the vertex colour over the material's by its alpha
        point_colors = (1 - c[:, 3:]) * color[None, :] + c[:, 3:] * c[:, :3]
        mix = float(np.mean(c[:, 3]))
        if mix > 0:
            color = (1 - mix) * color + mix * np.mean(c[:, :3], axis=0)
    op = drawing.attributes.get("opacity")
    if op is not None:
        allo = np.zeros(len(op.data), np.float32)
        op.data.foreach_get("value", allo)
        point_opacity = allo[sl].astype(np.float64)
        opacity = float(np.mean(point_opacity))
    else:
        point_opacity = None
        opacity = 1.0
    rad = drawing.attributes.get("radius")
    if rad is not None:
        allr = np.zeros(len(rad.data), np.float32)
        rad.data.foreach_get("value", allr)
        r = allr[sl].astype(np.float64) * radius_scale
    else:
        r = np.full(n, 0.01 * radius_scale)
    widths = 2 * r * px_w / span if ortho else 2 * r * px_w / (z * span)
    ends = (lambda a: np.concatenate([a, a[:1]])) if closed else (lambda a: a)
    profile = profile_at_points(
        clamped_uniform_knots(n + bool(closed), 1),
        1,
        widths=ends(r) if rad is not None else None,  # the drawn radii (pressure), not the depths
        opacities=None if point_opacity is None else ends(point_opacity),
    )
    color_profile = None
    if point_colors is not None:
        srgb = srgb_from_linear(point_colors)
        color_profile = color_profile_at_points(clamped_uniform_knots(n + bool(closed), 1), 1, ends(srgb))
    fill = None
    fill_opacity = 1.0
    if g is not None and g.show_fill:
        fill = tuple(srgb_from_linear(g.fill_color[:3]).tolist())
        fill_opacity = float(g.fill_color[3])
    return StrokeStyle(
        color=tuple(srgb_from_linear(color).tolist()),
        opacity=float(np.clip(opacity * alpha, 0.0, 1.0)),
        width=float(np.mean(widths)),
        fill=fill,
        fill_opacity=float(np.clip(fill_opacity, 0.0, 1.0)),
        canvas_width=px_w,
        profile=profile,
        color_profile=color_profile,
    )


def export_keyframe(
    obj,
    path=None,
    *,
    layer: str | None = None,
    frame: int | None = None,
    camera=None,
    width: float | None = None,
    height: float | None = None,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
    scene=None,
):
    """A Grease Pencil layer's strokes at a frame as a vdbflow key frame (and its JSON file).

    Parameters
    ----------
    obj : bpy.types.Object
        A Grease Pencil v3 object.
    path : path or None
        Where to write the ``vdbflow.strokes`` JSON (:func:`vdbflow.io.keyframes.write_strokes_json`);
        None writes nothing.
    layer : str, optional, keyword-only
        The layer's name (default the active layer).
    frame : int, optional, keyword-only
        Default the scene's current frame; the layer's key frame at or before it is read.
    camera : Camera, CameraTrack or None, keyword-only
        Projects the points (a track: at ``frame / fps``).  Default: the camera of the result the object
        was imported from (``vdbflow_result``), else the scene's camera (:func:`scene_camera`).
    width, height : float, optional, keyword-only
        The key frame's canvas in pixels: default the result's canvas, else the scene's render size.
    meters_per_unit, up_axis : float, str, optional, keyword-only
        The vdbflow scene's stage metrics: default the object's (``vdbflow_meters_per_unit`` /
        ``vdbflow_up_axis``, set on import), else 1 and ``"Z"`` (vdbflow world = Blender's world).

    Returns
    -------
    KeyFrame
        Its strokes (:class:`Stroke2D`, a depth per point), canvas and frame.
    """
    from ..io.keyframes import KeyFrame, write_strokes_json

    gp = _gp_object(obj)
    scene = scene or bpy.context.scene
    lay = gp.layers.get(layer) if layer is not None else gp.layers.active
    if lay is None:
        raise BlenderError(
            f"{obj.name!r} has no layer {layer!r}" if layer else f"{obj.name!r} has no active Grease Pencil layer"
        )
    frame = scene.frame_current if frame is None else int(frame)
    fr = lay.get_frame_at(frame)
    if fr is None:
        raise BlenderError(f"{obj.name!r}: layer {lay.name!r} has no drawing at or before frame {frame}")
    mpu = meters_per_unit if meters_per_unit is not None else obj.get("vdbflow_meters_per_unit", 1.0)
    up = up_axis if up_axis is not None else obj.get("vdbflow_up_axis", "Z")
    fps = scene.render.fps / scene.render.fps_base
    res = None
    src = obj.get("vdbflow_result")
    if (camera is None or width is None or height is None) and src and os.path.isfile(src):
        from ..io.result import load_result

        res = load_result(src)
    if camera is None:
        camera = res.camera if res is not None else scene_camera(scene, meters_per_unit=mpu, up_axis=up)
    if hasattr(camera, "at"):
        camera = camera.at(frame / fps)
    if width is None or height is None:
        if res is not None:
            w0, h0 = res.image_size
        else:
            pct = scene.render.resolution_percentage / 100.0
            w0, h0 = scene.render.resolution_x * pct, scene.render.resolution_y * pct
        width = float(w0) if width is None else float(width)
        height = float(h0) if height is None else float(height)
    drawing = fr.drawing
    m = from_blender(mpu, up) @ np.array(obj.matrix_world, dtype=np.float64)
    radius_scale = abs(np.linalg.det(m[:3, :3])) ** (1 / 3)
    n_pts = len(drawing.attributes["position"].data) if "position" in drawing.attributes else 0
    pos = _get(drawing, "position", n_pts, width=3, key="vector", dtype=np.float64)
    offsets = np.array([drawing.curve_offsets[i].value for i in range(len(drawing.curve_offsets))], np.int64)
    n_curves = len(offsets) - 1
    ints = {
        k: _get(drawing, k, n_curves, dtype=np.int32)
        for k in ("material_index", "vdbflow_stroke", "vdbflow_emit", "vdbflow_air")
    }
    trail = _get(drawing, "vdbflow_trail", n_curves)
    wind = _get(drawing, "vdbflow_wind", n_curves, width=3, key="vector")
    cyclic = _get(drawing, "cyclic", n_curves, dtype=bool)
    names = list(gp.get("vdbflow_names", []))
    span = float(camera.window()[1, 0] - camera.window()[0, 0])
    ortho = camera.projection != "perspective"
    strokes, dropped = [], 0
    for k in range(n_curves):
        sl = slice(int(offsets[k]), int(offsets[k + 1]))
        if sl.stop - sl.start < 2:
            dropped += 1
            continue
        xyz = apply(m, pos[sl])
        px, z = camera.world_to_pixel(xyz, width, height)
        if not np.all(np.isfinite(px)) or not np.all(z > 0):
            raise BlenderError(
                f"{obj.name!r}, layer {lay.name!r}, frame {fr.frame_number}: stroke {k} is (partly) behind the camera"
            )
        idx = int(ints["vdbflow_stroke"][k]) if ints["vdbflow_stroke"] is not None else -1
        name = names[idx] if 0 <= idx < len(names) else f"{lay.name}.{k}"
        code = int(ints["vdbflow_emit"][k]) if ints["vdbflow_emit"] is not None else 0
        emission = None
        closed = bool(cyclic[k]) if cyclic is not None else False
        if code in (1, 2) and not closed:
            air_code = int(ints["vdbflow_air"][k]) if ints["vdbflow_air"] is not None else 0
            air = {0: "world", 1: "camera"}.get(air_code)
            if air is None:
                air = "wind=" + ",".join(repr(_f32(x)) for x in wind[k])
            t = _f32(trail[k]) if trail is not None else 0.0
            emission = Emission("start" if code == 1 else "end", t if t > 0 else None, air)
        if closed:  # the key frame's closed curve ends where it starts
            px, z = np.vstack([px, px[:1]]), np.concatenate([z, z[:1]])
        mi = int(ints["material_index"][k]) if ints["material_index"] is not None else 0
        style = _style_of(obj, drawing, sl, mi, z[: sl.stop - sl.start], width, span, ortho, radius_scale, closed)
        strokes.append(
            Stroke2D(
                px,
                degree=1,
                closed=closed,
                style=style,
                name=name,
                depth=z,
                canvas=(width, height),
                emission=emission,
            )
        )
    if dropped:
        warnings.warn(
            f"{obj.name!r}, layer {lay.name!r}, frame {fr.frame_number}: {dropped} stroke(s) of fewer than two "
            "points left out",
            BlenderWarning,
            stacklevel=2,
        )
    if not strokes:
        raise BlenderError(f"{obj.name!r}, layer {lay.name!r}, frame {fr.frame_number}: no strokes to export")
    key = KeyFrame(tuple(strokes), float(width), float(height), float(fr.frame_number), os.fspath(path or ""))
    if path is not None:
        write_strokes_json(path, strokes, width=width, height=height, frame=float(fr.frame_number))
    return key


def scene_camera_track(scene=None, *, frames: tuple[int, int], meters_per_unit: float = 1.0, up_axis: str = "Z"):
    """The scene's camera at every frame of ``frames`` (inclusive) as a vdbflow
    :class:`~vdbflow.core.camera.CameraTrack` (times ``frame / fps``); the current frame is restored."""
    from ..core.camera import CameraTrack

    scene = scene or bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    old = (scene.frame_current, scene.frame_subframe)
    cams, times = [], []
    try:
        for f in range(int(frames[0]), int(frames[1]) + 1):
            scene.frame_set(f)
            cams.append(scene_camera(scene, meters_per_unit=meters_per_unit, up_axis=up_axis))
            times.append(f / fps)
    finally:
        scene.frame_set(old[0], subframe=old[1])
    if len(cams) == 1:
        cams, times = cams * 2, [times[0], times[0] + 1 / fps]
    return CameraTrack(times, tuple(cams))


def advect_layer(obj, cache, *, layer: str | None = None, frame: int | None = None, out=None, scene=None, **options):
    """Run vdbflow's advection on a Grease Pencil layer's drawing and bring the result back.

    The layer's strokes at ``frame`` (:func:`export_keyframe`, a depth per point, through the scene's
    camera) are carried through the motion cache ``cache`` (:func:`vdbflow.advect_keyframe`, camera:
    the scene's camera over the cache's frames, :func:`scene_camera_track`, in the cache's stage
    metrics), saved to ``out`` (default ``CACHE/../OBJECT.npz``) and imported as a new Grease Pencil
    object (:func:`import_result`), which is returned.  ``options`` go to ``advect_keyframe``.
    """
    from ..app.advect import advect_keyframe
    from ..io.manifest import read_manifest
    from ..io.result import save_result

    scene = scene or bpy.context.scene
    man = read_manifest(cache)
    mpu, up = man.meters_per_unit, man.up_axis
    track = scene_camera_track(scene, frames=man.frames, meters_per_unit=mpu, up_axis=up)
    frame = scene.frame_current if frame is None else int(frame)
    pct = scene.render.resolution_percentage / 100.0
    w, h = scene.render.resolution_x * pct, scene.render.resolution_y * pct
    key = export_keyframe(
        obj, layer=layer, frame=frame, camera=track, width=w, height=h, meters_per_unit=mpu, up_axis=up, scene=scene
    )
    res = advect_keyframe(man.cache_dir, key, track, key_frame=float(key.frame), **options)
    path = os.fspath(out) if out is not None else os.path.join(os.path.dirname(man.cache_dir), f"{obj.name}.npz")
    save_result(path, res)
    return import_result(path, scene=scene, name=f"{obj.name} advected")

"""Blender's animated objects to a vdbflow motion cache, through vdbflow's array export API.

Owns :func:`export_objects`: for every substep time code ``f + s / substeps`` of the frames asked
for, the scene is set to that (sub)frame and each object's **evaluated** mesh (modifiers, armatures,
shape keys, constraints: what the depsgraph gives) is read in world space, converted to vdbflow's
world by :func:`vdbflow.blender.units.from_blender` of the stage metrics, and its loop triangles
taken once (every object's topology must stay the same over the frames); then
:func:`vdbflow.array_motion` and :func:`vdbflow.export_motion` write the cache (``motion.usda`` too
when usd-core is importable, as it is outside Blender; Blender's own Python has no ``pxr``).  The
scene's current frame is restored afterwards.  Exporting needs vdbflow's dependencies (numba, ...)
in Blender's Python; importing results and exporting key frames do not.
"""

from __future__ import annotations

import dataclasses
import importlib.util

import bpy
import numpy as np

from ..core.errors import BlenderError
from .units import apply, from_blender

__all__ = ["export_objects"]


def _world_points(obj, depsgraph, m: np.ndarray) -> np.ndarray:
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        co = np.zeros(len(me.vertices) * 3)
        me.vertices.foreach_get("co", co)
        return apply(m @ np.array(ev.matrix_world, dtype=np.float64), co.reshape(-1, 3))
    finally:
        ev.to_mesh_clear()


def _triangles(obj, depsgraph) -> np.ndarray:
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        me.calc_loop_triangles()
        tri = np.zeros(len(me.loop_triangles) * 3, dtype=np.int64)
        me.loop_triangles.foreach_get("vertices", tri)
        return tri.reshape(-1, 3)
    finally:
        ev.to_mesh_clear()


def export_objects(
    objects,
    out,
    *,
    frames: tuple[int, int],
    substeps: int = 10,
    voxel_size: float,
    scene=None,
    meters_per_unit: float = 1.0,
    up_axis: str = "Z",
    progress=False,
    **options,
):
    """Export the motion of Blender mesh objects as a vdbflow motion cache.

    Parameters
    ----------
    objects : sequence of bpy.types.Object
        Mesh (or mesh-evaluating: curves with geometry, text...) objects, e.g. ``context.selected_objects``.
    out : path
        The cache folder.
    frames : (int, int), keyword-only
        First and last frame (inclusive).
    substeps : int, keyword-only
        Substeps per frame; the scene is evaluated at every one (no interpolation between frames).
    voxel_size : float, keyword-only
        In vdbflow world units.
    meters_per_unit, up_axis : float, str, keyword-only
        The cache's world: default 1 and ``"Z"`` (vdbflow's world is Blender's); give a USD scene's
        metrics (e.g. 0.1, ``"Y"``) to line up with a cache of the same scene exported from USD.
    options
        Further options of :func:`vdbflow.export_motion` (``band``, ``dilation``, ``resume``, ...).

    Returns
    -------
    ExportSummary
    """
    from ..export.motion import array_motion

    scene = scene or bpy.context.scene
    objects = [o for o in objects]
    if not objects:
        raise BlenderError("no objects to export")
    f0, f1 = int(frames[0]), int(frames[1])
    n = int(substeps)
    if f1 < f0 or n < 1:
        raise BlenderError(f"frames {f0}..{f1} with {substeps} substeps is no export")
    m = from_blender(meters_per_unit, up_axis)
    fps = scene.render.fps / scene.render.fps_base
    codes = [f + s / n for f in range(f0, f1 + 1) for s in range(n if f < f1 else 1)]
    old = (scene.frame_current, scene.frame_subframe)
    points = []
    try:
        scene.frame_set(f0, subframe=0.0)
        dg = bpy.context.evaluated_depsgraph_get()
        tris = [_triangles(o, dg) for o in objects]
        counts = None
        for code in codes:
            f = int(np.floor(code + 1e-9))
            scene.frame_set(f, subframe=float(code - f))
            dg = bpy.context.evaluated_depsgraph_get()
            pts = [_world_points(o, dg, m) for o in objects]
            now = [len(p) for p in pts]
            if counts is not None and now != counts:
                bad = next(o.name for o, a, b in zip(objects, counts, now) if a != b)
                raise BlenderError(f"{bad!r}: its vertex count changes at frame {code:g}; vdbflow needs one topology")
            counts = now
            points.append(np.concatenate(pts))
    finally:
        scene.frame_set(old[0], subframe=old[1])
    for o, t in zip(objects, tris):
        if not len(t):
            raise BlenderError(f"{o.name!r} has no faces to export")
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    triangles = np.concatenate([t + off for t, off in zip(tris, offsets)])
    motion = array_motion(
        np.array(codes),
        np.stack(points),
        triangles,
        fps=fps,
        prim_names=[f"/{o.name}" for o in objects],
        prim_point_counts=counts,
        prim_triangle_counts=[len(t) for t in tris],
    )
    motion = dataclasses.replace(motion, meters_per_unit=float(meters_per_unit), up_axis=up_axis)
    if importlib.util.find_spec("pxr") is not None:
        from ..adapters.usd.export import export_motion

        return export_motion(
            motion, out, voxel_size=voxel_size, substeps=n, frames=(f0, f1), progress=progress, **options
        )
    from ..export.writer import export_motion as export_arrays

    return export_arrays(motion, out, voxel_size=voxel_size, substeps=n, frames=(f0, f1), progress=progress, **options)

"""Pictures of meshes as a camera sees them: the previews' flat shading, a planar depth image, trails.

This module owns

* :func:`shade_mesh` -- the look of the previews and the report: each triangle flat-shaded by how
  squarely it faces the camera, drawn far to near by Skia (one anti-aliased draw call; the depth image of the same triangles is
  :func:`vdbflow.export.motion2d.render_motion_vectors`');
* :func:`draw_trails` -- polylines (the paths of points over time) over an image, fading with age.

Arrays in, arrays out: images are premultiplied RGBA float32 ``(H, W, 4)``; pixel ``(x, y)`` covers
``[x, x + 1) x [y, y + 1)`` of :meth:`vdbflow.core.camera.Camera.world_to_pixel`'s coordinates.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import RenderError
from ..core.limits import check_allocation

__all__ = ["shade_mesh", "draw_trails", "MESH_COLOR"]

#: the previews' mesh colour (sRGB, before shading)
MESH_COLOR = (0.55, 0.42, 0.30)


def _project(camera, pts, width, height):
    px = camera.world_to_pixel(pts, width, height)
    px = px[0] if isinstance(px, tuple) else px
    depth = -camera.world_to_camera_points(pts)[:, 2]
    return np.asarray(px, np.float64), depth


def _surface(width: int, height: int):
    from .render import skia_module

    skia = skia_module()
    w, h = int(width), int(height)
    if w < 1 or h < 1:
        raise RenderError(f"image size {width} x {height} is out of range")
    check_allocation(w * h * 16, f"a {w} x {h} float image")
    out = np.zeros((h, w, 4), np.float32)
    info = skia.ImageInfo.Make(w, h, skia.kRGBA_F32_ColorType, skia.kPremul_AlphaType)
    surface = skia.Surface.MakeRasterDirect(info, out, w * 16)
    if surface is None:
        raise RenderError(f"cannot make a {w} x {h} drawing surface")
    return skia, surface, out


def shade_mesh(points_ws, triangles, camera, width: int, height: int, *, color=MESH_COLOR) -> np.ndarray:
    """Flat-shaded triangles as ``camera`` sees them: premultiplied RGBA ``(height, width, 4)`` float32.

    Parameters
    ----------
    points_ws : ndarray of shape (N, 3)
    triangles : ndarray of shape (T, 3)
        Indices into ``points_ws``; degenerate ones (a point cloud's ``(i, i, i)``) draw nothing.
    camera : Camera
    width, height : int
    color : (r, g, b)
        sRGB colour of a triangle facing the camera squarely; one seen edge-on is 0.35 / 0.85 of it.
    """
    pts = np.asarray(points_ws, np.float64).reshape(-1, 3)
    tri = np.asarray(triangles, np.int64).reshape(-1, 3)
    px, depth = _project(camera, pts, width, height)
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    view = camera.position - (a + b + c) / 3
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    shade = 0.35 + 0.5 * np.abs(np.einsum("ij,ij->i", n, view))
    zt = depth[tri].mean(axis=1)
    ok = np.all(np.isfinite(px[tri]).reshape(len(tri), -1), axis=1) & (zt > 0)
    order = np.argsort(-zt[ok], kind="stable")
    tri, shade = tri[ok][order], shade[ok][order]
    skia, surface, out = _surface(width, height)
    canvas = surface.getCanvas()
    if len(tri):
        # one draw call, far to near: skia draws the triangles of a Vertices in order
        xy = px[tri].reshape(-1, 2)
        positions = list(map(skia.Point, xy[:, 0].tolist(), xy[:, 1].tolist()))  # (a third faster than a loop)
        rgb = np.clip(np.outer(shade, np.asarray(color, np.float64)) * 255, 0, 255).astype(np.uint32)
        argb = (0xFF << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
        colors = np.repeat(argb, 3).tolist()
        verts = skia.Vertices(skia.Vertices.kTriangles_VertexMode, positions, None, colors)
        canvas.drawVertices(verts, skia.Paint(), skia.BlendMode.kDst)
    del canvas, surface  # the drawing is in ``out``
    return out


def draw_trails(image, trails_px, *, color=(1.0, 0.85, 0.35), width_px: float = 2.0) -> np.ndarray:
    """Polylines over ``image`` (premultiplied RGBA), each fading from transparent (its start) to ``color``.

    Parameters
    ----------
    image : ndarray of shape (H, W, 4)
    trails_px : sequence of ndarray of shape (M, 2)
        Pixel positions, oldest first; non-finite points break a trail.
    """
    img = np.asarray(image, np.float32)
    h, w = img.shape[:2]
    skia, surface, out = _surface(w, h)
    canvas = surface.getCanvas()
    for tr in trails_px:
        p = np.asarray(tr, np.float64).reshape(-1, 2)
        m = len(p)
        for i in range(m - 1):
            if not np.isfinite(p[i : i + 2]).all():
                continue
            paint = skia.Paint(
                AntiAlias=True,
                Style=skia.Paint.kStroke_Style,
                StrokeWidth=float(width_px),
                StrokeCap=skia.Paint.kButt_Cap,  # round caps would blend twice where pieces meet
            )
            paint.setColor4f(skia.Color4f(*color, (i + 1) / (m - 1)))
            canvas.drawLine(float(p[i, 0]), float(p[i, 1]), float(p[i + 1, 0]), float(p[i + 1, 1]), paint)
    del canvas, surface
    return out + img * (1.0 - out[..., 3:4])

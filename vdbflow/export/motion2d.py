"""The 2D motion-vector path (thesis section 4.1, Meander-style): motion-vector EXRs -> a one-layer field.

This module owns turning a sequence of rendered screen-space motion-vector
images (the AOV Maya/Arnold, Houdini/Karma, Blender render for motion blur)
into an ordinary vdbflow motion cache whose grids are *one voxel thick*
(:func:`render_motion_vectors` makes such images, and a depth image, from
a triangle mesh at two times, for tests and for the demo's comparison; :func:`depth_buffer`
the depth image alone, the z-buffer that hides strokes behind a stage's meshes):
pixel (column c, row r) of a ``W`` x ``H`` frame is voxel ``(c, H-1-r, 0)``
on the transform ``world = index + (0.5, 0.5, 0)``, so world x, y are pixel
units with y up and the image's top-left corner at ``(0, H)``.  The value is
``(vx, vy, 0)`` in pixels per second.  The same advection engine then
carries strokes in 2D; :func:`pixel_camera` is the orthographic camera that
maps this plane back onto the image, so the same key frame, lifting (with
depth 10, the plane z = 0) and renderer apply.

What it cannot do (by construction -- this is why vdbflow works in 3D):

* it has one motion per pixel, that of the visible surface: a line drawn over
  a part that becomes hidden follows whatever passes in front of it;
* overlapping lines cannot be ordered: everything lies in one plane, so
  there is no depth to sort by, and strokes merge where motions converge;
* motion is only known inside the frame; the lines stop at its edge, and
  disocclusions have no history (vectors describe visible pixels only);
* motion blur vectors are often approximate (per-vertex, linear over the
  shutter), and their units (pixels vs. normalised, per frame vs. per
  shutter) and y direction differ between renderers: see ``--scale`` and
  ``--y-down``.

This module works on arrays; the image files (reading, writing, importing a
numbered sequence into a cache) are :mod:`vdbflow.adapters.motion_vectors`.
"""

from __future__ import annotations

import glob
import os
import re

from ..core.jit import numba
import numpy as np

from ..core.camera import Camera
from ..core.errors import SequenceError, UsageError
from ..core.grid import SparseGrid
from ..core.limits import check_allocation
from ..core.transform import Transform

__all__ = [
    "depth_buffer",
    "find_frames",
    "motion_grid",
    "near_clipped",
    "pixel_camera",
    "render_motion_vectors",
    "PLANE_DEPTH",
]

#: the depth (along the pixel camera's axis) of the z = 0 plane the 2D field lives on
PLANE_DEPTH = 10.0


def find_frames(pattern: str) -> list[tuple[int, str]]:
    """Files matching a frame pattern (``mv.%04d.exr``, ``mv.####.exr`` or ``mv.$F4.exr``), by frame."""
    m = re.search(r"%0?(\d*)d|#+|\$F(\d*)", pattern)
    if not m:
        raise UsageError(f"{pattern!r} has no frame number placeholder (%04d, #### or $F4)")
    head, tail = pattern[: m.start()], pattern[m.end() :]
    found = []
    rx = re.compile(re.escape(os.path.basename(head)) + r"(-?\d+)" + re.escape(tail) + "$")
    for f in glob.glob(glob.escape(head) + "*" + glob.escape(tail)):
        mm = rx.search(os.path.basename(f)) if os.path.dirname(f) == os.path.dirname(head + "x") else None
        if mm:
            found.append((int(mm.group(1)), f))
    found.sort()
    if not found:
        raise SequenceError(f"no files match {pattern!r}")
    return found


def motion_grid(
    mv, *, fps: float, scale: float = 1.0, y_down: bool = False, name: str = "vel", metadata=None
) -> SparseGrid:
    """A one-layer velocity grid from motion vectors (H, W, 2) in pixels per frame.

    Every pixel with finite vectors is an active voxel; velocity is
    ``mv * scale * fps`` pixels per second, y flipped when ``y_down``.  The grid is
    :meth:`SparseGrid.from_coords` of those voxels, its leaf atlas cut straight out of
    the image (8 x 8 pixels a leaf, leaves in (i, j) order, those with no finite pixel
    left out).
    """
    a = np.asarray(mv, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 2:
        raise SequenceError(f"motion vectors must have shape (H, W, 2), got {a.shape}")
    h, w = a.shape[:2]
    check_allocation(h * w * 80 + (h * w // 8 + 1) * 512 * 13, f"a {w} x {h} motion field")
    ok = np.all(np.isfinite(a), axis=2)
    v = a * (float(scale) * float(fps))
    if y_down:
        v[..., 1] = -v[..., 1]
    # voxel (i, j, 0) is pixel (column i, row h - 1 - j): the image flipped upside down, transposed
    bw, bh = -(-w // 8), -(-h // 8)
    img = np.zeros((bw * 8, bh * 8, 3), np.float32)
    img[:w, :h, :2] = np.where(ok[..., None], v, 0.0)[::-1].transpose(1, 0, 2)
    act = np.zeros((bw * 8, bh * 8), np.bool_)
    act[:w, :h] = ok[::-1].T
    blocks = img.reshape(bw, 8, bh, 8, 3).transpose(0, 2, 1, 3, 4).reshape(bw * bh, 8, 8, 3)
    bmask = act.reshape(bw, 8, bh, 8).transpose(0, 2, 1, 3).reshape(bw * bh, 8, 8)
    used = np.nonzero(bmask.any(axis=(1, 2)))[0]
    values = np.zeros((len(used), 8, 8, 8, 3), np.float32)
    values[:, :, :, 0] = blocks[used]
    masks = np.zeros((len(used), 8, 8, 8), np.bool_)
    masks[:, :, :, 0] = bmask[used]
    bi, bj = np.divmod(used, bh)
    origins = (np.stack([bi, bj, np.zeros_like(bi)], axis=1) * 8).astype(np.int32)
    return SparseGrid(
        name=name,
        transform=Transform.uniform(1.0, (0.5, 0.5, 0.0)),
        value_type="vec3s",
        leaf_origins=origins,
        leaf_values=values,
        leaf_masks=masks,
        background=np.zeros(3, np.float32),
        grid_class="unknown",
        vector_type="contravariant relative",
        metadata=metadata or {},
    )


def pixel_camera(width: float, height: float) -> Camera:
    """The orthographic camera that shows the 2D field's plane as a ``width`` x ``height`` image.

    ``pixel_to_world(px, PLANE_DEPTH, width, height)`` is ``(x, height - y, 0)``.
    """
    return Camera.look_at(
        (width / 2, height / 2, PLANE_DEPTH),
        (width / 2, height / 2, 0.0),
        projection="orthographic",
        horizontal_aperture=width * 10.0,
        vertical_aperture=height * 10.0,
        clipping_range=(0.0, 2 * PLANE_DEPTH),
    )


# -- making motion vectors from geometry -----------------------------------------------------


@numba.njit(cache=True)
def _raster_mv(px0, z0, mv, tris, width, height, perspective, out_mv, out_z):
    for t in range(tris.shape[0]):
        a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
        if not (z0[a] > 0 and z0[b] > 0 and z0[c] > 0):
            continue
        ax, ay = px0[a, 0], px0[a, 1]
        bx, by = px0[b, 0], px0[b, 1]
        cx, cy = px0[c, 0], px0[c, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0.0 or not np.isfinite(area):
            continue
        x_lo = max(int(np.floor(min(ax, bx, cx))), 0)
        x_hi = min(int(np.ceil(max(ax, bx, cx))), width - 1)
        y_lo = max(int(np.floor(min(ay, by, cy))), 0)
        y_hi = min(int(np.ceil(max(ay, by, cy))), height - 1)
        ia, ib, ic = 1.0 / z0[a], 1.0 / z0[b], 1.0 / z0[c]
        for y in range(y_lo, y_hi + 1):
            py = y + 0.5
            for x in range(x_lo, x_hi + 1):
                qx = x + 0.5
                wa = ((bx - qx) * (cy - py) - (by - py) * (cx - qx)) / area
                wb = ((cx - qx) * (ay - py) - (cy - py) * (ax - qx)) / area
                wc = 1.0 - wa - wb
                if wa < 0 or wb < 0 or wc < 0:
                    continue
                if perspective:
                    # perspective-correct interpolation: attributes / z are linear in screen space
                    iz = wa * ia + wb * ib + wc * ic
                    z = 1.0 / iz
                    ga, gb, gc, scale = wa * ia, wb * ib, wc * ic, z
                else:  # orthographic: depth and attributes are linear in screen space
                    z = wa * z0[a] + wb * z0[b] + wc * z0[c]
                    ga, gb, gc, scale = wa, wb, wc, 1.0
                if z >= out_z[y, x]:
                    continue
                out_z[y, x] = z
                for k in range(2):
                    out_mv[y, x, k] = (ga * mv[a, k] + gb * mv[b, k] + gc * mv[c, k]) * scale


def render_motion_vectors(points0_ws, points1_ws, triangles, camera0, camera1, width: int, height: int):
    """Screen-space motion vectors and depth of a triangle mesh, as a renderer's AOVs would be.

    Parameters
    ----------
    points0_ws, points1_ws : ndarray of shape (P, 3)
        Vertex positions at this frame and the next.
    triangles : ndarray of shape (T, 3) int
    camera0, camera1 : Camera
        The camera at the two times.
    width, height : int

    Returns
    -------
    mv : ndarray of shape (H, W, 2) float32
        Motion of the visible surface from this frame to the next, pixels,
        x right and y *up*; 0 where nothing is visible.
    depth : ndarray of shape (H, W) float32
        Planar depth of the visible surface (inf where nothing is).
    """
    p0 = np.asarray(points0_ws, dtype=np.float64)
    p1 = np.asarray(points1_ws, dtype=np.float64)
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    if p0.shape != p1.shape or p0.ndim != 2 or p0.shape[1] != 3:
        raise SequenceError(f"point arrays have shapes {p0.shape} and {p1.shape}, expected equal (P, 3)")
    _check_triangles(tri, len(p0))
    w, h = int(width), int(height)
    px0, z0 = camera0.world_to_pixel(p0, w, h)
    px1, _ = camera1.world_to_pixel(p1, w, h)
    mv = px1 - px0
    mv[:, 1] = -mv[:, 1]  # y up
    return _rasterized(px0, z0, mv, tri, w, h, camera0.projection == "perspective")


def _check_triangles(tri: np.ndarray, n_points: int) -> None:
    if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and (tri.min() < 0 or tri.max() >= n_points)):
        raise SequenceError("triangles must be (T, 3) indices into the points")


def _rasterized(px, z, mv, tri, w: int, h: int, perspective: bool):
    check_allocation(w * h * 16, f"a {w} x {h} motion-vector image")
    out_mv = np.zeros((h, w, 2), np.float64)
    out_z = np.full((h, w), np.inf)
    _raster_mv(
        np.ascontiguousarray(px),
        np.ascontiguousarray(z),
        np.ascontiguousarray(mv),
        tri,
        w,
        h,
        bool(perspective),
        out_mv,
        out_z,
    )
    return out_mv.astype(np.float32), out_z.astype(np.float32)


def depth_buffer(points_ws, triangles, camera, width: int, height: int) -> np.ndarray:
    """The z-buffer of a triangle mesh: :func:`render_motion_vectors`' depth AOV of one pose.

    The depth is that of :meth:`Camera.world_to_pixel` (planar: along the camera's axis), so a
    point projected the same way compares with it directly; pixel (column c, row r) covers
    ``[c, c + 1) x [r, r + 1)`` of the image and holds the nearest surface at its centre.

    Parameters
    ----------
    points_ws : ndarray of shape (P, 3)
    triangles : ndarray of shape (T, 3) int
    camera : Camera
    width, height : int

    Returns
    -------
    ndarray of shape (height, width) float32
        ``inf`` where no triangle is; a triangle that crosses the near plane is cut there
        (:func:`near_clipped`).
    """
    p = np.asarray(points_ws, dtype=np.float64)
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise SequenceError(f"points have shape {p.shape}, expected (P, 3)")
    _check_triangles(tri, len(p))
    w, h = int(width), int(height)
    px, z = camera.world_to_pixel(p, w, h)
    # triangles crossing the near plane are cut there (a floor or set wall that reaches behind the
    # camera still hides what lies beyond it in view); those wholly behind it are dropped
    near = max(float(camera.clipping_range[0]), _NEAR_FLOOR) if camera.projection == "perspective" else _NEAR_FLOOR
    p, tri = near_clipped(p, z, tri, near)
    if len(p) > len(px):
        extra, ez = camera.world_to_pixel(p[len(px) :], w, h)
        px, z = np.concatenate([px, extra]), np.concatenate([z, np.maximum(ez, near)])
    return _rasterized(px, z, np.zeros((len(p), 2)), tri, w, h, camera.projection == "perspective")[1]


#: the depth the near plane of :func:`depth_buffer` is at least at (the rasterizer needs depths > 0)
_NEAR_FLOOR = 1e-9


def near_clipped(points, z, triangles, near: float):
    """The triangles cut by the plane ``z = near`` (planar depth, affine in the world position): a
    triangle with one vertex in front of it (``z > near``) becomes one triangle, with two a quad (two
    triangles), with none it is dropped; the new vertices lie on its edges at depth ``near``.

    Returns ``(points (P + Q, 3), triangles (T', 3))``: the points given, then the new ones.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    zz = np.asarray(z, dtype=np.float64)
    front = zz[tri] > near  # (T, 3)
    n_in = front.sum(axis=1)
    keep = tri[n_in == 3]
    cut = np.nonzero((n_in == 1) | (n_in == 2))[0]
    if not len(cut):
        return p, keep
    new_pts, new_tris = [], []
    base = len(p)

    def on_edge(i, j):  # the point of edge i -> j at depth near (i in front, j not)
        t = (zz[i] - near) / (zz[i] - zz[j])
        new_pts.append(p[i] + t[:, None] * (p[j] - p[i]))
        return base + sum(len(q) for q in new_pts[:-1]) + np.arange(len(i))

    for n in (1, 2):
        sel = cut[n_in[cut] == n]
        if not len(sel):
            continue
        t3, f3 = tri[sel], front[sel]
        # roll each triangle so that its lone vertex (in front for n = 1, behind for n = 2) comes first
        lone = np.argmax(f3 if n == 1 else ~f3, axis=1)
        order = (lone[:, None] + np.arange(3)[None]) % 3
        a, b, c = (np.take_along_axis(t3, order, axis=1)[:, k] for k in range(3))
        if n == 1:  # a in front: a, a->b, a->c
            ab, ac = on_edge(a, b), on_edge(a, c)
            new_tris.append(np.stack([a, ab, ac], axis=1))
        else:  # a behind, b and c in front: b, c, c->a, b->a
            ca, ba = on_edge(c, a), on_edge(b, a)
            new_tris += [np.stack([b, c, ca], axis=1), np.stack([b, ca, ba], axis=1)]
    return np.concatenate([p, *new_pts]), np.concatenate([keep, *new_tris])

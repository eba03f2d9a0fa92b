"""Cameras: world <-> screen <-> pixel mappings, per frame.

This module owns

* :class:`Camera` -- one camera at one time: pinhole (focal length, apertures,
  film offsets, clipping range) or orthographic, with its camera-to-world
  matrix.  The conventions are USD's (``UsdGeomCamera`` / ``Gf.Camera``): the
  camera looks down its local -Z axis with +Y up; focal length and apertures
  are in tenths of a world unit ("millimetres" for a scene in centimetres), so
  for a pinhole camera only their ratio matters, and an orthographic camera's
  aperture is its view size in tenths of a world unit.
* :class:`CameraTrack` -- an animated camera: cameras sampled at times in
  seconds, interpolated in between (rotation slerp, the rest linear).

Spaces:

* **camera space** -- the camera's local frame; ``depth = -z`` is the distance
  along the viewing axis (positive in front of the camera);
* **screen (NDC)** -- ``x, y`` in -1..1 across the film window (y up);
* **pixels** -- origin at the top-left corner of the image, x right, y down;
  pixel (i, j) covers ``[i, i+1) x [j, j+1)``, so its centre is ``(i+0.5, j+0.5)``.

The image's aspect ratio should match the aperture's; if it does not, the
film window is stretched to the image (no conform policy is applied).
The USD reader lives in :mod:`vdbflow.adapters.usd.camera`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .errors import CameraError

__all__ = ["Camera", "CameraStack", "CameraTrack", "look_at_matrix", "world_to_pixel_each"]

APERTURE_UNIT = 0.1  # world units per aperture / focal-length unit (USD's convention)


def look_at_matrix(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Camera-to-world 4x4 (column vectors) of a camera at ``eye`` looking at ``target``."""
    e, t, u = (np.asarray(x, dtype=np.float64).reshape(3) for x in (eye, target, up))
    f = t - e
    if np.linalg.norm(f) == 0:
        raise CameraError("look-at: eye and target coincide")
    f /= np.linalg.norm(f)
    x = np.cross(f, u)
    if np.linalg.norm(x) < 1e-12:
        raise CameraError("look-at: the up vector is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, -f, e
    return m


def _cameras_checked_together(m: np.ndarray, ln: np.ndarray, projection: str):
    """The cameras of ``from_arrays``, their matrices checked and inverted as one stack (a result's
    track has a camera per time sample, and :class:`Camera`'s own checks cost about 0.2 ms each),
    with those stacks: ``(cameras, matrices (n, 4, 4), inverses (n, 4, 4))``; None when any camera
    fails a check, so that the caller builds them one by one and the first bad one raises its own
    error.  The checks are :class:`Camera`'s."""
    n = len(m)
    if n == 0 or projection not in ("perspective", "orthographic"):
        return None
    with np.errstate(all="ignore"):
        ok = (
            np.all(np.isfinite(m))
            and np.all(np.isfinite(ln))
            and np.allclose(m[:, 3], (0, 0, 0, 1))
            and np.all(np.abs(np.linalg.det(m[:, :3, :3])) > 1e-300)
            and np.all(ln[:, :3] > 0)
            and np.all((ln[:, 5] >= 0) & (ln[:, 5] < ln[:, 6]))
            and (projection != "perspective" or np.all(ln[:, 5] > 0))
        )
    if not ok:
        return None
    mats = np.array(m, dtype=np.float64)
    invs = np.linalg.inv(mats)
    mats.setflags(write=False)
    invs.setflags(write=False)
    cams = []
    # each camera's fields set at once in its __dict__ (what object.__setattr__ sets one by one);
    # the lens values as Python floats (tolist: float() of each)
    for mi, wi, (fl, ha, va, hao, vao, near, far) in zip(mats, invs, ln.tolist()):
        c = object.__new__(Camera)
        c.__dict__.update(
            camera_to_world=mi,
            projection=projection,
            focal_length=fl,
            horizontal_aperture=ha,
            vertical_aperture=va,
            horizontal_aperture_offset=hao,
            vertical_aperture_offset=vao,
            clipping_range=(near, far),
            _world_to_camera=wi,
        )
        cams.append(c)
    return tuple(cams), mats, invs


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera at one instant (frozen).

    Parameters
    ----------
    camera_to_world : ndarray of shape (4, 4)
        Column-vector affine matrix from camera space to world space.
    projection : {"perspective", "orthographic"}
    focal_length : float
        In tenths of a world unit (USD ``focalLength``); unused when orthographic.
    horizontal_aperture, vertical_aperture : float
        Film size in the same unit (USD ``horizontalAperture``/``verticalAperture``).
    horizontal_aperture_offset, vertical_aperture_offset : float
        Film offsets in the same unit.
    clipping_range : tuple of 2 float
        Near and far distances along the viewing axis, world units.
    """

    camera_to_world: np.ndarray
    projection: str = "perspective"
    focal_length: float = 50.0
    horizontal_aperture: float = 20.955
    vertical_aperture: float = 15.2908
    horizontal_aperture_offset: float = 0.0
    vertical_aperture_offset: float = 0.0
    clipping_range: tuple = (1.0, 1.0e6)

    def __post_init__(self) -> None:
        m = np.array(self.camera_to_world, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise CameraError(f"a camera needs a finite 4x4 camera-to-world matrix, got shape {m.shape}")
        if not np.allclose(m[3], (0, 0, 0, 1)):
            raise CameraError("the camera-to-world matrix must be affine (last row 0 0 0 1)")
        det = np.linalg.det(m[:3, :3])
        if not abs(det) > 1e-300:
            raise CameraError("the camera-to-world matrix is singular")
        if self.projection not in ("perspective", "orthographic"):
            raise CameraError(f"projection must be 'perspective' or 'orthographic', got {self.projection!r}")
        for name in ("focal_length", "horizontal_aperture", "vertical_aperture"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise CameraError(f"camera {name} must be positive, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("horizontal_aperture_offset", "vertical_aperture_offset"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise CameraError(f"camera {name} must be finite")
            object.__setattr__(self, name, v)
        try:
            near, far = (float(x) for x in self.clipping_range)
        except (TypeError, ValueError):
            raise CameraError(f"clipping range must be (near, far), got {self.clipping_range!r}") from None
        if not (0 <= near < far) or not math.isfinite(far):
            raise CameraError(f"clipping range must satisfy 0 <= near < far < inf, got {self.clipping_range!r}")
        if self.projection == "perspective" and near <= 0:
            raise CameraError("a perspective camera needs a positive near clipping distance")
        m.setflags(write=False)
        inv = np.linalg.inv(m)
        inv.setflags(write=False)
        object.__setattr__(self, "camera_to_world", m)
        object.__setattr__(self, "clipping_range", (near, far))
        object.__setattr__(self, "_world_to_camera", inv)

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), **params) -> "Camera":
        """A camera at ``eye`` looking at ``target``; other parameters as for the class."""
        return cls(look_at_matrix(eye, target, up), **params)

    @classmethod
    def from_spec(cls, spec: str) -> "Camera":
        """Parse ``"eye=X,Y,Z;target=X,Y,Z[;up=..][;focal=F][;aperture=WxH][;offset=X,Y]
        [;clip=N,F][;ortho]"`` (the CLI's ``--camera`` parameters)."""
        opts: dict = {}
        eye = target = None
        up = (0.0, 1.0, 0.0)

        def nums(v, n, key):
            try:
                out = [float(x) for x in v.replace("x", ",").split(",")]
            except ValueError:
                out = []
            if len(out) != n:
                raise CameraError(f"camera parameter {key}={v!r}: expected {n} numbers")
            return out

        for part in filter(None, (p.strip() for p in spec.split(";"))):
            key, _, val = part.partition("=")
            key = key.strip().lower()
            if key == "eye":
                eye = nums(val, 3, key)
            elif key == "target":
                target = nums(val, 3, key)
            elif key == "up":
                up = nums(val, 3, key)
            elif key == "focal":
                opts["focal_length"] = nums(val, 1, key)[0]
            elif key == "aperture":
                opts["horizontal_aperture"], opts["vertical_aperture"] = nums(val, 2, key)
            elif key == "offset":
                opts["horizontal_aperture_offset"], opts["vertical_aperture_offset"] = nums(val, 2, key)
            elif key == "clip":
                opts["clipping_range"] = tuple(nums(val, 2, key))
            elif key == "ortho":
                opts["projection"] = "orthographic"
            else:
                raise CameraError(
                    f"unknown camera parameter {key!r} in {spec!r} "
                    "(known: eye, target, up, focal, aperture, offset, clip, ortho)"
                )
        if eye is None or target is None:
            raise CameraError(f"camera parameters {spec!r} need eye=X,Y,Z and target=X,Y,Z")
        return cls.look_at(eye, target, up, **opts)

    def replace(self, **changes) -> "Camera":
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def at(self, time: float) -> "Camera":
        """The camera at ``time``: a fixed camera is the same at every time."""
        return self

    # -- properties -------------------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        """Camera position in world space, shape (3,)."""
        return self.camera_to_world[:3, 3].copy()

    @property
    def aspect(self) -> float:
        """Horizontal over vertical aperture."""
        return self.horizontal_aperture / self.vertical_aperture

    def window(self) -> np.ndarray:
        """Film window ``[[xmin, ymin], [xmax, ymax]]``: on the plane at depth 1 for a
        pinhole camera (dimensionless), in world units for an orthographic one."""
        return _film_window(
            self.horizontal_aperture,
            self.vertical_aperture,
            self.horizontal_aperture_offset,
            self.vertical_aperture_offset,
            self.focal_length,
            self.projection,
        )

    # -- mappings ----------------------------------------------------------------------------
    def world_to_camera_points(self, xyz_ws) -> np.ndarray:
        """World (N, 3) -> camera space (N, 3)."""
        p = np.asarray(xyz_ws, dtype=np.float64)
        m = self._world_to_camera
        c = p @ m[:3, :3].T
        c += m[:3, 3]
        return c

    def camera_to_world_points(self, xyz_cs) -> np.ndarray:
        """Camera space (N, 3) -> world (N, 3)."""
        p = np.asarray(xyz_cs, dtype=np.float64)
        m = self.camera_to_world
        return p @ m[:3, :3].T + m[:3, 3]

    def world_to_screen(self, xyz_ws):
        """Project world points.

        Returns
        -------
        ndc : ndarray of shape (N, 2)
            Screen coordinates, -1..1 across the film window, y up (NaN for
            points at or behind a pinhole camera's centre).
        depth : ndarray of shape (N,)
            Distance in front of the camera along its viewing axis (world units).
        """
        return _camera_to_screen(self.world_to_camera_points(xyz_ws).reshape(-1, 3), self.window(), self.projection)

    def screen_to_camera(self, ndc, depth) -> np.ndarray:
        """Unproject screen points (N, 2) at ``depth`` (N,) to camera space (N, 3)."""
        s = np.asarray(ndc, dtype=np.float64).reshape(-1, 2)
        d = np.broadcast_to(np.asarray(depth, dtype=np.float64), (len(s),))
        w = self.window()
        xy = s * ((w[1] - w[0]) / 2) + (w[0] + w[1]) / 2
        if self.projection == "perspective":
            xy = xy * d[:, None]
        return np.concatenate([xy, -d[:, None]], axis=1)

    def screen_to_world(self, ndc, depth) -> np.ndarray:
        """Unproject screen points (N, 2) at ``depth`` (N,) to world space (N, 3)."""
        return self.camera_to_world_points(self.screen_to_camera(ndc, depth))

    @staticmethod
    def screen_to_pixel(ndc, width: float, height: float) -> np.ndarray:
        """Screen (N, 2) -> pixels (N, 2) of a ``width`` x ``height`` image (or (..., 2) -> (..., 2))."""
        s = np.asarray(ndc, dtype=np.float64)
        if s.ndim < 2:
            s = s.reshape(-1, 2)
        return np.stack([(s[..., 0] + 1) * 0.5 * width, (1 - s[..., 1]) * 0.5 * height], axis=-1)

    @staticmethod
    def pixel_to_screen(px, width: float, height: float) -> np.ndarray:
        """Pixels (N, 2) -> screen (N, 2)."""
        p = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        return np.stack([p[:, 0] / width * 2 - 1, 1 - p[:, 1] / height * 2], axis=1)

    def world_to_pixel(self, xyz_ws, width: float, height: float):
        """World (N, 3) -> ``(pixels (N, 2), depth (N,))``."""
        ndc, depth = self.world_to_screen(xyz_ws)
        return _to_pixels(ndc, width, height), depth

    def pixel_to_world(self, px, depth, width: float, height: float) -> np.ndarray:
        """Pixels (N, 2) at ``depth`` (N,) along the viewing axis -> world (N, 3)."""
        return self.screen_to_world(self.pixel_to_screen(px, width, height), depth)

    def pixel_rays(self, px, width: float, height: float):
        """Rays through pixel positions (N, 2).

        Returns
        -------
        origins : ndarray of shape (N, 3)
            World points on the near plane... for a pinhole camera the camera
            centre, for an orthographic one the point on the plane at depth 0.
        directions : ndarray of shape (N, 3)
            Unit world-space directions.
        depth_per_unit : ndarray of shape (N,)
            Depth gained per unit of distance along the ray (to turn a ray
            distance into a viewing-axis depth).
        """
        ndc = self.pixel_to_screen(px, width, height)
        a = self.screen_to_world(ndc, np.zeros(len(ndc)))
        b = self.screen_to_world(ndc, np.ones(len(ndc)))
        if self.projection == "perspective":
            a = np.broadcast_to(self.camera_to_world[:3, 3], b.shape).copy()
        d = b - a
        n = np.linalg.norm(d, axis=1)
        return a, d / n[:, None], 1.0 / n


def _film_window(ha, va, ho, vo, focal, projection: str) -> np.ndarray:
    """:meth:`Camera.window` of lens values: floats -> (2, 2), or arrays (B,) -> (B, 2, 2) (the same
    arithmetic elementwise)."""
    w = np.array([[ho - ha / 2, vo - va / 2], [ho + ha / 2, vo + va / 2]])
    w = w / focal if projection == "perspective" else w * APERTURE_UNIT
    return np.moveaxis(w, -1, 0) if w.ndim == 3 else w


def _camera_to_screen(c, window, projection: str):
    """Camera-space points (..., 3) -> ``(ndc (..., 2), depth (...))`` through film windows ``window``
    (2, 2), or one per camera (B, 1, 2, 2) for points (B, J, 3): the one projection of
    :meth:`Camera.world_to_screen` and :class:`CameraStack`."""
    depth = -c[..., 2]
    if projection == "perspective":
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = c[..., :2] / np.where(depth > 0, depth, np.nan)[..., None]
    else:
        xy = c[..., :2].copy()
    lo, hi = window[..., 0, :], window[..., 1, :]
    xy -= (lo + hi) / 2  # (in place on this function's own array: the same arithmetic, no temporaries)
    xy /= (hi - lo) / 2
    return xy, depth


def _to_pixels(ndc, width: float, height: float) -> np.ndarray:
    """:meth:`Camera.screen_to_pixel`'s arithmetic in place on ``ndc`` (..., 2), an array of the caller's
    own, returned."""
    x, y = ndc[..., 0], ndc[..., 1]
    x += 1
    x *= 0.5
    x *= width
    np.subtract(1, y, out=y)
    y *= 0.5
    y *= height
    return ndc


@dataclass(frozen=True, eq=False)
class CameraStack:
    """B cameras of one projection type as stacked arrays, each to project its own points (frozen).

    Made once (:meth:`of`) and sliced (:meth:`take`) by a caller that projects many batches of points
    through cameras at the same times (an emitted trail, at every output time, many times over).

    Attributes
    ----------
    world_to_camera : ndarray of shape (B, 4, 4)
        Each camera's world-to-camera matrix (:meth:`Camera.world_to_camera_points`'s).
    windows : ndarray of shape (B, 2, 2)
        Each camera's film window (:meth:`Camera.window`).
    projection : {"perspective", "orthographic"}
    """

    world_to_camera: np.ndarray
    windows: np.ndarray
    projection: str

    @classmethod
    def of(cls, cameras) -> "CameraStack":
        """The stack of a sequence (B) of :class:`Camera`, of one projection type."""
        cams = list(cameras)
        if len({c.projection for c in cams}) > 1:
            raise CameraError("a camera stack needs cameras of one projection type")
        if not cams:
            return cls(np.empty((0, 4, 4)), np.empty((0, 2, 2)), "perspective")
        m = np.stack([c._world_to_camera for c in cams])
        lens = np.array(
            [
                (c.horizontal_aperture, c.vertical_aperture, c.horizontal_aperture_offset, c.vertical_aperture_offset)
                for c in cams
            ]
        )
        w = _film_window(*lens.T, np.array([c.focal_length for c in cams]), cams[0].projection)
        m.setflags(write=False)
        w.setflags(write=False)
        return cls(m, w, cams[0].projection)

    @classmethod
    def at(cls, camera, times) -> "CameraStack":
        """A :class:`Camera` or :class:`CameraTrack` at each of ``times`` (S,) (:meth:`CameraTrack.at`; a
        track's own sample times take its cameras as they are)."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        if isinstance(camera, CameraTrack) and np.array_equal(t, camera.times):
            # the track's own times: its cameras' stacked arrays as they are (CameraTrack.stacked)
            st = camera.stacked()
            lens = st["lens"]
            w = _film_window(lens[:, 1], lens[:, 2], lens[:, 3], lens[:, 4], lens[:, 0], camera.cameras[0].projection)
            w.setflags(write=False)
            return cls(st["inverses"], w, camera.cameras[0].projection)
        return cls.of([camera.at(x) for x in t.tolist()])

    def __len__(self) -> int:
        return len(self.world_to_camera)

    def take(self, index) -> "CameraStack":
        """The cameras at ``index`` (an integer array or a slice)."""
        return CameraStack(self.world_to_camera[index], self.windows[index], self.projection)

    def world_to_pixel(self, xyz_ws, width: float, height: float):
        """Each camera's pixels of its own points: ``(pixels (B, J, 2), depth (B, J))``, camera ``b``'s of
        ``xyz_ws[b]`` (B, J, 3) bit for bit as :meth:`Camera.world_to_pixel` gives them (the stacked
        product calls the same BLAS product per camera, on the same memory layout; the rest is
        :meth:`Camera.world_to_screen`'s and :meth:`Camera.screen_to_pixel`'s own arithmetic)."""
        p = np.asarray(xyz_ws, dtype=np.float64)
        if p.ndim != 3 or p.shape[0] != len(self) or p.shape[2] != 3:
            raise CameraError(f"{len(self)} cameras need ({len(self)}, J, 3) points, one row each, got {p.shape}")
        if not len(self):
            return np.empty((0, p.shape[1], 2)), np.empty((0, p.shape[1]))
        m = self.world_to_camera
        c = np.ascontiguousarray(p) @ m[:, :3, :3].transpose(0, 2, 1)
        c += m[:, None, :3, 3]
        ndc, depth = _camera_to_screen(c, self.windows[:, None], self.projection)
        return _to_pixels(ndc, width, height), depth


def world_to_pixel_each(cameras, xyz_ws, width: float, height: float) -> np.ndarray:
    """Each camera's pixels of its own points: ``cameras[b].world_to_pixel(xyz_ws[b], width, height)[0]``
    for every ``b`` in one batched pass, bit for bit (:meth:`CameraStack.world_to_pixel`).

    Parameters
    ----------
    cameras : sequence (B) of Camera, or CameraStack
        Of one projection type.
    xyz_ws : ndarray of shape (B, J, 3)

    Returns
    -------
    ndarray of shape (B, J, 2)
    """
    stack = cameras if isinstance(cameras, CameraStack) else CameraStack.of(cameras)
    return stack.world_to_pixel(xyz_ws, width, height)[0]


# -- animation ------------------------------------------------------------------------------


#: scipy's LAPACK SVD routine and its workspace size for a 3x3 (found at the first decomposition)
_GESDD: list = []


def _polar3(m3: np.ndarray):
    """``scipy.linalg.polar(m3)`` of a finite 3x3, bit for bit: its SVD is the LAPACK routine
    ``scipy.linalg.svd`` picks, called with the workspace it computes, and the products are polar's;
    without their Python checks (a tenth of the cost: a camera track decomposes every sample)."""
    if not _GESDD:
        from scipy.linalg.lapack import _compute_lwork, get_lapack_funcs

        gesdd, gesdd_lwork = get_lapack_funcs(("gesdd", "gesdd_lwork"), (m3,), ilp64="preferred")
        _GESDD[:] = [gesdd, _compute_lwork(gesdd_lwork, 3, 3, compute_uv=True, full_matrices=False)]
    gesdd, lwork = _GESDD
    w, s, vh, info = gesdd(m3, compute_uv=True, lwork=lwork, full_matrices=False, overwrite_a=False)
    if info != 0:
        return None
    return w.dot(vh), (vh.T.conj() * s).dot(vh)


def polar_decomposition(m3: np.ndarray):
    """``m3 = R S``: the rotation R (det +1) and the symmetric stretch S (right polar decomposition)."""
    a = np.asarray(m3)
    got = _polar3(a) if a.shape == (3, 3) and a.dtype == np.float64 and np.all(np.isfinite(a)) else None
    if got is None:
        from scipy.linalg import polar

        got = polar(m3)
    r, s = got
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = r.tolist()  # r is orthogonal: its determinant is +-1
    if a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0) < 0:
        r, s = -r, -s
    return r, s


@dataclass(frozen=True, eq=False)
class CameraTrack:
    """An animated camera: :class:`Camera` samples at increasing times (seconds).

    :meth:`at` returns the sample at that time, or interpolates between the
    two neighbouring samples (rotation by slerp, position, scale and the
    lens parameters linearly); before the first / after the last sample it
    holds the end sample.  Sample the source densely enough (every substep)
    when the motion is fast.
    """

    times: np.ndarray
    cameras: tuple

    def __post_init__(self) -> None:
        t = np.array(self.times, dtype=np.float64).reshape(-1)
        cams = tuple(self.cameras)
        if len(t) == 0 or len(t) != len(cams):
            raise CameraError(f"a camera track needs as many cameras as times ({len(cams)} vs {len(t)})")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise CameraError("camera track times must be finite and increasing")
        if not all(isinstance(c, Camera) for c in cams):
            raise CameraError("a camera track holds Camera objects")
        if len({c.projection for c in cams}) != 1:
            raise CameraError("a camera track cannot change projection type")
        t.setflags(write=False)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "cameras", cams)

    def at(self, time: float) -> Camera:
        """The camera at ``time`` seconds."""
        t = float(time)
        i = int(np.searchsorted(self.times, t))
        if i < len(self.times) and self.times[i] == t:
            return self.cameras[i]
        if i == 0:
            return self.cameras[0]
        if i >= len(self.times):
            return self.cameras[-1]
        a, b = self.cameras[i - 1], self.cameras[i]
        f = (t - self.times[i - 1]) / (self.times[i] - self.times[i - 1])
        from scipy.spatial.transform import Rotation, Slerp

        ra, sa = polar_decomposition(a.camera_to_world[:3, :3])
        rb, sb = polar_decomposition(b.camera_to_world[:3, :3])
        rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([ra, rb])))([f]).as_matrix()[0]
        m = np.eye(4)
        m[:3, :3] = rot @ ((1 - f) * sa + f * sb)
        m[:3, 3] = (1 - f) * a.camera_to_world[:3, 3] + f * b.camera_to_world[:3, 3]

        def lerp(name):
            return (1 - f) * getattr(a, name) + f * getattr(b, name)

        return Camera(
            m,
            a.projection,
            focal_length=lerp("focal_length"),
            horizontal_aperture=lerp("horizontal_aperture"),
            vertical_aperture=lerp("vertical_aperture"),
            horizontal_aperture_offset=lerp("horizontal_aperture_offset"),
            vertical_aperture_offset=lerp("vertical_aperture_offset"),
            clipping_range=tuple((1 - f) * np.array(a.clipping_range) + f * np.array(b.clipping_range)),
        )

    def __getstate__(self) -> dict:
        # the stacks are a cache (stacked()), made again where they are asked for: a track sent to
        # another process (a frame pool's worker, a Dask task) is its times and cameras
        return {k: v for k, v in self.__dict__.items() if k != "_stacked"}

    def stacked(self) -> dict:
        """The cameras' values as read-only stacks, made once (kept with the track; :meth:`from_arrays`
        keeps those it built the cameras from): ``matrices`` (T, 4, 4), each camera's
        ``camera_to_world``; ``inverses`` (T, 4, 4), each one's world-to-camera matrix; ``lens`` (T, 7),
        focal length, apertures, offsets and clipping range (:meth:`to_arrays`' columns)."""
        got = self.__dict__.get("_stacked")
        if got is None:
            lens = np.array(
                [
                    [
                        c.focal_length,
                        c.horizontal_aperture,
                        c.vertical_aperture,
                        c.horizontal_aperture_offset,
                        c.vertical_aperture_offset,
                        *c.clipping_range,
                    ]
                    for c in self.cameras
                ],
                dtype=np.float64,
            )
            got = {
                "matrices": np.stack([c.camera_to_world for c in self.cameras]),
                "inverses": np.stack([c._world_to_camera for c in self.cameras]),
                "lens": lens,
            }
            for a in got.values():
                a.setflags(write=False)
            self.__dict__["_stacked"] = got
        return got

    def to_arrays(self) -> dict:
        """Plain arrays (for the ``.npz`` result): times (T,), matrices (T, 4, 4), lens (T, 7), projection."""
        st = self.stacked()
        return {
            "times": self.times.copy(),
            "matrices": st["matrices"].copy(),
            "lens": st["lens"].copy(),
            "projection": self.cameras[0].projection,
        }

    @classmethod
    def from_arrays(cls, times, matrices, lens, projection: str) -> "CameraTrack":
        """Inverse of :meth:`to_arrays`."""
        m = np.asarray(matrices, dtype=np.float64)
        ln = np.asarray(lens, dtype=np.float64)
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        if m.shape != (len(t), 4, 4) or ln.shape != (len(t), 7):
            raise CameraError(f"camera arrays have shapes {m.shape} / {ln.shape} for {len(t)} times")
        fast = _cameras_checked_together(m, ln, str(projection))
        if fast is not None:
            cams, mats, invs = fast
            track = cls(t, cams)
            lens = np.array(ln, dtype=np.float64)  # (the cameras' floats, as stacked() would gather them)
            lens.setflags(write=False)
            track.__dict__["_stacked"] = {"matrices": mats, "inverses": invs, "lens": lens}
            return track
        cams = [  # one at a time: the first camera that is not valid raises its own error
            Camera(
                m[i],
                str(projection),
                focal_length=ln[i, 0],
                horizontal_aperture=ln[i, 1],
                vertical_aperture=ln[i, 2],
                horizontal_aperture_offset=ln[i, 3],
                vertical_aperture_offset=ln[i, 4],
                clipping_range=(ln[i, 5], ln[i, 6]),
            )
            for i in range(len(t))
        ]
        return cls(t, tuple(cams))

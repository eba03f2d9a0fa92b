"""Reference frames for advection: the world, a camera, or any moving xform.

This module owns

* :class:`Frame` -- a moving frame given by its local-to-world matrix ``F(t)``
  (4x4, column vectors, as :class:`~vdbflow.CameraTrack` stores it), with its
  inverse and its rigid velocity field ``v_F(x, t) = dF/dt F^-1 x``;
* :func:`as_frame` -- what ``frame=`` arguments accept: ``None`` or
  ``"world"`` (the fixed world, returned as None), a :class:`Frame`, a
  :class:`~vdbflow.CameraTrack`, or a callable ``time -> 4x4``;
* :func:`frame_relative` -- a world-velocity grid made relative to a frame
  (``v - v_F`` at each active voxel centre, at the grid's time).

Derivatives.  For a :class:`~vdbflow.CameraTrack` the derivative is analytic
for its interpolation (rotation by slerp, scale and position linear between
samples): exact up to rounding inside each interval; at a sample time it is
one-sided (``side=+1`` or ``-1``, the interval the integration step lies in)
or the mean of both sides (``side=0``).  For a callable the derivative is a
finite difference with step ``step`` (default 1e-5 s): central
(``side=0``, error ``step**2 / 6 |F'''|``) or the second-order one-sided
formula toward the side asked for (error ``step**2 / 3 |F'''|``), plus a
rounding error of about ``1e-16 |F| / step`` -- about 1e-11 world units per
second per world unit of position for the default step.

Equations (DESIGN.md, "Reference frames"): a point's frame coordinates
``x_f`` follow ``dx_f/dt = L(t)^-1 (v(F x_f, t) - v_F(F x_f, t))`` where ``L``
is the linear part of ``F`` (its rotation for a rigid frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.camera import CameraTrack
from ..core.errors import FrameError
from ..core.grid import SparseGrid

__all__ = ["Frame", "as_frame", "frame_relative", "FrameError"]


def _checked(m, what: str, t: float) -> np.ndarray:
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise FrameError(f"{what}: the matrix at t={t:.9g} s must be a finite 4x4, got shape {a.shape}")
    if not np.allclose(a[3], (0.0, 0.0, 0.0, 1.0)):
        raise FrameError(f"{what}: the matrix at t={t:.9g} s is not affine (last row must be 0 0 0 1)")
    if not abs(np.linalg.det(a[:3, :3])) > 1e-300:
        raise FrameError(f"{what}: the matrix at t={t:.9g} s is singular")
    return a


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@dataclass(frozen=True, eq=False)
class Frame:
    """A moving reference frame (frozen).

    Build with :meth:`from_track` or :meth:`from_callable` (or :func:`as_frame`).

    Attributes
    ----------
    name : str
        What the frame is (a prim path, ``"camera"``); used in messages and to
        check a camera-relative cache against the frame it is relative to.
    step : float
        Finite-difference step in seconds (callable frames only).
    """

    name: str
    _matrix: object = field(repr=False)
    _track: CameraTrack | None = field(default=None, repr=False)
    step: float = 1e-5

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_track(cls, track: CameraTrack, *, name: str = "camera") -> "Frame":
        """The frame of an animated camera (its camera-to-world matrices)."""
        if not isinstance(track, CameraTrack):
            raise FrameError(f"from_track needs a CameraTrack, got {type(track).__name__}")
        return cls(name=str(name), _matrix=lambda t: track.at(t).camera_to_world, _track=track)

    @classmethod
    def from_callable(cls, matrix, *, name: str = "frame", step: float = 1e-5) -> "Frame":
        """A frame from ``matrix(time_seconds) -> (4, 4)`` local-to-world (column vectors)."""
        if not callable(matrix):
            raise FrameError(f"a frame needs a callable time -> 4x4, got {type(matrix).__name__}")
        step = float(step)
        if not (np.isfinite(step) and step > 0):
            raise FrameError(f"the finite-difference step must be a positive number of seconds, got {step!r}")
        return cls(name=str(name), _matrix=matrix, step=step)

    # -- values ------------------------------------------------------------------------------
    def matrix(self, t: float) -> np.ndarray:
        """``F(t)``, the local-to-world 4x4 at ``t`` seconds."""
        t = float(t)
        return _checked(self._matrix(t), f"frame {self.name!r}", t)

    def inverse(self, t: float) -> np.ndarray:
        """``F(t)^-1``, world-to-local."""
        return np.linalg.inv(self.matrix(t))

    def velocity_matrix(self, t: float, *, side: int = 0) -> np.ndarray:
        """``D(t) = dF/dt F(t)^-1`` (4x4, last row zero): ``v_F(x) = D[:3, :3] x + D[:3, 3]``.

        ``side`` picks the derivative at a kink (a camera sample time): +1 from the
        right, -1 from the left, 0 their mean (central difference for a callable).
        """
        t = float(t)
        if side not in (-1, 0, 1):
            raise FrameError(f"side must be -1, 0 or +1, got {side!r}")
        if self._track is not None:
            if side == 0:
                return 0.5 * (self._track_velocity(t, -1) + self._track_velocity(t, 1))
            return self._track_velocity(t, side)
        h = self.step
        if side == 0:
            dF = (self.matrix(t + h) - self.matrix(t - h)) / (2 * h)
        else:
            s = float(side)
            dF = s * (-3.0 * self.matrix(t) + 4.0 * self.matrix(t + s * h) - self.matrix(t + 2 * s * h)) / (2 * h)
        D = dF @ self.inverse(t)
        D[3] = 0.0
        return D

    def _track_velocity(self, t: float, side: int) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        from ..core.camera import polar_decomposition

        ts = self._track.times
        cams = self._track.cameras
        if len(ts) < 2:
            return np.zeros((4, 4))
        # the interval [ts[i-1], ts[i]] that the side points into
        i = int(np.searchsorted(ts, t, side="right" if side > 0 else "left"))
        if i <= 0 or i >= len(ts):
            return np.zeros((4, 4))   # the track holds its end samples
        ta, tb = ts[i - 1], ts[i]
        T = tb - ta
        f = (t - ta) / T
        ma, mb = cams[i - 1].camera_to_world, cams[i].camera_to_world
        ra, sa = polar_decomposition(ma[:3, :3])
        rb, sb = polar_decomposition(mb[:3, :3])
        w = Rotation.from_matrix(ra.T @ rb).as_rotvec()     # body-frame rotation over the interval
        rf = ra @ Rotation.from_rotvec(f * w).as_matrix()
        sf = (1 - f) * sa + f * sb
        L = rf @ sf
        dL = (rf @ _skew(w) @ sf + rf @ (sb - sa)) / T
        p = (1 - f) * ma[:3, 3] + f * mb[:3, 3]
        dp = (mb[:3, 3] - ma[:3, 3]) / T
        D = np.zeros((4, 4))
        D[:3, :3] = dL @ np.linalg.inv(L)
        D[:3, 3] = dp - D[:3, :3] @ p
        return D

    def rigid_velocity(self, xyz_ws, t: float, *, side: int = 0) -> np.ndarray:
        """``v_F(x, t)`` (N, 3): the world velocity of points rigidly attached to the frame."""
        D = self.velocity_matrix(t, side=side)
        x = np.asarray(xyz_ws, dtype=np.float64)
        return x @ D[:3, :3].T + D[:3, 3]

    def motion(self, t_from: float, t_to: float) -> np.ndarray:
        """``F(t_to) F(t_from)^-1``: where the frame carries a world point between the two times."""
        return self.matrix(t_to) @ self.inverse(t_from)

    def __repr__(self) -> str:
        kind = "camera track" if self._track is not None else "callable"
        return f"Frame({self.name!r}, {kind})"


def as_frame(frame, *, name: str | None = None) -> Frame | None:
    """The :class:`Frame` a ``frame=`` argument names; None for the world.

    Accepts None or ``"world"``, a :class:`Frame`, a :class:`~vdbflow.CameraTrack`
    (its camera-to-world matrices) or a callable ``time_seconds -> (4, 4)``.
    """
    if frame is None or (isinstance(frame, str) and frame == "world"):
        return None
    if isinstance(frame, Frame):
        return frame
    if isinstance(frame, CameraTrack):
        return Frame.from_track(frame, name=name or "camera")
    if isinstance(frame, str):
        raise FrameError(f"unknown frame {frame!r}: give 'world', a CameraTrack, a Frame or a callable "
                         "time -> 4x4 (a USD prim is read with vdbflow.camera_usd.read_usd_frame)")
    if callable(frame):
        return Frame.from_callable(frame, name=name or "frame")
    raise FrameError(f"a frame must be None, 'world', a Frame, a CameraTrack or a callable time -> 4x4, "
                     f"got {type(frame).__name__}")


def frame_relative(grid: SparseGrid, frame: Frame, time: float) -> SparseGrid:
    """``grid`` (world velocity) made relative to ``frame`` at ``time``: ``v - v_F`` at
    every active voxel centre (tiles are expanded first; inactive voxels keep their value).

    This is what a ``--camera-relative`` export stores for a camera that only
    translates; for a rotating frame the export subtracts ``v_F`` at the surface
    point each voxel's value came from, which differs by ``|omega| x`` that offset.
    """
    if not isinstance(grid, SparseGrid) or grid.components != 3:
        raise FrameError("frame_relative needs a 3-vector SparseGrid")
    g = grid.expand_tiles()
    D = frame.velocity_matrix(time, side=0)
    tr = g.transform
    # v_F at index position i: D_l (A i + o) + d = (D_l A) i + (D_l o + d)
    Vi = D[:3, :3] @ tr.linear
    vo = D[:3, :3] @ tr.translation + D[:3, 3]
    msk = g.leaf_masks.reshape(len(g.leaf_masks), 512)
    rows, vox = np.nonzero(msk)
    from ..core.grid import LEAF_OFFSETS

    ijk = g.leaf_origins[rows].astype(np.float64) + LEAF_OFFSETS[vox]
    vals = np.array(g.leaf_values, copy=True).reshape(len(msk), 512, 3)
    vals[rows, vox] = (vals[rows, vox].astype(np.float64) - (ijk @ Vi.T + vo)).astype(vals.dtype)
    md = dict(g.metadata)
    md["vdbflow_relative_to"] = frame.name
    return g.replace(leaf_values=vals.reshape(g.leaf_values.shape), metadata=md)


# ----------------------------------------------------------------------------------------
# what the RK kernel needs: per-stage affine maps
# ----------------------------------------------------------------------------------------
#: floats per stage in :func:`stage_maps`: G (3x4), G_l^-1 (3x3), K (3x4)
STAGE_FLOATS = 33


def stage_maps(frame: Frame, transform, t_ref: float, times, sides) -> np.ndarray:
    """The kernel's per-stage maps of a frame, shape (K, 33) float64.

    The integrator's state ``y`` is the index position the point would have if
    the frame were frozen at ``t_ref``: at time ``t`` its index position is
    ``G(t) y`` with ``G = W H(t) W^-1`` (``W`` world-to-index, ``H(t) = F(t)
    F(t_ref)^-1``), and ``dy/dt = G_l^-1 (A^-1 u)`` (``u`` the relative world
    velocity, ``A`` the transform's linear part).  Where there is no velocity and
    the point must stay put in the world, ``dy/dt = K [y, 1]`` with
    ``K = -G_l^-1 dG/dt``.  Row ``k`` holds, at ``times[k]`` (derivative from
    ``sides[k]``), ``G`` (3x4, row-major), ``G_l^-1`` (3x3) and ``K`` (3x4).
    """
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    sides = np.broadcast_to(np.asarray(sides, dtype=np.int64), times.shape)
    Wi = transform.matrix
    W = np.linalg.inv(Wi)
    F0i = frame.inverse(t_ref)
    out = np.empty((len(times), STAGE_FLOATS))
    memo: dict = {}
    for k, (t, sd) in enumerate(zip(times, sides)):
        key = (float(t), int(sd))
        if key not in memo:
            Ft = frame.matrix(t)
            G = W @ Ft @ F0i @ Wi
            D = frame.velocity_matrix(t, side=int(sd))
            dG = W @ D @ Wi @ G                       # d/dt (W F F0^-1 W^-1) = W D F F0^-1 W^-1
            Gli = np.linalg.inv(G[:3, :3])
            K = -Gli @ dG[:3, :]
            memo[key] = np.concatenate([G[:3, :].ravel(), Gli.ravel(), K.ravel()])
        out[k] = memo[key]
    return out


def world_motions(frame: Frame, t_ref: float, times) -> np.ndarray:
    """``H(t) = F(t) F(t_ref)^-1`` at each of ``times``, shape (K, 4, 4)."""
    F0i = frame.inverse(t_ref)
    return np.stack([frame.matrix(t) @ F0i for t in np.asarray(times, dtype=np.float64).reshape(-1)])

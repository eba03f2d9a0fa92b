"""Frames and fields shared by the reference-frame tests (test_frames, test_advect_frames)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from vdbflow import Camera, CameraTrack, SparseGrid, Transform
from vdbflow.core.camera import look_at_matrix

TR = Transform.uniform(0.5, (0.25, 0.0, -0.5))


def track():
    ts = np.array([0.0, 0.5, 1.0])
    cams = (
        Camera(look_at_matrix((0, 0, 10), (0, 0, 0))),
        Camera(look_at_matrix((3, 1, 10), (1, 0, 0))),
        Camera(look_at_matrix((6, 2, 8), (4, 1, 0), (0.1, 1, 0))),
    )
    return CameraTrack(ts, cams)


def rigid(t, *, omega=(0.0, 0.0, 0.7), vel=(1.5, -0.5, 0.25), acc=(0.0, 0.8, 0.0)):
    """A smooth rigid motion: rotation at a constant rate about an axis through the origin,
    then a translation quadratic in time."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.asarray(omega) * t).as_matrix()
    m[:3, 3] = np.asarray(vel) * t + 0.5 * np.asarray(acc) * t * t
    return m


def translating(t):
    return rigid(t, omega=(0.0, 0.0, 0.0))


def block(v, lo=-24, hi=24, t=None, tr=TR):
    r = np.arange(lo, hi)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    vals = np.broadcast_to(np.asarray(v, np.float32), (len(ijk), 3))
    return SparseGrid.from_coords(
        ijk, vals, transform=tr, name="vel", metadata={} if t is None else {"vdbflow_time": float(t)}
    )


def swirl(phase=0.0, span=16):
    r = np.arange(-span, span + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    p = TR.index_to_world(ijk)
    vel = np.stack([-p[:, 1], p[:, 0] + phase, 0.3 * np.sin(p[:, 0])], 1)
    return SparseGrid.from_coords(ijk, vel.astype(np.float32), transform=TR, name="vel")

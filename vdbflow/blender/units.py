"""Between vdbflow's world (the scene's units and up axis) and Blender's (metres, Z up).

Owns :func:`to_blender`: the matrix Blender's own USD importer applies to a stage with these
metrics (tested in ``tests/blender/``): the stage's ``metersPerUnit`` as a uniform scale and, for a
Y-up stage, +90 degrees about X (USD's +Y becomes Blender's +Z, +Z becomes -Y).  No ``bpy`` here.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.errors import BlenderError

__all__ = ["to_blender", "from_blender"]


def to_blender(meters_per_unit: float = 1.0, up_axis: str = "Y") -> np.ndarray:
    """The 4x4 column-vector matrix from vdbflow world coordinates to Blender's world.

    Parameters
    ----------
    meters_per_unit : float
        The scene's USD ``metersPerUnit`` (the motion cache's ``meters_per_unit``).
    up_axis : {"Y", "Z"}
        The scene's USD ``upAxis``.
    """
    s = float(meters_per_unit)
    if not (math.isfinite(s) and s > 0):
        raise BlenderError(f"meters per unit must be a positive number, got {meters_per_unit!r}")
    if up_axis == "Y":
        r = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    elif up_axis == "Z":
        r = np.eye(3)
    else:
        raise BlenderError(f"the up axis must be 'Y' or 'Z', got {up_axis!r}")
    m = np.eye(4)
    m[:3, :3] = s * r
    return m


def from_blender(meters_per_unit: float = 1.0, up_axis: str = "Y") -> np.ndarray:
    """The inverse of :func:`to_blender`: Blender world -> vdbflow world (4, 4)."""
    return np.linalg.inv(to_blender(meters_per_unit, up_axis))


def apply(m: np.ndarray, xyz) -> np.ndarray:
    """``m`` (4, 4) applied to points (N, 3)."""
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    return p @ m[:3, :3].T + m[:3, 3]

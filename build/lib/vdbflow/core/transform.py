"""`Transform`: the linear map between OpenVDB index space and world space.

A voxel (i, j, k) holds the value at index position (i, j, k); its centre in
world space is ``index_to_world((i, j, k))``.  The map is affine,
``xyz_ws = A @ xyz_is + t``, stored as a 4x4 column-vector matrix.  The
``map_type`` records which OpenVDB map the file used (``UniformScaleMap``,
``UniformScaleTranslateMap``, ``ScaleMap``, ``ScaleTranslateMap``,
``TranslationMap``, ``AffineMap``, ``UnitaryMap``) so that a written file uses
the same one; it does not take part in equality.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import TransformMismatchError, VdbflowError

MAP_TYPES = (
    "UniformScaleMap",
    "UniformScaleTranslateMap",
    "ScaleMap",
    "ScaleTranslateMap",
    "TranslationMap",
    "AffineMap",
    "UnitaryMap",
)

# Relative tolerance for "the same linear part" and for "a whole-voxel offset".
_LINEAR_RTOL = 1e-9
_OFFSET_ATOL = 1e-6


@dataclass(frozen=True, eq=False)
class Transform:
    """Index-to-world affine map (frozen value object).

    Parameters
    ----------
    matrix : ndarray of shape (4, 4)
        Column-vector homogeneous matrix: ``xyz_ws = matrix[:3, :3] @ ijk + matrix[:3, 3]``.
    map_type : str
        The OpenVDB map type name used when writing.
    """

    matrix: np.ndarray
    map_type: str = "AffineMap"
    _inverse: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = np.array(self.matrix, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise VdbflowError(f"a transform needs a finite 4x4 matrix, got shape {m.shape}")
        if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0)):
            raise VdbflowError("a transform's matrix must be affine (last row 0 0 0 1)")
        if self.map_type not in MAP_TYPES:
            raise VdbflowError(f"unknown map type {self.map_type!r}; expected one of {MAP_TYPES}")
        det = np.linalg.det(m[:3, :3])
        if not np.isfinite(det) or abs(det) < 1e-300:
            raise VdbflowError("a transform's linear part is singular (zero voxel size?)")
        m.setflags(write=False)
        inv = np.linalg.inv(m)
        inv.setflags(write=False)
        object.__setattr__(self, "matrix", m)
        object.__setattr__(self, "_inverse", inv)

    # -- construction ------------------------------------------------------------
    @classmethod
    def uniform(cls, voxel_size: float, translation=(0.0, 0.0, 0.0)) -> "Transform":
        """A uniform scale (voxel edge ``voxel_size``) followed by ``translation``."""
        h = float(voxel_size)
        if not np.isfinite(h) or h <= 0:
            raise VdbflowError(f"voxel size must be a positive number, got {voxel_size!r}")
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        m = np.eye(4)
        m[:3, :3] *= h
        m[:3, 3] = t
        kind = "UniformScaleTranslateMap" if np.any(t != 0) else "UniformScaleMap"
        return cls(m, kind)

    @classmethod
    def scale_translate(cls, scale, translation=(0.0, 0.0, 0.0)) -> "Transform":
        """A per-axis scale followed by ``translation``."""
        s = np.asarray(scale, dtype=np.float64).reshape(3)
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        m = np.diag([*s, 1.0])
        m[:3, 3] = t
        return cls(m, "ScaleTranslateMap")

    @classmethod
    def affine(cls, matrix) -> "Transform":
        """Any invertible affine map given as a 4x4 column-vector matrix."""
        return cls(np.asarray(matrix, dtype=np.float64), "AffineMap")

    # -- properties ------------------------------------------------------------------
    @property
    def linear(self) -> np.ndarray:
        """The 3x3 linear part ``A``."""
        return self.matrix[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        """The world position of index (0, 0, 0)."""
        return self.matrix[:3, 3]

    @property
    def voxel_size(self) -> np.ndarray:
        """Edge lengths of a voxel along the index axes, shape (3,)."""
        return np.linalg.norm(self.linear, axis=0)

    @property
    def is_uniform(self) -> bool:
        """True when the map is a uniform scale plus a translation (no rotation or shear)."""
        a = self.linear
        return bool(np.allclose(a, np.eye(3) * a[0, 0], rtol=0, atol=abs(a[0, 0]) * 1e-12))

    # -- mapping ------------------------------------------------------------------------
    def index_to_world(self, xyz_is) -> np.ndarray:
        """Map index-space positions of shape (..., 3) to world space (float64)."""
        p = np.asarray(xyz_is, dtype=np.float64)
        return p @ self.linear.T + self.translation

    def world_to_index(self, xyz_ws) -> np.ndarray:
        """Map world-space positions of shape (..., 3) to (fractional) index space."""
        p = np.asarray(xyz_ws, dtype=np.float64)
        return p @ self._inverse[:3, :3].T + self._inverse[:3, 3]

    def vector_to_index(self, v_ws) -> np.ndarray:
        """Map world-space vectors (..., 3) to index-space vectors (no translation)."""
        return np.asarray(v_ws, dtype=np.float64) @ self._inverse[:3, :3].T

    # -- comparison ---------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Transform):
            return NotImplemented
        return bool(np.array_equal(self.matrix, other.matrix))

    def __hash__(self) -> int:
        return hash(self.matrix.tobytes())

    def describe(self) -> str:
        """One line for error messages and ``vdbflow inspect``."""
        vs = ", ".join(f"{v:.6g}" for v in self.voxel_size)
        tr = ", ".join(f"{v:.6g}" for v in self.translation)
        return f"{self.map_type}(voxel size ({vs}), translation ({tr}))"

    def __repr__(self) -> str:
        return f"Transform<{self.describe()}>"

    def same_linear(self, other: "Transform") -> bool:
        """True when both maps have the same linear part (within a relative 1e-9)."""
        scale = max(np.abs(self.linear).max(), np.abs(other.linear).max())
        return bool(np.allclose(self.linear, other.linear, rtol=0, atol=scale * _LINEAR_RTOL))

    def index_offset_to(self, other: "Transform") -> np.ndarray:
        """Whole-voxel offset ``d`` (int64, shape (3,)) with
        ``other.index_to_world(ijk) == self.index_to_world(ijk + d)``.

        A voxel at ``ijk`` in ``other``'s index space sits at ``ijk + d`` in
        this one.  Raises :class:`TransformMismatchError`, naming both
        transforms, unless the two differ only by a whole-voxel translation.
        """
        if not self.same_linear(other):
            raise TransformMismatchError(
                f"transforms differ in voxel size, rotation or shear: {self.describe()} vs {other.describe()}"
            )
        d = self.world_to_index(other.translation)
        r = np.rint(d)
        if np.any(np.abs(d - r) > _OFFSET_ATOL):
            raise TransformMismatchError(
                f"transforms differ by a fractional voxel offset {tuple(np.round(d - r, 6))}: "
                f"{self.describe()} vs {other.describe()}"
            )
        return r.astype(np.int64)

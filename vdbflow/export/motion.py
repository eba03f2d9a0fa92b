"""The exporter's input: animated triangle meshes as plain numpy data (no USD, no Houdini).

Owns :class:`PrimMotion` (one prim: fixed triangles, positions at any time
code, an optional animated local-to-world matrix), :class:`MeshMotion` (the
prims of a scene with their frame rate and sampled range, concatenated for
rasterization), :func:`array_motion` (the shortcut for points already
evaluated in world space at some time codes -- what a Houdini script
produces) and :class:`CameraPath` (a camera's world matrix over time, for
camera-relative velocities).  The USD adapter :mod:`vdbflow.adapters.usd.stage`
builds the same objects from a stage.

Matrices are 4x4 *column-vector* (``xyz_ws = M[:3, :3] @ p + M[:3, 3]``).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..core.errors import ExportError
from .velocity import SampledPoints

MatrixAt = Callable[[float], np.ndarray]


def triangulate(face_counts, face_indices, *, name: str = "mesh", point_count: int | None = None) -> np.ndarray:
    """Fan-triangulate polygons: counts (F,), indices (sum counts,) -> triangles (T, 3) int64.

    Faces of fewer than three vertices are skipped.
    """
    counts = np.asarray(face_counts, dtype=np.int64).reshape(-1)
    idx = np.asarray(face_indices, dtype=np.int64).reshape(-1)
    if np.any(counts < 0) or counts.sum() != len(idx):
        raise ExportError(
            f"{name}: faceVertexCounts sum to {int(counts.sum())} but there are {len(idx)} faceVertexIndices"
        )
    if point_count is not None and len(idx) and (idx.min() < 0 or idx.max() >= point_count):
        raise ExportError(f"{name}: faceVertexIndices refer to points outside 0..{point_count - 1}")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    f = np.repeat(np.arange(len(counts)), ntri)
    local = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[f]
    return np.stack([idx[base], idx[base + local + 1], idx[base + local + 2]], axis=1)


def is_closed(triangles: np.ndarray) -> bool:
    """True when every undirected edge of the triangles is shared by exactly two of them."""
    t = np.asarray(triangles, dtype=np.int64)
    if not len(t):
        return False
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e.sort(axis=1)
    _, counts = np.unique(e[:, 0] * (int(t.max()) + 1) + e[:, 1], return_counts=True)
    return bool(np.all(counts == 2))


@dataclass(frozen=True)
class PrimMotion:
    """One animated prim.

    Attributes
    ----------
    path : str
        Prim path (or any name) used in errors and metadata.
    triangles : ndarray of shape (T, 3)
        Indices into this prim's points; constant over time.
    points : SampledPoints or callable
        ``points.at(time_code) -> (N, 3)`` in the prim's local space.
    count : int
        Points per time ``N``.
    xform : callable or None
        ``xform(time_code) -> (4, 4)`` local-to-world matrix; ``None`` = identity.
    time_range : tuple of float
        First and last time code with data.
    closed : bool
        Whether the triangles form a closed surface (``--interior`` fills it).
    fingerprint : str
        Identifies the data (for resuming exports).
    """

    path: str
    triangles: np.ndarray
    points: object
    count: int
    time_range: tuple[float, float]
    xform: MatrixAt | None = None
    closed: bool = False
    fingerprint: str = ""

    def world_points(self, time_code: float) -> np.ndarray:
        """Positions in world space at ``time_code``, (N, 3) float64."""
        p = self.points.at(time_code)
        if self.xform is not None:
            m = np.asarray(self.xform(time_code), dtype=np.float64)
            p = p @ m[:3, :3].T + m[:3, 3]
        return p


@dataclass(frozen=True)
class MeshMotion:
    """The animated prims of a scene, concatenated.

    Attributes
    ----------
    prims : tuple of PrimMotion
    fps : float
        Frames (time codes) per second.
    meters_per_unit, up_axis : float, str
        The scene's linear unit and up axis (``"Y"`` or ``"Z"``), carried into ``motion.usda``.
    triangles : ndarray of shape (T, 3)
        All prims' triangles, indexing the concatenated points.
    offsets : ndarray of shape (P + 1,)
        Prim ``p`` owns points ``offsets[p]:offsets[p + 1]``.
    """

    prims: tuple[PrimMotion, ...]
    fps: float
    meters_per_unit: float = 1.0
    up_axis: str = "Y"
    triangles: np.ndarray = field(init=False)
    offsets: np.ndarray = field(init=False)
    triangle_offsets: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if not self.prims:
            raise ExportError("no animated prims to export")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ExportError(f"frames per second must be positive, got {self.fps}")
        counts = [p.count for p in self.prims]
        offs = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        tris = []
        for p, o in zip(self.prims, offs[:-1]):
            t = np.asarray(p.triangles, dtype=np.int64).reshape(-1, 3)
            if len(t) and (t.min() < 0 or t.max() >= p.count):
                raise ExportError(f"{p.path}: triangle indices outside 0..{p.count - 1}")
            tris.append(t + o)
        tcounts = [len(t) for t in tris]
        object.__setattr__(self, "prims", tuple(self.prims))
        object.__setattr__(self, "offsets", offs)
        object.__setattr__(self, "triangles", np.concatenate(tris) if tris else np.zeros((0, 3), np.int64))
        object.__setattr__(self, "triangle_offsets", np.concatenate([[0], np.cumsum(tcounts)]).astype(np.int64))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.path for p in self.prims)

    @property
    def point_count(self) -> int:
        return int(self.offsets[-1])

    @property
    def time_range(self) -> tuple[float, float]:
        """The time codes for which every prim has data (union of the prims' ranges)."""
        return (min(p.time_range[0] for p in self.prims), max(p.time_range[1] for p in self.prims))

    def positions(self, time_code: float) -> np.ndarray:
        """All prims' world positions at ``time_code``, (N, 3) float64; non-finite -> ExportError."""
        out = np.empty((self.point_count, 3), np.float64)
        for p, a, b in zip(self.prims, self.offsets[:-1], self.offsets[1:]):
            w = p.world_points(time_code)
            if w.shape != (b - a, 3):
                raise ExportError(
                    f"{p.path}: {len(w)} points at time code {time_code:g}, expected {b - a} "
                    "(the topology must stay constant)"
                )
            if not np.isfinite(w).all():
                raise ExportError(f"{p.path}: non-finite (NaN or infinite) world positions at frame {time_code:g}")
            out[a:b] = w
        return out

    def prim_triangles(self, index: int) -> np.ndarray:
        """The concatenated-index triangles of prim ``index``."""
        return self.triangles[self.triangle_offsets[index] : self.triangle_offsets[index + 1]]

    def fingerprint(self) -> str:
        """A digest of the prims' identities and data (resuming compares it)."""
        h = hashlib.blake2b(digest_size=12)
        h.update(repr(float(self.fps)).encode())
        for p in self.prims:
            h.update(p.path.encode())
            h.update(np.ascontiguousarray(p.triangles, dtype=np.int64).tobytes())
            h.update(p.fingerprint.encode())
        return h.hexdigest()


@dataclass(frozen=True)
class CameraPath:
    """A camera's local-to-world matrix over time (for camera-relative velocities).

    Attributes
    ----------
    path : str
        The camera prim's path.
    matrix : callable
        ``matrix(time_code) -> (4, 4)`` column-vector matrix.
    fingerprint : str
        Identifies the motion (for resuming exports).
    """

    path: str
    matrix: MatrixAt
    fingerprint: str = ""


def sampled_matrices(times, matrices, *, name: str = "xform") -> MatrixAt:
    """A matrix function from matrices sampled at time codes (entries Hermite-interpolated).

    Parameters
    ----------
    times : ndarray of shape (K,)
    matrices : ndarray of shape (K, 4, 4)
        Column-vector matrices.
    """
    m = np.asarray(matrices, dtype=np.float64)
    if m.ndim != 3 or m.shape[1:] != (4, 4):
        raise ExportError(f"{name}: matrices must have shape (K, 4, 4), got {m.shape}")
    sp = SampledPoints(times, m[:, :3, :].transpose(0, 2, 1), name=name)

    def at(tc: float) -> np.ndarray:
        out = np.eye(4)
        out[:3, :] = sp.at(tc).T
        return out

    return at


def digest(*arrays) -> str:
    """A short blake2b digest of arrays (for fingerprints)."""
    h = hashlib.blake2b(digest_size=12)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def array_motion(
    times,
    points_ws,
    triangles,
    *,
    fps: float,
    prim_names: Sequence[str] = ("/mesh",),
    prim_point_counts: Sequence[int] | None = None,
    prim_triangle_counts: Sequence[int] | None = None,
) -> MeshMotion:
    """A :class:`MeshMotion` from world-space points already evaluated at some time codes.

    This is the exporter's plain-numpy entry point (used by ``houdini_export``).

    Parameters
    ----------
    times : ndarray of shape (K,)
        Increasing time codes (frames, possibly fractional: e.g. every substep).
    points_ws : ndarray of shape (K, N, 3)
        World positions of all prims' points at those times.
    triangles : ndarray of shape (T, 3)
        Indices into the N points (all prims together).
    fps : float, keyword-only
        Time codes per second.
    prim_names : sequence of str, keyword-only
        One name per prim.
    prim_point_counts, prim_triangle_counts : sequence of int, keyword-only
        How the N points and T triangles split into the prims, in order
        (required when there is more than one prim; the triangles of a prim
        index only that prim's points).
    """
    times = np.asarray(times, dtype=np.float64)
    pts = np.asarray(points_ws, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    names = list(prim_names)
    if pts.ndim != 3 or pts.shape[-1] != 3 or len(pts) != len(times):
        raise ExportError(f"points must have shape (K, N, 3) with K = {len(times)} times, got {pts.shape}")
    n = pts.shape[1]
    if len(names) == 1:
        pc, tc = [n], [len(tris)]
    else:
        if prim_point_counts is None or prim_triangle_counts is None:
            raise ExportError("several prims need prim_point_counts and prim_triangle_counts")
        pc, tc = [int(x) for x in prim_point_counts], [int(x) for x in prim_triangle_counts]
    if len(pc) != len(names) or len(tc) != len(names) or sum(pc) != n or sum(tc) != len(tris):
        raise ExportError(
            f"the prim split ({len(names)} names, point counts {pc}, triangle counts {tc}) "
            f"does not match {n} points and {len(tris)} triangles"
        )
    prims = []
    po = np.concatenate([[0], np.cumsum(pc)])
    to = np.concatenate([[0], np.cumsum(tc)])
    for i, name in enumerate(names):
        t = tris[to[i] : to[i + 1]] - po[i]
        if len(t) and (t.min() < 0 or t.max() >= pc[i]):
            raise ExportError(f"{name}: triangles index points of another prim")
        sub = pts[:, po[i] : po[i + 1]]
        sp = SampledPoints(times, sub, name=name)
        prims.append(
            PrimMotion(
                path=name,
                triangles=t,
                points=sp,
                count=pc[i],
                time_range=(float(times[0]), float(times[-1])),
                closed=is_closed(t),
                fingerprint=digest(times, sub),
            )
        )
    return MeshMotion(tuple(prims), float(fps))

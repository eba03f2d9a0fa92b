"""Write a vdbflow motion cache from a Houdini SOP: the part that does not need Houdini.

Owns the sampling plan (which frames to cook), the polygon -> triangle and
per-name prim split of a cooked geometry, and the hand-over of the sampled
positions to vdbflow's exporter (:func:`vdbflow.array_motion` +
:func:`vdbflow.export_motion`), so a Houdini export writes exactly what
``vdbflow export`` writes.  ``hou`` is only touched by the thin adapter
:func:`sop_sampler`; everything else takes plain Python / numpy data and is
tested outside Houdini (``tests/test_export_houdini.py``).

A *sampler* is a callable ``sampler(frame: float) -> Cooked`` returning the
geometry cooked at a (fractional) Houdini frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np


@dataclass(frozen=True)
class Cooked:
    """Geometry cooked at one frame.

    Attributes
    ----------
    points : ndarray of shape (N, 3)
        World positions (``P``; Houdini SOP geometry is in object space: the
        adapter applies the object's world transform).
    polygons : sequence of sequence of int
        Point numbers of each polygon (open curves and other primitives are left out).
    names : sequence of str or None
        Per polygon, the value of the ``name`` (or ``path``) primitive
        attribute; ``None`` puts all polygons in one prim.
    """

    points: np.ndarray
    polygons: Sequence[Sequence[int]]
    names: Sequence[str] | None = None


def sample_frames(first: int, last: int, substeps: int) -> np.ndarray:
    """The Houdini frames to cook for frames ``first..last`` at ``substeps`` per frame.

    Every substep time ``f + s / N`` plus one substep before the first and one
    after the last, so every exported substep gets a central difference (and
    render-farm pieces split by frame range agree with a single run).
    """
    n = int(substeps)
    if n < 1 or last < first:
        raise ValueError(f"bad sampling: frames {first}:{last}, substeps {substeps}")
    k = np.arange(int(first) * n - 1, (int(last) + 1) * n + 1)
    return k / n


def triangles_and_prims(cooked: Cooked, *, default_name: str = "/sop"):
    """Fan-triangulate the polygons and group them by name.

    Returns
    -------
    order : ndarray of shape (N,)
        A permutation of the points: each prim's points are contiguous.
    triangles : ndarray of shape (T, 3)
        Indices into the permuted points, grouped by prim.
    names, point_counts, triangle_counts : list
        One entry per prim, in order of first appearance.

    A point shared by polygons of two names stays with the first name; the
    other prim's polygons that use it are an error (prims must not share points).
    """
    polys = [list(map(int, p)) for p in cooked.polygons]
    npts = len(cooked.points)
    names = list(cooked.names) if cooked.names is not None else [default_name] * len(polys)
    if len(names) != len(polys):
        raise ValueError(f"{len(names)} names for {len(polys)} polygons")
    uniq: list[str] = []
    for nm in names:
        if nm not in uniq:
            uniq.append(nm)
    owner = np.full(npts, -1, np.int64)
    for p, nm in zip(polys, names):
        g = uniq.index(nm)
        for v in p:
            if v < 0 or v >= npts:
                raise ValueError(f"polygon refers to point {v}, the geometry has {npts}")
            if owner[v] == -1:
                owner[v] = g
    order = np.concatenate([np.flatnonzero(owner == g) for g in range(len(uniq))]).astype(np.int64)
    new_index = np.full(npts, -1, np.int64)
    new_index[order] = np.arange(len(order))
    tris_by = [[] for _ in uniq]
    for p, nm in zip(polys, names):
        g = uniq.index(nm)
        other = [int(owner[v]) for v in p if owner[v] != g]
        if other:
            raise ValueError(
                f"prims {uniq[g]!r} and {uniq[other[0]]!r} share points; give each named piece its own points"
            )
        for k in range(1, len(p) - 1):
            tris_by[g].append((new_index[p[0]], new_index[p[k]], new_index[p[k + 1]]))
    tri_counts = [len(t) for t in tris_by]
    tris = np.array([t for ts in tris_by for t in ts], np.int64).reshape(-1, 3)
    counts = [int((owner == g).sum()) for g in range(len(uniq))]
    return order, tris, uniq, counts, tri_counts


def collect(
    sampler: Callable[[float], Cooked],
    frames: np.ndarray,
    *,
    default_name: str = "/sop",
    progress: Callable[[int, int], None] | None = None,
):
    """Cook every frame and stack the positions.

    Returns ``(points (K, N, 3), triangles, names, point_counts, triangle_counts)``;
    the topology of the first frame must hold at every frame.
    """
    first = sampler(float(frames[0]))
    order, tris, names, pc, tc = triangles_and_prims(first, default_name=default_name)
    n = len(first.points)
    key = [list(map(int, p)) for p in first.polygons]
    out = np.empty((len(frames), len(order), 3), np.float64)
    for i, f in enumerate(frames):
        c = first if i == 0 else sampler(float(f))
        pts = np.asarray(c.points, np.float64).reshape(-1, 3)
        if len(pts) != n or (i and [list(map(int, p)) for p in c.polygons] != key):
            raise ValueError(
                f"the topology changes at frame {f:g}: {len(pts)} points (first frame: {n}); "
                "vdbflow needs constant topology"
            )
        out[i] = pts[order]
        if progress is not None:
            progress(i + 1, len(frames))
    return out, tris, names, pc, tc


def export_sampled(
    sampler: Callable[[float], Cooked],
    out,
    *,
    fps: float,
    first: int,
    last: int,
    voxel_size: float,
    substeps: int = 10,
    default_name: str = "/sop",
    **options,
):
    """Cook the SOP at every substep of ``first..last`` and write the cache with vdbflow.

    ``options`` go to :func:`vdbflow.export_motion` (``band``,
    ``interior``, ``dilation``, ``origin``, ``progress``, ...).  Returns its
    :class:`~vdbflow.export.writer.ExportSummary`.
    """
    from vdbflow import array_motion, export_motion

    frames = sample_frames(first, last, substeps)
    pts, tris, names, pc, tc = collect(sampler, frames, default_name=default_name)
    motion = array_motion(frames, pts, tris, fps=fps, prim_names=names, prim_point_counts=pc, prim_triangle_counts=tc)
    return export_motion(
        motion, out, voxel_size=voxel_size, substeps=substeps, frames=(int(first), int(last)), **options
    )


def sop_sampler(node_path: str) -> Callable[[float], Cooked]:  # pragma: no cover - needs Houdini
    """A sampler cooking the SOP at ``node_path`` with ``hou`` (world space, ``name`` prim attribute)."""
    import hou

    node = hou.node(node_path)
    if node is None or not isinstance(node, hou.SopNode):
        raise ValueError(f"{node_path}: not a SOP node")
    obj = node.creator() if hasattr(node, "creator") else node.parent()

    def sample(frame: float) -> Cooked:
        geo = node.geometryAtFrame(frame)
        p = np.array(geo.pointFloatAttribValues("P"), np.float64).reshape(-1, 3)
        xf = obj.worldTransformAtTime(hou.frameToTime(frame)) if hasattr(obj, "worldTransformAtTime") else None
        if xf is not None:
            m = np.array(xf.asTuple(), np.float64).reshape(4, 4)  # row vectors
            p = p @ m[:3, :3] + m[3, :3]
        polys, names = [], []
        attr = geo.findPrimAttrib("name") or geo.findPrimAttrib("path")
        for prim in geo.prims():
            if prim.type() != hou.primType.Polygon or prim.isClosed() is False:
                continue
            # Houdini winds polygons clockwise; the order does not matter to vdbflow
            polys.append([v.point().number() for v in prim.vertices()])
            if attr is not None:
                nm = str(prim.attribValue(attr))
                names.append(nm if nm.startswith("/") else "/" + nm)
        return Cooked(points=p, polygons=polys, names=names if attr is not None else None)

    return sample

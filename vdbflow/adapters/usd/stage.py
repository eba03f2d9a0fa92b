"""USD adapter: read animated ``UsdGeomPointBased`` prims of a stage into a :class:`MeshMotion`.

Owns :func:`stage_motion` and :func:`camera_path` (``pxr`` is imported lazily;
without ``usd-core`` a :class:`~vdbflow.DependencyError` says how to install it).

* Prims: every ``PointBased`` prim (``Mesh``, ``Points``, ``BasisCurves``, ...)
  whose points or transform are animated, or every one matching ``prims``
  patterns (``fnmatch`` on the path; a pattern also selects its descendants).
  Meshes are fan-triangulated; other point-based prims rasterize their points.
* Positions at any time code: where ``velocities`` are authored, USD's own
  ``UsdGeomPointBased.ComputePointsAtTime`` (velocity / acceleration
  extrapolation from the nearest earlier sample); otherwise the sampled
  ``points`` interpolated by the cubic Hermite spline of
  :class:`~vdbflow.export.velocity.SampledPoints`.  Then the prim's
  local-to-world transform at that time code (USD's own xform-op interpolation,
  ancestors included).
* Skinned prims (UsdSkel: a ``SkelRoot`` with a ``Skeleton``, a ``SkelAnimation``,
  joint influences and blend shapes) take their world points at any time code
  from UsdSkel's own skinning (:mod:`vdbflow.adapters.usd.skel`), not from
  their (rest) ``points``.
* Topology must be constant: every sample has the same number of points and
  the same face lists, else :class:`~vdbflow.ExportError` names the prim and frame.
"""

from __future__ import annotations

import fnmatch
from pathlib import Path
from typing import Sequence

import numpy as np

from ...core.deps import require_pxr
from ...core.errors import CameraError, ExportError
from ...core.limits import check_allocation
from ...export.motion import CameraPath, MeshMotion, PrimMotion, digest, is_closed, triangulate
from ...export.velocity import SampledPoints
from .skel import skinned_sources
from .xform import column_matrix, xform_times, xform_varying


def _pxr():
    return require_pxr("reading USD stages", "Gf", "Sdf", "Tf", "Usd", "UsdGeom")


def open_stage(stage_or_path):
    """A ``Usd.Stage`` from a stage or a path (clear ExportError when it cannot be opened)."""
    Gf, Sdf, Tf, Usd, UsdGeom = _pxr()
    if isinstance(stage_or_path, Usd.Stage):
        return stage_or_path
    path = Path(stage_or_path)
    if not path.is_file():
        raise ExportError(f"{path}: no such USD file")
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as exc:
        first = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise ExportError(f"{path}: cannot open the USD stage: {first}") from None
    if stage is None:
        raise ExportError(f"{path}: cannot open the USD stage")
    return stage


def prim_selected(path: str, patterns: Sequence[str]) -> bool:
    """Whether prim ``path`` matches one of the ``fnmatch`` ``patterns`` (a pattern also selects the prims below it)."""
    return any(fnmatch.fnmatchcase(path, p) or fnmatch.fnmatchcase(path, p.rstrip("/") + "/*") for p in patterns)


class _UsdPoints:
    """Local points from USD's ComputePointsAtTime (prims with authored velocities)."""

    def __init__(self, pb, count: int, name: str, base_times, stage):
        self.stage = stage  # keeps the prims valid
        self.pb = pb
        self.count = count
        self.name = name
        self.base_times = np.asarray(base_times, np.float64)

    def at(self, tc: float) -> np.ndarray:
        # the base sample: the one at or before tc (USD's own choice), clamped to the range
        k = int(np.searchsorted(self.base_times, tc + 1e-9, side="right")) - 1
        base = self.base_times[max(k, 0)]
        pts = self.pb.ComputePointsAtTime(float(tc), float(base))
        if pts is None:
            raise ExportError(
                f"{self.name}: USD could not compute points at frame {tc:g} (velocities and points disagree in length?)"
            )
        a = np.array(pts, dtype=np.float64).reshape(-1, 3)
        if len(a) != self.count:
            raise ExportError(
                f"{self.name}: {len(a)} points at frame {tc:g}, expected {self.count} (the topology must stay constant)"
            )
        return a


def _prim_motion(stage, prim, UsdGeom, Usd, t_stage):
    name = str(prim.GetPath())
    pb = UsdGeom.PointBased(prim)
    attr = pb.GetPointsAttr()
    times = [float(t) for t in attr.GetTimeSamples()]
    sample_times = times if times else [Usd.TimeCode.Default()]
    pts = []
    count = None
    for t in sample_times:
        v = attr.Get(t)
        a = np.zeros((0, 3)) if v is None else np.array(v, dtype=np.float64).reshape(-1, 3)
        if count is None:
            count = len(a)
            check_allocation(count * 24 * len(sample_times), f"{name}: points over {len(sample_times)} samples")
        elif len(a) != count:
            raise ExportError(
                f"{name}: the topology changes at frame {t:g}: {len(a)} points instead of "
                f"{count} (constant topology is required)"
            )
        pts.append(a)
    if not count:
        return None
    # faces
    if prim.IsA(UsdGeom.Mesh):
        mesh = UsdGeom.Mesh(prim)
        fc_attr, fi_attr = mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr()
        fc0, fi0 = (
            np.array(fc_attr.Get(times[0] if times else Usd.TimeCode.Default()) or [], np.int64),
            np.array(fi_attr.Get(times[0] if times else Usd.TimeCode.Default()) or [], np.int64),
        )
        for a in (fc_attr, fi_attr):
            for t in a.GetTimeSamples():
                fc = np.array(fc_attr.Get(t) or [], np.int64)
                fi = np.array(fi_attr.Get(t) or [], np.int64)
                if not (np.array_equal(fc, fc0) and np.array_equal(fi, fi0)):
                    raise ExportError(
                        f"{name}: the topology changes at frame {float(t):g} "
                        "(faceVertexCounts/faceVertexIndices differ; constant topology is required)"
                    )
        tris = triangulate(fc0, fi0, name=name, point_count=count)
    else:
        idx = np.arange(count, dtype=np.int64)
        tris = np.stack([idx, idx, idx], axis=1)
    # positions
    vel_attr = pb.GetVelocitiesAttr()
    fp_parts: list = [np.array(times), np.stack(pts)]
    if vel_attr.HasAuthoredValue() and times:
        for t in times:
            vv = vel_attr.Get(t)
            va = np.array(vv if vv is not None else [], np.float64).reshape(-1, 3)
            if len(va) and not np.isfinite(va).all():
                raise ExportError(f"{name}: non-finite (NaN or infinite) velocities at frame {t:g}")
            fp_parts.append(va)
        for t, a in zip(times, pts):
            if not np.isfinite(a).all():
                raise ExportError(f"{name}: non-finite (NaN or infinite) points at frame {t:g}")
        source = _UsdPoints(pb, count, name, times, stage)
    else:
        st = np.array(times) if times else np.array([0.0])
        source = SampledPoints(st, np.stack(pts), name=name)
    # transform
    xf = UsdGeom.Xformable(prim)
    xtimes = xform_times(prim)
    if xform_varying(prim):

        def xform(tc, _xf=xf, _stage=stage):
            return column_matrix(_xf.ComputeLocalToWorldTransform(Usd.TimeCode(float(tc))))

        mats_x = np.stack([xform(t) for t in xtimes]) if xtimes else np.eye(4)[None]
        animated_xform = len(mats_x) > 1 and bool(np.ptp(mats_x, axis=0).max() > 0)
    else:
        m0 = column_matrix(xf.ComputeLocalToWorldTransform(Usd.TimeCode.Default()))

        def xform(tc, _m=m0):
            return _m

        animated_xform = False
    all_t = sorted(set(times) | set(xtimes))
    if not all_t:
        all_t = list(t_stage)
    lo, hi = all_t[0], all_t[-1]
    mats = np.stack([xform(t) for t in (np.arange(np.floor(lo), np.ceil(hi) + 1) if hi > lo else [lo])])
    fp_parts.append(mats)
    stacked = np.stack(pts)
    animated = (len(times) > 1 and bool(np.ptp(stacked, axis=0).max() > 0)) or animated_xform
    pm = PrimMotion(
        path=name,
        triangles=tris,
        points=source,
        count=count,
        time_range=(lo, hi),
        xform=xform,
        closed=prim.IsA(UsdGeom.Mesh) and is_closed(tris),
        fingerprint=digest(*fp_parts),
    )
    return pm, animated


def _skinned_motion(pm: PrimMotion, source, t_stage) -> tuple[PrimMotion, bool]:
    """A skinned prim: its world points come from UsdSkel (see :mod:`.skel`), so no transform of its own."""
    import dataclasses

    times = source.time_samples() or list(t_stage)
    lo, hi = min(times), max(times)
    probe = np.unique(np.concatenate([times, np.arange(np.floor(lo), np.ceil(hi) + 1)]))
    probe = probe[(probe >= lo) & (probe <= hi)]
    check_allocation(source.count * 24 * len(probe), f"{pm.path}: skinned points over {len(probe)} frames")
    pts = np.stack([source.at(t) for t in probe])
    animated = len(probe) > 1 and bool(np.ptp(pts, axis=0).max() > 0)
    return dataclasses.replace(
        pm, points=source, xform=None, time_range=(lo, hi), fingerprint=digest(pm.fingerprint, probe, pts)
    ), animated


def stage_motion(stage_or_path, *, prims: Sequence[str] | None = None) -> MeshMotion:
    """The animated point-based prims of a USD stage as a :class:`MeshMotion`.

    Parameters
    ----------
    stage_or_path : Usd.Stage or path
    prims : sequence of str, keyword-only
        ``fnmatch`` patterns of prim paths to export (a pattern also selects
        the prims below it); default: every animated ``PointBased`` prim.

    Raises
    ------
    ExportError
        The stage cannot be opened, no selected prim moves, the topology
        changes, points or velocities are not finite.
    """
    Gf, Sdf, Tf, Usd, UsdGeom = _pxr()
    stage = open_stage(stage_or_path)
    where = str(stage.GetRootLayer().identifier)
    fps = float(stage.GetTimeCodesPerSecond())
    t_stage = (float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode()))
    patterns = [p.strip() for p in prims] if prims else None
    skinned = skinned_sources(stage)
    found = []
    matched = 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.PointBased):
            continue
        path = str(prim.GetPath())
        if patterns is not None and not prim_selected(path, patterns):
            continue
        matched += 1
        r = _prim_motion(stage, prim, UsdGeom, Usd, t_stage)
        if r is None:
            continue
        pm, animated = r
        if path in skinned:
            pm, animated = _skinned_motion(pm, skinned[path], t_stage)
        if patterns is None and not animated:
            continue
        found.append((pm, animated))
    if patterns is not None and not matched:
        raise ExportError(f"{where}: no point-based prim matches {', '.join(patterns)}")
    if not any(a for _, a in found):
        what = "the selected prims" if patterns is not None else "the stage"
        raise ExportError(
            f"{where}: {what} have no animated points (no PointBased prim with time-sampled "
            "points or an animated transform)"
        )
    up = "Z" if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z else "Y"
    return MeshMotion(
        tuple(pm for pm, _ in found), fps, meters_per_unit=float(UsdGeom.GetStageMetersPerUnit(stage)), up_axis=up
    )


def camera_path(stage_or_path, prim_path: str) -> CameraPath:
    """The world matrix over time of the camera (or any xformable) at ``prim_path``."""
    Gf, Sdf, Tf, Usd, UsdGeom = _pxr()
    stage = open_stage(stage_or_path)
    prim = stage.GetPrimAtPath(prim_path) if Sdf.Path.IsValidPathString(prim_path) else None
    if not prim:
        raise CameraError(f"{stage.GetRootLayer().identifier}: no prim {prim_path!r} for --camera-relative")
    xf = UsdGeom.Xformable(prim)
    if not xf:
        raise CameraError(f"{prim_path}: not a transformable prim (a UsdGeomCamera is expected)")

    def matrix(tc, _xf=xf, _stage=stage):
        return column_matrix(_xf.ComputeLocalToWorldTransform(Usd.TimeCode(float(tc))))

    lo, hi = float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())
    frames = np.arange(np.floor(lo), np.ceil(hi) + 1) if hi > lo else np.array([lo])
    mats = np.stack([matrix(t) for t in frames])
    if not np.isfinite(mats).all():
        raise CameraError(f"{prim_path}: non-finite camera transform")
    return CameraPath(path=prim_path, matrix=matrix, fingerprint=digest(frames, mats))


def export_stage(
    stage_or_path, out, *, prims: Sequence[str] | None = None, camera_relative: str | None = None, **options
):
    """Export a USD stage's motion: :func:`stage_motion` + :func:`camera_path` + :func:`export_motion`.

    ``options`` are those of :func:`vdbflow.adapters.usd.export.export_motion`
    (``voxel_size`` is required; ``write_usd``).  Returns its :class:`ExportSummary`.
    """
    from .export import export_motion

    stage = open_stage(stage_or_path)
    motion = stage_motion(stage, prims=prims)
    camera = camera_path(stage, camera_relative) if camera_relative else None
    return export_motion(motion, out, camera=camera, **options)

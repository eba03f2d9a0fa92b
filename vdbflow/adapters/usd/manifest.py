"""USD adapter: the manifest ``CACHE/motion.usda`` of a motion cache (imports ``pxr`` lazily).

Owns :func:`write_usd_manifest` and :func:`read_usd_manifest_paths`.  The layer
holds ``/motion``, a ``UsdVol.Volume`` (the default prim) with the relationship
``field:vel`` to ``/motion/vel``, a ``UsdVol.OpenVDBAsset`` whose ``filePath``
is time-sampled at the substep time codes (``frame + substep / substeps``) with
cache-relative asset paths, ``fieldName = "vel"`` and ``fieldDataType =
"float3"``.  The stage's ``timeCodesPerSecond`` / ``framesPerSecond`` are the
cache's fps, its start and end time codes the first and last sample.  Houdini
(Solaris), usdview or any USD renderer then sees the cache as an animated
volume.  The layer is written to a temporary name and renamed.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ...core.deps import require_pxr
from ...core.errors import SequenceError
from ...core.files import publish
from ...io.manifest import MANIFEST_USD, Manifest


def _pxr():
    return require_pxr("writing motion.usda", "Gf", "Sdf", "Usd", "UsdGeom", "UsdVol", "Vt")


def write_usd_manifest(
    manifest: Manifest,
    cache_dir=None,
    *,
    extent=None,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
    split: bool = False,
    name: str = MANIFEST_USD,
    schema: str = "vdbflow.motion",
) -> Path:
    """Write ``motion.usda`` for ``manifest``; returns its path.

    Parameters
    ----------
    manifest : Manifest
    cache_dir : path, optional
        Defaults to ``manifest.cache_dir``.
    extent : ndarray of shape (2, 3) or (S, 2, 3), or sequence of S such boxes or None, optional, keyword-only
        World bounding box of each file (one per sample of ``manifest``), authored as the Volume's
        ``extent`` time-sampled at the files' time codes (a sample without a box, an empty grid, gets
        none); a single (2, 3) box is authored once, for the whole motion.
    meters_per_unit, up_axis : float, str or None, keyword-only
        The stage metrics of the scene the cache came from (world units are the scene's units);
        default the manifest's own (``Manifest.meters_per_unit`` / ``up_axis``).
    split : bool, keyword-only
        The files hold the velocity as three float grids ``GRID.x``, ``GRID.y``, ``GRID.z`` (Houdini's
        split vectors): the Volume gets one float field per component (prims ``GRID_x`` ...,
        ``fieldName`` as in the files) instead of one ``float3`` field.
    name : str, keyword-only
        The layer's file name in the cache folder (the DCC layer: ``motion_dcc.usda``).
    schema : str, keyword-only
        The Volume's ``vdbflow:schema`` custom data.
    """
    Gf, Sdf, Usd, UsdGeom, UsdVol, Vt = _pxr()
    folder = Path(cache_dir) if cache_dir is not None else manifest.cache_dir
    path = folder / name
    stage = Usd.Stage.CreateInMemory()
    stage.SetTimeCodesPerSecond(manifest.fps)
    stage.SetFramesPerSecond(manifest.fps)
    stage.SetStartTimeCode(manifest.samples[0].time_code)
    stage.SetEndTimeCode(manifest.samples[-1].time_code)
    UsdGeom.SetStageUpAxis(stage, _up_axis(manifest.up_axis if up_axis is None else up_axis, UsdGeom))
    mpu = manifest.meters_per_unit if meters_per_unit is None else meters_per_unit
    UsdGeom.SetStageMetersPerUnit(stage, _meters_per_unit(mpu))
    vol = UsdVol.Volume.Define(stage, "/motion")
    stage.SetDefaultPrim(vol.GetPrim())
    if split:  # Houdini's vel.x / vel.y / vel.z: one float field per component, named as in the files
        fields = [(f"{manifest.grid}_{c}", f"{manifest.grid}.{c}", "float") for c in "xyz"]
    else:
        fields = [(manifest.grid, manifest.grid, "float3")]
    for prim_name, grid_name, data_type in fields:
        field = UsdVol.OpenVDBAsset.Define(stage, "/motion/" + prim_name)
        field.CreateFieldNameAttr().Set(grid_name)
        field.CreateFieldDataTypeAttr().Set(data_type)
        if not split:
            field.CreateVectorDataRoleHintAttr().Set("Vector")
        attr = field.CreateFilePathAttr()
        for s in manifest.samples:
            attr.Set(Sdf.AssetPath("./" + s.file), Usd.TimeCode(s.time_code))
        vol.CreateFieldRelationship(prim_name, field.GetPath())
    if extent is not None:
        _author_extent(vol, manifest, extent, Gf, Usd, Vt)
    prim = vol.GetPrim()
    prim.SetCustomDataByKey("vdbflow:schema", schema)
    prim.SetCustomDataByKey("vdbflow:substeps", int(manifest.substeps))
    prim.SetCustomDataByKey("vdbflow:voxel_size", float(manifest.voxel_size))
    prim.SetCustomDataByKey("vdbflow:prims", ",".join(manifest.prims))
    if manifest.camera_relative:
        prim.SetCustomDataByKey("vdbflow:camera_relative", manifest.camera_relative)
    stage.GetRootLayer().documentation = "vdbflow motion cache (see docs/cache-format.md)"
    text = stage.GetRootLayer().ExportToString()
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        publish(tmp, path)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise SequenceError(f"{path}: cannot write the USD manifest: {exc}") from None
    return path


def _up_axis(up_axis: str, UsdGeom):
    a = str(up_axis).upper()
    if a not in ("Y", "Z"):
        raise SequenceError(f"a USD up axis is 'Y' or 'Z', got {up_axis!r}")
    return UsdGeom.Tokens.y if a == "Y" else UsdGeom.Tokens.z


def _meters_per_unit(m: float) -> float:
    m = float(m)
    if not (m > 0 and m < float("inf")):
        raise SequenceError(f"metersPerUnit must be a positive number, got {m}")
    return m


def _box(b, Gf, Vt):
    b = [[float(x) for x in row] for row in b]
    return Vt.Vec3fArray([Gf.Vec3f(*b[0]), Gf.Vec3f(*b[1])])


def _author_extent(vol, manifest: Manifest, extent, Gf, Usd, Vt) -> None:
    attr = vol.CreateExtentAttr()
    if not isinstance(extent, (list, tuple)) and getattr(extent, "ndim", 0) == 2:
        attr.Set(_box(extent, Gf, Vt))  # one box over the whole motion
        return
    boxes = list(extent)
    if len(boxes) != len(manifest.samples):
        raise SequenceError(f"{len(boxes)} extents for {len(manifest.samples)} files")
    for s, b in zip(manifest.samples, boxes):
        if b is not None:
            attr.Set(_box(b, Gf, Vt), Usd.TimeCode(s.time_code))


def read_usd_manifest_paths(path) -> list[tuple[float, Path]]:
    """``(time code, absolute file path)`` of every ``filePath`` sample of ``motion.usda``.

    Raises :class:`SequenceError` when the layer has no vdbflow Volume.
    """
    Gf, Sdf, Usd, UsdGeom, UsdVol, Vt = _pxr()
    p = Path(path)
    if p.is_dir():
        p = p / MANIFEST_USD
    stage = Usd.Stage.Open(str(p)) if p.is_file() else None
    if stage is None:
        raise SequenceError(f"{p}: no USD manifest here")
    vol = UsdVol.Volume(stage.GetDefaultPrim())
    fields = vol.GetFieldPaths() if vol else {}
    if not fields:
        raise SequenceError(f"{p}: the default prim is not a Volume with fields")
    asset = UsdVol.OpenVDBAsset(stage.GetPrimAtPath(next(iter(fields.values()))))
    attr = asset.GetFilePathAttr()
    out = []
    for tc in attr.GetTimeSamples():
        ap = attr.Get(tc)
        out.append((float(tc), Path(ap.resolvedPath or (p.parent / ap.path)).absolute()))
    return out

"""Adapter: read a ``UsdGeomCamera`` (animated transforms and lens) into a :class:`CameraTrack`.

Imports ``pxr`` lazily; a missing ``usd-core`` raises :class:`DependencyError`.
Times are seconds: a time code ``tc`` is at ``tc / timeCodesPerSecond``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ...core.deps import require_pxr
from ...core.camera import Camera, CameraTrack
from ...core.errors import CameraError


def _pxr():
    return require_pxr("reading USD cameras", "Usd", "UsdGeom", "Gf")


def camera_from_gf(gf_camera) -> Camera:
    """A :class:`Camera` from a ``Gf.Camera``."""
    _, _, Gf = _pxr()
    m = np.array(gf_camera.transform, dtype=np.float64).T  # Gf is row-vector
    proj = "orthographic" if gf_camera.projection == Gf.Camera.Orthographic else "perspective"
    cr = gf_camera.clippingRange
    return Camera(
        m,
        proj,
        focal_length=gf_camera.focalLength,
        horizontal_aperture=gf_camera.horizontalAperture,
        vertical_aperture=gf_camera.verticalAperture,
        horizontal_aperture_offset=gf_camera.horizontalApertureOffset,
        vertical_aperture_offset=gf_camera.verticalApertureOffset,
        clipping_range=(cr.min, cr.max),
    )


def _open(stage_or_path):
    Usd, _, _ = _pxr()
    if isinstance(stage_or_path, (str, os.PathLike)):
        path = os.fspath(stage_or_path)
        if not os.path.exists(path):
            raise CameraError(f"{path}: no such USD file")
        try:
            stage = Usd.Stage.Open(path)
        except Exception as exc:  # pxr raises Tf.ErrorException
            raise CameraError(f"{path}: cannot open USD stage: {exc}") from None
        if stage is None:
            raise CameraError(f"{path}: cannot open USD stage")
        return stage, path
    return stage_or_path, str(stage_or_path.GetRootLayer().identifier)


def find_camera_prims(stage_or_path) -> list[str]:
    """Paths of every ``Camera`` prim on the stage."""
    _, UsdGeom, _ = _pxr()
    stage, _ = _open(stage_or_path)
    return [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]


def read_usd_camera(stage_or_path, prim_path: str | None = None, *, times=None, memo_dir=None) -> CameraTrack:
    """Read an animated camera.

    Parameters
    ----------
    stage_or_path : Usd.Stage or path
    prim_path : str or None
        The camera prim; None takes the stage's only (or first) camera.
    times : array_like of shape (T,) or None
        Times in seconds to sample; None samples every time code from the
        stage's start to end time code (one sample if the stage has no range).
    memo_dir : path or None
        A folder that keeps the cameras read from stage files (``vdbflow advect`` passes
        ``CACHE/.vdbflow-cameras``): a camera read before from the same file, prim and times,
        with every layer the stage used unchanged (its size, inode and change times), is taken from there
        without importing ``pxr`` (a third of a second of a new process); see :func:`_memo_key`.

    Returns
    -------
    CameraTrack
    """
    memo = None
    if memo_dir is not None and isinstance(stage_or_path, (str, os.PathLike)):
        memo = _CameraMemo(memo_dir, stage_or_path, prim_path, times)
        got = memo.get()
        if got is not None:
            return got
    track, stage = _read_usd_camera(stage_or_path, prim_path, times)
    if memo is not None:
        memo.put(track, stage)
    return track


def _read_usd_camera(stage_or_path, prim_path, times):
    """``(CameraTrack, the stage)``: :func:`read_usd_camera` read through ``pxr``."""
    Usd, UsdGeom, _ = _pxr()
    stage, name = _open(stage_or_path)
    if prim_path is None:
        cams = find_camera_prims(stage)
        if not cams:
            raise CameraError(f"{name}: the stage has no Camera prim")
        prim_path = cams[0]
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise CameraError(f"{name}: {prim_path!r} is not a Camera prim")
    tcps = stage.GetTimeCodesPerSecond() or 24.0
    if times is None:
        if stage.HasAuthoredTimeCodeRange():
            codes = np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 0.5)
        else:
            codes = np.array([stage.GetStartTimeCode()])
        secs = codes / tcps
    else:
        secs = np.unique(np.asarray(times, dtype=np.float64).reshape(-1))
        codes = secs * tcps
    cam = UsdGeom.Camera(prim)
    out = [camera_from_gf(cam.GetCamera(Usd.TimeCode(float(c)))) for c in codes]
    return CameraTrack(secs, tuple(out)), stage


#: the most cameras a memo folder keeps (the least recently used go first)
MEMO_FILES = 32
_MEMO_FORMAT = 1


def _memo_key(path, prim_path, times) -> str:
    """What a kept camera is filed under: the stage file's absolute path, the prim, the times, the
    ``PXR_*`` environment (asset resolution), vdbflow's version and this module's code.  The layers
    the stage used are checked on top (:meth:`_CameraMemo.get`)."""
    import hashlib
    import json

    from ... import __version__

    t = None if times is None else np.unique(np.asarray(times, dtype=np.float64).reshape(-1)).tobytes().hex()
    env = sorted((k, v) for k, v in os.environ.items() if k.startswith("PXR_"))
    code = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()
    text = json.dumps([_MEMO_FORMAT, __version__, code, os.path.abspath(path), prim_path, t, env])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _layer_stats(paths) -> list | None:
    out = []
    for p in paths:
        try:
            st = os.stat(p)
        except OSError:
            return None
        out.append([p, st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino])
    return out


class _CameraMemo:
    """One camera's entry of a memo folder: ``<key>.npz`` holds the track's arrays and the
    layers the stage used, each with its size, ``st_mtime_ns``, ``st_ctime_ns`` and inode when it was read
    (a file replaced or rewritten is another file)."""

    def __init__(self, folder, path, prim_path, times):
        self.folder = Path(folder)
        self.file = self.folder / f"{_memo_key(path, prim_path, times)}.npz"

    def get(self) -> CameraTrack | None:
        """The kept camera, or None (none kept, a layer changed, an unreadable file)."""
        import io
        import json
        import zipfile

        try:
            with np.load(io.BytesIO(self.file.read_bytes()), allow_pickle=False) as z:
                a = {k: z[k] for k in ("times", "matrices", "lens", "projection", "layers")}
            layers = json.loads(str(a["layers"]))
            if not layers or _layer_stats([entry[0] for entry in layers]) != layers:
                return None
            track = CameraTrack.from_arrays(a["times"], a["matrices"], a["lens"], str(a["projection"]))
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, CameraError):
            return None
        try:
            os.utime(self.file)  # recently used
        except OSError:
            pass
        return track

    def put(self, track: CameraTrack, stage) -> None:
        """Keep ``track`` read from ``stage`` (not when a layer has no file or the composition had
        errors: then nothing says when it changes).  Read-only or full storage keeps nothing."""
        import json

        from ...core.arrays import write_npz
        from ...core.files import replacing

        used = stage.GetUsedLayers()
        errors = stage.GetCompositionErrors() if hasattr(stage, "GetCompositionErrors") else [None]
        if errors or any(not layer.anonymous and not layer.realPath for layer in used):
            return
        layers = _layer_stats(sorted({layer.realPath for layer in used if not layer.anonymous}))
        if not layers:
            return
        try:
            self.folder.mkdir(exist_ok=True)
            with replacing(self.file) as tmp:  # a temporary name the folder's *.npz does not match
                write_npz(tmp, {**track.to_arrays(), "layers": json.dumps(layers)})
            _prune_memo(self.folder)
        except OSError:
            pass


#: the names of a memo folder's cameras (:func:`_memo_key`); the folder holds other files too (a
#: camera frame's kept states, :meth:`vdbflow.field.frames.Frame.save_states`), never counted or pruned here
_MEMO_NAME = r"[0-9a-f]{32}\.npz"


def _prune_memo(folder) -> None:
    """Keep the :data:`MEMO_FILES` most recently used cameras of ``folder`` (its cameras only)."""
    from ...core.files import prune_files

    prune_files(folder, _MEMO_NAME, max_count=MEMO_FILES)


def _local_to_world(xf, t: float, tcps: float) -> np.ndarray:
    Usd, _, _ = _pxr()
    # Gf matrices are row-vector: transpose to column vectors
    return np.array(xf.ComputeLocalToWorldTransform(Usd.TimeCode(float(t) * tcps)), dtype=np.float64).T


class _PrimMatrix:
    """``t -> local-to-world`` of a prim of a USD file; pickles as (file, prim path, time codes a second)."""

    def __init__(self, path: str, prim_path: str, tcps: float):
        self.path, self.prim_path, self.tcps = path, prim_path, float(tcps)
        self._xf = None

    def __getstate__(self):
        return {"path": self.path, "prim_path": self.prim_path, "tcps": self.tcps}

    def __setstate__(self, state):
        self.__dict__.update(state, _xf=None)

    def __call__(self, t: float) -> np.ndarray:
        if self._xf is None:
            Usd, UsdGeom, _ = _pxr()
            stage, name = _open(self.path)
            xf = UsdGeom.Xformable(stage.GetPrimAtPath(self.prim_path))
            if not xf:
                raise CameraError(f"{name}: {self.prim_path!r} is not a transformable prim")
            self._stage, self._xf = stage, xf  # the prim lives as long as its stage
        return _local_to_world(self._xf, t, self.tcps)


def read_usd_frame(stage_or_path, prim_path: str):
    """The reference frame of any xformable prim: its local-to-world matrix over time.

    Returns a :class:`vdbflow.field.frames.Frame` named ``prim_path`` whose matrix at
    ``t`` seconds is the prim's ``ComputeLocalToWorldTransform`` at time code
    ``t * timeCodesPerSecond`` (USD's own interpolation of its xform ops; the
    derivative is a finite difference, one-sided at the stage's start and end).
    """
    Usd, UsdGeom, _ = _pxr()
    from ...field.frames import Frame

    stage, name = _open(stage_or_path)
    prim = stage.GetPrimAtPath(prim_path) if isinstance(prim_path, str) and prim_path.startswith("/") else None
    if not prim:
        raise CameraError(f"{name}: no prim {prim_path!r} to advect relative to")
    xf = UsdGeom.Xformable(prim)
    if not xf:
        raise CameraError(f"{name}: {prim_path!r} is not a transformable prim")
    tcps = stage.GetTimeCodesPerSecond() or 24.0
    layer = stage.GetRootLayer()
    if isinstance(stage_or_path, (str, os.PathLike)):
        path = os.fspath(stage_or_path)
    else:
        path = None if layer.anonymous else layer.realPath
    if path:
        # a file: the frame pickles as (file, prim) and reopens it where it runs (Dask workers);
        # edits to an open stage that are not saved are not seen there
        matrix = _PrimMatrix(path, prim_path, tcps)
        matrix._stage, matrix._xf = stage, xf
    else:  # an in-memory stage: this process only

        def matrix(t, _xf=xf, _tcps=tcps, _stage=stage):  # the prim lives as long as its stage
            return _local_to_world(_xf, t, _tcps)

    span = (
        (stage.GetStartTimeCode() / tcps, stage.GetEndTimeCode() / tcps) if stage.HasAuthoredTimeCodeRange() else None
    )
    return Frame.from_callable(matrix, name=prim_path, span=span)


def define_usd_camera(stage, prim_path: str, cameras) -> None:
    """Author a ``UsdGeomCamera`` at ``prim_path``: one :class:`Camera`, or ``[(time_code, Camera), ...]``.

    The lens (focal length, apertures, offsets, clipping range, projection) is the first camera's; the
    transform is one ``xformOp:transform``, time-sampled when several cameras are given.
    """
    Usd, UsdGeom, Gf = _pxr()
    samples = [(None, cameras)] if isinstance(cameras, Camera) else list(cameras)
    if not samples:
        raise CameraError(f"{prim_path}: no camera to write")
    first = samples[0][1]
    cam = UsdGeom.Camera.Define(stage, prim_path)
    cam.CreateFocalLengthAttr().Set(float(first.focal_length))
    cam.CreateHorizontalApertureAttr().Set(float(first.horizontal_aperture))
    cam.CreateVerticalApertureAttr().Set(float(first.vertical_aperture))
    cam.CreateHorizontalApertureOffsetAttr().Set(float(first.horizontal_aperture_offset))
    cam.CreateVerticalApertureOffsetAttr().Set(float(first.vertical_aperture_offset))
    cam.CreateClippingRangeAttr().Set(Gf.Vec2f(*map(float, first.clipping_range)))
    ortho = first.projection == "orthographic"
    cam.CreateProjectionAttr().Set(UsdGeom.Tokens.orthographic if ortho else UsdGeom.Tokens.perspective)
    op = cam.AddTransformOp()
    for tc, c in samples:
        m = Gf.Matrix4d(np.asarray(c.camera_to_world, np.float64).T.tolist())  # Gf is row-vector
        op.Set(m) if tc is None else op.Set(m, Usd.TimeCode(float(tc)))

"""The motion cache manifest ``motion.json``: its value type, reader and writer.

Owns the JSON mirror of a motion cache (schema ``vdbflow.motion``, see
``docs/cache-format.md``) and the file naming of the per-substep ``.vdb`` files.
It knows nothing of USD: the USD manifest ``motion.usda`` is written by the
adapter :mod:`vdbflow.adapters.usd.manifest`.

A reader is strict where a mistake would silently mis-time or mis-place the
motion (schema, version, transform, sample times, missing files) and tolerant
of keys it does not know (a newer writer may add them within version 1).
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..core.errors import SequenceError
from ..core.files import replacing
from ..core.transform import Transform

SCHEMA = "vdbflow.motion"
VERSION = 1
MANIFEST_JSON = "motion.json"
MANIFEST_USD = "motion.usda"
GRID_NAME = "vel"
#: grid metadata key holding the digest of the export settings a file was made with
#: (the manifest's ``export_digest``; see :func:`check_sample_header`)
DIGEST_KEY = "vdbflow_export_digest"
#: grid metadata key holding a file's time in seconds
TIME_KEY = "vdbflow_time"
#: a manifest larger than this is not a manifest (guards the JSON parser's allocation)
_MAX_MANIFEST_BYTES = 256 << 20


def sample_file(frame: int, substep: int, *, substeps: int = 10, grid: str = GRID_NAME) -> str:
    """The cache-relative file name of one substep: its **time code as a decimal**, e.g.
    ``vel/vel.0001.30.vdb`` for frame 1, substep 3 of 10 (time code 1.3).

    The whole part is zero-padded to 4 characters counting the sign, as Houdini's ``$F4`` pads
    (``-001`` for -1), and the fraction has at least 2 digits (more when ``substeps`` > 100), so
    standard tools see one sequence ordered by time: ``fileseq`` with ``allow_subframes=True``
    (``vel.-1.00-3.75x0.25#.@@.vdb``), ``vdbflow index 'vel/vel.$FF.vdb'``; pre-roll time codes
    (negative) are named by their value (``-0.75`` is ``vel.-000.75.vdb``), so they sort before
    frame 0 in time, not by their frame number. Caches written with the earlier naming
    (``vel.FFFF.SS``, the substep index) are still read: the manifest names every file.
    """
    n = max(int(substeps), 1)
    digits = max(2, len(str(max(n - 1, 0))))
    scale = 10**digits
    # the time code in units of 10**-digits, rounded (exact for substeps dividing 10**digits)
    units = int(frame) * scale + (int(substep) * scale + n // 2) // n
    sign = "-" if units < 0 else ""
    whole, frac = divmod(abs(units), scale)
    return f"{grid}/{grid}.{sign}{whole:0{4 - len(sign)}d}.{frac:0{digits}d}.vdb"


@dataclass(frozen=True)
class Sample:
    """One substep of a cache.

    Attributes
    ----------
    time : float
        Seconds (``time_code / fps``).
    time_code : float
        USD time code, ``frame + substep / substeps``.
    frame, substep : int
        The frame and the substep within it (0..substeps-1).
    file : str
        Path relative to the cache folder (POSIX separators).
    path : Path
        Absolute path of the file.
    """

    time: float
    time_code: float
    frame: int
    substep: int
    file: str
    path: Path


@dataclass(frozen=True)
class Manifest:
    """A motion cache's description (frozen value object).

    Attributes
    ----------
    cache_dir : Path
        Absolute path of the cache folder.
    grid : str
        Grid name in every file (``"vel"``).
    fps : float
        Frames per second of the source (USD ``timeCodesPerSecond``).
    substeps : int
        Substeps per frame ``N``.
    dt : float
        Substep interval in seconds, ``1 / (fps * N)``.
    voxel_size : float
        Voxel edge ``H`` in world units.
    transform : Transform
        The one index-to-world transform shared by every file.
    frames : tuple of (int, int)
        First and last frame (inclusive).
    samples : tuple of Sample
        Sorted by time.
    prims : tuple of str
        Source prim paths.
    dilation : int or None
        Dilation iterations, when constant over the cache (``None`` if per file).
    camera_relative : str or None
        The camera prim the velocities are relative to, if any.
    meters_per_unit : float
        The source scene's linear unit in metres (USD ``metersPerUnit``): world units are the scene's.
    up_axis : {"Y", "Z"}
        The source scene's up axis (USD ``upAxis``).
    extra : dict
        Keys of the JSON this reader does not interpret (kept on rewrite).
    """

    cache_dir: Path
    grid: str
    fps: float
    substeps: int
    dt: float
    voxel_size: float
    transform: Transform
    frames: tuple[int, int]
    samples: tuple[Sample, ...]
    prims: tuple[str, ...] = ()
    dilation: int | None = None
    camera_relative: str | None = None
    meters_per_unit: float = 1.0
    up_axis: str = "Y"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_stage_metrics(self.meters_per_unit, self.up_axis, where="a manifest")

    @property
    def times(self) -> np.ndarray:
        """Sample times in seconds, shape (S,) float64."""
        return np.array([s.time for s in self.samples], dtype=np.float64)

    @property
    def paths(self) -> list[Path]:
        """Absolute sample file paths, in time order."""
        return [s.path for s in self.samples]

    def nearest_index(self, time: float) -> int:
        """The index in :attr:`samples` of the sample whose time is nearest ``time`` (seconds)."""
        return int(np.argmin(np.abs(self.times - time)))

    def nearest(self, time: float) -> Sample:
        """The sample whose time is nearest ``time`` (seconds)."""
        return self.samples[self.nearest_index(time)]

    def to_json(self) -> dict[str, Any]:
        """The JSON document (a dict) of this manifest."""
        doc: dict[str, Any] = dict(self.extra)
        doc.update(
            {
                "schema": SCHEMA,
                "version": VERSION,
                "grid": self.grid,
                "fps": float(self.fps),
                "substeps": int(self.substeps),
                "dt": float(self.dt),
                "voxel_size": float(self.voxel_size),
                "transform": [[float(x) for x in row] for row in self.transform.matrix],
                "frames": [int(self.frames[0]), int(self.frames[1])],
                "prims": list(self.prims),
                "dilation": None if self.dilation is None else int(self.dilation),
                "camera_relative": self.camera_relative,
                "meters_per_unit": float(self.meters_per_unit),
                "up_axis": self.up_axis,
                "samples": [
                    {
                        "time": float(s.time),
                        "time_code": float(s.time_code),
                        "frame": int(s.frame),
                        "substep": int(s.substep),
                        "file": s.file,
                    }
                    for s in self.samples
                ],
            }
        )
        return doc


def make_manifest(
    cache_dir,
    *,
    fps: float,
    substeps: int,
    voxel_size: float,
    transform: Transform,
    frames: tuple[int, int],
    prims: Sequence[str] = (),
    dilation: int | None = None,
    camera_relative: str | None = None,
    grid: str = GRID_NAME,
    meters_per_unit: float = 1.0,
    up_axis: str = "Y",
) -> Manifest:
    """The manifest of a cache covering every substep of ``frames`` (inclusive).

    Sample ``s`` of frame ``f`` has time code ``f + s / substeps`` and time
    ``time_code / fps``; ``meters_per_unit`` / ``up_axis`` are the source scene's stage metrics.
    """
    cache_dir = Path(cache_dir).absolute()
    fps = float(fps)
    n = int(substeps)
    if not (math.isfinite(fps) and fps > 0):
        raise SequenceError(f"fps must be positive, got {fps!r}")
    if n < 1:
        raise SequenceError(f"substeps must be at least 1, got {substeps!r}")
    f0, f1 = int(frames[0]), int(frames[1])
    if f1 < f0:
        raise SequenceError(f"frame range {f0}:{f1} is empty")
    samples = []
    for f in range(f0, f1 + 1):
        for s in range(n):
            tc = f + s / n
            rel = sample_file(f, s, substeps=n, grid=grid)
            samples.append(Sample(time=tc / fps, time_code=tc, frame=f, substep=s, file=rel, path=cache_dir / rel))
    return Manifest(
        cache_dir=cache_dir,
        grid=grid,
        fps=fps,
        substeps=n,
        dt=1.0 / (fps * n),
        voxel_size=float(voxel_size),
        transform=transform,
        frames=(f0, f1),
        samples=tuple(samples),
        prims=tuple(prims),
        dilation=dilation,
        camera_relative=camera_relative,
        meters_per_unit=float(meters_per_unit),
        up_axis=str(up_axis),
    )


def check_stage_metrics(meters_per_unit, up_axis, *, where: str) -> None:
    """Raise :class:`SequenceError` unless ``meters_per_unit`` is a positive finite number and
    ``up_axis`` is ``"Y"`` or ``"Z"`` (USD's ``metersPerUnit`` / ``upAxis``)."""
    ok = isinstance(meters_per_unit, (int, float)) and not isinstance(meters_per_unit, bool)
    if not (ok and math.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise SequenceError(f"{where}: meters_per_unit must be a positive number, got {meters_per_unit!r}")
    if up_axis not in ("Y", "Z"):
        raise SequenceError(f"{where}: up_axis must be 'Y' or 'Z', got {up_axis!r}")


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())


def write_manifest(manifest: Manifest, cache_dir=None) -> Path:
    """Write ``motion.json`` atomically (temporary name + rename); returns its path.

    Parameters
    ----------
    manifest : Manifest
    cache_dir : path, optional
        Where to write; defaults to ``manifest.cache_dir``.
    """
    folder = Path(cache_dir) if cache_dir is not None else manifest.cache_dir
    path = folder / MANIFEST_JSON
    try:
        _atomic_write_text(path, json.dumps(manifest.to_json(), indent=1) + "\n")
    except OSError as exc:
        raise SequenceError(f"{path}: cannot write the manifest: {exc}") from None
    return path


def _need(doc: dict, key: str, kinds, where: str):
    if key not in doc:
        raise SequenceError(f"{where}: missing key {key!r}")
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, kinds):
        raise SequenceError(f"{where}: {key!r} has the wrong type ({type(value).__name__})")
    return value


_NUMBER = (int, float)


def _outside(rel: str, external: bool) -> bool:
    """Whether a sample's file name leaves the cache folder: absolute, or (unless the manifest says
    ``external_files``) with a ``..`` part (os.path and str.split, not a Path per sample: a cache has
    thousands of samples)."""
    return os.path.isabs(rel) or (not external and ".." in rel and ".." in rel.replace(os.sep, "/").split("/"))


def _sample(s, w: str, folder: Path, external: bool) -> Sample:
    """One sample of the manifest's list, every check in turn (the first that fails raises, naming it)."""
    if not isinstance(s, dict):
        raise SequenceError(f"{w} is not an object")
    rel = _need(s, "file", str, w)
    if _outside(rel, external):
        raise SequenceError(
            f"{w}: file {rel!r} must be relative to the cache folder"
            + ("" if external else ' (or the manifest says "external_files": true)')
        )
    t, tc = _need(s, "time", _NUMBER, w), _need(s, "time_code", _NUMBER, w)
    try:  # an integer too large for a float (JSON allows any number of digits) is no finite time either
        t, tc = float(t), float(tc)
    except OverflowError:
        t = math.inf
    if not (math.isfinite(t) and math.isfinite(tc)):
        raise SequenceError(f"{w}: non-finite time")
    return Sample(
        time=t,
        time_code=tc,
        frame=_need(s, "frame", int, w),
        substep=_need(s, "substep", int, w),
        file=rel,
        path=folder / rel,
    )


def _not_a_file(path: Path) -> str:
    """ "" for a regular file (or a link to one), else what the path is, in the plural."""
    try:
        mode = os.stat(path).st_mode  # (not Path.stat: a cache has thousands of samples)
    except FileNotFoundError:
        return "are missing" if not path.is_symlink() else "are links to nothing"
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "are symlink loops"
        return f"cannot be read ({exc.strerror})"
    if stat.S_ISREG(mode):
        return ""
    if stat.S_ISDIR(mode):
        return "are folders, not files"
    if stat.S_ISFIFO(mode):
        return "are FIFOs (named pipes), not files"
    return "are not regular files"


def _check_files(samples, where: str) -> None:
    bad: dict[str, list[str]] = {}
    for s in samples:
        what = _not_a_file(s.path)
        if what:
            bad.setdefault(what, []).append(s.file)
    if bad:
        parts = []
        for what, files in bad.items():
            more = f" and {len(files) - 3} more" if len(files) > 3 else ""
            parts.append(f"{len(files)} of {len(samples)} sample files {what}: {', '.join(files[:3])}{more}")
        raise SequenceError(f"{where}: " + "; ".join(parts))


def check_sample_files(manifest: Manifest) -> None:
    """Require every sample file of ``manifest`` to be a regular file (or a link to one), as
    :func:`read_manifest` does with ``check_files``: a :class:`SequenceError` names the files that are
    missing, links to nothing, folders, ..."""
    _check_files(manifest.samples, str(Path(manifest.cache_dir) / MANIFEST_JSON))


def read_manifest(cache_dir, *, check_files: bool = True) -> Manifest:
    """Read ``CACHE/motion.json``.

    Parameters
    ----------
    cache_dir : path
        The cache folder (or the ``motion.json`` file itself).
    check_files : bool, keyword-only
        Also require every sample file to exist (default).

    Returns
    -------
    Manifest
        With absolute sample paths, samples sorted by time.

    Raises
    ------
    SequenceError
        The file is missing or not JSON, the schema is unknown, the version
        newer than this reader, a key is missing or ill-typed, the samples are
        inconsistent, or (``check_files``) sample files are missing.
    """
    p = Path(cache_dir)
    path = p if p.suffix == ".json" else p / MANIFEST_JSON
    path = path.absolute()
    folder = path.parent
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise SequenceError(f"{path}: no motion cache manifest here (expected {MANIFEST_JSON})") from None
    except OSError as exc:
        raise SequenceError(f"{path}: cannot read the manifest: {exc}") from None
    if size > _MAX_MANIFEST_BYTES:
        raise SequenceError(f"{path}: {size} bytes is too large for a manifest")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SequenceError(f"{path}: not a readable JSON manifest: {exc}") from None
    where = str(path)
    if not isinstance(doc, dict):
        raise SequenceError(f"{where}: the manifest is not a JSON object")
    schema = doc.get("schema")
    if schema != SCHEMA:
        raise SequenceError(f"{where}: unknown schema {schema!r} (expected {SCHEMA!r})")
    version = _need(doc, "version", int, where)
    if version > VERSION:
        raise SequenceError(
            f"{where}: manifest version {version} is newer than this vdbflow reads (up to {VERSION}); upgrade vdbflow"
        )
    if version < 1:
        raise SequenceError(f"{where}: invalid manifest version {version}")
    grid = _need(doc, "grid", str, where)
    fps = float(_need(doc, "fps", (int, float), where))
    substeps = _need(doc, "substeps", int, where)
    dt = float(_need(doc, "dt", (int, float), where))
    voxel_size = float(_need(doc, "voxel_size", (int, float), where))
    if not (math.isfinite(fps) and fps > 0) or substeps < 1 or not (math.isfinite(dt) and dt > 0):
        raise SequenceError(f"{where}: fps, substeps and dt must be positive")
    if not (math.isfinite(voxel_size) and voxel_size > 0):
        raise SequenceError(f"{where}: voxel_size must be positive, got {voxel_size}")
    if not math.isclose(dt, 1.0 / (fps * substeps), rel_tol=1e-9):
        raise SequenceError(f"{where}: dt {dt} does not equal 1 / (fps * substeps)")
    try:
        m = np.array(_need(doc, "transform", list, where), dtype=np.float64)
        transform = Transform(m, "UniformScaleTranslateMap" if np.any(m[:3, 3] != 0) else "UniformScaleMap")
    except (ValueError, TypeError) as exc:
        raise SequenceError(f"{where}: 'transform' is not a 4x4 matrix: {exc}") from None
    except Exception as exc:  # VdbflowError from Transform
        raise SequenceError(f"{where}: 'transform' is invalid: {exc}") from None
    if not transform.is_uniform:
        transform = Transform(m, "AffineMap")
    frames = _need(doc, "frames", list, where)
    if len(frames) != 2 or not all(isinstance(f, int) and not isinstance(f, bool) for f in frames):
        raise SequenceError(f"{where}: 'frames' must be [first, last] integers")
    raw = _need(doc, "samples", list, where)
    if not raw:
        raise SequenceError(f"{where}: the cache has no samples")
    samples = []
    # an index of files kept elsewhere (`vdbflow index --out`, a read-only simulation folder) names them
    # relative to this folder with "..": only such a manifest may leave the folder; none names absolute paths
    external = doc.get("external_files") is True
    for i, s in enumerate(raw):
        # a sample as JSON gives it (exact types: JSON's true is a bool, not a number) is taken at once;
        # any other goes through the checks one by one, which name what is wrong
        try:
            rel, t, tc, fr, sub = s["file"], s["time"], s["time_code"], s["frame"], s["substep"]
            plain = type(rel) is str and type(t) in _NUMBER and type(tc) in _NUMBER
            plain = plain and type(fr) is int and type(sub) is int and not _outside(rel, external)
            t, tc = float(t), float(tc)
            plain = plain and math.isfinite(t) and math.isfinite(tc)
        except (KeyError, TypeError, ValueError, OverflowError):
            plain = False
        if plain:
            samples.append(Sample(time=t, time_code=tc, frame=fr, substep=sub, file=rel, path=folder / rel))
        else:
            samples.append(_sample(s, f"{where}: sample {i}", folder, external))
    samples.sort(key=lambda s: s.time)
    times = np.array([s.time for s in samples])
    if len(times) > 1 and np.any(np.diff(times) <= 0):
        i = int(np.argmin(np.diff(times)))
        raise SequenceError(
            f"{where}: two samples share the time {times[i]} s ({samples[i].file}, {samples[i + 1].file})"
        )
    if check_files:
        _check_files(samples, where)
    prims = doc.get("prims") or []
    dil = doc.get("dilation")
    cam = doc.get("camera_relative")
    mpu = doc.get("meters_per_unit", 1.0)  # caches written before the key: 1 m, Y up
    up = doc.get("up_axis", "Y")
    check_stage_metrics(mpu, up, where=where)
    known = {
        "schema",
        "version",
        "grid",
        "fps",
        "substeps",
        "dt",
        "voxel_size",
        "transform",
        "frames",
        "samples",
        "prims",
        "dilation",
        "camera_relative",
        "meters_per_unit",
        "up_axis",
    }
    return Manifest(
        cache_dir=folder,
        grid=grid,
        fps=fps,
        substeps=substeps,
        dt=dt,
        voxel_size=voxel_size,
        transform=transform,
        frames=(frames[0], frames[1]),
        samples=tuple(samples),
        prims=tuple(str(x) for x in prims) if isinstance(prims, list) else (),
        dilation=dil if isinstance(dil, int) and not isinstance(dil, bool) else None,
        camera_relative=cam if isinstance(cam, str) else None,
        meters_per_unit=float(mpu),
        up_axis=up,
        extra={k: v for k, v in doc.items() if k not in known},
    )


def check_sample_header(path, metadata, *, time: float, digest: str | None) -> None:
    """Refuse a sample file whose stored time or export digest is not the manifest's.

    ``metadata`` is the grid's metadata from its header (:func:`vdbflow.read_header`);
    ``time`` the manifest's time of that sample, ``digest`` the manifest's
    ``export_digest`` (None: the cache was not written by ``vdbflow export`` and
    only the time is compared).  A file without a stored time is accepted (other
    writers need not store one); a file without a digest where the manifest
    has one is refused.

    Raises
    ------
    SequenceError
        Naming the file, what it holds and what the manifest says.
    """
    stored = metadata.get(TIME_KEY)
    if stored is not None:
        try:
            t = float(stored)
        except (TypeError, ValueError):
            raise SequenceError(f"{path}: its {TIME_KEY} metadata {stored!r} is not a time") from None
        if not (math.isfinite(t) and abs(t - time) <= 1e-9 * max(1.0, abs(time))):
            raise SequenceError(
                f"{path}: the file holds the velocity of time {t!r} s, but the manifest "
                f"puts it at {time!r} s (a file from another time or another cache; "
                "re-export it)"
            )
    if digest is not None:
        got = metadata.get(DIGEST_KEY)
        if got is None or str(got) != digest:
            held = "no export digest" if got is None else f"export digest {str(got)!r}"
            raise SequenceError(
                f"{path}: the file holds {held}, but the manifest says {digest!r} "
                "(it was written by another export, with other settings or input; "
                "re-export the cache)"
            )

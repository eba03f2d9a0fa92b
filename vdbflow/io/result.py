"""The ``.npz`` result file that ``vdbflow advect`` writes, and the value it holds.

This module owns

* :class:`AdvectResult` -- the key-frame strokes lifted into 3D, the
  trajectories of the points carried for them (dense samples along each
  carried stroke, or its control points, and the anchor of each emitted
  stroke), the strokes' refit curves at every sample (a
  :class:`~vdbflow.core.curves.CurveTrack`), and the camera;
* :func:`save_result` / :func:`load_result` -- the documented ``.npz`` file
  (schema ``vdbflow.result`` version 3, versions 1 and 2 still read; see
  ``docs/strokes.md``), plain arrays only, readable with
  ``numpy.load(path, allow_pickle=False)``.

It needs only value types (``core``) and the motion cache's files (``io``), so every layer above can
read and write results; :func:`vdbflow.app.advect.advect_keyframe` makes them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from ..core.arrays import write_npz
from ..core.camera import CameraTrack
from ..core.curves import CurveTrack
from ..core.errors import ResultFileError, SequenceError, StrokeError
from ..core.files import replacing
from ..core.strokes import Stroke, StrokeStyle, strokes_over_time

__all__ = ["AdvectResult", "anchor_columns", "save_result", "load_result", "RESULT_SCHEMA", "RESULT_VERSION"]

RESULT_SCHEMA = "vdbflow.result"
RESULT_VERSION = 3


def anchor_columns(strokes, n_samples: int) -> np.ndarray:
    """Per stroke, the column of the carried points that holds its anchor if it is emitted, else -1.

    The emitted strokes' anchors follow the ``n_samples`` samples, in stroke order: the layout of
    :attr:`AdvectResult.emit_anchors` (and of the points :func:`vdbflow.app.advect.advect_keyframe`
    carries).

    Parameters
    ----------
    strokes : sequence of Stroke
    n_samples : int
        The samples (or control points) carried before the anchors.

    Returns
    -------
    ndarray of shape (M,) int64
    """
    emitted = np.array([s.emission is not None for s in strokes], bool)
    return np.where(emitted, n_samples + np.cumsum(emitted, dtype=np.int64) - 1, -1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class AdvectResult:
    """Strokes carried through a motion field (frozen).

    Attributes
    ----------
    strokes : tuple of Stroke
        The key-frame strokes in world space (control points at ``key_time``).
    times : ndarray of shape (S,)
        Seconds, increasing.
    xyz_ws : ndarray of shape (S, N, 3)
        Positions of the carried points, the strokes' points concatenated in
        order: their dense samples (``sample_counts`` per stroke, at the
        material parameters ``sample_params``), or, when ``sample_params`` is
        None, their control points (``N`` = the total control point count).
    inside : ndarray of shape (S, N) bool
        Whether each point saw an active voxel at that time.
    camera : CameraTrack
    fps : float
    key_time : float
    image_size : tuple of 2 float
        ``(width, height)`` of the key-frame canvas.
    space : {"world", "pixels"}
        "pixels" for the 2D motion-vector path.
    cache : str
        The motion cache folder it was advected through ("" if unknown).
    key_gap : (float, float) or None
        Two-key results: the largest distance between key A advected forward
        and key B advected backward (world units) and its time; not saved.
    sample_params : ndarray of shape (N,) or None
        Each sample's parameter on its stroke (None: the points are control points).
    sample_counts : ndarray of shape (M,) or None
        Samples per stroke.
    curves : CurveTrack or None
        The strokes' refit curves at every sample (:mod:`vdbflow.draw.refit`); None:
        the curves are the key strokes with the carried control points.
    refit : dict
        The settings the curves were made with (``samples``, ``sample_spacing_px``,
        ``smoothing``, ``coherence``, ``dynamic_points``, ...).
    emit_anchors : ndarray of shape (M,) int64 or None
        Per stroke, the index in ``xyz_ws``'s second axis of its anchor's trajectory if it is
        emitted (``strokes[m].emission`` set, with its duration), else -1; the anchors follow
        all the samples (:func:`anchor_columns`).  Emitted strokes have no samples
        (``sample_counts`` 0).  None: no stroke is emitted.  Derived from the strokes when not
        given; given (a file's), it must be that.
    emit_notes : tuple of str
        Per stroke, how it came to be emitted and its duration chosen ("" for a carried one).
    emit_trail_seconds : ndarray of shape (S, M) or None
        Per sample and stroke, the emitted trail's duration there (seconds; NaN for a carried stroke):
        the key frame's ``data-trail`` throughout, or the default that follows the emitter.  None: no
        stroke emitted, or a file from before it (then ``emission.trail`` throughout).
    stage : str
        The USD stage it was advected with (``vdbflow advect --stage``, an absolute path; "" if none):
        what ``render --occlude`` and ``view --occlude`` hide strokes behind by default.
    """

    strokes: tuple
    times: np.ndarray
    xyz_ws: np.ndarray
    inside: np.ndarray
    camera: CameraTrack
    fps: float
    key_time: float
    image_size: tuple
    space: str = "world"
    cache: str = ""
    key_gap: tuple | None = None
    sample_params: np.ndarray | None = None
    sample_counts: np.ndarray | None = None
    curves: CurveTrack | None = None
    refit: dict = dataclasses.field(default_factory=dict)
    emit_anchors: np.ndarray | None = None
    emit_notes: tuple = ()
    emit_trail_seconds: np.ndarray | None = None
    stage: str = ""

    def __post_init__(self) -> None:
        n = sum(s.count for s in self.strokes)
        emitted = np.array([s.emission is not None for s in self.strokes], bool)
        if self.sample_params is not None:
            sp = np.asarray(self.sample_params, dtype=np.float64).reshape(-1)
            sc = np.asarray(self.sample_counts, dtype=np.int64).reshape(-1)
            if (
                sc.shape != (len(self.strokes),)
                or np.any(sc[~emitted] < 2)
                or np.any(sc[emitted] != 0)
                or sc.sum() != len(sp)
            ):
                raise SequenceError(
                    f"{len(sp)} sample parameters do not match the sample counts {sc.tolist()} "
                    f"of {len(self.strokes)} strokes ({int(emitted.sum())} emitted, which have none)"
                )
            for k, v in (("sample_params", sp), ("sample_counts", sc)):
                v.setflags(write=False)
                object.__setattr__(self, k, v)
            n = len(sp)
        if emitted.any() or self.emit_anchors is not None:
            want = anchor_columns(self.strokes, n)
            ea = want if self.emit_anchors is None else np.asarray(self.emit_anchors, dtype=np.int64).reshape(-1)
            if ea.shape != want.shape or np.any(ea != want):
                raise SequenceError(
                    f"emitted strokes have their anchors after the {n} samples (or control points), "
                    f"got anchors {ea.tolist()} for {emitted.tolist()}"
                )
            if emitted.any() and self.curves is None:
                raise SequenceError("emitted strokes need their curves (each made from its anchor's trail)")
            ea.setflags(write=False)
            object.__setattr__(self, "emit_anchors", ea if emitted.any() else None)
            n += int(emitted.sum())
        notes = tuple(str(x) for x in self.emit_notes) or ("",) * len(self.strokes)
        if len(notes) != len(self.strokes):
            raise SequenceError(f"{len(notes)} emit notes for {len(self.strokes)} strokes")
        object.__setattr__(self, "emit_notes", notes)
        if self.emit_trail_seconds is not None:
            ts = np.array(self.emit_trail_seconds, dtype=np.float64)
            if ts.shape != (len(np.reshape(self.times, -1)), len(self.strokes)) or self.emit_anchors is None:
                raise SequenceError(
                    f"the trails' durations are {ts.shape}, the result has {len(np.reshape(self.times, -1))} "
                    f"times x {len(self.strokes)} strokes{'' if self.emit_anchors is not None else ' and none emitted'}"
                )
            ts.setflags(write=False)
            object.__setattr__(self, "emit_trail_seconds", ts)
        if self.curves is not None:
            c = self.curves
            if c.shape != (len(np.reshape(self.times, -1)), len(self.strokes)) or c.degrees.tolist() != [
                s.degree for s in self.strokes
            ]:
                raise SequenceError(
                    f"the refit curves are {c.shape[0]} times x {c.shape[1]} strokes of degrees "
                    f"{c.degrees.tolist()}, the result has {len(np.reshape(self.times, -1))} x "
                    f"{len(self.strokes)} of {[s.degree for s in self.strokes]}"
                )
        object.__setattr__(self, "refit", dict(self.refit))
        t = np.asarray(self.times, dtype=np.float64).reshape(-1)
        x = np.asarray(self.xyz_ws, dtype=np.float64)
        ins = np.asarray(self.inside, dtype=bool)
        if x.shape != (len(t), n, 3) or ins.shape != (len(t), n):
            raise SequenceError(
                f"result arrays have shapes {x.shape} / {ins.shape}, expected ({len(t)}, {n}, 3) / ({len(t)}, {n})"
            )
        if len(t) == 0 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise SequenceError("result times must be finite and increasing")
        if not (math.isfinite(float(self.fps)) and float(self.fps) > 0):
            raise SequenceError(f"result fps must be a positive number, got {self.fps!r}")
        if not np.isfinite(x).all():
            i = np.argwhere(~np.isfinite(x))[0]
            raise SequenceError(f"result positions are not finite (xyz_ws[{i[0]}, {i[1]}] = {x[i[0], i[1]].tolist()})")
        cam = self.camera if isinstance(self.camera, CameraTrack) else CameraTrack([self.key_time], (self.camera,))
        for k, v in (("times", t), ("xyz_ws", x), ("inside", ins)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)
        object.__setattr__(self, "strokes", tuple(self.strokes))
        object.__setattr__(self, "camera", cam)

    def points_carried(self) -> str:
        """What ``xyz_ws`` carries, in words: ``"N control points"``, ``"N samples"``, and
        ``" and E anchors"`` (the emitted strokes') after either."""
        n = self.xyz_ws.shape[1]
        e = 0 if self.emit_anchors is None else int((self.emit_anchors >= 0).sum())
        what = "control points" if self.sample_params is None else "samples"
        return f"{n - e} {what}" + (f" and {e} anchor{'s' * (e != 1)}" if e else "")

    @property
    def frames(self) -> np.ndarray:
        """Frame numbers of the samples, ``times * fps`` (S,)."""
        return self.times * self.fps

    def strokes_at(self, i: int) -> list[Stroke]:
        """The strokes at sample ``i``: the refit curves, else the key strokes on the carried control points."""
        if self.curves is not None:
            return self.curves.strokes_at(i, self.strokes)
        return strokes_over_time(self.strokes, self.xyz_ws[i : i + 1])[0]

    def stage_metrics(self, cache=None) -> tuple[float, str]:
        """``(meters_per_unit, up_axis)`` of the scene: those of the motion cache's manifest (``cache`` or
        :attr:`cache`); ``(1.0, "Y")`` when the result records no cache or it cannot be read."""
        from .manifest import read_manifest

        folder = cache or self.cache
        if folder:
            try:
                man = read_manifest(folder, check_files=False)
            except SequenceError:
                pass
            else:
                return man.meters_per_unit, man.up_axis
        return 1.0, "Y"

    def occluders(self, cache=None):
        """``time -> SparseGrid``: the motion field nearest each time (for
        :func:`vdbflow.app.render.render_frames`' ``occluders``), from ``cache`` or :attr:`cache`."""
        from .manifest import read_manifest
        from .vdb import read_grid

        folder = cache or self.cache
        if not folder:
            raise SequenceError("this result does not record its motion cache; name it (--cache)")
        man = read_manifest(folder)
        memo: dict = {}

        def at(time):
            s = man.nearest(time)
            g = memo.get(s.file)
            if g is None:  # one grid kept (thread-safe: a worker may run tasks on several threads)
                g = read_grid(s.path, man.grid)
                memo.clear()
                memo[s.file] = g
            return g

        return at

    def frame_list(self, *, every_sample: bool = False, frames=None) -> list:
        """``(frame, time, strokes)`` for :func:`vdbflow.app.render.render_frames`: whole frames only
        (unless ``every_sample``), optionally restricted to ``frames`` = (first, last)."""
        f = self.frames
        keep = np.ones(len(f), bool) if every_sample else np.abs(f - np.round(f)) < 1e-6
        if frames is not None:
            keep &= (f >= frames[0] - 1e-6) & (f <= frames[1] + 1e-6)
        out = []
        for i in np.nonzero(keep)[0]:
            fr = float(np.round(f[i])) if abs(f[i] - round(f[i])) < 1e-6 else float(f[i])
            out.append((fr, float(self.times[i]), self.strokes_at(int(i))))
        return out


# -- the file ----------------------------------------------------------------------------------


def save_result(path, result: AdvectResult) -> None:
    """Write ``result`` as an ``.npz`` (temporary name, then rename); see ``docs/strokes.md``."""
    p = os.fspath(path)
    ss = result.strokes
    styles = [s.style for s in ss]
    cam = result.camera.to_arrays()
    nan3 = [math.nan] * 3
    arrays = {
        "schema": np.array(RESULT_SCHEMA),
        "version": np.array(RESULT_VERSION, np.int64),
        "space": np.array(result.space),
        "fps": np.array(result.fps, np.float64),
        "key_time": np.array(result.key_time, np.float64),
        "image_size": np.array(result.image_size, np.float64),
        "times": result.times,
        # dense samples are kept for refitting, not for drawing (the curves are): float32 halves the file
        "xyz_ws": result.xyz_ws if result.sample_params is None else result.xyz_ws.astype(np.float32),
        "inside": result.inside,
        "stroke_names": np.array([s.name for s in ss], dtype=str),
        "stroke_counts": np.array([s.count for s in ss], np.int64),
        "stroke_degrees": np.array([s.degree for s in ss], np.int64),
        "stroke_closed": np.array([s.closed for s in ss], bool),
        "weights": np.concatenate([s.weights for s in ss]),
        "knots": np.concatenate([s.knots for s in ss]),
        "key_points": np.concatenate([s.points for s in ss]),
        "style_color": np.array([st.color for st in styles], np.float64).reshape(-1, 3),
        "style_opacity": np.array([st.opacity for st in styles], np.float64),
        "style_width": np.array([st.width for st in styles], np.float64),
        "style_fill": np.array([st.fill if st.fill is not None else nan3 for st in styles], np.float64).reshape(-1, 3),
        "style_fill_opacity": np.array([st.fill_opacity for st in styles], np.float64),
        "style_canvas_width": np.array(
            [st.canvas_width if st.canvas_width is not None else math.nan for st in styles], np.float64
        ),
        "style_width_depth": np.array(
            [st.width_depth if st.width_depth is not None else math.nan for st in styles], np.float64
        ),
        "camera_times": cam["times"],
        "camera_matrices": cam["matrices"],
        "camera_lens": cam["lens"],
        "camera_projection": np.array(cam["projection"]),
        "cache": np.array(result.cache),
        "stage": np.array(result.stage),
        "refit_settings": np.array(json.dumps(result.refit, sort_keys=True)),
    }
    if any(st.profile is not None for st in styles):  # width and opacity along strokes: (u, w, o) nodes
        prof = [np.asarray(st.profile if st.profile is not None else [], np.float64).reshape(-1, 3) for st in styles]
        arrays["style_profile"] = np.concatenate(prof)
        arrays["style_profile_counts"] = np.array([len(q) for q in prof], np.int64)
    if any(st.color_profile is not None for st in styles):  # colour along strokes: (u, r, g, b) nodes
        cp = [np.asarray(st.color_profile or [], np.float64).reshape(-1, 4) for st in styles]
        arrays["style_color_profile"] = np.concatenate(cp)
        arrays["style_color_profile_counts"] = np.array([len(q) for q in cp], np.int64)
    if result.sample_params is not None:
        arrays["sample_params"] = result.sample_params
        arrays["sample_counts"] = result.sample_counts
    c = result.curves
    if c is not None:
        arrays.update(curve_counts=c.counts, curve_points=c.points, curve_weights=c.weights, curve_knots=c.knots)
    if result.emit_anchors is not None:
        es = [s.emission for s in ss]
        arrays.update(
            emit_end=np.array([e.end if e else "" for e in es], dtype=str),
            emit_trail=np.array([e.trail if e and e.trail is not None else math.nan for e in es], np.float64),
            emit_air=np.array([e.air if e else "" for e in es], dtype=str),
            emit_anchors=result.emit_anchors,
            emit_notes=np.array(result.emit_notes, dtype=str),
        )
        if result.emit_trail_seconds is not None:
            arrays["emit_trail_seconds"] = result.emit_trail_seconds
    try:
        with replacing(p, suffix=".npz") as tmp:
            write_npz(tmp, arrays)
    except OSError as exc:
        raise ResultFileError(f"{p}: cannot write the result ({exc})") from None


def _style_nodes(p: str, d, key: str, columns: int, m: int) -> list:
    """Every stroke's style nodes stored as ``key`` (concatenated rows of ``columns``) and
    ``key + "_counts"``, or None for a stroke without (and for all when the file has none)."""
    if key not in d:
        return [None] * m
    counts = d[key + "_counts"].astype(np.int64)
    nodes = d[key].astype(np.float64).reshape(-1, columns)
    if len(counts) != m or np.any(counts < 0) or counts.sum() != len(nodes):
        raise ResultFileError(f"{p}: {key.replace('_', ' ')} arrays do not add up")
    at = np.concatenate([[0], np.cumsum(counts)])
    return [nodes[at[i] : at[i + 1]] if counts[i] else None for i in range(m)]


def load_result(path) -> AdvectResult:
    """Read a result written by :func:`save_result` (no pickles are ever loaded)."""
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise ResultFileError(f"{p}: no such result file")
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise ResultFileError(f"{p}: not a readable .npz result ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise ResultFileError(f"{p}: not a readable .npz result ({type(exc).__name__}: {exc})") from None
    schema = np.asarray(d.get("schema", ""))
    if schema.shape != () or str(schema) != RESULT_SCHEMA:
        raise ResultFileError(f"{p}: not a {RESULT_SCHEMA!r} file")
    try:
        ver = int(np.asarray(d.get("version", 0)).item())
    except (TypeError, ValueError):
        raise ResultFileError(f"{p}: the result version is not one integer") from None
    if ver < 1 or ver > RESULT_VERSION:
        raise ResultFileError(f"{p}: result version {ver} is not one this vdbflow reads ({RESULT_VERSION})")
    need = [
        "times",
        "xyz_ws",
        "inside",
        "stroke_names",
        "stroke_counts",
        "stroke_degrees",
        "stroke_closed",
        "weights",
        "knots",
        "key_points",
        "style_color",
        "style_opacity",
        "style_width",
        "style_fill",
        "style_fill_opacity",
        "style_canvas_width",
        "camera_times",
        "camera_matrices",
        "camera_lens",
        "camera_projection",
        "fps",
        "key_time",
        "image_size",
        "space",
    ]
    missing = [k for k in need if k not in d]
    if missing:
        raise ResultFileError(f"{p}: missing arrays {missing}")
    try:
        counts = d["stroke_counts"].astype(np.int64)
        degrees = d["stroke_degrees"].astype(np.int64)
        m = len(counts)
        if (
            np.any(counts < 1)
            or len(d["key_points"]) != counts.sum()
            or len(d["weights"]) != counts.sum()
            or len(d["knots"]) != int((counts + degrees + 1).sum())
        ):
            raise ResultFileError(f"{p}: stroke arrays do not add up")
        pc = np.concatenate([[0], np.cumsum(counts)])
        kc = np.concatenate([[0], np.cumsum(counts + degrees + 1)])
        strokes = []
        profiles = _style_nodes(p, d, "style_profile", 3, m)
        color_profiles = _style_nodes(p, d, "style_color_profile", 4, m)
        for i in range(m):
            fill = d["style_fill"][i]
            cw = float(d["style_canvas_width"][i])
            wd = float(d["style_width_depth"][i]) if "style_width_depth" in d else math.nan
            st = StrokeStyle(
                color=tuple(d["style_color"][i]),
                opacity=float(d["style_opacity"][i]),
                width=float(d["style_width"][i]),
                fill=None if np.isnan(fill).any() else tuple(fill),
                fill_opacity=float(d["style_fill_opacity"][i]),
                canvas_width=None if math.isnan(cw) else cw,
                width_depth=None if math.isnan(wd) else wd,
                profile=profiles[i],
                color_profile=color_profiles[i],
            )
            strokes.append(
                Stroke(
                    d["key_points"][pc[i] : pc[i + 1]],
                    weights=d["weights"][pc[i] : pc[i + 1]],
                    degree=int(degrees[i]),
                    knots=d["knots"][kc[i] : kc[i + 1]],
                    closed=bool(d["stroke_closed"][i]),
                    style=st,
                    name=str(d["stroke_names"][i]),
                )
            )
        cam = CameraTrack.from_arrays(
            d["camera_times"], d["camera_matrices"], d["camera_lens"], str(d["camera_projection"])
        )
        extra = _load_v2(p, d, degrees) if ver >= 2 else {}
        if ver >= 3:
            strokes, more = _load_v3(p, d, strokes)
            extra.update(more)
        return AdvectResult(
            tuple(strokes),
            d["times"],
            d["xyz_ws"],
            d["inside"],
            cam,
            float(d["fps"]),
            float(d["key_time"]),
            tuple(float(x) for x in d["image_size"]),
            str(d["space"]),
            str(d["cache"]) if "cache" in d else "",
            **extra,
            stage=str(d["stage"]) if "stage" in d else "",
        )
    except (StrokeError, SequenceError) as exc:
        if str(exc).startswith(p):
            raise
        raise type(exc)(f"{p}: {exc}") from None
    except Exception as exc:
        from ..core.errors import VdbflowError

        if isinstance(exc, VdbflowError):
            raise ResultFileError(f"{p}: {exc}") from None
        raise ResultFileError(f"{p}: inconsistent result arrays ({type(exc).__name__}: {exc})") from None


def _load_v3(p, d, strokes) -> tuple[list, dict]:
    """Version 3's emitted strokes (optional: all of ``emit_*`` or none)."""
    from ..core.strokes import Emission

    names = ("emit_end", "emit_trail", "emit_air", "emit_anchors", "emit_notes")
    have = [k for k in names if k in d]
    if not have:
        return strokes, {}
    if len(have) != len(names):
        raise ResultFileError(f"{p}: emitted strokes need all of {list(names)}, found {have}")
    m = len(strokes)
    if any(d[k].shape != (m,) for k in names):
        raise ResultFileError(f"{p}: the emit_* arrays must have one entry per stroke ({m})")
    out = []
    for i, s in enumerate(strokes):
        end = str(d["emit_end"][i])
        if not end:
            out.append(s)
            continue
        tr = float(d["emit_trail"][i])
        out.append(s.replace(emission=Emission(end, None if math.isnan(tr) else tr, str(d["emit_air"][i]))))
    extra = {
        "emit_anchors": d["emit_anchors"].astype(np.int64),
        "emit_notes": tuple(str(x) for x in d["emit_notes"]),
    }
    if "emit_trail_seconds" in d:  # optional: files before the duration followed the emitter lack it
        extra["emit_trail_seconds"] = np.asarray(d["emit_trail_seconds"], dtype=np.float64)
    return out, extra


def _load_v2(p, d, degrees) -> dict:
    """Version 2's arrays: samples, refit curves and settings (each optional)."""
    out: dict = {}
    try:
        settings = json.loads(str(d.get("refit_settings", "{}")))
    except ValueError as exc:
        raise ResultFileError(f"{p}: refit_settings is not JSON ({exc})") from None
    if not isinstance(settings, dict):
        raise ResultFileError(f"{p}: refit_settings must be a JSON object")
    out["refit"] = settings
    if ("sample_params" in d) != ("sample_counts" in d):
        raise ResultFileError(f"{p}: sample_params and sample_counts come together")
    if "sample_params" in d:
        out["sample_params"] = d["sample_params"].astype(np.float64)
        out["sample_counts"] = d["sample_counts"].astype(np.int64)
    names = ("curve_counts", "curve_points", "curve_weights", "curve_knots")
    have = [k for k in names if k in d]
    if have and len(have) != len(names):
        raise ResultFileError(f"{p}: refit curves need all of {list(names)}, found {have}")
    if have:
        try:
            c = CurveTrack(
                d["curve_counts"].astype(np.int64), degrees, d["curve_points"], d["curve_weights"], d["curve_knots"]
            )
        except StrokeError as exc:
            raise ResultFileError(f"{p}: {exc}") from None
        first = c._ko[:-1]
        steps = np.diff(c.knots)
        steps[first[1:] - 1] = 0.0  # the step from one curve's last knot to the next curve's first
        if not (
            np.all(np.isfinite(c.points))
            and np.all(np.isfinite(c.knots))
            and np.all(np.isfinite(c.weights))
            and np.all(c.weights > 0)
            and np.all(steps >= 0)
        ):
            raise ResultFileError(
                f"{p}: the refit curves hold non-finite values, non-positive weights or decreasing knots"
            )
        out["curves"] = c
    return out

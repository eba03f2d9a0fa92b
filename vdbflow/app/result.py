"""Advecting a key frame, and the ``.npz`` result file that ``vdbflow advect`` writes.

This module owns

* :class:`AdvectResult` -- the key-frame strokes lifted into 3D, the
  trajectories of the points carried for them (dense samples along each
  carried stroke, or its control points, and the anchor of each emitted
  stroke), the strokes' refit curves at every sample, and the camera;
* :func:`advect_keyframe` -- key frame + motion cache + camera -> result
  (lift at the key frame, sample the lifted curves, advect forward to the
  last frame and backward to the first with the advection engine, refit the
  curves with :mod:`vdbflow.draw.refit`);
* :func:`save_result` / :func:`load_result` -- the documented ``.npz`` file
  (schema ``vdbflow.result`` version 3, versions 1 and 2 still read; see
  ``docs/strokes.md``), plain arrays only, readable with
  ``numpy.load(path, allow_pickle=False)``.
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
from ..core.files import replacing
from ..core.errors import ResultFileError, SequenceError, StrokeError
from ..core.strokes import Stroke, StrokeStyle
from ..draw.refit import DEFAULTS as REFIT_DEFAULTS
from ..draw.refit import CurveTrack
from ..draw.lift import SNAP_TOLERANCE

__all__ = ["AdvectResult", "advect_keyframe", "save_result", "load_result", "RESULT_SCHEMA", "RESULT_VERSION"]

RESULT_SCHEMA = "vdbflow.result"
RESULT_VERSION = 3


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
        all the samples.  Emitted strokes have no samples (``sample_counts`` 0).  None: no
        stroke is emitted.
    emit_notes : tuple of str
        Per stroke, how it came to be emitted and its duration chosen ("" for a carried one).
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
            ea = np.asarray(self.emit_anchors if self.emit_anchors is not None else [], dtype=np.int64).reshape(-1)
            want = n + np.cumsum(emitted) - 1
            if self.sample_params is None or ea.shape != emitted.shape or np.any(ea != np.where(emitted, want, -1)):
                raise SequenceError(
                    f"emitted strokes need dense samples and their anchors after the {n} samples, "
                    f"got anchors {ea.tolist()} for {emitted.tolist()}"
                )
            ea.setflags(write=False)
            object.__setattr__(self, "emit_anchors", ea if emitted.any() else None)
            n += int(emitted.sum())
        notes = tuple(str(x) for x in self.emit_notes) or ("",) * len(self.strokes)
        if len(notes) != len(self.strokes):
            raise SequenceError(f"{len(notes)} emit notes for {len(self.strokes)} strokes")
        object.__setattr__(self, "emit_notes", notes)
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

    @property
    def frames(self) -> np.ndarray:
        """Frame numbers of the samples, ``times * fps`` (S,)."""
        return self.times * self.fps

    def strokes_at(self, i: int) -> list[Stroke]:
        """The strokes at sample ``i``: the refit curves, else the key strokes on the carried control points."""
        if self.curves is not None:
            return self.curves.strokes_at(i, self.strokes)
        from ..draw.render import strokes_over_time

        return strokes_over_time(self.strokes, self.xyz_ws[i : i + 1])[0]

    def occluders(self, cache=None):
        """``time -> SparseGrid``: the motion field nearest each time (for
        :func:`vdbflow.app.render.render_frames`' ``occluders``), from ``cache`` or :attr:`cache`."""
        from ..io.manifest import read_manifest
        from ..io.vdb import read_grid

        folder = cache or self.cache
        if not folder:
            raise SequenceError("this result does not record its motion cache; name it (--cache)")
        man = read_manifest(folder)
        memo: dict = {}

        def at(time):
            s = _nearest_sample(man, time)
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


# -- the advection step ------------------------------------------------------------------------


def _nearest_sample(manifest, time):
    ts = manifest.times
    i = int(np.argmin(np.abs(ts - time)))
    return manifest.samples[i]


def advect_keyframe(
    cache,
    keyframe,
    camera=None,
    *,
    key_frame: float | None = None,
    frames: tuple | None = None,
    order: int = 4,
    steps_per_substep: int = 1,
    window=None,
    method: str = "active",
    depth=None,
    fallback_depth=None,
    time_interpolation: str = "linear",
    inset_voxels: float = 0.0,
    key_b=None,
    key_b_frame: float | None = None,
    blend: str = "smoothstep",
    perspective_widths: bool = False,
    window_from: float | None = None,
    frame="camera",
    outside: str | None = None,
    advect=None,
    samples: str = "dense",
    sample_spacing_px: float = REFIT_DEFAULTS["sample_spacing_px"],
    smoothing: float = REFIT_DEFAULTS["smoothing"],
    coherence: float = REFIT_DEFAULTS["coherence"],
    dynamic_points: bool = REFIT_DEFAULTS["dynamic_points"],
    snap: float = SNAP_TOLERANCE,
    emit: str = "attr",
) -> AdvectResult:
    """Lift a key frame's strokes and carry them through a motion cache.

    Parameters
    ----------
    cache : MotionSequence or path
        The motion cache, opened (:meth:`vdbflow.MotionSequence.open`, which keeps its
        ``motion.json``) or its folder (opened here).
    keyframe : path, KeyFrame or sequence of Stroke2D
    camera : Camera, CameraTrack or None
        None only for a 2D (motion-vector) cache, whose pixel camera is implied.
    key_frame : float or None
        The frame the drawing belongs to (default: the drawing's own
        ``data-frame``, else the cache's first frame).
    frames : (float, float) or None
        First and last frame to advect to (default: the cache's range).
    order, steps_per_substep, window, method, time_interpolation
        Passed to :func:`vdbflow.advect_sequence`.
    depth, fallback_depth
        Passed to :func:`vdbflow.draw.lift.lift_strokes`.
    inset_voxels : float
        Lift field hits this many voxel edges into the field (``inset`` of
        :func:`vdbflow.draw.lift.lift_strokes`).
    window_from : float or None
        Frame from which the history window is pre-rolled before the key frame
        (forward pass only; see ``window_from`` of :func:`vdbflow.advect_sequence`).
    key_b : path, KeyFrame, sequence of Stroke2D or None
        A second key drawing, later in time, with the same strokes (same
        order and control point counts): the result is then the two-key
        in-betweening of :func:`vdbflow.inbetween` from key A to key B, which
        follows the 3D motion and equals each key at its time.  Both keys are
        lifted with the drawn weights (``preserve_projection=False``) so that
        one set of weights serves every in-between.
    key_b_frame : float or None
        Key B's frame (default: its ``data-frame``).
    blend : {"smoothstep", "smootherstep", "linear"}
        The in-betweening weight.
    perspective_widths : bool
        Strokes thin out with distance (``perspective_widths`` of
        :func:`vdbflow.draw.lift.lift_strokes`).
    frame : "camera", "world", Frame, CameraTrack or callable
        The reference frame the strokes are advected in (see
        ``docs/reference-frames.md``).  ``"camera"`` (the default, the thesis's
        way) is ``camera``'s own frame when it moves, else the world; ``"world"``
        integrates world motion.  A 2D (motion-vector) cache is always advected
        in its image plane.  Lifting, occlusion and rendering use world positions
        whatever the frame.
    outside : {"frame", "world"} or None
        Where a point finds no velocity it rides with the frame (default) or stays
        put in the world (see :func:`vdbflow.advect_sequence`).
    advect : callable or None
        What carries the points, with :func:`vdbflow.advect_sequence`'s
        signature (default: that function, in this process).
        :mod:`vdbflow.app.distributed` passes one that runs point chunks as
        Dask tasks (with two keys, both passes).
    samples : {"dense", "control"}
        ``dense``: carry each stroke as samples along its lifted curve (about one
        per ``sample_spacing_px`` of key-frame length, at least 4 per control
        point) and refit its NURBS curve at every output sample
        (:func:`vdbflow.draw.refit.refit_stroke`); ``control``: carry only the
        control points (version-1 behaviour).
    sample_spacing_px : float
        Key-frame pixels between samples.
    smoothing, coherence, dynamic_points
        The refit's settings (see :func:`vdbflow.draw.refit.refit_stroke`; 0 turns
        smoothing or coherence off).
    snap : float
        A lifted control point where the field it is carried through has no data
        at the key (the history window pre-rolled from ``window_from``, else the
        key's own grid) moves along its ray to the nearest depth that has, by at
        most this fraction of its depth (``snap`` of
        :func:`vdbflow.draw.lift.lift_strokes`; 0 turns it off).
    emit : {"attr", "auto", "none"}
        Which strokes are emitted (trails drawn from their anchor's path, see
        ``docs/strokes.md``): ``attr`` those the key frame marks (``data-emit``), ``auto``
        also every unmarked open stroke with exactly one end on the carrying field at the key
        and most of the rest off it (:func:`vdbflow.app.emitting.choose_emissions`; the
        result's ``emit_notes`` say why), ``none`` none (every stroke carried).  Emitted
        strokes need ``samples="dense"`` and a single key.

    Returns
    -------
    AdvectResult
    """
    from ..io.keyframes import KeyFrame, read_keyframe
    from ..draw.lift import lift_strokes
    from ..core.strokes import Stroke2D

    seq = open_cache(cache)
    man = seq.manifest
    if isinstance(depth, (str, os.PathLike)):  # a depth EXR: the drawing layer takes arrays
        from ..adapters.oiio import read_depth_exr

        depth = read_depth_exr(depth)

    def as_keyframe(k):
        if isinstance(k, KeyFrame):
            return k
        if isinstance(k, (str, os.PathLike)):
            return read_keyframe(k)
        ss = tuple(k)
        if not ss or not all(isinstance(s, Stroke2D) for s in ss):
            raise StrokeError("advect_keyframe needs a key-frame path, a KeyFrame or Stroke2D objects")
        return KeyFrame(ss, ss[0].canvas[0], ss[0].canvas[1])

    kf = as_keyframe(keyframe)
    from .emitting import EMIT_CHOICES, anchors, choose_emissions

    if emit not in EMIT_CHOICES:
        raise StrokeError(f"emit must be one of {', '.join(EMIT_CHOICES)}, got {emit!r}")
    marked = emit == "attr" and any(s.emission is not None for s in kf.strokes)
    if (marked or emit == "auto") and (key_b is not None or samples != "dense"):
        raise StrokeError(
            f"emitted strokes need samples='dense' and a single key (two-key in-betweening and control points "
            f"carry every stroke): use emit='none' (--emit none){' or remove data-emit' if marked else ''}"
        )
    space = man.extra.get("space", "world") if isinstance(man.extra, dict) else "world"
    fr = advection_frame(frame, camera, space)
    settings = _refit_settings(samples, sample_spacing_px, smoothing, coherence, dynamic_points)
    # how the points are carried: the options advect_sequence and inbetween share
    integration = dict(
        order=order,
        steps_per_substep=steps_per_substep,
        time_interpolation=time_interpolation,
        window=window,
        method=method,
        frame=fr,
        outside=outside,
    )
    if key_b is not None:
        if frames is not None or window_from is not None:
            raise SequenceError(
                "two-key in-betweening runs from key A's frame to key B's: it takes neither "
                "frames nor window_from (advect each key on its own for other spans)"
            )
        return _advect_two_keys(
            seq,
            kf,
            as_keyframe(key_b),
            camera,
            key_frame,
            key_b_frame,
            integration=integration,
            depth=depth,
            fallback_depth=fallback_depth,
            inset_voxels=inset_voxels,
            blend=blend,
            perspective_widths=perspective_widths,
            settings=settings,
            advect=advect,
        )
    fps = man.fps
    f0, f1 = (man.frames[0], man.frames[1] + (man.substeps - 1) / man.substeps) if frames is None else frames
    kfr = key_frame if key_frame is not None else (kf.frame if kf.frame is not None else man.frames[0])
    t_key, t0, t1 = kfr / fps, f0 / fps, f1 / fps
    ts = man.times
    eps = 1e-9
    if not (ts[0] - eps <= t0 <= t_key <= t1 <= ts[-1] + eps):
        raise SequenceError(
            f"{man.cache_dir}: frames {f0}..{f1} with the key frame {kfr} do not fit in the "
            f"cache's frames {man.frames[0]}..{man.frames[1]}"
        )
    strokes2d = list(kf.strokes)
    if space == "pixels":
        strokes2d, camera, image_size = _on_the_image_plane(kf, man)
        field = None
    else:
        if camera is None:
            raise StrokeError("advecting a 3D motion cache needs a camera")
        from ..io.vdb import read_grid

        s = _nearest_sample(man, t_key)
        field = read_grid(s.path, man.grid)
        image_size = (kf.width, kf.height)
    wf = None if window_from is None else window_from / fps
    from ..field.sequence import advect_sequence, start_window

    # the history window pre-rolled up to the key, merged once: the lift snaps onto its active
    # voxels, and the forward pass (in this process) starts with it
    world_support = field is not None and snap > 0 and getattr(window, "anchor", "world") == "world"
    hand_on = advect is None and t1 > t_key + _KEY_EPS
    start = None
    if window is not None and wf is not None and (world_support or hand_on):
        start = start_window(seq, t_key, window=window, window_from=wf, frame=fr)
    support = None
    if field is not None and snap > 0:
        support = start.grid if (world_support and start is not None) else field
    lifted = lift_strokes(
        strokes2d,
        camera,
        t_key,
        field=field,
        depth=depth,
        fallback_depth=fallback_depth,
        inset=float(inset_voxels) * man.voxel_size,
        perspective_widths=perspective_widths and space != "pixels",
        support=support,
        snap=snap,
    )
    lifted, picks = choose_emissions(lifted, emit, support=support if support is not None else field)
    xyz0, params, counts = _carried_points(kf.strokes, lifted, settings)
    n_samples = len(xyz0)
    anchor0 = anchors(lifted)  # the emitted strokes' anchors: points like any others, after the samples
    if len(anchor0):
        xyz0 = np.concatenate([xyz0, anchor0])

    advect = advect_sequence if advect is None else advect
    times, xyz, inside, key_index = _advect_from_key(
        advect, seq, xyz0, t_key, t0, t1, integration, window_from=wf, window_state=start if hand_on else None
    )
    if isinstance(camera, CameraTrack) or hasattr(camera, "times"):
        track = camera
    else:
        track = CameraTrack([t_key], (camera,))
    emit_anchors, notes = None, [""] * len(lifted)
    if len(anchor0):
        from .emitting import emitted_curves

        per = _refit_one(lifted, params, counts, xyz, key_index, times * fps, settings)
        emitted = np.array([s.emission is not None for s in lifted])
        emit_anchors = np.where(emitted, n_samples + np.cumsum(emitted) - 1, -1)
        for m, s in enumerate(lifted):
            if s.emission is None:
                continue
            per[m], lifted[m], how = emitted_curves(
                strokes2d[m],
                s,
                times,
                xyz[:, emit_anchors[m]],
                key_index,
                camera=track,
                image_size=image_size,
                frames=times * fps,
                settings=settings,
            )
            notes[m] = f"{picks.get(s.name, 'emitted (data-emit)')}; from its {s.emission.end}, trail {how}"
        curves = CurveTrack.from_curves(per, [s.degree for s in lifted])
    else:
        curves = (
            None if params is None else _refit_curves(lifted, params, counts, xyz, key_index, times * fps, settings)
        )
    for name, why in picks.items():
        if why.startswith("carried"):
            notes[[s.name for s in lifted].index(name)] = why
    return AdvectResult(
        tuple(lifted),
        times,
        xyz,
        inside,
        track,
        fps,
        t_key,
        image_size,
        space,
        str(man.cache_dir),
        sample_params=params,
        sample_counts=counts,
        curves=curves,
        refit=settings,
        emit_anchors=emit_anchors,
        emit_notes=tuple(notes),
    )


def _on_the_image_plane(kf, man):
    """A 2D (motion-vector) cache's key strokes scaled onto its images, on the plane the field lives on:
    ``(strokes2d, pixel camera, image size)``."""
    from ..export.motion2d import PLANE_DEPTH, pixel_camera

    w, h = man.extra["image_size"]
    sx, sy = w / kf.width, h / kf.height
    if not math.isclose(sx, sy, rel_tol=1e-3):
        raise StrokeError(
            f"the key frame ({kf.width:g} x {kf.height:g}) and the motion vectors "
            f"({w} x {h}) have different aspect ratios"
        )
    strokes2d = [
        dataclasses.replace(
            s,
            points=s.points * sx,
            depth=PLANE_DEPTH,
            canvas=(w, h),
            style=dataclasses.replace(s.style, canvas_width=float(w), width=s.style.width * sx),
        )
        for s in kf.strokes
    ]
    camera = pixel_camera(w, h)
    image_size = (float(w), float(h))
    return strokes2d, camera, image_size


_KEY_EPS = 1e-9  # seconds: a pass shorter than this from the key is none


def _advect_from_key(advect, seq, xyz0, t_key, t0, t1, kw, *, window_from=None, window_state=None):
    """Carry ``xyz0`` from the key time back to ``t0`` and forward to ``t1``: ``(times, xyz, inside, key index)``
    in increasing time (the key sample once).  ``window_state`` (the window pre-rolled from
    ``window_from``, :func:`vdbflow.field.sequence.start_window`) goes to the forward pass when given."""
    eps = _KEY_EPS
    parts_t, parts_x, parts_in = [], [], []
    if t0 < t_key - eps:
        back = advect(seq, xyz0, t_key, t0, **kw)
        parts_t.append(np.asarray(back.times)[::-1][:-1])
        parts_x.append(np.asarray(back.xyz_ws)[::-1][:-1])
        parts_in.append(np.asarray(back.inside)[::-1][:-1])
    if t1 > t_key + eps:
        more = {} if window_state is None else {"window_state": window_state}
        fwd = advect(seq, xyz0, t_key, t1, **kw, window_from=window_from, **more)
        parts_t.append(np.asarray(fwd.times))
        parts_x.append(np.asarray(fwd.xyz_ws))
        parts_in.append(np.asarray(fwd.inside))
    else:
        parts_t.append(np.array([t_key]))
        parts_x.append(xyz0[None])
        parts_in.append(np.ones((1, len(xyz0)), bool))
    times = np.concatenate(parts_t)
    return times, np.concatenate(parts_x), np.concatenate(parts_in), len(times) - len(parts_t[-1])


def open_cache(cache):
    """``cache`` as an opened :class:`~vdbflow.field.sequence.MotionSequence` that keeps its manifest:
    itself, or the sequence of the cache folder ``cache`` (``motion.json`` read once, here)."""
    from ..field.sequence import MotionSequence

    if isinstance(cache, MotionSequence):
        if cache.manifest is None:
            raise SequenceError(
                "advect_keyframe needs a motion cache: a MotionSequence opened with "
                "MotionSequence.open (it keeps the cache's motion.json) or the cache folder"
            )
        return cache
    return MotionSequence.open(cache)


def _refit_settings(samples, spacing, smoothing, coherence, dynamic_points) -> dict:
    if samples not in ("dense", "control"):
        raise StrokeError(f"samples must be 'dense' or 'control', got {samples!r}")
    out = {"samples": samples}
    for name, v, lo in (
        ("sample_spacing_px", spacing, 0.0),
        ("smoothing", smoothing, None),
        ("coherence", coherence, None),
    ):
        try:
            f = float(v)
        except (TypeError, ValueError):
            f = math.nan
        if not math.isfinite(f) or f < 0 or (lo is not None and f <= lo):
            raise StrokeError(f"{name} must be a number {'> 0' if lo is not None else '>= 0'}, got {v!r}")
        out[name] = f
    out["dynamic_points"] = bool(dynamic_points)
    out["max_points_factor"] = REFIT_DEFAULTS["max_points_factor"]
    out["stretch_split"] = REFIT_DEFAULTS["stretch_split"]
    return out


def _carried_points(strokes2d, lifted, settings):
    """The points advected for the lifted strokes: ``(xyz (N, 3), params (N,) or None, counts (M,) or None)``.

    Dense samples are placed on the key drawing (key-frame pixels) and evaluated on
    the lifted curves at the same parameters, so they start exactly on the key curve.
    """
    if settings["samples"] == "control":
        return np.concatenate([s.points for s in lifted]), None, None
    from ..draw.refit import sample_params

    # an emitted stroke has no samples: its anchor is carried instead (see advect_keyframe)
    us = [
        sample_params(s2, settings["sample_spacing_px"]) if s.emission is None else np.zeros(0)
        for s2, s in zip(strokes2d, lifted)
    ]
    xyz = np.concatenate([s.evaluate(u) if len(u) else np.zeros((0, 3)) for s, u in zip(lifted, us)])
    return xyz, np.concatenate(us), np.array([len(u) for u in us], np.int64)


def _refit_one(strokes, params, counts, xyz, key_index, frames, settings) -> list:
    """Per stroke, its refit curves at every sample (stepping outward from ``key_index``)."""
    from ..draw.refit import refit_stroke

    cuts = np.concatenate([[0], np.cumsum(counts)])
    kw = {k: settings[k] for k in ("smoothing", "coherence", "dynamic_points", "max_points_factor", "stretch_split")}
    return [
        refit_stroke(s, params[cuts[m] : cuts[m + 1]], xyz[:, cuts[m] : cuts[m + 1]], key_index, frames=frames, **kw)
        if s.emission is None
        else None  # an emitted stroke's curves come from its trail (vdbflow.app.emitting)
        for m, s in enumerate(strokes)
    ]


def _refit_curves(strokes, params, counts, xyz, key_index, frames, settings) -> CurveTrack:
    return CurveTrack.from_curves(
        _refit_one(strokes, params, counts, xyz, key_index, frames, settings), [s.degree for s in strokes]
    )


def advection_frame(frame, camera, space: str = "world"):
    """The :class:`~vdbflow.field.frames.Frame` (or None: the world) that ``advect_keyframe(frame=)`` names."""
    from ..core.errors import FrameError
    from ..field.frames import Frame, as_frame

    if isinstance(frame, str) and frame == "camera":
        if space == "pixels" or not isinstance(camera, CameraTrack) or len(camera.times) < 2:
            return None
        m = np.stack([c.camera_to_world for c in camera.cameras])
        return Frame.from_track(camera) if np.any(m != m[0]) else None
    if space == "pixels" and frame not in (None, "world"):
        raise FrameError("a 2D motion-vector cache is advected in its image plane: frame must be 'camera' or 'world'")
    return as_frame(frame)


def _advect_two_keys(
    seq,
    ka,
    kb,
    camera,
    fa,
    fb,
    *,
    integration: dict,
    depth,
    fallback_depth,
    inset_voxels,
    blend,
    perspective_widths=False,
    settings=None,
    advect=None,
) -> AdvectResult:
    from ..draw.lift import lift_strokes
    from ..io.vdb import read_grid

    man = seq.manifest
    if man.extra.get("space") == "pixels":
        raise SequenceError("two-key in-betweening is for 3D motion caches")
    if camera is None:
        raise StrokeError("advecting a 3D motion cache needs a camera")
    fa = fa if fa is not None else ka.frame
    fb = fb if fb is not None else kb.frame
    if fa is None or fb is None:
        raise StrokeError("two-key in-betweening needs both keys' frames (data-frame, or give them)")
    if not fa < fb:
        raise StrokeError(f"key A (frame {fa:g}) must come before key B (frame {fb:g})")
    a_s, b_s = list(ka.strokes), list(kb.strokes)
    if len(a_s) != len(b_s):
        raise StrokeError(f"{kb.path or 'key B'}: {len(b_s)} strokes, key A has {len(a_s)}")
    for i, (x, y) in enumerate(zip(a_s, b_s)):
        if (
            x.count != y.count
            or x.degree != y.degree
            or not np.allclose(x.knots, y.knots)
            or not np.allclose(x.weights, y.weights)
        ):
            raise StrokeError(
                f"{kb.path or 'key B'}: stroke {i} ({y.name!r}) does not match key A's "
                f"{x.name!r} (control points, degree, knots and weights must agree)"
            )
    fps = man.fps
    t_a, t_b = fa / fps, fb / fps
    ts = man.times
    if not (ts[0] - 1e-9 <= t_a and t_b <= ts[-1] + 1e-9):
        raise SequenceError(
            f"{man.cache_dir}: key frames {fa:g} and {fb:g} are not both inside the cache's "
            f"frames {man.frames[0]}..{man.frames[1]}"
        )
    inset = float(inset_voxels) * man.voxel_size
    la = lift_strokes(
        a_s,
        camera,
        t_a,
        field=read_grid(_nearest_sample(man, t_a).path, man.grid),
        depth=depth,
        fallback_depth=fallback_depth,
        preserve_projection=False,
        inset=inset,
        perspective_widths=perspective_widths,
    )
    lb = lift_strokes(
        b_s,
        camera,
        t_b,
        field=read_grid(_nearest_sample(man, t_b).path, man.grid),
        fallback_depth=fallback_depth,
        preserve_projection=False,
        inset=inset,
    )
    from ..field.inbetweening import inbetween

    settings = settings or _refit_settings("control", 1.0, 0.0, 0.0, False)
    xa, params, counts = _carried_points(a_s, la, settings)
    xb, _, _ = _carried_points(a_s, lb, settings)  # key A's parameters: the same material on both keys
    ib = inbetween(
        seq,
        xa,
        xb,
        t_a=t_a,
        t_b=t_b,
        weight=blend,
        advect=advect,
        **integration,
    )
    inside = np.asarray(ib.forward.inside) | np.asarray(ib.backward.inside)
    track = camera if hasattr(camera, "times") else CameraTrack([t_a], (camera,))
    curves = None
    if params is not None:
        from ..draw.refit import blend_curves

        times = np.asarray(ib.times)
        fwd = _refit_one(la, params, counts, np.asarray(ib.forward.xyz_ws), 0, times * fps, settings)
        bwd = _refit_one(lb, params, counts, np.asarray(ib.backward.xyz_ws), len(times) - 1, times * fps, settings)
        curves = CurveTrack.from_curves(
            [blend_curves(f, b, ib.weights, s.degree) for f, b, s in zip(fwd, bwd, la)], [s.degree for s in la]
        )
    return AdvectResult(
        tuple(la),
        np.asarray(ib.times),
        np.asarray(ib.xyz_ws),
        inside,
        track,
        fps,
        t_a,
        (ka.width, ka.height),
        "world",
        str(man.cache_dir),
        (float(ib.max_gap), float(ib.max_gap_time)),
        sample_params=params,
        sample_counts=counts,
        curves=curves,
        refit=settings,
    )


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
        "refit_settings": np.array(json.dumps(result.refit, sort_keys=True)),
    }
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
    try:
        with replacing(p, suffix=".npz") as tmp:
            write_npz(tmp, arrays)
    except OSError as exc:
        raise ResultFileError(f"{p}: cannot write the result ({exc})") from None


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
    return out, {
        "emit_anchors": d["emit_anchors"].astype(np.int64),
        "emit_notes": tuple(str(x) for x in d["emit_notes"]),
    }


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

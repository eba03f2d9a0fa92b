"""Advecting a key frame: key drawing + motion cache + camera -> :class:`~vdbflow.io.result.AdvectResult`.

This module owns :func:`advect_keyframe` -- lift the key frame's strokes at the key frame, sample
the lifted curves, advect them forward to the last frame and backward to the first with the
advection engine (or, with a second key, in-between the two with :func:`vdbflow.inbetween`), and
refit the curves with :mod:`vdbflow.draw.refit`; an emitted stroke carries only its anchor, and
its curves come from its trail (:mod:`vdbflow.app.emitting`).  The result and its ``.npz`` file are
:mod:`vdbflow.io.result`'s.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from ..core.camera import CameraTrack
from ..core.curves import CurveTrack
from ..core.errors import SequenceError, StrokeError, UsageError
from ..draw.lift import Lift
from ..draw.refit import Refit
from ..field.options import Integration, Window
from ..io.result import AdvectResult, anchor_columns

__all__ = ["advect_keyframe", "advection_frame", "open_cache"]


def advect_keyframe(
    cache,
    keyframe,
    camera=None,
    *,
    key_frame: float | None = None,
    frames: tuple | None = None,
    integration: Integration | None = None,
    window: Window | None = None,
    lift: Lift | None = None,
    refit: Refit | None = None,
    key_b=None,
    key_b_frame: float | None = None,
    blend: str = "smoothstep",
    advect=None,
    emit: str = "attr",
    fields_memo: dict | None = None,
    frame_memo=None,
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
    integration : Integration or None
        How the points are carried (:class:`vdbflow.field.options.Integration`, passed to
        :func:`vdbflow.advect_sequence` and :func:`vdbflow.inbetween`).  Default
        ``Integration(frame="camera")``.  Its ``frame`` ``"camera"`` (the thesis's way) is
        ``camera``'s own frame when it moves, else the world; ``"world"`` (or None) integrates
        world motion; or a Frame, CameraTrack or callable (see ``docs/reference-frames.md``).  A 2D
        (motion-vector) cache is always advected in its image plane.  Lifting, occlusion and
        rendering use world positions whatever the frame.
    window : Window or None
        The history window (:class:`vdbflow.field.options.Window`): its ``history`` settings and
        ``window_from``, the frame from which it is pre-rolled before the key frame (forward pass
        only; see ``window_from`` of :func:`vdbflow.advect_sequence`).  None: no window.
    lift : Lift or None
        How the strokes are lifted at the key (:class:`vdbflow.draw.lift.Lift`, see
        :func:`vdbflow.draw.lift.lift_strokes`): ``depth`` (an array, or a depth EXR's path, read
        here), ``fallback_depth``, ``inset_voxels`` (field hits this many voxel edges into the
        field), ``perspective_widths``, and ``snap``: a lifted control point where the field it is
        carried through has no data at the key (the window pre-rolled from ``window_from``, else
        the key's own grid) moves along its ray to the nearest depth that has, by at most this
        fraction of its depth.  Default ``Lift()``.
    refit : Refit or None
        How strokes are carried over time (:class:`vdbflow.draw.refit.Refit`): ``samples="dense"``
        carries each stroke as samples along its lifted curve (about one per ``sample_spacing_px``
        of key-frame length, at least 4 per control point) and refits its NURBS curve at every
        output sample (:func:`vdbflow.draw.refit.refit_stroke`, with ``smoothing``, ``coherence``,
        ``dynamic_points``); ``"control"`` carries only the control points (version-1
        behaviour).  Default ``Refit()``.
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
    advect : callable or None
        What carries the points, with :func:`vdbflow.advect_sequence`'s
        signature (default: that function, in this process).
        :mod:`vdbflow.app.distributed` passes one that runs point chunks as
        Dask tasks (with two keys, both passes).
    emit : {"attr", "auto", "none"}
        Which strokes are emitted (trails drawn from their anchor's path, see
        ``docs/strokes.md``): ``attr`` those the key frame marks (``data-emit``), ``auto``
        also every unmarked open stroke with exactly one end on the key's own grid (the character, not the window's wake)
        and most of the rest off it (:func:`vdbflow.app.emitting.choose_emissions`), and every
        other stroke with an end on that grid whose recent path is the drawing
        (:func:`vdbflow.app.emitting.settle_ends`; the result's ``emit_notes`` say why),
        ``none`` none (every stroke carried).  With
        ``samples="control"`` emitted strokes are made as with dense samples and the carried ones
        carried as control points (the result then has every stroke's curves); with two keys
        ``auto`` is refused, key A's marks serve both keys, and an emitted stroke is the
        in-betweening blend of each key's own trail.
    fields_memo : dict or None
        Kept between calls with the same cache and options (``vdbflow advect --watch``): the fields
        the points were carried through are kept and reused (see :func:`vdbflow.advect_sequence`);
        used by the one-key path in this process only (not with ``advect=`` or two keys).
    frame_memo : path or None
        A folder that keeps a camera frame's states between processes (``vdbflow advect`` passes
        ``CACHE/.vdbflow-cameras``): the track's matrices and derivatives at the stage times and the
        kernel's stage maps, computed once and taken from there by the next process with the same
        track (:meth:`vdbflow.field.frames.Frame.save_states`): bit for bit the values it would compute.

    Returns
    -------
    AdvectResult
    """
    from ..io.keyframes import KeyFrame, read_keyframe
    from ..draw.lift import lift_strokes
    from ..core.strokes import Stroke2D

    integration = Integration.of(integration if integration is not None else Integration(frame="camera"))
    window = _group(window, Window, "window")
    lift = _group(lift, Lift, "lift")
    refit = _group(refit, Refit, "refit")
    seq = open_cache(cache)
    man = seq.manifest
    if isinstance(lift.depth, (str, os.PathLike)):  # a depth EXR: the drawing layer takes arrays
        from ..adapters.oiio import read_depth_exr

        lift = dataclasses.replace(lift, depth=read_depth_exr(lift.depth))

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
    if emit == "auto" and key_b is not None:
        raise StrokeError("emit='auto' picks strokes on a single key: with two keys mark them (data-emit) instead")
    space = man.extra.get("space", "world") if isinstance(man.extra, dict) else "world"
    # how the points are carried: the group advect_sequence and inbetween share, its frame resolved
    integration = dataclasses.replace(integration, frame=advection_frame(integration.frame, camera, space))
    if frame_memo is not None and integration.frame is not None:
        integration.frame.load_states(frame_memo)
    settings = refit.settings()
    if key_b is not None:
        if frames is not None or window.window_from is not None:
            raise SequenceError(
                "two-key in-betweening runs from key A's frame to key B's: it takes neither "
                "frames nor window_from (advect each key on its own for other spans)"
            )
        res = _advect_two_keys(
            seq,
            kf,
            as_keyframe(key_b),
            camera,
            key_frame,
            key_b_frame,
            integration=integration,
            window=window.history,
            lift=lift,
            blend=blend,
            settings=settings,
            advect=advect,
            emit=emit,
        )
        _kept_states(frame_memo, integration.frame)
        return res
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
    # --watch: what does not depend on the drawing is made once and kept in its memo (field.atlasmemo)
    kept = getattr(fields_memo, "kept", None) if advect is None else None

    def once(key, make):
        return make() if kept is None else kept(key, make)

    if space == "pixels":
        strokes2d, camera, image_size = _on_the_image_plane(kf, man)
        field = None
    else:
        if camera is None:
            raise StrokeError("advecting a 3D motion cache needs a camera")
        k_key = man.nearest_index(t_key)  # the sequence's sources are the manifest's samples (open_cache)
        field = once(("key grid's voxels", k_key), lambda: _key_voxels(seq, k_key))
        image_size = (kf.width, kf.height)
    wf = None if window.window_from is None else window.window_from / fps
    history, fr, snap = window.history, integration.frame, lift.snap
    from ..draw.lift import ActiveSet
    from ..field.sequence import advect_sequence, samples_lazily, start_voxels, start_window

    # the history window pre-rolled up to the key, merged once: the lift snaps onto its active
    # voxels, and the forward pass (in this process) starts with it.  From a history index (one
    # process, not --watch's) only the leaves along the lift's rays are merged, and the forward
    # pass's lazy window merges its own leaves' pre-roll
    world_support = field is not None and snap > 0 and getattr(history, "anchor", "world") == "world"
    hand_on = advect is None and t1 > t_key + _KEY_EPS
    start = voxels = None
    if history is not None and wf is not None:
        if world_support and kept is None:
            voxels = start_voxels(seq, t_key, window=history, window_from=wf, frame=fr)
        lazy_on = kept is None and samples_lazily(
            seq, history, frame=fr, outside=integration.outside, fields_memo=fields_memo, window_from=wf
        )
        if (world_support and voxels is None) or (hand_on and not lazy_on):
            start = once(
                ("start", t_key, wf), lambda: start_window(seq, t_key, window=history, window_from=wf, frame=fr)
            )

    # the key grid's (above) and the window's active voxels, built once: the lift, the emit choice and
    # the anchors' depths all ask them
    support = None
    if field is not None and snap > 0:
        if voxels is not None:
            support = ActiveSet.of_leaves(voxels)
        elif world_support and start is not None:
            support = once(("window's voxels", t_key, wf), lambda: ActiveSet(start.grid))
        else:
            support = field
    lifted = lift_strokes(
        strokes2d,
        camera,
        t_key,
        field=field,
        depth=lift.depth,
        fallback_depth=lift.fallback_depth,
        inset=lift.inset_voxels * man.voxel_size,
        perspective_widths=lift.perspective_widths and space != "pixels",
        support=support,
        snap=snap,
        in_air=lift.in_air,
        source=kf.path or None,
    )
    # auto: an end on the character at the key (its own grid), not on the wake the window remembers
    lifted, picks = choose_emissions(
        lifted, emit, support=field, strokes2d=strokes2d, camera=camera.at(t_key) if emit == "auto" else None
    )
    # every pass (the probe, the carry, the anchors' depths) advects the same way, with the same camera track
    kw = {"integration": integration, "window": history}
    if advect is None and fields_memo is not None:
        kw["fields_memo"] = fields_memo
    advect = advect_sequence if advect is None else advect
    track = camera if isinstance(camera, CameraTrack) or hasattr(camera, "times") else CameraTrack([t_key], (camera,))
    if field is not None and any(p is not None and p.ends for p in picks):
        # auto: a stroke with both ends on the character and the rest off it is emitted from the end whose
        # recent path is the drawing, if one is (emitting.settle_ends)
        lifted, picks = _probe_ends(
            lifted,
            picks,
            strokes2d,
            seq=seq,
            advect=advect,
            kw=kw,
            camera=track,
            t_key=t_key,
            field=field,
            support=support if support is not None else field,
            voxel_size=man.voxel_size,
            depth_image=lift.depth is not None,
            image_size=image_size,
        )
    cands = [None] * len(lifted)
    if field is not None and any(s.emission is not None for s in lifted):
        from .emitting import anchor_candidates, centre_anchors

        key_cam = camera.at(t_key)
        if lift.depth is None:
            lifted = centre_anchors(
                lifted, strokes2d, key_cam, support if support is not None else field, voxel_size=man.voxel_size
            )
        # every surface along an emitted end's ray is a candidate; they ride with the other points and
        # the one whose recent path matches the drawing is kept (emitting.choose_anchors).  A depth image
        # holds the front surface only, so an emitter hidden behind a nearer part at the key is found the
        # same way; the depth image's own depth is the first candidate, and the run of voxels it lies in
        # is not another one
        cands = anchor_candidates(
            lifted, strokes2d, key_cam, field, voxel_size=man.voxel_size, depth_image=lift.depth is not None
        )
    xyz0, params, counts = _carried_points(kf.strokes, lifted, settings)
    n_samples = len(xyz0)
    anchor0 = anchors(lifted)  # the emitted strokes' anchors: points like any others, after the samples
    if len(anchor0):
        from .emitting import candidate_points

        xyz0 = np.concatenate([xyz0, anchor0, candidate_points(cands)])

    times, xyz, inside, key_index = _advect_from_key(
        advect,
        seq,
        xyz0,
        t_key,
        t0,
        t1,
        kw,
        window_from=wf,
        window_state=start if hand_on else None,
    )
    depth_notes = [""] * len(lifted)
    if any(c is not None for c in cands):
        lifted, xyz, inside, depth_notes = _choose_anchor_depths(
            lifted,
            strokes2d,
            cands,
            times,
            xyz,
            inside,
            key_index,
            n_samples,
            advect=advect,
            seq=seq,
            kw=kw,
            depth_image=lift.depth is not None,
            camera=track,
            image_size=image_size,
        )
    # the curves: each carried stroke refit on its samples, each emitted one from its anchor's trail; with
    # control points, no curves unless a stroke is emitted, and then the carried ones are their key
    # strokes on their carried control points (what a result of control points draws)
    from .emitting import emitted_curves

    notes, cols = [""] * len(lifted), anchor_columns(lifted, n_samples)
    seconds = np.full((len(times), len(lifted)), np.nan) if any(s.emission for s in lifted) else None
    per = None if params is None else _refit_one(lifted, params, counts, xyz, key_index, times * fps, settings)
    if per is None and any(s.emission is not None for s in lifted):
        cuts = np.cumsum([0] + [s.count for s in lifted])
        per = [
            None
            if s.emission is not None
            else [(xyz[k, cuts[m] : cuts[m + 1]], s.weights, s.knots) for k in range(len(times))]
            for m, s in enumerate(lifted)
        ]
    for m, s in enumerate(lifted):
        if s.emission is None:
            continue
        args = (strokes2d[m], s, times, xyz[:, cols[m]], key_index)
        opts = dict(camera=track, image_size=image_size, frames=times * fps, settings=settings)
        # --watch: a stroke whose inputs are those of an earlier run keeps that run's curves (bit for bit);
        # the camera by identity (the same object every run), kept alive with them so that it stays unique
        key = ("emitted", id(track), _digest(args, image_size, settings)) if kept is not None else None
        _, (per[m], lifted[m], how, seconds[:, m]) = once(
            key, lambda args=args, opts=opts: (track, emitted_curves(*args, **opts))
        )
        why = "emitted (data-emit)" if picks[m] is None else picks[m].why
        notes[m] = f"{why}; from its {s.emission.end}, trail {how}" + (f"; {depth_notes[m]}" if depth_notes[m] else "")
    curves = None if per is None else CurveTrack.from_curves(per, [s.degree for s in lifted])
    for m, pick in enumerate(picks):
        if pick is not None and pick.kind == "carried":
            notes[m] = pick.why
    _kept_states(frame_memo, integration.frame)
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
        emit_notes=tuple(notes),
        emit_trail_seconds=seconds,
    )


def _digest(*values) -> str:
    """A digest of picklable values (arrays, frozen strokes, cameras): equal for equal inputs."""
    import hashlib
    import pickle

    return hashlib.sha256(pickle.dumps(values, protocol=5)).hexdigest()


def _probe_ends(
    lifted, picks, strokes2d, *, seq, advect, kw, camera, t_key, field, support, voxel_size, depth_image, image_size
):
    """``auto``'s strokes with both ends on the field (``picks[m].ends``) probed from each end: that end's
    candidate anchors (:func:`vdbflow.app.emitting.anchor_candidates`, centred as the anchors are) traced
    back from the key alone, as far as the cache and the longest default trail allow, their recent paths
    scored against the drawing (:func:`vdbflow.app.emitting.path_scores`) and the strokes settled
    (:func:`vdbflow.app.emitting.settle_ends`): ``(lifted, picks)``."""
    from ..core.strokes import Emission
    from ..draw.emit import TRAIL_RANGE
    from .emitting import anchor_candidates, anchors, candidate_points, centre_anchors, path_scores, settle_ends

    key_cam = camera.at(t_key)
    probes, pts, at = [], [], 0
    for m, p in enumerate(picks):
        if p is None or not p.ends:
            continue
        for e in p.ends:
            s = dataclasses.replace(lifted[m], emission=Emission(e))
            if not depth_image:
                s = centre_anchors([s], [strokes2d[m]], key_cam, support, voxel_size=voxel_size)[0]
            # along the end's own ray only (as the ends were told apart before the ring beside it)
            zs = anchor_candidates(
                [s], [strokes2d[m]], key_cam, field, voxel_size=voxel_size, depth_image=depth_image, ring_px=()
            )
            q = np.concatenate([anchors([s]), candidate_points(zs)])
            probes.append((m, e, range(at, at + len(q))))
            pts.append(q)
            at += len(q)
    t_back = max(float(seq.manifest.times[0]), t_key - TRAIL_RANGE[1])
    if not pts or t_back >= t_key - _KEY_EPS:
        return lifted, picks  # no path before the key to tell the ends by: carried, as the geometry says
    back = advect(seq, np.concatenate(pts), t_key, t_back, **kw)
    ts, paths = np.asarray(back.times)[::-1], np.asarray(back.xyz_ws)[::-1]
    scores = [None] * len(lifted)
    for m, e, cols in probes:
        sc, _ = path_scores(
            Emission(e), strokes2d[m], paths[:, list(cols)], ts, len(ts) - 1, camera=camera, image_size=image_size
        )
        scores[m] = {**(scores[m] or {}), e: sc}
    return settle_ends(lifted, picks, scores, width=float(image_size[0]))


def _choose_anchor_depths(
    lifted,
    strokes2d,
    cands,
    times,
    xyz,
    inside,
    key_index,
    n_samples,
    *,
    advect,
    seq,
    kw,
    camera,
    image_size,
    depth_image=False,
):
    """The emitted anchors at the candidate depth whose recent path matches the drawing
    (:func:`vdbflow.app.emitting.choose_anchors`), their drawn points lifted onto that path
    (:func:`vdbflow.app.emitting.onto_recent_path`): ``(lifted, xyz, inside, notes)`` with the
    candidates' extra columns (after the anchors) dropped and each chosen one in its anchor's place.

    The candidates rode with the other points both ways; where the result starts at the key, they are
    traced back alone, as far as the cache and the longest default trail allow.  With a ``depth_image``
    the drawn points keep the image's depths unless a hidden surface's path won."""
    from ..draw.emit import TRAIL_RANGE
    from .emitting import choose_anchors, onto_recent_path, with_anchor_depth

    emitted = [m for m, s in enumerate(lifted) if s.emission is not None]
    n_anchors = len(emitted)
    col = anchor_columns(lifted, n_samples)
    extra, at = {}, n_samples + n_anchors
    for m in emitted:
        k = 0 if cands[m] is None else len(cands[m]) - 1
        extra[m] = list(range(at, at + k))
        at += k
    t_key = float(times[key_index])
    ts, paths_all, k_at = np.asarray(times), np.asarray(xyz), int(key_index)
    t_first = float(seq.manifest.times[0])
    if key_index == 0 and t_first < t_key - _KEY_EPS:
        cols = [c for m in emitted if cands[m] is not None for c in [col[m], *extra[m]]]
        back = advect(seq, np.asarray(xyz)[key_index, cols], t_key, max(t_first, t_key - TRAIL_RANGE[1]), **kw)
        ts = np.asarray(back.times)[::-1]
        paths_all = np.zeros((len(ts), np.asarray(xyz).shape[1], 3))
        paths_all[:, cols] = np.asarray(back.xyz_ws)[::-1]
        k_at = len(ts) - 1
    paths = [None] * len(lifted)
    for m in emitted:
        if cands[m] is not None:
            paths[m] = paths_all[:, [col[m], *extra[m]]]
    choice, notes, stretches = choose_anchors(
        lifted, strokes2d, cands, ts, paths, k_at, camera=camera, image_size=image_size
    )
    keep = np.arange(n_samples + n_anchors)
    out = list(lifted)
    for m in emitted:
        j = choice[m]
        if j > 0:
            keep[col[m]] = extra[m][j - 1]
            s2 = strokes2d[m]
            i = 0 if lifted[m].emission.end == "start" else lifted[m].count - 1
            cam = camera.at(t_key)
            # the anchor's control point stays on the drawn end's ray (the key is the drawing) at the chosen
            # candidate's depth; its path is the candidate's
            z0, zj = cands[m].depths[0], cands[m].depths[j]
            out[m] = with_anchor_depth(lifted[m], cam, s2.points[i : i + 1], z0, zj, *s2.canvas)
        if stretches[m] is not None and (j > 0 or not depth_image):
            out[m] = onto_recent_path(out[m], strokes2d[m], camera.at(t_key), stretches[m])
    # copies of the kept columns in the layout the advection gave (the refit of the carried strokes is then
    # bit for bit that of a key without candidates), each chosen candidate moved into its anchor's place
    n = n_samples + n_anchors
    xyz_out, inside_out = np.array(np.asarray(xyz)[:, :n]), np.array(np.asarray(inside)[:, :n])
    moved = np.nonzero(keep != np.arange(n))[0]
    xyz_out[:, moved], inside_out[:, moved] = np.asarray(xyz)[:, keep[moved]], np.asarray(inside)[:, keep[moved]]
    return out, xyz_out, inside_out, notes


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


def _key_voxels(seq, k: int):
    """The active voxels of the sequence's substep ``k`` (a key's), as an
    :class:`~vdbflow.draw.lift.ActiveSet`: the lift's, the emit choice's and the anchors'.  Topology
    only: the grid it holds may lack the file's metadata (``vdbflow_dilation``, ``vdbflow_time``) and
    its tiles, so nothing but these membership queries is to be asked of it (not occlusion's halo,
    :func:`vdbflow.draw.lift.occluding_voxels`, which reads the file's grid).

    From the sequence's history index (:meth:`~vdbflow.field.sequence.MotionSequence.window_grid`:
    the file's header read, its tree neither read nor decoded) when it has one and that file's grid is
    there as the file holds it (no whole-voxel offset, and the file's header gives the sequence's
    transform bit for bit), else read from the file.  The active voxels are the same either way (the
    index holds an active tile as leaves); only the leaves' order and the tiles differ, which no query
    of the :class:`~vdbflow.draw.lift.ActiveSet` sees.
    """
    from ..draw.lift import ActiveSet
    from ..io.vdb import read_grid, read_header

    name = seq.manifest.grid if seq.manifest is not None else seq.grid_name
    path = seq.sources[k]
    if seq.history is not None and seq.offsets[k] is not None and not np.any(seq.offsets[k]):
        head = next((h for h in read_header(path) if name is None or h.name == name), None)
        if head is not None and head.transform == seq.transform:
            return ActiveSet(seq.window_grid(k))
    return ActiveSet(read_grid(path, name))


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


def _group(value, kind, name: str):
    """An option group as given, or its defaults (None); anything else is refused."""
    if value is None:
        return kind()
    if not isinstance(value, kind):
        raise UsageError(f"advect_keyframe's {name}= must be a {kind.__name__}, got {type(value).__name__}")
    return value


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


def _kept_states(folder, frame) -> None:
    """Keep ``frame``'s states in ``folder`` for the next process (when both are given)."""
    if folder is not None and frame is not None:
        frame.save_states(folder)


def advection_frame(frame, camera, space: str = "world"):
    """The :class:`~vdbflow.field.frames.Frame` (or None: the world) that ``advect_keyframe``'s
    ``Integration.frame`` names."""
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
    integration: Integration,
    window,
    lift: Lift,
    blend,
    settings=None,
    advect=None,
    emit: str = "attr",
) -> AdvectResult:
    from ..draw.lift import lift_strokes
    from .emitting import anchors, centre_anchors, choose_emissions, emitted_curves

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
        if y.emission is not None and (x.emission is None or x.emission.end != y.emission.end):
            theirs = "is carried" if x.emission is None else f"is emitted from its {x.emission.end}"
            raise StrokeError(
                f"{kb.path or 'key B'}: stroke {i} ({y.name!r}) is emitted from its {y.emission.end}, key A's {theirs} "
                "(key A's marks serve both keys)"
            )
    fps = man.fps
    t_a, t_b = fa / fps, fb / fps
    ts = man.times
    if not (ts[0] - 1e-9 <= t_a and t_b <= ts[-1] + 1e-9):
        raise SequenceError(
            f"{man.cache_dir}: key frames {fa:g} and {fb:g} are not both inside the cache's "
            f"frames {man.frames[0]}..{man.frames[1]}"
        )
    inset = lift.inset_voxels * man.voxel_size
    # each key's active voxels, indexed once for its lift and its anchors' centring
    field_a, field_b = (_key_voxels(seq, man.nearest_index(t)) for t in (t_a, t_b))
    la = lift_strokes(
        a_s,
        camera,
        t_a,
        field=field_a,
        depth=lift.depth,
        fallback_depth=lift.fallback_depth,
        preserve_projection=False,
        inset=inset,
        perspective_widths=lift.perspective_widths,
        in_air=lift.in_air,
        source=ka.path or None,
    )
    lb = lift_strokes(
        b_s,
        camera,
        t_b,
        field=field_b,
        fallback_depth=lift.fallback_depth,
        preserve_projection=False,
        inset=inset,
        in_air=lift.in_air,
        source=kb.path or None,
    )
    # emitted strokes: key A's marks (and duration, air) for both keys, each key's anchor on its own field
    la, _ = choose_emissions(la, emit)
    lb = [dataclasses.replace(y, emission=x.emission) for x, y in zip(la, lb)]
    emitted = np.array([s.emission is not None for s in la])
    if emitted.any() and lift.depth is None:
        la = centre_anchors(la, a_s, camera.at(t_a), field_a, voxel_size=man.voxel_size)
        lb = centre_anchors(lb, b_s, camera.at(t_b), field_b, voxel_size=man.voxel_size)
    from ..field.inbetweening import inbetween

    settings = settings or Refit("control", 1.0, 0.0, 0.0, False).settings()
    xa, params, counts = _carried_points(a_s, la, settings)
    xb, _, _ = _carried_points(a_s, lb, settings)  # key A's parameters: the same material on both keys
    n_samples = len(xa)
    if emitted.any():  # each emitted stroke's anchor, after the samples: from key A forward, from B back
        xa, xb = np.concatenate([xa, anchors(la)]), np.concatenate([xb, anchors(lb)])
    ib = inbetween(
        seq,
        xa,
        xb,
        t_a=t_a,
        t_b=t_b,
        weight=blend,
        advect=advect,
        integration=integration,
        window=window,
    )
    inside = np.asarray(ib.forward.inside) | np.asarray(ib.backward.inside)
    track = camera if hasattr(camera, "times") else CameraTrack([t_a], (camera,))
    curves = seconds = None
    notes = [""] * len(la)
    if params is not None or emitted.any():
        from ..draw.refit import blend_curves

        times = np.asarray(ib.times)
        xf, xr = np.asarray(ib.forward.xyz_ws), np.asarray(ib.backward.xyz_ws)
        if params is not None:
            fwd = _refit_one(la, params, counts, xf, 0, times * fps, settings)
            bwd = _refit_one(lb, params, counts, xr, len(times) - 1, times * fps, settings)
        else:  # control points: a carried stroke is key A's on its in-between control points, both ways
            cuts = np.cumsum([0] + [s.count for s in la])
            xs = np.asarray(ib.xyz_ws)
            fwd = [
                [(xs[k, cuts[m] : cuts[m + 1]], s.weights, s.knots) for k in range(len(times))]
                for m, s in enumerate(la)
            ]
            bwd = list(fwd)
        if emitted.any():
            # each key's single-key trail (the drawing at its key, the anchor's path more than T from it),
            # blended by the in-betweening weight as the carried curves are
            cols = anchor_columns(la, n_samples)
            kw = {"camera": track, "image_size": (ka.width, ka.height), "frames": times * fps, "settings": settings}
            seconds = np.full((len(times), len(la)), np.nan)
            wb = np.asarray(ib.weights, dtype=np.float64)
            for m in np.nonzero(emitted)[0]:
                j = cols[m]
                fwd[m], la[m], how_a, sa = emitted_curves(a_s[m], la[m], times, xf[:, j], 0, **kw)
                bwd[m], lb[m], how_b, sb = emitted_curves(b_s[m], lb[m], times, xr[:, j], len(times) - 1, **kw)
                seconds[:, m] = (1.0 - wb) * sa + wb * sb  # as the curves are blended
                notes[m] = f"emitted (data-emit) from its {la[m].emission.end}; key A's trail {how_a}; key B's {how_b}"
        curves = CurveTrack.from_curves(
            [
                blend_curves(f, b, ib.weights, s.degree) if params is not None or s.emission is not None else f
                for f, b, s in zip(fwd, bwd, la)
            ],
            [s.degree for s in la],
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
        emit_notes=tuple(notes),
        emit_trail_seconds=seconds,
    )

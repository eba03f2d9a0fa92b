"""Emitted strokes in the advection use case: which strokes are emitted, their anchors, their trails.

This module owns the emit parts of :func:`vdbflow.app.advect.advect_keyframe` (``docs/strokes.md``,
*Emitted strokes*):

* :func:`choose_emissions` -- ``emit="attr"`` keeps the key frame's ``data-emit``, ``"none"`` carries
  every stroke, ``"auto"`` also emits every unmarked open stroke with exactly one end on the
  key's own grid (and most of the rest off it), from that end, and says why;
* :func:`centre_anchors` -- an emitted stroke's anchor that has no explicit depth moved along its
  ray to the middle of the run of active voxels it was lifted onto (the emitter's surface, not the
  front of the band of voxels around it);
* :func:`anchors` -- the attached ends of the emitted strokes, the points advected for them;
* :func:`emitted_curves` -- each emitted stroke's refit curves at every sample, from its trail
  (:func:`vdbflow.draw.emit.trail_positions`), and its resolved :class:`Emission` (the duration chosen).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core.errors import StrokeError

__all__ = ["EMIT_CHOICES", "EMIT_REFIT", "choose_emissions", "centre_anchors", "anchors", "emitted_curves"]

#: the values of ``advect_keyframe(emit=)`` / ``vdbflow advect --emit``
EMIT_CHOICES = ("attr", "auto", "none")

#: the refit of an emitted stroke's trail: less smoothing than a carried stroke's and no coherence pull
#: (the trail is made anew each sample from the anchor's path, which is coherent already), so that a
#: flapping emitter's wave survives; a knot every ``samples_per_span`` samples inserted into the key up
#: front (every span keeps its samples whatever the speed, so no knots are added on the way)
EMIT_REFIT = {"smoothing": 0.0, "coherence": 0.0, "samples_per_span": 8, "dynamic_points": False}

#: ``auto``: at most this fraction of a stroke's samples (its ends left out) may lie on the field
AUTO_REST_OFF = 0.5


def _on_field(support, xyz) -> np.ndarray:
    """(N,) bool: is an active voxel of ``support`` within one voxel of each point (N, 3)?  (The lift
    has already moved a point whose ray meets the field within the snap tolerance onto it, to its
    surface, which is a voxel's face.)"""
    from ..draw.lift import ActiveSet

    act = support if isinstance(support, ActiveSet) else ActiveSet(support)
    ijk = np.floor(act.grid.transform.world_to_index(np.asarray(xyz, np.float64).reshape(-1, 3)) + 0.5)
    r = np.arange(-1, 2)
    near = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    cells = ijk.astype(np.int64)[:, None, :] + near[None]
    return act.contains(cells.reshape(-1, 3)).reshape(len(ijk), len(near)).any(axis=1)


def choose_emissions(lifted, emit: str, *, support=None) -> tuple[list, dict]:
    """The lifted strokes with their emissions as ``emit`` chooses, and why for each ``auto`` pick.

    Parameters
    ----------
    lifted : sequence of Stroke
        The key strokes lifted (and snapped) at the key.
    emit : {"attr", "auto", "none"}
    support : SparseGrid or None
        The motion cache's own grid at the key (the character and its halo; ``auto`` needs it; not the
        history window, whose wake lies under contrails drawn behind a moving part).

    Returns
    -------
    strokes : list of Stroke
    picks : dict
        ``name -> sentence`` for every stroke ``auto`` made emitted, or left carried and why.
    """
    from ..core.strokes import Emission

    if emit not in EMIT_CHOICES:
        raise StrokeError(f"emit must be one of {', '.join(EMIT_CHOICES)}, got {emit!r}")
    if emit == "none":
        return [s if s.emission is None else dataclasses.replace(s, emission=None) for s in lifted], {}
    if emit == "attr":
        return list(lifted), {}
    if support is None:
        raise StrokeError("emit='auto' needs the motion field at the key (a 3D cache)")
    out, picks = [], {}
    for s in lifted:
        if s.emission is not None or s.closed:
            out.append(s)
            continue
        u = np.linspace(*s.domain, 33)
        on = _on_field(support, s.evaluate(u))
        rest = float(on[1:-1].mean())
        if on[0] != on[-1] and rest <= AUTO_REST_OFF:
            end = "start" if on[0] else "end"
            out.append(dataclasses.replace(s, emission=Emission(end)))
            picks[s.name] = (
                f"emitted from its {end}: that end is on the moving field, the other end and {1 - rest:.0%} of the rest off it"
            )
        else:
            out.append(s)
            why = "both ends" if on[0] and on[-1] else "neither end" if not on[0] else "one end"
            picks[s.name] = f"carried: {why} on the moving field" + (
                f", {rest:.0%} of the rest on it" if on[0] != on[-1] else ""
            )
    return out, picks


def centre_anchors(lifted, strokes2d, camera, support, *, voxel_size: float) -> list:
    """The emitted strokes' anchors lifted onto the field (their drawing gave no depth) moved along
    their rays to the middle of the run of active voxels they lie in.

    The lift puts a point where its ray enters the field: the front of the band of voxels the export
    rasterises around the surface and dilates by the motion, which for a thin part (a wing tip, a
    tail) lies up to the band's half-thickness nearer than the part itself; the middle of the run is
    the part.  The pixel does not change, and with a pinhole camera the control point's weight is
    scaled by ``old depth / new depth``, so the key stroke still projects exactly onto the drawing.

    Parameters
    ----------
    lifted : list of Stroke
    strokes2d : list of Stroke2D
        The drawings (a stroke with an explicit ``depth`` keeps its anchor).
    camera : Camera
        The camera at the key.
    support : SparseGrid
        The field the points are carried through, at the key.
    voxel_size : float
    """
    from ..draw.lift import ActiveSet, first_transition

    act = ActiveSet(support)
    out = list(lifted)
    w, h = strokes2d[0].canvas if strokes2d else (1.0, 1.0)
    for m, (s, s2) in enumerate(zip(lifted, strokes2d)):
        if s.emission is None or s2.depth is not None:
            continue
        i = 0 if s.emission.end == "start" else s.count - 1
        px = s2.points[i : i + 1]
        o, d, dpu = camera.pixel_rays(px, w, h)
        z = float(camera.world_to_screen(s.points[i : i + 1])[1][0])
        t = z / float(dpu[0])
        e, hit = first_transition(act, o, d, t_min=t - 2 * voxel_size)
        if not hit[0] or e[0] > t + voxel_size:
            continue  # not on the field: keep it
        x, ok = first_transition(act, o, d, t_min=e + 1e-9, active=False)
        if not ok[0]:
            continue
        z_new = 0.5 * (float(e[0]) + float(x[0])) * float(dpu[0])
        pts = s.points.copy()
        pts[i] = camera.pixel_to_world(px, np.array([z_new]), w, h)[0]
        wts = s.weights.copy()
        if camera.projection == "perspective":
            wts[i] *= z / z_new
        out[m] = s.replace(points=pts, weights=wts)
    return out


def anchors(strokes) -> np.ndarray:
    """The attached ends of the emitted ``strokes`` (in order), shape (E, 3)."""
    pts = [s.evaluate([s.domain[0] if s.emission.end == "start" else s.domain[1]])[0] for s in strokes if s.emission]
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


def emitted_curves(stroke2d, stroke, times, anchor_xyz, key_index: int, *, camera, image_size, frames, settings):
    """One emitted stroke's refit curves at every sample, and the stroke with its duration resolved.

    Parameters
    ----------
    stroke2d : Stroke2D
        The drawing.
    stroke : Stroke
        The lifted key stroke (its ``emission`` set).
    times : ndarray of shape (S,)
    anchor_xyz : ndarray of shape (S, 3)
        The anchor's advected trajectory.
    key_index : int
        The sample of the key time.
    camera : CameraTrack
    image_size : (float, float)
    frames : ndarray of shape (S,)
    settings : dict
        The refit settings (``sample_spacing_px``, ``max_points_factor``, ...); the emitted defaults
        of :data:`EMIT_REFIT` replace smoothing, coherence and dynamic points.

    Returns
    -------
    curves : list (S) of (points, weights, knots)
    stroke : Stroke
        ``stroke`` with ``emission.trail`` the duration used.
    note : str
        How the duration was chosen.
    """
    from ..draw.emit import air_for, drawn_at_ages, path_trail, trail_positions
    from ..draw.refit import MAX_SAMPLES_PER_STROKE, insert_knots, refit_stroke, sample_params

    e = stroke.emission
    t = np.asarray(times, dtype=np.float64)
    t_key = float(t[key_index])
    cam_t = cam_m = None
    if e.air_kind == "camera":
        cam_t = t
        cam_m = np.stack([camera.at(float(x)).camera_to_world for x in t])
    air = air_for(e, cam_t, cam_m)
    _, _, length = drawn_at_ages(stroke2d, stroke, [0.0], e.end)
    if e.trail is not None:
        trail, note = e.trail, f"{e.trail:g} s (from the key frame)"
    else:
        # where what the anchor emitted at each time is at the key (moved by the air), as the key's
        # camera held still sees it: the drawn length along that path is the default duration
        a = np.asarray(anchor_xyz, dtype=np.float64)
        at_key = air(a, t, np.full(len(t), t_key))
        path = camera.at(t_key).world_to_pixel(at_key, *image_size)[0]
        trail, why = path_trail(length, t, path, key_index)
        note = f"{trail:.3g} s by default ({why})"
    dt = float(np.median(np.diff(t))) if len(t) > 1 else trail
    m = len(sample_params(stroke2d, settings["sample_spacing_px"]))
    m = int(min(max(m, math.ceil(trail / dt) + 1), MAX_SAMPLES_PER_STROKE))
    ages = np.linspace(0.0, 1.0, m)
    u, drawn, _ = drawn_at_ages(stroke2d, stroke, ages, e.end)
    xyz = trail_positions(t, anchor_xyz, drawn, ages, ages, key_time=t_key, trail=trail, air=air)
    if e.end == "end":  # the curve keeps the drawn direction: parameters increase along it
        u, xyz = u[::-1], xyz[:, ::-1]
    # room for the path's shape: a knot every samples_per_span samples (exact: the key is unchanged)
    spans = len(stroke.span_breaks()) - 1
    want = max(spans, (m - 1) // EMIT_REFIT["samples_per_span"])
    if want > spans:
        extra = np.interp(np.linspace(0, m - 1, want + 1)[1:-1], np.arange(m), u)
        have = stroke.span_breaks()
        extra = extra[np.min(np.abs(extra[:, None] - have[None, :]), axis=1) > 1e-9 * (have[-1] - have[0])]
        key = insert_knots(stroke, extra)
    else:
        key = stroke
    # the anchor's sample weighs ten times the rest together: the trail starts on its emitter
    weights = np.ones(xyz.shape[:2])
    weights[:, 0 if e.end == "start" else -1] = 10 * m
    curves = refit_stroke(
        key,
        u,
        xyz,
        key_index,
        frames=frames,
        sample_weights=weights,
        smoothing=EMIT_REFIT["smoothing"],
        coherence=EMIT_REFIT["coherence"],
        dynamic_points=EMIT_REFIT["dynamic_points"],
        max_points_factor=settings["max_points_factor"],
        stretch_split=settings["stretch_split"],
    )
    curves[key_index] = (stroke.points, stroke.weights, stroke.knots)
    return curves, dataclasses.replace(stroke, emission=dataclasses.replace(e, trail=float(trail))), note

"""Emitted strokes in the advection use case: which strokes are emitted, their anchors, their trails.

This module owns the emit parts of :func:`vdbflow.app.advect.advect_keyframe` (``docs/strokes.md``,
*Emitted strokes*):

* :func:`choose_emissions` -- ``emit="attr"`` keeps the key frame's ``data-emit``, ``"none"`` carries
  every stroke, ``"auto"`` also emits every unmarked open stroke with exactly one end on the
  key's own grid (and most of the rest off it), from that end, and says why;
* :func:`settle_ends` -- ``auto``'s strokes that geometry leaves open (both ends on the grid and the
  rest off it, or one end on it and most of the rest too) emitted from the end whose recent path is the
  drawing (:func:`path_scores`), or carried;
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
import weakref

import numpy as np

from ..core.errors import StrokeError

__all__ = [
    "EMIT_CHOICES",
    "EMIT_REFIT",
    "EmitPick",
    "choose_emissions",
    "centre_anchors",
    "AnchorCandidates",
    "anchor_candidates",
    "candidate_points",
    "choose_anchors",
    "path_scores",
    "settle_ends",
    "onto_recent_path",
    "with_anchor_depth",
    "anchors",
    "extended_back",
    "emitted_curves",
]

#: the values of ``advect_keyframe(emit=)`` / ``vdbflow advect --emit``
EMIT_CHOICES = ("attr", "auto", "none")

#: the refit of an emitted stroke's trail: less smoothing than a carried stroke's and no coherence pull
#: (the trail is made anew each sample from the anchor's path, which is coherent already), so that a
#: flapping emitter's wave survives; a knot every ``samples_per_span`` samples inserted into the key up
#: front (every span keeps its samples whatever the speed, so no knots are added on the way)
EMIT_REFIT = {"smoothing": 0.0, "coherence": 0.0, "samples_per_span": 8, "dynamic_points": False}

#: ``auto``: at most this fraction of a stroke's samples (its ends left out) may lie on the field
AUTO_REST_OFF = 0.5

#: anchor candidates: a run of active voxels thicker than ``THICK_RUN`` voxels along an emitted end's ray
#: (more than one part's band: parts that touch along the ray) offers a depth every ``RUN_STEP`` voxels
#: through it beside its middle
THICK_RUN, RUN_STEP = 16, 3

#: anchor candidates: another than the first wins only by matching the drawing closer by more than this
#: many pixels (a part that moves across the screen has nearly the same recent path at every depth of it)
CHOICE_MARGIN_PX = 1.0

#: anchor candidates beside the drawn end: rays through ``RING_DIRECTIONS`` pixels on each circle of these
#: radii (pixels) around it, every run of active voxels they cross a candidate as on the end's own ray (a
#: hand puts an end a few pixels short of, past or beside the emitter's tip, onto the band of voxels around it)
RING_PX, RING_DIRECTIONS = (3.0, 6.0, 9.0), 8

#: at most this many anchor candidates per stroke (those along the drawn end's own ray, then the ring's,
#: nearest circle first)
MAX_CANDIDATES = 64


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


def _rest_behind(act, stroke, stroke2d, camera, end: int, u) -> list:
    """``[(depth, fraction on), ...]``: for every run of active voxels along the ray of the stroke's end
    ``end`` (0 or -1 of the samples at ``u``), front to back, the fraction of the samples between the
    ends that lie on the field at the run's middle (the depth :func:`centre_anchors` and
    :func:`anchor_candidates` give an anchor there), a voxel either way, along their own rays."""
    w, h = stroke2d.canvas
    px = stroke2d.evaluate(u)
    o, d, dpu = camera.pixel_rays(px[[end]], w, h)
    near, far = camera.clipping_range
    v = float(np.max(act.grid.transform.voxel_size))
    rest = px[1:-1]
    out = []
    for _, _, z in _runs(act, o, d, dpu, t_min=near / dpu, t_max=far / dpu):
        zs = np.array([z - v, z, z + v])
        pts = camera.pixel_to_world(np.repeat(rest, len(zs), 0), np.tile(zs, len(rest)), w, h)
        on = _on_field(act, pts).reshape(len(rest), len(zs)).any(axis=1)
        out.append((z, float(on.mean())))
    return out


@dataclasses.dataclass(frozen=True)
class EmitPick:
    """How ``emit="auto"`` chose one stroke (:func:`choose_emissions`): ``kind`` ``"emitted"`` or
    ``"carried"``, and ``why``, a sentence for the result's ``emit_notes``."""

    kind: str
    why: str
    #: the ends the path decides among (:func:`settle_ends`): a stroke with both ends on the field and the
    #: rest off it (a trail whose old end crosses the character on screen?), or with one end on it and most
    #: of the rest on it too (a trail over the character's parts on screen?)
    ends: tuple = ()


def choose_emissions(lifted, emit: str, *, support=None, strokes2d=None, camera=None) -> tuple[list, list]:
    """The lifted strokes with their emissions as ``emit`` chooses, and why for each ``auto`` pick.

    ``auto`` makes emitted every unmarked open stroke with exactly one end on the field and at most
    :data:`AUTO_REST_OFF` of its samples between the ends on it, judged where the lift put them (the
    nearest surface along each ray).  A trail drawn behind an emitter hidden by a nearer part at the
    key (a far wing tip behind the body) lies on that nearer part on screen, so when the nearest
    surface fails only by the rest being on it, the rest is judged again at the depths an anchor
    there can take: the middle of every run of active voxels along the attached end's ray, a voxel
    either way (:func:`_rest_behind`).  A trail lies where its emitter is; the middle of a convex
    part is its widest slice, so a stroke drawn over that part stays as much on it there as at its
    front.  If at one of them at most that fraction is on the field, the stroke is emitted, and the
    sentence says at which depth.

    Parameters
    ----------
    lifted : sequence of Stroke
        The key strokes lifted (and snapped) at the key.
    emit : {"attr", "auto", "none"}
    support : SparseGrid or ActiveSet or None
        The motion cache's own grid at the key (the character and its halo; ``auto`` needs it; not the
        history window, whose wake lies under contrails drawn behind a moving part).
    strokes2d : sequence of Stroke2D or None
        The drawings (with ``camera``: the rest judged behind the nearest surface too).
    camera : Camera or None
        The camera at the key.

    Returns
    -------
    strokes : list of Stroke
    picks : list of EmitPick or None
        Per stroke, how ``auto`` chose it (None: the drawing's own mark, or ``attr`` / ``none``).
    """
    from ..core.strokes import Emission
    from ..draw.lift import ActiveSet

    if emit not in EMIT_CHOICES:
        raise StrokeError(f"emit must be one of {', '.join(EMIT_CHOICES)}, got {emit!r}")
    if emit == "none":
        return [s if s.emission is None else dataclasses.replace(s, emission=None) for s in lifted], [None] * len(
            lifted
        )
    if emit == "attr":
        return list(lifted), [None] * len(lifted)
    if support is None:
        raise StrokeError("emit='auto' needs the motion field at the key (a 3D cache)")
    act = support if isinstance(support, ActiveSet) else ActiveSet(support)
    out, picks = [], []
    for m, s in enumerate(lifted):
        if s.emission is not None or s.closed:
            out.append(s)
            picks.append(None)
            continue
        u = np.linspace(*s.domain, 33)
        on = _on_field(act, s.evaluate(u))
        rest = float(on[1:-1].mean())
        behind = []
        if on[0] != on[-1] and rest > AUTO_REST_OFF and strokes2d is not None and camera is not None:
            behind = _rest_behind(act, s, strokes2d[m], camera, 0 if on[0] else -1, u)
        ok = [(z, r) for z, r in behind if r <= AUTO_REST_OFF]
        if on[0] != on[-1] and (rest <= AUTO_REST_OFF or ok):
            end = "start" if on[0] else "end"
            out.append(dataclasses.replace(s, emission=Emission(end)))
            why = f"emitted from its {end}: that end is on the moving field, the other end and "
            if rest <= AUTO_REST_OFF:
                why += f"{1 - rest:.0%} of the rest off it"
            else:
                z, r = min(ok, key=lambda zr: zr[1])
                why += (
                    f"{1 - r:.0%} of the rest off it at depth {z:.3g}, the middle of a run of active voxels along "
                    f"that end's ray (at the nearest surface {rest:.0%} of the rest lies on the field: a part in "
                    "front of the emitter)"
                )
            picks.append(EmitPick("emitted", why))
        else:
            out.append(s)
            why = "both ends" if on[0] and on[-1] else "neither end" if not on[0] else "one end"
            on_rest = f", {rest:.0%} of the rest on it" if on[0] != on[-1] else ""
            if behind:
                on_rest += " (at the middles of the runs of active voxels along that end's ray: "
                on_rest += ", ".join(f"{r:.0%} at depth {z:.3g}" for z, r in behind) + ")"
            ends = ()
            if on[0] and on[-1]:
                # a trail whose old end crosses the character on screen: the ends' recent paths decide
                off = rest <= AUTO_REST_OFF
                if off:
                    on_rest = f", {rest:.0%} of the rest on it"
                elif strokes2d is not None and camera is not None:
                    zr = [x for e in (0, -1) for x in _rest_behind(act, s, strokes2d[m], camera, e, u)]
                    z, r = min(zr, key=lambda x: x[1], default=(0.0, 1.0))
                    off = r <= AUTO_REST_OFF
                    on_rest = (
                        f", {rest:.0%} of the rest on it at the nearest surface and {r:.0%} at depth {z:.3g}, the middle "
                        "of a run of active voxels along an end's ray"
                        if off
                        else ""
                    )
                ends = ("start", "end") if off else ()
            elif on[0] != on[-1]:
                # most of the rest on the field at every depth asked: a line drawn on the character, or a
                # trail over its parts on screen (the wasp's over its own wings); the end's recent path decides
                ends = ("start",) if on[0] else ("end",)
            picks.append(EmitPick("carried", f"carried: {why} on the moving field{on_rest}", ends))
    return out, picks


def settle_ends(lifted, picks, scores, *, width: float) -> tuple[list, list]:
    """The strokes geometry leaves open (``picks[m].ends``: both ends on the field and the rest off it, or
    one end on it and most of the rest on it too) emitted from the end whose recent path is the drawing,
    or left carried: ``(lifted, picks)``.

    A drawn trail is its emitter's recent path (:func:`choose_anchors`), so an end is the emitter when its
    best candidate's path lies within the trail distance goal (:data:`vdbflow.app.metrics.GOALS`, 1 % of
    the width on average: the measure the result is judged by) of the drawing and the other end's does
    not come within :data:`CHOICE_MARGIN_PX` of it; a line whose ends both sit on the character and whose
    ends' paths are not the drawing (an arc drawn over a part) stays carried.

    Parameters
    ----------
    lifted : list of Stroke
    picks : list of EmitPick or None
    scores : list of (dict of str to list of float) or None
        Per stroke, per end it was probed from, the path scores (pixels) of that end's candidate depths
        (:func:`path_scores`).
    width : float
        The image width, pixels.
    """
    from ..core.strokes import Emission
    from .metrics import GOALS

    tol = GOALS["trail_distance_mean"] * float(width)
    out, why = list(lifted), list(picks)
    for m, sc in enumerate(scores):
        if not sc or picks[m] is None:
            continue
        best = {e: float(np.min(v)) if len(v) else np.inf for e, v in sc.items()}
        end = min(best, key=best.get)
        other = min((v for e, v in best.items() if e != end), default=np.inf)
        told = ", ".join(f"{e} {v:.3g} px" for e, v in best.items())
        need = f"within {tol:.3g} px, 1 % of the width"
        if len(best) > 1:
            need += f", and the other end's more than {CHOICE_MARGIN_PX:g} px further"
        seen = picks[m].why.removeprefix("carried: ")
        if best[end] <= tol and other - best[end] > CHOICE_MARGIN_PX:
            out[m] = dataclasses.replace(lifted[m], emission=Emission(end))
            why[m] = EmitPick(
                "emitted",
                f"emitted from its {end}: {seen}, but that end's recent path is the drawing (on average {told} from "
                f"it; an emitter's is {need})",
            )
        else:
            which = "neither end's recent path is" if len(best) > 1 else "that end's recent path is not"
            why[m] = EmitPick(
                "carried",
                f"{picks[m].why}, and {which} the drawing (on average {told} from it; an emitter's is {need})",
            )
    return out, why


def _anchor_index(stroke) -> int:
    return 0 if stroke.emission.end == "start" else stroke.count - 1


def with_anchor_depth(stroke, camera, px, z_old: float, z_new: float, w: float, h: float):
    """``stroke`` with its anchor control point moved along its pixel's ray from depth ``z_old`` to
    ``z_new``; with a pinhole camera its weight is scaled by ``z_old / z_new``, so the key stroke still
    projects exactly onto the drawing."""
    i = _anchor_index(stroke)
    pts = stroke.points.copy()
    pts[i] = camera.pixel_to_world(px, np.array([z_new]), w, h)[0]
    wts = stroke.weights.copy()
    if camera.projection == "perspective":
        wts[i] *= z_old / z_new
    return stroke.replace(points=pts, weights=wts)


def _runs(act, o, d, dpu, *, t_min, t_max) -> list:
    """The depths ``(entry, exit, middle)`` of every run of active voxels along one ray (at most 16), front first."""
    from ..draw.lift import active_entries, first_transition

    ent = active_entries(act, o, d, t_min=t_min, t_max=t_max)[0]
    ent = ent[np.isfinite(ent)]
    if not len(ent):
        return []
    x, ok = first_transition(act, np.repeat(o, len(ent), 0), np.repeat(d, len(ent), 0), t_min=ent + 1e-9, active=False)
    f = float(dpu[0])
    return [(float(e) * f, float(xx) * f, 0.5 * (float(e) + float(xx)) * f) for e, xx, k in zip(ent, x, ok) if k]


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
    support : SparseGrid or ActiveSet
        The field the points are carried through, at the key.
    voxel_size : float
    """
    from ..draw.lift import ActiveSet, first_transition

    act = support if isinstance(support, ActiveSet) else ActiveSet(support)
    out = list(lifted)
    w, h = strokes2d[0].canvas if strokes2d else (1.0, 1.0)
    for m, (s, s2) in enumerate(zip(lifted, strokes2d)):
        if s.emission is None or s2.depth is not None:
            continue
        i = _anchor_index(s)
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
        out[m] = with_anchor_depth(s, camera, px, z, z_new, w, h)
    return out


@dataclasses.dataclass(frozen=True)
class AnchorCandidates:
    """One emitted stroke's anchor candidates (:func:`anchor_candidates`): candidate ``c`` is at depth
    ``depths[c]`` along the ray through pixel ``pixels[c]``; candidate 0 is the lifted (and centred)
    anchor, on the drawn end's own ray; ``ring[c]``: on a ray through a pixel beside the drawn end;
    ``points[c]`` its world position there (by the key's camera)."""

    #: (C, 2) pixels of the key's canvas
    pixels: np.ndarray
    #: (C,) depths along their rays
    depths: np.ndarray
    #: (C,) bool
    ring: np.ndarray
    #: (C, 3) world positions
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.depths)

    def offset_px(self, c: int) -> float:
        """How far candidate ``c``'s pixel is from the drawn end's (candidate 0's), pixels."""
        return float(np.linalg.norm(self.pixels[c] - self.pixels[0]))


def _run_depths(act, o, d, dpu, camera, voxel_size: float) -> list:
    """``[(entry, exit, depth), ...]``: the middle of every run of active voxels along one ray, front to
    back, and in a run thicker than :data:`THICK_RUN` voxels a depth every :data:`RUN_STEP` voxels through
    it (parts that touch along the ray make one run: a wing tip just behind the body)."""
    near, far = camera.clipping_range
    out = []
    for z_in, z_out, z in _runs(act, o, d, dpu, t_min=near / dpu, t_max=far / dpu):
        step = RUN_STEP * voxel_size
        inner = np.arange(z_in + step, z_out - step / 2, step) if z_out - z_in > THICK_RUN * voxel_size else []
        out.extend((z_in, z_out, float(y)) for y in [z, *inner])
    return out


def anchor_candidates(
    lifted, strokes2d, camera, field, *, voxel_size: float, depth_image: bool = False, ring_px=None
) -> list:
    """Per stroke, the points its anchor may take: ``None`` (a carried stroke, or one whose drawing gives
    its depth), else an :class:`AnchorCandidates`: first the lifted (and centred) anchor, today's
    front-surface choice, then along the drawn end's own ray the middle of every other run of active
    voxels of the key's own grid ``field`` (the character and its halo) that it crosses, front to back,
    and in a run thicker than :data:`THICK_RUN` voxels a depth every :data:`RUN_STEP` voxels through it
    (parts that touch along the ray make one run: a wing tip just behind the body); then the same along
    the rays through :data:`RING_DIRECTIONS` pixels on each circle of ``ring_px`` pixels around the drawn
    end (a candidate within a voxel of one before it left out), at most :data:`MAX_CANDIDATES` in all.

    A plain 2D key cannot say which surface along the ray its end belongs to: a wing tip hidden behind
    the body at the key lies on the second run, the body on the first.  Nor is its end drawn exactly on
    the emitter: a few pixels short of the tip, past it or beside it, it lies on the band of voxels the
    export puts around the tip, which does not move as the tip does.  :func:`choose_anchors` picks
    among them by the candidates' recent paths.

    Parameters
    ----------
    lifted : list of Stroke
    strokes2d : list of Stroke2D
    camera : Camera
        The camera at the key.
    field : SparseGrid or ActiveSet
    voxel_size : float
    depth_image : bool
        The anchors were lifted onto a depth image (``z0`` is the visible surface's depth, not a
        run's middle): the run of voxels ``z0`` lies in, within a voxel, is that surface, not another.
    ring_px : sequence of float or None
        The radii of the circles of pixels around the drawn end (None: :data:`RING_PX`; ``()``: its own
        ray only).
    """
    from ..draw.lift import ActiveSet

    ring_px = RING_PX if ring_px is None else ring_px
    act = field if isinstance(field, ActiveSet) else ActiveSet(field)
    a = 2 * np.pi * np.arange(RING_DIRECTIONS) / RING_DIRECTIONS
    around = np.concatenate([np.zeros((0, 2)), *(r * np.column_stack([np.cos(a), np.sin(a)]) for r in ring_px)])
    out = []
    for s, s2 in zip(lifted, strokes2d):
        if s.emission is None or s2.depth is not None:
            out.append(None)
            continue
        w, h = s2.canvas
        i = _anchor_index(s)
        end = np.asarray(s2.points[i], dtype=np.float64)
        o, d, dpu = camera.pixel_rays(end[None], w, h)
        z0 = float(camera.world_to_screen(s.points[i : i + 1])[1][0])
        zs = [z0]
        for z_in, z_out, z in _run_depths(act, o, d, dpu, camera, voxel_size):
            if depth_image and z_in - voxel_size <= z0 <= z_out + voxel_size:
                continue  # the visible surface the depth image gave
            if all(abs(z - x) > 2 * voxel_size for x in zs):
                zs.append(z)
        pix = [end] * len(zs)
        xyz = list(camera.pixel_to_world(np.repeat(end[None], len(zs), 0), np.array(zs), w, h))
        n_ray = len(zs)
        for q in end + around:
            if len(zs) >= MAX_CANDIDATES:
                break
            o, d, dpu = camera.pixel_rays(q[None], w, h)
            for _, _, z in _run_depths(act, o, d, dpu, camera, voxel_size):
                p = camera.pixel_to_world(q[None], np.array([z]), w, h)[0]
                if len(zs) < MAX_CANDIDATES and np.min(np.linalg.norm(np.array(xyz) - p, axis=1)) > voxel_size:
                    zs.append(z)
                    pix.append(q)
                    xyz.append(p)
        ring = np.arange(len(zs)) >= n_ray
        out.append(
            AnchorCandidates(
                np.array(pix, dtype=np.float64).reshape(-1, 2),
                np.array(zs, np.float64),
                ring,
                np.array(xyz, dtype=np.float64).reshape(-1, 3),
            )
        )
    return out


def candidate_points(candidates) -> np.ndarray:
    """The world positions of every candidate but the first (the anchors' own), in stroke order: (C, 3)."""
    pts = [c.points[1:] for c in candidates if c is not None]
    return np.concatenate([np.zeros((0, 3)), *pts]) if pts else np.zeros((0, 3))


def recent_screen_path(path_px, key_index: int, length_px: float) -> np.ndarray:
    """The stretch of a screen path (S, D) back from sample ``key_index`` as long as ``length_px`` on screen
    (its first two columns, pixels; more columns, a depth, are carried along), all of it before the key
    if shorter: (K, D), the key first (:func:`vdbflow.app.metrics.stretch_back`, as the metrics' recent
    path is cut)."""
    from .metrics import stretch_back

    q = np.asarray(path_px, dtype=np.float64)[: int(key_index) + 1][::-1]
    q = q[np.all(np.isfinite(q), axis=1)]
    return stretch_back(q, length_px, columns=2)


def _air(emission, camera, times):
    """What moves what ``emission`` emitted (:func:`vdbflow.draw.emit.air_for`); for the camera's air,
    with the camera track's matrices at ``times``."""
    from ..draw.emit import air_for

    if emission.air_kind != "camera":
        return air_for(emission, None, None)
    t = np.asarray(times, dtype=np.float64)
    return air_for(emission, t, np.stack([camera.at(float(x)).camera_to_world for x in t]))


def path_scores(emission, stroke2d, path, times, key_index: int, *, camera, image_size) -> tuple[list, list]:
    """How well each candidate's recent path matches the drawing: ``(scores, stretches)``, per column of
    ``path`` (S, E, 3; the key at ``key_index``) the symmetric mean distance in pixels between the drawing
    and the stretch of what the candidate emitted before the key, moved by ``emission``'s air to the key
    and seen by the key's camera held still, kept as far back as the drawing is long on screen
    (``inf`` if under two samples), and that stretch (pixels x, y and depth, the key first)."""
    from .metrics import polyline_length, symmetric_trail_distance

    t = np.asarray(times, dtype=np.float64)
    k = int(key_index)
    t_key = float(t[k])
    cam = camera.at(t_key)
    w, h = (float(v) for v in image_size)
    air = _air(emission, camera, t[: k + 1])
    drawn = stroke2d.evaluate(stroke2d.sample_params(32))
    length = polyline_length(drawn)
    scores, seen = [], []
    for j in range(np.asarray(path).shape[1]):
        a = np.asarray(path)[: k + 1, j]
        at_key = air(a, t[: k + 1], np.full(k + 1, t_key))
        px, z = cam.world_to_pixel(at_key, w, h)
        stretch = recent_screen_path(np.column_stack([px, z]), k, length)
        d = symmetric_trail_distance(drawn, stretch[:, :2], w)[0] * w if len(stretch) >= 2 else np.inf
        scores.append(d if np.isfinite(d) else np.inf)
        seen.append(stretch)
    return scores, seen


def _shifted_scores(stroke2d, stretches, end_px, width: float) -> np.ndarray:
    """Each candidate's recent path on screen (``stretches``, the key first) moved so that it starts at
    the drawn end ``end_px``, scored against the drawing as :func:`path_scores` does (pixels)."""
    from .metrics import symmetric_trail_distance

    drawn = stroke2d.evaluate(stroke2d.sample_params(32))
    out = []
    for q in stretches:
        if len(q) < 2:
            out.append(np.inf)
            continue
        xy = q[:, :2] - q[0, :2] + np.asarray(end_px, dtype=np.float64)
        d = symmetric_trail_distance(drawn, xy, width)[0] * width
        out.append(d if np.isfinite(d) else np.inf)
    return np.array(out, dtype=np.float64).reshape(-1)


def choose_anchors(lifted, strokes2d, candidates, times, paths, key_index: int, *, camera, image_size):
    """Which candidate each emitted anchor takes: the one whose recent path matches the drawing.

    An emitted stroke says itself where its anchor is: its drawing is the emitter's recent path.  So
    each candidate (:func:`anchor_candidates`) is traced back from the key through the field (its
    trajectory in ``paths``), what it emitted is moved by the stroke's air to the key and projected
    with the key's camera held still, the stretch back from the key as long as the drawing is kept
    (the default trail's rule, :func:`vdbflow.draw.emit.path_trail`), and its symmetric mean
    distance to the drawing (:func:`vdbflow.app.metrics.symmetric_trail_distance`, in pixels) is the
    score.  Along the drawn end's own ray the lowest wins if it beats the first by more than
    :data:`CHOICE_MARGIN_PX`; then a candidate beside the drawn end (``ring``) wins if it beats that
    one by more than :data:`CHOICE_MARGIN_PX` too, both as it is and with its recent path moved on
    screen to start at the drawn end (on a part that moves as one a point beside the end has the end's
    path shifted: a shift toward the drawing does not make it the emitter), so that an end drawn on
    the emitter keeps its own ray's anchor.  With one candidate, or no path before the key, the first (the front surface) is kept.

    Parameters
    ----------
    lifted, strokes2d : list of Stroke, list of Stroke2D
    candidates : list of (AnchorCandidates or None)
        Per stroke, its candidates (:func:`anchor_candidates`).
    times : ndarray of shape (S,)
        Increasing seconds of the paths' samples.
    paths : list of (ndarray of shape (S, E_m, 3)) or None
        Per stroke with candidates, the candidates' trajectories (the key at ``key_index``).
    key_index : int
    camera : CameraTrack
    image_size : (float, float)

    Returns
    -------
    choice : list of int
        Per stroke, the chosen candidate (0: today's anchor).
    notes : list of str
        Per stroke, a sentence saying what was chosen and why, and for a candidate beside the drawn end how
        far from it ("" when its own ray's first candidate won and that ray crosses one surface).
    stretches : list of (ndarray of shape (K, 3)) or None
        Per stroke, the chosen candidate's stretch as the key's camera sees it: pixels x, y and depth,
        the key first (for :func:`onto_recent_path`).
    """
    t = np.asarray(times, dtype=np.float64)
    k = int(key_index)
    choice, notes, stretches = [0] * len(lifted), [""] * len(lifted), [None] * len(lifted)
    for m, (c, s, s2) in enumerate(zip(candidates, lifted, strokes2d)):
        if c is None or paths[m] is None:
            continue
        zs, on_ray = c.depths, np.flatnonzero(~c.ring)
        if k < 1:
            if len(on_ray) > 1:
                notes[m] = f"anchor at depth {zs[0]:.3g}, the front surface (no path before the key to choose by)"
            continue
        scores, seen = path_scores(s.emission, s2, paths[m], t, k, camera=camera, image_size=image_size)
        scores = np.asarray(scores, dtype=np.float64)
        j = int(on_ray[np.argmin(scores[on_ray])])
        if j and not scores[0] - scores[j] > CHOICE_MARGIN_PX:
            j = 0  # within a pixel the recent paths do not tell the depths apart: the first (the run's middle)
        best_ray = j
        if c.ring.any():
            # a candidate beside the drawn end must match the drawing both as it is and moved onto the drawn
            # end on screen: on a part that moves as one, a point beside the end has the end's path, only
            # shifted, and a shift toward the drawing is no sign of the emitter
            ring = np.flatnonzero(c.ring)
            shifted = _shifted_scores(s2, [seen[x] for x in ring], c.pixels[0], float(image_size[0]))
            worse = np.maximum(scores[ring], shifted)
            r = int(ring[np.argmin(worse)])
            if scores[j] - float(np.min(worse)) > CHOICE_MARGIN_PX:
                j = r  # an end drawn a few pixels off the emitter: a point beside it moves as the drawing says
        choice[m] = j
        stretches[m] = seen[j] if np.isfinite(scores[j]) else None
        ray_note = ""
        if len(on_ray) > 1:
            others = ", ".join(f"{zs[x]:.3g}: {scores[x]:.3g} px" for x in on_ray)
            ray_note = (
                f"{'anchor' if j == best_ray else 'the best'} at depth {zs[best_ray]:.3g}"
                f"{' (the front surface)' if best_ray == 0 else ''}, of {len(on_ray)} surfaces along "
                f"its ray the one whose recent path matches the drawing best ({others})"
            )
        if j != best_ray:
            dx, dy = c.pixels[j] - c.pixels[0]
            notes[m] = (
                f"anchor {c.offset_px(j):.3g} px from the drawn end ({dx:+.3g}, {dy:+.3g} px), at depth {zs[j]:.3g}: "
                f"of {int(c.ring.sum())} candidates on rays through pixels "
                f"{min(RING_PX):g}-{max(RING_PX):g} px around the drawn end, the one whose recent path matches the "
                f"drawing best ({scores[j]:.3g} px as it is, {shifted[ring == j][0]:.3g} px moved onto the drawn end, "
                f"both more than {CHOICE_MARGIN_PX:g} px closer than {scores[best_ray]:.3g} px on its own ray)"
                + (f"; {ray_note}" if ray_note else "")
            )
        else:
            notes[m] = ray_note
    return choice, notes, stretches


def onto_recent_path(stroke, stroke2d, camera, stretch):
    """An emitted stroke's drawn control points (all but its anchor) lifted onto its anchor's recent path.

    The drawing is what the emitter left behind before the key; where the drawing gives no depth, each
    control point takes the depth of the point of ``stretch`` (:func:`choose_anchors`: the anchor's
    recent path as the key's camera sees it, pixels and depth) nearest it on screen.  Its pixel stays
    and, with a pinhole camera, its weight is scaled by old / new depth, so the key stroke still
    projects exactly onto the drawing.  The first lift put them on whatever the field held along their
    rays (the body in front of a hidden wing tip, the wake behind it): on the flap shot's plain key the
    far wing's contrail lay at depths 45-61 where the tip's path is at 63-71, and the drawn part, still
    in the air, then slid against the path on screen as the camera moved.

    Parameters
    ----------
    stroke : Stroke
    stroke2d : Stroke2D
    camera : Camera
        The camera at the key.
    stretch : ndarray of shape (K, 3)
        Pixel x, y and depth along the path.
    """
    q = np.asarray(stretch, dtype=np.float64)
    if q.ndim != 2 or len(q) < 2:
        return stroke
    i = _anchor_index(stroke)
    w, h = stroke2d.canvas
    px = stroke2d.points
    z_old = np.asarray(camera.world_to_screen(stroke.points)[1], dtype=np.float64)
    near = np.argmin(np.linalg.norm(px[:, None, :] - q[None, :, :2], axis=2), axis=1)
    z_new = q[near, 2].copy()
    z_new[i] = z_old[i]
    if not np.all(np.isfinite(z_new) & (z_new > 0)):
        return stroke
    pts = camera.pixel_to_world(px, z_new, w, h)
    pts[i] = stroke.points[i]
    wts = stroke.weights.copy()
    if camera.projection == "perspective":
        wts = wts * z_old / z_new
        wts = wts / wts.max()
    return stroke.replace(points=pts, weights=wts)


def extended_back(times, xyz, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """An anchor's trajectory with one sample ``seconds`` before its first, on the straight line its
    first velocity (its first step) points back along: ``(times (S + 1,), xyz (S + 1, 3))``.

    Nothing before the cache's first grid moves the anchor, but the emitter was there before: a trail
    at the start of the advected span is made of what it emitted over the ``T`` seconds before, and
    without this sample those would all sit at the first position (the trail collapsing to a point at
    the first frame and growing back over ``T``).  One sample suffices: the trail interpolates linearly
    between samples.  A trajectory of one sample is returned as it is.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    a = np.asarray(xyz, dtype=np.float64).reshape(len(t), 3)
    if len(t) < 2 or not seconds > 0:
        return t, a
    v = (a[1] - a[0]) / (t[1] - t[0])
    return np.concatenate([[t[0] - float(seconds)], t]), np.concatenate([(a[0] - float(seconds) * v)[None], a])


def anchors(strokes) -> np.ndarray:
    """The attached ends of the emitted ``strokes`` (in order), shape (E, 3)."""
    pts = [s.evaluate([s.domain[0] if s.emission.end == "start" else s.domain[1]])[0] for s in strokes if s.emission]
    return np.array(pts, dtype=np.float64).reshape(-1, 3)


#: per camera (by identity, held weakly), the last times it was asked at and its cameras there
_CAMERA_STACKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _cameras_at(camera, times):
    """``camera`` (a Camera or CameraTrack) at each of ``times`` (S,), as a
    :class:`~vdbflow.core.camera.CameraStack`: made once for the emitted strokes of one result, which
    share their camera and times."""
    from ..core.camera import CameraStack

    t = np.asarray(times, dtype=np.float64).reshape(-1)
    key = t.tobytes()
    try:
        got = _CAMERA_STACKS.get(camera)
    except TypeError:
        # a camera that cannot be held weakly, made each call: none of vdbflow's (Camera and
        # CameraTrack are weak-referenceable; none in the emit tests or the demos comes here), a
        # caller's duck-typed one (an ``at`` and ``times`` without ``__weakref__``: ``__slots__``)
        return CameraStack.at(camera, t)
    if got is not None and got[0] == key:
        return got[1]
    stack = CameraStack.at(camera, t)
    _CAMERA_STACKS[camera] = (key, stack)
    return stack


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
        ``stroke`` with ``emission.trail`` the duration at the key (the drawn part's).
    note : str
        How the duration was chosen.
    seconds : ndarray of shape (S,)
        The trail's duration at every sample: ``emission.trail`` throughout when the key frame gives it,
        else :func:`vdbflow.draw.emit.follow_trail` (the drawn length kept on screen).
    """
    from ..core.camera import world_to_pixel_each
    from ..draw.emit import TRAIL_RANGE, drawn_arc, drawn_at_ages, follow_trail, path_trail, trail_positions
    from ..draw.refit import MAX_SAMPLES_PER_STROKE, insert_knots, refit_stroke, sample_params

    e = stroke.emission
    t = np.asarray(times, dtype=np.float64)
    t_key = float(t[key_index])
    air = _air(e, camera, t)
    arc = drawn_arc(stroke2d)  # the drawing's arc-length table, asked below at three sets of ages
    length = arc[2]
    w, h = image_size
    if e.trail is not None:
        trail, note = e.trail, f"{e.trail:g} s (from the key frame)"
    else:
        # where what the anchor emitted at each time is at the key (moved by the air), as the key's
        # camera held still sees it: the drawn length along that path is the default duration
        a = np.asarray(anchor_xyz, dtype=np.float64)
        at_key = air(a, t, np.full(len(t), t_key))
        path = camera.at(t_key).world_to_pixel(at_key, w, h)[0]
        trail, why = path_trail(length, t, path, key_index)
        note = f"{trail:.3g} s at the key by default ({why})"
    dt = float(np.median(np.diff(t))) if len(t) > 1 else trail
    ta, xa = extended_back(t, anchor_xyz, TRAIL_RANGE[1] if e.trail is None else trail)
    if e.trail is None:
        # the duration follows the emitter: at each time, the trail keeps the drawn length on screen
        fine = np.linspace(0.0, 1.0, 257)
        _, drawn_fine, _ = drawn_at_ages(stroke2d, stroke, fine, e.end, arc=arc)

        cams = _cameras_at(camera, t)

        def project(xyz, ts):
            i = np.minimum(np.searchsorted(t, ts), len(t) - 1)
            stack = cams.take(i) if np.array_equal(t[i], ts) else [camera.at(float(x)) for x in ts]
            return world_to_pixel_each(stack, xyz, w, h)

        seconds = follow_trail(
            ta,
            xa,
            drawn_fine,
            fine,
            key_time=t_key,
            key_trail=trail,
            project=project,
            air=air,
            times=t,
            known_from=t[0],
        )
        note += f"; then {seconds.min():.3g}-{seconds.max():.3g} s, keeping the drawn length (follows the emitter)"
    else:
        seconds = np.full(len(t), float(trail))
    m = len(sample_params(stroke2d, settings["sample_spacing_px"]))
    m = int(min(max(m, math.ceil(float(seconds.max()) / dt) + 1), MAX_SAMPLES_PER_STROKE))
    ages = np.linspace(0.0, 1.0, m)
    u, drawn, _ = drawn_at_ages(stroke2d, stroke, ages, e.end, arc=arc)
    xyz = trail_positions(ta, xa, drawn, ages, ages, key_time=t_key, trail=seconds, key_trail=trail, air=air, times=t)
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
    # the anchor's sample weighs ten times the rest together: the trail starts on its emitter (the same
    # weights at every sample: one row)
    weights = np.ones(m)
    weights[0 if e.end == "start" else -1] = 10 * m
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
    return curves, dataclasses.replace(stroke, emission=dataclasses.replace(e, trail=float(trail))), note, seconds

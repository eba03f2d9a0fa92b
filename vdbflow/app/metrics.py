"""Coherence measures of strokes over time, in screen space on the evaluated curves.

This module owns the measures of strokes over time, each per stroke per frame,
on the pixel polylines of the strokes' evaluated curves as the current camera
sees them:

* **arc ratio** -- the stroke's screen arc length divided by its arc length at
  the key frame (1 = unchanged; a stroke that folds up shrinks, one that is
  torn apart stretches);
* **cusps** -- sharp turns (:func:`count_cusps`): the polyline is resampled at
  equal arc-length steps of ``spacing`` (0.25 % of the image width); a cusp is
  a place where the direction of one step and that of a later step at most
  ``window`` (1 % of the width) further along differ by more than ``angle``
  (120 degrees); overlapping or touching such turns are one cusp;
* **trail distance** -- for a stroke that trails an emitter (a contrail behind
  a wing tip) whose **true** path is given (the scene's own geometry, never a
  carried point): the emitter's recent path (:func:`recent_path_seconds`: its
  world path over the last ``T`` seconds, the stroke's trail duration)
  projected with the current camera, and the *symmetric* mean distance between
  it and the stroke's curve (:func:`symmetric_trail_distance`: the larger of the
  mean distance from the curve to the path and that from the path to the
  curve, so a trail that is short, or that covers only part of the path, does
  not pass), as a fraction of the image width; both directed means are kept;
* **anchor drift** -- the distance on screen from the stroke's attached end
  (the emitted end; for a carried stroke the end nearer the emitter at the
  key) to where the emitter is now, as a fraction of the width;
* **emitter cusps** -- the cusps of the emitter's own recent path on screen,
  the baseline for the stroke's cusps;
* **key error** -- at the key frame, the largest distance (both ways) in
  pixels between the measured curve and the drawing.

``T`` is the stroke's trail duration when given (an emitted stroke's: one
number, or one per frame for a duration that follows the emitter, as the
result's ``emit_trail_seconds`` holds it), else the time the emitter took, back
from the key, to travel the key-frame stroke's length in 3D
(:func:`seconds_for_length`).  "More than ``T`` from the key" is judged with the
frame's own ``T``.  :data:`GOALS` and :func:`goal_checks`
say what a result must meet (issue 21's goals).

:func:`coherence_metrics` computes them all from strokes per frame, a camera
track and the image size; :func:`result_metrics` from an
:class:`~vdbflow.io.result.AdvectResult`.  :meth:`CoherenceMetrics.summary` is the
digest the demo's report and ``summary.json`` carry.  Pure numpy: strokes and
cameras are only asked for ``evaluate``/``sample_params`` and ``world_to_pixel``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import MetricsError

__all__ = [
    "polyline_length",
    "resample_polyline",
    "count_cusps",
    "cusp_spans",
    "stretch_back",
    "recent_path",
    "recent_path_seconds",
    "seconds_for_length",
    "distance_to_polyline",
    "trail_distance",
    "symmetric_trail_distance",
    "GOALS",
    "goal_checks",
    "stroke_polyline",
    "CoherenceMetrics",
    "coherence_metrics",
    "result_metrics",
    "CUSP_ANGLE",
    "CUSP_WINDOW",
    "CUSP_SPACING",
]

#: a cusp turns by more than this many degrees ...
CUSP_ANGLE = 120.0
#: ... within this fraction of the image width ...
CUSP_WINDOW = 0.01
#: ... measured on a polyline resampled at this fraction of the width
CUSP_SPACING = 0.0025

#: what an emitted trail must meet (fractions of the image width; see :func:`goal_checks`):
#: its symmetric distance to the emitter's recent path on average over the clip and at any frame
#: more than ``T`` from the key; frames with cusps at most those of the emitter's own recent path
#: plus ``cusp_frames_over_emitter``; the arc length within ``arc_ratio`` x the key's at every frame;
#: at the key, the curve within ``key_error_px`` pixels of the drawing
GOALS = {
    "trail_distance_mean": 0.01,
    "trail_distance_max_after": 0.025,
    "cusp_frames_over_emitter": 2,
    "arc_ratio": (0.5, 2.0),
    "key_error_px": 0.5,
}


def _polyline(px, what: str = "polyline") -> np.ndarray:
    p = np.asarray(px, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise MetricsError(f"{what}: expected points of shape (M, 2) or (M, 3), got {p.shape}")
    return p[np.all(np.isfinite(p), axis=1)]


def polyline_length(px) -> float:
    """Arc length of a polyline ``(M, D)``; non-finite points are dropped first."""
    p = _polyline(px)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def resample_polyline(px, spacing: float) -> np.ndarray:
    """Points at equal arc-length steps ``spacing`` along a polyline, both ends kept: (K, D).

    The last step is the remainder (shorter than ``spacing``).  Repeated points
    are ignored; a polyline shorter than one step gives its two ends.
    """
    s = float(spacing)
    if not (s > 0 and math.isfinite(s)):
        raise MetricsError(f"the resampling spacing must be positive, got {spacing!r}")
    p = _polyline(px)
    if len(p) < 2:
        return p.copy()
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 0])
    p, seg = p[keep], seg[seg > 0]
    if len(p) < 2:
        return p[:1].copy()
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(math.floor(cum[-1] / s))
    if n > 10_000_000:
        raise MetricsError(f"resampling a polyline of length {cum[-1]:g} at {s:g} needs {n} points")
    at = np.arange(n + 1) * s
    if cum[-1] - at[-1] > 1e-9 * max(1.0, cum[-1]):
        at = np.concatenate([at, cum[-1:]])
    return np.stack([np.interp(at, cum, p[:, d]) for d in range(p.shape[1])], axis=1)


def cusp_spans(
    px, width: float, *, angle: float = CUSP_ANGLE, window: float = CUSP_WINDOW, spacing: float = CUSP_SPACING
) -> list[tuple[int, int]]:
    """The cusps of a screen polyline as ``(first, last)`` point index spans of its resampling.

    The polyline ``(M, 2)`` (pixels) is resampled at ``spacing * width``
    (:func:`resample_polyline`).  Step ``i`` goes from point ``i`` to ``i+1``.
    Steps ``i < j`` with ``j - i <= max(1, floor(window / spacing))`` whose
    directions differ by more than ``angle`` degrees mark points ``i+1..j``
    as turning; every maximal run of marked points is one cusp.  So a sharp
    corner is one cusp, a 180-degree hairpin is one cusp, and corners closer
    together than the window count once.
    """
    w = float(width)
    if not (w > 0 and math.isfinite(w)):
        raise MetricsError(f"the image width must be positive, got {width!r}")
    q = resample_polyline(px, spacing * w)
    if len(q) < 3:
        return []
    d = np.diff(q, axis=0)
    # the last step may be a tiny remainder whose direction is noise: fold it into the previous one
    if len(d) > 2 and np.linalg.norm(d[-1]) < 0.5 * spacing * w:
        d = np.concatenate([d[:-2], d[-2:].sum(axis=0, keepdims=True)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    m = max(1, int(math.floor(window / spacing + 1e-9)))
    cos_lim = math.cos(math.radians(float(angle)))
    marked = np.zeros(len(d) + 1, bool)
    for k in range(1, m + 1):
        if k >= len(d):
            break
        c = np.einsum("ij,ij->i", d[:-k], d[k:])
        for i in np.nonzero(c < cos_lim)[0]:
            marked[i + 1 : i + k + 1] = True
    if not marked.any():
        return []
    v = np.concatenate([[0], marked.astype(np.int8), [0]])
    starts = np.nonzero(np.diff(v) == 1)[0]
    stops = np.nonzero(np.diff(v) == -1)[0] - 1
    return list(zip(starts.tolist(), stops.tolist()))


def count_cusps(px, width: float, **options) -> int:
    """How many cusps a screen polyline has (see :func:`cusp_spans` for the definition and options)."""
    return len(cusp_spans(px, width, **options))


def _path(times, xyz_ws) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    x = np.asarray(xyz_ws, dtype=np.float64)
    if x.shape != (len(t), 3) or len(t) < 1:
        raise MetricsError(f"a path needs times (T,) and positions (T, 3), got {t.shape} and {x.shape}")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise MetricsError("path times must be increasing")
    return t, x


def stretch_back(pts, length: float, *, columns: int | None = None) -> np.ndarray:
    """The first stretch of a polyline ``pts`` (K, D) as long as ``length``, measured on its first
    ``columns`` columns (default all; the rest are carried along), the far end interpolated: all of
    it if shorter, its first point if ``length`` is not positive."""
    pts = np.asarray(pts, dtype=np.float64)
    if len(pts) < 2:
        return pts
    seg = np.linalg.norm(np.diff(pts[:, :columns], axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(np.searchsorted(cum, length, side="left"))
    if n >= len(pts):
        return pts
    if n == 0:
        return pts[:1]
    f = (length - cum[n - 1]) / seg[n - 1]
    tail = pts[n - 1] + f * (pts[n] - pts[n - 1])
    return np.concatenate([pts[:n], tail[None]])


def recent_path(times, xyz_ws, now: float, length: float) -> np.ndarray:
    """The stretch of a path back from ``now`` as long as ``length`` (world units): (K, 3), newest first.

    ``times`` (T,) increasing and ``xyz_ws`` (T, 3) sample the path; the
    position at ``now`` and at the far end are interpolated linearly.  If the
    path before ``now`` is shorter than ``length``, all of it is returned.
    """
    t, x = _path(times, xyz_ws)
    now = float(now)
    head = np.array([np.interp(now, t, x[:, d]) for d in range(3)])
    back = x[t < now][::-1]
    return stretch_back(np.concatenate([head[None], back]), length)


def recent_path_seconds(times, xyz_ws, now: float, seconds: float) -> np.ndarray:
    """Where a path was over ``[now - seconds, now]``: (K, 3), newest first.

    ``times`` (T,) increasing and ``xyz_ws`` (T, 3) sample the path; both ends
    are interpolated linearly (clamped to the path's first and last samples).
    """
    t, x = _path(times, xyz_ws)
    now, lo = float(now), float(now) - max(float(seconds), 0.0)
    inner = x[(t > lo) & (t < now)][::-1]
    ends = [np.array([np.interp(v, t, x[:, d]) for d in range(3)]) for v in (now, lo)]
    return np.concatenate([ends[0][None], inner, ends[1][None]])


def seconds_for_length(times, xyz_ws, now: float, length: float) -> float:
    """How many seconds back from ``now`` the path took to travel ``length`` (world units);
    all of the path's time before ``now`` if it is shorter."""
    t, x = _path(times, xyz_ws)
    now = float(now)
    head = np.array([np.interp(now, t, x[:, d]) for d in range(3)])
    keep = t < now
    pts = np.concatenate([head[None], x[keep][::-1]])
    ts = np.concatenate([[now], t[keep][::-1]])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    if len(pts) < 2 or cum[-1] <= length:
        return float(now - ts[-1])
    return float(now - np.interp(float(length), cum, ts))


def distance_to_polyline(points, polyline) -> np.ndarray:
    """Distance from each point ``(N, D)`` to the nearest point of a polyline ``(M, D)``: (N,)."""
    p = _polyline(points, "points")
    q = _polyline(polyline)
    if len(q) == 0:
        raise MetricsError("distance to an empty polyline")
    if len(q) == 1:
        return np.linalg.norm(p - q[0], axis=1)
    a, b = q[:-1], q[1:]
    ab = b - a
    ll = np.einsum("ij,ij->i", ab, ab)
    out = np.empty(len(p))
    for lo in range(0, len(p), 512):  # (chunk, segments) at a time: bounded memory
        pp = p[lo : lo + 512, None, :]
        f = np.einsum("nij,ij->ni", pp - a[None], ab) / np.where(ll > 0, ll, 1.0)
        f = np.clip(f, 0.0, 1.0)
        gap = pp - (a[None] + f[..., None] * ab[None])
        out[lo : lo + 512] = np.sqrt(np.einsum("nij,nij->ni", gap, gap).min(axis=1))
    return out


def trail_distance(curve_px, path_px, width: float, *, spacing: float = 0.005) -> float:
    """Mean distance from a curve to a path (both pixel polylines), as a fraction of ``width``.

    The curve is resampled at equal arc-length steps (``spacing * width``,
    0.5 % of the width) so the mean weighs every part of it by its length, not
    by its parameter.
    NaN when either is empty.
    """
    w = float(width)
    c = resample_polyline(curve_px, spacing * w)
    path = _polyline(path_px)
    if len(c) == 0 or len(path) == 0:
        return float("nan")
    return float(distance_to_polyline(c, path).mean() / w)


def symmetric_trail_distance(curve_px, path_px, width: float, *, spacing: float = 0.005) -> tuple:
    """``(symmetric, curve to path, path to curve)``: mean distances between two pixel polylines, as
    fractions of ``width``.

    Each directed mean is :func:`trail_distance` (the first polyline resampled at
    equal arc-length steps of ``spacing * width``, each point's distance to the
    nearest point of the other); the symmetric distance is the larger of the
    two, so a curve that covers only part of the path (a short trail) is as far
    as the part it misses.  NaNs when either is empty.
    """
    a = trail_distance(curve_px, path_px, width, spacing=spacing)
    b = trail_distance(path_px, curve_px, width, spacing=spacing)
    return (max(a, b) if np.isfinite(a) and np.isfinite(b) else float("nan")), a, b


def _hausdorff_px(a, b, width: float) -> float:
    """The largest distance from either pixel polyline to the other (resampled at 0.05 % of the width)."""
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    ra, rb = resample_polyline(a, 5e-4 * width), resample_polyline(b, 5e-4 * width)
    return float(max(distance_to_polyline(ra, b).max(), distance_to_polyline(rb, a).max()))


def stroke_polyline(stroke, camera, width: float, height: float, *, per_span: int = 32) -> np.ndarray:
    """The pixel polyline ``(M, 2)`` of a world stroke as ``camera`` sees it (points behind it dropped)."""
    xyz = stroke.evaluate(stroke.sample_params(per_span))
    px = camera.world_to_pixel(xyz, width, height)
    px = np.asarray(px[0] if isinstance(px, tuple) else px, dtype=np.float64)
    return px[np.all(np.isfinite(px), axis=1)]


def _world_length(stroke, per_span: int) -> float:
    return polyline_length(stroke.evaluate(stroke.sample_params(per_span)))


def _pixels(camera, xyz, w: float, h: float) -> np.ndarray:
    px = camera.world_to_pixel(np.asarray(xyz, dtype=np.float64).reshape(-1, 3), w, h)
    return np.asarray(px[0] if isinstance(px, tuple) else px, dtype=np.float64)


def _frozen(a):
    if a is not None:
        a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CoherenceMetrics:
    """The measures per frame and stroke (frozen).

    Attributes
    ----------
    names : tuple of str
        Stroke names (``S``).
    frames, times : ndarray of shape (F,)
        Frame numbers and seconds of the measured samples.
    arc_ratio : ndarray of shape (F, S)
        Screen arc length over the key frame's.
    cusps : ndarray of shape (F, S) int
    trail_distance : ndarray of shape (F, S)
        The symmetric trail distance (fraction of the image width); NaN for strokes without an emitter.
    image_size : (float, float)
    key_frame : float
    curve_to_path, path_to_curve : ndarray of shape (F, S) or None
        The two directed mean distances the symmetric one is the larger of.
    anchor_drift : ndarray of shape (F, S) or None
        Screen distance from the attached end to the emitter now (fraction of the width).
    emitter_cusps : ndarray of shape (F, S) int or None
        Cusps of the emitter's own recent path on screen.
    emit : tuple of str
        Per stroke, its emitted end (``"start"``/``"end"``) or ``""`` for a carried stroke.
    trail_seconds : ndarray of shape (S,) or None
        ``T`` at the key, the recent path's duration per stroke (NaN without an emitter).
    key_error_px : ndarray of shape (S,) or None
        At the key frame, the largest distance between the curve and the drawing (pixels; NaN: no drawing).
    anchor_drift_ws : ndarray of shape (F, S) or None
        The advected anchor's distance from the emitter's true position (world units; NaN: no anchor
        advected, or no emitter): what RK4 itself drifts, before any trail is drawn.
    trail_seconds_t : ndarray of shape (F, S) or None
        ``T`` at each frame (the trail's own duration there; NaN without an emitter).
    """

    names: tuple
    frames: np.ndarray
    times: np.ndarray
    arc_ratio: np.ndarray
    cusps: np.ndarray
    trail_distance: np.ndarray
    image_size: tuple
    key_frame: float
    curve_to_path: np.ndarray | None = None
    path_to_curve: np.ndarray | None = None
    anchor_drift: np.ndarray | None = None
    emitter_cusps: np.ndarray | None = None
    emit: tuple = ()
    trail_seconds: np.ndarray | None = None
    key_error_px: np.ndarray | None = None
    anchor_drift_ws: np.ndarray | None = None
    trail_seconds_t: np.ndarray | None = None

    def summary(self) -> dict:
        """Per stroke: whether it is emitted, min/max arc ratio, frames with cusps and cusps in all (and
        the emitter's own), the symmetric trail distance's mean, max and max more than ``T`` from the
        key (fraction of width, and pixels), both directed means, the anchor's drift, the key error and
        the goals' verdicts (:func:`goal_checks`); over all strokes: the arc-ratio range and the frames
        with any cusp."""
        w = float(self.image_size[0])
        key_t = float(self.times[int(np.argmin(np.abs(self.frames - self.key_frame)))])
        per = {}
        for j, n in enumerate(self.names):
            r, c, d = self.arc_ratio[:, j], self.cusps[:, j], self.trail_distance[:, j]
            e = {
                "emitted": bool(self.emit and self.emit[j]),
                "arc_ratio_min": _num(np.nanmin(r)) if np.isfinite(r).any() else None,
                "arc_ratio_max": _num(np.nanmax(r)) if np.isfinite(r).any() else None,
                "frames_with_cusps": int((c > 0).sum()),
                "cusps": int(c.sum()),
            }
            if self.emit and self.emit[j]:
                e["emit"] = self.emit[j]
            if np.isfinite(d).any():
                e.update(
                    trail_distance_mean=_num(np.nanmean(d)),
                    trail_distance_max=_num(np.nanmax(d)),
                    trail_distance_mean_px=_num(np.nanmean(d) * w),
                )
                if self.trail_seconds is not None:
                    tt = float(self.trail_seconds[j])
                    tf = self.trail_seconds_t[:, j] if self.trail_seconds_t is not None else np.full(len(d), tt)
                    far = (np.abs(self.times - key_t) > tf + 1e-9) & np.isfinite(d)
                    e["trail_seconds"] = _num(tt)
                    if np.nanmax(tf) - np.nanmin(tf) > 1e-9:
                        e["trail_seconds_min"], e["trail_seconds_max"] = _num(np.nanmin(tf)), _num(np.nanmax(tf))
                    e["frames_after_trail"] = int(far.sum())
                    e["trail_distance_max_after"] = _num(d[far].max()) if far.any() else None
                for k in ("curve_to_path", "path_to_curve", "anchor_drift", "anchor_drift_ws"):
                    a = getattr(self, k)
                    if a is not None and np.isfinite(a[:, j]).any():
                        e[f"{k}_mean"] = _num(np.nanmean(a[:, j]))
                        e[f"{k}_max"] = _num(np.nanmax(a[:, j]))
                if self.emitter_cusps is not None:
                    e["emitter_frames_with_cusps"] = int((self.emitter_cusps[:, j] > 0).sum())
            if self.key_error_px is not None and np.isfinite(self.key_error_px[j]):
                e["key_error_px"] = _num(self.key_error_px[j])
            e["goals"] = goal_checks(e)
            per[n] = e
        fin = np.isfinite(self.arc_ratio)
        out = {
            "frames": len(self.frames),
            "image_width": w,
            "arc_ratio_min": _num(self.arc_ratio[fin].min()) if fin.any() else None,
            "arc_ratio_max": _num(self.arc_ratio[fin].max()) if fin.any() else None,
            "frames_with_cusps": int((self.cusps > 0).any(axis=1).sum()),
            "cusps": int(self.cusps.sum()),
            "emitted": [n for n in self.names if per[n]["emitted"]],
            "strokes": per,
        }
        trails = [per[n]["trail_distance_mean"] for n in self.names if "trail_distance_mean" in per[n]]
        if trails:
            out["trail_distance_mean_worst"] = max(trails)
        verdicts = [ok for n in self.names for ok in per[n]["goals"].values() if ok is not None]
        out["goals_met"] = bool(verdicts) and all(verdicts)
        return out


def goal_checks(stroke_summary: dict) -> dict:
    """The verdicts of :data:`GOALS` on one stroke's :meth:`CoherenceMetrics.summary` entry.

    ``{"trail_distance_mean", "trail_distance_max_after", "cusps", "arc_ratio", "key_frame"}`` ->
    True (met), False (not met) or None (not measured: no emitter, no frame more than ``T`` from
    the key, no drawing).  The cusp goal: frames with cusps at most the emitter's own recent path's
    plus ``GOALS["cusp_frames_over_emitter"]`` (at most that many without an emitter).
    """
    e, g = stroke_summary, GOALS
    lo, hi = g["arc_ratio"]

    def at_most(key, limit):
        v = e.get(key)
        return None if v is None else bool(v <= limit)

    base = e.get("emitter_frames_with_cusps", 0)
    return {
        "trail_distance_mean": at_most("trail_distance_mean", g["trail_distance_mean"]),
        "trail_distance_max_after": at_most("trail_distance_max_after", g["trail_distance_max_after"]),
        "cusps": bool(e["frames_with_cusps"] <= base + g["cusp_frames_over_emitter"]),
        "arc_ratio": None
        if e.get("arc_ratio_min") is None
        else bool(lo <= e["arc_ratio_min"] and e["arc_ratio_max"] <= hi),
        "key_frame": at_most("key_error_px", g["key_error_px"]),
    }


def _num(x) -> float:
    return round(float(x), 6)


def coherence_metrics(
    frames,
    camera,
    image_size,
    *,
    key_time: float,
    fps: float,
    emitters=None,
    emit=None,
    trail_seconds=None,
    drawing=None,
    per_span: int = 32,
) -> CoherenceMetrics:
    """The measures for strokes over time.

    Parameters
    ----------
    frames : sequence of (frame, time, strokes)
        As :meth:`vdbflow.AdvectResult.frame_list` gives them: world strokes per
        sample (the same strokes, by name and order, in each).
    camera : CameraTrack or Camera
        Anything with ``at(time) -> Camera``, or one camera for every frame.
    image_size : (width, height)
        Pixels; widths and windows are fractions of ``width``.
    key_time : float
        Seconds; the strokes at the sample nearest it are the key frame's.
    fps : float
    emitters : mapping of stroke name -> (times (T,), xyz_ws (T, 3)), optional
        The **true** world path of what each trailing stroke trails (seconds, world units): the
        scene's own geometry, covering ``T`` seconds before the first frame measured.
    emit : mapping of stroke name -> "start" | "end", optional
        The emitted strokes and their attached ends (the rest are carried).
    trail_seconds : mapping of stroke name -> float or ndarray of shape (F,), optional
        ``T`` per stroke, one for every frame or one per frame (default :func:`seconds_for_length` of
        the key-frame stroke's 3D length).
    drawing : mapping of stroke name -> pixel polyline (M, 2), optional
        The key-frame drawing, to measure the key frame's error against.
    per_span : int
        Curve samples per knot span for the polylines.
    """
    frames = list(frames)
    if not frames:
        raise MetricsError("no frames to measure")
    w, h = (float(v) for v in image_size)
    names = tuple(s.name for s in frames[0][2])
    for fr, _, ss in frames:
        if tuple(s.name for s in ss) != names:
            raise MetricsError(f"frame {fr:g} holds strokes {[s.name for s in ss]}, expected {list(names)}")
    cam_at = camera.at if hasattr(camera, "at") and not hasattr(camera, "world_to_pixel") else (lambda t: camera)
    times = np.array([t for _, t, _ in frames], dtype=np.float64)
    k = int(np.argmin(np.abs(times - key_time)))
    key_cam = cam_at(times[k])
    key_polys = [stroke_polyline(s, key_cam, w, h, per_span=per_span) for s in frames[k][2]]
    key_len = np.array([polyline_length(p) for p in key_polys])
    emitters = dict(emitters or {})
    emit = {str(n): str(v) for n, v in dict(emit or {}).items()}
    given_t = {str(n): np.asarray(v, dtype=np.float64) for n, v in dict(trail_seconds or {}).items()}
    bad_t = [n for n, v in given_t.items() if v.shape not in ((), (len(frames),))]
    if bad_t:
        raise MetricsError(f"trail_seconds must be one number or one per frame ({len(frames)}), not so for {bad_t}")
    drawing = dict(drawing or {})
    for what, m in (("emitters", emitters), ("emit", emit), ("trail_seconds", given_t), ("drawing", drawing)):
        unknown = set(m) - set(names)
        if unknown:
            raise MetricsError(f"{what} for strokes that are not in the result: {sorted(unknown)}")
    bad = {n: v for n, v in emit.items() if v not in ("start", "end")}
    if bad:
        raise MetricsError(f"emit must name the attached end ('start' or 'end'), got {bad}")
    nf, ns = len(frames), len(names)
    tsec = np.full(ns, np.nan)
    tsec_t = np.full((nf, ns), np.nan)
    attached = {}  # stroke index -> 0 (start) or -1 (end)
    for j, s in enumerate(frames[k][2]):
        if s.name not in emitters:
            continue
        et, ex = emitters[s.name]
        if s.name in given_t:
            tsec_t[:, j] = given_t[s.name]
            tsec[j] = tsec_t[k, j]
        else:
            tsec[j] = seconds_for_length(et, ex, times[k], _world_length(s, per_span))
            tsec_t[:, j] = tsec[j]
        if s.name in emit:
            attached[j] = 0 if emit[s.name] == "start" else -1
        else:  # a carried contrail: the end nearer the emitter at the key
            tip = _pixels(key_cam, recent_path_seconds(et, ex, times[k], 0.0)[0], w, h)[0]
            p = key_polys[j]
            attached[j] = -1 if len(p) and np.linalg.norm(p[-1] - tip) < np.linalg.norm(p[0] - tip) else 0
    ratio = np.full((nf, ns), np.nan)
    cusps = np.zeros((nf, ns), np.int64)
    dist, c2p, p2c, drift = (np.full((nf, ns), np.nan) for _ in range(4))
    ecusps = np.zeros((nf, ns), np.int64)
    for i, (_, t, ss) in enumerate(frames):
        cam = cam_at(t)
        for j, s in enumerate(ss):
            poly = key_polys[j] if i == k else stroke_polyline(s, cam, w, h, per_span=per_span)
            if key_len[j] > 0:
                ratio[i, j] = polyline_length(poly) / key_len[j]
            cusps[i, j] = count_cusps(poly, w)
            if s.name in emitters:
                et, ex = emitters[s.name]
                ppx = _pixels(cam, recent_path_seconds(et, ex, t, tsec_t[i, j]), w, h)
                ppx = ppx[np.all(np.isfinite(ppx), axis=1)]
                dist[i, j], c2p[i, j], p2c[i, j] = symmetric_trail_distance(poly, ppx, w)
                ecusps[i, j] = count_cusps(ppx, w)
                if len(poly) and len(ppx):
                    drift[i, j] = np.linalg.norm(poly[attached[j]] - ppx[0]) / w
    kerr = np.full(ns, np.nan)
    for j, n in enumerate(names):
        if n in drawing:
            kerr[j] = _hausdorff_px(key_polys[j], _polyline(drawing[n], f"the drawing of {n!r}"), w)
    fr = np.array([f for f, _, _ in frames], dtype=np.float64)
    return CoherenceMetrics(
        names=names,
        frames=_frozen(fr),
        times=_frozen(times),
        arc_ratio=_frozen(ratio),
        cusps=_frozen(cusps),
        trail_distance=_frozen(dist),
        image_size=(w, h),
        key_frame=float(key_time * fps),
        curve_to_path=_frozen(c2p),
        path_to_curve=_frozen(p2c),
        anchor_drift=_frozen(drift),
        emitter_cusps=_frozen(ecusps),
        emit=tuple(emit.get(n, "") for n in names),
        trail_seconds=_frozen(tsec),
        key_error_px=_frozen(kerr),
        trail_seconds_t=_frozen(tsec_t),
    )


def result_emit(result) -> tuple[dict, dict]:
    """``({name: "start" | "end"}, {name: T seconds})`` for the emitted strokes of a result: each
    stroke's ``emission`` (its attached end, and its trail's duration where it is set: per sample,
    ``(S,)``, where the result holds ``emit_trail_seconds``) when the result advected anchors for
    them (``emit_anchors``); empty: all carried."""
    ends, trails = {}, {}
    if getattr(result, "emit_anchors", None) is None:
        return ends, trails  # a key frame's marks alone do not make a carried result's strokes trails
    for j, s in enumerate(result.strokes):
        e = getattr(s, "emission", None)
        if e is None:
            continue
        ends[s.name] = str(e.end)
        per = getattr(result, "emit_trail_seconds", None)
        if per is not None and np.all(np.isfinite(per[:, j])):
            trails[s.name] = np.asarray(per[:, j], dtype=np.float64)
        elif getattr(e, "trail", None) is not None:
            trails[s.name] = float(e.trail)
    return ends, trails


def result_metrics(
    result, *, emitters=None, image_size=None, drawing=None, trail_seconds=None, per_span: int = 32
) -> CoherenceMetrics:
    """:func:`coherence_metrics` on an :class:`~vdbflow.io.result.AdvectResult`'s whole frames.

    ``image_size`` defaults to the key-frame canvas (``result.image_size``); the emitted strokes,
    their ends and their trails' durations are the result's own (:func:`result_emit`;
    ``trail_seconds`` overrides).
    """
    if getattr(result, "space", "world") != "world":
        raise MetricsError("coherence measures need a world-space result (not the 2D motion-vector path)")
    ends, trails = result_emit(result)
    frames = result.frame_list()
    rows = np.array([int(np.argmin(np.abs(result.times - t))) for _, t, _ in frames], dtype=np.int64)
    trails = {n: (v[rows] if np.ndim(v) else v) for n, v in trails.items()}  # per sample -> per frame
    trails.update(trail_seconds or {})
    m = coherence_metrics(
        frames,
        result.camera,
        image_size or result.image_size,
        key_time=result.key_time,
        fps=result.fps,
        emitters=emitters,
        emit=ends,
        trail_seconds=trails,
        drawing=drawing,
        per_span=per_span,
    )
    anchors = getattr(result, "emit_anchors", None)
    emitters = dict(emitters or {})
    if anchors is None or not any(a >= 0 and s.name in emitters for a, s in zip(anchors, result.strokes)):
        return m
    rows = np.array([int(np.argmin(np.abs(result.times - t))) for t in m.times])
    drift = np.full((len(m.times), len(m.names)), np.nan)
    for j, (a, s) in enumerate(zip(anchors, result.strokes)):
        if a >= 0 and s.name in emitters:
            et, ex = _path(*emitters[s.name])
            true = np.stack([np.interp(m.times, et, ex[:, d]) for d in range(3)], axis=1)
            drift[:, j] = np.linalg.norm(np.asarray(result.xyz_ws)[rows, int(a)] - true, axis=1)
    return dataclasses.replace(m, anchor_drift_ws=_frozen(drift))

"""Coherence measures of strokes over time, in screen space on the evaluated curves.

This module owns three measures, each per stroke per frame, on the pixel
polylines of the strokes' evaluated curves as the current camera sees them:

* **arc ratio** -- the stroke's screen arc length divided by its arc length at
  the key frame (1 = unchanged; a stroke that folds up shrinks, one that is
  torn apart stretches);
* **cusps** -- sharp turns (:func:`count_cusps`): the polyline is resampled at
  equal arc-length steps of ``spacing`` (0.25 % of the image width); a cusp is
  a place where the direction of one step and that of a later step at most
  ``window`` (1 % of the width) further along differ by more than ``angle``
  (120 degrees); overlapping or touching such turns are one cusp;
* **trail distance** -- for a stroke that trails an emitter (a contrail behind
  a wing tip): the mean distance from the stroke's curve to the emitter's
  recent path (:func:`recent_path`: the stretch of its world path back from
  now as long as the key-frame stroke is in 3D) projected with the current
  camera, as a fraction of the image width (:func:`trail_distance`).

:func:`coherence_metrics` computes all three from strokes per frame, a camera
track and the image size; :func:`result_metrics` from an
:class:`~vdbflow.io.result.AdvectResult`.  :meth:`CoherenceMetrics.summary` is the
digest the demo's report and ``summary.json`` carry.  Pure numpy: strokes and
cameras are only asked for ``evaluate``/``sample_params`` and ``world_to_pixel``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.errors import MetricsError

__all__ = [
    "polyline_length",
    "resample_polyline",
    "count_cusps",
    "cusp_spans",
    "recent_path",
    "distance_to_polyline",
    "trail_distance",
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


def recent_path(times, xyz_ws, now: float, length: float) -> np.ndarray:
    """The stretch of a path back from ``now`` as long as ``length`` (world units): (K, 3), newest first.

    ``times`` (T,) increasing and ``xyz_ws`` (T, 3) sample the path; the
    position at ``now`` and at the far end are interpolated linearly.  If the
    path before ``now`` is shorter than ``length``, all of it is returned.
    """
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    x = np.asarray(xyz_ws, dtype=np.float64)
    if x.shape != (len(t), 3) or len(t) < 1:
        raise MetricsError(f"a path needs times (T,) and positions (T, 3), got {t.shape} and {x.shape}")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise MetricsError("path times must be increasing")
    now = float(now)
    head = np.array([np.interp(now, t, x[:, d]) for d in range(3)])
    back = x[t < now][::-1]
    pts = np.concatenate([head[None], back])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = int(np.searchsorted(cum, length, side="left"))
    if n >= len(pts):
        return pts
    if n == 0:
        return pts[:1]
    f = (length - cum[n - 1]) / seg[n - 1]
    tail = pts[n - 1] + f * (pts[n] - pts[n - 1])
    return np.concatenate([pts[:n], tail[None]])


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


def stroke_polyline(stroke, camera, width: float, height: float, *, per_span: int = 32) -> np.ndarray:
    """The pixel polyline ``(M, 2)`` of a world stroke as ``camera`` sees it (points behind it dropped)."""
    xyz = stroke.evaluate(stroke.sample_params(per_span))
    px = camera.world_to_pixel(xyz, width, height)
    px = np.asarray(px[0] if isinstance(px, tuple) else px, dtype=np.float64)
    return px[np.all(np.isfinite(px), axis=1)]


def _world_length(stroke, per_span: int) -> float:
    return polyline_length(stroke.evaluate(stroke.sample_params(per_span)))


@dataclass(frozen=True, eq=False)
class CoherenceMetrics:
    """The three measures per frame and stroke (frozen).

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
        Fraction of the image width; NaN for strokes without an emitter.
    image_size : (float, float)
    key_frame : float
    """

    names: tuple
    frames: np.ndarray
    times: np.ndarray
    arc_ratio: np.ndarray
    cusps: np.ndarray
    trail_distance: np.ndarray
    image_size: tuple
    key_frame: float

    def summary(self) -> dict:
        """Per stroke: min/max arc ratio, frames with cusps and cusps in all, mean and max trail distance
        (fraction of width, and pixels); over all strokes: the arc-ratio range and the frames with any cusp."""
        w = float(self.image_size[0])
        per = {}
        for j, n in enumerate(self.names):
            r, c, d = self.arc_ratio[:, j], self.cusps[:, j], self.trail_distance[:, j]
            e = {
                "arc_ratio_min": _num(np.nanmin(r)) if np.isfinite(r).any() else None,
                "arc_ratio_max": _num(np.nanmax(r)) if np.isfinite(r).any() else None,
                "frames_with_cusps": int((c > 0).sum()),
                "cusps": int(c.sum()),
            }
            if np.isfinite(d).any():
                e.update(
                    trail_distance_mean=_num(np.nanmean(d)),
                    trail_distance_max=_num(np.nanmax(d)),
                    trail_distance_mean_px=_num(np.nanmean(d) * w),
                )
            per[n] = e
        fin = np.isfinite(self.arc_ratio)
        out = {
            "frames": len(self.frames),
            "image_width": w,
            "arc_ratio_min": _num(self.arc_ratio[fin].min()) if fin.any() else None,
            "arc_ratio_max": _num(self.arc_ratio[fin].max()) if fin.any() else None,
            "frames_with_cusps": int((self.cusps > 0).any(axis=1).sum()),
            "cusps": int(self.cusps.sum()),
            "strokes": per,
        }
        trails = [per[n]["trail_distance_mean"] for n in self.names if "trail_distance_mean" in per[n]]
        if trails:
            out["trail_distance_mean_worst"] = max(trails)
        return out


def _num(x) -> float:
    return round(float(x), 6)


def coherence_metrics(
    frames, camera, image_size, *, key_time: float, fps: float, emitters=None, per_span: int = 32
) -> CoherenceMetrics:
    """The three measures for strokes over time.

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
        World path of what each trailing stroke trails (seconds, world units).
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
    key_len = np.array([polyline_length(stroke_polyline(s, key_cam, w, h, per_span=per_span)) for s in frames[k][2]])
    key_len_ws = np.array([_world_length(s, per_span) for s in frames[k][2]])
    emitters = dict(emitters or {})
    unknown = set(emitters) - set(names)
    if unknown:
        raise MetricsError(f"emitters for strokes that are not in the result: {sorted(unknown)}")
    nf, ns = len(frames), len(names)
    ratio = np.full((nf, ns), np.nan)
    cusps = np.zeros((nf, ns), np.int64)
    dist = np.full((nf, ns), np.nan)
    for i, (_, t, ss) in enumerate(frames):
        cam = cam_at(t)
        for j, s in enumerate(ss):
            poly = stroke_polyline(s, cam, w, h, per_span=per_span)
            if key_len[j] > 0:
                ratio[i, j] = polyline_length(poly) / key_len[j]
            cusps[i, j] = count_cusps(poly, w)
            if s.name in emitters:
                et, ex = emitters[s.name]
                path = recent_path(et, ex, t, key_len_ws[j])
                ppx = cam.world_to_pixel(path, w, h)
                ppx = ppx[0] if isinstance(ppx, tuple) else ppx
                dist[i, j] = trail_distance(poly, ppx, w)
    fr = np.array([f for f, _, _ in frames], dtype=np.float64)
    for a in (fr, times, ratio, cusps, dist):
        a.setflags(write=False)
    return CoherenceMetrics(
        names=names,
        frames=fr,
        times=times,
        arc_ratio=ratio,
        cusps=cusps,
        trail_distance=dist,
        image_size=(w, h),
        key_frame=float(key_time * fps),
    )


def result_metrics(result, *, emitters=None, image_size=None, per_span: int = 32) -> CoherenceMetrics:
    """:func:`coherence_metrics` on an :class:`~vdbflow.io.result.AdvectResult`'s whole frames.

    ``image_size`` defaults to the key-frame canvas (``result.image_size``).
    """
    if getattr(result, "space", "world") != "world":
        raise MetricsError("coherence measures need a world-space result (not the 2D motion-vector path)")
    return coherence_metrics(
        result.frame_list(),
        result.camera,
        image_size or result.image_size,
        key_time=result.key_time,
        fps=result.fps,
        emitters=emitters,
        per_span=per_span,
    )

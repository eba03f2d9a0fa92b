"""Strokes over time: dense samples along a key curve, and a smoothed, coherent NURBS refit per time.

This module owns

* :func:`sample_params` -- material parameters of a stroke's samples: about
  one per ``spacing`` pixels of key-frame screen length, at least
  ``per_point`` per control point, every knot span covered;
* :func:`refit_stroke` -- the NURBS curve of a stroke at every output sample,
  fitted to its advected samples (least squares + smoothness + temporal
  coherence, with control points added where the stroke has stretched),
  stepping outward from the key, which it reproduces exactly;
* :func:`blend_curves` -- the two-key in-between of two such curve sequences;
* :func:`insert_knots` -- the same curve with more control points (exact knot insertion);
* :class:`CurveTrack` (defined in :mod:`vdbflow.core.curves`, a value type the
  result file stores) -- the curves of several strokes at several times with
  varying control point counts, as flat arrays plus counts.

The fit at output sample ``j`` with control points ``P`` (the key's weights
and knots, refined by knot insertion) minimises

``E = |B P - X|^2_a + mu_j |B (P - P_coh)|^2_a + lam g |D2 (P - P_s)|^2 / 16``

* ``|.|^2_a`` is the sample-weighted mean over the samples, ``g`` the mean
  weight the data give one of the key's control points (trace of the normal
  matrix / K on the key's knots), and ``lam`` is set from ``smoothing`` (scale-free): a wavelength, as a
  fraction of the stroke's material length, at which a departure from the
  drawn shape is damped to about half; shorter ones (zigzags) much more,
  longer ones (the stroke bending as a whole) hardly.  ``B`` the rational
  basis at the samples' (fixed, material) parameters, ``X`` the samples now;
* ``P_coh`` is the previous output's curve moved by the samples' mean motion
  since then (so a stroke moving as a whole is followed without lag);
  ``mu_j`` comes from ``coherence`` per frame (see :func:`refit_stroke`);
* ``D2`` are second differences of the control points: divided differences
  over their Greville abscissae in units of the key's control spacing, so
  ``[1, -2, 1]`` on the key's even knots, and weighted so that inserted knots
  leave the measure of a smooth bend unchanged: the smoothness is a prior on
  the stroke's deformation along its material, whatever its control points. ``P_s`` is the key's
  control points moved by the best rigid motion of the key samples onto the
  samples now: the smoothness acts on how the stroke *departs* from the drawn
  shape, so it removes zigzags without flattening what the artist drew, and
  is zero for the key itself (the key is reproduced exactly at its time, with
  no jump to the next sample).

Parameters are material (each sample keeps the parameter it had on the key),
not chord length: the basis matrix is the same at every time, the curve's
parameterisation (and anything attached to it) stays on the same material,
and the key stays exactly representable.  Chord-length parameters would
change every frame and make the curve slide along itself; where material
parameters become uneven because the stroke stretched, knots are inserted
instead (``dynamic_points``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.curves import Curve, CurveTrack
from ..core.strokes import bspline_basis, greville
from ..core.errors import StrokeError
from .defaults import REFIT_DEFAULTS

__all__ = [
    "Refit",
    "sample_params",
    "refit_stroke",
    "blend_curves",
    "insert_knots",
    "CurveTrack",
    "Curve",
    "DEFAULTS",
    "MAX_SAMPLES_PER_STROKE",
]

#: the refit's default settings (chosen by measurement, see docs/strokes.md; kept in draw.defaults)
DEFAULTS = REFIT_DEFAULTS

#: at most this many samples per stroke
MAX_SAMPLES_PER_STROKE = 2048


@dataclass(frozen=True)
class Refit:
    """How the strokes are carried and refit over time (frozen; checked when made).

    Attributes
    ----------
    samples : {"dense", "control"}
        Carry each stroke as samples along its lifted curve and refit its curve at every output
        sample (:func:`refit_stroke`), or carry only its control points.
    sample_spacing_px : float
        Key-frame pixels between samples (> 0).
    smoothing, coherence : float
        The refit's settings (>= 0; 0 turns one off; see :func:`refit_stroke`).
    dynamic_points : bool
        Add control points where a stroke has stretched.
    """

    samples: str = "dense"
    sample_spacing_px: float = DEFAULTS["sample_spacing_px"]
    smoothing: float = DEFAULTS["smoothing"]
    coherence: float = DEFAULTS["coherence"]
    dynamic_points: bool = DEFAULTS["dynamic_points"]

    def __post_init__(self) -> None:
        if self.samples not in ("dense", "control"):
            raise StrokeError(f"samples must be 'dense' or 'control', got {self.samples!r}")
        for name, positive in (("sample_spacing_px", True), ("smoothing", False), ("coherence", False)):
            v = getattr(self, name)
            try:
                f = float(v)
            except (TypeError, ValueError):
                f = math.nan
            if not math.isfinite(f) or f < 0 or (positive and f <= 0):
                raise StrokeError(f"{name} must be a number {'> 0' if positive else '>= 0'}, got {v!r}")
            object.__setattr__(self, name, f)
        object.__setattr__(self, "dynamic_points", bool(self.dynamic_points))

    def settings(self) -> dict:
        """The settings a result records (``AdvectResult.refit``): these fields and the fixed
        ``max_points_factor`` and ``stretch_split``."""
        return {
            "samples": self.samples,
            "sample_spacing_px": self.sample_spacing_px,
            "smoothing": self.smoothing,
            "coherence": self.coherence,
            "dynamic_points": self.dynamic_points,
            "max_points_factor": DEFAULTS["max_points_factor"],
            "stretch_split": DEFAULTS["stretch_split"],
        }


# -- samples --------------------------------------------------------------------------------------


def sample_params(
    stroke, spacing: float = 2.0, *, per_point: int = 4, max_samples: int = MAX_SAMPLES_PER_STROKE
) -> np.ndarray:
    """Material parameters of a stroke's samples, increasing, both ends of the domain included.

    Parameters
    ----------
    stroke : Stroke2D or Stroke
        The key curve; lengths are measured on its own coordinates (pixels for a Stroke2D).
    spacing : float
        Target distance between neighbouring samples along the key curve.
    per_point : int
        At least this many samples per control point.
    max_samples : int
        Cap on the samples at equal arc length (the per-span minimum comes on top).

    Returns
    -------
    ndarray of shape (n,)
        Equal arc-length steps along the key, plus ``degree + 1`` equal
        parameter steps in every knot span (so every span has samples).
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise StrokeError(f"sample spacing must be a positive number, got {spacing!r}")
    br = stroke.span_breaks()
    u_dense = stroke.sample_params(64)
    xy = stroke.evaluate(u_dense)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s[-1])
    n = max(int(per_point) * stroke.count, int(math.ceil(length / spacing)) + 1)
    n = max(2, min(n, max(int(max_samples), int(per_point) * stroke.count)))
    if length > 0:
        u_arc = np.interp(np.linspace(0.0, length, n), s, u_dense)
    else:
        u_arc = np.linspace(br[0], br[-1], n)
    f = np.arange(stroke.degree + 1) / (stroke.degree + 1)
    u_span = (br[:-1, None] + (br[1:] - br[:-1])[:, None] * f[None, :]).reshape(-1)
    u = np.unique(np.concatenate([u_arc, u_span, br[-1:]]))
    return np.clip(u, br[0], br[-1])


# -- B-spline helpers -----------------------------------------------------------------------------


def _penalty_weight(smoothing: float, count: int) -> float:
    """``lam`` of the fit for ``smoothing`` = a wavelength as a fraction of the stroke's material
    length: a departure of that wavelength along the stroke is damped to about half."""
    if smoothing <= 0:
        return 0.0
    wave = max(smoothing * max(count - 1, 1), 2.0)  # in control spacings, at least a zigzag
    gain = (2.0 - 2.0 * math.cos(2.0 * math.pi / wave)) ** 2
    return 16.0 / gain


def _basis(knots, degree, count, weights, u) -> np.ndarray:
    """Rational basis matrix R (n, K): C(u) = R @ P."""
    uu = np.clip(u, knots[degree], knots[count])
    b, first = bspline_basis(knots, degree, uu)
    n = np.zeros((len(uu), count))
    rows = np.arange(len(uu))
    for a in range(degree + 1):
        n[rows, first + a] = b[:, a]
    nw = n * weights[None, :]
    return nw / nw.sum(axis=1, keepdims=True)


def _second_differences(knots, degree, count, h0: float) -> np.ndarray:
    """Rows (K-2, K) whose squared sum approximates ``h0^3 * integral |d''(u)|^2 du`` of a field
    ``d`` over the control points (at their Greville abscissae): second divided differences
    times ``h0^2``, each weighted by ``sqrt(its interval / 2 h0)``.  On even knots of spacing
    ``h0`` (the key's) a row is ``[1, -2, 1]``; inserting knots does not change the measure of a
    smooth field, only how finely it can bend."""
    if count < 3:
        return np.zeros((0, count))
    g = greville(knots, degree, count)
    d = np.maximum(np.diff(g), 1e-12 * max(float(g[-1] - g[0]), 1e-300))
    rows = np.zeros((count - 2, count))
    i = np.arange(count - 2)
    span = d[:-1] + d[1:]
    f = h0 * h0 * np.sqrt(span / (2.0 * h0))
    a = 2.0 * f / (d[:-1] * span)
    c = 2.0 * f / (d[1:] * span)
    rows[i, i] = a
    rows[i, i + 2] = c
    rows[i, i + 1] = -(a + c)
    return rows


def _insert_knot(knots, degree, ctrl_h, ubar):
    """Boehm knot insertion: new knots and homogeneous control columns (K+1, C)."""
    p = degree
    k = int(np.searchsorted(knots, ubar, side="right")) - 1
    k = min(max(k, p), len(ctrl_h) - 1)
    new = np.empty((len(ctrl_h) + 1, ctrl_h.shape[1]))
    new[: k - p + 1] = ctrl_h[: k - p + 1]
    new[k + 1 :] = ctrl_h[k:]
    for i in range(k - p + 1, k + 1):
        den = knots[i + p] - knots[i]
        a = 0.0 if den <= 0 else (ubar - knots[i]) / den
        new[i] = a * ctrl_h[i] + (1.0 - a) * ctrl_h[i - 1]
    return np.insert(knots, k + 1, ubar), new


def _rigid_all(a, b, w):
    """The rotations R and translations T minimising ``sum_i w[s, i] |R a_i + T - b[s, i]|^2`` (Kabsch) of
    ``a`` onto each ``b[s]``, in one batched pass: numpy's linalg loops its LAPACK call over a stack and
    its stacked products their BLAS call over the samples, the same call per sample as for one sample
    alone (``tests/test_refit.py`` checks the bits).

    Parameters
    ----------
    a : ndarray of shape (n, 3)
    b : ndarray of shape (S, n, 3)
    w : ndarray of shape (S, n)

    Returns
    -------
    r : ndarray of shape (S, 3, 3)
    t : ndarray of shape (S, 3)
    """
    if len(b) == 0:
        return np.empty((0, 3, 3)), np.empty((0, 3))
    sw = w.sum(axis=1)[:, None]
    wr = w[:, None, :]
    ca = (wr @ a)[:, 0] / sw
    cb = (wr @ b)[:, 0] / sw
    hm = (a[None] - ca[:, None]).transpose(0, 2, 1) @ ((b - cb[:, None]) * w[:, :, None])
    return _kabsch(hm, ca, cb)


def _rigid_one_weighting(a, flat, w):
    """:func:`_rigid_all` of ``a`` onto every sample with the same weights ``w`` (n,), the samples as the
    columns of ``flat`` (n, 3 S; sample ``s``'s coordinate ``c`` in column ``3 s + c``): the centroids
    and cross-covariances of all samples in one product each (``sum_i w_i (a_i - c_a) (b_i - c_b)^T``
    as ``sum_i w_i (a_i - c_a) b_i^T`` less ``(sum_i w_i (a_i - c_a)) c_b^T``, which is zero but for
    rounding), so to rounding, not bit for bit, :func:`_rigid_all`'s."""
    count = flat.shape[1] // 3
    if count == 0:
        return np.empty((0, 3, 3)), np.empty((0, 3))
    a = np.ascontiguousarray(a)  # the products' bits depend on the layout (a key's samples may be a strided view)
    sw = w.sum()
    ca = (w @ a) / sw
    cb = ((w @ flat) / sw).reshape(count, 3)
    aw = ((a - ca) * w[:, None]).T
    hm = (aw @ flat).reshape(3, count, 3).transpose(1, 0, 2) - aw.sum(axis=1)[None, :, None] * cb[:, None, :]
    return _kabsch(hm, np.broadcast_to(ca, (count, 3)), cb)


def _kabsch(hm, ca, cb):
    """The rotations (S, 3, 3) and translations (S, 3) of cross-covariances ``hm`` (S, 3, 3) between
    centroids ``ca`` and ``cb`` (S, 3): the rotation's last axis flipped where the best orthogonal map
    reflects."""
    u, _, vt = np.linalg.svd(hm)
    ut, v = u.transpose(0, 2, 1), vt.transpose(0, 2, 1)
    d = np.sign(np.linalg.det(v @ ut))
    d[d == 0] = 1.0
    diag = np.zeros((len(hm), 3, 3))
    diag[:, 0, 0] = diag[:, 1, 1] = 1.0
    diag[:, 2, 2] = d
    r = v @ diag @ ut
    t = cb - (r @ ca[:, :, None])[:, :, 0]
    return r, t


def _span_lengths(xyz, um, breaks):
    """Polyline length of samples per knot span (segments assigned by their mid parameter)."""
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    idx = np.clip(np.searchsorted(breaks, um, side="right") - 1, 0, len(breaks) - 2)
    return np.bincount(idx, weights=seg, minlength=len(breaks) - 1), idx, seg


# -- the refit ------------------------------------------------------------------------------------


class _Fitter:
    """The state of one stroke's refit while stepping away from its key."""

    def __init__(self, key, u, key_xyz, *, smoothing, dynamic_points, max_points, stretch_split):
        self.p = key.degree
        self.closed = key.closed
        self.u = u
        self.um = 0.5 * (u[1:] + u[:-1])
        self.key_xyz = key_xyz
        self.k0 = key.count
        self.lam = _penalty_weight(float(smoothing), self.k0)
        self.dynamic = bool(dynamic_points)
        self.max_points = int(max_points)
        self.split = float(stretch_split)
        self.knots = key.knots.copy()
        self.weights = key.weights.copy()
        self.key_pts = key.points.copy()
        self.ref_len = None
        g = greville(self.knots, self.p, self.k0)
        self.h0 = max(float(g[-1] - g[0]) / max(self.k0 - 1, 1), 1e-300)
        self._rebuild()
        self.ref_len = _span_lengths(key_xyz, self.um, self.breaks)[0]
        # the data's mean weight per control point on the key's knots, with even sample weights
        self.g0 = float(np.sum(self.B * self.B)) / (len(u) * self.k0)

    def _rebuild(self):
        self._op = None
        k = len(self.weights)
        self.B = _basis(self.knots, self.p, k, self.weights, self.u)
        self.D = _second_differences(self.knots, self.p, k, self.h0)
        self.breaks = np.unique(self.knots[self.p : k + 1])
        if self.closed:
            j = np.eye(k)[:, :-1]
            j[-1, 0] = 1.0
            self.J = j
        else:
            self.J = None

    def refine(self, xyz, prev_pts):
        """Insert knots where spans have stretched; returns the refined previous control points."""
        if not self.dynamic or len(self.weights) >= self.max_points:
            return prev_pts
        cur, idx, _ = _span_lengths(xyz, self.um, self.breaks)
        nsamp = np.bincount(idx, minlength=len(self.breaks) - 1)
        floor = 1e-6 * max(self.ref_len.sum(), 1e-300)
        want = np.nonzero((cur > self.split * np.maximum(self.ref_len, floor)) & (nsamp >= 2 * (self.p + 1)))[0]
        if len(want) == 0:
            return prev_pts
        room = self.max_points - len(self.weights)
        want = want[np.argsort(-cur[want] / np.maximum(self.ref_len[want], floor))][:room]
        _, _, seg = _span_lengths(xyz, self.um, self.breaks)
        cols = np.concatenate(
            [self.key_pts * self.weights[:, None], prev_pts * self.weights[:, None], self.weights[:, None]], axis=1
        )
        knots = self.knots
        ref = list(self.ref_len)
        for s in sorted(want, reverse=True):  # right to left: earlier span indices stay valid
            sel = idx == s
            cs = np.cumsum(seg[sel])
            ubar = float(np.interp(0.5 * cs[-1], cs, self.um[sel]))
            lo, hi = self.breaks[s], self.breaks[s + 1]
            ubar = min(max(ubar, lo + 0.05 * (hi - lo)), hi - 0.05 * (hi - lo))
            knots, cols = _insert_knot(knots, self.p, cols, ubar)
            ref.insert(s + 1, ref[s])
        self.knots = knots
        self.weights = cols[:, 6].copy()
        self.key_pts = cols[:, 0:3] / self.weights[:, None]
        self.ref_len = np.array(ref)
        self._rebuild()
        return cols[:, 3:6] / self.weights[:, None]

    def _operator(self, mu, a):
        """``(F (K, n), R (K, K))`` with the fit ``P = F @ target + R @ P_s``; cached while the knots,
        the coherence weight and the sample weights stay the same."""
        c = self._op
        if c is not None and abs(c[0] - mu) <= 1e-9 * (1.0 + mu) and np.array_equal(c[1], a):
            return c[2], c[3]
        B = self.B
        scale = 1.0 + mu
        ba = (B * a[:, None]).T
        g = ba @ B
        k = len(g)
        ref = np.zeros((k, k))
        if self.lam > 0 and len(self.D):
            # scale-free: relative to the data's mean weight per control point on the key's
            # knots, and to the penalty's largest gain there (16, a zigzag of alternate points)
            ref = self.D.T @ self.D * (self.lam * self.g0 / 16.0)
        ridge = 1e-10 * max(float(np.trace(g)) / k, 1e-300)
        ref = ref + ridge * np.eye(k)
        m = scale * g + ref
        if self.J is not None:
            w = self.J @ np.linalg.solve(self.J.T @ m @ self.J, self.J.T)
        else:
            w = np.linalg.inv(m)
        f, r = scale * (w @ ba), w @ ref
        self._op = (mu, a.copy(), f, r)
        return f, r

    def fit(self, xyz, prev_xyz, prev_pts, mu, a, rigid):
        """Control points fitted to samples ``xyz`` (n, 3) with normalised weights ``a`` (n,); ``rigid``:
        ``(r, t)``, the key's samples' best rigid motion onto ``xyz`` with them (:func:`_rigid_all`)."""
        if mu > 0:
            move = a @ (xyz - prev_xyz)
            target = (xyz + mu * (self.B @ (prev_pts + move))) / (1.0 + mu)
        else:
            target = xyz
        r, t = rigid
        ps = self.key_pts @ r.T + t
        f, rr = self._operator(mu, a)
        return f @ target + rr @ ps


def refit_stroke(
    key,
    u,
    xyz,
    key_index: int,
    *,
    frames=None,
    smoothing: float = DEFAULTS["smoothing"],
    coherence: float = DEFAULTS["coherence"],
    dynamic_points: bool = DEFAULTS["dynamic_points"],
    max_points_factor: float = DEFAULTS["max_points_factor"],
    stretch_split: float = DEFAULTS["stretch_split"],
    sample_weights=None,
) -> list:
    """The stroke's curve at every output sample, fitted to its advected samples.

    Parameters
    ----------
    key : Stroke
        The key-frame stroke (world space); its degree, weights and knots are kept
        (knots are only ever added).
    u : ndarray of shape (n,)
        The samples' material parameters (:func:`sample_params`).
    xyz : ndarray of shape (S, n, 3)
        The samples' positions at the output samples; ``xyz[key_index]`` must be
        ``key.evaluate(u)``.
    key_index : int
        The output sample of the key time: the result there is the key itself.
    frames : ndarray of shape (S,) or None
        The output samples' frame numbers, for ``coherence`` per frame (None: one per sample).
    smoothing : float
        >= 0 (0 = off): the wavelength, as a fraction of the stroke's length along its
        material, at which a departure from the drawn shape is damped to about half
        (scale-free: the same for any size, sample count or control point count).
    coherence : float
        ``c`` >= 0 (0 = off): pull toward the previous output's curve moved by
        the samples' mean motion. Over a step of ``df`` frames the pull is
        ``mu = r / (1 - r)`` with ``r = (c / (1 + c)) ** df``, so it means the same per
        frame whatever the substep rate (``c = 1``: fit the mean of the samples and of the moved
        previous shape, per frame).
    dynamic_points : bool
        Insert a knot (control point) into every span whose samples' length has
        grown more than ``stretch_split`` times its key length (halves inherit
        their parent's key length, so a span splits again at 2x that, and so on);
        knots are never removed. Needs ``2 (degree + 1)`` samples in the span.
    max_points_factor : float
        Cap: at most this many times the key's control points.
    sample_weights : ndarray of shape (S, n) or (n,) or None
        Per-sample fit weights (None: all 1; one row: the same at every output sample, which spares
        the check that every row is the same before all samples are fitted at once).

    Returns
    -------
    list (length S) of (points (K_j, 3), weights (K_j,), knots (K_j + degree + 1,))
        Knots and weights are shared by neighbouring samples until a knot is inserted.
    """
    x = np.asarray(xyz, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (len(u), 3):
        raise StrokeError(f"stroke {key.name!r}: samples have shape {x.shape}, expected (S, {len(u)}, 3)")
    for name, v in (("smoothing", smoothing), ("coherence", coherence)):
        if not (math.isfinite(v) and v >= 0):
            raise StrokeError(f"{name} must be a number >= 0, got {v!r}")
    s_count = len(x)
    ki = int(key_index)
    fr = np.arange(s_count, dtype=np.float64) if frames is None else np.asarray(frames, dtype=np.float64)
    sw = np.ones(len(u)) if sample_weights is None else np.asarray(sample_weights, dtype=np.float64)
    if sw.ndim == 1:
        one = sw if np.any(sw > 0) else np.ones(len(u))  # (a row of zeros fits evenly, as below)
        use = np.broadcast_to(one, x.shape[:2])
    else:
        use = np.where(np.any(sw > 0, axis=1)[:, None], sw, 1.0)
    rho = coherence / (1.0 + coherence)
    cap = max(key.count, int(round(max_points_factor * key.count)))
    out: list = [None] * s_count
    out[ki] = (key.points, key.weights, key.knots)
    if coherence == 0 and not dynamic_points and s_count > 1 and (sw.ndim == 1 or np.all(use == use[0])):
        # every sample's fit is the same operator (no pull toward the previous one, fixed knots, the same
        # weights): all samples at once, as the columns of one matrix (n, 3 S), in one product each
        a = use[0] / use[0].sum()
        f = _Fitter(
            key, u, x[ki], smoothing=smoothing, dynamic_points=False, max_points=cap, stretch_split=stretch_split
        )
        op, rr = f._operator(0.0, a)
        flat = np.ascontiguousarray(x.transpose(1, 0, 2)).reshape(len(u), 3 * s_count)  # a view of trail_positions'
        rot, shift = _rigid_one_weighting(x[ki], flat, a)
        ps = f.key_pts @ rot.transpose(2, 0, 1).reshape(3, 3 * s_count) + shift.reshape(-1)
        k = len(f.weights)
        fit = op @ flat
        fit += rr @ ps  # (in place: the same sum)
        pts = np.ascontiguousarray(fit.reshape(k, s_count, 3).transpose(1, 0, 2))
        for j in range(s_count):
            if j != ki:
                out[j] = (pts[j], f.weights, f.knots)
        return out
    # each sample's fit weights, and the key samples' best rigid motion onto it (all at once)
    wn = np.stack([w / w.sum() for w in use]) if s_count else use
    rot, shift = _rigid_all(x[ki], x, wn)
    for step in (1, -1):
        f = _Fitter(
            key,
            u,
            x[ki],
            smoothing=smoothing,
            dynamic_points=dynamic_points,
            max_points=cap,
            stretch_split=stretch_split,
        )
        prev = key.points
        j = ki + step
        while 0 <= j < s_count:
            prev = f.refine(x[j], prev)
            r = rho ** abs(fr[j] - fr[j - step]) if coherence > 0 else 0.0
            mu = r / (1.0 - r) if r < 1 else 1e12
            pts = f.fit(x[j], x[j - step], prev, mu, wn[j], (rot[j], shift[j]))
            out[j] = (pts, f.weights, f.knots)
            prev = pts
            j += step
    return out


def blend_curves(a, b, w, degree: int) -> list:
    """Two-key in-between of two curve sequences: ``(1 - w_j) a_j + w_j b_j`` in homogeneous coordinates.

    ``a`` and ``b`` are lists of curves (as :func:`refit_stroke` returns) with the same weights at the
    keys; the knots of each are inserted into the other first (exact), so they share one knot vector.
    ``w`` (S,) is the blend weight; ``w = 0`` gives ``a_j`` exactly, ``w = 1`` ``b_j``.
    """
    out = []
    for (pa, wa, ta), (pb, wb, tb), wj in zip(a, b, w):
        if wj <= 0.0:
            out.append((pa, wa, ta))
            continue
        if wj >= 1.0:
            out.append((pb, wb, tb))
            continue
        ha = np.concatenate([pa * wa[:, None], wa[:, None]], axis=1)
        hb = np.concatenate([pb * wb[:, None], wb[:, None]], axis=1)
        ta2, tb2 = ta, tb
        for kn in _missing(tb, ta):
            ta2, ha = _insert_knot(ta2, degree, ha, kn)
        for kn in _missing(ta, tb):
            tb2, hb = _insert_knot(tb2, degree, hb, kn)
        h = (1.0 - wj) * ha + wj * hb
        out.append((h[:, :3] / h[:, 3:], h[:, 3].copy(), ta2))
    return out


def insert_knots(stroke, knots):
    """``stroke`` with the parameters ``knots`` inserted into its knot vector: the same curve exactly,
    with one more control point per knot (Boehm's algorithm on homogeneous coordinates)."""
    p = stroke.points
    h = np.concatenate([p * stroke.weights[:, None], stroke.weights[:, None]], axis=1)
    kn = stroke.knots
    for k in np.sort(np.asarray(knots, dtype=np.float64).reshape(-1)):
        kn, h = _insert_knot(kn, stroke.degree, h, float(k))
    d = p.shape[1]
    return stroke.replace(points=h[:, :d] / h[:, d:], weights=h[:, d].copy(), knots=kn)


def _missing(src, dst):
    """Knots of ``src`` not in ``dst`` (with multiplicity), tolerance 1e-12."""
    out = []
    d = list(dst)
    for k in src:
        hit = next((i for i, v in enumerate(d) if abs(v - k) <= 1e-12), None)
        if hit is None:
            out.append(float(k))
        else:
            d.pop(hit)
    return out

"""The per-sample refit of strokes carried as dense samples: exact key, rigid motion, smoothing, stretch."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow.core.errors import StrokeError
from vdbflow.draw.refit import CurveTrack, _insert_knot, blend_curves, refit_stroke, sample_params
from vdbflow.core.strokes import Stroke, Stroke2D, bezier_nurbs, circle_nurbs, cubic_piece, line_piece


def wave_stroke(k=10, length=100.0, amp=5.0):
    x = np.linspace(0, length, k)
    pts = np.stack([x, amp * np.sin(x / length * 2 * np.pi), np.zeros(k)], axis=1)
    return Stroke(pts, degree=3, name="wave")


def bezier_stroke():
    pts, w, kn = bezier_nurbs(
        [cubic_piece((0, 0, 0), (10, 10, 0), (20, -10, 0), (30, 0, 0)), line_piece((30, 0, 0), (60, 5, 0))]
    )
    return Stroke(pts, weights=w, knots=kn, degree=3, name="bez")


def run(key, motion, s_count=6, **kw):
    """Samples of ``key`` moved by ``motion(points, j)``; key at sample 0."""
    u = sample_params(key, 1.0)
    x0 = key.evaluate(u)
    xyz = np.stack([motion(x0, j) for j in range(s_count)])
    return u, xyz, refit_stroke(key, u, xyz, 0, **kw)


def curve_points(curve, n=400):
    p, w, k = curve
    s = Stroke(p, weights=w, knots=k, degree=3)
    return s.evaluate(np.linspace(s.domain[0], s.domain[1], n))


def test_sample_params_spacing_and_minimum():
    s2 = Stroke2D(np.array([[0, 0], [100, 0], [200, 0], [300, 0.0]]), degree=3)
    u = sample_params(s2, 2.0)
    assert len(u) >= 151 and u[0] == s2.domain[0] and u[-1] == s2.domain[1]
    xy = s2.evaluate(u)
    gaps = np.diff(xy[:, 0])
    assert gaps.max() <= 2.0 + 1e-6 and np.all(gaps > 0)
    short = Stroke2D(np.array([[0, 0], [1, 0], [2, 0], [3, 0.0]]), degree=3)
    assert len(sample_params(short, 2.0)) >= 16  # at least 4 per control point
    capped = sample_params(Stroke2D(np.array([[0, 0], [1e6, 0], [2e6, 0], [3e6, 0.0]]), degree=3), 2.0, max_samples=500)
    assert 500 <= len(capped) <= 510
    with pytest.raises(StrokeError, match="spacing"):
        sample_params(s2, 0.0)


@pytest.mark.parametrize("make", [wave_stroke, bezier_stroke])
def test_key_is_exact_at_key_time_and_static_samples_keep_it(make):
    key = make()
    u, xyz, curves = run(key, lambda x, j: x, smoothing=1.0, coherence=1.0)
    p, w, k = curves[0]
    assert p is key.points and w is key.weights and k is key.knots
    for c in curves[1:]:  # samples that do not move: the refit is the key (no jump after the key)
        np.testing.assert_allclose(c[0], key.points, atol=1e-7)


def test_rigid_translation_is_followed_without_lag():
    key = wave_stroke()
    v = np.array([3.0, -1.0, 2.0])
    u, xyz, curves = run(key, lambda x, j: x + j * v, s_count=8, smoothing=1.0, coherence=5.0)
    for j, (p, _, _) in enumerate(curves):
        np.testing.assert_allclose(p, key.points + j * v, atol=1e-7)


def test_rigid_rotation_keeps_the_shape():
    key = bezier_stroke()

    def rot(x, j):
        a = 0.3 * j
        r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        return x @ r.T

    u, xyz, curves = run(key, rot, s_count=5, smoothing=1.0, coherence=0.0)
    for j, c in enumerate(curves):
        np.testing.assert_allclose(
            curve_points(c), curve_points((rot(key.points, j), key.weights, key.knots)), atol=1e-6
        )


def zigzag_motion(x, j):
    # every other sample pushed up/down: the flapping wake seen at different phases
    out = x.copy()
    out[:, 1] += j * 0.5 * np.where(np.arange(len(x)) % 2 == 0, 1.0, -1.0)
    out[:, 0] += 2.0 * j
    return out


def roughness(curve):
    pts = curve_points(curve, 2000)
    return float(np.abs(np.diff(pts[:, 1], 2)).sum())


def test_smoothing_removes_a_synthetic_zigzag():
    key = Stroke(np.stack([np.linspace(0, 100, 30), np.zeros(30), np.zeros(30)], axis=1), degree=3)
    # a zigzag at the control points' scale: control points follow it, the refit must not
    u = sample_params(key, 1.0)
    x0 = key.evaluate(u)
    cp = zigzag_motion(key.points, 4)
    rough_cp = roughness((cp, key.weights, key.knots))
    xyz = np.stack([x0, zigzag_motion(x0, 4)])
    plain = refit_stroke(key, u, xyz, 0, smoothing=0.0, coherence=0.0, dynamic_points=False)[1]
    smooth = refit_stroke(key, u, xyz, 0, smoothing=1.0, coherence=0.0, dynamic_points=False)[1]
    assert roughness(smooth) < 0.5 * roughness(plain)
    assert roughness(smooth) < 0.2 * rough_cp
    # the motion as a whole (2 units per sample along x) is kept
    np.testing.assert_allclose(
        curve_points(smooth)[:, 0].mean(),
        curve_points((key.points, key.weights, key.knots))[:, 0].mean() + 8,
        atol=0.05,
    )


def test_dynamic_points_are_added_where_the_stroke_stretched():
    key = wave_stroke(k=8, length=70.0, amp=0.0)

    def stretch(x, j):  # the right half stretches, the left half stays
        out = x.copy()
        right = x[:, 0] > 35
        out[right, 0] = 35 + (x[right, 0] - 35) * (1 + j)
        out[right, 1] = 3.0 * np.sin(out[right, 0] / 6.0) * (j > 0)
        return out

    u, xyz, curves = run(key, stretch, s_count=6, smoothing=0.0, coherence=0.0, dynamic_points=True)
    counts = [len(c[0]) for c in curves]
    assert counts[0] == key.count
    assert all(b >= a for a, b in zip(counts, counts[1:]))  # never removed
    assert counts[-1] > key.count and counts[-1] <= 4 * key.count
    knots = curves[-1][2]
    new = sorted(set(np.round(knots, 9)) - set(np.round(key.knots, 9)))
    u_mid = u[np.argmin(np.abs(xyz[0][:, 0] - 35))]
    assert new and min(new) > u_mid - 0.1  # only the stretched half gains knots
    fixed = refit_stroke(key, u, xyz, 0, smoothing=0.0, coherence=0.0, dynamic_points=False)
    assert all(len(c[0]) == key.count for c in fixed)

    def err(cs):
        return np.abs(
            np.concatenate([(Stroke(p, weights=w, knots=k, degree=3).evaluate(u) - x) for (p, w, k), x in zip(cs, xyz)])
        ).max()

    assert err(curves) < 0.7 * err(fixed)


def test_knot_insertion_keeps_the_curve():
    key = bezier_stroke()
    h = np.concatenate([key.points * key.weights[:, None], key.weights[:, None]], axis=1)
    t2, h2 = _insert_knot(key.knots, 3, h, 0.37)
    s2 = Stroke(h2[:, :3] / h2[:, 3:], weights=h2[:, 3], knots=t2, degree=3)
    uu = np.linspace(0, 2, 101)
    np.testing.assert_allclose(s2.evaluate(uu), key.evaluate(uu), atol=1e-12)


def test_closed_strokes_stay_closed():
    p2, w, kn = circle_nurbs((0, 0), 10.0)
    key = Stroke(np.c_[p2, np.zeros(len(p2))], weights=w, knots=kn, degree=3, closed=True)
    u, xyz, curves = run(key, zigzag_motion, s_count=3, smoothing=1.0, coherence=0.5)
    for p, _, _ in curves:
        np.testing.assert_allclose(p[0], p[-1], atol=1e-9)


def test_two_key_blend_is_exact_at_both_ends():
    ka, kb = wave_stroke(), bezier_stroke()
    a = [(ka.points + j, ka.weights, ka.knots) for j in range(4)]
    w = np.array([0.0, 0.3, 0.7, 1.0])
    out = blend_curves(a, a[::-1], w, 3)
    assert out[0][0] is a[0][0] and out[-1][0] is a[0][0]
    mid = out[1]
    np.testing.assert_allclose(mid[0], 0.7 * a[1][0] + 0.3 * a[2][0], atol=1e-12)
    # different knots: both are refined to the union, exactly
    h = np.concatenate([kb.points * kb.weights[:, None], kb.weights[:, None]], axis=1)
    t2, h2 = _insert_knot(kb.knots, 3, h, 0.5)
    b2 = (h2[:, :3] / h2[:, 3:], h2[:, 3], t2)
    out = blend_curves([(kb.points, kb.weights, kb.knots)], [b2], np.array([0.5]), 3)
    np.testing.assert_allclose(curve_points(out[0]), curve_points((kb.points, kb.weights, kb.knots)), atol=1e-9)


def test_curve_track_round_trip_and_checks():
    key = wave_stroke()
    u, xyz, curves = run(key, stretch_like, s_count=4, dynamic_points=True, smoothing=0.1)
    other = [(key.points + j, key.weights, key.knots) for j in range(4)]
    tr = CurveTrack.from_curves([curves, other], [3, 3])
    assert tr.shape == (4, 2)
    for i in range(4):
        for m, cs in enumerate((curves, other)):
            got = tr.curve(i, m)
            for g, w in zip(got, cs[i]):
                np.testing.assert_array_equal(g, w)
    s = tr.strokes_at(3, [key, key])
    assert s[0].count == len(curves[3][0]) and s[0].name == "wave"
    with pytest.raises(StrokeError, match="do not add up"):
        CurveTrack(tr.counts, tr.degrees, tr.points[:-1], tr.weights, tr.knots)
    with pytest.raises(StrokeError, match="fewer control points"):
        CurveTrack(np.zeros((1, 1), np.int64), np.array([3]), np.zeros((0, 3)), np.zeros(0), np.zeros(4))


def stretch_like(x, j):
    out = x.copy()
    out[:, 0] *= 1 + j
    return out


def test_bad_settings_are_refused():
    key = wave_stroke()
    u = sample_params(key, 1.0)
    xyz = key.evaluate(u)[None]
    with pytest.raises(StrokeError, match="coherence"):
        refit_stroke(key, u, xyz, 0, coherence=-1)
    with pytest.raises(StrokeError, match="shape"):
        refit_stroke(key, u[:-1], xyz, 0)


def test_refit_group_checks_and_records_its_settings():
    import dataclasses

    from vdbflow.draw.refit import DEFAULTS, Refit

    r = Refit()
    assert r.settings() == {k: DEFAULTS[k] for k in DEFAULTS} | {"samples": "dense"}
    assert Refit("control", 1, 0, 0, False).settings()["sample_spacing_px"] == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.smoothing = 1.0
    with pytest.raises(TypeError):  # the defaults are one read-only mapping (the parser's, Refit's, refit_stroke's)
        DEFAULTS["smoothing"] = 1.0
    assert DEFAULTS["smoothing"] == 0.5 and dict(sorted(DEFAULTS.items()))["smoothing"] == 0.5
    for bad, match in (
        (dict(samples="every"), "samples must be 'dense' or 'control'"),
        (dict(sample_spacing_px=0), "sample_spacing_px must be a number > 0"),
        (dict(smoothing=-1), "smoothing must be a number >= 0"),
        (dict(coherence="lots"), "coherence must be a number >= 0"),
    ):
        with pytest.raises(StrokeError, match=match):
            Refit(**bad)


def test_insert_knots_keeps_the_curve():
    from vdbflow.core.strokes import Stroke
    from vdbflow.draw.refit import insert_knots

    s = Stroke(np.array([[0.0, 0, 0], [1, 2, 0], [3, 2, 1], [4, 0, 0], [6, 1, 0]]), weights=[1, 2, 1, 0.5, 1])
    r = insert_knots(s, [0.2, 0.7, 0.7])
    assert r.count == s.count + 3 and r.emission is None
    u = np.linspace(*s.domain, 101)
    np.testing.assert_allclose(r.evaluate(u), s.evaluate(u), atol=1e-12)


def _rigid(a, b, w):
    """Rotation R and translation T minimising sum w |R a + T - b|^2 (Kabsch), one sample alone."""
    sw = w.sum()
    ca = (w @ a) / sw
    cb = (w @ b) / sw
    hm = (a - ca).T @ ((b - cb) * w[:, None])
    u, _, vt = np.linalg.svd(hm)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cb - r @ ca


def test_rigid_motions_of_all_samples_at_once_are_the_per_sample_ones_bit_for_bit():
    from vdbflow.draw.refit import _rigid_all, _rigid_one_weighting

    rng = np.random.default_rng(7)
    for n in (7, 64, 381):
        a = rng.normal(size=(n, 3)) * 10.0
        rot = np.linalg.qr(rng.normal(size=(40, 3, 3)))[0]
        b = a @ rot + rng.normal(size=(40, 1, 3)) + 1e-3 * rng.normal(size=(40, n, 3))
        b[3] = a  # the key itself
        b[5] = -a  # a reflection: the determinant's sign flips the last axis
        w = rng.uniform(0.5, 2.0, size=(40, n))
        w[:, 0] = 10.0 * n
        w /= w.sum(axis=1)[:, None]
        r, t = _rigid_all(a, b, w)
        for s in range(len(b)):
            rs, ts = _rigid(a, b[s], w[s])
            assert np.array_equal(r[s], rs) and np.array_equal(t[s], ts), (n, s)
        # one weighting for every sample (an emitted stroke's): all of them from one product, to rounding
        one = np.broadcast_to(w[0], w.shape)
        r, t = _rigid_all(a, b, np.ascontiguousarray(one))
        r1, t1 = _rigid_one_weighting(a, b.transpose(1, 0, 2).reshape(n, -1), w[0])
        assert r1.shape == r.shape and t1.shape == t.shape
        np.testing.assert_allclose(r1, r, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t1, t, rtol=0, atol=1e-11)
        assert np.allclose(np.linalg.det(r1[5]), 1.0)  # the reflection's last axis flipped there too
    r0, t0 = _rigid_all(a, b[:0], w[:0])
    assert r0.shape == (0, 3, 3) and t0.shape == (0, 3)
    r0, t0 = _rigid_one_weighting(a, np.empty((len(a), 0)), w[0])
    assert r0.shape == (0, 3, 3) and t0.shape == (0, 3)


@pytest.mark.parametrize("make", [wave_stroke, bezier_stroke])
@pytest.mark.parametrize("flip", [False, True])
def test_fits_of_one_operator_in_one_product_are_the_per_sample_fits(make, flip):
    """No coherence, fixed knots, the same weights at every sample (an emitted stroke's refit): all
    samples are fitted at once, as the columns of one matrix; the per-sample loop (weights scaled by 2
    at one sample: the same normalised weights, so the same fits, but not the one product) gives them
    to rounding (one product sums the same terms in other blocks than a product per sample)."""
    key = make()
    u = sample_params(key, 1.0)
    x0 = key.evaluate(u)
    rng = np.random.default_rng(2)
    xyz = np.stack(
        [
            x0 @ np.linalg.qr(rng.normal(size=(3, 3)))[0] + rng.normal(size=3) + 0.05 * j * rng.normal(size=x0.shape)
            for j in range(9)
        ]
    )
    xyz[4] = x0
    if flip:  # the curve kept in the drawn direction: a reversed view, as emitted_curves passes it
        u, xyz = u[::-1], xyz[:, ::-1]
    w = np.ones(xyz.shape[:2])
    w[:, 0] = 10.0 * len(u)
    kw = dict(frames=np.arange(9.0), smoothing=0.0, coherence=0.0, dynamic_points=False, sample_weights=w)
    fast = refit_stroke(key, u, xyz, 4, **kw)
    w2 = w.copy()
    w2[7] *= 2.0
    loop = refit_stroke(key, u, xyz, 4, **{**kw, "sample_weights": w2})
    for j, (a, b) in enumerate(zip(fast, loop)):
        np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-12 * np.abs(b[0]).max(), err_msg=str(j))
        assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2]), j
        assert a[0].flags.c_contiguous and a[0].shape == b[0].shape
    assert fast[4][0] is key.points
    assert max(np.abs(curve_points(c) - curve_points(fast[4])).max() for c in fast) > 0.1  # they moved
    # one row of weights, the same at every sample: the same fits, bit for bit
    row = refit_stroke(key, u, xyz, 4, **{**kw, "sample_weights": w[0].copy()})
    assert all(a[0].tobytes() == b[0].tobytes() and np.array_equal(a[2], b[2]) for a, b in zip(fast, row))
    # and in the per-sample loop (coherence on): as the rows repeated
    kw_c = {**kw, "coherence": 1.0}
    per_row = refit_stroke(key, u, xyz, 4, **{**kw_c, "sample_weights": w[0].copy()})
    per_all = refit_stroke(key, u, xyz, 4, **kw_c)
    assert all(a[0].tobytes() == b[0].tobytes() for a, b in zip(per_row, per_all))

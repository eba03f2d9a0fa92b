"""Substep times, the Hermite position spline, central differences, mesh helpers."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import ExportError
from vdbflow.export.motion import array_motion, is_closed, sampled_matrices, triangulate
from vdbflow.export.velocity import (
    SampledPoints,
    central_difference,
    difference_kind,
    substep_time_codes,
)


def test_substep_time_codes():
    t = substep_time_codes(3, 5, 4)
    assert len(t) == 12
    np.testing.assert_allclose(t[:5], [3.0, 3.25, 3.5, 3.75, 4.0])
    assert t[-1] == pytest.approx(5.75)


def _quadratic(t):
    t = np.asarray(t, float)
    return np.stack([1 + 2 * t + 0.5 * t * t, -t * t, 3 + 0 * t], axis=-1)[..., None, :]


@pytest.mark.parametrize("times", [np.arange(1.0, 9.0), np.array([0.0, 0.4, 1.5, 2.0, 3.7, 4.0])])
def test_hermite_passes_through_samples_and_reproduces_quadratics(times):
    sp = SampledPoints(times, _quadratic(times))
    for t in times:
        np.testing.assert_allclose(sp.at(t), _quadratic(t), atol=1e-12)
    for t in np.linspace(times[0], times[-1], 37):
        np.testing.assert_allclose(sp.at(t), _quadratic(t), atol=1e-9)


def test_hermite_velocity_is_continuous_where_linear_would_jump():
    times = np.arange(0.0, 10.0)
    p = np.sin(times)[:, None, None] * np.array([1.0, 0, 0])
    sp = SampledPoints(times, p)
    e = 1e-6
    for k in range(2, 8):
        left = (sp.at(k) - sp.at(k - e)) / e
        right = (sp.at(k + e) - sp.at(k)) / e
        np.testing.assert_allclose(left, right, atol=1e-4)
        # and the tangent is close to the true derivative
        assert abs(left[0, 0] - np.cos(k)) < 0.2


def test_hermite_extrapolates_linearly_along_the_end_tangent():
    times = np.arange(0.0, 5.0)
    sp = SampledPoints(times, _quadratic(times))
    slope = (sp.at(4.0) - sp.at(4.0 - 1e-6)) / 1e-6
    np.testing.assert_allclose(sp.at(5.0), sp.at(4.0) + slope, atol=1e-4)
    # ... for one time code, then it holds
    np.testing.assert_allclose(sp.at(9.0), sp.at(5.0), atol=1e-12)
    np.testing.assert_allclose(sp.at(-7.0), sp.at(-1.0), atol=1e-12)


def test_sampled_points_rejects_nan_naming_the_frame():
    p = np.zeros((3, 2, 3))
    p[1, 0, 2] = np.nan
    with pytest.raises(ExportError, match=r"/geo: non-finite .* at frame 12"):
        SampledPoints([11.0, 12.0, 13.0], p, name="/geo")


def test_sampled_points_rejects_bad_shapes_and_times():
    with pytest.raises(ExportError, match="shape"):
        SampledPoints([1.0, 2.0], np.zeros((3, 2, 3)))
    with pytest.raises(ExportError, match="increase"):
        SampledPoints([1.0, 1.0], np.zeros((2, 2, 3)))


def test_difference_kinds():
    assert difference_kind(1.0, 0.25, 1.0, 10.75) == "forward"
    assert difference_kind(1.25, 0.25, 1.0, 10.75) == "central"
    assert difference_kind(10.75, 0.25, 1.0, 10.75) == "backward"
    with pytest.raises(ExportError, match="shorter than one substep"):
        difference_kind(1.0, 0.5, 1.0, 1.1)


def test_central_difference_exact_for_quadratic_motion():
    times = np.arange(0.0, 8.0)
    sp = SampledPoints(times, _quadratic(times))
    fps, step = 24.0, 0.1
    t = 3.3
    v = central_difference(sp.at(t - step), sp.at(t), sp.at(t + step), kind="central", delta_seconds=step / fps)
    # d/dt in seconds of the quadratic in frames: (2 + t, -2t, 0) * fps
    np.testing.assert_allclose(v[0], np.array([2 + t, -2 * t, 0.0]) * fps, rtol=1e-9)
    f = central_difference(sp.at(t), sp.at(t), sp.at(t + step), kind="forward", delta_seconds=step / fps)
    b = central_difference(sp.at(t - step), sp.at(t), sp.at(t), kind="backward", delta_seconds=step / fps)
    np.testing.assert_allclose((f + b) / 2, v, rtol=1e-9)


def test_triangulate_fans_and_checks_indices():
    tris = triangulate([4, 3], [0, 1, 2, 3, 3, 2, 4])
    np.testing.assert_array_equal(tris, [[0, 1, 2], [0, 2, 3], [3, 2, 4]])
    with pytest.raises(ExportError, match="sum to"):
        triangulate([4], [0, 1, 2])
    with pytest.raises(ExportError, match="outside"):
        triangulate([3], [0, 1, 7], point_count=3)


def test_is_closed():
    tet = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    assert is_closed(tet)
    assert not is_closed(tet[:3])


def test_sampled_matrices_interpolates_translation():
    m = np.stack([np.eye(4) for _ in range(4)])
    m[:, 0, 3] = [0.0, 1.0, 2.0, 3.0]
    at = sampled_matrices([1.0, 2.0, 3.0, 4.0], m)
    np.testing.assert_allclose(at(2.5)[0, 3], 1.5)
    np.testing.assert_allclose(at(2.5)[:3, :3], np.eye(3))


def test_array_motion_splits_prims_and_checks_shapes():
    times = np.array([1.0, 2.0, 3.0])
    pts = np.zeros((3, 7, 3))
    tris = np.array([[0, 1, 2], [3, 4, 5], [4, 5, 6]])
    m = array_motion(
        times, pts, tris, fps=24, prim_names=["/a", "/b"], prim_point_counts=[3, 4], prim_triangle_counts=[1, 2]
    )
    assert m.names == ("/a", "/b")
    np.testing.assert_array_equal(m.prim_triangles(1), [[3, 4, 5], [4, 5, 6]])
    with pytest.raises(ExportError, match="another prim"):
        array_motion(
            times,
            pts,
            np.array([[0, 1, 4], [3, 4, 5], [4, 5, 6]]),
            fps=24,
            prim_names=["/a", "/b"],
            prim_point_counts=[3, 4],
            prim_triangle_counts=[1, 2],
        )
    with pytest.raises(ExportError, match="shape"):
        array_motion(times, pts[:2], tris, fps=24)

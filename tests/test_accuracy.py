"""Accuracy of the advection engine on fields the grids represent exactly.

Trilinear interpolation reproduces a field linear in space, and linear time
interpolation one linear in time, so what remains is the integrator's own error.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vdbflow import MotionSequence, SparseGrid, Transform, advect_points, advect_sequence

TR = Transform.uniform(0.5, (0.1, -0.2, 0.0))


def _box(span_xy, span_z):
    r = np.arange(-span_xy, span_xy + 1)
    rz = np.arange(-span_z, span_z + 1)
    return np.stack(np.meshgrid(r, r, rz, indexing="ij"), -1).reshape(-1, 3)


def _linear_grid(J, dtype=np.float32, span_xy=28, span_z=3):
    ijk = _box(span_xy, span_z)
    p = TR.index_to_world(ijk)
    return SparseGrid.from_coords(ijk, (p @ np.asarray(J).T).astype(dtype), transform=TR, name="vel")


ROT = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]  # rigid rotation about z, 1 rad/s


@pytest.mark.parametrize("method", ["trilinear", "active"])
def test_rigid_rotation_stays_on_the_circle(method):
    g = _linear_grid(ROT)
    p0 = np.array([[10.0, 0.0, 0.0], [0.0, -6.0, 0.5], [4.0, 4.0, -1.0]])
    r0 = np.linalg.norm(p0[:, :2], axis=1)
    p = advect_points(g, p0, 2 * np.pi / 250, 250, order=4, method=method)
    assert np.abs(np.linalg.norm(p[:, :2], axis=1) - r0).max() < 1e-4
    np.testing.assert_allclose(p, p0, atol=1e-3)  # one full turn
    np.testing.assert_allclose(p[:, 2], p0[:, 2], atol=1e-6)
    # the same through a sequence of identical grids
    seq = MotionSequence.from_grids([g] * 11, np.linspace(0, 2 * np.pi, 11))
    tj = advect_sequence(seq, p0, 0.0, 2 * np.pi, steps_per_substep=25, method=method)
    radii = np.linalg.norm(tj.xyz_ws[..., :2], axis=2)
    assert tj.xyz_ws.shape == (251, 3, 3)
    assert np.abs(radii - r0).max() < 1e-4


def test_euler_and_rk2_drift_off_the_circle_by_their_order():
    g = _linear_grid(ROT)
    p0 = np.array([[10.0, 0.0, 0.0]])
    dr = [abs(np.linalg.norm(advect_points(g, p0, 2 * np.pi / 250, 250, order=o)[0, :2]) - 10.0) for o in (1, 2, 4)]
    assert dr[0] > 0.5 and 1e-5 < dr[1] < 1e-3 and dr[2] < 1e-7


A0 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -0.2]])
A1 = np.array([[0.6, 0.0, 0.4], [0.0, -0.6, 0.0], [0.2, 0.0, 0.0]])


@pytest.fixture(scope="module")
def time_varying():
    """v(x, t) = (A0 + t A1) x on vec3d grids at five substeps of [0, 1]."""
    times = np.linspace(0.0, 1.0, 5)
    ijk = _box(24, 24)[::1]
    p = TR.index_to_world(ijk)
    grids = [SparseGrid.from_coords(ijk, p @ (A0 + t * A1).T, transform=TR, name="vel") for t in times]
    assert grids[0].value_type == "vec3d"
    return MotionSequence.from_grids(grids, times)


def _exact(p0, t0, t1):
    def rhs(t, y):
        return ((A0 + t * A1) @ y.reshape(-1, 3).T).T.reshape(-1)

    sol = solve_ivp(rhs, (t0, t1), p0.reshape(-1), method="DOP853", rtol=1e-13, atol=1e-13)
    return sol.y[:, -1].reshape(-1, 3)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_measured_convergence_order(time_varying, order):
    p0 = np.array([[3.0, 1.0, 0.5], [-2.0, 2.5, -1.0], [0.5, -3.0, 2.0]])
    exact = _exact(p0, 0.0, 1.0)
    sps = np.array([1, 2, 4, 8, 16])
    errs = np.array(
        [
            np.abs(
                advect_sequence(time_varying, p0, 0.0, 1.0, order=order, steps_per_substep=int(k)).final - exact
            ).max()
            for k in sps
        ]
    )
    h = 0.25 / sps
    if order == 4:
        keep = errs > 1e-11  # stop before float64 round-off
        h, errs = h[keep], errs[keep]
        assert len(h) >= 3
    slope = np.polyfit(np.log(h), np.log(errs), 1)[0]
    assert abs(slope - order) < 0.25, (order, slope, errs)


def test_backward_convergence_matches_forward(time_varying):
    p1 = np.array([[3.0, 1.0, 0.5]])
    exact = _exact(p1, 1.0, 0.0)
    e = [np.abs(advect_sequence(time_varying, p1, 1.0, 0.0, steps_per_substep=k).final - exact).max() for k in (2, 4)]
    assert e[1] < e[0] / 10 and e[1] < 1e-5


def test_identities(time_varying, rng):
    p0 = rng.uniform(-3, 3, (10, 3))
    same = advect_sequence(time_varying, p0, 0.5, 0.5)
    np.testing.assert_array_equal(same.final, p0)
    zero = MotionSequence.from_grids(
        [g.replace(leaf_values=np.zeros_like(g.leaf_values)) for g in (time_varying.grid(0), time_varying.grid(1))],
        [0.0, 1.0],
    )
    for order in (1, 2, 3, 4):
        tj = advect_sequence(zero, p0, 0.0, 1.0, order=order, steps_per_substep=3)
        np.testing.assert_array_equal(tj.xyz_ws, np.broadcast_to(p0, tj.xyz_ws.shape))


@pytest.mark.slow
def test_table_7_1_tail_vertex_through_the_exported_bird_cache(tmp_path):
    """The thesis's Table 7.1: a point seeded at the vertex on the back edge of the
    bird's tail, advected for 125 frames x 10 substeps through the exported cache,
    stays within 0.07% of the motion box of the vertex at every substep."""
    from vdbflow.app import scenes
    from vdbflow import export_motion

    frames, n = 125, 10
    first = scenes.FIRST_FRAME
    mesh = scenes.bird_mesh()
    motion, pts = scenes.bird_motion(first, first + frames + 1, n)
    export_motion(
        motion,
        tmp_path / "cache",
        voxel_size=0.25,
        substeps=n,
        frames=(first, first + frames),
        progress=False,
        write_usd=False,
    )
    seq = MotionSequence.open(tmp_path / "cache")
    t0, t1 = seq.times[0], seq.times[frames * n]
    tv = mesh.tail_vertex
    tj = advect_sequence(seq, scenes.bird_points(t0 * scenes.FPS)[tv][None], t0, t1)
    assert len(tj.times) == frames * n + 1
    truth = np.array([scenes.bird_points(t * scenes.FPS)[tv] for t in tj.times])
    err = np.linalg.norm(tj.xyz_ws[:, 0] - truth, axis=1)
    box = pts[: frames * n + 1].reshape(-1, 3)
    extent = (box.max(axis=0) - box.min(axis=0)).max()
    assert extent > 150  # the bird really travels
    assert err.max() <= 0.0007 * extent, (err.max(), extent)
    assert tj.inside.all()

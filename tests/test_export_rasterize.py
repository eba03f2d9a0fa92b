"""Band rasterization: closest point, nearest surface wins in 3D, interior fill."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from vdbflow.export.rasterize import (
    closest_point_barycentric,
    fill_interior,
    find_voxel,
    rasterize_band,
)
from vdbflow.export.voxels import VoxelTable


def _closest_reference(p, a, b, c):
    """Closest point by brute force: the plane projection if inside, else the best edge point."""
    n = np.cross(b - a, c - a)
    cands = []
    if np.linalg.norm(n) > 0:
        n = n / np.linalg.norm(n)
        q = p - np.dot(p - a, n) * n
        m = np.array([a - c, b - c]).T
        uv, *_ = np.linalg.lstsq(m, q - c, rcond=None)
        if uv.min() >= 0 and uv.sum() <= 1:
            cands.append(q)
    for s, e in ((a, b), (a, c), (b, c)):
        d = e - s
        t = 0.0 if not d.any() else np.clip(np.dot(p - s, d) / np.dot(d, d), 0, 1)
        cands.append(s + t * d)
    return min(cands, key=lambda q: np.linalg.norm(p - q))


def test_closest_point_matches_reference(rng):
    for _ in range(400):
        a, b, c, p = rng.normal(size=(4, 3)) * rng.uniform(0.1, 3)
        u, v, w = closest_point_barycentric(*p, *a, *b, *c)
        assert min(u, v, w) >= -1e-12 and abs(u + v + w - 1) < 1e-12
        q = u * a + v * b + w * c
        r = _closest_reference(p, a, b, c)
        assert np.linalg.norm(p - q) <= np.linalg.norm(p - r) + 1e-9


def test_closest_point_degenerate_triangles(rng):
    a = np.array([0.0, 0, 0])
    b = np.array([2.0, 0, 0])
    p = np.array([1.0, 1.0, 0.0])
    u, v, w = closest_point_barycentric(*p, *a, *b, *a)  # a segment
    np.testing.assert_allclose(u * a + v * b + w * a, [1.0, 0, 0])
    u, v, w = closest_point_barycentric(*p, *b, *b, *b)  # a point
    assert (u, v, w) and np.allclose((u + v + w), 1)


def _brute_band(pts, vel, tris, band):
    lo = np.floor(pts.min(axis=0) - band).astype(int)
    hi = np.ceil(pts.max(axis=0) + band).astype(int)
    out = {}
    for ijk in np.stack(np.meshgrid(*[np.arange(l, h + 1) for l, h in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3):
        p = ijk.astype(float)
        best = None
        for t in tris:
            a, b, c = pts[t]
            q = _closest_reference(p, a, b, c)
            d = np.linalg.norm(p - q)
            if d <= band and (best is None or d < best[0]):
                m = np.array([a - c, b - c]).T
                uv, *_ = np.linalg.lstsq(m, q - c, rcond=None)
                wts = np.array([uv[0], uv[1], 1 - uv.sum()])
                best = (d, wts @ vel[t])
        if best is not None:
            out[tuple(ijk)] = best[1]
    return out


def test_band_matches_brute_force(rng):
    pts = rng.uniform(-3, 3, size=(6, 3))
    vel = rng.normal(size=(6, 3))
    tris = np.array([[0, 1, 2], [2, 3, 4], [1, 4, 5]])
    t = VoxelTable(16)
    rasterize_band(t, pts, vel, tris, band=1.5)
    ref = _brute_band(pts, vel, tris, 1.5)
    got = dict(zip(map(tuple, t.coords()), t.vectors()))
    # voxels exactly at the band's edge may differ by rounding; none here with random input
    assert set(got) == set(ref)
    for k, v in ref.items():
        np.testing.assert_allclose(got[k], v, atol=1e-9)


def _quad(z, v, size=6.0):
    s = size / 2
    pts = np.array([[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]], float)
    return pts, np.tile(v, (4, 1)).astype(float), np.array([[0, 1, 2], [0, 2, 3]])


def test_nearest_surface_wins_in_3d():
    # two parallel plates 3 voxels apart, moving in opposite directions
    p1, v1, t1 = _quad(0.2, [1.0, 0, 0])
    p2, v2, t2 = _quad(3.2, [-1.0, 0, 0])
    pts = np.concatenate([p1, p2])
    vel = np.concatenate([v1, v2])
    tris = np.concatenate([t1, t2 + 4])
    for order in (tris, tris[::-1]):
        t = VoxelTable()
        rasterize_band(t, pts, vel, order, band=2.0)
        got = dict(zip(map(tuple, t.coords()), t.vectors()))
        for k, z_expect in ((0, 1.0), (1, 1.0), (2, -1.0), (3, -1.0), (-1, 1.0), (5, -1.0)):
            assert got[(0, 0, k)][0] == z_expect, (k, got[(0, 0, k)])
        assert (0, 0, -2) not in got and (0, 0, 6) not in got


def test_band_radius_and_capacity_growth():
    p, v, tr = _quad(0.0, [0.0, 0.0, 2.5], size=40.0)
    t = VoxelTable(64)  # far too small: the pass must grow and redo
    n = rasterize_band(t, p, v, tr, band=2.0)
    c = t.coords()
    assert set(np.unique(c[:, 2])) == {-2, -1, 0, 1, 2}
    g = np.stack(np.meshgrid(*[np.arange(-23, 24)] * 3, indexing="ij"), -1).reshape(-1, 3)
    d2 = np.maximum(np.abs(g[:, 0]) - 20, 0) ** 2 + np.maximum(np.abs(g[:, 1]) - 20, 0) ** 2 + g[:, 2] ** 2
    assert set(map(tuple, c)) == set(map(tuple, g[d2 <= 4]))
    assert t.capacity >= n > 64
    np.testing.assert_allclose(t.vectors(), np.tile([0.0, 0.0, 2.5], (n, 1)), rtol=1e-12)


def _cube(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    pts = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in faces for t in ((a, b, c), (a, c, d))])
    return pts, tris


def test_interior_fill_is_exact_for_rigid_rotation():
    pts, tris = _cube((-10.2, -8.3, -6.1), (9.7, 8.9, 7.4))
    omega = np.array([0.3, -0.2, 1.0])
    vel = np.cross(omega, pts)
    t = VoxelTable()
    rasterize_band(t, pts, vel, tris, band=1.0)
    nb = t.n
    fill_interior(t, pts, vel, tris)
    c = t.coords()
    assert t.n > nb
    # every voxel centre inside the box is present
    inside = np.stack(np.meshgrid(np.arange(-10, 10), np.arange(-8, 9), np.arange(-6, 8), indexing="ij"), -1).reshape(
        -1, 3
    )
    have = set(map(tuple, c))
    assert all(tuple(x) in have for x in inside)
    # interior values interpolate linearly along columns: exact for an affine velocity field
    interior = t.vectors()[nb:]
    np.testing.assert_allclose(interior, np.cross(omega, c[nb:].astype(float)), atol=1e-5)
    # and band voxels keep their closest-point values
    assert find_voxel(t, (0, 0, 7)) < nb


@pytest.mark.parametrize("moving", ["rigid", "deforming"])
def test_linear_extension_holds_the_surface_motion_at_every_voxel_centre(moving):
    # a closed octahedron; rigid motion is affine in space, so with extension="linear" every band
    # voxel (faces, edges and vertices alike) holds the rigid velocity of its own centre, while
    # "nearest" holds that of its closest surface point
    pts = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float) * 6 + 0.3
    tris = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    omega, c0 = np.array([0.3, -0.7, 0.5]), np.array([1.0, 2.0, -0.5])
    vel = np.cross(omega, pts) + c0
    if moving == "deforming":  # a uniform stretch along x on top: affine too, but not skew
        vel = vel + pts * np.array([0.2, 0.0, 0.0])
    got = {}
    for ext in ("nearest", "linear"):
        t = VoxelTable()
        rasterize_band(t, pts, vel, tris, band=2.0, extension=ext)
        c = t.coords().astype(float)
        exact = np.cross(omega, c) + c0 + (c * np.array([0.2, 0.0, 0.0]) if moving == "deforming" else 0)
        got[ext] = np.abs(t.vectors() - exact).max()
    assert got["nearest"] > 0.5
    if moving == "rigid":
        assert got["linear"] < 1e-5
    else:  # the normal derivative is taken as a rigid one's: off by the stretch's normal part only
        assert got["linear"] < 0.5 * got["nearest"]
    with pytest.raises(ValueError, match="extension"):
        rasterize_band(VoxelTable(), pts, vel, tris, extension="cubic")


def test_interior_adds_exactly_the_core_beyond_the_band():
    pts, tris = _cube((-3.5, -3.5, -3.5), (3.5, 3.5, 3.5))
    vel = np.zeros_like(pts)
    t = VoxelTable()
    rasterize_band(t, pts, vel, tris, band=1.0)
    before = t.n
    n = fill_interior(t, pts, vel, tris)
    assert n - before == 5**3  # voxels -2..2 are farther than one voxel from the faces at +-3.5
    assert find_voxel(t, (0, 0, 0)) >= before
    assert find_voxel(t, (0, 0, 9)) == -1


@pytest.mark.parametrize("band", [0.5, 1.0, 3.0])
def test_every_voxel_within_band(rng, band):
    pts = rng.uniform(-5, 5, size=(30, 3))
    tris = rng.integers(0, 30, size=(20, 3))
    t = VoxelTable()
    rasterize_band(t, pts, np.zeros_like(pts), tris, band=band)
    assert np.all(t.dist2[: t.n] <= band * band * (1 + 1e-9))


@numba.njit(cache=False)
def _reference_band(pts, vel, tris, band, lo, hi):
    """Every voxel of the box against every triangle (Voronoi-region closest point): slow and simple."""
    nx, ny, nz = hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1
    best = np.full((nx, ny, nz), np.inf)
    val = np.zeros((nx, ny, nz, 3))
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                px, py, pz = float(lo[0] + i), float(lo[1] + j), float(lo[2] + k)
                for t in range(tris.shape[0]):
                    a, b, c = tris[t, 0], tris[t, 1], tris[t, 2]
                    u, v, w = closest_point_barycentric(
                        px,
                        py,
                        pz,
                        pts[a, 0],
                        pts[a, 1],
                        pts[a, 2],
                        pts[b, 0],
                        pts[b, 1],
                        pts[b, 2],
                        pts[c, 0],
                        pts[c, 1],
                        pts[c, 2],
                    )
                    qx = u * pts[a, 0] + v * pts[b, 0] + w * pts[c, 0] - px
                    qy = u * pts[a, 1] + v * pts[b, 1] + w * pts[c, 1] - py
                    qz = u * pts[a, 2] + v * pts[b, 2] + w * pts[c, 2] - pz
                    d2 = qx * qx + qy * qy + qz * qz
                    if d2 < best[i, j, k]:
                        best[i, j, k] = d2
                        for m in range(3):
                            val[i, j, k, m] = u * vel[a, m] + v * vel[b, m] + w * vel[c, m]
    return best, val


def _compare_with_reference(pts, vel, tris, band):
    t = VoxelTable()
    rasterize_band(t, pts, vel, tris, band=band)
    lo = np.floor(pts.min(axis=0) - band - 1).astype(np.int64)
    hi = np.ceil(pts.max(axis=0) + band + 1).astype(np.int64)
    best, val = _reference_band(pts, vel, tris.astype(np.int64), band, lo, hi)
    inside = np.argwhere(best <= band * band)
    got = dict(zip(map(tuple, t.coords() - lo), t.vectors()))
    assert set(got) == set(map(tuple, inside))
    for c in map(tuple, inside):
        np.testing.assert_allclose(got[c], val[c], atol=1e-6)
    return len(inside)


def test_feature_rasterization_equals_the_per_triangle_reference_on_a_jittered_sphere(rng):
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_export_analytic import _sphere

    pts, tris = _sphere(nu=10, nv=7)
    pts = pts * 3.1 + rng.normal(scale=0.15, size=pts.shape) + [0.37, -0.21, 0.13]
    vel = rng.normal(size=pts.shape)
    assert _compare_with_reference(pts, vel, tris, 1.7) > 200


def test_feature_rasterization_equals_the_reference_on_a_triangle_soup_with_slivers(rng):
    pts = rng.uniform(-3, 3, size=(14, 3))
    pts[5] = (pts[3] + pts[4]) / 2  # a zero-area (collinear) triangle below
    pts[9] = pts[8] + 1e-9  # a near-duplicate vertex
    vel = rng.normal(size=pts.shape)
    # coincident surface points carry one velocity (else "the nearest" is a coin toss)
    vel[5] = (vel[3] + vel[4]) / 2
    vel[9] = vel[8]
    tris = np.array(
        [[0, 1, 2], [1, 2, 3], [3, 4, 5], [6, 6, 7], [8, 9, 10], [11, 11, 11], [0, 2, 12], [2, 12, 13], [1, 2, 13]]
    )  # edge (1, 2) is shared by three faces
    assert _compare_with_reference(pts, vel, tris, 1.3) > 50


def _gradients_by_arrays(p, v, t):
    """velocity_gradients as whole-array numpy expressions (what its loops must equal bit for bit)."""
    t = np.asarray(t, np.int64).reshape(-1, 3)
    grad = np.zeros((len(p), 3, 3))
    e1, e2 = p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]
    dv1, dv2 = v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]
    nrm = np.cross(e1, e2)
    area2 = np.linalg.norm(nrm, axis=1)
    ok = area2 > 1e-12 * np.maximum((e1 * e1).sum(1) * (e2 * e2).sum(1), 1e-300) ** 0.5
    e1, e2, dv1, dv2, nrm, area2, t = e1[ok], e2[ok], dv1[ok], dv2[ok], nrm[ok], area2[ok], t[ok]
    n = nrm / area2[:, None]
    g11, g12, g22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    r1, r2 = -(n * dv1).sum(1), -(n * dv2).sum(1)
    det = g11 * g22 - g12 * g12
    al, be = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
    w = al[:, None] * e1 + be[:, None] * e2
    rows = np.stack([np.cross(e2, n), np.cross(n, e1), np.cross(e1, e2)], axis=1)
    det = (e1 * rows[:, 0]).sum(1)
    J = np.stack([dv1, dv2, w], axis=2) @ (rows / det[:, None, None])
    idx = t.T.reshape(-1)
    wgt = np.tile((area2[:, None] * J.reshape(-1, 9)), (3, 1))
    a = np.bincount(idx, weights=np.tile(area2, 3), minlength=len(p))
    for c in range(9):
        grad.reshape(-1, 9)[:, c] = np.bincount(idx, weights=wgt[:, c], minlength=len(p))
    grad[a > 0] /= a[a > 0, None, None]
    return grad


def test_velocity_gradients_are_the_array_formula_bit_for_bit(rng):
    """On the demo bird in flight (every shot) and on soups with slivers, repeated corners and zero
    (signed) velocities: the same bits as the array expressions, so an export's files do not change."""
    from vdbflow.app import scenes
    from vdbflow.export.rasterize import velocity_gradients

    t = np.asarray(scenes.bird_mesh().triangles)
    for shot in scenes.SHOTS:
        for tc in (-11.0, 1.0, 37.3, 144.9):
            p, v = scenes.bird_points(tc, shot) / 0.5, scenes.bird_velocities(tc, shot)
            assert velocity_gradients(p, v, t).tobytes() == _gradients_by_arrays(p, v, t).tobytes(), (shot, tc)
    for k in range(60):
        p, v = rng.normal(size=(30, 3)), rng.normal(size=(30, 3)) * (k % 3 != 0)
        if k % 5 == 0:
            v[:] = -0.0
        tt = rng.integers(0, 30, size=(50, 3))
        tt[::7, 1] = tt[::7, 0]
        p[3] = p[4]
        g = velocity_gradients(p, v, tt)
        assert g.tobytes() == _gradients_by_arrays(p, v, tt).tobytes(), k
    assert not velocity_gradients(p, v, np.zeros((0, 3), np.int64)).any()

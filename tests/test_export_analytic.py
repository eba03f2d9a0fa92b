"""Whole exports of analytic motions, checked voxel by voxel against the analytic velocity.

Positions are given at every substep time (as a Houdini script would hand
them over), so the only approximations are the central difference (relative
error ``(w d)^2 / 6`` for a rotation) and, for the sphere, its faceting.
"""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import read_grid
from vdbflow import array_motion, export_motion
from vdbflow.export.velocity import substep_time_codes

FPS = 24.0
N = 4


def _plate(half=4.0, n=9):
    s = np.linspace(-half, half, n)
    x, y = np.meshgrid(s, s, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    tris = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            tris += [(a, a + n, a + n + 1), (a, a + n + 1, a + 1)]
    return pts, np.array(tris)


def _sphere(nu=48, nv=24):
    th = np.linspace(0, np.pi, nv + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    pts = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    pts = np.concatenate([pts, [[0, 0, 1], [0, 0, -1]]])
    top, bot = len(pts) - 2, len(pts) - 1
    tris = []
    for i in range(nv - 2):
        for j in range(nu):
            a, b = i * nu + j, i * nu + (j + 1) % nu
            tris += [(a, b, b + nu), (a, b + nu, a + nu)]
    last = (nv - 2) * nu
    tris += [(top, (j + 1) % nu, j) for j in range(nu)]
    tris += [(bot, last + j, last + (j + 1) % nu) for j in range(nu)]
    return pts, np.array(tris)


def _cache(tmp_path, times, pts, tris, **kw):
    m = array_motion(times, pts, tris, fps=FPS)
    s = export_motion(m, tmp_path / "cache", substeps=N, progress=False, write_usd=False, **kw)
    grids = [read_grid(x.path, "vel") for x in s.manifest.samples]
    return s, grids


def test_rigid_translation_every_voxel_exact(tmp_path):
    pts, tris = _plate()
    v = np.array([30.0, -12.0, 7.5])
    times = substep_time_codes(1, 4, N)
    P = pts[None] + v * ((times - 1) / FPS)[:, None, None]
    s, grids = _cache(tmp_path, times, P, tris, voxel_size=0.5, frames=(1, 3))
    assert s.files == 12
    for g in grids:
        vals = g.values()
        assert len(vals) == g.active_voxel_count > 0
        np.testing.assert_allclose(vals, np.broadcast_to(v, vals.shape), rtol=1e-6)
        # the band is 2 voxels either side of the plate (4 or 5 layers), plus the halo shells
        z = g.coords()[:, 2]
        assert z.max() - z.min() + 1 >= 4 + 2 * g.metadata["vdbflow_dilation"]


def _closest_on_rotated_square(xyz, theta, half):
    c, s = np.cos(theta), np.sin(theta)
    # into the square's frame, clamp, back out
    lx = c * xyz[:, 0] + s * xyz[:, 1]
    ly = -s * xyz[:, 0] + c * xyz[:, 1]
    lx, ly = np.clip(lx, -half, half), np.clip(ly, -half, half)
    return np.stack([c * lx - s * ly, s * lx + c * ly, np.zeros(len(xyz))], axis=1)


def test_rigid_rotation_band_voxels_match_the_closest_surface_point(tmp_path):
    half = 4.0
    pts, tris = _plate(half, 13)
    omega = 2.0  # rad/s about +z
    times = substep_time_codes(1, 4, N)
    ang = omega * (times - 1) / FPS
    c, s = np.cos(ang), np.sin(ang)
    P = np.stack(
        [
            c[:, None] * pts[:, 0] - s[:, None] * pts[:, 1],
            s[:, None] * pts[:, 0] + c[:, None] * pts[:, 1],
            np.zeros((len(times), len(pts))),
        ],
        axis=-1,
    )
    # frames 2..3 of samples 1..3.75: every substep has both neighbours (central differences)
    summ, grids = _cache(tmp_path, times, P, tris, voxel_size=0.25, frames=(2, 3), dilation=2)
    checked = 0
    for sample, g in zip(summ.manifest.samples, grids):
        theta = omega * (sample.time_code - 1) / FPS
        ijk = g.coords()
        xyz = g.transform.index_to_world(ijk)
        q = _closest_on_rotated_square(xyz, theta, half)
        band = np.linalg.norm(xyz - q, axis=1) <= 2 * 0.25 * (1 - 1e-9)
        expect = np.cross([0.0, 0.0, omega], q)
        vals = g.values().astype(np.float64)
        err = np.linalg.norm(vals[band] - expect[band], axis=1)
        # central difference: |v| (1 - sin(w d) / (w d)) ~ 1e-5 relative; float32 storage
        assert err.max() < 1e-4 * omega * half * 1.5 + 1e-5, err.max()
        # halo voxels: means of neighbours, within a few voxels' worth of the linear field
        herr = np.linalg.norm(vals[~band] - expect[~band], axis=1)
        assert (~band).sum() > 0 and herr.max() < omega * 0.25 * 4
        checked += band.sum()
    assert checked > 5000


@pytest.mark.parametrize("interior", [False, True])
def test_pulsating_sphere_radial_velocity(tmp_path, interior):
    pts, tris = _sphere()
    r0, amp, hz = 3.0, 0.2, 1.5
    times = substep_time_codes(1, 3, N)
    sec = (times - 1) / FPS
    r = r0 * (1 + amp * np.sin(2 * np.pi * hz * sec))
    P = pts[None] * r[:, None, None]
    summ, grids = _cache(tmp_path, times, P, tris, voxel_size=0.25, frames=(1, 2), interior=interior, dilation=0)
    for sample, g in zip(summ.manifest.samples, grids):
        t = (sample.time_code - 1) / FPS
        rt = r0 * (1 + amp * np.sin(2 * np.pi * hz * t))
        dr = r0 * amp * 2 * np.pi * hz * np.cos(2 * np.pi * hz * t)
        xyz = g.transform.index_to_world(g.coords())
        d = np.linalg.norm(xyz, axis=1)
        vals = g.values().astype(np.float64)
        # the facets lie up to 0.03 inside the sphere: keep clear of the band's edge
        band = np.abs(d - rt) <= 2 * 0.25 - 0.03
        if not interior:
            assert (np.abs(d - rt) <= 2 * 0.25 + 0.03).all()
        # band: the surface's radial speed along the outward normal
        expect = dr * xyz[band] / d[band, None]
        err = np.linalg.norm(vals[band] - expect, axis=1)
        assert err.max() < 0.03 * abs(dr) + 1e-3, (err.max(), dr)
        if interior:
            core = d < rt - 2 * 0.25 - 0.03
            assert core.sum() > 100
            # inside, interpolation along columns of the homologous field (dr / r) x
            np.testing.assert_allclose(vals[core], (dr / rt) * xyz[core], atol=0.03 * abs(dr) + 1e-3)


@pytest.mark.parametrize("shot, per_frame", [("glide", 1), ("flap", 10)])
def test_demo_bird_export_matches_its_analytic_velocity(tmp_path, shot, per_frame):
    """The glide shot baked once a frame; the flap shot (wings at 2.5 Hz) baked at the export's
    substeps, as the demo bakes it: once a frame its central differences across 1/24 s miss the
    flap's curvature (95th percentile 0.12 of the largest speed, against 0.019 baked at substeps)."""
    from vdbflow.app import scenes
    from vdbflow.adapters.usd.stage import export_stage

    scene = scenes.write_bird_scene(tmp_path / "bird.usda", frames=14, shot=shot, samples_per_frame=per_frame)
    s = export_stage(
        scene,
        tmp_path / "c",
        voxel_size=scenes.DEMO_VOXEL_SIZE,
        substeps=scenes.DEMO_SUBSTEPS,
        frames=(5, 7),
        progress=False,
    )
    assert s.files == 30 and s.manifest.prims == scenes.PRIMS
    for sample in s.manifest.samples[::5]:
        g = read_grid(sample.path, "vel")
        p = scenes.bird_points(sample.time_code, shot)
        v = scenes.bird_velocities(sample.time_code, shot)
        ijk = np.rint(g.transform.world_to_index(p)).astype(np.int64)
        look = dict(zip(map(tuple, g.coords()), g.values()))
        got = np.array([look[tuple(c)] for c in ijk])  # every vertex's voxel is active
        err = np.linalg.norm(got - v, axis=1) / np.abs(v).max()
        # the voxel holds the velocity of the surface point nearest its centre (a fraction of a
        # voxel away; elsewhere on the bird where parts are close), from frames 1/24 s apart
        assert np.median(err) < 0.01 and np.percentile(err, 95) < 0.12, (np.median(err), np.percentile(err, 95))


@pytest.mark.slow
def test_full_demo_export(tmp_path):
    """The demo's 1440 substeps: every file present, one transform, the tail follows the analytic path."""
    from vdbflow import read_header
    from vdbflow.app import scenes
    from vdbflow.adapters.usd.stage import export_stage
    from vdbflow.io.manifest import read_manifest

    scene = scenes.write_bird_scene(tmp_path / "bird.usda")
    s = export_stage(
        scene, tmp_path / "c", voxel_size=scenes.DEMO_VOXEL_SIZE, substeps=scenes.DEMO_SUBSTEPS, progress=False
    )
    m = read_manifest(tmp_path / "c")
    assert s.files == len(m.samples) == scenes.FRAMES * scenes.DEMO_SUBSTEPS
    assert {read_header(x.path)[0].transform for x in m.samples[::97]} == {m.transform}
    tail = scenes.bird_mesh().tail_vertex
    errs = []
    for sample in m.samples[::60]:
        g = read_grid(sample.path, "vel")
        ijk = np.rint(g.transform.world_to_index(scenes.bird_points(sample.time_code)[tail])).astype(int)
        look = dict(zip(map(tuple, g.coords()), g.values()))
        v = scenes.bird_velocities(sample.time_code)[tail]
        errs.append(np.linalg.norm(look[tuple(ijk)] - v) / np.linalg.norm(v))
    assert np.median(errs) < 0.05, errs

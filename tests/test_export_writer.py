"""The cache writer: resume, farm splits, camera-relative velocity, bad input, nothing damaged."""

from __future__ import annotations

import os

import numpy as np
import pytest

from vdbflow import ExportError, MemoryCapError, Transform, read_grid
from vdbflow import array_motion, export_motion
from vdbflow.export.motion import CameraPath
from vdbflow.core.limits import set_memory_cap
from vdbflow.io.manifest import read_manifest

FPS = 24.0


def _motion(frames=(1, 6), v=(24.0, 6.0, 0.0), wobble=0.0):
    pts = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    times = np.arange(frames[0], frames[1] + 1, dtype=float)
    sec = (times - 1) / FPS
    P = pts[None] + np.asarray(v) * sec[:, None, None]
    P[:, :, 2] += wobble * np.sin(4 * sec)[:, None] * pts[None, :, 0]
    return array_motion(times, P, tris, fps=FPS)


def _snapshot(folder):
    return {p.relative_to(folder): (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.rglob("*") if p.is_file()}


def test_summary_and_manifest(tmp_path):
    s = export_motion(_motion(), tmp_path / "c", voxel_size=0.5, substeps=3, progress=False)
    assert s.files == 18 == s.written and s.kept == 0
    assert s.bytes_on_disk == sum(x.path.stat().st_size for x in s.manifest.samples)
    assert s.dense_bytes > 0 and s.active_voxels.min() > 0
    text = s.format()
    assert "18 (18 written" in text and "median" in text
    m = read_manifest(tmp_path / "c")
    assert m.frames == (1, 6) and m.substeps == 3 and m.transform == Transform.uniform(0.5)
    assert not [p for p in (tmp_path / "c").rglob("*") if p.name.endswith(".tmp")]


def test_resume_keeps_valid_files_and_redoes_missing_and_broken(tmp_path):
    out = tmp_path / "c"
    s = export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)
    files = [x.path for x in s.manifest.samples]
    before = {p: p.stat().st_mtime_ns for p in files}
    files[3].unlink()
    files[5].write_bytes(files[5].read_bytes()[:100])  # truncated
    s2 = export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)
    assert s2.written == 2 and s2.kept == len(files) - 2
    for i, p in enumerate(files):
        if i not in (3, 5):
            assert p.stat().st_mtime_ns == before[p]
    a = read_grid(files[5], "vel")
    assert a.active_voxel_count == s.active_voxels[5]
    # kept files report the same statistics as when they were written (from their headers)
    np.testing.assert_array_equal(s2.active_voxels, s.active_voxels)
    assert s2.dense_bytes == s.dense_bytes
    s3 = export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False, verify=True)
    assert s3.kept == len(files) and s3.written == 0


def test_changed_settings_redo_every_file(tmp_path):
    out = tmp_path / "c"
    export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)
    s = export_motion(_motion(), out, voxel_size=0.5, substeps=2, band=3.0, progress=False)
    assert s.written == s.files and s.kept == 0
    s = export_motion(_motion(v=(0, 0, 12.0)), out, voxel_size=0.5, substeps=2, band=3.0, progress=False)
    assert s.written == s.files
    s = export_motion(
        _motion(v=(0, 0, 12.0)), out, voxel_size=0.5, substeps=2, band=3.0, progress=False, extension="linear"
    )
    assert s.written == s.files
    with pytest.raises(ExportError, match="extension must be one of nearest, linear"):
        export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False, extension="cubic")


def test_farm_pieces_equal_one_run_and_merge_manifests(tmp_path):
    whole = export_motion(_motion(wobble=2.0), tmp_path / "whole", voxel_size=0.5, substeps=2, progress=False)
    out = tmp_path / "farm"
    export_motion(_motion(wobble=2.0), out, voxel_size=0.5, substeps=2, frames=(1, 3), progress=False)
    export_motion(_motion(wobble=2.0), out, voxel_size=0.5, substeps=2, frames=(4, 6), progress=False)
    m = read_manifest(out)
    assert m.frames == (1, 6) and len(m.samples) == 12
    for a, b in zip(whole.manifest.samples, m.samples):
        ga, gb = read_grid(a.path, "vel"), read_grid(b.path, "vel")
        np.testing.assert_array_equal(ga.coords(), gb.coords())
        np.testing.assert_array_equal(ga.values(), gb.values())


def test_camera_rigidly_following_the_geometry_sees_no_motion(tmp_path):
    v = np.array([24.0, -12.0, 6.0])

    def cam(tc):
        m = np.eye(4)
        m[:3, 3] = v * (tc - 1) / FPS + [0, 0, 50]
        return m

    s = export_motion(
        _motion(v=v),
        tmp_path / "c",
        voxel_size=0.5,
        substeps=2,
        progress=False,
        camera=CameraPath("/cam", cam, "follow"),
    )
    g = read_grid(s.manifest.samples[4].path, "vel")
    np.testing.assert_allclose(g.values(), 0.0, atol=1e-4)
    assert g.metadata["vdbflow_camera_relative"] == "/cam"
    assert read_manifest(tmp_path / "c").camera_relative == "/cam"


def test_camera_relative_removes_a_camera_rotation(tmp_path):
    w = 0.5  # rad/s about y; static geometry seen from a turning camera moves with -w x p

    def cam(tc):
        a = w * (tc - 1) / FPS
        m = np.eye(4)
        m[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        return m

    s = export_motion(
        _motion(v=(0, 0, 0)),
        tmp_path / "c",
        voxel_size=0.5,
        substeps=2,
        progress=False,
        camera=CameraPath("/cam", cam, "turn"),
        dilation=0,
    )
    g = read_grid(s.manifest.samples[4].path, "vel")
    xyz = g.transform.index_to_world(g.coords())
    # the vertex values interpolated at the closest point of the plate (z = 0, |x|, |y| <= 2)
    q = np.stack([np.clip(xyz[:, 0], -2, 2), np.clip(xyz[:, 1], -2, 2), np.zeros(len(xyz))], axis=1)
    expect = -np.cross([0.0, w, 0.0], q)
    np.testing.assert_allclose(g.values(), expect, atol=1e-3)


def test_memory_cap_is_checked_before_anything_is_written(tmp_path):
    out = tmp_path / "c"
    export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)
    snap = _snapshot(out)
    set_memory_cap(64 << 20)
    try:
        with pytest.raises(MemoryCapError, match=r"voxel size 0\.001 would make about .* voxels per substep"):
            export_motion(_motion(), out, voxel_size=0.001, substeps=2, progress=False)
    finally:
        set_memory_cap(None)
    assert _snapshot(out) == snap


def test_nan_points_fail_before_anything_is_written(tmp_path):
    m = _motion()
    bad = m.prims[0].points.points.copy()
    bad[3, 1, 0] = np.nan
    with pytest.raises(ExportError, match=r"/mesh: non-finite .* at frame 4"):
        array_motion(np.arange(1.0, 7.0), bad, m.prims[0].triangles, fps=FPS)


def test_bad_settings(tmp_path):
    m = _motion()
    with pytest.raises(ExportError, match="voxel size"):
        export_motion(m, tmp_path / "c", voxel_size=0.0, progress=False)
    with pytest.raises(ExportError, match="outside the animation's frames 1:6"):
        export_motion(m, tmp_path / "c", voxel_size=0.5, frames=(0, 3), progress=False)
    with pytest.raises(ExportError, match="band"):
        export_motion(m, tmp_path / "c", voxel_size=0.5, band=-1, progress=False)
    with pytest.raises(ExportError, match="none of the prims /mesh is a closed mesh"):
        export_motion(m, tmp_path / "c", voxel_size=0.5, interior=True, progress=False)
    with pytest.raises(ExportError, match="beyond"):
        export_motion(m, tmp_path / "c", voxel_size=1e-7, progress=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ExportError, match="not a folder"):
        export_motion(m, tmp_path / "file", voxel_size=0.5, progress=False)
    assert not (tmp_path / "c").exists()


def test_dilation_override_and_default(tmp_path):
    s = export_motion(_motion(v=(240.0, 0, 0)), tmp_path / "a", voxel_size=0.5, substeps=2, progress=False)
    # 240 units/s * (1/48 s) / 0.5 = 10 voxels per substep -> 11 iterations
    assert set(s.dilation.tolist()) == {11}
    s = export_motion(_motion(v=(240.0, 0, 0)), tmp_path / "b", voxel_size=0.5, substeps=2, dilation=1, progress=False)
    assert set(s.dilation.tolist()) == {1}
    assert read_grid(s.manifest.samples[0].path, "vel").metadata["vdbflow_dilation"] == 1


@pytest.mark.pyopenvdb
def test_every_file_reads_in_pyopenvdb_with_one_transform(tmp_path, pyopenvdb):
    s = export_motion(
        _motion(wobble=1.0), tmp_path / "c", voxel_size=0.25, substeps=2, progress=False, origin=(0.125, -3.0, 0.5)
    )
    mats = set()
    for sample, n_act in zip(s.manifest.samples, s.active_voxels):
        grids, _meta = pyopenvdb.readAll(str(sample.path))
        assert len(grids) == 1
        g = grids[0]
        assert g.name == "vel" and g.activeVoxelCount() == n_act
        assert g.vectorType == "contravariant relative"
        assert abs(g["vdbflow_time"] - sample.time) < 1e-12
        assert g["vdbflow_frame"] == sample.frame and g["vdbflow_substep"] == sample.substep
        probe = [(0, 0, 0), (1, 2, 3), (-7, 5, 11)]
        mats.add(tuple(np.round(np.array([g.transform.indexToWorld(p) for p in probe]).ravel(), 12)))
        ours = read_grid(sample.path, "vel")
        acc = g.getConstAccessor()
        for ijk, val in zip(ours.coords()[::37], ours.values()[::37]):
            got, active = acc.probeValue(tuple(int(x) for x in ijk))
            assert active and np.allclose(got, val)
    assert len(mats) == 1
    expect = Transform.uniform(0.25, (0.125, -3.0, 0.5)).index_to_world(np.array([(0, 0, 0), (1, 2, 3), (-7, 5, 11)]))
    np.testing.assert_allclose(np.array(next(iter(mats))).reshape(3, 3), expect)


def test_existing_cache_untouched_by_a_failing_run(tmp_path):
    out = tmp_path / "c"
    export_motion(_motion(), out, voxel_size=0.5, substeps=2, progress=False)
    snap = _snapshot(out)
    with pytest.raises(ExportError):
        export_motion(_motion(), out, voxel_size=1e-7, substeps=2, progress=False)
    with pytest.raises(ExportError):
        export_motion(_motion(), out, voxel_size=0.5, substeps=2, frames=(3, 9), progress=False)
    assert _snapshot(out) == snap
    assert os.listdir(out / "vel")


def _brute_dilate(ijk, vals, iterations):
    """Dense reference: each new voxel = mean of its previously active 6-neighbours."""
    pad = iterations + 1
    lo = ijk.min(axis=0) - pad
    shape = tuple(ijk.max(axis=0) - lo + 1 + pad)
    act = np.zeros(shape, bool)
    val = np.zeros(shape + (3,))
    act[tuple((ijk - lo).T)] = True
    val[tuple((ijk - lo).T)] = vals
    for _ in range(iterations):
        s = np.zeros_like(val)
        c = np.zeros(shape)
        for ax in range(3):
            for d in (1, -1):
                s += np.roll(val * act[..., None], d, axis=ax)
                c += np.roll(act, d, axis=ax)
        new = (c > 0) & ~act
        val[new] = s[new] / c[new][:, None]
        act |= new
    out = np.argwhere(act)
    return out + lo, val[tuple(out.T)]


def test_written_halo_equals_a_brute_force_averaging_of_the_written_band(tmp_path):
    m = _motion(wobble=3.0)
    band = export_motion(m, tmp_path / "band", voxel_size=0.5, substeps=2, frames=(2, 3), dilation=0, progress=False)
    full = export_motion(m, tmp_path / "full", voxel_size=0.5, substeps=2, frames=(2, 3), dilation=3, progress=False)
    for a, b in zip(band.manifest.samples, full.manifest.samples):
        gb, gf = read_grid(a.path, "vel"), read_grid(b.path, "vel")
        ref_ijk, ref_val = _brute_dilate(gb.coords().astype(np.int64), gb.values().astype(np.float64), 3)
        got = dict(zip(map(tuple, gf.coords()), gf.values()))
        assert len(got) == gf.active_voxel_count == len(ref_ijk) > gb.active_voxel_count
        for c, v in zip(map(tuple, ref_ijk), ref_val):
            np.testing.assert_allclose(got[c], v, rtol=1e-5, atol=1e-5)

"""houdini_export: the Houdini-independent parts, with a fake SOP sampler."""

from __future__ import annotations

import pathlib
import sys

import numpy as np
import pytest
from pxr import Usd, UsdGeom, Vt

from vdbflow import read_grid
from vdbflow.adapters.usd.stage import export_stage
from vdbflow.io.manifest import read_manifest

sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "houdini_export"))
import vdbflow_houdini as vh  # noqa: E402

# not aligned with the voxel grid: no voxel sits exactly on the band's edge, where the float32
# points of the USD file and the float64 points of the sampler could round differently
QUAD = np.array([[-2.03, -1.91, 0.137], [2.11, -2.07, 0.21], [1.97, 2.13, 0.173], [-2.09, 1.87, 0.091]])
V = np.array([12.3, -6.1, 3.7])


def _sampler(named=False):
    def sample(frame):
        p = np.concatenate([QUAD, QUAD + [0, 0, 5]]) + V * frame / 24.0
        polys = [[0, 1, 2, 3], [4, 5, 6, 7]]
        names = ["/bird/a", "/bird/b"] if named else None
        return vh.Cooked(points=p, polygons=polys, names=names)

    return sample


def test_sample_frames_cover_every_substep_and_one_beyond():
    f = vh.sample_frames(3, 4, 4)
    np.testing.assert_allclose(f, [2.75, 3, 3.25, 3.5, 3.75, 4, 4.25, 4.5, 4.75, 5.0])
    with pytest.raises(ValueError):
        vh.sample_frames(5, 4, 2)


def test_triangles_and_named_prims():
    c = vh.Cooked(points=np.zeros((7, 3)), polygons=[[4, 5, 6], [0, 1, 2, 3]], names=["/b", "/a"])
    order, tris, names, pc, tc = vh.triangles_and_prims(c)
    assert names == ["/b", "/a"] and pc == [3, 4] and tc == [1, 2]
    np.testing.assert_array_equal(order, [4, 5, 6, 0, 1, 2, 3])
    np.testing.assert_array_equal(tris, [[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    shared = vh.Cooked(points=np.zeros((4, 3)), polygons=[[0, 1, 2], [1, 2, 3]], names=["/a", "/b"])
    with pytest.raises(ValueError, match="share points"):
        vh.triangles_and_prims(shared)


def test_changing_topology_is_refused():
    def sample(frame):
        n = 4 if frame < 2 else 5
        return vh.Cooked(points=np.zeros((n, 3)), polygons=[[0, 1, 2, 3]])

    with pytest.raises(ValueError, match="topology changes at frame 2"):
        vh.collect(sample, vh.sample_frames(1, 3, 2))


def test_houdini_cache_equals_the_usd_export(tmp_path):
    s = vh.export_sampled(
        _sampler(named=True), tmp_path / "h", fps=24.0, first=2, last=4, voxel_size=0.5, substeps=3, progress=False
    )
    m = read_manifest(tmp_path / "h")
    assert m.frames == (2, 4) and len(m.samples) == 9 and m.prims == ("/bird/a", "/bird/b")
    assert (tmp_path / "h" / "motion.usda").is_file()
    # the same motion as a USD stage, exported by `vdbflow export`
    stage = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    stage.SetTimeCodesPerSecond(24.0)
    for name, off in (("/bird/a", 0.0), ("/bird/b", 5.0)):
        mesh = UsdGeom.Mesh.Define(stage, name)
        mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray([4]))
        mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray([0, 1, 2, 3]))
        for f in range(1, 7):
            mesh.CreatePointsAttr().Set(
                Vt.Vec3fArray.FromNumpy((QUAD + [0, 0, off] + V * f / 24.0).astype(np.float32)), f
            )
    stage.Save()
    u = export_stage(tmp_path / "s.usda", tmp_path / "u", voxel_size=0.5, substeps=3, frames=(2, 4), progress=False)
    for a, b in zip(s.manifest.samples, u.manifest.samples):
        assert a.file == b.file
        ga, gb = read_grid(a.path, "vel"), read_grid(b.path, "vel")
        assert ga.transform == gb.transform and ga.vector_type == gb.vector_type
        np.testing.assert_array_equal(ga.coords(), gb.coords())
        np.testing.assert_allclose(ga.values(), gb.values(), rtol=1e-5)
        np.testing.assert_allclose(ga.values(), np.broadcast_to(V, ga.values().shape), rtol=1e-5)
        for k in (
            "vdbflow_time",
            "vdbflow_frame",
            "vdbflow_substep",
            "vdbflow_dt",
            "vdbflow_fps",
            "vdbflow_voxel_size",
            "vdbflow_dilation",
            "vdbflow_prims",
        ):
            assert ga.metadata[k] == gb.metadata[k], k


def test_hython_script_needs_houdini():
    script = pathlib.Path(__file__).parents[1] / "houdini_export" / "hython_export.py"
    src = script.read_text()
    assert "export_sampled(" in src and "sop_sampler(" in src
    compile(src, str(script), "exec")
    snippet = (script.parent / "python_sop_snippet.py").read_text()
    compile(snippet, "python_sop_snippet.py", "exec")

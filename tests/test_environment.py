"""The environment the suite needs is really there: libopenvdb, USD, OpenImageIO."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.mark.pyopenvdb
def test_pyopenvdb_round_trips_a_vec3s_grid(tmp_path, pyopenvdb):
    vdb = pyopenvdb
    grid = vdb.Vec3SGrid()
    grid.name = "vel"
    grid.transform = vdb.createLinearTransform(voxelSize=0.5)
    acc = grid.getAccessor()
    pts = {(0, 0, 0): (1.0, 2.0, 3.0), (-9, 4, 100): (-1.5, 0.25, 8.0)}
    for ijk, v in pts.items():
        acc.setValueOn(ijk, v)
    path = str(tmp_path / "g.vdb")
    vdb.write(path, grids=[grid])
    back = vdb.read(path, "vel")
    assert back.activeVoxelCount() == 2
    acc2 = back.getConstAccessor()
    for ijk, v in pts.items():
        assert acc2.isValueOn(ijk)
        assert acc2.getValue(ijk) == pytest.approx(v)
    assert back.transform.voxelSize()[0] == pytest.approx(0.5)


def test_usd_opens_a_stage(tmp_path):
    from pxr import Usd, UsdGeom

    path = str(tmp_path / "s.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.Xform.Define(stage, "/root")
    stage.GetRootLayer().Save()
    again = Usd.Stage.Open(path)
    assert again.GetPrimAtPath("/root").IsA(UsdGeom.Xform)


def test_openimageio_writes_and_reads_an_exr(tmp_path):
    import OpenImageIO as oiio

    pixels = np.random.default_rng(3).random((4, 5, 4), dtype=np.float32)
    path = str(tmp_path / "a.exr")
    out = oiio.ImageOutput.create(path)
    assert out is not None
    out.open(path, oiio.ImageSpec(5, 4, 4, "float"))
    assert out.write_image(pixels)
    out.close()
    back = oiio.ImageInput.open(path)
    data = back.read_image("float")
    back.close()
    np.testing.assert_array_equal(data, pixels)

"""``vdbflow inspect``: text and JSON summaries, in-process and as the installed command."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from conftest import SAMPLES
from vdbflow import SparseGrid, Transform
from vdbflow.cli import main
from vdbflow.io.vdb import encode_file, write_grids

VDBFLOW = pathlib.Path(sys.executable).parent / "vdbflow"


@pytest.fixture
def two_grids(tmp_path):
    ijk = np.array([[-3, 0, 9], [4, 5, 6], [100, -50, 2]])
    vel = SparseGrid.from_coords(
        ijk,
        np.array([[3, 4, 0], [0, 0, 1], [1, 2, 2]], np.float32),
        transform=Transform.uniform(0.5, (1, 2, 3)),
        name="vel",
        vector_type="contravariant relative",
        metadata={"vdbflow_frame": np.int32(12)},
    )
    vel = vel.replace(tile_origins=[[64, 64, 64]], tile_sizes=[8], tile_values=[[0, 0, 2]])
    dens = SparseGrid.from_coords(
        ijk[:2],
        np.array([-1.5, 2.5], np.float32),
        transform=Transform.uniform(0.5),
        name="density",
        grid_class="fog volume",
    )
    path = tmp_path / "two.vdb"
    write_grids(path, [vel, dens])
    return path


def test_json_in_process(two_grids, capsys):
    assert main(["inspect", str(two_grids), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format_version"] == 224
    vel, dens = info["grids"]
    assert (vel["name"], vel["value_type"], vel["vector_type"]) == ("vel", "vec3s", "contravariant relative")
    assert vel["active_voxels"] == 3 + 512 and vel["leaves"] == 3 and vel["tiles"] == 1
    assert vel["transform"]["map_type"] == "UniformScaleTranslateMap"
    assert vel["transform"]["voxel_size"] == [0.5, 0.5, 0.5] and vel["transform"]["translation"] == [1, 2, 3]
    assert vel["index_bbox"] == [[-3, -50, 2], [100, 71, 71]]
    assert vel["world_bbox"][0] == [-0.5, -23.0, 4.0]
    assert vel["value_range"] == {"of": "magnitude", "min": 1.0, "max": 5.0}
    assert vel["metadata"] == {"vdbflow_frame": 12} and vel["metadata_types"]["vdbflow_frame"] == "int32"
    assert dens["class"] == "fog volume" and dens["value_range"] == {"of": "value", "min": -1.5, "max": 2.5}


def test_text_as_installed_command(two_grids):
    res = subprocess.run([str(VDBFLOW), "inspect", str(two_grids)], capture_output=True, text=True, check=True)
    out = res.stdout
    assert "grid 'vel': vec3s" in out and "grid 'density': float" in out
    assert "active voxels  515 (3 leaves, 1 active tiles)" in out
    assert "|value| range  1 .. 5" in out
    assert "vdbflow_frame = 12 (int32)" in out


def test_every_sample_file_inspects(capsys):
    for path in sorted(SAMPLES.glob("*.vdb")):
        assert main(["inspect", str(path), "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert info["grids"] and all(g["supported"] for g in info["grids"])


def test_unsupported_grid_is_listed(tmp_path, capsys):
    g = SparseGrid.from_coords(
        np.array([[1, 2, 3]]), np.array([1.0], np.float32), transform=Transform.uniform(1.0), name="odd"
    )
    data = encode_file([g]).replace(b"Tree_float_5_4_3", b"Tree_quat4_5_4_3")
    (tmp_path / "odd.vdb").write_bytes(data)
    assert main(["inspect", str(tmp_path / "odd.vdb")]) == 0
    assert "not read by vdbflow" in capsys.readouterr().out


def test_bad_file_is_an_error_both_ways(tmp_path, capsys):
    bad = tmp_path / "bad.vdb"
    bad.write_bytes(b"VDB? no")
    assert main(["inspect", str(bad)]) == 1
    assert "error:" in capsys.readouterr().err
    res = subprocess.run([str(VDBFLOW), "inspect", str(bad)], capture_output=True, text=True)
    assert res.returncode == 1 and res.stderr.startswith("error:") and "Traceback" not in res.stderr

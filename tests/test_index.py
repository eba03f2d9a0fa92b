"""``vdbflow index`` (issue 12.5): manifests for VDB sequences as Houdini, simulations and mantaflow
write them; the frame tokens; whole-voxel re-indexing and --resample; split vel.x/.y/.z grids."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import vdbflow
import vdbflow.app.index
from vdbflow import SequenceError, UsageError
from vdbflow.cli import main
from vdbflow.core.grid import SparseGrid
from vdbflow.core.transform import Transform
from vdbflow.io.manifest import read_manifest
from vdbflow.io.patterns import find_sequence
from vdbflow.io.vdb import write_grids

SHARED = Path(__file__).parent / "data" / "vdb-samples"
V = np.array([1.5, -0.5, 0.25], np.float32)


def _cube(name="velocity", *, origin=(0.0, 0.0, 0.0), voxel=0.25, half=8, value=V, **kw):
    xf = Transform.uniform(voxel, origin)
    r = np.arange(-half, half + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    vals = np.tile(np.float32(value), (len(ijk), 1)) if np.ndim(value) else np.full(len(ijk), value, np.float32)
    return SparseGrid.from_coords(ijk, vals, transform=xf, name=name, **kw)


def test_mantaflow_sequence_is_indexed_and_advects(tmp_path, capsys):
    sim = tmp_path / "cache_fluid"
    sim.mkdir()
    for f in range(1, 5):
        # a simulation domain that moves by whole voxels from frame to frame (re-indexed exactly)
        g = _cube(origin=(0.25 * (f - 1), 0.0, 0.0), vector_type="contravariant relative")
        write_grids(sim / f"fluid_data_{f:04d}.vdb", [g, _cube("density", value=np.float32(1.0))])
    rc = main(["index", str(sim / "fluid_data_%04d.vdb"), "--fps", "24"])
    assert rc == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "indexed 4 files of grid 'velocity', frames 1-4 at 24 fps" in out
    man = read_manifest(sim)
    assert [s.file for s in man.samples] == [f"fluid_data_{f:04d}.vdb" for f in range(1, 5)]
    np.testing.assert_allclose(man.times, np.arange(1, 5) / 24)
    assert (sim / "motion.usda").is_file()
    seq = vdbflow.MotionSequence.open(sim)
    assert [tuple(o) for o in seq.offsets] == [(k, 0, 0) for k in range(4)]
    traj = vdbflow.advect_sequence(seq, [[0.1, 0.2, 0.3]], 1 / 24, 3 / 24, progress=False)
    np.testing.assert_allclose(traj.xyz_ws[-1, 0], [0.1, 0.2, 0.3] + V * (2 / 24), atol=1e-6)


def test_fractional_offsets_are_refused_unless_resample(tmp_path, capsys):
    d = tmp_path / "sim"
    d.mkdir()
    write_grids(d / "vel.0001.vdb", [_cube("vel")])
    write_grids(d / "vel.0002.vdb", [_cube("vel", origin=(0.1, 0.0, 0.0))])
    rc = main(["index", str(d / "vel.$F4.vdb"), "--fps", "24"])
    err = capsys.readouterr().err
    assert rc == 1 and "vel.0002.vdb" in err and "does not match" in err
    assert not (d / "motion.json").exists()
    rc = main(["index", str(d / "vel.$F4.vdb"), "--fps", "24", "--resample"])
    err = capsys.readouterr().err  # the CLI prints each vdbflow warning as one line
    assert rc == 0 and err.startswith("warning: ") and "vel.0002.vdb: resampling from" in err
    assert json.loads((d / "motion.json").read_text())["resample"] is True
    with pytest.warns(vdbflow.field.sequence.ResampleWarning):
        seq = vdbflow.MotionSequence.open(d)
    np.testing.assert_allclose(seq.grid(1).values()[0], V, atol=1e-6)


@pytest.mark.parametrize(
    "token, names, substeps, codes",
    [
        ("$F4", ["v.-002.vdb", "v.-001.vdb", "v.0000.vdb", "v.0001.vdb", "v.0002.vdb"], 1, [-2, -1, 0, 1, 2]),
        ("%04d", ["v.0009.vdb", "v.0010.vdb", "v.10000.vdb"], 1, [9, 10, 10000]),
        ("####", ["v.0001.vdb", "v.0002.vdb"], 1, [1, 2]),
        ("$F", ["v.-1.vdb", "v.1.vdb", "v.2.vdb", "v.10.vdb"], 1, [-1, 1, 2, 10]),
        ("$FF", ["v.1.vdb", "v.1.5.vdb", "v.2.vdb", "v.-0.5.vdb"], 2, [-0.5, 1, 1.5, 2]),
        ("$SF", ["v.1.vdb", "v.2.vdb", "v.3.vdb", "v.4.vdb"], 2, [1, 1.5, 2, 2.5]),
    ],
)
def test_frame_tokens_sort_in_time_order(tmp_path, token, names, substeps, codes):
    for n in names + ["v.notaframe.vdb", "w.0001.vdb"]:
        (tmp_path / n).write_bytes(b"")
    found = find_sequence(tmp_path / f"v.{token}.vdb", substeps=substeps)
    assert [f.time_code for f in found] == codes
    assert sorted(f.path.name for f in found) == sorted(names)


def test_pattern_errors(tmp_path):
    with pytest.raises(UsageError, match="exactly one frame token"):
        find_sequence(tmp_path / "v.vdb")
    with pytest.raises(SequenceError, match="no file matches"):
        find_sequence(tmp_path / "v.$F4.vdb")
    (tmp_path / "v.1.vdb").write_bytes(b"")
    (tmp_path / "v.01.vdb").write_bytes(b"")
    with pytest.raises(SequenceError, match="the same frame"):
        find_sequence(tmp_path / "v.$F.vdb")


def test_houdini_samples_and_substeps(tmp_path, capsys):
    """The real Houdini file from the shared samples, as a $FF sequence at two substeps; a density-only
    file (also Houdini's) is refused with its grids named."""
    d = tmp_path / "hou"
    d.mkdir()
    for tc in ("1", "1.5", "2", "2.5"):
        shutil.copy(SHARED / "zeno__vel_VDB_bound_v02.vdb", d / f"vel.{tc}.vdb")
    rc = main(["index", str(d / "vel.$FF.vdb"), "--fps", "30", "--substeps", "2", "--out", str(d)])
    assert rc == 0, capsys.readouterr().err
    man = read_manifest(d)
    assert man.grid == "vel" and [(s.frame, s.substep) for s in man.samples] == [(1, 0), (1, 1), (2, 0), (2, 1)]
    np.testing.assert_allclose(man.times, [1 / 30, 1.5 / 30, 2 / 30, 2.5 / 30])
    assert vdbflow.MotionSequence.open(d).grid(0).value_type == "vec3s"
    rc = main(["index", str(d / "vel.$FF.vdb"), "--fps", "30", "--substeps", "3"])
    assert rc == 1 and "not on the substep grid of --substeps 3" in capsys.readouterr().err
    e = tmp_path / "dens"
    e.mkdir()
    shutil.copy(SHARED / "arnold-usd__grids.vdb", e / "d.0001.vdb")
    rc = main(["index", str(e / "d.$F4.vdb"), "--fps", "24"])
    assert rc == 1 and "no velocity grid found (grids: ['density', 'density', 'density'])" in capsys.readouterr().err
    rc = main(["index", str(d / "vel.$FF.vdb"), "--fps", "30", "--substeps", "2", "--out", str(e)])
    assert rc == 0, capsys.readouterr().err  # the manifests elsewhere name the files through ..
    assert [s.file for s in read_manifest(e).samples][0] == "../hou/vel.1.vdb"


def test_split_vector_grids_are_one_velocity(tmp_path):
    d = tmp_path / "split"
    d.mkdir()
    for f in (1, 2):
        comps = [_cube(f"vel.{c}", value=np.float32(V[k])) for k, c in enumerate("xyz")]
        write_grids(d / f"f.{f:04d}.vdb", comps)
    man = vdbflow.app.index.index_sequence(str(d / "f.%04d.vdb"), fps=24)
    assert man.grid == "vel"
    seq = vdbflow.MotionSequence.open(d)
    g = seq.grid(0)
    assert g.components == 3 and g.active_voxel_count == 17**3
    np.testing.assert_array_equal(np.unique(g.values(), axis=0), V[None])
    # motion.usda names the grids the files hold: one float field per component, not a float3 'vel'
    from pxr import Usd, UsdVol

    from tests.test_usd_validation import _errors

    stage = Usd.Stage.Open(str(d / "motion.usda"))
    vol = UsdVol.Volume(stage.GetDefaultPrim())
    fields = {n: UsdVol.OpenVDBAsset(stage.GetPrimAtPath(p)) for n, p in vol.GetFieldPaths().items()}
    assert sorted(fields) == ["vel_x", "vel_y", "vel_z"]
    for c in "xyz":
        f = fields[f"vel_{c}"]
        assert f.GetFieldNameAttr().Get() == f"vel.{c}" and f.GetFieldDataTypeAttr().Get() == "float"
        assert f.GetFilePathAttr().Get(2).path == "./f.0002.vdb"
    assert _errors(d / "motion.usda") == []
    write_grids(
        d / "f.0003.vdb", [_cube(f"vel.{c}", origin=(0.01 * (c == "y"), 0, 0), value=np.float32(1)) for c in "xyz"]
    )
    with pytest.raises(SequenceError, match=r"f.0003.vdb: the grids vel.x/.y/.z do not share one transform"):
        vdbflow.app.index.index_sequence(str(d / "f.%04d.vdb"), fps=24)


def _snapshot(folder: Path) -> dict:
    """Every entry under ``folder`` with its mode, size and modification time."""
    out = {}
    for p in sorted(folder.rglob("*")) + [folder]:
        st = p.stat()
        out[str(p.relative_to(folder))] = (st.st_mode, st.st_size, st.st_mtime_ns)
    return out


def test_a_read_only_folder_is_indexed_into_another_and_advected(tmp_path, capsys):
    import os

    from tests.test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache
    from vdbflow.io.result import load_result

    sim = tmp_path / "dept" / "sim"
    uniform_cache(sim, frames=(1, 4), substeps=2)  # vel/vel.FFFF.ss.vdb, moving +x at 2 units/s
    (sim / "motion.json").unlink()  # a simulation's files, no manifest
    for p in [*sim.rglob("*.vdb")]:
        os.chmod(p, 0o444)
    for p in [sim / "vel", sim]:
        os.chmod(p, 0o555)
    before = _snapshot(sim)
    try:
        cache = tmp_path / "shots" / "sh010" / "motion"
        rc = main(["index", str(sim / "vel" / "vel.$FF.vdb"), "--fps", "24", "--substeps", "2", "--out", str(cache)])
        assert rc == 0, capsys.readouterr().err
        man = read_manifest(cache)
        assert man.extra["external_files"] is True
        assert man.samples[1].file == "../../../dept/sim/vel/vel.0001.50.vdb"  # relative, leaving the folder
        assert man.samples[0].path.resolve() == (sim / "vel" / "vel.0001.00.vdb").resolve()
        key = tmp_path / "key.json"
        key.write_text(KEY_JSON)
        args = ["advect", str(cache), "--keyframe", str(key), "--camera", CAM_SPEC, "--out", str(tmp_path / "r.npz")]
        assert main(args) == 0, capsys.readouterr().err
        res = load_result(tmp_path / "r.npz")
        k = int(np.argmin(np.abs(res.times - res.key_time)))
        n_on = int(res.sample_counts[0])
        move = np.array([2.0, 0, 0]) * (res.times - res.key_time)[:, None, None]
        np.testing.assert_allclose(res.xyz_ws[:, :n_on], res.xyz_ws[k, :n_on][None] + move, atol=1e-6)
        assert _snapshot(sim) == before  # nothing in the simulation's folder was written, made or touched
        # every check of the files stays: one missing file is named
        os.chmod(sim / "vel", 0o755)
        (sim / "vel" / "vel.0002.50.vdb").rename(tmp_path / "away.vdb")
        with pytest.raises(SequenceError, match="1 of 8 sample files .*vel.0002.50.vdb"):
            read_manifest(cache)
    finally:
        for p in [sim, sim / "vel"]:
            os.chmod(p, 0o755)


def test_only_an_external_index_may_leave_its_folder(tmp_path):
    import json

    from tests.test_cmd_advect_render import uniform_cache

    man = uniform_cache(tmp_path / "c", frames=(1, 1), substeps=1)
    doc = man.to_json()
    doc["samples"][0]["file"] = "../c/" + doc["samples"][0]["file"]
    (tmp_path / "c" / "motion.json").write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match='must be relative to the cache folder \\(or the manifest says "external'):
        read_manifest(tmp_path / "c")
    doc["external_files"] = True
    (tmp_path / "c" / "motion.json").write_text(json.dumps(doc))
    assert read_manifest(tmp_path / "c").samples[0].path.resolve() == man.samples[0].path.resolve()
    doc["samples"][0]["file"] = str(man.samples[0].path)  # absolute: never
    (tmp_path / "c" / "motion.json").write_text(json.dumps(doc))
    with pytest.raises(SequenceError, match="must be relative"):
        read_manifest(tmp_path / "c")


def test_an_external_index_advects_renders_and_plays_as_one_in_place(tmp_path, capsys):
    """The same files indexed in place and from another folder give equal results: the advection, the
    render's occlusion by the field (read through the result's cache), and the DCC sequence."""
    import shutil

    from tests.test_cmd_advect_render import CAM_SPEC, KEY_JSON, uniform_cache
    from vdbflow.adapters.oiio import read_image
    from vdbflow.io.result import load_result

    sim = tmp_path / "dept" / "sim"
    uniform_cache(sim, frames=(1, 4), substeps=2, step=(1, 0, 0))  # the field moves: frames differ
    (sim / "motion.json").unlink()
    here = tmp_path / "copy"
    shutil.copytree(sim, here)
    ext = tmp_path / "shots" / "motion"
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    pattern = "vel/vel.$FF.vdb"
    assert main(["index", str(sim / pattern), "--fps", "24", "--substeps", "2", "--out", str(ext)]) == 0
    assert main(["index", str(here / pattern), "--fps", "24", "--substeps", "2", "--out", str(here)]) == 0
    assert read_manifest(ext).extra.get("external_files") is True
    assert "external_files" not in read_manifest(here).extra
    out = {}
    for name, cache in (("ext", ext), ("here", here)):
        r = tmp_path / f"{name}.npz"
        args = ["advect", str(cache), "--keyframe", str(key), "--camera", CAM_SPEC, "--out", str(r)]
        assert main(args) == 0, capsys.readouterr().err
        frames = tmp_path / f"{name}_frames"
        args = ["render", str(r), "--out", str(frames), "--formats", "png", "--quiet", "--occlude"]
        assert main(args) == 0, capsys.readouterr().err
        out[name] = (load_result(r), sorted(frames.glob("*.png")))
    (a, pa), (b, pb) = out["ext"], out["here"]
    np.testing.assert_array_equal(a.xyz_ws, b.xyz_ws)
    np.testing.assert_array_equal(a.times, b.times)
    assert len(pa) == len(pb) == 4
    for x, y in zip(pa, pb):
        assert x.name == y.name and read_image(x)[0].tobytes() == read_image(y)[0].tobytes(), x.name
    assert any(read_image(x)[0].max() > 0 for x in pa)

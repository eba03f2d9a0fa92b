"""`vdbflow advect` / `vdbflow render` and the .npz result file."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from vdbflow import SequenceError
from vdbflow.core.camera import Camera, CameraTrack
from vdbflow.cli import main
from vdbflow.adapters.oiio import read_image
from vdbflow.draw.lift import Lift
from vdbflow.draw.refit import Refit
from vdbflow.field.options import Integration, Window
from vdbflow.io.result import AdvectResult, load_result, save_result
from vdbflow.core.strokes import Stroke, StrokeStyle, circle_nurbs

W, H = 96, 64
CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)


def synthetic_result():
    pts, w, knots = circle_nurbs((0, 0), 2.0)
    ring = Stroke(
        np.c_[pts, np.zeros(len(pts))],
        weights=w,
        knots=knots,
        closed=True,
        name="ring",
        style=StrokeStyle(color=(1, 0, 0), width=3, fill=(0, 1, 0), fill_opacity=0.5, canvas_width=W),
    )
    tail = Stroke(
        np.array([[-4, -2, 1], [-2, 0, 1], [0, -2, 1], [2, 0, 1.0]]),
        name="tail",
        style=StrokeStyle(color=(0, 0, 1), width=2),
    )
    fps = 24.0
    times = (np.arange(1, 4 * 2 + 1) / 2) / fps  # frames 0.5 .. 4 in half-frame substeps
    x0 = np.concatenate([ring.points, tail.points])
    xyz = np.stack([x0 + [0.5 * t * fps, 0, 0] for t in times - times[0]])
    inside = np.ones(xyz.shape[:2], bool)
    track = CameraTrack([times[0], times[-1]], (CAM, CAM))
    return AdvectResult((ring, tail), times, xyz, inside, track, fps, times[0], (W, H))


def test_result_round_trip(tmp_path):
    res = synthetic_result()
    p = tmp_path / "r.npz"
    save_result(p, res)
    with np.load(p, allow_pickle=False) as z:  # documented, no pickles
        assert str(z["schema"]) == "vdbflow.result" and int(z["version"]) == 3
        assert z["xyz_ws"].shape == (8, 17, 3) and z["stroke_counts"].tolist() == [13, 4]
    back = load_result(p)
    assert [s.name for s in back.strokes] == ["ring", "tail"]
    for a, b in zip(res.strokes, back.strokes):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.knots, b.knots)
        np.testing.assert_array_equal(a.weights, b.weights)
        assert a.style == b.style and a.closed == b.closed
    np.testing.assert_array_equal(back.xyz_ws, res.xyz_ws)
    np.testing.assert_allclose(back.camera.at(0.1).camera_to_world, CAM.camera_to_world)
    # whole frames only: 1, 2, 3, 4
    assert [f for f, _, _ in back.frame_list()] == [1.0, 2.0, 3.0, 4.0]
    assert len(back.frame_list(every_sample=True)) == 8


def test_write_npz_deflates_only_what_compresses(tmp_path):
    import zipfile

    from vdbflow.core.arrays import write_npz

    rng = np.random.default_rng(3)
    arrays = {
        "noise": rng.normal(size=(300, 200, 3)).astype(np.float32),  # positions: barely compress
        "zeros": np.zeros((400, 300), bool),
        "small": np.arange(5.0),
        "text": np.array("vdbflow.result"),
    }
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    write_npz(a, arrays)
    write_npz(b, arrays)
    assert a.read_bytes() == b.read_bytes()  # fixed member dates: the same arrays, the same bytes
    with zipfile.ZipFile(a) as zf:
        kinds = {i.filename: i.compress_type for i in zf.infolist()}
        noise = zf.getinfo("noise.npy")
        assert noise.compress_size == noise.file_size  # stored as it is
        assert zf.getinfo("zeros.npy").compress_size < 0.01 * zf.getinfo("zeros.npy").file_size
    assert kinds == {
        "noise.npy": zipfile.ZIP_STORED,
        "zeros.npy": zipfile.ZIP_DEFLATED,
        "small.npy": zipfile.ZIP_DEFLATED,
        "text.npy": zipfile.ZIP_DEFLATED,
    }
    with np.load(a, allow_pickle=False) as z:
        assert sorted(z.files) == sorted(arrays)
        for k, v in arrays.items():
            assert z[k].dtype == v.dtype
            np.testing.assert_array_equal(z[k], v)
    write_npz(b, arrays, deflate=False)  # every member stored, the same arrays
    with zipfile.ZipFile(b) as zf:
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_STORED}
    with np.load(b, allow_pickle=False) as z:
        assert all(z[k].dtype == v.dtype and np.array_equal(z[k], v) for k, v in arrays.items())


def test_write_npz_deflates_at_level_one(tmp_path, monkeypatch):
    """A deflated member is deflated at level 1 (its compressed size is level 1's, not zlib's default
    6's); where the level cannot be set, the file is still written (at the default level)."""
    import zipfile
    import zlib

    from vdbflow.core.arrays import write_npz

    runs = {"knots": np.repeat(np.arange(3000.0), 40) % 97.0}  # runs, as a result's knots and weights

    def deflated(data: bytes, level: int) -> int:
        c = zlib.compressobj(level, zlib.DEFLATED, -15)  # raw deflate, as a zip member holds it
        return len(c.compress(data) + c.flush())

    write_npz(tmp_path / "a.npz", runs)
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        info, data = zf.getinfo("knots.npy"), zf.read("knots.npy")
    assert info.compress_type == zipfile.ZIP_DEFLATED
    assert deflated(data, 1) != deflated(data, 6)
    assert info.compress_size == deflated(data, 1)

    def refuse(self, level):
        if level is not None:  # ZipInfo() sets None itself
            raise AttributeError("the level cannot be set")

    class NoLevel(zipfile.ZipInfo):  # a ZipInfo whose level cannot be set
        __slots__ = ()
        _compresslevel = compress_level = property(lambda self: None, refuse)

    monkeypatch.setattr(zipfile, "ZipInfo", NoLevel)
    write_npz(tmp_path / "b.npz", runs)
    monkeypatch.undo()
    with zipfile.ZipFile(tmp_path / "b.npz") as zf:
        assert zf.getinfo("knots.npy").compress_size == deflated(data, 6)
    with np.load(tmp_path / "b.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["knots"], runs["knots"])


def refit_result():
    """synthetic_result's strokes carried as dense samples and refit (a rigid translation)."""
    from vdbflow.core.curves import CurveTrack
    from vdbflow.draw.refit import refit_stroke, sample_params

    res = synthetic_result()
    us = [sample_params(s, 0.25) for s in res.strokes]
    x0 = np.concatenate([s.evaluate(u) for s, u in zip(res.strokes, us)])
    shift = res.xyz_ws[:, :1] - res.xyz_ws[:1, :1]
    xyz = x0[None] + shift
    # the tail stretches: it gains control points over time
    n_ring = len(us[0])
    xyz[:, n_ring:, 0] = x0[None, n_ring:, 0] * (1 + 2 * np.arange(len(xyz)))[:, None] + shift[:, :, 0]
    cuts = np.cumsum([0] + [len(u) for u in us])
    per = [
        refit_stroke(s, u, xyz[:, cuts[m] : cuts[m + 1]], 0, frames=res.frames)
        for m, (s, u) in enumerate(zip(res.strokes, us))
    ]
    import dataclasses

    return dataclasses.replace(
        res,
        xyz_ws=xyz,
        inside=np.ones(xyz.shape[:2], bool),
        sample_params=np.concatenate(us),
        sample_counts=[len(u) for u in us],
        curves=CurveTrack.from_curves(per, [3, 3]),
        refit={"samples": "dense", "smoothing": 1.0},
    )


def test_v2_round_trip_keeps_samples_curves_and_settings(tmp_path):
    res = refit_result()
    counts = res.curves.counts[:, 1]
    assert counts[-1] > counts[0] == 4  # dynamic points: varying counts over time
    p = tmp_path / "r2.npz"
    save_result(p, res)
    with np.load(p, allow_pickle=False) as z:
        assert z["curve_counts"].shape == (8, 2) and z["sample_counts"].tolist() == list(res.sample_counts)
        assert json.loads(str(z["refit_settings"])) == {"samples": "dense", "smoothing": 1.0}
    back = load_result(p)
    assert back.refit == res.refit
    np.testing.assert_array_equal(back.sample_params, res.sample_params)
    np.testing.assert_allclose(back.xyz_ws, res.xyz_ws, rtol=1e-6, atol=1e-6)  # samples stored as float32
    for i in range(len(res.times)):
        for a, b in zip(res.strokes_at(i), back.strokes_at(i)):
            np.testing.assert_array_equal(a.points, b.points)
            np.testing.assert_array_equal(a.knots, b.knots)
            np.testing.assert_array_equal(a.weights, b.weights)
            assert a.name == b.name and a.style == b.style
    # render needs no new flags, and the USD layer holds the varying counts
    rc = main(["render", str(p), "--out", str(tmp_path / "o"), "--formats", "svg,usd", "--quiet"])
    assert rc == 0
    # broken curve arrays are refused naming the file
    d = dict(np.load(p, allow_pickle=False))
    d["curve_knots"] = d["curve_knots"][::-1].copy()
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(SequenceError, match="bad.npz: the refit curves hold"):
        load_result(tmp_path / "bad.npz")
    d = dict(np.load(p, allow_pickle=False))
    d["curve_counts"] = d["curve_counts"][:-1]
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(SequenceError, match="bad.npz: curve arrays do not add up"):
        load_result(tmp_path / "bad.npz")
    del d["curve_points"]
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(SequenceError, match="need all of"):
        load_result(tmp_path / "bad.npz")


def test_version_1_files_still_load():
    from pathlib import Path

    p = Path(__file__).parent / "data" / "result_v1.npz"  # written by vdbflow before the refit (version 1)
    with np.load(p, allow_pickle=False) as z:
        assert int(z["version"]) == 1 and "curve_counts" not in z.files
    res = load_result(p)
    want = synthetic_result()
    assert res.curves is None and res.sample_params is None and res.refit == {}
    np.testing.assert_array_equal(res.xyz_ws, want.xyz_ws)
    for i in range(len(res.times)):  # the upgrade: control-point trajectories become the curves
        for a, b in zip(res.strokes_at(i), want.strokes_at(i)):
            np.testing.assert_array_equal(a.points, b.points)
            np.testing.assert_array_equal(a.knots, b.knots)


def test_render_frames_takes_a_result(tmp_path):
    from vdbflow import render_frames

    out = render_frames(synthetic_result(), out_dir=tmp_path, formats=["svg"])
    assert [p.rsplit("/", 1)[-1] for p in out["svg"]] == [f"strokes.{f:04d}.svg" for f in (1, 2, 3, 4)]
    assert 'width="96" height="64"' in (tmp_path / "strokes.0001.svg").read_text()


def test_bad_result_files(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(SequenceError, match="not a readable .npz"):
        load_result(p)
    np.savez(tmp_path / "other.npz", schema=np.array("something"))
    with pytest.raises(SequenceError, match="not a 'vdbflow.result' file"):
        load_result(tmp_path / "other.npz")
    # a pickled object array is refused, not executed
    np.savez(
        tmp_path / "pickled.npz",
        schema=np.array("vdbflow.result"),
        version=np.array(1),
        times=np.array([object()], dtype=object),
    )
    with pytest.raises(SequenceError):
        load_result(tmp_path / "pickled.npz")
    good = tmp_path / "good.npz"
    save_result(good, synthetic_result())
    with zipfile.ZipFile(good) as z, zipfile.ZipFile(tmp_path / "cut.npz", "w") as out:
        for name in z.namelist():
            if name != "knots.npy":
                out.writestr(name, z.read(name))
    with pytest.raises(SequenceError, match="missing arrays"):
        load_result(tmp_path / "cut.npz")


def test_render_command_all_formats(tmp_path, capsys):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    out = tmp_path / "out"
    rc = main(["render", str(p), "--out", str(out), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert "rendered 4 frames at 96 x 64" in capsys.readouterr().out
    names = sorted(x.name for x in out.iterdir())
    for f in (1, 2, 3, 4):
        for ext in ("png", "exr", "svg"):
            assert f"strokes.{f:04d}.{ext}" in names
    assert {"strokes.usda", "strokes_contact.png", "strokes_preview.gif"} <= set(names)
    # frame 1: the green-filled ring at the image centre, red rim; later frames move right
    a, _ = read_image(out / "strokes.0001.png")
    np.testing.assert_allclose(a[32, 48], [0, 0.5, 0, 0.5], atol=2 / 255)
    d, _ = read_image(out / "strokes.0004.png")
    # from frame 1 to 4 everything moved 1.5 world units right: 1.5 / 14.4 * 96 = 10 px
    red = lambda im: im[..., 0] * (im[..., 1] < 0.01)  # noqa: E731  (the ring's rim only)
    cx = lambda m: (m.sum(axis=0) * np.arange(W)).sum() / m.sum()  # noqa: E731
    assert cx(red(d)) - cx(red(a)) == pytest.approx(10.0, abs=0.2)
    assert red(d).sum() == pytest.approx(red(a).sum(), rel=0.02)  # same shape, moved


def test_render_command_errors(tmp_path, capsys):
    rc = main(["render", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o")])
    assert rc == 1 and "error:" in capsys.readouterr().err
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    rc = main(["render", str(p), "--out", str(tmp_path / "o"), "--formats", "png,jpeg"])
    assert rc == 1 and "unknown output formats ['jpeg']" in capsys.readouterr().err
    rc = main(["render", str(p), "--out", str(tmp_path / "o"), "--frames", "50:60"])
    assert rc == 1 and "no frames" in capsys.readouterr().err


def test_render_command_as_subprocess(tmp_path):
    p = tmp_path / "r.npz"
    save_result(p, synthetic_result())
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vdbflow.cli",
            "render",
            str(p),
            "--out",
            str(tmp_path / "o"),
            "--formats",
            "svg,preview",
            "--preview",
            "mp4",
            "--frames",
            "2:3",
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    names = sorted(x.name for x in (tmp_path / "o").iterdir())
    # the chunk record (hidden), no lock file and no temporaries
    assert names == [
        ".strokes.frames.json",
        "strokes.0002.svg",
        "strokes.0003.svg",
        "strokes_contact.png",
        "strokes_preview.mp4",
    ]


# -- end to end through a real (tiny) motion cache ------------------------------------------------


def uniform_cache(folder, v=(2.0, 0.0, 0.0), frames=(1, 4), substeps=2, half=6, voxel=0.5, step=(0, 0, 0)):
    """A cache whose every grid is a cube of constant velocity ``v`` (moved by ``step`` voxels a sample);
    ``v`` and ``step`` may also be functions of the sample's time (its velocity, and its offset in voxels)."""

    def shift(n, t):
        return step(t) if callable(step) else n * np.asarray(step, np.int64)

    def vel(t):
        return v(t) if callable(v) else v

    return cubes_cache(folder, [(half, shift, vel)], frames=frames, substeps=substeps, voxel=voxel)


def cubes_cache(folder, parts, *, frames, substeps, voxel, prims="/cube"):
    """A cache whose every grid holds cubes of voxels: ``parts`` is a list of ``(half, shift, v)``, a cube of
    half-size ``half`` voxels offset by ``shift(n, t)`` voxels at sample ``n`` (time ``t``), holding ``v(t)``."""
    from vdbflow.core.grid import SparseGrid
    from vdbflow.io.manifest import make_manifest, write_manifest
    from vdbflow.core.transform import Transform
    from vdbflow.io.vdb import write_grids

    xf = Transform.uniform(voxel)
    man = make_manifest(folder, fps=24.0, substeps=substeps, voxel_size=voxel, transform=xf, frames=frames)
    for n, s in enumerate(man.samples):
        meta = {
            "vdbflow_time": s.time,
            "vdbflow_frame": np.int32(s.frame),
            "vdbflow_substep": np.int32(s.substep),
            "vdbflow_dt": man.dt,
            "vdbflow_fps": 24.0,
            "vdbflow_voxel_size": voxel,
            "vdbflow_dilation": np.int32(0),
            "vdbflow_prims": prims,
        }
        coords, values = [], []
        for half, shift, v in parts:
            r = np.arange(-half, half + 1)
            ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
            coords.append(ijk + np.asarray(shift(n, s.time), np.int64))
            values.append(np.tile(np.float32(v(s.time)), (len(ijk), 1)))
        g = SparseGrid.from_coords(
            np.concatenate(coords),
            np.concatenate(values),
            transform=xf,
            name="vel",
            vector_type="contravariant relative",
            metadata=meta,
        )
        s.path.parent.mkdir(parents=True, exist_ok=True)
        write_grids(s.path, [g])
    write_manifest(man)
    return man


KEY_JSON = """{"schema": "vdbflow.strokes", "version": 1, "width": 96, "height": 64, "frame": 2,
 "strokes": [{"name": "on", "points": [[40, 30], [45, 34], [50, 30], [55, 34]],
              "style": {"color": [1, 0, 0], "width": 3}},
             {"name": "off", "points": [[2, 2], [4, 2], [6, 2], [8, 2]], "depth": 30,
              "style": {"color": [0, 0, 1], "width": 2}}]}
"""
CAM_SPEC = "eye=0,0,20;target=0,0,0;focal=50;aperture=36x24;clip=0.1,1000"


def advect(cache, key, out, *extra, camera=CAM_SPEC):
    """``vdbflow advect CACHE --keyframe KEY [--camera CAMERA] EXTRA... --out OUT``'s exit code (no
    ``--camera`` where ``camera`` is None)."""
    argv = ["advect", str(cache), "--keyframe", str(key), *map(str, extra), "--out", str(out)]
    return main(argv if camera is None else [*argv, "--camera", camera])


def test_advect_and_render_end_to_end(tmp_path, capsys):
    uniform_cache(tmp_path / "cache")
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    out = tmp_path / "r.npz"
    rc = advect(tmp_path / "cache", key, out)
    assert rc == 0, capsys.readouterr().err
    assert "samples) over" in capsys.readouterr().out
    res = load_result(out)
    assert res.key_time == pytest.approx(2 / 24)
    assert res.frames[0] == pytest.approx(1) and res.frames[-1] == pytest.approx(4.5)
    k = int(np.argmin(np.abs(res.times - res.key_time)))
    on = res.strokes[0]
    n_on = int(res.sample_counts[0])
    assert n_on >= 16 and res.curves is not None
    # the samples start on the lifted key curve, at their material parameters
    np.testing.assert_allclose(res.xyz_ws[k, :n_on], on.evaluate(res.sample_params[:n_on]), atol=1e-9)
    np.testing.assert_allclose(on.points[:, 2], 3.25, atol=1e-9)  # the cube's front face (half + 0.5) * voxel
    # uniform velocity: every sample inside the field moves by v * (t - t_key), forward and backward,
    # and so does the refit curve, rigidly (the key exactly at the key time)
    dt = res.times - res.key_time
    move = np.array([2.0, 0, 0]) * dt[:, None, None]
    np.testing.assert_allclose(res.xyz_ws[:, :n_on], res.xyz_ws[k, :n_on][None] + move, atol=1e-6)
    assert res.inside[:, :n_on].all()
    np.testing.assert_array_equal(res.strokes_at(k)[0].points, on.points)
    for i in range(len(res.times)):
        np.testing.assert_allclose(res.strokes_at(i)[0].points, on.points + move[i], atol=1e-6)
    # through the history window, pre-rolled from frame 1: a uniform field gives the same motion
    rc = advect(tmp_path / "cache", key, tmp_path / "w.npz", "--window", "on", "--window-from", "1")
    assert rc == 0, capsys.readouterr().err
    np.testing.assert_allclose(load_result(tmp_path / "w.npz").xyz_ws[:, :n_on], res.xyz_ws[:, :n_on], atol=1e-9)
    # control points only (version-1 behaviour), from the command line
    rc = advect(tmp_path / "cache", key, tmp_path / "c.npz", "--samples", "control")
    assert rc == 0 and "advected 2 strokes (8 control points)" in capsys.readouterr().out
    ctl = load_result(tmp_path / "c.npz")
    assert ctl.curves is None and ctl.sample_params is None and ctl.refit["samples"] == "control"
    np.testing.assert_allclose(ctl.xyz_ws[:, :4], on.points[None] + move, atol=1e-6)
    rc = advect(tmp_path / "cache", key, tmp_path / "c.npz", "--smoothing", "-1")
    assert rc == 1 and "smoothing must be a number >= 0" in capsys.readouterr().err
    capsys.readouterr()
    rc = main(["render", str(out), "--out", str(tmp_path / "frames"), "--formats", "png,usd", "--quiet", "--occlude"])
    assert rc == 0, capsys.readouterr().err
    assert "rendered 4 frames" in capsys.readouterr().out
    assert (tmp_path / "frames" / "strokes.usda").exists()
    img, _ = read_image(tmp_path / "frames" / "strokes.0002.png")
    red = (img[..., 0] > 0.9) & (img[..., 3] > 0.9)
    ys, xs = np.nonzero(red)
    # the line drawn on the cube is not hidden by it, and sits where it was drawn at its key frame
    assert red.sum() > 30 and 39 <= xs.min() <= 41 and 54 <= xs.max() <= 57


def test_advect_2d_motion_vectors(tmp_path, capsys):
    from vdbflow.adapters.oiio import write_image

    for f in (1, 2, 3):
        mv = np.zeros((64, 96, 3), np.float32)
        mv[..., 0] = 2.0  # 2 px right per frame
        write_image(tmp_path / f"mv.{f:04d}.exr", mv, channels=("R", "G", "B"), dtype="float")
    assert main(["import-mv", str(tmp_path / "mv.%04d.exr"), "--out", str(tmp_path / "c2"), "--quiet"]) == 0
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON.replace('"frame": 2', '"frame": 1'))
    out = tmp_path / "r2.npz"
    assert advect(tmp_path / "c2", key, out, camera=None) == 0, capsys.readouterr().err
    res = load_result(out)
    assert res.space == "pixels"
    frames = res.frame_list()
    cam = res.camera.at(frames[-1][1])
    px, _ = cam.world_to_pixel(frames[-1][2][0].points, 96, 64)
    np.testing.assert_allclose(
        px, np.array([[40, 30], [45, 34], [50, 30], [55, 34]]) + [2 * (frames[-1][0] - 1), 0], atol=1e-4
    )


def test_advect_errors_and_plate(tmp_path, capsys):
    from vdbflow.adapters.oiio import write_image

    uniform_cache(tmp_path / "cache", frames=(1, 2))
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON.replace('"frame": 2', '"frame": 1'))
    rc = advect(tmp_path / "cache", key, tmp_path / "r.npz", camera=None)
    assert rc == 1 and "give --camera" in capsys.readouterr().err
    rc = advect(tmp_path / "cache", key, tmp_path / "r.npz", "--key-frame", "9")
    assert rc == 1 and "do not fit in the cache's frames 1..2" in capsys.readouterr().err
    rc = advect(tmp_path / "cache", key, tmp_path / "r.npz", "--window", "max_age=x")
    assert rc == 1 and "max_age='x' is not a whole number" in capsys.readouterr().err
    rc = advect(tmp_path / "cache", key, tmp_path / "r.npz", "--window", "max_age=4;shift=camera")
    assert rc == 0, capsys.readouterr().err
    # a background plate from a file, under the strokes
    write_image(tmp_path / "plate.png", np.full((64, 96, 3), 0.5, np.float32))
    rc = main(
        [
            "render",
            str(tmp_path / "r.npz"),
            "--out",
            str(tmp_path / "o"),
            "--formats",
            "png",
            "--plate",
            str(tmp_path / "plate.png"),
            "--frames",
            "1:1",
            "--quiet",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    img, _ = read_image(tmp_path / "o" / "strokes.0001.png")
    np.testing.assert_allclose(img[60, 90], [0.5, 0.5, 0.5, 1], atol=1 / 255)  # the plate
    patch = img[26:38, 40:56].reshape(-1, 4)
    best = patch[np.argmax(patch[:, 0] - patch[:, 1])]
    np.testing.assert_allclose(best, [1, 0, 0, 1], atol=2 / 255)  # the red stroke over it
    write_image(tmp_path / "small.png", np.zeros((8, 8, 3), np.float32))
    rc = main(
        [
            "render",
            str(tmp_path / "r.npz"),
            "--out",
            str(tmp_path / "o"),
            "--formats",
            "png",
            "--plate",
            str(tmp_path / "small.png"),
            "--quiet",
        ]
    )
    assert rc == 1 and "the plate is 8 x 8, the frames 96 x 64" in capsys.readouterr().err


def test_two_key_inbetweening(tmp_path, capsys):
    uniform_cache(tmp_path / "cache")
    key_a = tmp_path / "a.json"
    key_a.write_text(KEY_JSON.replace('"frame": 2', '"frame": 1'))
    # key B at frame 3: the artist moved the "on" stroke 8 px (1 world unit) right, more than the
    # field's 2 u/s carries it in 2 frames (0.17 units): the in-betweens must still hit both keys
    doc = json.loads(KEY_JSON.replace('"frame": 2', '"frame": 3'))
    doc["strokes"][0]["points"] = [[x + 8, y] for x, y in doc["strokes"][0]["points"]]
    key_b = tmp_path / "b.json"
    key_b.write_text(json.dumps(doc))
    out = tmp_path / "r.npz"
    rc = advect(tmp_path / "cache", key_a, out, "--keyframe-b", key_b)
    assert rc == 0, capsys.readouterr().err
    assert "two keys: the largest departure" in capsys.readouterr().out
    res = load_result(out)
    assert res.frames[0] == pytest.approx(1) and res.frames[-1] == pytest.approx(3)
    frames = res.frame_list()
    cam = res.camera.at(0)
    first, _ = cam.world_to_pixel(frames[0][2][0].points, 96, 64)
    last, _ = cam.world_to_pixel(frames[-1][2][0].points, 96, 64)
    np.testing.assert_allclose(first, [[40, 30], [45, 34], [50, 30], [55, 34]], atol=1e-6)  # key A exactly
    np.testing.assert_allclose(last, [[48, 30], [53, 34], [58, 30], [63, 34]], atol=1e-6)  # key B exactly
    mid, _ = cam.world_to_pixel(frames[1][2][0].points, 96, 64)
    assert np.all(mid[:, 0] > first[:, 0]) and np.all(mid[:, 0] < last[:, 0])
    bad = tmp_path / "bad.json"
    doc["strokes"] = doc["strokes"][:1]
    bad.write_text(json.dumps(doc))
    rc = advect(tmp_path / "cache", key_a, out, "--keyframe-b", bad)
    assert rc == 1 and "1 strokes, key A has 2" in capsys.readouterr().err


def _moving_camera_stage(path, speed=12.0):
    """A USD stage whose camera translates +x at ``speed`` units/s (frames 1..5, 24 fps), looking down -z."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24.0)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    cam = UsdGeom.Camera.Define(stage, "/cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 1000.0))
    op = cam.AddTranslateOp()
    for f in range(1, 6):
        op.Set(Gf.Vec3d(speed * (f - 2) / 24.0, 0.0, 20.0), Usd.TimeCode(f))
    stage.GetRootLayer().Save()
    return path


def test_advect_relative_to_a_moving_camera(tmp_path, capsys):
    uniform_cache(tmp_path / "cache")
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    stage = _moving_camera_stage(tmp_path / "shot.usda")

    def run(*extra):
        out = tmp_path / f"r{len(list(tmp_path.glob('r*.npz')))}.npz"
        # control points, so that the point columns below are the strokes' control points
        rc = advect(tmp_path / "cache", key, out, "--stage", stage, "--samples", "control", *extra, camera="/cam")
        assert rc == 0, capsys.readouterr().err
        return load_result(out)

    cam_rel, world, prim, stay = (
        run(),
        run("--relative-to", "world"),
        run("--relative-to", "/cam"),
        run("--outside", "world"),
    )
    dt = world.times - world.key_time
    # "on" is inside the uniform field: the same world motion in every frame
    for r in (cam_rel, world, prim, stay):
        np.testing.assert_allclose(
            r.xyz_ws[:, :4],
            r.xyz_ws[world.times == world.key_time][0, :4][None] + np.array([2.0, 0, 0]) * dt[:, None, None],
            atol=1e-5,
        )
    # "off" finds no velocity: it rides with the camera (12 u/s), or stays put in the world
    off0 = world.strokes[1].points
    assert not world.inside[:, 4:].any()
    np.testing.assert_allclose(world.xyz_ws[:, 4:], np.broadcast_to(off0, world.xyz_ws[:, 4:].shape), atol=1e-12)
    np.testing.assert_allclose(stay.xyz_ws[:, 4:], world.xyz_ws[:, 4:], atol=1e-9)
    np.testing.assert_allclose(
        cam_rel.xyz_ws[:, 4:], off0[None] + np.array([12.0, 0, 0]) * dt[:, None, None], atol=1e-9
    )
    np.testing.assert_allclose(prim.xyz_ws, cam_rel.xyz_ws, atol=1e-6)
    # so on screen it keeps its drawn place
    c = cam_rel.camera.at(cam_rel.times[-1])
    px, _ = c.world_to_pixel(cam_rel.xyz_ws[-1, 4:], W, H)
    np.testing.assert_allclose(px, [[2, 2], [4, 2], [6, 2], [8, 2]], atol=1e-6)
    # bad values
    rc = advect(tmp_path / "cache", key, tmp_path / "x.npz", "--relative-to", "cam")
    assert rc == 1 and "give 'camera', 'world' or a prim path" in capsys.readouterr().err
    rc = advect(tmp_path / "cache", key, tmp_path / "x.npz", "--relative-to", "/cam")
    assert rc == 1 and "needs --stage" in capsys.readouterr().err
    rc = advect(tmp_path / "cache", key, tmp_path / "x.npz", "--stage", stage, "--relative-to", "/nothing", camera=None)
    assert rc == 1 and "no prim '/nothing'" in capsys.readouterr().err
    rc = advect(
        tmp_path / "cache", key, tmp_path / "x.npz", "--stage", stage, "--window", "anchor=sideways", camera=None
    )
    assert rc == 1 and "anchor='sideways' must be 'world' or 'frame'" in capsys.readouterr().err


@pytest.mark.parametrize("extra", [["--frames", "1:3"], ["--window", "on", "--window-from", "0"]])
def test_two_keys_refuse_frames_and_window_from(tmp_path, capsys, extra):
    uniform_cache(tmp_path / "cache")
    key_a = tmp_path / "a.json"
    key_a.write_text(KEY_JSON.replace('"frame": 2', '"frame": 1'))
    key_b = tmp_path / "b.json"
    key_b.write_text(KEY_JSON.replace('"frame": 2', '"frame": 3'))
    rc = advect(tmp_path / "cache", key_a, tmp_path / "r.npz", "--keyframe-b", key_b, *extra)
    assert rc == 1 and "takes neither frames nor window_from" in capsys.readouterr().err
    assert not (tmp_path / "r.npz").exists()


def _count_manifest_reads(monkeypatch):
    import vdbflow.io.manifest as manifest_mod

    reads = []
    real = manifest_mod.read_manifest

    def counting(cache, *a, **kw):
        reads.append(str(cache))
        return real(cache, *a, **kw)

    monkeypatch.setattr(manifest_mod, "read_manifest", counting)
    return reads


def test_advect_reads_motion_json_once(tmp_path, capsys, monkeypatch):
    uniform_cache(tmp_path / "cache")
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    reads = _count_manifest_reads(monkeypatch)
    rc = advect(tmp_path / "cache", key, tmp_path / "r.npz")
    assert rc == 0, capsys.readouterr().err
    assert reads == [str(tmp_path / "cache")]  # the CLI opens the cache; advect_keyframe uses its manifest


def test_advect_keyframe_takes_an_opened_sequence(tmp_path, monkeypatch):
    from vdbflow import MotionSequence, SparseGrid, Transform, advect_keyframe
    from vdbflow.io.keyframes import read_keyframe

    uniform_cache(tmp_path / "cache")
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON)
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    seq = MotionSequence.open(tmp_path / "cache")
    assert seq.manifest is not None and seq.manifest.cache_dir == seq.cache_dir
    reads = _count_manifest_reads(monkeypatch)
    res = advect_keyframe(seq, read_keyframe(key), cam, refit=Refit(samples="control"))
    assert reads == []  # the opened sequence's manifest serves the whole advection
    by_path = advect_keyframe(tmp_path / "cache", read_keyframe(key), cam, refit=Refit(samples="control"))
    assert len(reads) == 1
    np.testing.assert_allclose(res.xyz_ws, by_path.xyz_ws, atol=0)
    g = SparseGrid.from_coords(
        np.zeros((1, 3), np.int64), np.zeros((1, 3), np.float32), transform=Transform.uniform(1.0)
    )
    with pytest.raises(SequenceError, match="needs a motion cache: a MotionSequence opened with MotionSequence.open"):
        advect_keyframe(MotionSequence.from_grids([g, g], [0.0, 1.0]), read_keyframe(key), cam)


def test_points_lifted_off_the_windows_wake_snap_onto_it(tmp_path):
    """A stroke drawn at one depth behind where a cube was before the key lands on the window's memory
    of it (pre-rolled from window_from); without the pre-roll, or with snap=0, it keeps its depth."""
    from vdbflow import HistoryWindow, advect_keyframe
    from vdbflow.io.keyframes import read_keyframe

    # a cube of half-size 1.25 moving +1 unit in x per sample: at x=0 at frame 1, x=6 at the key (frame 4)
    uniform_cache(tmp_path / "cache", v=(0.0, 0.0, 0.0), half=2, step=(2, 0, 0))
    key = tmp_path / "key.json"
    key.write_text(
        json.dumps(
            {
                "schema": "vdbflow.strokes",
                "version": 1,
                "width": 96,
                "height": 64,
                "frame": 4,
                "strokes": [{"name": "trail", "points": [[45, 31], [47, 32], [49, 33], [51, 32]], "depth": 24}],
            }
        )
    )
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)
    kw = dict(key_frame=4, frames=(4, 4.5), refit=Refit(samples="control"))

    def depths(res):
        return cam.world_to_screen(res.strokes[0].points)[1]

    snapped = advect_keyframe(tmp_path / "cache", read_keyframe(key), cam, window=Window(HistoryWindow(), 1), **kw)
    z = depths(snapped)
    assert np.all((z > 18.75) & (z <= 21.25 + 1e-9)), z  # on the remembered cube (depth 18.75..21.25)
    assert snapped.inside[0].all()
    px, _ = cam.world_to_pixel(snapped.strokes[0].points, 96, 64)
    np.testing.assert_allclose(px, read_keyframe(key).strokes[0].points, atol=1e-9)  # the drawing stays
    for res in (
        # no pre-roll: nothing there at the key
        advect_keyframe(tmp_path / "cache", read_keyframe(key), cam, window=Window(HistoryWindow()), **kw),
        advect_keyframe(
            tmp_path / "cache", read_keyframe(key), cam, window=Window(HistoryWindow(), 1), lift=Lift(snap=0.0), **kw
        ),
    ):
        np.testing.assert_allclose(depths(res), 24.0)
        assert not res.inside[0].any()


def test_one_preroll_serves_the_lift_and_the_forward_pass(tmp_path):
    """advect_keyframe merges the window's pre-roll once (start_window) for the lift's support and the
    forward pass: the result equals a forward pass that pre-rolls on its own, to the last bit, and the
    support has the active voxels of the world window of the raw grids up to the key (the lift's before)."""
    from vdbflow import HistoryWindow, MotionSequence, advect_keyframe, advect_sequence
    from vdbflow.field.sequence import start_window
    from vdbflow.io.keyframes import read_keyframe

    man = uniform_cache(tmp_path / "cache", v=(40.0, 10.0, 0.0), half=2, step=(2, 0, 0))
    key = tmp_path / "key.json"
    key.write_text(KEY_JSON.replace('"frame": 2', '"frame": 3'))
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)

    def drift(t):  # a frame that moves in y: the grids are made relative to it before the merge
        m = np.eye(4)
        m[1, 3] = 0.4 * t
        return m

    window = HistoryWindow(max_age=3)
    kw = dict(
        key_frame=3,
        frames=(2, 4.5),
        refit=Refit(samples="control"),
        window=Window(window, 1),
        integration=Integration(frame=drift),
        lift=Lift(fallback_depth=21.0),
    )
    once = advect_keyframe(tmp_path / "cache", read_keyframe(key), cam, **kw)
    calls = []

    def pre_rolling_itself(*args, **options):
        calls.append("window_state" in options)
        return advect_sequence(*args, **options)

    twice = advect_keyframe(tmp_path / "cache", read_keyframe(key), cam, advect=pre_rolling_itself, **kw)
    assert calls == [False, False]  # backward and forward, each without a state
    assert once.inside.any() and once.inside[-1].any()  # points ride the remembered field
    assert np.array_equal(once.times, twice.times)
    assert np.array_equal(once.xyz_ws, twice.xyz_ws)
    assert np.array_equal(once.inside, twice.inside)
    for a, b in zip(once.strokes, twice.strokes):
        assert np.array_equal(a.points, b.points)
    seq = MotionSequence.open(tmp_path / "cache")
    t_key, t_from = 3 / man.fps, 1 / man.fps
    start = start_window(seq, t_key, window=window, window_from=t_from, frame=drift)
    ref = None
    for k, t in enumerate(seq.times):
        if t_from - 1e-9 <= t <= t_key + 1e-9:
            ref = HistoryWindow(max_age=3).merge(ref, seq.grid(k), time=float(t))
    assert ref.merges == 5 and start.merges == 5
    assert np.array_equal(start.grid.leaf_origins, ref.grid.leaf_origins)
    assert np.array_equal(start.grid.leaf_masks, ref.grid.leaf_masks)


AIR_SVG = """<svg xmlns="http://www.w3.org/2000/svg" width="96" height="64" data-frame="2">
<path id="on" d="M 40 30 C 45 34 50 30 55 34" stroke="red" fill="none" stroke-width="3"/>
{extra}</svg>"""
SPEED_LINE = '<path id="speed" d="M 88 20 L 95 20" stroke="blue" fill="none" stroke-width="2"/>\n'


def test_a_plain_key_with_a_stroke_wholly_in_the_air_advects(tmp_path, capsys):
    # a plain hand-drawn key (only data-frame): a line on the cube and a speed line beside it, in the air
    uniform_cache(tmp_path / "cache")
    key, alone = tmp_path / "key.svg", tmp_path / "alone.svg"
    key.write_text(AIR_SVG.format(extra=SPEED_LINE))
    alone.write_text(AIR_SVG.format(extra=""))
    rc = advect(tmp_path / "cache", key, tmp_path / "r.npz")
    err = capsys.readouterr().err
    assert rc == 0, err
    warned = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warned) == 1 and f"{key}: stroke 'speed' is wholly in the air" in warned[0]
    assert "placed at depth 16.75" in warned[0]  # the cube's front face (z = 3.25) seen from z = 20
    res = load_result(tmp_path / "r.npz")
    on, speed = res.strokes
    np.testing.assert_allclose(speed.points[:, 2], 3.25, atol=1e-9)
    # carried like any stroke: it starts on its lifted curve and, beside the cube (off the field, the
    # camera still), rides with the frame: it stays where it was drawn
    k = int(np.argmin(np.abs(res.times - res.key_time)))
    n_on = int(res.sample_counts[0])
    np.testing.assert_allclose(res.xyz_ws[k, n_on:], speed.evaluate(res.sample_params[n_on:]), atol=1e-9)
    assert not res.inside[:, n_on:].any()
    np.testing.assert_allclose(res.xyz_ws[:, n_on:], res.xyz_ws[k, n_on:][None].repeat(len(res.times), 0), atol=1e-9)
    # the line on the cube is what it is without the speed line, bit for bit
    assert advect(tmp_path / "cache", alone, tmp_path / "a.npz") == 0
    ref = load_result(tmp_path / "a.npz")
    np.testing.assert_array_equal(ref.strokes[0].points, on.points)
    np.testing.assert_array_equal(ref.xyz_ws[:, :n_on], res.xyz_ws[:, :n_on])
    # --emit auto: carried, and said why
    capsys.readouterr()
    rc = advect(tmp_path / "cache", key, tmp_path / "e.npz", "--emit", "auto")
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "speed: carried: neither end on the moving field" in out and "wholly in the air" in err
    # --strict keeps the refusal, naming the file and the stroke
    rc = advect(tmp_path / "cache", key, tmp_path / "s.npz", "--strict")
    err = capsys.readouterr().err
    assert rc == 1 and f"error: {key}: stroke 'speed': no control point got a depth from the motion field" in err
    # a stroke off the canvas is refused
    key.write_text(AIR_SVG.format(extra=SPEED_LINE.replace("M 88 20 L 95 20", "M 120 20 L 130 20")))
    rc = advect(tmp_path / "cache", key, tmp_path / "o.npz")
    assert rc == 1 and "stroke 'speed' lies wholly off the 96x64 canvas" in capsys.readouterr().err


def test_the_key_grid_comes_from_the_history_index(tmp_path, monkeypatch):
    """With a history index the key's active voxels are the index's leaves (its file's header read, its
    tree neither read nor decoded), and the advection is the one that reads the file, bit for bit; a
    file whose header does not give the sequence's transform exactly is read.  What it returns is an
    ActiveSet (topology only: the index's grid has not the file's metadata), of the sample's index."""
    import dataclasses

    import vdbflow.io.vdb as vdb
    from vdbflow import HistoryWindow, MotionSequence, advect_keyframe
    from vdbflow.app.advect import _key_voxels
    from vdbflow.draw.lift import ActiveSet
    from vdbflow.io.keyframes import read_keyframe

    man = uniform_cache(tmp_path / "cache", v=(30.0, 0.0, 0.0), half=3, step=(2, 0, 0))
    key = tmp_path / "key.svg"
    key.write_text(AIR_SVG.format(extra=SPEED_LINE))  # a stroke on the cube and one wholly in the air
    seq = MotionSequence.open(tmp_path / "cache").with_history()
    assert seq.history is not None
    files = dataclasses.replace(seq, history=None)
    k = man.nearest_index(2 / man.fps)
    path = man.samples[k].path
    assert man.nearest(2 / man.fps) is man.samples[k] and seq.sources[k] == path
    got, ref = _key_voxels(seq, k), ActiveSet(vdb.read_grid(path, "vel"))
    assert isinstance(got, ActiveSet)
    assert np.array_equal(got._keys, ref._keys) and np.array_equal(got._masks, ref._masks)
    assert np.array_equal(got.bbox, ref.bbox) and np.array_equal(got.voxels(), ref.voxels())
    kw = dict(key_frame=2, frames=(1, 4.5), refit=Refit(samples="control"), window=Window(HistoryWindow(max_age=3), 1))
    with pytest.warns(UserWarning, match="wholly in the air"):
        cold = advect_keyframe(files, read_keyframe(key), CAM, **kw)
    reads = []
    real = vdb.read_grid
    monkeypatch.setattr(vdb, "read_grid", lambda *a, **k: reads.append(a) or real(*a, **k))
    with pytest.warns(UserWarning, match="wholly in the air"):
        warm = advect_keyframe(seq, read_keyframe(key), CAM, **kw)
    assert reads == []
    assert cold.inside.any() and np.array_equal(warm.xyz_ws, cold.xyz_ws) and np.array_equal(warm.inside, cold.inside)
    for a, b in zip(warm.strokes, cold.strokes):
        assert np.array_equal(a.points, b.points)
    # a header whose transform differs from the sequence's (by less than the offsets' tolerance): the file
    from vdbflow.core.transform import Transform

    real_header = vdb.read_header
    near = Transform.uniform(man.voxel_size, translation=(1e-12, 0.0, 0.0))
    off = [dataclasses.replace(h, transform=near) for h in real_header(path)]
    monkeypatch.setattr(vdb, "read_header", lambda p: off if p == path else real_header(p))
    assert isinstance(_key_voxels(seq, k), ActiveSet)
    assert reads == [(path, "vel")]

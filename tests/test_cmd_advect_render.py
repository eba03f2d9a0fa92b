"""`vdbflow advect` / `vdbflow render` and the .npz result file."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from vdbflow import SequenceError
from vdbflow.camera import Camera, CameraTrack
from vdbflow.cli import main
from vdbflow.render_oiio import read_image
from vdbflow.result import AdvectResult, load_result, save_result
from vdbflow.strokes import Stroke, StrokeStyle, circle_nurbs

W, H = 96, 64
CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)


def synthetic_result():
    pts, w, knots = circle_nurbs((0, 0), 2.0)
    ring = Stroke(np.c_[pts, np.zeros(len(pts))], weights=w, knots=knots, closed=True, name="ring",
                  style=StrokeStyle(color=(1, 0, 0), width=3, fill=(0, 1, 0), fill_opacity=0.5, canvas_width=W))
    tail = Stroke(np.array([[-4, -2, 1], [-2, 0, 1], [0, -2, 1], [2, 0, 1.0]]), name="tail",
                  style=StrokeStyle(color=(0, 0, 1), width=2))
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
        assert str(z["schema"]) == "vdbflow.result" and int(z["version"]) == 1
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


def test_bad_result_files(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(SequenceError, match="not a readable .npz"):
        load_result(p)
    np.savez(tmp_path / "other.npz", schema=np.array("something"))
    with pytest.raises(SequenceError, match="not a 'vdbflow.result' file"):
        load_result(tmp_path / "other.npz")
    # a pickled object array is refused, not executed
    np.savez(tmp_path / "pickled.npz", schema=np.array("vdbflow.result"), version=np.array(1),
             times=np.array([object()], dtype=object))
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
    r = subprocess.run([sys.executable, "-m", "vdbflow.cli", "render", str(p), "--out", str(tmp_path / "o"),
                        "--formats", "svg", "--frames", "2:2", "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "strokes.0002.svg").exists() and not (tmp_path / "o" / "strokes.0001.svg").exists()

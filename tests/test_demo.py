"""A shortened demo end to end (few frames, coarse voxels): the outputs and their contents."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vdbflow.app.demo import DemoSettings, run_demo
from vdbflow.cli.commands.demo import QUICK

SHORT = DemoSettings(**QUICK)  # what `vdbflow demo --quick` runs


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    from vdbflow.app.beside import ENV

    out = tmp_path_factory.mktemp("demo")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(ENV, "2")  # half the export, the accuracy, the 2D path and the previews in a second process
        summary = run_demo(out, settings=SHORT, quiet=True)
    return out, summary


def test_the_second_process_changes_no_output(demo_run, tmp_path, monkeypatch):
    """The demo in one process writes the same files, bit for bit, as with its stages beside each other."""
    from vdbflow.app.beside import ENV
    from vdbflow.io.result import load_result

    out, summary = demo_run
    side = {s["name"] for s in summary["stages"] if s["parallel"]}
    assert side == {"preview", "accuracy", "compare-2d", "compare-frames"}, side
    assert "in 2 processes" in next(s["note"] for s in summary["stages"] if s["name"] == "export")
    monkeypatch.setenv(ENV, "1")
    one = run_demo(tmp_path, settings=SHORT, quiet=True)
    assert not any(s["parallel"] for s in one["stages"])
    files = [
        *(p.relative_to(out) for p in sorted((out / "cache" / "vel").glob("*.vdb"))),
        *(p.relative_to(out) for p in sorted((out / "frames").glob("strokes.*.*")) if p.suffix != ".exr"),
        *(p.relative_to(out) for p in sorted((out / "cache_accuracy" / "vel").glob("*.vdb"))),
        Path("contact_sheet.png"),
        Path("preview.gif"),
        Path("compare_2d.png"),
        Path("world_vs_camera.png"),
        Path("accuracy.npz"),
        Path("accuracy.json"),
    ]
    assert len(files) > 4 * SHORT.frames
    differ = [str(f) for f in files if (out / f).read_bytes() != (tmp_path / f).read_bytes()]
    assert differ == []
    import OpenImageIO as oiio

    from vdbflow.io.vdb import read_grid

    two_d = sorted((out / "cache2d" / "vel").glob("*.vdb"))  # their metadata name the images' folder
    assert len(two_d) == SHORT.frames
    for f in two_d:
        g, h = read_grid(f), read_grid(tmp_path / "cache2d" / "vel" / f.name)
        np.testing.assert_array_equal(g.leaf_origins, h.leaf_origins)
        np.testing.assert_array_equal(g.leaf_values, h.leaf_values)
    for f in sorted((out / "frames").glob("*.exr")):  # an EXR's header has the time it was written
        np.testing.assert_array_equal(
            oiio.ImageBuf(str(f)).get_pixels(), oiio.ImageBuf(str(tmp_path / "frames" / f.name)).get_pixels()
        )
    a, b = load_result(out / "result.npz"), load_result(tmp_path / "result.npz")
    np.testing.assert_array_equal(a.xyz_ws, b.xyz_ws)
    assert (
        json.loads((out / "cache" / "motion.json").read_text())["samples"]
        == json.loads((tmp_path / "cache" / "motion.json").read_text())["samples"]
    )
    assert one["accuracy"] == summary["accuracy"] and one["coherence"] == summary["coherence"]


def test_every_output_is_written(demo_run):
    out, summary = demo_run
    frames = out / "frames"
    for ext in ("png", "exr", "svg"):
        assert len(sorted(frames.glob(f"strokes.*.{ext}"))) == SHORT.frames, ext
    assert (frames / "strokes.usda").is_file()
    for name in (
        "contact_sheet.png",
        "compare_2d.png",
        "cache2d/motion.json",
        "preview.gif",
        "report.html",
        "summary.json",
        "result.npz",
        "accuracy.npz",
        "cache/motion.json",
        "cache/motion.usda",
        "scene/bird.usdc",
    ):
        assert (out / name).is_file(), name
    assert len(list((out / "cache").rglob("*.vdb"))) == (SHORT.preroll + SHORT.frames) * SHORT.substeps
    assert json.loads((out / "summary.json").read_text())["report"] == str(out / "report.html")


def test_first_frame_shows_the_strokes(demo_run):
    import OpenImageIO as oiio

    out, _ = demo_run
    img = oiio.ImageInput.open(str(out / "frames" / "strokes.0001.png"))
    px = img.read_image("float")
    img.close()
    assert px.shape == (SHORT.height, SHORT.width, 4)
    alpha = px[..., 3]
    coverage = float((alpha > 0.5).mean())
    assert 0.001 < coverage < 0.2  # thin lines, not an empty or a filled frame
    covered = px[alpha > 0.9][:, :3]
    assert covered.min() > 0.5  # the key frame's colours are all light


def test_report_has_the_accuracy_table_and_pictures(demo_run):
    out, summary = demo_run
    text = (out / "report.html").read_text()
    assert "Table 7.1" in text and "maximum deviation" in text
    assert text.count("data:image/png;base64,") >= 4 and "2D motion-vector path" in text
    acc = summary["accuracy"]
    assert acc["steps"] == SHORT.accuracy_substeps
    assert acc["voxel_size"] == 0.5 and acc["demo_cache"]["voxel_size"] == 1.0
    assert (out / "cache_accuracy" / "motion.json").is_file()
    assert "Through the demo's own cache (voxel size 1, which the strokes use)" in text
    # the point seeded on the tail stays near its vertex over a few substeps even on coarse voxels
    assert 0 <= acc["max_error"] < SHORT.voxel_size
    names = [s["name"] for s in summary["stages"]]
    assert names == [
        "scene",
        "export",
        "advect",
        "metrics",
        "render",
        "preview",
        "accuracy",
        "compare-2d",
        "compare-frames",
    ]
    assert all(s["seconds"] >= 0 and s["peak_rss"] > 0 for s in summary["stages"])


def test_the_report_embeds_the_page_to_scrub(demo_run):
    """The report carries `vdbflow view`'s page inline (an iframe's srcdoc: one file, from file://), the
    same page as view/index.html, with a plate (the bird over the sky) for every frame."""
    import html
    import re

    out, _ = demo_run
    page = (out / "view" / "index.html").read_text()
    text = (out / "report.html").read_text()
    m = re.search(r"<iframe class='page'[^>]* srcdoc='([^']*)'", text)
    assert m and html.unescape(m.group(1)) == page
    data = json.loads(re.search(r'<script id="data" type="application/json">(.*?)</script>', page, re.S).group(1))
    assert data["frames"] == [float(f) for f in range(1, SHORT.frames + 1)]
    assert len(data["plates"]) == SHORT.frames and all(p.startswith("data:image/jpeg;base64,") for p in data["plates"])
    assert all(data["lists"]) and set(data["plots"]["series"]) >= {"arc ratio", "cusps"}


def test_summary_has_the_coherence_measures(demo_run):
    from vdbflow.app import scenes

    out, summary = demo_run
    saved = json.loads((out / "summary.json").read_text())
    c = saved["coherence"]
    assert c == summary["coherence"] and c["frames"] == SHORT.frames and c["result"] == "camera"
    over = saved["coherence_over_time"]["camera"]
    assert over["frames"] == [float(f) for f in range(1, SHORT.frames + 1)]
    for name, e in over["strokes"].items():
        assert len(e["arc_ratio"]) == len(e["cusps"]) == SHORT.frames
        assert min(e["arc_ratio"]) == pytest.approx(c["strokes"][name]["arc_ratio_min"], abs=1e-5)
        assert sum(e["cusps"]) == c["strokes"][name]["cusps"]
    text = (out / "report.html").read_text()
    assert "Coherence of the strokes over time" in text and "<b>camera</b>-relative advection" in text
    # one frame of the world-relative and of the camera-relative result, side by side
    assert "world-relative (left) and camera-relative (right)" in text
    import OpenImageIO as oiio

    pair = oiio.ImageBuf(str(out / "world_vs_camera.png"))
    assert pair.spec().width >= 2 * 320 * 0.9, pair.spec().width  # two tiles of the frame side by side
    assert "The goals (issue 21) hold for every shot" in text and ("&mdash; met" in text or "NOT met" in text)
    assert set(c["strokes"]) == set(scenes.CONTRAILS)
    # the emitters' paths are in the result's time (the cache's: frame f at f / fps), so each result
    # sample is measured against where its tip was at that very frame
    from vdbflow.io.result import load_result

    res = load_result(out / "result.npz")
    t, xyz = scenes.emitter_paths(1, 3, SHORT.shot)["contrail_wing_l"]
    tip = scenes.bird_points(res.frames[3], SHORT.shot)[scenes.bird_mesh().tips["wing_l"]]
    np.testing.assert_allclose([np.interp(res.times[3], t, xyz[:, d]) for d in range(3)], tip, atol=1e-9)
    for name, e in c["strokes"].items():
        # the key frame is in the clip: its ratio is 1, so every range holds 1
        assert e["arc_ratio_min"] <= 1.0 + 1e-9 <= e["arc_ratio_max"] + 2e-9, name
        assert 0 <= e["trail_distance_mean"] < 1 and e["frames_with_cusps"] <= SHORT.frames
        # measured both ways against the tip's true path, with the anchor's drift and the key's error
        assert e["trail_distance_mean"] == pytest.approx(
            np.mean(np.maximum(over["strokes"][name]["curve_to_path"], over["strokes"][name]["path_to_curve"])),
            abs=1e-4,
        )
        assert 0 <= e["anchor_drift_mean"] <= e["anchor_drift_max"] < 1 and e["trail_seconds"] > 0
        # the key frame's curve is the drawing, lifted and projected back (sub-pixel)
        assert e["key_error_px"] < 1.0 and set(e["goals"]) >= {"key_frame", "cusps", "trail_distance_mean"}
        # emitted from its tip (data-emit), its anchor lifted at the tip's depth (data-depth) and carried
        # by RK4 stays on the tip (the tail's, lifted onto the fanned tail's near edge, started 5.4 units off)
        assert e["emitted"] and e["anchor_drift_ws_max"] < 1.5 * SHORT.voxel_size, (name, e["anchor_drift_ws_max"])


def test_the_frames_of_the_sheet_are_over_a_sky(demo_run):
    import OpenImageIO as oiio

    out, _ = demo_run
    img = oiio.ImageInput.open(str(out / "contact_sheet.png"))
    px = img.read_image("float")
    img.close()
    # the first tile is over the sky plate: blue near its top (the bird alone would leave it black)
    top = px[8:14, 8 : px.shape[1] // 4, :3].reshape(-1, 3).mean(axis=0)
    assert top[2] > top[0] + 0.1 and top.min() > 0.2, top


def test_the_sky_has_parallax_layers():
    from vdbflow.app import demo, scenes

    sky = demo.shot_sky("glide")
    cam0, cam1 = (
        scenes.scene_camera(1.0, "glide"),
        scenes.scene_camera(25.0, "glide"),
    )  # 1 s apart: the camera moved 56 units
    a0, a1 = sky.render(cam0, 240, 135), sky.render(cam1, 240, 135)
    # the near layers (hills, near clouds) change more than the far ones between the two frames:
    # project each layer's anchor points and compare how far they slide on screen
    shifts = []
    for pts in (
        np.array([p[0] for p in sky._clouds[0][0]]),
        sky._hills[0][0],
        np.array([p[0] for p in sky._clouds[1][0]]),
        sky._hills[1][0],
    ):
        p0, d0 = cam0.world_to_pixel(pts, 240, 135)
        p1, d1 = cam1.world_to_pixel(pts, 240, 135)
        ok = (d0 > 0) & (d1 > 0) & (np.abs(p0[:, 0] - 120) < 120)
        shifts.append(np.median(np.abs(p1[ok, 0] - p0[ok, 0])))
    far_clouds, far_hills, near_clouds, near_hills = shifts
    assert near_hills > 2 * far_hills and near_clouds > 2 * far_clouds, shifts
    assert not np.allclose(a0, a1) and a0[..., 3].min() == 1.0
    assert scenes.DEFAULT_SHOT == "flap"


@pytest.mark.parametrize("shot", ["banking"])
def test_the_banking_shot_runs_with_its_own_key_frame(tmp_path, shot):
    from dataclasses import replace

    st = replace(SHORT, shot=shot, compare_2d=False, formats=("png",), accuracy_voxel_size=None)
    summary = run_demo(tmp_path, settings=st, quiet=True)
    assert summary["settings"]["shot"] == shot
    assert summary["coherence"]["frames"] == SHORT.frames
    text = (tmp_path / "report.html").read_text()
    section = text.split("Coherence of the strokes over time</h2>")[1].split("<h2>")[0]
    assert "The goals (issue 21) hold for every shot" in section and ("&mdash; met" in section or "NOT met" in section)
    from pxr import Usd

    from vdbflow.app import scenes
    from vdbflow.app.demo import KEYFRAMES
    from vdbflow.adapters.usd.stage import stage_motion
    from vdbflow.io.keyframes import read_keyframe
    from vdbflow.io.result import load_result

    # the scene is the banking flight ...
    m = stage_motion(Usd.Stage.Open(str(tmp_path / "scene" / "bird.usdc")))
    np.testing.assert_allclose(m.positions(3.0), scenes.bird_points(3.0, shot), atol=1e-3)
    # ... and the strokes are its own key frame's, lifted where they were drawn
    res = load_result(tmp_path / "result.npz")
    key = read_keyframe(KEYFRAMES[shot])
    cam = res.camera.at(res.key_time)
    for s3, s2 in zip(res.strokes, key.strokes):
        px = cam.world_to_pixel(s3.points[:1], *res.image_size)[0]
        np.testing.assert_allclose(px[0], s2.points[0], atol=0.5)


def test_rerun_reuses_valid_stages(demo_run):
    out, _ = demo_run
    before = (out / "frames" / "strokes.0001.png").stat().st_mtime_ns
    summary = run_demo(out, settings=SHORT, quiet=True)
    notes = {s["name"]: s["note"] for s in summary["stages"]}
    for stage in ("scene", "advect", "render", "preview", "accuracy", "compare-2d"):
        assert notes[stage] == "reused", stage
    assert summary["accuracy"]["voxel_size"] == 0.5
    assert notes["export"].startswith("0 written")
    assert (out / "frames" / "strokes.0001.png").stat().st_mtime_ns == before


def test_a_missing_page_is_not_reused(demo_run, monkeypatch):
    """The preview stage's outputs include the page to scrub (view/index.html), here as in the second
    process: without it the stage is not reported reused, and it is made again."""
    from vdbflow.app.beside import ENV
    from vdbflow.app.demo import VIEW_PAGE

    out, _ = demo_run
    page = out / VIEW_PAGE
    assert page.is_file()
    page.unlink()
    monkeypatch.setenv(ENV, "1")  # no second process: this one judges the stamp and draws the previews
    summary = run_demo(out, settings=SHORT, quiet=True)
    notes = {s["name"]: s["note"] for s in summary["stages"]}
    assert notes["preview"] != "reused" and notes["advect"] == "reused", notes
    assert page.is_file()


def test_demo_cli_as_installed_script(tmp_path):
    exe = Path(sys.executable).with_name("vdbflow")
    out = tmp_path / "d"
    r = subprocess.run(
        [
            str(exe),
            "demo",
            "--out",
            str(out),
            "--frames",
            "3",
            "--substeps",
            "1",
            "--voxel-size",
            "1.5",
            "--size",
            "160x90",
            "--accuracy-substeps",
            "2",
            "-q",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout == "" and r.stderr == ""
    assert (out / "report.html").is_file()


def test_demo_cli_bad_size_is_a_clean_error(tmp_path):
    exe = Path(sys.executable).with_name("vdbflow")
    r = subprocess.run([str(exe), "demo", "--out", str(tmp_path), "--size", "big"], capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.startswith("error: --size") and "Traceback" not in r.stderr


def test_demo_defaults_are_the_documented_scene_settings():
    from vdbflow.app import scenes

    d = DemoSettings()
    assert (d.voxel_size, d.substeps, d.frames) == (scenes.DEMO_VOXEL_SIZE, scenes.DEMO_SUBSTEPS, scenes.FRAMES)


def test_the_hidden_files_left_are_documented_and_no_lock_is(demo_run):
    out, _ = demo_run
    doc = (Path(__file__).resolve().parents[1] / "docs" / "reliability.md").read_text()
    section = doc.split("## The hidden files a run leaves")[1].split("\n## ")[0]
    hidden = sorted({p.name for p in out.rglob(".*") if p.is_file()})
    assert ".advect.stamp.json" in hidden and ".vdbflow-frames.json" in hidden and ".strokes.frames.json" in hidden
    assert [n for n in hidden if n.endswith((".lock", ".state", ".tmp"))] == []
    assert [n for n in hidden if f"{n}`" not in section] == []

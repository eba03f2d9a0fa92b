"""docs/drawing.md's example runs on the wasp, as written: import with a side camera, plate, a drawing
in the template's layer as Inkscape saves it, export, advect onto the plate's depth, view, render."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np

from vdbflow.app.plate import draw_in_template
from vdbflow.cli import main

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "drawing.md"


def _commands() -> list[list[str]]:
    block = re.search(r"```sh\n(.*?)```", DOC.read_text(), flags=re.S).group(1)
    return [shlex.split(line)[1:] for line in block.splitlines() if line.startswith("vdbflow ")]


def _draw(key: Path, stage: Path, frame: float) -> None:
    """Draw in the template as an artist would: a contrail along the left wing tip's path over the two
    frames before the key, in the layer 'strokes' (moved, as a user may, by a layer transform)."""
    from vdbflow.adapters.gltf import GltfScene
    from vdbflow.adapters.usd.camera import read_usd_camera

    cam = read_usd_camera(stage, "/camera").at(frame / 24.0)
    scene = GltfScene(ROOT / "data" / "wasp" / "Wasp.glb", repair_weights=True)
    scene.use_clip("WaspArmature|Wasp_Flying")
    tip = scene.node_position  # frame f is clip time (f - 1) / 24
    path = np.stack([tip("Wing.L_end", (f - 1) / 24.0) for f in np.linspace(frame, frame - 2, 7)])
    px, _ = cam.world_to_pixel(path, 960, 540)
    style = "fill:none;stroke:#ffffff;stroke-width:3;stroke-opacity:0.9"
    draw_in_template(key, [("contrail", px - (5, 5), style)], transform="translate(5,5)")  # the layer moved
    assert "contrail" in key.read_text()


def test_the_drawing_guide_runs_on_the_wasp(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").symlink_to(ROOT / "data")
    cmds = _commands()
    assert [c[0] for c in cmds] == ["import-gltf", "plate", "export", "advect", "view", "render"]
    for c in cmds:
        if c[0] == "advect":  # the artist draws before advecting
            _draw(tmp_path / "key" / "key.svg", tmp_path / "wasp.usdc", 8.0)
        assert main(c) == 0, c
    out = capsys.readouterr().out
    assert "advected 1 strokes" in out
    inside = float(re.search(r"(\d+)% of point-samples inside the field", out).group(1))
    assert inside >= 50
    from vdbflow.io.result import load_result

    res = load_result(tmp_path / "result.npz")
    assert res.key_time * res.fps == 8.0  # the template's data-frame
    # drawn over the wasp, a point is lifted onto the plate's depth; off it, onto the motion field
    from vdbflow.adapters.oiio import read_depth_exr

    depth = read_depth_exr(tmp_path / "key" / "depth.exr")
    px, z = res.camera.at(res.key_time).world_to_pixel(res.strokes[0].points, 960, 540)
    under = depth[px[:, 1].astype(int), px[:, 0].astype(int)]
    on = np.isfinite(under)
    assert on.sum() >= 4 and (~on).sum() >= 4
    np.testing.assert_allclose(z[on], under[on], rtol=1e-5)
    assert np.isfinite(z).all()
    assert (tmp_path / "view" / "index.html").stat().st_size > 10_000
    assert len(list((tmp_path / "frames").glob("strokes.*.png"))) == len(res.frame_list())
    assert (tmp_path / "frames" / "strokes_preview.gif").is_file()

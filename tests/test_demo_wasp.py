"""``vdbflow demo --character wasp`` (issue 12.4): the glTF wasp through the whole pipeline, quick settings."""

from __future__ import annotations

import json

import numpy as np

from vdbflow.cli import main


def test_wasp_demo_contrails_follow_the_wing_tips(tmp_path, capsys):
    out = tmp_path / "wasp"
    rc = main(
        [
            "demo",
            "--character",
            "wasp",
            "--out",
            str(out),
            "--frames",
            "12",
            "--substeps",
            "2",
            "--size",
            "320x180",
            "--quiet",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["character"] == "wasp" and s["clip"] == "WaspArmature|Wasp_Flying"
    assert s["repaired_vertices"] == 6 and s["cache_files"] == 24
    assert (out / "wasp.usdc").is_file() and (out / "cache" / "motion.usda").is_file()
    pngs = sorted((out / "frames").glob("strokes.*.png"))
    assert len(pngs) == s["frames_rendered"] == s["metrics"]["frames"] >= 2
    m = s["metrics"]
    assert set(m["strokes"]) == {"contrail_L", "contrail_R"}
    # emitted from the wing tips (its key's strokes carry Emission("start")), the key frame is the drawing
    assert m["emitted"] == ["contrail_L", "contrail_R"]
    assert all(st["emit"] == "start" and st["key_error_px"] < 0.5 for st in m["strokes"].values())
    for st in m["strokes"].values():
        # the contrails stay near the path their wing tip flew (a fraction of the image width) ...
        assert np.isfinite(st["trail_distance_mean"]) and st["trail_distance_mean"] < 0.1
        # ... and neither vanish nor blow up
        assert 0.2 < st["arc_ratio_min"] <= 1.0 + 1e-6 <= st["arc_ratio_max"] + 1e-6 < 3.0

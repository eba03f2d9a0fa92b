"""Small things users notice (issue 12.8): GIF timing, MP4 size and colour tags, EXR colour space and
time code, ``--version`` after a subcommand, frame 1 on a dark card in the report."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest

from tests.test_cmd_advect_render import synthetic_result
from vdbflow.cli import main
from vdbflow.draw.preview import gif_durations
from vdbflow.io.result import save_result


@pytest.mark.parametrize("fps", [24.0, 25.0, 30.0, 23.976, 12.0])
def test_gif_durations_keep_the_clip_rate(fps):
    d = gif_durations(96, fps)
    assert all(x % 10 == 0 and x > 0 for x in d)  # whole centiseconds, as GIF stores them
    ends = np.cumsum(d)
    np.testing.assert_allclose(ends, 1000 * np.arange(1, 97) / fps, atol=5.0)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    d = tmp_path_factory.mktemp("out")
    save_result(d / "r.npz", synthetic_result())
    assert main(["render", str(d / "r.npz"), "--out", str(d / "gif"), "--formats", "exr,preview", "--quiet"]) == 0
    assert (
        main(
            ["render", str(d / "r.npz"), "--out", str(d / "mp4"), "--formats", "preview", "--preview", "mp4", "--quiet"]
        )
        == 0
    )
    return d


def test_gif_plays_at_the_clip_rate(rendered):
    from PIL import Image

    total = 0
    with Image.open(rendered / "gif" / "strokes_preview.gif") as im:
        n = im.n_frames
        for k in range(n):
            im.seek(k)
            total += im.info["duration"]
    assert n == 4 and total == pytest.approx(4 * 1000 / 24, abs=5)


def test_mp4_is_960_wide_and_tagged_bt709(rendered):
    import imageio_ffmpeg

    r = subprocess.run(
        [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(rendered / "mp4" / "strokes_preview.mp4")],
        capture_output=True,
        text=True,
    )
    stream = next(line for line in r.stderr.splitlines() if "Video:" in line)
    assert "yuv420p(tv, bt709" in stream, stream
    w, h = (int(x) for x in re.search(r", (\d+)x(\d+)", stream).groups())
    assert w >= 960 and w % 2 == 0 and abs(w / h - 96 / 64) < 0.02, stream


def test_exr_carries_colour_space_and_time_code(rendered):
    import OpenImageIO as oiio

    for frame in (1, 4):
        spec = oiio.ImageInput.open(str(rendered / "gif" / f"strokes.000{frame}.exr")).spec()
        # OpenImageIO releases differ in spelling: lin_rec709 / lin_rec709_scene
        assert spec.getattribute("oiio:ColorSpace") in ("lin_rec709", "lin_rec709_scene")
        tc = spec.getattribute("smpte:TimeCode")
        word = tc[0] if isinstance(tc, (tuple, list)) else tc
        assert word & 0xFF == frame  # BCD frames field: 00:00:00:0f
        assert spec.getattribute("FramesPerSecond") in ((24, 1), 24.0, "24/1")


def test_version_after_a_subcommand(capsys):
    for argv in (["--version"], ["render", "--version"], ["index", "--version"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
        assert capsys.readouterr().out.startswith("vdbflow ")


def test_report_frame_on_a_dark_card():
    from vdbflow.app import report

    frag = report.image_fragment(b"\x89PNG", "frame 1", dark=True)
    assert frag.startswith("<div class='card'>")
    assert ".card{background:#262626" in report._CSS

"""Frame outputs: PNG/EXR files read back, z-ordered SVG, contact sheet and animations."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import RenderError
from vdbflow.core.camera import Camera, CameraTrack
from vdbflow import render_frames
from vdbflow.adapters.oiio import read_image, write_image
from vdbflow.core.strokes import Stroke, StrokeStyle

W, H = 120, 60
CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=18)


def scene():
    near = Stroke(
        CAM.pixel_to_world([(10, 30), (110, 30)], [15, 15], W, H),
        degree=1,
        name="near",
        style=StrokeStyle(color=(1, 0, 0), opacity=0.5, width=6, canvas_width=W),
    )
    far = Stroke(
        CAM.pixel_to_world([(60, 5), (60, 55)], [25, 25], W, H),
        degree=1,
        name="far",
        style=StrokeStyle(color=(0, 0, 1), width=6, canvas_width=W),
    )
    return [near, far]


def clip(n=3):
    s = scene()
    return [(f + 1, f / 24.0, [x.with_points(x.points + [0.2 * f, 0, 0]) for x in s]) for f in range(n)]


def test_png_and_exr_alpha_conventions(tmp_path):
    out = render_frames(clip(1), CAM, tmp_path, formats=["png", "exr"], width=W, height=H)
    (png,) = out["png"]
    (exr,) = out["exr"]
    assert png.endswith("strokes.0001.png") and exr.endswith("strokes.0001.exr")
    import imageio.v3 as iio

    raw = iio.imread(png)
    assert raw.shape == (H, W, 4) and raw.dtype == np.uint8
    # the PNG file holds straight alpha: half-transparent red over nothing stays pure red
    np.testing.assert_array_equal(raw[30, 30], [255, 0, 0, 128])
    # over opaque blue: red 0.5 + blue * 0.5
    np.testing.assert_allclose(raw[30, 60], [128, 0, 128, 255], atol=1)
    # read_image hands back associated (premultiplied) alpha for every format
    p, names = read_image(png)
    assert names == ["R", "G", "B", "A"]
    np.testing.assert_allclose(p[30, 30], [0.5, 0, 0, 0.5], atol=1 / 255)
    e, names = read_image(exr)
    assert names == ["R", "G", "B", "A"]
    import OpenImageIO as oiio

    for path, cs in ((png, "srgb"), (exr, "lin_rec709")):
        inp = oiio.ImageInput.open(path)
        # OpenImageIO releases differ in spelling: sRGB / srgb_rec709_scene, lin_rec709 / lin_rec709_scene
        assert inp.spec().getattribute("oiio:ColorSpace").lower().startswith(cs)
        inp.close()
    np.testing.assert_allclose(e[30, 30], [0.5, 0, 0, 0.5], atol=1e-3)  # premultiplied
    lin = ((0.5 + 0.055) / 1.055) ** 2.4  # EXR is linear: sRGB 0.5 -> 0.214
    np.testing.assert_allclose(e[30, 60], [lin, 0, lin, 1], atol=1e-3)
    assert e[0, 0, 3] == 0


def test_svg_frames_are_z_ordered(tmp_path):
    from svgelements import SVG, Path

    out = render_frames(clip(2), CAM, tmp_path, formats=["svg"], width=W, height=H)
    assert len(out["svg"]) == 2
    svg = SVG.parse(out["svg"][0])
    paths = [e for e in svg.elements() if isinstance(e, Path)]
    assert [e.values["data-stroke"] for e in paths] == ["far", "near"]
    assert float(paths[0].values["data-depth"]) > float(paths[1].values["data-depth"])
    assert paths[1].values["stroke"] == "#ff0000" and float(paths[1].values["stroke-opacity"]) == 0.5
    bb = paths[1].bbox()
    assert bb[0] == pytest.approx(10, abs=0.01) and bb[2] == pytest.approx(110, abs=0.01)


def test_preview_contact_sheet_and_gif(tmp_path):
    import imageio.v3 as iio

    out = render_frames(clip(4), CAM, tmp_path, formats=["preview"], width=W, height=H, fps=12)
    sheet, gif = out["preview"]
    s, _ = read_image(sheet)
    assert s.shape[0] > H and s.shape[1] > W  # 4 tiles
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == 4 and frames.shape[1:3] == (H, W)
    # the red stroke moves right from frame to frame
    red = [np.nonzero((f[30, :, 0] > 130) & (f[30, :, 1] < 50))[0].min() for f in frames]
    assert red == sorted(red) and red[-1] > red[0]


# imageio-ffmpeg's frame reader leaves its pipe to the garbage collector
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_mp4_animation(tmp_path):
    import imageio_ffmpeg

    from vdbflow.draw.preview import write_animation

    frames = [np.zeros((31, 41, 4), np.float32) for _ in range(5)]
    for i, f in enumerate(frames):
        f[:, i * 4 : i * 4 + 4] = [1, 0, 0, 1]
    write_animation(frames, tmp_path / "p.mp4", fps=10)
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "p.mp4"))
    try:
        meta = next(reader)
        # at least 960 px wide: 41 px enlarged 24 times (984 x 744, already even)
        assert meta["size"] == (984, 744)
        got = [np.frombuffer(f, np.uint8).reshape(744, 984, 3) for f in reader]
        assert len(got) == 5
        # the red bar sits where it was drawn (H.264 is lossy: loose thresholds)
        c = lambda y, x: (y * 24 + 12, x * 24 + 12)  # noqa: E731  (source pixel -> enlarged centre)
        assert got[3][c(15, 13)][0] > 180 and got[3][c(15, 13)][1] < 80 and 40 < got[3][c(15, 30)][1] < 90
    finally:
        reader.close()


def test_camera_track_moves_frames(tmp_path):
    moved = Camera.look_at((2, 0, 20), (2, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=18)
    track = CameraTrack([0.0, 2 / 24.0], (CAM, moved))
    out = render_frames(clip(3), track, tmp_path, formats=["png"], width=W, height=H)
    a, _ = read_image(out["png"][0])
    c, _ = read_image(out["png"][2])
    # the camera moves right faster (2 units) than the strokes (0.4): they drift left in the image
    col = lambda im: np.nonzero(im[5, :, 2] > 0.9)[0].mean()  # noqa: E731
    shift = (2 - 0.4) / (25 * 36 / 50) * W  # pixels, at the blue stroke's depth
    assert col(a) - col(c) == pytest.approx(shift, abs=1.0)


def test_bad_requests(tmp_path):
    with pytest.raises(RenderError, match="unknown output formats"):
        render_frames(clip(1), CAM, tmp_path, formats=["jpg2"], width=W, height=H)
    with pytest.raises(RenderError, match="no frames"):
        render_frames([], CAM, tmp_path, formats=["png"])
    with pytest.raises(RenderError, match="does not exist"):
        write_image(tmp_path / "nope" / "x.png", np.zeros((2, 2, 4)))
    with pytest.raises(RenderError, match="no such image"):
        read_image(tmp_path / "missing.exr")

"""Frame outputs: PNG/EXR files read back, z-ordered SVG, contact sheet and animations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vdbflow import RenderError
from vdbflow.core.camera import Camera, CameraTrack
from vdbflow import render_frames
from vdbflow.adapters.oiio import read_image, write_image
from vdbflow.core.strokes import Stroke, StrokeStyle
from tests.test_view import browser  # noqa: F401  (the headless Chromium fixture)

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


def _oiio_own(path, px, fmt):
    """``px`` written by OpenImageIO's own conversion (float pixels handed to it as they are)."""
    import OpenImageIO as oiio

    h, w, c = px.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = ("R", "G", "B", "A")
    spec.alpha_channel = 3
    if str(path).endswith(".exr"):
        spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(px, np.float32))
    out.close()


def _stored(path):
    """The values a file stores (straight alpha for a PNG), in the file's own type."""
    import OpenImageIO as oiio

    cfg = oiio.ImageSpec()
    cfg.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), cfg)
    px = inp.read_image(inp.spec().format)
    inp.close()
    return np.asarray(px)


@pytest.mark.parametrize("covered", [0.02, 1.0])
def test_written_values_are_openimageio_s_own(tmp_path, covered):
    """write_image converts premultiplied float pixels to straight 8-bit PNG values, and the
    renderer's EXR pixels to half floats, itself (for only the pixels that are not empty): the
    files store what OpenImageIO's own conversion stores, value for value, for a mostly empty
    frame and for a full one (a plate), including alpha 0 with colour, tiny alpha and values
    out of range."""
    import OpenImageIO as oiio

    from vdbflow.draw.render import srgb_to_linear

    rng = np.random.default_rng(7)
    h, w = 64, 96
    a = rng.random((h, w, 1)).astype(np.float32)
    a[rng.random((h, w, 1)) > covered] = 0
    a[0, :8] = [[1e-6], [1 / 510], [0.5 / 255], [1.0], [0.0], [0.0], [1.0], [2e-3]]
    px = np.concatenate([rng.random((h, w, 3)).astype(np.float32) * a, a], axis=-1)
    px[0, 4, :3] = [0.25, 0.0, 0.5]  # colour over alpha 0 (additive)
    px[0, 5, :3] = [-0.2, 1.7, 0.0]  # out of range
    px[0, 6, :3] = [1.3, -0.01, 0.999]
    px[1, :3, 3] = np.float32([2.5, 0.49999997, 7.5]) / np.float32(255)  # exact ties, and a near one
    px[1, :3, :3] = 0
    write_image(tmp_path / "ours.png", px)
    _oiio_own(tmp_path / "theirs.png", px, oiio.UINT8)
    ours, theirs = _stored(tmp_path / "ours.png"), _stored(tmp_path / "theirs.png")
    assert ours.dtype == np.uint8 and np.count_nonzero(ours) > 0
    # 255 x in float32 of the straight values: OpenImageIO 3.2 rounds an exact tie (k + 0.5) to even
    # in its vectorised conversion, 3.0 (and write_image) up; everything else is the same value
    with np.errstate(divide="ignore", invalid="ignore"):
        a = px[..., 3:4]
        straight = np.concatenate([np.where(a > 0, px[..., :3] / a, px[..., :3]), a], axis=-1)
    p = straight * np.float32(255)
    tie = (p == np.floor(p) + 0.5) & (p > 0) & (p < 255)
    assert tie.sum() >= 4
    np.testing.assert_array_equal(ours[~tie], theirs[~tie])
    assert np.all(ours[tie] == np.floor(p[tie]) + 1)
    assert np.all((theirs[tie] == ours[tie]) | (theirs[tie] == ours[tie] - 1))
    # the EXR path: srgb_to_linear straight to half floats against OpenImageIO's float -> half
    write_image(tmp_path / "ours.exr", srgb_to_linear(px, np.float16))
    _oiio_own(tmp_path / "theirs.exr", srgb_to_linear(px), oiio.HALF)
    ours, theirs = _stored(tmp_path / "ours.exr"), _stored(tmp_path / "theirs.exr")
    assert ours.dtype == np.float16
    np.testing.assert_array_equal(ours.view(np.uint16), theirs.view(np.uint16))


def test_a_cropped_exr_stores_the_strokes_box_and_reads_back_whole(tmp_path):
    """crop=True: the EXR's data window is the bounding box of the non-empty pixels, its display
    window the whole frame; read_image gives back the whole frame, the same values as an uncropped
    file. An empty frame stores one zero pixel."""
    import OpenImageIO as oiio

    px = np.zeros((40, 70, 4), np.float16)
    px[7, 12] = [0.5, 0, 0, 0.5]
    px[30, 55, 2] = np.float16(-0.0)  # bits set: a value, although it compares equal to 0
    px[19, 33] = [0.1, 0.2, 0.3, 1.0]
    write_image(tmp_path / "crop.exr", px, crop=True)
    write_image(tmp_path / "full.exr", px)
    spec = oiio.ImageInput.open(str(tmp_path / "crop.exr")).spec()
    assert (spec.x, spec.y, spec.width, spec.height) == (12, 7, 55 - 12 + 1, 30 - 7 + 1)
    assert (spec.full_x, spec.full_y, spec.full_width, spec.full_height) == (0, 0, 70, 40)
    a, names = read_image(tmp_path / "crop.exr")
    b, _ = read_image(tmp_path / "full.exr")
    assert names == ["R", "G", "B", "A"] and a.shape == (40, 70, 4)
    np.testing.assert_array_equal(a, b)
    assert a[19, 33, 2] == np.float32(np.float16(0.3))
    write_image(tmp_path / "empty.exr", np.zeros((40, 70, 4), np.float16), crop=True)
    spec = oiio.ImageInput.open(str(tmp_path / "empty.exr")).spec()
    assert (spec.width, spec.height, spec.full_width, spec.full_height) == (1, 1, 70, 40)
    e, _ = read_image(tmp_path / "empty.exr")
    assert e.shape == (40, 70, 4) and not e.any()
    # crop is for EXR only: a PNG keeps every pixel
    write_image(tmp_path / "p.png", px.astype(np.float32), crop=True)
    assert oiio.ImageInput.open(str(tmp_path / "p.png")).spec().width == 70


def _spec_and_pixels(path):
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    s = inp.spec()
    px = inp.read_image()
    inp.close()
    return (s.x, s.y, s.width, s.height, s.full_width, s.full_height, s.format), px


def test_a_window_of_a_frame_writes_the_whole_frame_s_file(tmp_path):
    """window=(x, y, W, H): the pixels are that part of a frame that is zero elsewhere; each file
    (8-bit PNG, 16-bit PNG, cropped and whole EXR, float TIFF) is the one the whole frame gives."""
    rng = np.random.default_rng(5)
    frame = np.zeros((40, 70, 4), np.float32)
    part = rng.random((9, 23, 4)).astype(np.float32)
    part[..., :3] *= part[..., 3:4]  # premultiplied
    part[0, :] = 0  # the box may be larger than what is drawn
    frame[11:20, 30:53] = part
    cases = [("a.png", {}), ("b.png", {"dtype": "uint16"}), ("c.exr", {"crop": True}), ("d.exr", {}), ("e.tif", {})]
    for name, kw in cases:
        whole, windowed = tmp_path / f"whole_{name}", tmp_path / f"part_{name}"
        write_image(whole, frame, **kw)
        write_image(windowed, part, window=(30, 11, 70, 40), **kw)
        if name.endswith(".png"):
            assert whole.read_bytes() == windowed.read_bytes(), name
        sa, pa = _spec_and_pixels(whole)
        sb, pb = _spec_and_pixels(windowed)
        assert sa == sb, name
        np.testing.assert_array_equal(pa, pb)
    sc, _ = _spec_and_pixels(tmp_path / "part_c.exr")
    assert sc[:4] == (30, 12, 23, 8)  # the data window: the part's non-zero pixels, in the frame
    # nothing drawn: an empty part gives an empty frame
    write_image(tmp_path / "none.png", np.zeros((0, 0, 4), np.float32), window=(0, 0, 70, 40))
    write_image(tmp_path / "none.exr", np.zeros((0, 0, 4), np.float16), window=(0, 0, 70, 40), crop=True)
    for f in ("none.png", "none.exr"):
        e, _ = read_image(tmp_path / f)
        assert e.shape == (40, 70, 4) and not e.any()
    with pytest.raises(RenderError, match="not inside a 70 x 40 image"):
        write_image(tmp_path / "bad.png", part, window=(60, 11, 70, 40))


def test_a_png_s_compression_level_changes_its_bytes_not_its_pixels(tmp_path):
    """png_level (--watch writes level 1): another zlib stream, the same pixels, in 8 and 16 bits."""
    frames = render_frames(clip(2), CAM, tmp_path / "default", formats=["png"], width=W, height=H)["png"]
    fast = render_frames(clip(2), CAM, tmp_path / "fast", formats=["png"], width=W, height=H, png_level=1)["png"]
    for a, b in zip(frames, fast):
        pa, pb = read_image(a)[0], read_image(b)[0]
        assert pa[..., 3].any()
        np.testing.assert_array_equal(pa, pb)
        assert Path(a).read_bytes() != Path(b).read_bytes()  # another zlib stream
    px = np.random.default_rng(3).random((H, W, 3)).astype(np.float32)
    for dtype, size in (("uint8", 1), ("uint16", 2)):
        write_image(tmp_path / "six.png", px, dtype=dtype)
        write_image(tmp_path / "stored.png", px, dtype=dtype, png_level=0)  # zlib's stored blocks
        np.testing.assert_array_equal(read_image(tmp_path / "stored.png")[0], read_image(tmp_path / "six.png")[0])
        assert (tmp_path / "stored.png").stat().st_size > W * H * 3 * size
    with pytest.raises(RenderError, match="compression level must be 0-9, got 12"):
        write_image(tmp_path / "bad.png", np.zeros((4, 4, 4), np.float32), png_level=12)
    assert not (tmp_path / "bad.png").exists()


def test_the_fast_png_writer_writes_the_same_pixels(tmp_path):
    """png_writer="fast" (--watch's frames, vdbflow.io.png): another file, the same pixels."""
    frames = render_frames(clip(3), CAM, tmp_path / "default", formats=["png"], width=W, height=H)["png"]
    fast = render_frames(clip(3), CAM, tmp_path / "fast", formats=["png"], width=W, height=H, png_writer="fast")
    assert [Path(p).name for p in fast["png"]] == [Path(p).name for p in frames]
    for a, b in zip(frames, fast["png"]):
        pa, pb = read_image(a)[0], read_image(b)[0]
        assert pa[..., 3].any()
        np.testing.assert_array_equal(pa, pb)
    for bad in (dict(png_writer="pil"), dict(png_writer="fast", png_level=1)):
        with pytest.raises(RenderError, match="png_writer must be 'oiio' or 'fast'"):
            render_frames(clip(1), CAM, tmp_path / "bad", formats=["png"], width=W, height=H, **bad)


@pytest.mark.parametrize("png_writer", ["fast", "oiio"])
def test_a_frame_that_fails_half_drawn_leaves_no_pixel_to_the_next(tmp_path, monkeypatch, png_writer):
    """The kept canvas (app.render._canvas) is cleared when a frame raises inside rasterize: the next
    frame drawn in this thread is a fresh raster's (a --watch session goes on after a failed run)."""
    import vdbflow.app.render as render_app

    real, drawn = render_app.rasterize, []

    def half_drawn(items, *a, **k):
        real(items, *a, **k)  # its pixels in the canvas, then an error (a path skia refused)
        raise RenderError("skia refused a path")

    def kept(items, *a, **k):
        drawn.append(items)
        return real(items, *a, **k)

    kw = dict(formats=["png"], width=W, height=H, png_writer=png_writer)
    first, second = clip(2)
    monkeypatch.setattr(render_app, "rasterize", half_drawn)
    with pytest.raises(RenderError, match="skia refused"):
        render_frames([first], CAM, tmp_path / "a", **kw)
    monkeypatch.setattr(render_app, "rasterize", kept)
    (p,) = render_frames([second], CAM, tmp_path / "b", **kw)["png"]
    (items,) = drawn
    fresh = real(items, W, H)  # into new zeros
    write_image(tmp_path / "fresh.png", fresh, colorspace="sRGB")
    got, want = read_image(p)[0], read_image(tmp_path / "fresh.png")[0]
    assert want[..., 3].any()
    np.testing.assert_array_equal(got, want)
    assert not render_app._canvas(W, H).any()


def test_drawn_box_holds_everything_rasterize_draws():
    import dataclasses

    from vdbflow.draw.render import display_list, drawn_box, rasterize

    rng = np.random.default_rng(8)
    tight = 0
    for trial in range(24):
        lo, hi = ([-30, -20], [W + 30, H + 20]) if trial % 2 else ([20, 15], [W - 20, H - 15])
        pts = CAM.pixel_to_world(rng.uniform(lo, hi, (4, 2)), rng.uniform(12, 30, 4), W, H)
        style = StrokeStyle(color=(1, 0.5, 0.2), width=float(rng.uniform(0.5, 14)), canvas_width=W)
        if trial % 3 == 2:  # a width along the stroke: 2.5x its mean at one end
            style = dataclasses.replace(style, profile=((0, 0.2, 1), (1, 3.0, 0.5)))
        items = display_list([Stroke(pts, degree=3, style=style)], CAM, W, H)
        img = rasterize(items, W, H)
        x, y, bw, bh = drawn_box(items, W, H)
        assert 0 <= x and 0 <= y and x + bw <= W and y + bh <= H
        outside = img.copy()
        outside[y : y + bh, x : x + bw] = 0
        assert not outside.any(), trial
        pts_px = np.concatenate([p for it in items for p in it.polylines])
        if np.all((pts_px >= 0) & (pts_px <= [W, H])):  # a stroke inside the frame: its box is a tight one
            rows, cols = np.nonzero(img[..., 3])
            slack = 0.5 * max([items[0].width_px] + [float(np.max(w)) for w in items[0].widths or ()]) + 4
            assert x >= cols.min() - slack and x + bw <= cols.max() + 1 + slack
            assert y >= rows.min() - slack and y + bh <= rows.max() + 1 + slack
            tight += 1
    assert tight >= 2
    assert drawn_box([], W, H) == (0, 0, 0, 0)


def test_read_image_places_a_data_window_in_the_display_window(tmp_path):
    """A data window offset from the display window, and partly outside it (as an EXR from a
    compositor can have): read_image returns the display window with the data in place."""
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(6, 4, 1, oiio.FLOAT)
    spec.x, spec.y = 7, -2  # rows -2..1, columns 7..12 of a 10 x 5 frame
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, 10, 5
    spec.channelnames = ("Y",)
    data = np.arange(24, dtype=np.float32).reshape(4, 6, 1) + 1
    out = oiio.ImageOutput.create(str(tmp_path / "w.exr"))
    assert out.open(str(tmp_path / "w.exr"), spec) and out.write_image(data)
    out.close()
    got, _ = read_image(tmp_path / "w.exr")
    want = np.zeros((5, 10, 1), np.float32)
    want[0:2, 7:10] = data[2:4, 0:3]
    np.testing.assert_array_equal(got, want)


def test_srgb_to_linear_converts_the_covered_pixels_only():
    """The sparse conversion gives the formula's values everywhere: covered pixels converted,
    empty ones 0, alpha kept."""
    from vdbflow.draw.render import srgb_to_linear

    rng = np.random.default_rng(3)
    px = rng.random((40, 50, 4)).astype(np.float32)
    px[..., 3][rng.random((40, 50)) < 0.7] = 0
    px[..., :3] *= px[..., 3:4]
    a = px[..., 3:4]
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.clip(np.where(a > 0, px[..., :3] / a, 0.0), 0.0, None)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    want = np.concatenate([lin * a, a], axis=-1).astype(np.float32)
    got = srgb_to_linear(px)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(srgb_to_linear(px, np.float16), want.astype(np.float16))
    # negative and NaN alpha are kept, with no colour (a compositor's input can hold them)
    px[0, 0] = [0.3, 0.3, 0.3, -0.25]
    px[0, 1] = [0.3, 0.3, 0.3, np.nan]
    got = srgb_to_linear(px)
    assert got[0, 0].tolist() == [0, 0, 0, -0.25]
    assert got[0, 1, :3].tolist() == [0, 0, 0] and np.isnan(got[0, 1, 3])
    np.testing.assert_array_equal(got[1:], want[1:])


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


def _skia_svg(text: str, width: int = W, height: int = H) -> np.ndarray:
    """An SVG document drawn by skia's own SVG renderer: premultiplied RGBA (H, W, 4) in 0..1."""
    import skia

    dom = skia.SVGDOM.MakeFromStream(skia.MemoryStream(text.encode()))
    surface = skia.Surface(width, height)
    with surface as canvas:
        dom.render(canvas)
    snap = surface.makeImageSnapshot()
    return snap.toarray(colorType=skia.kRGBA_8888_ColorType, alphaType=skia.kPremul_AlphaType) / 255.0


def test_svg_frames_draw_width_and_opacity_along_a_stroke():
    from vdbflow.draw.render import render_frame
    from vdbflow.draw.svg_out import svg_text

    # a bent stroke, 8 px wide and opaque at its start, 2 px and a quarter opaque at its end
    st = StrokeStyle(color=(0, 1, 0), width=8, canvas_width=W, profile=[(0, 1, 1), (1, 0.25, 0.25)])
    s = Stroke(CAM.pixel_to_world([(10, 50), (60, 10), (110, 40)], [20, 20, 20], W, H), degree=2, style=st, name="t")
    img, items = render_frame([s], CAM, W, H, per_span=64)
    text = svg_text(items, W, H)
    assert 'mask="url(#item0-opacity)"' in text and 'fill-rule="nonzero"' in text
    # drawn by skia's own SVG renderer (8 bits), the SVG frame is the raster frame
    a = _skia_svg(text)[..., 3]
    ref = img[..., 3]
    assert a.sum() == pytest.approx(ref.sum(), rel=0.01)
    assert np.abs(a - ref).max() < 0.2 and (np.abs(a - ref) > 0.05).mean() < 0.002
    assert a[50, 10] == pytest.approx(1.0, abs=0.01) and a[:, 108].max() == pytest.approx(0.27, abs=0.03)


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


def test_a_one_frame_gif_preview_is_written(tmp_path):
    """A render of one frame (``--frames 1:1``) writes its GIF preview: Pillow takes one duration there."""
    import imageio.v3 as iio

    from vdbflow.draw.preview import write_animation

    f = np.zeros((31, 41, 4), np.float32)
    f[:, 8:12] = [1, 0, 0, 1]
    write_animation([f], tmp_path / "p.gif", fps=24)
    got = iio.imread(tmp_path / "p.gif")
    assert got.shape[-1] in (3, 4) and got.reshape(-1, got.shape[-1])[:, 0].max() > 200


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


def test_svg_frames_draw_colour_along_a_stroke():
    from vdbflow.draw.render import render_frame
    from vdbflow.draw.svg_out import svg_text

    # a bent stroke red -> blue, its opacity 1 -> 0.5: the SVG frame is the raster frame
    st = StrokeStyle(
        width=8, canvas_width=W, profile=[(0, 1, 1), (1, 0.5, 0.5)], color_profile=[(0, 1, 0, 0), (1, 0, 0, 1)]
    )
    s = Stroke(CAM.pixel_to_world([(10, 50), (60, 10), (110, 40)], [20, 20, 20], W, H), degree=2, style=st, name="c")
    img, items = render_frame([s], CAM, W, H, per_span=64)
    text = svg_text(items, W, H)
    assert 'mask="url(#item0-shape)"' in text and 'mask="url(#item0-opacity)"' in text
    got = _skia_svg(text)
    assert got[..., 3].sum() == pytest.approx(img[..., 3].sum(), rel=0.01)
    off = np.abs(got - img).max(axis=2)
    assert (off > 0.05).mean() < 0.003  # (anti-aliased edges only)
    inside = (img[..., 3] > 0.4) & (got[..., 3] > 0.4)
    hue = np.abs(got[inside, :3] / got[inside, 3:] - img[inside, :3] / img[inside, 3:])
    assert hue.max() < 0.03  # the colours (8 bits, a mean per segment)
    start, end = img[50, 10], img[40, 110]  # red at the start, blue at the end
    assert start[0] / start[3] > 0.95 and end[2] / end[3] > 0.95 and start[2] / start[3] < 0.01 > end[0] / end[3]


@pytest.mark.browser
def test_svg_frames_with_colour_along_a_stroke_in_chromium(browser):  # noqa: F811 (the fixture)
    from tests.test_view import browser_raster
    from vdbflow.draw.render import render_frame
    from vdbflow.draw.svg_out import svg_text

    # a bent stroke red -> yellow -> blue, tapering and fading: a browser draws the SVG frame as the raster
    st = StrokeStyle(
        width=14,
        canvas_width=W,
        profile=[(0, 1, 1), (1, 0.3, 0.4)],
        color_profile=[(0, 1, 0, 0), (0.5, 1, 1, 0), (1, 0, 0, 1)],
    )
    s = Stroke(CAM.pixel_to_world([(10, 50), (60, 5), (110, 40)], [20, 20, 20], W, H), degree=2, style=st, name="c")
    img, items = render_frame([s], CAM, W, H, per_span=64)
    page = browser_raster(browser, svg_text(items, W, H).encode(), W, H)
    assert page[..., 3].sum() == pytest.approx(img[..., 3].sum(), rel=0.01)
    drawn = (page[..., 3] > 0) | (img[..., 3] > 0)
    assert (np.abs(page - img).max(axis=2)[drawn] > 32 / 255).mean() <= 0.01
    solid = (page[..., 3] > 0.5) & (img[..., 3] > 0.5)
    hue = np.abs(page[solid, :3] / page[solid, 3:] - img[solid, :3] / img[solid, 3:])
    assert solid.sum() > 100 and hue.max() < 0.05


@pytest.mark.parametrize("colors", [True, False])
def test_svg_frames_draw_a_one_point_piece_as_the_raster_does(colors):
    from vdbflow.draw.render import rasterize
    from vdbflow.draw.svg_out import svg_text

    from tests.test_render import _with_a_dot

    item = _with_a_dot(colors)
    img, got = rasterize([item], 200, 100), _skia_svg(svg_text([item], 200, 100), 200, 100)
    dot = (slice(40, 61), slice(140, 161))
    assert got[dot][..., 3].sum() == pytest.approx(img[dot][..., 3].sum(), rel=0.03)
    assert got[50, 150, 3] == pytest.approx(0.75, abs=2 / 255)
    if colors:
        assert got[50, 150, 1] / got[50, 150, 3] == pytest.approx(1, abs=2 / 255) and got[50, 150, 0] == 0


def test_only_the_fast_writer_s_renders_keep_the_canvas(tmp_path):
    """The kept canvas (16 bytes a pixel) outlives render_frames only for --watch's fast writer."""
    import vdbflow.app.render as render_app

    render_frames(clip(1), CAM, tmp_path / "fast", formats=["png"], width=W, height=H, png_writer="fast")
    assert render_app._CANVASES.canvas.shape == (H, W, 4)
    render_frames(clip(1), CAM, tmp_path / "oiio", formats=["png", "exr"], width=W, height=H)
    assert render_app._CANVASES.canvas is None

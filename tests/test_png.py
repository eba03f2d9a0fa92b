"""The fast PNG writer (vdbflow.io.png): OpenImageIO's pixels, value for value, in a valid sRGB PNG."""

from __future__ import annotations

import os
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from vdbflow import RenderError
from vdbflow.adapters.oiio import read_image, write_image
from vdbflow.io import png


def _premultiplied(rng, h, w):
    a = rng.random((h, w, 1)).astype(np.float32)
    a[rng.random((h, w)) < 0.5] = 0.0  # mostly empty, as a frame of strokes
    px = np.concatenate([rng.random((h, w, 3)).astype(np.float32) * a, a], axis=2)
    px[0, 0] = [0.3, 0.2, 0.1, 0.0]  # colour without alpha: kept as it is
    px[0, 1] = [0.9, 0.5, 0.2, 0.25]  # colour above alpha: clamped to 255
    px[0, 2] = [-0.0, 0.0, -0.0, 0.0]
    px[0, 3] = [-0.2, 0.1, 0.0, 0.5]  # negative: 0
    px[0, 4] = np.float32([0.5, 1.5, 2.5, 255.0]) / np.float32(255)  # ties of 255 x
    px[1, :4, 3] = [1e-30, 1e-8, 1.0, 1.5]
    return px


def _png_chunks(path) -> list[tuple[bytes, bytes]]:
    """A PNG file's chunks, ``[(type, data), ...]``, in order."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, i = [], 8
    while i + 8 <= len(data):
        (n,) = struct.unpack(">I", data[i : i + 4])
        out.append((data[i + 4 : i + 8], data[i + 8 : i + 8 + n]))
        i += 12 + n
    return out


def _png_pixels(path):
    import imageio.v3 as iio

    return iio.imread(path)  # the file's 8-bit values, straight alpha


@pytest.mark.parametrize("window", [None, (5, 3, 40, 30), (0, 0, 12, 9)])
def test_the_pixels_are_write_image_s(tmp_path, window):
    rng = np.random.default_rng(11)
    part = _premultiplied(rng, 9, 12)
    win = (0, 0, 12, 9) if window is None else window
    write_image(tmp_path / "oiio.png", part, colorspace="sRGB", window=win)
    png.write_png_frame(tmp_path / "fast.png", part, win)
    a, b = _png_pixels(tmp_path / "oiio.png"), _png_pixels(tmp_path / "fast.png")
    assert a.shape == (win[3], win[2], 4) and a[..., 3].any()
    np.testing.assert_array_equal(a, b)
    # OpenImageIO reads it back as its own file: the same premultiplied floats, tagged sRGB
    pa, pb = read_image(tmp_path / "oiio.png")[0], read_image(tmp_path / "fast.png")[0]
    np.testing.assert_array_equal(pa, pb)


def test_a_file_of_the_whole_frame_with_the_srgb_chunks(tmp_path):
    part = np.zeros((2, 3, 4), np.float32)
    part[1, 2] = [0.5, 0.25, 0.0, 0.5]
    png.write_png_frame(tmp_path / "f.png", part, (10, 20, 64, 48))
    chunks = _png_chunks(tmp_path / "f.png")
    assert [k for k, _ in chunks] == [b"IHDR", b"sRGB", b"gAMA", b"cHRM", b"tEXt", b"IDAT", b"IEND"]
    assert chunks[0][1][:8] == (64).to_bytes(4, "big") + (48).to_bytes(4, "big")
    px = _png_pixels(tmp_path / "f.png")
    assert px.shape == (48, 64, 4)
    assert px[21, 12].tolist() == [255, 128, 0, 128] and np.count_nonzero(px) == 3
    oiio = pytest.importorskip("OpenImageIO")
    inp = oiio.ImageInput.open(str(tmp_path / "f.png"))
    try:
        assert inp.spec().getattribute("oiio:ColorSpace") in ("sRGB", "srgb_rec709_scene")
    finally:
        inp.close()
    # nothing drawn: an empty frame
    png.write_png_frame(tmp_path / "none.png", np.zeros((0, 0, 4), np.float32), (0, 0, 7, 5))
    assert _png_pixels(tmp_path / "none.png").shape == (5, 7, 4) and not _png_pixels(tmp_path / "none.png").any()


def test_bad_parts_are_refused_naming_the_file(tmp_path):
    with pytest.raises(RenderError, match=r"bad\.png: a 3 x 2 part at \(62, 0\) is not inside a 64 x 48 frame"):
        png.write_png_frame(tmp_path / "bad.png", np.zeros((2, 3, 4), np.float32), (62, 0, 64, 48))
    with pytest.raises(RenderError, match=r"bad\.png: .*shape \(H, W, 4\), got \(2, 3, 3\)"):
        png.write_png_frame(tmp_path / "bad.png", np.zeros((2, 3, 3), np.float32), (0, 0, 64, 48))
    with pytest.raises(RenderError, match=r"bad\.png: a 0 x 48 frame is empty"):
        png.write_png_frame(tmp_path / "bad.png", np.zeros((0, 0, 4), np.float32), (0, 0, 0, 48))
    assert not list(tmp_path.iterdir())  # nothing left behind


def test_zlib_where_isal_is_missing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "isal", None)  # import isal fails
    monkeypatch.setattr(png, "_COMPRESS", [])
    part = _premultiplied(np.random.default_rng(2), 6, 8)
    png.write_png_frame(tmp_path / "z.png", part, (1, 1, 10, 8))
    write_image(tmp_path / "o.png", part, colorspace="sRGB", window=(1, 1, 10, 8))
    np.testing.assert_array_equal(_png_pixels(tmp_path / "z.png"), _png_pixels(tmp_path / "o.png"))
    import zlib

    assert png._COMPRESS[0](b"abc") == zlib.compress(b"abc", 1)


def test_clear_zeroes_the_part_as_it_is_read(tmp_path):
    canvas = np.zeros((30, 40, 4), np.float32)
    part = canvas[3:12, 5:17]
    part[...] = _premultiplied(np.random.default_rng(4), 9, 12)
    want = part.copy()
    png.write_png_frame(tmp_path / "kept.png", want, (5, 3, 40, 30))
    png.write_png_frame(tmp_path / "cleared.png", part, (5, 3, 40, 30), clear=True)
    np.testing.assert_array_equal(_png_pixels(tmp_path / "kept.png"), _png_pixels(tmp_path / "cleared.png"))
    assert want.any() and not canvas.any() and not np.signbit(canvas).any()  # every bit zero, -0.0 too
    with pytest.raises(RenderError, match="clear=True needs the part as writable float32"):
        png.write_png_frame(tmp_path / "bad.png", want.astype(np.float64), (5, 3, 40, 30), clear=True)


def test_a_frame_is_written_under_a_hidden_name_with_the_umask_s_mode(tmp_path, monkeypatch):
    renamed = []
    real = os.replace

    def spy(a, b):
        renamed.append((os.path.basename(a), os.path.basename(b)))
        real(a, b)

    monkeypatch.setattr(os, "replace", spy)
    old = os.umask(0o027)
    try:
        png.write_png_frame(tmp_path / "strokes.0001.png", np.ones((2, 2, 4), np.float32), (0, 0, 4, 4))
    finally:
        os.umask(old)
    ((tmp, final),) = renamed
    assert final == "strokes.0001.png" and tmp.startswith(".strokes.0001.png.") and tmp.endswith(".tmp")
    assert [p.name for p in tmp_path.iterdir()] == ["strokes.0001.png"]
    assert (tmp_path / "strokes.0001.png").stat().st_mode & 0o777 == 0o640

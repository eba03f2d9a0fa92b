"""Adapter: image files through OpenImageIO (PNG, EXR, and whatever else OIIO reads).

This module owns writing rendered frames and reading depth images and
background plates.  Pixels are float arrays ``(H, W, C)``, row 0 at the top.

Alpha: the renderer's RGBA is *premultiplied* (associated), the convention
of EXR and of compositors such as Nuke, and EXR files are written as such.
PNG stores straight (unassociated) alpha by specification; OpenImageIO
un-premultiplies when it writes a PNG, so both files composite the same.
EXR frames are half float by default (``dtype="float"`` for 32-bit).  With
``crop=True`` an EXR stores only the bounding box of its non-empty pixels as its
data window, the whole frame as its display window (a renderer's "autocrop";
compositors read the box in place); ``read_image`` returns the display window.
``window=(x, y, W, H)`` writes a part of a frame that is zero elsewhere as that
whole frame's file, converting only the part.

Every file is written to a temporary name in the same folder and renamed.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..core.deps import require
from ..core.errors import RenderError, StrokeError
from ..core.limits import check_allocation

__all__ = ["write_image", "read_image", "read_depth_exr", "use_one_thread"]


def _oiio():
    return require("OpenImageIO", "image I/O")


def use_one_thread() -> None:
    """Run OpenImageIO's and OpenEXR's thread pools on one thread in this process: for a worker that
    is one of several on a machine (by default each pool has a thread per core)."""
    oiio = _oiio()
    oiio.attribute("threads", 1)
    oiio.attribute("exr_threads", 1)


def smpte_timecode(frame: float, fps: float) -> int:
    """SMPTE 12M time-code word (BCD hh:mm:ss:ff, non-drop) of ``frame`` (frame 0 = 00:00:00:00) at ``fps``."""
    nominal = max(1, int(round(fps)))
    n = max(0, int(math.floor(frame + 1e-9)))
    ff, s = n % nominal, n // nominal
    ss, mm, hh = s % 60, (s // 60) % 60, (s // 3600) % 24

    def bcd(v):
        return ((v // 10) << 4) | (v % 10)

    return (bcd(hh) << 24) | (bcd(mm) << 16) | (bcd(ss) << 8) | bcd(ff)


def _to_uint8(x: np.ndarray) -> np.ndarray:
    """Floats 0..1 -> 8-bit values as OpenImageIO 3.0 makes them: ``p = 255 x`` in float32, then
    ``floor(p + 0.5)`` with the sum not rounded (in float64), clamped to 0..255.  OpenImageIO 3.2
    rounds an exact tie (``p = k + 0.5``) to even in its vectorised conversion and up in the rest,
    so its files differ from these in such ties only (docs/rendering.md)."""
    p = x * np.float32(255)
    return np.clip(np.floor(p.astype(np.float64) + 0.5), 0, 255).astype(np.uint8)


def _pixel_bits(px: np.ndarray) -> np.ndarray:
    """``(H, W)`` unsigned words, not zero where any channel of the pixel has a bit set (-0.0 counts).

    A pixel's bytes as a few machine words OR-ed together (one or two passes over the frame): a
    reduction over numpy's short channel axis is many times slower."""
    h, w, c = px.shape
    size = c * px.dtype.itemsize  # bytes a pixel
    word = next(b for b in (8, 4, 2, 1) if size % b == 0)
    words = np.ascontiguousarray(px).view(np.dtype(f"u{word}")).reshape(h, w, size // word)
    acc = words[..., 0].copy()
    for k in range(1, size // word):
        acc |= words[..., k]
    return acc


def _straight_uint8(px: np.ndarray, alpha: int) -> tuple[np.ndarray, float]:
    """Premultiplied float32 pixels -> (straight (unassociated) alpha in 8 bits, the fraction of pixels
    that are not all zero).

    The same values as OpenImageIO's own conversion when it writes premultiplied float pixels to a
    PNG (colour / alpha where alpha > 0, then ``255 x`` rounded, see ``_to_uint8``), computed for
    only the pixels that are not all zero: a frame of strokes is mostly empty, and OpenImageIO's
    conversion visits every value."""
    h, w, c = px.shape
    flat = np.ascontiguousarray(px).reshape(-1, c)
    idx = np.flatnonzero(_pixel_bits(px))
    out = np.zeros((h * w, c), np.uint8)
    sel = flat[idx]
    a = sel[:, alpha : alpha + 1]
    colour = [k for k in range(c) if k != alpha]
    with np.errstate(divide="ignore", invalid="ignore"):
        sel[:, colour] = np.where(a > 0, sel[:, colour] / a, sel[:, colour])
    out[idx] = _to_uint8(sel)
    return out.reshape(h, w, c), idx.size / max(1, h * w)


def _placed(px: np.ndarray, x: int, y: int, width: int, height: int) -> np.ndarray:
    """``px`` at column ``x``, row ``y`` of a ``width x height`` array of zeros."""
    out = np.zeros((height, width, px.shape[2]), px.dtype)
    out[y : y + px.shape[0], x : x + px.shape[1]] = px
    return out


def _data_window(px: np.ndarray) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1): the bounding box of the pixels with any channel's bits not zero; None when
    every pixel is zero."""
    acc = _pixel_bits(px)
    rows = np.flatnonzero(acc.any(axis=1))
    if rows.size == 0:
        return None
    y0, y1 = int(rows[0]), int(rows[-1]) + 1
    cols = np.flatnonzero(acc[y0:y1].any(axis=0))
    return y0, y1, int(cols[0]), int(cols[-1]) + 1


def write_image(
    path,
    pixels,
    *,
    crop: bool = False,
    channels=None,
    dtype: str | None = None,
    colorspace: str | None = None,
    timecode: tuple[float, float] | None = None,
    window: tuple[int, int, int, int] | None = None,
    png_level: int | None = None,
) -> None:
    """Write pixels ``(H, W, C)`` (float, premultiplied if there is alpha) to ``path``.

    Parameters
    ----------
    path : str or path
        ``.png`` (8-bit), ``.exr`` (half, or ``dtype="float"``), ``.tif`` ...
    pixels : ndarray of shape (H, W, C)
    crop : bool
        For an EXR: store only the bounding box of the pixels that are not all zero, as the
        file's data window (its display window stays ``W x H``).  A frame of strokes is mostly
        empty, and OpenEXR's compression visits every stored scanline: about 4x faster for the
        demo's frames.  Other formats ignore it.
    channels : sequence of str or None
        Channel names (default R, G, B, A for 4 channels, Y for 1).
    dtype : {"uint8", "uint16", "half", "float"} or None
    timecode : (frame, fps) or None
        Recorded as ``smpte:TimeCode`` (the frame number as hh:mm:ss:ff at ``fps``, non-drop; EXR's
        ``timeCode``) and ``FramesPerSecond`` (EXR's ``framesPerSecond``).
    colorspace : str or None
        Recorded as ``oiio:ColorSpace`` (e.g. ``"sRGB"``, ``"lin_rec709"``);
        the pixels are written as given.
    window : (x, y, width, height) or None
        ``pixels`` are the part at column ``x``, row ``y`` of a ``width x height`` image that is
        zero everywhere else (a renderer's box around what it drew): the file is that whole
        image, the same file as for the whole array, but the conversions visit only the part.
    png_level : int or None
        For a PNG: zlib's compression level, 0-9 (None: libpng's default, 6).  The pixels are the
        same at every level; 1 writes a frame of strokes in about half the time, in a file about
        3x larger.
    """
    oiio = _oiio()
    p = os.fspath(path)
    px = np.asarray(pixels)
    if px.dtype != np.float16 or dtype not in (None, "half"):
        px = px.astype(np.float32, copy=False)  # half-float pixels go to a half-float file as they are
    if px.ndim == 2:
        px = px[..., None]
    if px.ndim != 3 or px.shape[2] < 1:
        raise RenderError(f"{p}: pixels must have shape (H, W, C), got {px.shape}")
    h, w, c = px.shape
    if window is None:
        fx, fy, fw, fh = 0, 0, w, h
    else:
        fx, fy, fw, fh = (int(v) for v in window)
        if fx < 0 or fy < 0 or fx + w > fw or fy + h > fh:
            raise RenderError(f"{p}: a {w} x {h} part at ({fx}, {fy}) is not inside a {fw} x {fh} image")
        check_allocation(fw * fh * c * 4, f"{p}: a {fw} x {fh} image")
    ext = os.path.splitext(p)[1].lower()
    if dtype is None:
        dtype = {".exr": "half", ".png": "uint8"}.get(ext, "float")
    fmt = {"uint8": oiio.UINT8, "uint16": oiio.UINT16, "half": oiio.HALF, "float": oiio.FLOAT}.get(dtype)
    if fmt is None:
        raise RenderError(f"{p}: unknown pixel type {dtype!r}")
    names = (
        list(channels)
        if channels
        else (["R", "G", "B", "A"][:c] if c in (3, 4) else ["Y"] if c == 1 else [f"C{i}" for i in range(c)])
    )
    if len(names) != c:
        raise RenderError(f"{p}: {c} channels but {len(names)} channel names")
    straight = fmt == oiio.UINT8 and "A" in names and px.dtype == np.float32
    if window is not None and not (crop and ext == ".exr") and not straight:
        px = _placed(px, fx, fy, fw, fh)  # (only the conversions below look at the part alone)
    if crop and ext == ".exr":
        box = _data_window(px)
        if box is None:  # nothing drawn: OpenEXR needs a data window of at least one pixel
            px, ox, oy = np.zeros((1, 1, c), px.dtype), 0, 0
        else:
            y0, y1, x0, x1 = box
            px, ox, oy = px[y0:y1, x0:x1], fx + x0, fy + y0
        spec = oiio.ImageSpec(px.shape[1], px.shape[0], c, fmt)
        spec.x, spec.y = ox, oy
        spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, fw, fh
    else:
        spec = oiio.ImageSpec(fw, fh, c, fmt)
    spec.channelnames = tuple(names)
    if "A" in names:
        spec.alpha_channel = names.index("A")
    if ext == ".exr":
        spec.attribute("compression", "zip")
    if straight:
        px, covered = _straight_uint8(px, names.index("A"))
        if window is not None:
            px, covered = _placed(px, fx, fy, fw, fh), covered * (w * h) / (fw * fh)
        spec.attribute("oiio:UnassociatedAlpha", 1)  # already straight: OpenImageIO writes them as they are
        if ext == ".png" and covered < 0.5:
            # rows that are mostly empty compress best unfiltered, and twice as fast as libpng's
            # adaptive choice (which suits a picture, such as a plate behind the strokes)
            spec.attribute("png:filter", 8)  # PNG_FILTER_NONE
    if ext == ".png" and png_level is not None:
        if not (isinstance(png_level, (int, np.integer)) and 0 <= png_level <= 9):
            raise RenderError(f"{p}: the PNG compression level must be 0-9, got {png_level!r}")
        spec.attribute("png:compressionLevel", int(png_level))
    if colorspace:
        spec.attribute("oiio:ColorSpace", str(colorspace))
    if timecode is not None:
        frame, fps = (float(x) for x in timecode)
        spec.attribute("smpte:TimeCode", oiio.TypeTimeCode, (smpte_timecode(frame, fps), 0))
        num, den = (int(round(fps * 1000)), 1000) if abs(fps - round(fps)) > 1e-9 else (int(round(fps)), 1)
        spec.attribute("FramesPerSecond", oiio.TypeRational, (num, den))
    d = os.path.dirname(os.path.abspath(p))
    if not os.path.isdir(d):
        raise RenderError(f"{p}: the folder {d} does not exist")
    root, e = os.path.splitext(p)
    tmp = f"{root}.tmp{os.getpid()}{e}"
    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise RenderError(f"{p}: OpenImageIO cannot write this format ({oiio.geterror()})")
    try:
        if not out.open(tmp, spec):
            raise RenderError(f"{p}: cannot open for writing ({out.geterror()})")
        ok = out.write_image(np.ascontiguousarray(px))
        out.close()
        if not ok:
            raise RenderError(f"{p}: writing failed ({out.geterror()})")
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def read_image(path, *, error=RenderError):
    """Read an image: ``(pixels (H, W, C) float32, channel names)``.

    The pixels are the file's display window (``H x W``): a data window smaller than it (an
    EXR cropped to its content) is placed in it, zero around it, and the part of a data
    window outside it is left out.  Alpha comes back associated (premultiplied) whatever the
    file stores (OpenImageIO premultiplies a PNG's straight alpha when reading)."""
    oiio = _oiio()
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise error(f"{p}: no such image file")
    inp = oiio.ImageInput.open(p)
    if inp is None:
        raise error(f"{p}: not an image OpenImageIO can read ({oiio.geterror()})")
    try:
        spec = inp.spec()
        fw, fh = spec.full_width, spec.full_height
        if fw <= 0 or fh <= 0:
            fw, fh = spec.width, spec.height
        check_allocation(spec.width * spec.height * spec.nchannels * 4, f"image {p}")
        check_allocation(fw * fh * spec.nchannels * 4, f"image {p}")
        px = inp.read_image(format=oiio.FLOAT)
        if px is None:
            raise error(f"{p}: cannot read pixels ({inp.geterror()})")
        names = list(spec.channelnames)
    finally:
        inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    dx, dy = spec.x - spec.full_x, spec.y - spec.full_y
    if (dx, dy, spec.width, spec.height) != (0, 0, fw, fh):
        full = np.zeros((fh, fw, spec.nchannels), np.float32)
        ya, yb = max(0, dy), min(fh, dy + spec.height)
        xa, xb = max(0, dx), min(fw, dx + spec.width)
        if ya < yb and xa < xb:
            full[ya:yb, xa:xb] = px[ya - dy : yb - dy, xa - dx : xb - dx]
        px = full
    return px, names


def read_depth_exr(path) -> np.ndarray:
    """A depth image ``(H, W)`` float64: channel ``Z``, ``depth``, ``Y`` or the first channel."""
    px, names = read_image(path, error=StrokeError)
    lower = [n.lower() for n in names]
    for want in ("z", "depth", "depth.z", "y", "r"):
        if want in lower:
            return px[..., lower.index(want)].astype(np.float64)
    return px[..., 0].astype(np.float64)

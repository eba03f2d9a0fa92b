"""PNG frames written directly: premultiplied float RGBA -> straight 8-bit scanlines -> one zlib stream.

This module owns :func:`write_png_frame`, the fast writer of ``vdbflow advect --watch``'s frames
(``render_frames(png_writer="fast")``).  Its pixels are those of
:func:`vdbflow.adapters.oiio.write_image`'s PNG of the same frame, value for value (straight alpha:
colour / alpha where alpha > 0, then ``floor(255 x + 0.5)`` with ``255 x`` in float32, clamped), and
its file is a valid PNG of the whole frame (8-bit RGBA, the ``sRGB`` chunk with libpng's ``gAMA`` and
``cHRM`` beside it and the ``oiio:ColorSpace`` text OpenImageIO writes).  OpenImageIO's file also has
an empty ``eXIf`` chunk and an ``oFFs(0, 0)`` chunk, which this one leaves out; the rest differs in
the compressed bytes only, and Pillow and OpenImageIO read both back alike (tests/test_png.py).
The scanlines are unfiltered (a frame of strokes is mostly empty rows, which compress best so) and
compressed by ISA-L (``isal``, a hard dependency: its level 1 is about 8x faster than zlib's level 1
on a demo frame, for files of about the same size).  zlib's level 1 is a guard for an environment
without ``isal`` (a frame about 3.6x slower to write).  Hand-written because no maintained PNG writer
lets its deflate be ISA-L's: ``benchmarks/bench_watch_frames.py`` measures it against OpenImageIO and
Pillow (docs/rendering.md).
"""

from __future__ import annotations

import os
import struct
import threading
import zlib

from ..core.jit import numba
import numpy as np

from ..core.errors import RenderError

__all__ = ["scanlines", "write_png_frame"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: the chunks OpenImageIO's (libpng's) sRGB PNG carries between IHDR and IDAT, as it writes them
_SRGB = (
    (b"sRGB", b"\x03"),
    (b"gAMA", struct.pack(">I", 45455)),
    (b"cHRM", struct.pack(">8I", 31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)),
    (b"tEXt", b"oiio:ColorSpace\x00sRGB"),
)


@numba.njit(cache=True, nogil=True)
def _u8(x):
    p = x * np.float32(255.0)  # float32, as OpenImageIO's conversion
    v = np.floor(np.float64(p) + 0.5)
    if not v >= 0.0:  # negative or NaN
        return np.uint8(0)
    if v > 255.0:
        return np.uint8(255)
    return np.uint8(v)


@numba.njit(cache=True, nogil=True)
def _fill(part, words, rows, bx, by, clear):
    h, w = part.shape[0], part.shape[1]
    for i in range(h):
        r = rows[by + i]
        for j in range(w):
            if words[i, j, 0] == 0 and words[i, j, 1] == 0:
                continue  # every bit zero: left 0 (the value such a pixel converts to, as -0.0 does)
            a = part[i, j, 3]
            o = 1 + 4 * (bx + j)
            for k in range(3):
                c = part[i, j, k]
                if a > 0.0:
                    c = c / a  # float32 / float32: float32
                r[o + k] = _u8(c)
            r[o + 3] = _u8(a)
            if clear:
                words[i, j, 0] = 0
                words[i, j, 1] = 0


def scanlines(part: np.ndarray, window: tuple[int, int, int, int], *, out=None, clear: bool = False) -> np.ndarray:
    """A PNG's unfiltered scanlines of a frame: ``(height, 1 + 4 width)`` uint8, each row its filter
    byte (0, none) and its pixels as straight-alpha 8-bit RGBA.

    Parameters
    ----------
    part : ndarray of shape (h, w, 4)
        Premultiplied RGBA (float32; another float type is converted), the part of the frame at
        column ``x``, row ``y``; the rest of the frame is zero.
    window : (x, y, width, height)
        Where the part is, and the frame's size.
    out : ndarray of shape (height, 1 + 4 width) uint8 or None
        Zeros to write the part's pixels into (only the part's are written); None: new ones.
    clear : bool
        Set each pixel of ``part`` (float32, writable) to zero once it is read: a canvas used again
        for the next frame is cleared by the same pass.
    """
    x, y, width, height = (int(v) for v in window)
    px = np.asarray(part)
    if px.dtype != np.float32:
        px = px.astype(np.float32)
    if px.ndim != 3 or px.shape[2] != 4:
        raise RenderError(f"a PNG frame's pixels must have shape (H, W, 4), got {px.shape}")
    h, w = px.shape[:2]
    if x < 0 or y < 0 or x + w > width or y + h > height:
        raise RenderError(f"a {w} x {h} part at ({x}, {y}) is not inside a {width} x {height} frame")
    rows = np.zeros((height, 1 + 4 * width), np.uint8) if out is None else out
    if rows.shape != (height, 1 + 4 * width) or rows.dtype != np.uint8:
        raise RenderError(f"scanlines of a {width} x {height} frame need ({height}, {1 + 4 * width}) uint8")
    if clear and (px is not part or not px.flags.writeable):
        raise RenderError("clear=True needs the part as writable float32 pixels")
    if h and w:
        _fill(px, px.view(np.uint64), rows, x, y, bool(clear))
    return rows


def _compressor():
    try:
        from isal import isal_zlib
    except ImportError:  # a guard (isal is a dependency): the same stream format, about 8x slower to compress
        return lambda data: zlib.compress(data, 1)
    return lambda data: isal_zlib.compress(data, 1)


_COMPRESS: list = []
_ROWS = threading.local()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


_SRGB_CHUNKS = [_chunk(k, d) for k, d in _SRGB]


def write_png_frame(path, part: np.ndarray, window: tuple[int, int, int, int], *, clear: bool = False) -> None:
    """Write a frame of premultiplied RGBA as an 8-bit sRGB PNG, straight alpha (see the module
    docstring): ``part`` at ``window = (x, y, width, height)`` of a frame that is zero elsewhere
    (:func:`scanlines`; ``clear``: ``part`` set to zero as it is read).  Written to a hidden temporary
    name beside ``path`` (``.NAME.PID.TID.tmp``) and renamed."""
    p = str(path)
    width, height = int(window[2]), int(window[3])
    if width < 1 or height < 1:
        raise RenderError(f"{p}: a {width} x {height} frame is empty")
    # this thread's scanlines of zeros, kept (4 bytes a pixel: 2 MB at 960 x 540, for the life of a
    # --watch process or a pool worker): only the part's rows are written, and cleared after
    rows = getattr(_ROWS, "rows", None)
    if rows is None or rows.shape != (height, 1 + 4 * width):
        rows = _ROWS.rows = np.zeros((height, 1 + 4 * width), np.uint8)
    try:
        scanlines(part, window, out=rows, clear=clear)  # checked before any pixel is written
    except RenderError as exc:
        raise RenderError(f"{p}: {exc}") from None
    try:
        if not _COMPRESS:
            _COMPRESS.append(_compressor())
        data = _COMPRESS[0](rows.data)
    finally:
        x, y, (h, w) = int(window[0]), int(window[1]), np.shape(part)[:2]
        rows[y : y + h, 1 + 4 * x : 1 + 4 * (x + w)] = 0
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)  # 8 bits, RGBA, deflate, no filter, no interlace
    body = [_SIGNATURE, _chunk(b"IHDR", ihdr), *_SRGB_CHUNKS, _chunk(b"IDAT", data), _chunk(b"IEND", b"")]
    # a hidden temporary name beside it (this process's and thread's, not *.png: a viewer or a glob
    # never picks up a half file), renamed over it: the file whole or not at all.  open() gives it the
    # umask's mode; core.files.replacing (mkstemp, the umask read from /proc, a chmod) cost 0.24 ms
    # CPU a 30 kB file against 0.09 ms so, a tenth of this writer's time a frame
    head, name = os.path.split(p)
    tmp = os.path.join(head, f".{name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(b"".join(body))
        os.replace(tmp, p)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise RenderError(f"{p}: cannot write ({exc.strerror or exc})") from None
        raise

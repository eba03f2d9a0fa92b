"""Previews of a clip: thumbnails, a contact sheet and an animated GIF or MP4.

This module owns turning rendered frames (premultiplied RGBA float) into
quick-look files.  Frames are composited over a flat background (dark grey by
default) before they are written.  GIFs are written by ``imageio`` (Pillow),
MP4 (H.264, yuv420p) by ``imageio-ffmpeg``'s bundled ffmpeg.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..core.deps import require
from ..core.errors import RenderError

__all__ = ["thumbnail", "contact_sheet_image", "write_animation", "over_background", "gif_durations", "Mp4Writer"]


def over_background(rgba, background=(0.25, 0.25, 0.25)) -> np.ndarray:
    """Premultiplied RGBA (H, W, 4) over a flat colour -> uint8 RGB (H, W, 3)."""
    a = np.asarray(rgba, dtype=np.float32)
    rgb = a[..., :3] + np.asarray(background, np.float32) * (1.0 - a[..., 3:4])
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def thumbnail(rgba, *, max_width: int = 320) -> np.ndarray:
    """A box-filtered reduction of a premultiplied RGBA frame (integer factor), float32."""
    a = np.asarray(rgba, dtype=np.float32)
    h, w = a.shape[:2]
    f = max(1, int(math.ceil(w / max_width)))
    hh, ww = h // f, w // f
    if hh == 0 or ww == 0:
        return a.copy()
    return a[: hh * f, : ww * f].reshape(hh, f, ww, f, a.shape[2]).mean(axis=(1, 3))


def contact_sheet_image(
    frames, *, columns: int | None = None, labels=None, background=(0.25, 0.25, 0.25), gap: int = 4
) -> np.ndarray:
    """Tile frames (premultiplied RGBA, same size) into one sheet, uint8 RGB ``(H', W', 3)``
    (written as a PNG by :func:`vdbflow.app.render.write_contact_sheet`).

    ``labels`` are kept for the caller's captions; the frame order is row-major.
    """
    frames = [np.asarray(f, np.float32) for f in frames]
    if not frames:
        raise RenderError("a contact sheet needs at least one frame")
    h, w = frames[0].shape[:2]
    if any(f.shape[:2] != (h, w) for f in frames):
        raise RenderError("contact sheet frames must all have the same size")
    n = len(frames)
    cols = columns or max(1, int(math.ceil(math.sqrt(n * h / w))))
    rows = int(math.ceil(n / cols))
    sheet = np.full((rows * (h + gap) + gap, cols * (w + gap) + gap, 3), 64, np.uint8)
    for i, f in enumerate(frames):
        r, c = divmod(i, cols)
        y, x = gap + r * (h + gap), gap + c * (w + gap)
        sheet[y : y + h, x : x + w] = over_background(f, background)
    return sheet


def gif_durations(n: int, fps: float) -> list[int]:
    """Per-frame GIF delays in milliseconds (whole centiseconds, as GIF stores them) whose running sum
    stays within 5 ms of ``k / fps``: 24 fps alternates 40 and 50 ms (4, 4, 5, ...), not a flat 40 ms
    that would play at 25 fps."""
    edges = [int(round(100.0 * k / fps)) for k in range(n + 1)]
    return [max(1, b - a) * 10 for a, b in zip(edges, edges[1:])]


#: the MP4 preview is at least this wide (smaller renders are scaled up by whole pixels)
MP4_MIN_WIDTH = 960


class Mp4Writer:
    """H.264 MP4 preview written frame by frame (no clip held in memory), tagged BT.709.

    Frames (premultiplied RGBA float, any size) are composited over ``background``, reduced by a whole
    factor to at most 1920 px wide or enlarged by a whole factor to at least :data:`MP4_MIN_WIDTH`, and
    encoded yuv420p with the BT.709 matrix, primaries and transfer (``colorspace``, ``color_primaries``,
    ``color_trc`` = bt709, limited range), so players show the colours the PNGs have.
    """

    def __init__(self, path, *, fps: float = 24.0, background=(0.25, 0.25, 0.25)):
        self.path, self.fps, self.background = os.fspath(path), float(fps), background
        root, ext = os.path.splitext(self.path)
        self.tmp = f"{root}.tmp{os.getpid()}{ext}"  # renamed to ``path`` by finish()
        self._w = None
        self.size = None

    def _open(self, w: int, h: int):
        imageio_ffmpeg = require("imageio_ffmpeg", "MP4 previews", "imageio-ffmpeg")
        self.down = max(1, w // 1920 + (w % 1920 > 0)) if w > 1920 else 1
        self.up = max(1, -(-MP4_MIN_WIDTH // w)) if w < MP4_MIN_WIDTH else 1
        ww, hh = (w // self.down) * self.up, (h // self.down) * self.up
        self.size = (ww + ww % 2, hh + hh % 2)  # H.264 / yuv420p needs even sizes
        self._w = imageio_ffmpeg.write_frames(
            self.tmp,
            self.size,
            fps=self.fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=1,
            quality=8,
            ffmpeg_log_level="error",
            output_params=[
                "-vf",
                "scale=out_color_matrix=bt709:out_range=tv",
                "-colorspace",
                "bt709",
                "-color_primaries",
                "bt709",
                "-color_trc",
                "bt709",
                "-color_range",
                "tv",
            ],
        )
        self._w.send(None)
        self._src = (w, h)

    def add(self, rgba) -> None:
        a = np.asarray(rgba, np.float32)
        h, w = a.shape[:2]
        if self._w is None:
            self._open(w, h)
        elif (w, h) != self._src:
            raise RenderError(f"{self.path}: frames of {w} x {h} after frames of {self._src[0]} x {self._src[1]}")
        if self.down > 1:
            a = thumbnail(a, max_width=w // self.down)
        im = over_background(a, self.background)
        if self.up > 1:
            im = np.repeat(np.repeat(im, self.up, axis=0), self.up, axis=1)
        buf = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        buf[: im.shape[0], : im.shape[1]] = im
        self._w.send(np.ascontiguousarray(buf))

    def finish(self) -> None:
        """Close the encoder and rename the file into place (RenderError on failure, nothing left behind)."""
        try:
            if self._w is None:
                raise RenderError("an animation needs at least one frame")
            self._w.close()
            self._w = None
            os.replace(self.tmp, self.path)
        except (OSError, RuntimeError) as exc:
            raise RenderError(f"{self.path}: writing the preview failed ({exc})") from None
        finally:
            self.abort()

    def abort(self) -> None:
        """Stop without a file (after an error elsewhere)."""
        if self._w is not None:
            try:
                self._w.close()
            except (OSError, RuntimeError):
                pass
            self._w = None
        if os.path.exists(self.tmp):
            os.unlink(self.tmp)


def write_animation(frames, path, *, fps: float = 24.0, background=(0.25, 0.25, 0.25)) -> None:
    """Write frames (premultiplied RGBA) as an animated ``.gif`` or an ``.mp4``."""
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    imgs = [over_background(f, background) for f in frames]
    if not imgs:
        raise RenderError("an animation needs at least one frame")
    if ext == ".mp4":
        movie = Mp4Writer(p, fps=fps, background=background)
        for f in frames:
            movie.add(f)
        movie.finish()
        return
    root, e = os.path.splitext(p)
    tmp = f"{root}.tmp{os.getpid()}{e}"
    try:
        if ext == ".gif":
            iio = require("imageio.v3", "GIF previews", "imageio")
            d = gif_durations(len(imgs), fps)
            # one frame: Pillow's GIF writer takes a single duration there, not a list of one
            iio.imwrite(tmp, np.stack(imgs), extension=".gif", duration=d if len(d) > 1 else d[0], loop=0)
        else:
            raise RenderError(f"{p}: an animated preview must be .gif or .mp4")
        os.replace(tmp, p)
    except (OSError, RuntimeError) as exc:
        raise RenderError(f"{p}: writing the preview failed ({exc})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)

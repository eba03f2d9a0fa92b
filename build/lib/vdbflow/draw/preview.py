"""Previews of a clip: thumbnails, a contact sheet PNG and an animated GIF or MP4.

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

__all__ = ["thumbnail", "contact_sheet", "write_animation", "over_background"]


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


def contact_sheet(frames, path, *, columns: int | None = None, labels=None, background=(0.25, 0.25, 0.25),
                  gap: int = 4) -> np.ndarray:
    """Tile frames (premultiplied RGBA, same size) into one PNG; returns the sheet (uint8 RGB).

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
        sheet[y:y + h, x:x + w] = over_background(f, background)
    from ..adapters.oiio import write_image

    write_image(path, sheet.astype(np.float32) / 255.0)
    return sheet


def write_animation(frames, path, *, fps: float = 24.0, background=(0.25, 0.25, 0.25)) -> None:
    """Write frames (premultiplied RGBA) as an animated ``.gif`` or an ``.mp4``."""
    p = os.fspath(path)
    ext = os.path.splitext(p)[1].lower()
    imgs = [over_background(f, background) for f in frames]
    if not imgs:
        raise RenderError("an animation needs at least one frame")
    root, e = os.path.splitext(p)
    tmp = f"{root}.tmp{os.getpid()}{e}"
    try:
        if ext == ".gif":
            iio = require("imageio.v3", "GIF previews", "imageio")
            iio.imwrite(tmp, np.stack(imgs), extension=".gif", duration=1000.0 / fps, loop=0)
        elif ext == ".mp4":
            imageio_ffmpeg = require("imageio_ffmpeg", "MP4 previews", "imageio-ffmpeg")
            h, w = imgs[0].shape[:2]
            h2, w2 = h + h % 2, w + w % 2  # H.264 / yuv420p needs even sizes
            writer = imageio_ffmpeg.write_frames(tmp, (w2, h2), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                                 macro_block_size=1, quality=8, ffmpeg_log_level="error")
            writer.send(None)
            for im in imgs:
                buf = np.zeros((h2, w2, 3), np.uint8)
                buf[:h, :w] = im
                writer.send(np.ascontiguousarray(buf))
            writer.close()
        else:
            raise RenderError(f"{p}: an animated preview must be .gif or .mp4")
        os.replace(tmp, p)
    except (OSError, RuntimeError) as exc:
        raise RenderError(f"{p}: writing the preview failed ({exc})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)

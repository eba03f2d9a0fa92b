"""The demo's background plate: a procedural, painted-looking sky with parallax layers.

This module owns :class:`SkyPlate`, drawn behind the bird in the demo's
contact sheet, preview and report frames (the strokes-only PNG/EXR outputs
have no plate).  It uses no external assets: a sky gradient with soft
colour variation, two cloud layers and two ranges of hills, each a
world-fixed object on a vertical cylinder around the shot, so a camera that
moves sees the near layers slide faster than the far ones (parallax) and a
camera that turns sees them turn with the world.  Deterministic for a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["SkyPlate"]

_HORIZON = np.array([0.93, 0.86, 0.76])
_ZENITH = np.array([0.33, 0.52, 0.82])
#: (radius, elevation range in degrees, count, angular size in degrees, lit colour, shadow colour)
_CLOUDS = (
    (2400.0, (4.0, 28.0), 70, (3.0, 7.0), (0.99, 0.97, 0.93), (0.74, 0.76, 0.84)),
    (650.0, (9.0, 34.0), 46, (4.0, 9.0), (1.0, 0.98, 0.95), (0.70, 0.72, 0.82)),
)
#: (radius, height above the ground: base, amplitude; top colour, bottom colour)
_HILLS = (
    (1100.0, (70.0, 40.0), (0.62, 0.68, 0.78), (0.52, 0.58, 0.70)),
    (420.0, (38.0, 30.0), (0.46, 0.58, 0.38), (0.24, 0.34, 0.22)),
)


@dataclass(frozen=True)
class SkyPlate:
    """A painted sky around a shot.

    Parameters
    ----------
    centre : (float, float)
        World (x, z) the layers' cylinders are centred on (e.g. the mean camera position).
    ground : float
        World height of the ground the hills stand on.
    eye : float
        Typical camera height: cloud elevations are measured from it.
    seed : int
    """

    centre: tuple
    ground: float
    eye: float
    seed: int = 11

    @cached_property
    def _clouds(self):
        rng = np.random.default_rng(self.seed)
        layers = []
        for radius, (e0, e1), count, (s0, s1), lit, shade in _CLOUDS:
            puffs = []
            for _ in range(count):
                az = rng.uniform(0, 2 * math.pi)
                el = math.radians(rng.uniform(e0, e1))
                size = radius * math.radians(rng.uniform(s0, s1))
                base = np.array(
                    [
                        self.centre[0] + radius * math.cos(az),
                        self.eye + radius * math.tan(el),
                        self.centre[1] + radius * math.sin(az),
                    ]
                )
                tangent = np.array([-math.sin(az), 0.0, math.cos(az)])
                for _ in range(int(rng.integers(6, 11))):
                    off = tangent * rng.normal(0, 0.55) * size + np.array([0.0, abs(rng.normal(0, 0.18)) * size, 0])
                    puffs.append((base + off, size * rng.uniform(0.28, 0.5), rng.uniform(0.85, 1.0)))
            layers.append((puffs, np.array(lit), np.array(shade)))
        return layers

    @cached_property
    def _hills(self):
        rng = np.random.default_rng(self.seed + 1)
        a = np.linspace(0, 2 * math.pi, 2881)
        out = []
        for radius, (h0, amp), top, bottom in _HILLS:
            h = np.full_like(a, h0)
            for k, w in ((3, 0.5), (7, 0.35), (16, 0.25), (37, 0.12), (71, 0.05)):
                h += amp * w * np.sin(k * a + rng.uniform(0, 2 * math.pi))
            pts = np.stack(
                [self.centre[0] + radius * np.cos(a), self.ground + h, self.centre[1] + radius * np.sin(a)], axis=1
            )
            out.append((pts, np.array(top), np.array(bottom)))
        return out

    def render(self, camera, width: int, height: int) -> np.ndarray:
        """The plate as ``camera`` sees it: opaque premultiplied RGBA (height, width, 4) float32."""
        from ..draw.render import skia_module

        skia = skia_module()
        w, h = int(width), int(height)
        info = skia.ImageInfo.Make(w, h, skia.kRGBA_F32_ColorType, skia.kPremul_AlphaType)
        surface = skia.Surface.MakeRaster(info)
        canvas = surface.getCanvas()
        # 1. the sky: colour by the view ray's elevation, drawn from a coarse grid and smoothed up
        gw, gh = max(2, w // 8), max(2, h // 8)
        img = self._sky_grid(camera, gw, gh)
        sky = skia.Image.fromarray(np.ascontiguousarray(img), colorType=skia.kRGBA_F32_ColorType)
        canvas.drawImageRect(sky, skia.Rect.MakeWH(w, h), skia.SamplingOptions(skia.FilterMode.kLinear))
        # 2. far clouds, far hills, near clouds, near hills: far to near
        self._draw_clouds(skia, canvas, camera, w, h, 0)
        self._draw_hills(skia, canvas, camera, w, h, 0)
        self._draw_clouds(skia, canvas, camera, w, h, 1)
        self._draw_hills(skia, canvas, camera, w, h, 1)
        out = np.zeros((h, w, 4), np.float32)
        surface.readPixels(info, out)
        out[..., 3] = 1.0
        return out

    # -- the pieces ---------------------------------------------------------------------------
    def _sky_grid(self, camera, gw: int, gh: int) -> np.ndarray:
        px = np.stack(np.meshgrid((np.arange(gw) + 0.5) / gw, (np.arange(gh) + 0.5) / gh), axis=-1).reshape(-1, 2)
        _, d, _ = camera.pixel_rays(px, 1.0, 1.0)
        el = np.arcsin(np.clip(d[:, 1], -1, 1))
        az = np.arctan2(d[:, 2], d[:, 0])
        f = np.clip(el / math.radians(45.0), 0, 1) ** 0.7
        # a painter's unevenness: slow, world-fixed variations of tone
        wob = 0.035 * np.sin(3 * az + 5 * el + 0.7) + 0.025 * np.sin(7 * az - 9 * el + 2.1)
        rgb = (1 - f)[:, None] * _HORIZON + f[:, None] * _ZENITH + wob[:, None] * np.array([1.0, 0.8, 0.5])
        glow = np.exp(-((az - 0.9) ** 2 / 0.3 + el**2 / 0.02))  # a warm band low in one direction
        rgb += 0.08 * glow[:, None] * np.array([1.0, 0.6, 0.2])
        rgba = np.concatenate([np.clip(rgb, 0, 1), np.ones((len(rgb), 1))], axis=1)
        return rgba.reshape(gh, gw, 4).astype(np.float32)

    def _px_per_unit(self, camera, w: int, depth: np.ndarray) -> np.ndarray:
        win = camera.window()
        span = win[1, 0] - win[0, 0]
        if camera.projection == "perspective":
            return w / (span * depth)
        return np.full_like(depth, w / span)

    def _draw_clouds(self, skia, canvas, camera, w, h, layer: int) -> None:
        puffs, lit, shade = self._clouds[layer]
        xyz = np.array([p[0] for p in puffs])
        r = np.array([p[1] for p in puffs])
        px, depth = camera.world_to_pixel(xyz, w, h)
        rp = r * self._px_per_unit(camera, w, np.where(depth > 0, depth, np.inf))
        ok = (depth > camera.clipping_range[0]) & np.all(np.isfinite(px), axis=1)
        ok &= (px[:, 0] + rp > 0) & (px[:, 0] - rp < w) & (px[:, 1] + rp > 0) & (px[:, 1] - rp < h)
        for i in np.nonzero(ok)[0]:
            x, y, rr, k = float(px[i, 0]), float(px[i, 1]), float(rp[i]), puffs[i][2]
            for cx, cy, col, a in ((x, y + 0.28 * rr, shade, 0.75), (x, y, lit * k + (1 - k) * shade, 0.9)):
                c0 = skia.Color4f(*col, a)
                c1 = skia.Color4f(*col, 0.0)
                shader = skia.GradientShader.MakeRadial(
                    skia.Point(cx, cy), rr, [c0.toColor(), c1.toColor()], [0.0, 1.0]
                )
                paint = skia.Paint(AntiAlias=True, Shader=shader)
                canvas.drawCircle(cx, cy, rr, paint)

    def _draw_hills(self, skia, canvas, camera, w, h, layer: int) -> None:
        pts, top, bottom = self._hills[layer]
        px, depth = camera.world_to_pixel(pts, w, h)
        ok = (depth > camera.clipping_range[0]) & np.all(np.isfinite(px), axis=1)
        ok &= (px[:, 0] > -0.5 * w) & (px[:, 0] < 1.5 * w)
        if ok.sum() < 2:
            return
        # the visible arc is one run (the camera is inside the cylinder); start it after a gap
        idx = np.nonzero(ok)[0]
        gap = np.argmax(np.diff(idx)) if len(idx) > 1 and np.diff(idx).max() > 1 else -1
        idx = np.concatenate([idx[gap + 1 :], idx[: gap + 1]])
        q = px[idx]
        if q[-1, 0] < q[0, 0]:
            q = q[::-1]
        top_y = float(np.clip(q[:, 1].min(), -h, 2 * h))
        path = skia.Path()
        path.moveTo(float(q[0, 0]), float(h + 10))
        for x, y in q:
            path.lineTo(float(x), float(y))
        path.lineTo(float(q[-1, 0]), float(h + 10))
        path.close()
        shader = skia.GradientShader.MakeLinear(
            [skia.Point(0, top_y), skia.Point(0, float(h))],
            [skia.Color4f(*top, 1.0).toColor(), skia.Color4f(*bottom, 1.0).toColor()],
        )
        canvas.drawPath(path, skia.Paint(AntiAlias=True, Shader=shader))

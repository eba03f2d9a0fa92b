"""A tiny flapping emitter for the emitted-stroke tests: a cube that moves right and bobs up and down."""

from __future__ import annotations

import json

import numpy as np

from vdbflow.core.camera import Camera

FPS, SUBSTEPS, VOXEL, HALF = 24.0, 4, 0.25, 4
SPEED, AMP, FREQ = 6.0, 1.0, 2.0  # units/s along x; bob amplitude (units) and frequency (Hz)
W, H = 192, 128
CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=24)


def centre(t):
    t = np.asarray(t, dtype=np.float64)
    return np.stack([SPEED * (t - 7 / FPS), AMP * np.sin(2 * np.pi * FREQ * t), np.zeros_like(t)], axis=-1)


def velocity(t):
    w = 2 * np.pi * FREQ
    return np.array([SPEED, AMP * w * np.cos(w * t), 0.0])


def bobbing_cache(folder, frames=(1, 13)):
    """Every grid: a cube of half-size HALF voxels at ``centre(t)`` (whole voxels) holding ``velocity(t)``."""
    from test_cmd_advect_render import uniform_cache

    return uniform_cache(
        folder,
        v=velocity,
        frames=frames,
        substeps=SUBSTEPS,
        half=HALF,
        voxel=VOXEL,
        step=lambda t: np.round(centre(t) / VOXEL).astype(np.int64),
    )


def key_pixel(xyz, time=7 / FPS):
    return CAM.world_to_pixel(np.atleast_2d(xyz), W, H)[0]


def keyframe(path, strokes, frame=7):
    """A JSON key frame (version 2) of ``strokes``: dicts with ``points`` and optional emit keys."""
    doc = {"schema": "vdbflow.strokes", "version": 2, "width": W, "height": H, "frame": frame, "strokes": strokes}
    path.write_text(json.dumps(doc))
    return path


def contrail(name="trail", end="start", dx=0.0, **emit):
    """A stroke from the cube's front face (its anchor, ``dx`` right of its centre) back and up to the
    left, mostly off the cube."""
    a = key_pixel(centre(7 / FPS) + [dx, 0.0, 0.0])[0]
    pts = [a, a + [-12, -6], a + [-24, -4], a + [-36, 2]]
    if end == "end":
        pts = pts[::-1]
    d = {"name": name, "points": [list(map(float, p)) for p in pts], "style": {"color": [1, 0, 0], "width": 2}}
    if end:
        d["emit"] = end
    d.update(emit)
    return d

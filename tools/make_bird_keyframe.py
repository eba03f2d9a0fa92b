"""Regenerate data/bird_contrails.svg: the demo's key frame at frame 1.

Three contrails trail the bird's wing tips and tail tip on a 960x540 canvas,
drawn where an animator would draw them: along the path each tip took over the
last 0.3 s (a smooth cubic Bézier through it, as seen from the camera at frame
1). The wing contrails carry an explicit ``data-depth`` (the far wing's tip is
hidden behind the body, and a ray through a wing contrail's pixels would land on
the body or the near wing); the tail's is lifted onto the motion field. Run: ``.venv/bin/python tools/make_bird_keyframe.py``.
"""

from __future__ import annotations

import pathlib

import numpy as np

from vdbflow import scenes
from vdbflow.camera import Camera

W, H = 960, 540
FRAME = 1.0


def camera(tc: float) -> Camera:
    lens = scenes.CAMERA_LENS
    return Camera(scenes.camera_matrix(tc), focal_length=lens["focalLength"],
                  horizontal_aperture=lens["horizontalAperture"], vertical_aperture=lens["verticalAperture"],
                  clipping_range=lens["clippingRange"])


def tip_indices(tc: float) -> dict:
    """Per contrail, the vertex farthest from the body centre (the wing tips, the tail tip)."""
    mesh = scenes.bird_mesh()
    pts = scenes.bird_points(tc)
    o = mesh.offsets
    centre = pts[: o[1]].mean(axis=0)
    return {name: a + int(np.linalg.norm(pts[a:b] - centre, axis=1).argmax())
            for name, a, b in (("wing_l", o[1], o[2]), ("wing_r", o[2], o[3]), ("tail", o[3], o[4]))}


def past_path(cam: Camera, vertex: int, seconds: float, samples: int = 9):
    """Pixels and camera depths of where ``vertex`` was over the last ``seconds`` before FRAME."""
    tcs = FRAME - np.linspace(0.0, seconds * scenes.FPS, samples)
    pts = np.array([scenes.bird_points(t)[vertex] for t in tcs])
    px = cam.world_to_pixel(pts, W, H)
    px = px[0] if isinstance(px, tuple) else px
    return np.asarray(px), -cam.world_to_camera_points(pts)[:, 2]


def bezier_through(px: np.ndarray) -> str:
    """A smooth cubic Bezier path through the points (Catmull-Rom tangents)."""
    p = np.asarray(px, float)
    ext = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
    f = lambda q: f"{q[0]:.1f},{q[1]:.1f}"
    d = [f"M {f(p[0])}"]
    for i in range(len(p) - 1):
        c1 = p[i] + (ext[i + 2] - ext[i]) / 6
        c2 = p[i + 1] - (ext[i + 3] - ext[i + 1]) / 6
        d.append(f"C {f(c1)} {f(c2)} {f(p[i + 1])}")
    return " ".join(d)


def main() -> None:
    cam = camera(FRAME)
    tips = tip_indices(FRAME)
    # (name, vertex, seconds of trail, colour, width, explicit depth?)
    spec = [("contrail_wing_l", "wing_l", 0.3, "#e8f4ff", 4.0, True),
            ("contrail_wing_r", "wing_r", 0.3, "#c9e2ff", 3.5, True),
            ("contrail_tail", "tail", 0.3, "#ffe2b8", 3.0, False)]
    paths = []
    for name, part, secs, colour, width, explicit in spec:
        px, depth = past_path(cam, tips[part], secs)
        extra = f' data-depth="{float(np.mean(depth)):.3f}"' if explicit else ""
        paths.append(f'  <path id="{name}" d="{bezier_through(px)}" fill="none" stroke="{colour}" '
                     f'stroke-width="{width}" stroke-linecap="round"{extra}/>')
    body = "\n".join(paths)
    svg = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" '
           f'data-frame="{FRAME:g}">\n'
           f'  <title>vdbflow demo key frame: contrails at frame {FRAME:g}</title>\n{body}\n</svg>\n')
    out = pathlib.Path(__file__).resolve().parents[1] / "data" / "bird_contrails.svg"
    out.write_text(svg)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

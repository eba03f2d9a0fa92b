"""Regenerate data/bird_contrails.svg: the demo's key frame at frame 1.

Three contrails trail the bird's wing tips and tail tip, drawn as cubic
Béziers on a 960x540 canvas. The far (right) wing's contrail carries an
explicit ``data-depth`` (its tip is hidden behind the body from the camera, so a
ray through its pixels would land on the near wing); the other two are lifted
onto the motion field. Run: ``.venv/bin/python tools/make_bird_keyframe.py``.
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


def tips(tc: float):
    mesh = scenes.bird_mesh()
    pts = scenes.bird_points(tc)
    o = mesh.offsets
    centre = pts[: o[1]].mean(axis=0)
    out = {}
    for name, a, b in (("wing_l", o[1], o[2]), ("wing_r", o[2], o[3]), ("tail", o[3], o[4])):
        i = a + int(np.linalg.norm(pts[a:b] - centre, axis=1).argmax())
        out[name] = pts[i]
    return out


def trail(x0: float, y0: float, length: float, wave: float) -> str:
    """A two-segment cubic trailing to the right with a gentle S-wave."""
    L = length
    p = [(x0, y0), (x0 + 0.18 * L, y0 - wave), (x0 + 0.32 * L, y0 - wave), (x0 + 0.5 * L, y0),
         (x0 + 0.68 * L, y0 + wave), (x0 + 0.82 * L, y0 + wave), (x0 + L, y0 + 0.3 * wave)]
    f = lambda q: f"{q[0]:.1f},{q[1]:.1f}"
    return f"M {f(p[0])} C {f(p[1])} {f(p[2])} {f(p[3])} C {f(p[4])} {f(p[5])} {f(p[6])}"


def main() -> None:
    cam = camera(FRAME)
    t = tips(FRAME)
    px = {k: cam.world_to_pixel(v[None], W, H) for k, v in t.items()}
    px = {k: (v[0] if isinstance(v, tuple) else v)[0] for k, v in px.items()}
    depth_r = float(-cam.world_to_camera_points(t["wing_r"][None])[0, 2])
    strokes = [
        ("contrail_wing_l", px["wing_l"], 190, 8, "#e8f4ff", 4.0, ""),
        ("contrail_wing_r", px["wing_r"], 170, 6, "#c9e2ff", 3.5, f' data-depth="{depth_r:.3f}"'),
        ("contrail_tail", px["tail"], 200, 6, "#ffe2b8", 3.0, ""),
    ]
    body = "\n".join(
        f'  <path id="{name}" d="{trail(x, y, L, w)}" fill="none" stroke="{c}" stroke-width="{sw}" '
        f'stroke-linecap="round"{extra}/>'
        for name, (x, y), L, w, c, sw, extra in strokes)
    svg = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" '
           f'data-frame="{FRAME:g}">\n'
           f'  <title>vdbflow demo key frame: contrails at frame {FRAME:g}</title>\n{body}\n</svg>\n')
    out = pathlib.Path(__file__).resolve().parents[1] / "data" / "bird_contrails.svg"
    out.write_text(svg)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

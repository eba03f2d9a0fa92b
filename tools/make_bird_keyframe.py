"""Regenerate the demo's key frames at frame 1: data/bird_contrails_flap.svg (the flap shot),
data/bird_contrails.svg (the glide shot) and data/bird_contrails_banking.svg (the banking shot).

Three contrails trail the bird's wing tips and tail tip on a 960x540 canvas,
drawn where an animator would draw them: along the screen path each tip
(``scenes.bird_mesh().tips``, the emitters of ``scenes.CONTRAILS``) took over
the last 0.4 s (the flap shot's wing tips: one whole flap), 0.45 s (the glide
shot's) or 0.3 s (every tail, and the banking shot), a smooth cubic Bézier
through it as seen from the camera at frame 1. Each path starts at its tip and
says so: ``data-emit="start"`` (the end attached to the bird; the trail's
duration is left to the reader's default). Every contrail carries an explicit
``data-depth`` per node of the path: the depth of the tip where it was (a ray
through a wing contrail's pixels can land on the body or the near wing, the far
wing's tip can be hidden behind the body, and the tip's path turns toward and
away from the camera within one contrail; a ray through the tail's tip lands on
the fanned tail's near edge, 5.4 units in front of its tip, so an emitted tail
contrail lifted onto the field started its anchor there). Run: ``.venv/bin/python tools/make_bird_keyframe.py``.
"""

from __future__ import annotations

import pathlib

import numpy as np

from vdbflow.app import scenes
from vdbflow.core.camera import Camera

W, H = 960, 540
FRAME = 1.0
#: per shot: the output file and the seconds of trail behind the wing tips and the tail
SHOTS = {
    "flap": ("bird_contrails_flap.svg", 0.4, 0.3),
    "glide": ("bird_contrails.svg", 0.45, 0.3),
    "banking": ("bird_contrails_banking.svg", 0.3, 0.3),
}


camera = scenes.scene_camera


def past_path(cam: Camera, vertex: int, seconds: float, shot: str, samples: int = 9):
    """Pixels and camera depths of where ``vertex`` was over the last ``seconds`` before FRAME."""
    tcs = FRAME - np.linspace(0.0, seconds * scenes.FPS, samples)
    pts = np.array([scenes.bird_points(t, shot)[vertex] for t in tcs])
    px = cam.world_to_pixel(pts, W, H)
    px = px[0] if isinstance(px, tuple) else px
    return np.asarray(px), -cam.world_to_camera_points(pts)[:, 2]


def bezier_through(px: np.ndarray) -> str:
    """A smooth cubic Bezier path through the points (Catmull-Rom tangents)."""
    p = np.asarray(px, float)
    ext = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])

    def f(q):
        return f"{q[0]:.1f},{q[1]:.1f}"

    d = [f"M {f(p[0])}"]
    for i in range(len(p) - 1):
        c1 = p[i] + (ext[i + 2] - ext[i]) / 6
        c2 = p[i + 1] - (ext[i + 3] - ext[i + 1]) / 6
        d.append(f"C {f(c1)} {f(c2)} {f(p[i + 1])}")
    return " ".join(d)


def keyframe_svg(shot: str) -> str:
    """The shot's key frame as SVG text."""
    cam = camera(FRAME, shot)
    tips = scenes.bird_mesh().tips
    _, wing_secs, tail_secs = SHOTS[shot]
    # (name, colour, width); the emitters are scenes.CONTRAILS
    spec = [("contrail_wing_l", "#e8f4ff", 6.0), ("contrail_wing_r", "#c9e2ff", 5.0), ("contrail_tail", "#ffe2b8", 4.5)]
    paths = []
    for name, colour, width in spec:
        secs = tail_secs if name == "contrail_tail" else wing_secs
        samples = 9 if secs <= 0.3 else 13 if secs <= 0.45 else 17
        px, depth = past_path(cam, tips[scenes.CONTRAILS[name]], secs, shot, samples)
        extra = f' data-depth="{" ".join(f"{z:.3f}" for z in depth)}"'
        paths.append(
            f'  <path id="{name}" d="{bezier_through(px)}" fill="none" stroke="{colour}" '
            f'stroke-width="{width}" stroke-linecap="round" data-emit="start"{extra}/>'
        )
    body = "\n".join(paths)
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" '
        f'data-frame="{FRAME:g}">\n'
        f"  <title>vdbflow demo key frame ({shot} shot): contrails at frame {FRAME:g}</title>\n{body}\n</svg>\n"
    )


def main() -> None:
    for shot, (name, *_) in SHOTS.items():
        out = pathlib.Path(__file__).resolve().parents[1] / "data" / name
        out.write_text(keyframe_svg(shot))
        print(f"wrote {out}")


if __name__ == "__main__":
    main()

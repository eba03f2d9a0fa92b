"""Make docs/images/reference_frames.png: the demo's key frame advected in the world and in the camera's frame.

    .venv/bin/python tools/make_reference_frames_figure.py [WORK_DIR] [--shot glide] [--after 40] [--out PNG]

Builds the demo scene and its cache for the first ``after + 2`` frames (with the demo's pre-roll, voxel
size and substeps) in WORK_DIR (default ``/tmp/vdbflow_frames_fig``; reused when already there), advects
the demo's key frame with the demo's settings twice -- ``frame="world"`` and ``frame="camera"`` -- and
renders, over the flat-shaded bird and the shot's painted sky, the key frame (left) and frame ``key + after`` of each
(world-relative in the middle, camera-relative on the right).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", nargs="?", default="/tmp/vdbflow_frames_fig")
    ap.add_argument("--after", type=int, default=40, help="frames after the key frame (default 40)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs/images/reference_frames.png"))
    ap.add_argument("--width", type=int, default=480, help="width of each panel")
    ap.add_argument("--shot", default="glide", help="the demo shot (default glide)")
    args = ap.parse_args()

    import vdbflow
    from vdbflow.app import scenes
    from vdbflow.adapters.oiio import write_image
    from vdbflow.adapters.usd.camera import read_usd_camera
    from vdbflow.adapters.usd.stage import export_stage
    from vdbflow.app.demo import KEYFRAMES, DemoSettings, _over, backdrop, shot_sky
    from vdbflow.app.advect import advect_keyframe
    from vdbflow.draw.lift import Lift
    from vdbflow.field.options import Integration, Window
    from vdbflow.draw.render import render_frame
    from vdbflow.io.manifest import read_manifest

    st = DemoSettings(shot=args.shot)
    work = Path(args.work) / args.shot
    first = scenes.FIRST_FRAME
    last = first + args.after + 1
    scene = work / "scene" / "bird.usdc"
    if not scene.exists():
        scenes.write_bird_scene(
            scene, frames=last - first + 1, preroll=st.preroll, samples_per_frame=st.substeps, shot=st.shot
        )
    cache = work / "cache"
    export_stage(
        scene, cache, voxel_size=st.voxel_size, substeps=st.substeps, frames=(first - st.preroll, last), progress=False
    )
    man = read_manifest(cache)
    cam = read_usd_camera(scene, scenes.CAMERA, times=man.times)
    w = int(args.width)
    h = int(round(w * st.height / st.width))
    frame_no = first + args.after
    sky = shot_sky(st.shot)

    def panel(res, i, frame_no):
        c = res.camera.at(res.times[i])
        top, _ = render_frame(res.strokes_at(i), c, w, h, occluder=res.occluders()(res.times[i]))
        return _over(top, backdrop(frame_no, c, w, h, st.shot, sky=sky))

    panels = []
    for frame in ("world", "camera"):
        res = advect_keyframe(
            cache,
            KEYFRAMES[st.shot],
            cam,
            key_frame=first,
            frames=(first, frame_no),
            integration=Integration(frame=frame),
            window=Window(vdbflow.HistoryWindow(max_age=st.window_max_age), first - st.preroll),
            lift=Lift(inset_voxels=st.inset_voxels),
        )
        if not panels:
            panels.append(panel(res, int(np.argmin(np.abs(res.frames - first))), first))
        panels.append(panel(res, int(np.argmin(np.abs(res.frames - frame_no))), frame_no))
        print(f"{frame}: {res.inside.mean():.0%} of point-samples inside the field")
    gap = np.ones((h, 6, 4), np.float32)
    img = np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_image(args.out, np.ascontiguousarray(img[..., :3]), dtype="uint8")  # opaque: no unpremultiply
    print(f"wrote {args.out} ({img.shape[1]} x {img.shape[0]}), frame {frame_no} ({args.after} after the key)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

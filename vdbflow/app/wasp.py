"""The second demo character: the Quaternius wasp (a real skinned glTF), contrails from its wing tips.

Owns :func:`run_wasp_demo` (``vdbflow demo --character wasp``). The pipeline is the one a studio would
run on a character that arrives as glTF:

1. ``import-gltf``: the ``Wasp_Flying`` clip baked to a USD stage at every substep (the file's few
   vertices without skin weights are repaired from their neighbours, and the summary says how many);
2. ``export``: the sparse velocity cache of the skinned mesh;
3. key frame: one contrail stroke per wing tip, drawn along the tip's path over the frames before the
   key frame as the camera sees it, with the depth of each control point (the tips are the glTF nodes
   ``Wing.L_end`` / ``Wing.R_end``), emitted from its start (the tip; ``Emission("start")``, as the
   bird's keys' ``data-emit="start"``), and advected as the bird's are
   (:func:`vdbflow.app.advect.advect_keyframe`, through the history window by RK4);
4. frames (PNG and a GIF preview; strokes hidden behind the wasp's meshes) and the coherence measures of :mod:`vdbflow.app.metrics`, the same
   the bird demo reports: arc-length ratio, cusps, and the trail distance to the wing tip's own path.

Everything is written under ``out``; ``summary.json`` holds the settings, the counts and the measures.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ..core.camera import Camera, CameraTrack
from ..core.errors import VdbflowError
from ..core.files import write_text
from ..core.strokes import Emission, Stroke2D, StrokeStyle

CLIP = "WaspArmature|Wasp_Flying"
TIPS = {"contrail_L": "Wing.L_end", "contrail_R": "Wing.R_end"}
FPS = 24.0
#: the wing tips' true paths (the key's drawing and the measures' truth) are sampled this many times a
#: frame: a tip moves up to 2.7 units a frame on a curved path, so whole frames alone give chords that
#: lie 2 % of the width off it (the right wing's trail measured 1.79 % against them, 0.28 % against
#: the path at 4 samples a frame)
TIP_SAMPLES_PER_FRAME = 10


@dataclass(frozen=True)
class WaspSettings:
    frames: int = 37  # the whole 1.5 s clip at 24 fps
    substeps: int = 4
    voxel_size: float = 0.06  # the wasp is about 4 units (metres in the file) long
    key_frame: int = 13
    trail_frames: int = 2  # the key contrail covers the tip's path over this many frames
    width: int = 960
    height: int = 540


def wasp_path() -> Path:
    """``data/wasp/Wasp.glb``: in the source tree, or shipped with the package."""
    here = Path(__file__).resolve().parents[2] / "data" / "wasp" / "Wasp.glb"
    if here.is_file():
        return here
    try:
        p = resources.files("vdbflow").joinpath("data", "wasp", "Wasp.glb")
        if p.is_file():
            return Path(str(p))
    except (ModuleNotFoundError, FileNotFoundError):
        pass
    raise VdbflowError(f"the wasp model is missing (looked for {here} and in the installed package data)")


def _camera() -> Camera:
    # from the wasp's left-front, far enough to keep both wings and their contrails in frame
    return Camera.look_at(
        (4.0, 4.0, 7.5),
        (-0.6, 3.0, 0.0),
        focal_length=35.0,
        horizontal_aperture=36.0,
        vertical_aperture=20.25,
        clipping_range=(0.1, 1000.0),
    )


def _trail(path: np.ndarray, k: int, n_back: int, count: int = 7) -> np.ndarray:
    """``count`` control points along ``path[k - n_back .. k]``, from the tip (now) backwards, by arc length."""
    seg = path[max(0, k - n_back) : k + 1][::-1]
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
    if d[-1] <= 0:
        raise VdbflowError("the wing tip does not move before the key frame")
    s = np.linspace(0.0, d[-1], count)
    return np.stack([np.interp(s, d, seg[:, c]) for c in range(3)], axis=1)


def run_wasp_demo(out="demo_wasp", *, settings: WaspSettings | None = None, quiet: bool = False) -> dict:
    """Run the wasp pipeline into ``out``; returns the summary (also written as ``summary.json``)."""
    from ..field.options import Window
    from ..field.window import HistoryWindow
    from ..io.keyframes import KeyFrame

    from ..adapters.gltf import GltfScene, import_gltf
    from ..adapters.usd.stage import export_stage
    from ..app.metrics import result_metrics
    from ..io.result import save_result
    from .advect import advect_keyframe
    from .render import render_frames, result_occluders

    st = settings or WaspSettings()
    if not (2 <= st.key_frame - st.trail_frames and st.key_frame < st.frames):
        raise VdbflowError(
            f"the key frame {st.key_frame} needs {st.trail_frames} frames before it and one after "
            f"it within 1..{st.frames}"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = (lambda *a: None) if quiet else print
    glb = wasp_path()
    scene = out / "wasp.usdc"
    imp = import_gltf(
        glb,
        scene,
        clip=CLIP,
        frames=(1, st.frames),
        substeps=st.substeps,
        fps=FPS,
        prim_path="/wasp",
        repair_weights=True,
    )
    say(
        f"scene     {scene} ({imp['samples']} samples, {imp['points']} points, "
        f"{imp['repaired_vertices']} vertices without skin weights repaired)"
    )
    summ = export_stage(scene, out / "cache", voxel_size=st.voxel_size, substeps=st.substeps, progress=not quiet)
    say(f"cache     {out / 'cache'} ({summ.files} files)")

    g = GltfScene(glb, repair_weights=True)
    g.use_clip(CLIP)
    n = TIP_SAMPLES_PER_FRAME
    frames_t = 1.0 + np.arange((st.frames - 1) * n + 1, dtype=np.float64) / n
    seconds = (frames_t - 1) / FPS
    tips = {name: np.stack([g.node_position(node, t) for t in seconds]) for name, node in TIPS.items()}
    k = (st.key_frame - 1) * n
    colours = {"contrail_L": (0.95, 0.55, 0.1), "contrail_R": (0.2, 0.6, 1.0)}
    # the key frame as an artist's drawing: each contrail's control points seen from the camera, with
    # their depths (so each lifts back onto the tip's path), emitted from its start (the tip)
    cam = _camera()
    strokes = []
    for name in TIPS:
        pts = _trail(tips[name], k, st.trail_frames * n)
        px = cam.world_to_pixel(pts, st.width, st.height)[0]
        depth = -cam.world_to_camera_points(pts)[:, 2]  # along the viewing axis, as data-depth
        strokes.append(
            Stroke2D(
                px,
                name=name,
                depth=depth,
                canvas=(float(st.width), float(st.height)),
                style=StrokeStyle(color=colours[name], width=4.0, canvas_width=float(st.width)),
                emission=Emission("start"),
            )
        )
    key = KeyFrame(tuple(strokes), float(st.width), float(st.height), frame=float(st.key_frame))
    # dense samples along each key stroke and a refit of its curve at every substep, through the history
    # window from the contrails' first frame, as the bird's demo does (docs/strokes.md)
    t_key = seconds[k]
    res = advect_keyframe(
        out / "cache",
        key,
        CameraTrack([t_key], (cam,)),
        key_frame=float(st.key_frame),
        frames=(float(st.key_frame), float(st.frames)),
        window=Window(HistoryWindow(), window_from=float(max(1, st.key_frame - st.trail_frames))),
    )
    save_result(out / "result.npz", res)
    # hidden behind the wasp's own meshes (their z-buffer at each frame), as the bird's demo renders
    occ = result_occluders(res, stage=scene)
    written = render_frames(res, out_dir=out / "frames", formats=("png", "preview"), progress=not quiet, occluders=occ)
    # the tips in the result's time: the cache's seconds are the stage's time codes (frame f at f / FPS)
    emitters = {name: (frames_t / FPS, tips[name]) for name in TIPS}
    drawing = {s.name: s.evaluate(s.sample_params(32)) for s in strokes}
    metrics = result_metrics(res, emitters=emitters, drawing=drawing).summary()
    summary = {
        "character": "wasp",
        "source": glb.name,
        "clip": CLIP,
        "settings": asdict(st),
        "repaired_vertices": int(imp["repaired_vertices"]),
        "cache_files": int(summ.files),
        "frames_rendered": len(written.get("png", [])),
        "metrics": metrics,
        "report": str(out / "summary.json"),
    }
    write_text(out / "summary.json", json.dumps(summary, indent=1, default=float))
    return summary

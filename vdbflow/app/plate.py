"""``vdbflow plate``: what an artist draws a key frame on -- a plate, its depth and an Inkscape template.

Owns :func:`write_plate`, which writes into a folder, for one frame of a USD stage seen by a camera:

* ``plate.png`` -- the stage's meshes as the camera sees them, flat-shaded as the previews are
  (:func:`vdbflow.draw.shade.shade_mesh`) over the previews' grey; optionally the ``onion`` previous
  frames faded behind them, and the paths over the last ``trail_seconds`` of the ``trails`` points
  that moved furthest in that time (spread over the picture), fading into the past: where a contrail
  or a speed line would go;
* ``depth.exr`` -- the planar camera depth of the meshes at that frame, channel ``Z`` (float), ``inf``
  where no mesh is (the depth AOV of :func:`vdbflow.export.motion2d.render_motion_vectors`): what ``vdbflow advect --depth`` reads
  (:func:`vdbflow.adapters.oiio.read_depth_exr`);
* ``key.svg`` -- the drawing's template (:func:`key_template`): the canvas and viewBox are the image
  size, ``data-frame`` the frame; a locked Inkscape layer holds an ``<image>`` linking ``plate.png``
  (which ``vdbflow advect`` ignores, as every ``<image>``), and an empty layer ``strokes`` is where to draw.

Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import functools
import html
import os
from pathlib import Path

import numpy as np

from ..core.errors import StrokeError, UsageError
from ..core.files import write_text

__all__ = [
    "write_plate",
    "key_template",
    "draw_in_template",
    "stage_pose",
    "stage_meshes",
    "stage_read",
    "fastest_paths",
    "BACKGROUND",
]

#: the previews' background (sRGB grey)
BACKGROUND = (0.25, 0.25, 0.25)


def stage_meshes(stage):
    """The :class:`~vdbflow.export.motion.MeshMotion` of every mesh of ``stage`` (a path or a
    ``Usd.Stage``), the still ones too: a path's through :func:`stage_read`, so the plate, the view's
    plates and the occluders of one run share one read."""
    if not isinstance(stage, (str, os.PathLike)):
        from ..adapters.usd.stage import stage_motion

        return stage_motion(stage, prims=["/*"])
    return stage_read(stage, prims=("/*",))[0]


def stage_read(path, *, prims=None, camera_relative: str | None = None):
    """``(MeshMotion, CameraPath or None)`` of the USD file at ``path``: its ``prims``' motion
    (:func:`~vdbflow.adapters.usd.stage.stage_motion`; None: the animated ones) and the path of the
    prim ``camera_relative`` (:func:`~vdbflow.adapters.usd.stage.camera_path`; None: none), read once
    per process and version of the file (its modification time and size): the one per-process cache
    of a stage's read (an export's chunks in a Dask worker, the plate, the view's plates and the
    stage's occluders)."""
    path = os.path.abspath(os.fspath(path))
    prims = tuple(prims) if prims is not None else None
    try:
        st = os.stat(path)
    except OSError:  # not there: open_stage says so, naming it
        return _stage_read(path, prims, camera_relative)
    return _stage_read_of(path, st.st_mtime_ns, st.st_size, prims, camera_relative)


@functools.lru_cache(maxsize=4)
def _stage_read_of(path: str, mtime_ns: int, size: int, prims: tuple | None, camera_relative: str | None):
    return _stage_read(path, prims, camera_relative)


def _stage_read(path: str, prims: tuple | None, camera_relative: str | None):
    from ..adapters.usd.stage import camera_path, open_stage, stage_motion

    stage = open_stage(path)
    motion = stage_motion(stage, prims=list(prims) if prims is not None else None)
    return motion, camera_path(stage, camera_relative) if camera_relative else None


def stage_pose(motion, frame: float):
    """World points ``(N, 3)`` of every prim of a :class:`~vdbflow.export.motion.MeshMotion` at ``frame``
    (a time code), in the order of ``motion.triangles``' indices."""
    return np.concatenate([p.world_points(float(frame)) for p in motion.prims])


def fastest_paths(
    paths_ws, camera, width: int, height: int, count: int, *, spacing: float = 0.06, among=None
) -> np.ndarray:
    """Indices of the ``count`` points whose paths are longest, at least ``spacing`` of the image's width
    apart on the picture (at the paths' last sample), longest first.

    Parameters
    ----------
    paths_ws : ndarray of shape (S, N, 3)
        Positions of N points at S times, oldest first.
    among : ndarray of shape (N,) bool or None
        Only these points are candidates.
    """
    p = np.asarray(paths_ws, np.float64)
    length = np.linalg.norm(np.diff(p, axis=0), axis=2).sum(axis=0)
    px = camera.world_to_pixel(p[-1], width, height)
    px = np.asarray(px[0] if isinstance(px, tuple) else px, np.float64)
    inside = np.all(np.isfinite(px), axis=1) & (px[:, 0] >= 0) & (px[:, 0] < width)
    inside &= (px[:, 1] >= 0) & (px[:, 1] < height)
    if among is not None:
        inside &= np.asarray(among, bool)
    chosen: list[int] = []
    for i in np.argsort(-length, kind="stable"):
        if len(chosen) >= count or length[i] <= 0:
            break
        if not inside[i]:
            continue
        if all(np.hypot(*(px[i] - px[j])) >= spacing * width for j in chosen):
            chosen.append(int(i))
    return np.array(chosen, np.int64)


def _prim_mask(motion, patterns):
    """Which of the motion's points belong to prims matching ``patterns`` (None: all)."""
    from ..adapters.usd.stage import prim_selected

    if not patterns:
        return None
    mask = np.zeros(int(motion.offsets[-1]), bool)
    for p, a, b in zip(motion.prims, motion.offsets[:-1], motion.offsets[1:]):
        mask[a:b] = prim_selected(p.path, patterns)
    if not mask.any():
        names = ", ".join(p.path for p in motion.prims)
        raise UsageError(f"--trail-prims {', '.join(patterns)}: no prim matches (the prims: {names})")
    return mask


def key_template(width: int, height: int, frame: float, *, plate: str = "plate.png") -> str:
    """The key drawing's template: an SVG of ``width x height`` pixels, ``data-frame`` = ``frame``.

    Two Inkscape layers: ``plate`` (locked, an ``<image>`` linking ``plate``) and an empty ``strokes``.
    """
    w, h = int(width), int(height)
    href = html.escape(plate, quote=True)
    return f"""<?xml version="1.0" encoding="UTF-8" standalone="no"?>
<!-- vdbflow key frame {frame:g}: draw in the layer "strokes"; `vdbflow advect` ignores the plate -->
<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink"
   xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape"
   xmlns:sodipodi="http://sodipodi.sourceforge.net/DTD/sodipodi-0.dtd"
   width="{w}" height="{h}" viewBox="0 0 {w} {h}" version="1.1" data-frame="{frame:g}">
  <sodipodi:namedview id="namedview" pagecolor="#404040" inkscape:document-units="px"
     inkscape:current-layer="strokes"/>
  <g id="plate" inkscape:groupmode="layer" inkscape:label="plate (frame {frame:g})"
     sodipodi:insensitive="true">
    <image id="plate-image" x="0" y="0" width="{w}" height="{h}" preserveAspectRatio="none"
       xlink:href="{href}" href="{href}"/>
  </g>
  <g id="strokes" inkscape:groupmode="layer" inkscape:label="strokes"/>
</svg>
"""


_EMPTY_LAYER = '<g id="strokes" inkscape:groupmode="layer" inkscape:label="strokes"/>'


def draw_in_template(key, paths, *, transform: str | None = None) -> None:
    """Draw into a template's empty ``strokes`` layer, as a script (or a test) would instead of a person.

    Parameters
    ----------
    key : path
        A ``key.svg`` written by :func:`write_plate` whose layer ``strokes`` is still empty.
    paths : sequence of (id, points, style)
        ``points`` an array of shape (M, 2) in the layer's coordinates (pixels, without ``transform``),
        drawn as a polyline; ``style`` the SVG ``style`` attribute (e.g. ``"fill:none;stroke:#fff;stroke-width:3"``).
    transform : str or None
        A ``transform`` on the layer (as Inkscape writes one when the layer is moved).
    """
    key = Path(key)
    text = key.read_text(encoding="utf-8")
    if _EMPTY_LAYER not in text:
        raise StrokeError(f"{key}: no empty layer 'strokes' to draw in (already drawn in, or not a template)")
    els = []
    for name, pts, style in paths:
        p = np.asarray(pts, np.float64).reshape(-1, 2)
        d = "M " + " L ".join(f"{x:.3f},{y:.3f}" for x, y in p)
        els.append(f'<path id="{html.escape(name, quote=True)}" d="{d}" style="{html.escape(style, quote=True)}"/>')
    move = f' transform="{html.escape(transform, quote=True)}"' if transform else ""
    layer = _EMPTY_LAYER[:-2] + f"{move}>" + "".join(els) + "</g>"
    write_text(key, text.replace(_EMPTY_LAYER, layer), suffix=key.suffix)


def write_plate(
    stage,
    camera,
    frame: float,
    out,
    *,
    size: tuple[int, int] = (960, 540),
    onion: int = 0,
    trails: int = 0,
    trail_seconds: float = 1.0,
    trail_prims=None,
) -> dict:
    """Write ``plate.png``, ``depth.exr`` and ``key.svg`` for ``frame`` of ``stage`` into ``out``.

    Parameters
    ----------
    stage : path or Usd.Stage
    camera : Camera or CameraTrack
        A track is taken at the frame's time (``frame / fps`` seconds).
    frame : float
        The key frame (a time code of the stage).
    out : path
        The folder (created).
    size : (int, int)
        Image width and height in pixels.
    onion : int
        Previous frames drawn faded behind the key frame's meshes.
    trails : int
        Points whose paths over the last ``trail_seconds`` are drawn.
    trail_prims : sequence of str or None
        ``fnmatch`` patterns of prim paths whose points the trails are chosen from (default: every prim's).

    Returns
    -------
    dict
        ``plate``, ``depth``, ``key`` (paths), ``trails`` (the points' indices), ``coverage`` (the fraction
        of the picture the meshes cover).
    """
    from ..adapters.oiio import write_image
    from ..draw.shade import draw_trails, shade_mesh
    from ..export.motion2d import render_motion_vectors

    w, h = (int(v) for v in size)
    if w < 1 or h < 1:
        raise UsageError(f"plate size {w} x {h}: both must be positive")
    if onion < 0 or trails < 0 or not trail_seconds > 0:
        raise UsageError("--onion and --trails must be >= 0 and the trail's seconds positive")
    motion = stage_meshes(stage)
    fps = motion.fps
    lo, hi = motion.time_range
    f = float(frame)
    if not lo - 1e-9 <= f <= hi + 1e-9:
        where = stage if isinstance(stage, (str, os.PathLike)) else "the stage"
        raise UsageError(f"{os.fspath(where)}: frame {f:g} is outside its animation (frames {lo:g}..{hi:g})")
    cam = camera.at(f / fps)
    tris = motion.triangles
    pts = stage_pose(motion, f)
    picture = np.zeros((h, w, 4), np.float32)
    for k in range(int(onion), 0, -1):  # the oldest first: nearer frames over it
        if f - k < lo - 1e-9:
            continue
        ghost = shade_mesh(stage_pose(motion, f - k), tris, cam, w, h)
        fade = 0.5 * (1.0 - k / (onion + 1.0))
        picture = ghost * fade + picture * (1.0 - ghost[..., 3:4] * fade)
    now = shade_mesh(pts, tris, cam, w, h)
    picture = now + picture * (1.0 - now[..., 3:4])
    chosen = np.zeros(0, np.int64)
    if trails:
        past = np.arange(max(lo, f - trail_seconds * fps), f + 1e-9, 0.5)
        if len(past) >= 2:
            paths = np.stack([stage_pose(motion, t) for t in past])
            chosen = fastest_paths(paths, cam, w, h, int(trails), among=_prim_mask(motion, trail_prims))
            trail_px = []
            for i in chosen:
                px = cam.world_to_pixel(paths[:, i], w, h)
                trail_px.append(np.asarray(px[0] if isinstance(px, tuple) else px))
            picture = draw_trails(picture, trail_px)
    picture = picture + np.array([*BACKGROUND, 1.0], np.float32) * (1.0 - picture[..., 3:4])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plate, depth_path, key = out / "plate.png", out / "depth.exr", out / "key.svg"
    write_image(plate, picture, colorspace="sRGB")
    _, depth = render_motion_vectors(pts, pts, tris, cam, cam, w, h)  # its depth AOV: the z-buffer
    write_image(depth_path, depth[..., None], channels=["Z"], dtype="float")
    write_text(key, key_template(w, h, f, plate=plate.name), suffix=key.suffix)
    return {
        "plate": plate,
        "depth": depth_path,
        "key": key,
        "trails": chosen,
        "coverage": float(np.isfinite(depth).mean()),
        "fps": fps,
        "camera": cam,
    }

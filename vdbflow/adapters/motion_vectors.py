"""Motion-vector images (OpenImageIO) <-> a one-layer motion cache: the file side of the 2D path.

This module owns reading and writing motion-vector EXRs (:func:`read_motion_vectors`,
:func:`write_motion_vectors`) and :func:`import_motion_vectors`, which turns a numbered
sequence of them into a motion cache (``motion.json`` + one ``.vdb`` per frame).  The
arrays-only half -- the grid of one image, the pixel camera, motion vectors rendered from
a mesh -- is :mod:`vdbflow.export.motion2d`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.errors import SequenceError
from ..core.transform import Transform
from ..export.motion2d import find_frames, motion_grid
from ..io.manifest import make_manifest, write_manifest
from ..io.vdb import write_grids
from .oiio import read_image, write_image

__all__ = ["read_motion_vectors", "write_motion_vectors", "import_motion_vectors"]

_CHANNEL_CHOICES = (
    ("motion.x", "motion.y"),
    ("motionvector.x", "motionvector.y"),
    ("mv.x", "mv.y"),
    ("vel.x", "vel.y"),
    ("x", "y"),
    ("r", "g"),
)


def read_motion_vectors(path, *, channels=None) -> np.ndarray:
    """The 2D motion vectors of one image, shape (H, W, 2) float32 (x, y as stored).

    ``channels`` names the two channels; by default the first of
    ``motion.x/y``, ``motionvector.x/y``, ``mv.x/y``, ``vel.x/y``, ``x/y``, ``R/G``.
    """
    px, names = read_image(path, error=SequenceError)
    lower = [n.lower() for n in names]
    choices = [tuple(c.lower() for c in channels)] if channels else _CHANNEL_CHOICES
    for cx, cy in choices:
        if cx in lower and cy in lower:
            # read_image associates alpha; motion vectors are data: undo it when there is an alpha
            mv = px[..., [lower.index(cx), lower.index(cy)]]
            if "a" in lower and lower.index("a") not in (lower.index(cx), lower.index(cy)):
                a = px[..., lower.index("a")][..., None]
                mv = np.where(a > 0, mv / np.where(a > 0, a, 1), mv)
            return np.ascontiguousarray(mv, dtype=np.float32)
    raise SequenceError(
        f"{path}: no motion-vector channels {choices[0] if channels else 'found'} "
        f"(channels: {', '.join(names)}); name them with --channels"
    )


def write_motion_vectors(path, mv, depth=None) -> None:
    """Write motion vectors (H, W, 2) as a float EXR with channels R, G, B (= 0)[, Z]."""
    m = np.asarray(mv, dtype=np.float32)
    chans = [m[..., 0], m[..., 1], np.zeros(m.shape[:2], np.float32)]
    names = ["R", "G", "B"]
    if depth is not None:
        chans.append(np.asarray(depth, dtype=np.float32))
        names.append("Z")
    write_image(path, np.stack(chans, axis=-1), channels=names, dtype="float")


def import_motion_vectors(
    pattern: str,
    out_dir,
    *,
    fps: float = 24.0,
    frames=None,
    channels=None,
    scale: float = 1.0,
    y_down: bool = False,
    progress: bool = False,
):
    """Write a one-layer motion cache (``CACHE/motion.json`` + one ``.vdb`` per frame).

    Parameters
    ----------
    pattern : str
        ``mv.%04d.exr`` style pattern.
    out_dir : path
        The cache folder.
    fps : float
    frames : (int, int) or None
        First and last frame (default: every matching file; frames must be contiguous).
    channels, scale, y_down
        As for :func:`read_motion_vectors` and :func:`motion_grid`.

    Returns
    -------
    vdbflow.io.manifest.Manifest
    """
    found = dict(find_frames(pattern))
    f0, f1 = (min(found), max(found)) if frames is None else (int(frames[0]), int(frames[1]))
    missing = [f for f in range(f0, f1 + 1) if f not in found]
    if missing:
        raise SequenceError(
            f"{pattern!r}: frames {missing[:5]}{'...' if len(missing) > 5 else ''} are missing from {f0}..{f1}"
        )
    xf = Transform.uniform(1.0, (0.5, 0.5, 0.0))
    man = make_manifest(
        out_dir,
        fps=fps,
        substeps=1,
        voxel_size=1.0,
        transform=xf,
        frames=(f0, f1),
        prims=(f"motion vectors {pattern}",),
        dilation=0,
    )
    size = None
    it = man.samples
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="import-mv", unit="frame")
    for s in it:
        mv = read_motion_vectors(found[s.frame], channels=channels)
        if size is None:
            size = mv.shape[:2]
        elif mv.shape[:2] != size:
            raise SequenceError(
                f"{found[s.frame]}: {mv.shape[1]} x {mv.shape[0]} pixels, the first frame had {size[1]} x {size[0]}"
            )
        meta = {
            "vdbflow_time": float(s.time),
            "vdbflow_frame": np.int32(s.frame),
            "vdbflow_substep": np.int32(0),
            "vdbflow_dt": float(man.dt),
            "vdbflow_fps": float(fps),
            "vdbflow_voxel_size": 1.0,
            "vdbflow_dilation": np.int32(0),
            "vdbflow_prims": man.prims[0],
            "vdbflow_image_width": np.int32(size[1]),
            "vdbflow_image_height": np.int32(size[0]),
        }
        g = motion_grid(mv, fps=fps, scale=scale, y_down=y_down, metadata=meta)
        s.path.parent.mkdir(parents=True, exist_ok=True)
        write_grids(s.path, [g])
    extra = {"image_size": [int(size[1]), int(size[0])], "space": "pixels"}
    man = dataclasses.replace(man, extra=extra)
    write_manifest(man)
    return man

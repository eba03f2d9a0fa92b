"""vdbflow: carry hand-drawn key-frame strokes through sparse OpenVDB velocity fields.

Layers, in dependency order (a module imports only from its own layer or those before it):

1. ``errors``, ``limits``                       -- the error root and the memory cap
2. ``transform``, ``grid``                      -- value types: Transform, SparseGrid
3. ``vdb``, ``manifest``                        -- the .vdb codec (numpy + zlib + blosc), motion.json
4. ``sampling``                                 -- BoxSampler-exact sampling on the leaf atlas
5. ``frames``, ``integrate``, ``window``, ``sequence``, ``inbetweening`` -- reference frames, RK
                                                   integrators, history window, streamed sequences,
                                                   two-key in-betweens
6. ``export``, ``scenes``, ``manifest_usd``     -- mesh motion -> velocity cache, the demo scene
7. ``camera``, ``strokes``, ``keyframes``, ``lift``, ``render_oiio`` -- cameras, NURBS strokes,
                                                   key-frame input, depth lifting, image files
8. ``render``, ``svg_out``, ``usd_curves``, ``preview``, ``motion2d``, ``result``, ``report``, ``metrics``
                                                -- outputs, the 2D path, advected results, reports
9. ``demo``, ``cli``, ``clidoc``, ``commands``  -- the demo and the ``vdbflow`` command

Adapters that import ``pxr``, ``OpenImageIO`` or ``openvdb`` live at the edge
(``*_usd``, ``*_oiio`` modules); the core never imports them.  Public names are
loaded on first use, so ``import vdbflow`` stays cheap.
"""

from __future__ import annotations

import importlib

from .errors import (  # noqa: F401
    CameraError,
    DependencyError,
    ExportError,
    FrameError,
    MemoryCapError,
    MetricsError,
    RenderError,
    SequenceError,
    StrokeError,
    TransformMismatchError,
    UnsupportedGridError,
    VdbflowError,
    VdbFormatError,
)

__version__ = "0.1.0"

# public name -> module that defines it (imported on first access)
_LAZY = {
    "Transform": "transform",
    "SparseGrid": "grid",
    "read_grids": "vdb",
    "read_grid": "vdb",
    "write_grids": "vdb",
    "read_header": "vdb",
    "sample": "sampling",
    "advect_points": "integrate",
    "HistoryWindow": "window",
    "Frame": "frames",
    "MotionSequence": "sequence",
    "advect_sequence": "sequence",
    "Trajectory": "sequence",
    "inbetween": "inbetweening",
    "Stroke": "strokes",
    "Stroke2D": "strokes",
    "StrokeStyle": "strokes",
    "Camera": "camera",
    "CameraTrack": "camera",
    "load_keyframe": "keyframes",
    "read_keyframe": "keyframes",
    "lift_strokes": "lift",
    "advect_keyframe": "result",
    "AdvectResult": "result",
    "load_result": "result",
    "save_result": "result",
    "render_frames": "render",
    "render_frame": "render",
    "coherence_metrics": "metrics",
    "result_metrics": "metrics",
    "CoherenceMetrics": "metrics",
}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'vdbflow' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_LAZY))

"""vdbflow: carry hand-drawn key-frame strokes through sparse OpenVDB velocity fields.

The subpackages are the layers; a module imports only from its own package or a lower layer
(``docs/architecture.md``):

* ``cli``       -- the ``vdbflow`` command, its subcommands and generated reference
* ``app``       -- use cases: advect a key frame into a result (``app.advect``), coherence metrics, the demo,
  its scene, its report
* ``adapters``  -- the edge: ``usd`` (pxr) and ``oiio`` (OpenImageIO)
* ``draw`` | ``export`` | ``field`` -- independent siblings: strokes to pictures; mesh motion to a
  velocity cache; sampling, reference frames, RK integration, windows, sequences, in-betweens
* ``io``        -- file formats: the .vdb codec, motion.json, key-frame input, the result .npz
* ``core``      -- errors, the memory cap, output files (umask), value types (Transform,
  SparseGrid, strokes, curves over time, cameras)

Only ``adapters`` imports ``pxr``, ``OpenImageIO`` or ``openvdb``.  Public names are
loaded on first use, so ``import vdbflow`` stays cheap.
"""

from __future__ import annotations

import importlib

from .core.errors import (  # noqa: F401
    BlenderError,
    CameraError,
    DependencyError,
    ExportError,
    FrameError,
    MemoryCapError,
    MetricsError,
    RenderError,
    ResultFileError,
    SequenceError,
    StrokeError,
    TransformMismatchError,
    UnsupportedGridError,
    UsageError,
    VdbflowError,
    VdbFormatError,
)

__version__ = "0.1.0"

# public name -> module that defines it (imported on first access)
_LAZY = {
    "Transform": "core.transform",
    "SparseGrid": "core.grid",
    "read_grids": "io.vdb",
    "read_grid": "io.vdb",
    "write_grids": "io.vdb",
    "read_header": "io.vdb",
    "sample": "field.sampling",
    "advect_points": "field.integrate",
    "HistoryWindow": "field.window",
    "Frame": "field.frames",
    "MotionSequence": "field.sequence",
    "advect_sequence": "field.sequence",
    "Trajectory": "field.sequence",
    "inbetween": "field.inbetweening",
    "array_motion": "export.motion",
    "export_motion": "adapters.usd.export",
    "stage_motion": "adapters.usd.stage",
    "camera_path": "adapters.usd.stage",
    "export_stage": "adapters.usd.stage",
    "Stroke": "core.strokes",
    "Stroke2D": "core.strokes",
    "StrokeStyle": "core.strokes",
    "Camera": "core.camera",
    "CameraTrack": "core.camera",
    "load_keyframe": "io.keyframes",
    "read_keyframe": "io.keyframes",
    "lift_strokes": "draw.lift",
    "advect_keyframe": "app.advect",
    "AdvectResult": "io.result",
    "load_result": "io.result",
    "save_result": "io.result",
    "render_frames": "app.render",
    "render_frame": "draw.render",
    "coherence_metrics": "app.metrics",
    "result_metrics": "app.metrics",
    "CoherenceMetrics": "app.metrics",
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

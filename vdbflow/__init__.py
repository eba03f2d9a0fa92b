"""vdbflow: carry hand-drawn key-frame strokes through sparse OpenVDB velocity fields.

The subpackages are the layers; a module imports only from its own package or a lower layer
(``docs/architecture.md``):

* ``cli``       -- the ``vdbflow`` command, its subcommands and generated reference
* ``app``       -- use cases: advect a key frame into a result, coherence metrics, the demo,
  its scene, its report
* ``adapters``  -- the edge: ``usd`` (pxr) and ``oiio`` (OpenImageIO)
* ``draw`` | ``export`` | ``field`` -- independent siblings: strokes to pictures; mesh motion to a
  velocity cache; sampling, reference frames, RK integration, windows, sequences, in-betweens
* ``io``        -- file formats: the .vdb codec, motion.json, key-frame input
* ``core``      -- errors, the memory cap, output files (umask), value types (Transform,
  SparseGrid, strokes, cameras)

Only ``adapters`` imports ``pxr``, ``OpenImageIO`` or ``openvdb``.  Public names are
loaded on first use, so ``import vdbflow`` stays cheap.  The flat module paths of
vdbflow 0.1 (``vdbflow.render``, ``vdbflow.keyframes``, ...) still import: they are
aliases of the modules' new homes (``_MOVED``).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

from .core.errors import (  # noqa: F401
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
    "Stroke": "core.strokes",
    "Stroke2D": "core.strokes",
    "StrokeStyle": "core.strokes",
    "Camera": "core.camera",
    "CameraTrack": "core.camera",
    "load_keyframe": "io.keyframes",
    "read_keyframe": "io.keyframes",
    "lift_strokes": "draw.lift",
    "advect_keyframe": "app.result",
    "AdvectResult": "app.result",
    "load_result": "app.result",
    "save_result": "app.result",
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


# vdbflow 0.1's flat module paths -> their homes since the layered layout (docs/architecture.md).
# ``import vdbflow.render`` gives the very module object of ``vdbflow.draw.render``.
_MOVED = {
    "vdbflow.errors": "vdbflow.core.errors",
    "vdbflow.limits": "vdbflow.core.limits",
    "vdbflow.files": "vdbflow.core.files",
    "vdbflow.transform": "vdbflow.core.transform",
    "vdbflow.grid": "vdbflow.core.grid",
    "vdbflow.strokes": "vdbflow.core.strokes",
    "vdbflow.camera": "vdbflow.core.camera",
    "vdbflow.vdb": "vdbflow.io.vdb",
    "vdbflow.manifest": "vdbflow.io.manifest",
    "vdbflow.keyframes": "vdbflow.io.keyframes",
    "vdbflow.sampling": "vdbflow.field.sampling",
    "vdbflow.frames": "vdbflow.field.frames",
    "vdbflow.integrate": "vdbflow.field.integrate",
    "vdbflow.window": "vdbflow.field.window",
    "vdbflow.sequence": "vdbflow.field.sequence",
    "vdbflow.inbetweening": "vdbflow.field.inbetweening",
    "vdbflow.motion2d": "vdbflow.export.motion2d",
    "vdbflow.export.stage_usd": "vdbflow.adapters.usd.stage",
    "vdbflow.lift": "vdbflow.draw.lift",
    "vdbflow.render": "vdbflow.draw.render",
    "vdbflow.svg_out": "vdbflow.draw.svg_out",
    "vdbflow.preview": "vdbflow.draw.preview",
    "vdbflow.camera_usd": "vdbflow.adapters.usd.camera",
    "vdbflow.manifest_usd": "vdbflow.adapters.usd.manifest",
    "vdbflow.usd_curves": "vdbflow.adapters.usd.curves",
    "vdbflow.render_oiio": "vdbflow.adapters.oiio",
    "vdbflow.result": "vdbflow.app.result",
    "vdbflow.demo": "vdbflow.app.demo",
    "vdbflow.scenes": "vdbflow.app.scenes",
    "vdbflow.report": "vdbflow.app.report",
    "vdbflow.metrics": "vdbflow.app.metrics",
    "vdbflow.commands": "vdbflow.cli.commands",
    "vdbflow.clidoc": "vdbflow.cli.clidoc",
}


def _moved_target(fullname: str) -> str | None:
    for old in (fullname, *(fullname.rsplit(".", k)[0] for k in range(1, fullname.count(".")))):
        new = _MOVED.get(old)
        if new is not None:
            return new + fullname[len(old) :]
    return None


class _MovedModule:
    """A meta-path finder and loader: an old module path gives the module at its new path."""

    def find_spec(self, fullname, path=None, target=None):
        if not fullname.startswith("vdbflow."):
            return None
        new = _moved_target(fullname)
        if new is None:
            return None
        return importlib.util.spec_from_loader(fullname, self, is_package=False)

    def create_module(self, spec):
        module = importlib.import_module(_moved_target(spec.name))
        spec.loader_state = module.__spec__
        return module

    def exec_module(self, module):
        # the import machinery gave the module the alias's spec; give it back its own
        module.__spec__ = module.__spec__.loader_state


if not any(isinstance(f, _MovedModule) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedModule())

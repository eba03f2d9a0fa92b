"""The one error root of vdbflow and its per-area subclasses.

The CLI turns any :class:`VdbflowError` into ``error: ...`` and exit status 1;
any other exception escaping the library is a bug.
"""

from __future__ import annotations


class VdbflowError(Exception):
    """Base of every error vdbflow raises on purpose."""


class VdbFormatError(VdbflowError):
    """A .vdb file is corrupt, truncated, of an unsupported kind, or cannot be written."""


class UnsupportedGridError(VdbFormatError):
    """One grid of a file uses a type the codec does not read (the others may still be read)."""


class TransformMismatchError(VdbflowError):
    """Two grids that must share an index space do not."""


class MemoryCapError(VdbflowError):
    """An operation would allocate more than the configured memory cap."""


class ExportError(VdbflowError):
    """Motion export failed (bad scene, bad settings)."""


class SequenceError(VdbflowError):
    """A motion sequence or manifest is incomplete or inconsistent."""


class ResultFileError(SequenceError):
    """An advection result file (.npz) cannot be read or written, or is not a vdbflow result.

    A :class:`SequenceError` subclass only because vdbflow 0.1 raised that for result files:
    ``except SequenceError`` keeps working; new code catches ``ResultFileError``."""


class UsageError(VdbflowError):
    """A command-line argument is malformed (the CLI prints it as ``error: ...``, exit status 1)."""


class StrokeError(VdbflowError):
    """A key-frame drawing or stroke file is malformed."""


class CameraError(VdbflowError):
    """A camera is missing or ill-defined."""


class FrameError(VdbflowError):
    """A reference frame is malformed (non-affine, singular or non-finite matrix) or cannot do what is asked."""


class RenderError(VdbflowError):
    """Writing an image, SVG, USD or preview output failed."""


class MetricsError(VdbflowError):
    """A coherence measure got input it cannot measure (bad shapes, sizes or names)."""


class DependencyError(VdbflowError):
    """An optional library needed by an adapter is missing; the message has the install hint."""


class BlenderError(VdbflowError):
    """Blender interchange (``vdbflow.blender``): a wrong object, layer or frame, or a stroke it cannot carry."""

"""The draw layer's defaults that the command line shows, in a module that imports nothing of vdbflow's
or numpy's.

``vdbflow advect``'s parser names them in its options' defaults and help without importing numpy
and the modules that use them (:mod:`vdbflow.draw.lift`, :mod:`vdbflow.draw.refit`, which take
them from here): building the parser imports no numpy.
"""

from __future__ import annotations

from types import MappingProxyType

__all__ = ["SNAP_TOLERANCE", "REFIT_DEFAULTS"]

#: a point outside the carrying field moves along its ray by at most this fraction of its depth
SNAP_TOLERANCE = 0.2

#: the refit's default settings (chosen by measurement, see docs/strokes.md): read-only, one mapping
#: shared by the parser, :class:`vdbflow.draw.refit.Refit` and ``refit_stroke``'s default arguments
REFIT_DEFAULTS = MappingProxyType(
    {
        "sample_spacing_px": 2.0,
        "smoothing": 0.5,
        "coherence": 0.5,
        "dynamic_points": True,
        "max_points_factor": 4.0,
        "stretch_split": 2.0,
    }
)

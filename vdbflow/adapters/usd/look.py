"""The look of a USD curve prim along its stroke: per-vertex ``displayColor`` and ``displayOpacity``.

``displayColor`` is linear sRGB, USD's rendering colour space: a style's sRGB-encoded colours are
decoded (:func:`vdbflow.core.strokes.linear_from_srgb`; :func:`~vdbflow.core.strokes.srgb_from_linear`
gives them back), as the Grease Pencil import does.

Shared by the NurbsCurves writer (:mod:`vdbflow.adapters.usd.curves`) and the Bezier BasisCurves
writer (:mod:`vdbflow.adapters.usd.basis`), which import it; it imports neither.  ``pxr`` is
imported lazily.
"""

from __future__ import annotations

import numpy as np

from ...core.deps import require_pxr
from ...core.strokes import linear_from_srgb

__all__ = ["vertex_look"]


def vertex_look(curve, style, params, code=None) -> None:
    """A curve prim's ``displayColor`` and ``displayOpacity`` per vertex (``vertex`` interpolation) at
    the vertices' curve parameters ``params`` (V,), at time ``code`` (None: not time-sampled), for
    those that ``style`` varies along the stroke (its ``color_profile``; its ``profile``'s opacity)."""
    UsdGeom, Vt = require_pxr("writing USD curves", "UsdGeom", "Vt")
    u = np.asarray(params, np.float64)
    put = []
    if style.color_profile is not None:
        put.append(
            (
                curve.CreateDisplayColorPrimvar,
                Vt.Vec3fArray.FromNumpy(linear_from_srgb(style.colors_at(u)).astype(np.float32)),
            )
        )
    if style.profile is not None:
        a = np.clip(style.opacity * style.factors_at(u)[1], 0.0, 1.0)
        put.append((curve.CreateDisplayOpacityPrimvar, Vt.FloatArray.FromNumpy(a.astype(np.float32))))
    for make, value in put:
        pv = make(UsdGeom.Tokens.vertex)
        if code is None:
            pv.Set(value)
        else:
            pv.Set(value, code)

"""USD adapter: a prim's transform over time, ancestors included (what the stage reader and the skinning share).

Owns :func:`xform_times` (the time codes where the prim's or an ancestor's transform is authored),
:func:`xform_varying` and :func:`column_matrix` (``Gf.Matrix4d`` to a column-vector numpy matrix).
``pxr`` is imported on first use, by the callers' ``require_pxr``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["xform_times", "xform_varying", "column_matrix"]


def _ancestors(prim):
    """``prim`` and its ancestors up to (not including) the pseudo-root, as ``UsdGeom.Xformable``s."""
    from pxr import UsdGeom

    p = prim
    while p and not p.IsPseudoRoot():
        x = UsdGeom.Xformable(p)
        if x:
            yield x
        p = p.GetParent()


def xform_times(prim) -> list[float]:
    """Sorted time codes where ``prim``'s or an ancestor's transform has samples."""
    out: set[float] = set()
    for x in _ancestors(prim):
        out.update(float(t) for t in x.GetTimeSamples())
    return sorted(out)


def xform_varying(prim) -> bool:
    """Whether ``prim``'s local-to-world transform might change over time."""
    return any(x.TransformMightBeTimeVarying() for x in _ancestors(prim))


def column_matrix(m) -> np.ndarray:
    """Gf.Matrix4d (row vectors) -> column-vector numpy matrix."""
    return np.array(m, dtype=np.float64).T

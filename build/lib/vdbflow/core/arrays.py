"""Read-only arrays: the frozen value types and the numba kernels' one-signature inputs."""

from __future__ import annotations

import numpy as np

__all__ = ["frozen", "readonly_view"]


def frozen(a) -> np.ndarray:
    """``a`` as a C-contiguous array marked read-only; an array already contiguous is frozen in place
    (for arrays handed over to a value object)."""
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def readonly_view(a, *shape) -> np.ndarray:
    """A read-only C-contiguous view of ``a`` (reshaped to ``shape`` if given); ``a`` itself stays writable.

    One array type per dtype whatever the input's flags, so a numba kernel compiles once."""
    v = np.ascontiguousarray(a)
    v = (v.reshape(shape) if shape else v).view()
    v.setflags(write=False)
    return v

"""Read-only arrays (the frozen value types and the numba kernels' one-signature inputs), and
``.npz`` files whose arrays are compressed only where that pays."""

from __future__ import annotations

import zipfile
import zlib

import numpy as np

__all__ = ["frozen", "readonly_view", "write_npz"]

#: bytes of an array's start that decide whether it is compressed, and the ratio that must be beaten
#: (32 KiB tell positions from runs as 256 KiB did: on the demo's result the same members deflated,
#: the same file, its probes 12.5 -> 3.3 ms)
_PROBE_BYTES = 1 << 15
_WORTH = 0.8
#: deflate's level for the members that are compressed: 1, zlib's fastest (what compresses here is
#: runs: a result's knots and weights, 5.5 MB on the demo, deflate in 14 ms at level 1 against 27 ms
#: at zlib's default 6, to 55 KB instead of 37 KB)
_LEVEL = 1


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


def _compresses(a: np.ndarray) -> bool:
    """Whether deflate makes ``a`` smaller by a useful amount, judged on its first bytes at level 1
    (floating-point positions barely compress: deflating them only costs time, on writing and on
    every read)."""
    if a.nbytes <= 4096:
        return True
    probe = np.ascontiguousarray(a.reshape(-1)[: max(1, _PROBE_BYTES // max(1, a.itemsize))]).view(np.uint8)
    return len(zlib.compress(probe.tobytes(), 1)) < _WORTH * probe.size


def _at_level(info: zipfile.ZipInfo, level: int) -> None:
    """Have ``ZipFile.open`` deflate ``info``'s member at ``level``: it writes a ``ZipInfo`` at that
    info's own level, public as ``compress_level`` from Python 3.13, private (``_compresslevel``)
    before.  Where neither can be set, the member is deflated at zlib's default level (a larger
    file, never a lost one)."""
    try:
        if hasattr(zipfile.ZipInfo, "compress_level"):
            info.compress_level = level
        else:
            info._compresslevel = level
    except AttributeError:
        pass


def write_npz(path, arrays: dict, *, deflate: bool = True) -> None:
    """Write ``arrays`` (name -> array) as an ``.npz`` that ``numpy.load`` reads (one ``.npy``
    member per array, no pickles), like ``numpy.savez_compressed`` but with each member deflated
    only if its first bytes compress to less than 80 % (at deflate's fastest level, 1); the others
    are stored.  ``deflate=False``: every member stored (a file read far more often than written,
    where inflating would cost more than the bytes saved).  Members carry a fixed date, so the same
    arrays give the same bytes."""
    with zipfile.ZipFile(path, "w", allowZip64=True) as zf:
        for name, value in arrays.items():
            a = np.asanyarray(value)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED if deflate and _compresses(a) else zipfile.ZIP_STORED
            _at_level(info, _LEVEL)
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, a, allow_pickle=False)

"""What the fuzzer feeds: one function per reader, each taking the bytes of a file.

A target returns normally or raises a :class:`vdbflow.VdbflowError` subclass;
anything else (another exception, a crash, a hang, memory over the cap) is a
failure of the reader.  Readers that take a path get a temporary file.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

#: target name -> (file suffix, corpus sub-folder)
TARGETS = {
    "vdb": ".vdb",
    "svg": ".svg",
    "json": ".json",
    "npz": ".npz",
}

_TMP = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


def _as_file(data: bytes, suffix: str) -> str:
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="vdbflow-fuzz-", dir=_TMP)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return path


def _vdb(data: bytes, path: str) -> None:
    from vdbflow import sample
    from vdbflow.field.sampling import check_finite
    from vdbflow.io.vdb import decode_grids, decode_headers, read_grid, read_header

    decode_headers(data, name=path)
    read_header(path)  # the mmap + seek path
    grids = decode_grids(data, name=path, skip_unsupported=True)
    try:
        read_grid(path)  # the select path (first grid only)
    except Exception as exc:  # an unsupported first grid is a VdbflowError; re-raise the rest
        from vdbflow import VdbflowError

        if not isinstance(exc, VdbflowError):
            raise
    for g in grids:
        g.coords()
        assert g.index_bbox is None or g.index_bbox.shape == (2, 3)
        if g.components == 3 and np.issubdtype(g.dtype, np.floating):
            check_finite(g, path)  # what advection checks first
        if g.components in (1, 3) and g.value_type not in ("bool", "mask") and g.active_voxel_count:
            c = g.coords()[:: max(1, g.active_voxel_count // 64)].astype(np.float64) + 0.25
            sample(g, g.transform.index_to_world(c), method="trilinear")


def _svg(data: bytes, path: str) -> None:
    import warnings

    from vdbflow.io.keyframes import read_svg

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # dropped-element warnings are expected here
        read_svg(path)


def _json(data: bytes, path: str) -> None:
    from vdbflow.io.keyframes import read_strokes_json

    read_strokes_json(path)


def _npz(data: bytes, path: str) -> None:
    from vdbflow.io.result import load_result

    res = load_result(path)
    res.frame_list()


_RUN = {"vdb": _vdb, "svg": _svg, "json": _json, "npz": _npz}


def run(target: str, data: bytes) -> None:
    """Feed ``data`` to ``target``'s reader (through a temporary file)."""
    path = _as_file(data, TARGETS[target])
    try:
        _RUN[target](data, path)
    finally:
        os.unlink(path)


def warm_up() -> None:
    """Import every reader and compile its kernels once (before forking workers), for every
    value type a mutated file may hold -- a child compiling a kernel would look like a hang."""
    import vdbflow.io.result  # noqa: F401
    import vdbflow.io.keyframes  # noqa: F401
    import vdbflow.io.vdb  # noqa: F401
    from vdbflow import SparseGrid, Transform, sample
    from vdbflow.field.sampling import check_finite

    ijk = np.array([[0, 0, 0], [1, 0, 0]])
    for vt, shape in (
        ("float", ()),
        ("double", ()),
        ("int32", ()),
        ("int64", ()),
        ("vec3s", (3,)),
        ("vec3d", (3,)),
        ("vec3i", (3,)),
    ):
        from vdbflow.core.grid import VALUE_TYPES

        g = SparseGrid.from_coords(
            ijk, np.ones((2, *shape), VALUE_TYPES[vt][0]), transform=Transform.uniform(0.5), value_type=vt
        )
        sample(g, np.array([[0.1, 0.0, 0.0]]), method="trilinear")
        if np.issubdtype(g.dtype, np.floating):
            check_finite(g, "warm-up")

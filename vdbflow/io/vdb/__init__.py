"""The .vdb file codec: OpenVDB files <-> :class:`~vdbflow.SparseGrid` (numpy + zlib + blosc).

Owns the public reading and writing functions; the format details live in
``_format`` (constants, :class:`GridHeader`), ``_reader`` and ``_writer``.
It never imports ``pyopenvdb`` (that is only the oracle of the tests).
See docs/vdb-codec.md for what is supported and how values map.
"""

from __future__ import annotations

from ...core.errors import VdbFormatError
from ...core.grid import SparseGrid
from ._format import GridHeader
from ._reader import _headers_by_decoding, read_grids_impl, read_header_impl
from ._writer import encode_file, write_grids_impl

__all__ = [
    "read_grids",
    "read_grid",
    "write_grids",
    "read_header",
    "GridHeader",
    "encode_file",
    "decode_grids",
    "decode_headers",
]


def read_grids(path, *, skip_unsupported: bool = False) -> list[SparseGrid]:
    """Read every grid of an OpenVDB file, in file order.

    Parameters
    ----------
    path : str or os.PathLike
    skip_unsupported : bool, keyword-only
        Leave out grids of types the codec does not read (point data, custom
        types, frustum transforms) instead of raising.

    Returns
    -------
    list of SparseGrid
        Grids sharing a tree in the file (instances) share their arrays.

    Raises
    ------
    UnsupportedGridError
        A grid of an unsupported type (unless ``skip_unsupported``).
    VdbFormatError
        The file is missing, truncated, corrupt or of an unsupported version.
    """
    return read_grids_impl(path, skip_unsupported=skip_unsupported)


def read_grid(path, name: str | None = None) -> SparseGrid:
    """Read one grid: the first one, or the first one called ``name``.

    Only that grid's tree is decoded.  Raises :class:`VdbFormatError` naming
    the grids present when there is no such grid.
    """
    found: list[str] = []

    def select(records):
        nonlocal found
        found = [r.header.name for r, _t in records]
        for k, (r, _t) in enumerate(records):
            if name is None or r.header.name == name:
                return [k]
        return []

    grids = read_grids_impl(path, select=select)
    if not grids:
        what = "no grids" if not found else "no grid named " + repr(name)
        raise VdbFormatError(f"{path}: {what} (grids in the file: {found})")
    return grids[0]


def read_header(path) -> list[GridHeader]:
    """Per grid: names, value type, transform, class, vector type and metadata, without the trees.

    Uses the file's grid offsets to seek past each tree, so it costs a few
    small reads however large the file.  Unsupported grid types are listed
    too (their ``value_type`` is None).
    """
    return read_header_impl(path)


def write_grids(path, grids, *, compression: str = "blosc", half: bool = False, file_uuid: str | None = None) -> None:
    """Write grids to an OpenVDB file (format version 224), atomically.

    Parameters
    ----------
    path : str or os.PathLike
    grids : iterable of SparseGrid
        Written in order; grids sharing their arrays are written as instances.
    compression : {"blosc", "zip", "none"}, keyword-only
        Block compression; active-mask compression is always on.
    half : bool, keyword-only
        Store real values (float, double, vec3s, vec3d) as 16-bit floats
        (OpenVDB's ``saveFloatAsHalf``).
    file_uuid : str or None, keyword-only
        None (default): the file's UUID is derived from its content (grids,
        metadata, compression), so equal grids give byte-equal files;
        ``"random"``: a random one (what OpenVDB writes); or a UUID string.

    The data go to a temporary file in the same folder, fsynced, then renamed
    over ``path``.
    """
    write_grids_impl(path, grids, compression=compression, half=half, file_uuid=file_uuid)


def decode_grids(data: bytes, *, name: str = "<memory>", skip_unsupported: bool = False) -> list[SparseGrid]:
    """:func:`read_grids` on the bytes of a file held in memory (``name`` labels errors)."""
    return read_grids_impl(name, skip_unsupported=skip_unsupported, data=bytes(data))


def decode_headers(data: bytes, *, name: str = "<memory>") -> list[GridHeader]:
    """:func:`read_header` on the bytes of a file held in memory (``name`` labels errors)."""
    return _headers_by_decoding(name, bytes(data))

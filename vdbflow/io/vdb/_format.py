"""Constants and small value types of the OpenVDB file format (versions 222-224).

Owns: the compression flags, the per-node mask-compression modes, the table of
grid value types the codec reads and writes, the leaf record of bit grids, the standard grid-metadata keys,
and :class:`GridHeader` (what :func:`vdbflow.io.vdb.read_header` returns).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ...core.transform import Transform

MAGIC = 0x56444220  # "VDB " as a little-endian int64
FILE_VERSION = 224  # written by this codec (OpenVDB 10's format)
MIN_FILE_VERSION = 222  # per-grid compression and per-node mask compression
LIBRARY_VERSION = (10, 0)

COMPRESS_NONE = 0x0
COMPRESS_ZIP = 0x1
COMPRESS_ACTIVE_MASK = 0x2
COMPRESS_BLOSC = 0x4

# per-node metadata byte written before a node's values (mask compression)
NO_MASK_OR_INACTIVE_VALS = 0  # inactive values are +background
NO_MASK_AND_MINUS_BG = 1  # inactive values are -background
NO_MASK_AND_ONE_INACTIVE_VAL = 2  # inactive values share one stored value
MASK_AND_NO_INACTIVE_VALS = 3  # a selection mask picks -background / +background
MASK_AND_ONE_INACTIVE_VAL = 4  # a selection mask picks background / one stored value
MASK_AND_TWO_INACTIVE_VALS = 5  # a selection mask picks between two stored values
NO_MASK_AND_ALL_VALS = 6  # every value is stored

# a leaf of a bit grid as one record: its value mask (512 bits, little-endian bit order), its
# origin and, for bool grids, its value bits (a mask grid's values are its mask)
_MASK_LEAF = [("m", "u1", (64,)), ("o", "<i4", (3,))]
BIT_LEAF_RECORDS = {"mask": np.dtype(_MASK_LEAF), "bool": np.dtype(_MASK_LEAF + [("v", "u1", (64,))])}

HALF_SUFFIX = "_HalfFloat"
NAME_SEP = "\x1e"  # separates a grid name from the index that makes it unique
TREE_SUFFIX = "_5_4_3"

# log2 of the node dimensions of the standard tree: leaf 3, internal 4, internal 5
LEAF_LOG2 = 3
INTERNAL1_LOG2 = 4  # 16^3 children of 8^3 voxels -> spans 128
INTERNAL2_LOG2 = 5  # 32^3 children of 128^3 voxels -> spans 4096


@dataclass(frozen=True)
class ValueTypeInfo:
    """How one grid value type is laid out in a file."""

    name: str  # vdbflow value type (SparseGrid.value_type)
    dtype: np.dtype  # element dtype of one component, little endian
    components: int
    real: bool  # may be saved as half floats

    @property
    def native(self) -> np.dtype:
        """The in-memory dtype of SparseGrid values (bool for bool and mask grids)."""
        return np.dtype(np.bool_) if self.name in ("bool", "mask") else np.dtype(self.dtype.type)

    @property
    def itemsize(self) -> int:
        """Bytes of one value at full precision."""
        return self.dtype.itemsize * self.components


def _vt(name, dt, comps, real):
    return ValueTypeInfo(name, np.dtype(dt), comps, real)


#: file value-type token ("Tree_<token>_5_4_3") -> layout
VALUE_TYPES: dict[str, ValueTypeInfo] = {
    "float": _vt("float", "<f4", 1, True),
    "double": _vt("double", "<f8", 1, True),
    "int32": _vt("int32", "<i4", 1, False),
    "int64": _vt("int64", "<i8", 1, False),
    "bool": _vt("bool", "u1", 1, False),
    "mask": _vt("mask", "u1", 1, False),
    "vec3s": _vt("vec3s", "<f4", 3, True),
    "vec3d": _vt("vec3d", "<f8", 3, True),
    "vec3i": _vt("vec3i", "<i4", 3, False),
}

GRID_CLASS_STRINGS = ("unknown", "level set", "fog volume", "staggered")
VECTOR_TYPE_STRINGS = (
    "invariant",
    "covariant",
    "covariant normalize",
    "contravariant relative",
    "contravariant absolute",
)

#: grid metadata keys that become SparseGrid fields or are regenerated on write
STANDARD_KEYS = frozenset(
    {
        "class",
        "name",
        "vector_type",
        "file_bbox_min",
        "file_bbox_max",
        "file_mem_bytes",
        "file_voxel_count",
        "file_compression",
        "file_delayed_load",
        "is_saved_as_half_float",
    }
)


def compression_to_string(flags: int) -> str:
    """OpenVDB's wording of a compression flag set ("blosc + active values", "none")."""
    if flags == COMPRESS_NONE:
        return "none"
    parts = []
    if flags & COMPRESS_ZIP:
        parts.append("zip")
    if flags & COMPRESS_BLOSC:
        parts.append("blosc")
    if flags & COMPRESS_ACTIVE_MASK:
        parts.append("active values")
    return " + ".join(parts)


@dataclass(frozen=True)
class GridHeader:
    """What a file says about one grid, read without its tree.

    Attributes
    ----------
    name : str
        The grid name (the ``name`` metadata, else the descriptor name without
        its uniqueness suffix).
    unique_name : str
        The descriptor name as stored in the file (unique within the file).
    grid_type : str
        The stored tree type, e.g. ``"Tree_vec3s_5_4_3"`` (without ``_HalfFloat``).
    value_type : str or None
        vdbflow's value type name, or None when the codec does not read this type.
    saved_as_half : bool
        True when real values are stored as 16-bit floats.
    instance_parent : str
        Unique name of the grid whose tree this one shares ("" if none).
    transform : Transform or None
        None when the file uses a map the codec does not read (e.g. a frustum).
    map_type : str
        The stored map type name (also for unsupported maps).
    grid_class, vector_type : str, str or None
    metadata : Mapping[str, Any]
        Typed user metadata (the standard keys removed).
    file_metadata : Mapping[str, Any]
        The standard keys as stored (``file_bbox_min`` ... ), for inspection.
    compression : str
        The grid's compression, e.g. ``"blosc + active values"``.
    background : Any
        The tree's background value (None for unsupported types).
    file_version : int
        The file format version.
    """

    name: str
    unique_name: str
    grid_type: str
    value_type: str | None
    saved_as_half: bool
    instance_parent: str
    transform: Transform | None
    map_type: str
    grid_class: str
    vector_type: str | None
    metadata: Mapping[str, Any]
    file_metadata: Mapping[str, Any]
    compression: str
    background: Any
    file_version: int
    # byte offsets in the file (grid start, tree start, grid end)
    offsets: tuple[int, int, int] = field(default=(0, 0, 0), repr=False)

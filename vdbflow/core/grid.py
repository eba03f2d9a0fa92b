"""`SparseGrid`: a sparse OpenVDB-style grid held as a leaf atlas.

The sparse data are

* leaves: ``leaf_origins (L, 3) int32`` in global index space (multiples of 8),
  ``leaf_values (L, 8, 8, 8[, 3])`` and ``leaf_masks (L, 8, 8, 8) bool`` (active
  voxels).  ``leaf_values[l, x, y, z]`` is the value of voxel
  ``leaf_origins[l] + (x, y, z)`` -- the memory order of an OpenVDB leaf buffer;
* active tiles of internal and root nodes, kept unexpanded:
  ``tile_origins (T, 3) int32``, ``tile_sizes (T,) int32`` (edge length in voxels:
  8, 128 or 4096 for the standard 5-4-3 tree) and ``tile_values (T[, 3])``.

Index coordinates are OpenVDB's own global coordinates, never offsets that
depend on a frame's bounding box: this is the *stable index*.  Leaves and tiles
do not overlap.  Grids are frozen; operations return new grids.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .errors import VdbflowError
from ._leafwalk import active_coords, active_values
from .arrays import frozen
from .keys import KEY_BIAS, pack_keys, unpack_keys
from .limits import check_allocation
from .transform import Transform

LEAF_DIM = 8

#: (512, 3) int32: the (x, y, z) of each linear offset in a leaf, OpenVDB's order (x major)
LEAF_OFFSETS = (
    np.stack(np.meshgrid(np.arange(8), np.arange(8), np.arange(8), indexing="ij"), axis=-1)
    .reshape(512, 3)
    .astype(np.int32)
)
LEAF_OFFSETS.setflags(write=False)

#: value type name -> (numpy dtype, components)
VALUE_TYPES: dict[str, tuple[np.dtype, int]] = {
    "float": (np.dtype(np.float32), 1),
    "double": (np.dtype(np.float64), 1),
    "int32": (np.dtype(np.int32), 1),
    "int64": (np.dtype(np.int64), 1),
    "bool": (np.dtype(np.bool_), 1),
    "mask": (np.dtype(np.bool_), 1),
    "vec3s": (np.dtype(np.float32), 3),
    "vec3d": (np.dtype(np.float64), 3),
    "vec3i": (np.dtype(np.int32), 3),
}

GRID_CLASSES = ("unknown", "level set", "fog volume", "staggered")
VECTOR_TYPES = (
    "invariant",
    "covariant",
    "covariant normalize",
    "contravariant relative",
    "contravariant absolute",
)


def value_type_for(values: np.ndarray) -> str:
    """The value type name for an array of values of shape (N,) or (N, 3)."""
    v = np.asarray(values)
    comps = 3 if v.ndim == 2 and v.shape[1] == 3 else 1
    if v.ndim == 2 and comps != 3 or v.ndim > 2:
        raise VdbflowError(f"values must have shape (N,) or (N, 3), got {v.shape}")
    for name, (dt, c) in VALUE_TYPES.items():
        if name != "mask" and dt == v.dtype and c == comps:
            return name
    raise VdbflowError(f"no grid value type for dtype {v.dtype} with {comps} component(s)")


def leaf_keys(leaf_ijk: np.ndarray) -> np.ndarray:
    """Pack integer leaf coordinates (``ijk >> 3``, shape (N, 3)) into sortable int64 keys.

    Exact for leaf coordinates within +-2**20 (index coordinates within +-2**23);
    a wider range raises :class:`VdbflowError`.
    """
    c = np.asarray(leaf_ijk, dtype=np.int64)
    if c.size and (c.min() < -KEY_BIAS or c.max() >= KEY_BIAS):
        raise VdbflowError("index coordinates beyond +-8M voxels are not supported")
    return pack_keys(c)


def keys_to_leaf(keys: np.ndarray) -> np.ndarray:
    """Inverse of :func:`leaf_keys`: (N,) int64 -> (N, 3) int64 leaf coordinates."""
    return unpack_keys(keys)


def _tile_arrays(name: str, what: str, origins, sizes, values, vshape: tuple, dt):
    """A grid's tiles of one kind (``what``: "tile", "inactive tile") as ``(origins (T, 3) int32,
    sizes (T,) int32, values (T, *vshape) dt)``, empty where None; VdbflowError if they do not match."""
    o = np.zeros((0, 3), np.int32) if origins is None else np.asarray(origins, np.int32).reshape(-1, 3)
    n = len(o)
    s = np.zeros(0, np.int32) if sizes is None else np.asarray(sizes, np.int32).reshape(-1)
    v = np.zeros((0, *vshape), dt) if values is None else np.asarray(values, dtype=dt)
    if s.shape != (n,) or v.shape != (n, *vshape):
        raise VdbflowError(f"grid {name!r}: {what} arrays do not match ({n} origins)")
    return o, s, v


@dataclass(frozen=True, eq=False)
class SparseGrid:
    """A sparse grid: metadata, a transform and a leaf atlas (see the module docstring)."""

    name: str
    transform: Transform
    value_type: str
    leaf_origins: np.ndarray
    leaf_values: np.ndarray
    leaf_masks: np.ndarray
    background: Any = None
    tile_origins: np.ndarray | None = None
    tile_sizes: np.ndarray | None = None
    tile_values: np.ndarray | None = None
    grid_class: str = "unknown"
    vector_type: str | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)
    #: inactive tiles whose value is not the background (a level set's interior, -background):
    #: kept through read and write so the inside stays inside; sampling never sees them
    inactive_tile_origins: np.ndarray | None = None
    inactive_tile_sizes: np.ndarray | None = None
    inactive_tile_values: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.value_type not in VALUE_TYPES:
            raise VdbflowError(f"unknown value type {self.value_type!r}")
        if self.grid_class not in GRID_CLASSES:
            raise VdbflowError(f"unknown grid class {self.grid_class!r}; expected one of {GRID_CLASSES}")
        if self.vector_type is not None and self.vector_type not in VECTOR_TYPES:
            raise VdbflowError(f"unknown vector type {self.vector_type!r}; expected one of {VECTOR_TYPES}")
        if not isinstance(self.transform, Transform):
            raise VdbflowError("a grid needs a vdbflow.Transform")
        dt, comps = VALUE_TYPES[self.value_type]
        vshape = () if comps == 1 else (comps,)
        origins = np.asarray(self.leaf_origins, dtype=np.int32).reshape(-1, 3)
        n = len(origins)
        values = np.asarray(self.leaf_values, dtype=dt)
        masks = np.asarray(self.leaf_masks, dtype=np.bool_)
        if values.shape != (n, 8, 8, 8, *vshape) or masks.shape != (n, 8, 8, 8):
            raise VdbflowError(
                f"grid {self.name!r}: leaf arrays have shapes {values.shape} / {masks.shape}, "
                f"expected {(n, 8, 8, 8, *vshape)} / {(n, 8, 8, 8)}"
            )
        if n and np.any(origins & 7):
            raise VdbflowError(f"grid {self.name!r}: leaf origins must be multiples of 8")
        bg = np.zeros(vshape, dt) if self.background is None else np.asarray(self.background, dtype=dt)
        if bg.shape != vshape:
            raise VdbflowError(f"grid {self.name!r}: background has shape {bg.shape}, expected {vshape}")
        t_o, t_s, t_v = _tile_arrays(
            self.name, "tile", self.tile_origins, self.tile_sizes, self.tile_values, vshape, dt
        )
        nt = len(t_o)
        if nt and (np.any(t_s <= 0) or np.any(t_o % t_s[:, None])):
            raise VdbflowError(f"grid {self.name!r}: tile origins must be multiples of their sizes")
        i_o, i_s, i_v = _tile_arrays(
            self.name,
            "inactive tile",
            self.inactive_tile_origins,
            self.inactive_tile_sizes,
            self.inactive_tile_values,
            vshape,
            dt,
        )
        ni = len(i_o)
        if ni and (np.any(~np.isin(i_s, (8, 128, 4096))) or np.any(i_o % i_s[:, None])):
            raise VdbflowError(
                f"grid {self.name!r}: inactive tiles must be 8, 128 or 4096 voxels wide, at multiples of their size"
            )
        for k, v in (
            ("leaf_origins", origins),
            ("leaf_values", values),
            ("leaf_masks", masks),
            ("tile_origins", t_o),
            ("tile_sizes", t_s),
            ("tile_values", t_v),
            ("inactive_tile_origins", i_o),
            ("inactive_tile_sizes", i_s),
            ("inactive_tile_values", i_v),
        ):
            object.__setattr__(self, k, frozen(v))
        bg.setflags(write=False)
        object.__setattr__(self, "background", bg)
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_coords(
        cls,
        ijk,
        values,
        *,
        transform: Transform,
        name: str = "",
        background=None,
        metadata=None,
        grid_class: str | None = None,
        vector_type: str | None = None,
        value_type: str | None = None,
    ) -> "SparseGrid":
        """Build a grid whose active voxels are ``ijk`` (N, 3) with ``values`` (N,) or (N, 3).

        Inactive voxels inside a leaf hold the background.  Where a coordinate
        repeats, the last value wins.  The value type follows the dtype
        (float32 -> ``float``, (N, 3) float32 -> ``vec3s``, ...) unless given.
        """
        ijk = np.asarray(ijk)
        if ijk.ndim != 2 or ijk.shape[1] != 3 or not np.issubdtype(ijk.dtype, np.integer):
            raise VdbflowError(f"ijk must be an integer array of shape (N, 3), got {ijk.dtype} {ijk.shape}")
        values = np.asarray(values)
        if len(values) != len(ijk):
            raise VdbflowError(f"{len(ijk)} coordinates but {len(values)} values")
        vt = value_type or value_type_for(values)
        dt, comps = VALUE_TYPES[vt]
        vshape = () if comps == 1 else (comps,)
        values = values.astype(dt, copy=False).reshape(len(ijk), *vshape)
        ijk = ijk.astype(np.int64)
        lk = leaf_keys(ijk >> 3)
        ukeys, inverse = np.unique(lk, return_inverse=True)
        n = len(ukeys)
        check_allocation(n * 512 * (dt.itemsize * comps + 1), f"grid {name!r} ({n} leaves)")
        origins = (keys_to_leaf(ukeys) << 3).astype(np.int32)
        bg = np.zeros(vshape, dt) if background is None else np.asarray(background, dt)
        leaf_values = np.empty((n, 8, 8, 8, *vshape), dt)
        leaf_values[...] = bg
        masks = np.zeros((n, 8, 8, 8), np.bool_)
        local = ijk & 7
        leaf_values[inverse, local[:, 0], local[:, 1], local[:, 2]] = values
        masks[inverse, local[:, 0], local[:, 1], local[:, 2]] = True
        return cls(
            name=name,
            transform=transform,
            value_type=vt,
            leaf_origins=origins,
            leaf_values=leaf_values,
            leaf_masks=masks,
            background=bg,
            grid_class=grid_class or "unknown",
            vector_type=vector_type,
            metadata=metadata or {},
        )

    def replace(self, **changes) -> "SparseGrid":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- sizes ------------------------------------------------------------------------
    @property
    def components(self) -> int:
        return VALUE_TYPES[self.value_type][1]

    @property
    def dtype(self) -> np.dtype:
        return VALUE_TYPES[self.value_type][0]

    @property
    def leaf_count(self) -> int:
        return len(self.leaf_origins)

    @property
    def tile_count(self) -> int:
        return len(self.tile_origins)

    @property
    def active_voxel_count(self) -> int:
        tiles = int(np.sum(self.tile_sizes.astype(np.int64) ** 3))
        return self._leaf_active_count() + tiles

    # -- voxel access ---------------------------------------------------------------------
    def _tile_expansion_size(self) -> int:
        n = int(np.sum(self.tile_sizes.astype(np.int64) ** 3))
        check_allocation(
            n * (12 + self.dtype.itemsize * self.components),
            f"expanding the {self.tile_count} active tiles of grid {self.name!r}",
        )
        return n

    def _leaf_active_count(self) -> int:
        """Active voxels in leaves (counted once: the grid is frozen)."""
        n = self.__dict__.get("_n_leaf_active")
        if n is None:
            n = int(np.count_nonzero(self.leaf_masks))
            object.__setattr__(self, "_n_leaf_active", n)
        return n

    def coords(self) -> np.ndarray:
        """Active voxel coordinates, shape (N, 3) int32: leaf voxels in leaf order, then tiles expanded."""
        n_leaf = self._leaf_active_count()
        leaf = active_coords(self.leaf_masks, self.leaf_origins, n_leaf)
        if not self.tile_count:
            return leaf
        self._tile_expansion_size()
        out = [leaf]
        for o, s in zip(self.tile_origins, self.tile_sizes):
            r = np.arange(s, dtype=np.int32)
            g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
            out.append(g + o)
        return np.concatenate(out, axis=0).astype(np.int32, copy=False)

    def values(self) -> np.ndarray:
        """Values of the active voxels, aligned with :meth:`coords`: (N,) or (N, 3)."""
        leaf = active_values(self.leaf_masks, self.leaf_values, self._leaf_active_count())
        if not self.tile_count:
            return leaf
        self._tile_expansion_size()
        counts = self.tile_sizes.astype(np.int64) ** 3
        return np.concatenate([leaf, np.repeat(self.tile_values, counts, axis=0)], axis=0)

    def expand_tiles(self) -> "SparseGrid":
        """An equal grid whose active tiles are turned into leaves (memory-capped)."""
        if not self.tile_count:
            return self
        self._tile_expansion_size()
        origins, vals = [], []
        for o, s, v in zip(self.tile_origins, self.tile_sizes, self.tile_values):
            r = np.arange(0, s, 8, dtype=np.int32)
            g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3) + o
            origins.append(g)
            vals.append(np.broadcast_to(v, (len(g), *v.shape)))
        t_o = np.concatenate(origins)
        t_v = np.concatenate(vals)
        n = len(t_o)
        lv = np.empty((n, 8, 8, 8, *t_v.shape[1:]), self.dtype)
        lv[...] = t_v.reshape(n, 1, 1, 1, *t_v.shape[1:])
        return self.replace(
            leaf_origins=np.concatenate([self.leaf_origins, t_o]),
            leaf_values=np.concatenate([self.leaf_values, lv]),
            leaf_masks=np.concatenate([self.leaf_masks, np.ones((n, 8, 8, 8), np.bool_)]),
            tile_origins=None,
            tile_sizes=None,
            tile_values=None,
        )

    # -- bounds -------------------------------------------------------------------------
    @property
    def index_bbox(self) -> np.ndarray | None:
        """Inclusive index bounding box of the active voxels, shape (2, 3) int64, or None if empty."""
        lo, hi = [], []
        if self.leaf_count:
            any_x = self.leaf_masks.any(axis=(2, 3))
            any_y = self.leaf_masks.any(axis=(1, 3))
            any_z = self.leaf_masks.any(axis=(1, 2))
            keep = any_x.any(axis=1)
            if keep.any():
                o = self.leaf_origins[keep].astype(np.int64)
                first = np.stack([a[keep].argmax(axis=1) for a in (any_x, any_y, any_z)], axis=1)
                last = np.stack([7 - a[keep][:, ::-1].argmax(axis=1) for a in (any_x, any_y, any_z)], axis=1)
                lo.append((o + first).min(axis=0))
                hi.append((o + last).max(axis=0))
        if self.tile_count:
            o = self.tile_origins.astype(np.int64)
            lo.append(o.min(axis=0))
            hi.append((o + self.tile_sizes[:, None] - 1).max(axis=0))
        if not lo:
            return None
        return np.stack([np.min(lo, axis=0), np.max(hi, axis=0)])

    @property
    def world_bbox(self) -> np.ndarray | None:
        """World-space bounding box (2, 3) float64 of the active voxel centres, or None if empty."""
        b = self.index_bbox
        if b is None:
            return None
        corners = np.array([[b[i][0], b[j][1], b[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        w = self.transform.index_to_world(corners)
        return np.stack([w.min(axis=0), w.max(axis=0)])

    def dense_nbytes(self) -> int:
        """Bytes a dense array over the index bounding box would need (for reports)."""
        b = self.index_bbox
        if b is None:
            return 0
        return int(np.prod(b[1] - b[0] + 1)) * self.dtype.itemsize * self.components

    def __repr__(self) -> str:
        return (
            f"SparseGrid(name={self.name!r}, value_type={self.value_type!r}, "
            f"leaves={self.leaf_count}, tiles={self.tile_count}, transform={self.transform!r})"
        )

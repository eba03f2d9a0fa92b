"""Lifting 2D key-frame strokes into 3D: a depth for every control point.

This module owns turning :class:`~vdbflow.core.strokes.Stroke2D` (pixels) into
:class:`~vdbflow.core.strokes.Stroke` (world space) at the key frame's time.
Each control point is unprojected through the camera at a depth chosen, per
stroke, in this order:

1. an **explicit depth** on the stroke (SVG ``data-depth``, JSON ``depth``):
   every control point at that distance along the viewing axis;
2. a **depth image** (``depth=``, an array; a depth EXR is read with
   :func:`vdbflow.adapters.oiio.read_depth_exr`): the planar depth under the control point's pixel;
3. the **motion field** (``field=``, a :class:`~vdbflow.core.grid.SparseGrid`):
   the point where the pixel's ray enters the first active voxel (a voxel
   ``(i,j,k)`` is the cube of side 1 centred on index position ``(i,j,k)``),
   found by exact voxel traversal (Amanatides-Woo) -- so lines drawn on the
   character lie on the character's motion field (``inset`` moves the hit
   further along the ray, into the field).  A stroke with a ``depth_hint``
   (SVG ``data-depth-hint``) takes instead the run of active voxels whose
   entry is nearest that depth, among those within ``HINT_TOLERANCE`` (20 %)
   of it: a line drawn on a part hidden behind another (the far wing behind
   the body) lands on that part.

Points that get no depth from 2 or 3 (their ray misses, the depth is not
finite or beyond the far clip) take the depth of the nearest (in pixels)
control point of the same stroke that got one; a stroke where no point did
takes ``fallback_depth`` (a number, or a mapping stroke name -> number).  A
stroke drawn wholly in the air with no fallback depth (a speed line or a puff
beside the character) is placed, with ``in_air="nearest"`` (default), at the
depth the character has at its nearest point on screen to the stroke: the
nearest active voxel of ``field`` (by its centre's pixel; the depth is where
the ray through that pixel enters the field, the surface a viewer sees there)
or the nearest finite pixel of the depth image, with an :class:`InAirWarning`
naming the stroke and the depth; a viewer reads such a stroke as being beside
that part.  A stroke wholly off the canvas, or with nothing to place it by,
and any such stroke with ``in_air="refuse"`` (``vdbflow advect --strict``),
raises :class:`StrokeError`.

Then, given the field the points will be carried through (``support=``: at
the key time, e.g. the history window's merged grid), a control point that
landed where that field has no data -- it would never move with the
character -- is moved along its own ray to the nearest depth where the field
has data, within ``snap`` (20 %, :data:`SNAP_TOLERANCE`) of its depth, and
``inset`` further in.  Its pixel does not change, so the drawing does not
either.  A contrail drawn at one depth behind a wing tip whose path turns
toward the camera keeps its old end on the path this way.

With ``preserve_projection=True`` (default) a pinhole camera's lifted weights
become ``w_i / depth_i``: the rational 3D curve then projects *exactly* onto
the drawn 2D curve at the key frame even though its control points lie at
different depths.
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import warnings
import weakref
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..core.errors import StrokeError
from ..core.grid import SparseGrid, leaf_keys
from ..core.limits import check_allocation
from ..core.strokes import Stroke, Stroke2D
from .defaults import SNAP_TOLERANCE

#: a depth hint accepts runs of active voxels whose entry is within this fraction of it
HINT_TOLERANCE = 0.2
#: a stroke sample less than this many voxel edges (of the motion cache) behind a mesh's visible
#: surface is not hidden by it (:class:`DepthOccluder`'s default tolerance)
DEPTH_TOLERANCE_VOXELS = 2.0

#: what :func:`lift_strokes` does with a stroke where no control point got a depth
IN_AIR_CHOICES = ("nearest", "refuse")

__all__ = [
    "Lift",
    "lift_strokes",
    "InAirWarning",
    "IN_AIR_CHOICES",
    "snap_onto_field",
    "SNAP_TOLERANCE",
    "first_active_hit",
    "first_transition",
    "active_entries",
    "occluded",
    "occluding_voxels",
    "DepthOccluder",
    "depth_occluded",
    "DEPTH_TOLERANCE_VOXELS",
    "ActiveSet",
]


class InAirWarning(UserWarning):
    """A key-frame stroke drawn wholly in the air was placed at the depth of the character's nearest
    part on screen (``in_air="nearest"`` of :func:`lift_strokes`)."""


@dataclass(frozen=True, eq=False)
class Lift:
    """How :func:`vdbflow.app.advect.advect_keyframe` lifts a key frame into 3D (frozen; checked when made).

    Attributes
    ----------
    depth : ndarray of shape (H, W), path or None
        A planar depth image to lift onto instead of the motion field (a path: a depth EXR,
        read by the use case).
    fallback_depth : float, mapping or None
        Depth for strokes whose rays all miss (``fallback_depth`` of :func:`lift_strokes`).
    inset_voxels : float
        Lift field hits this many voxel edges into the field (>= 0).
    snap : float
        A point where the carrying field has no data at the key moves along its ray onto it, by at
        most this fraction of its depth (>= 0; 0 turns it off).
    perspective_widths : bool
        Strokes thin out with distance.
    in_air : {"nearest", "refuse"}
        A stroke wholly in the air with no fallback depth: placed at the depth of the character's
        nearest part on screen, with a warning, or refused (``in_air`` of :func:`lift_strokes`).
    """

    depth: Any = None
    fallback_depth: Any = None
    inset_voxels: float = 0.0
    snap: float = SNAP_TOLERANCE
    perspective_widths: bool = False
    in_air: str = "nearest"

    def __post_init__(self) -> None:
        for name in ("inset_voxels", "snap"):
            v = getattr(self, name)
            try:
                f = float(v)
            except (TypeError, ValueError):
                f = math.nan
            if isinstance(v, bool) or not math.isfinite(f) or f < 0:
                raise StrokeError(f"{name} must be a number >= 0, got {v!r}")
            object.__setattr__(self, name, f)
        object.__setattr__(self, "perspective_widths", bool(self.perspective_widths))
        if self.in_air not in IN_AIR_CHOICES:
            raise StrokeError(f"in_air must be one of {', '.join(IN_AIR_CHOICES)}, got {self.in_air!r}")


class ActiveSet:
    """Membership test for the active voxels of a :class:`SparseGrid` (leaves and tiles)."""

    def __init__(self, grid: SparseGrid) -> None:
        self.grid = grid
        keys = leaf_keys(grid.leaf_origins.astype(np.int64) >> 3)
        order = np.argsort(keys)
        self._keys = keys[order]
        self._masks = grid.leaf_masks[order]
        self._tile_lo = grid.tile_origins.astype(np.int64)
        self._tile_hi = self._tile_lo + grid.tile_sizes.astype(np.int64)[:, None]
        bb = grid.index_bbox
        self.bbox = None if bb is None else bb.astype(np.int64)
        self._leaves = None  # of_leaves: what gives the masks of the leaves not asked yet

    @classmethod
    def of_leaves(cls, leaves) -> "ActiveSet":
        """The active voxels of a grid whose leaves are got when first asked: ``leaves`` has the
        grid's ``transform``, the inclusive index ``bbox`` (2, 3) of its active voxels (or None) and
        ``masks(keys)`` ((n, 8, 8, 8) bool at the sorted leaf keys ``keys``; all False where it has
        no leaf), as :func:`vdbflow.field.sequence.start_voxels` gives them for a history window
        merged only along the rays cast: every query answers as the whole grid's set would."""
        empty = SparseGrid.from_coords(
            np.zeros((0, 3), np.int64), np.zeros((0, 3), np.float32), transform=leaves.transform
        )
        act = cls(empty)
        act.bbox = None if leaves.bbox is None else np.asarray(leaves.bbox, np.int64)
        act._leaves, act._asked = leaves, np.zeros(0, np.int64)
        return act

    def _ask(self, c: np.ndarray) -> None:
        """Get the masks of the leaves of voxels ``c`` (N, 3) not asked yet that meet the box."""
        lo, hi = self.bbox
        leaf = np.unique(c >> 3, axis=0)
        leaf = leaf[np.all((leaf << 3) + 7 >= lo, axis=1) & np.all(leaf << 3 <= hi, axis=1)]
        k = np.unique(leaf_keys(leaf))
        k = k[~np.isin(k, self._asked, assume_unique=True)]
        if not len(k):
            return
        m = np.asarray(self._leaves.masks(k), np.bool_).reshape(-1, 8, 8, 8)
        self._asked = np.union1d(self._asked, k)
        have = m.reshape(len(k), -1).any(axis=1)
        keys = np.concatenate([self._keys, k[have]])
        order = np.argsort(keys)
        self._keys, self._masks = keys[order], np.concatenate([self._masks, m[have]])[order]

    def voxels(self) -> np.ndarray:
        """(N, 3) int64: the grid's active voxels (leaves' and tiles'), sorted by i, then j, then k:
        one order for one set of voxels, whatever the order of the grid's leaves or whether its
        active tiles are leaves (a grid from a history index holds them so)."""
        g = self.grid
        ijk = g.coords().astype(np.int64)
        check_allocation(len(ijk) * 40, "listing the field's active voxels")
        return ijk[np.lexsort((ijk[:, 2], ijk[:, 1], ijk[:, 0]))]

    def contains(self, ijk) -> np.ndarray:
        """(N,) bool: is voxel ``ijk`` (N, 3) int active?"""
        c = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        if self._leaves is not None and self.bbox is not None and len(c):
            self._ask(c)
        out = np.zeros(len(c), bool)
        if len(self._keys) and len(c):
            k = leaf_keys(c >> 3)
            i = np.minimum(np.searchsorted(self._keys, k), len(self._keys) - 1)
            found = self._keys[i] == k
            loc = c & 7
            out = found & self._masks[i, loc[:, 0], loc[:, 1], loc[:, 2]]
        if len(self._tile_lo) and len(c):
            check_allocation(len(c) * len(self._tile_lo) * 6, "tile lookup")
            inside = np.all((c[:, None, :] >= self._tile_lo[None]) & (c[:, None, :] < self._tile_hi[None]), axis=2)
            out |= inside.any(axis=1)
        return out


def first_active_hit(grid: SparseGrid | ActiveSet, origins_ws, directions_ws, *, t_min=0.0, t_max=np.inf):
    """Distance along each ray to where it enters the first active voxel.

    See :func:`first_transition`; this is ``first_transition(..., active=True)``.
    """
    return first_transition(grid, origins_ws, directions_ws, t_min=t_min, t_max=t_max, active=True)


def first_transition(
    grid: SparseGrid | ActiveSet, origins_ws, directions_ws, *, t_min=0.0, t_max=np.inf, active: bool = True
):
    """Distance along each ray to where it enters the first active (or, with
    ``active=False``, the first inactive) voxel at or after ``t_min``.

    Parameters
    ----------
    grid : SparseGrid or ActiveSet
    origins_ws, directions_ws : ndarray of shape (N, 3)
        World-space rays (directions need not be unit; distances are in
        multiples of the direction's length).
    t_min, t_max : float or ndarray of shape (N,)
        The searched part of each ray.

    Returns
    -------
    t : ndarray of shape (N,)
        Ray parameter of the hit (NaN for a miss).
    hit : ndarray of shape (N,) bool

    Searching for an inactive voxel, a ray that leaves the active bounding
    box is reported at the point where it leaves it.
    """
    act = grid if isinstance(grid, ActiveSet) else ActiveSet(grid)
    xf = act.grid.transform
    o = np.asarray(origins_ws, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions_ws, dtype=np.float64).reshape(-1, 3)
    n = len(o)
    t_out = np.full(n, np.nan)
    if n == 0 or act.bbox is None:
        return t_out, np.zeros(n, bool)
    # index space shifted by half a voxel: voxel i covers [i, i+1)
    q0 = xf.world_to_index(o) + 0.5
    dq = xf.vector_to_index(d)
    lo = act.bbox[0].astype(np.float64)
    hi = act.bbox[1].astype(np.float64) + 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dq
        t1 = (lo - q0) * inv
        t2 = (hi - q0) * inv
    # rays parallel to a slab: inside it for all t or never
    par = dq == 0
    inside_par = (q0 >= lo) & (q0 < hi)
    tn = np.where(par, np.where(inside_par, -np.inf, np.inf), np.minimum(t1, t2))
    tf = np.where(par, np.where(inside_par, np.inf, -np.inf), np.maximum(t1, t2))
    t_enter = np.maximum(tn.max(axis=1), np.broadcast_to(np.asarray(t_min, float), (n,)))
    t_exit = np.minimum(tf.min(axis=1), np.broadcast_to(np.asarray(t_max, float), (n,)))
    alive = t_enter <= t_exit
    if not active:
        # outside the box everything is inactive: the ray's own start, or where it leaves the box
        t_start = np.broadcast_to(np.asarray(t_min, float), (n,)).astype(np.float64)
        t_box_out = tf.min(axis=1)
        outside = ~alive | (t_enter > t_start)
        t_out[outside] = t_start[outside]
        alive &= ~outside
    t = np.where(alive, t_enter, 0.0)
    q = q0 + t[:, None] * dq
    step = np.where(dq > 0, 1, np.where(dq < 0, -1, 0)).astype(np.int64)
    fq = np.floor(q)
    # on a voxel face, a ray going down an axis is in the voxel below the face
    v = (fq - ((fq == q) & (step < 0))).astype(np.int64)
    v = np.clip(v, act.bbox[0] - 1, act.bbox[1] + 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        nxt = np.where(step > 0, v + 1, v).astype(np.float64)
        t_next = np.where(step != 0, t[:, None] + (nxt - q) * inv, np.inf)
        t_delta = np.where(step != 0, np.abs(inv), np.inf)
    limit = int(np.sum(act.bbox[1] - act.bbox[0] + 1)) + 3
    idx = np.nonzero(alive)[0]
    for _ in range(limit):
        if not len(idx):
            break
        hit = act.contains(v[idx]) == active
        t_out[idx[hit]] = t[idx[hit]]
        idx = idx[~hit]
        if not len(idx):
            break
        tn_i = t_next[idx]
        ax = np.argmin(tn_i, axis=1)
        r = np.arange(len(idx))
        t[idx] = tn_i[r, ax]
        v[idx, ax] += step[idx, ax]
        t_next[idx, ax] += t_delta[idx, ax]
        gone = t[idx] > t_exit[idx]
        if not active and gone.any():
            g = idx[gone]
            t_out[g] = t_box_out[g]
        idx = idx[~gone]
    if not active:
        t_out[t_out > np.broadcast_to(np.asarray(t_max, float), (n,))] = np.nan
    hit = np.isfinite(t_out)
    return t_out, hit


def active_entries(
    grid: SparseGrid | ActiveSet, origins_ws, directions_ws, *, t_min=0.0, t_max=np.inf, max_runs: int = 16
) -> np.ndarray:
    """Ray parameters where each ray enters a run of active voxels, in order.

    Returns
    -------
    ndarray of shape (N, R)
        Entries of the first ``R <= max_runs`` runs, NaN-padded.
    """
    act = grid if isinstance(grid, ActiveSet) else ActiveSet(grid)
    o = np.asarray(origins_ws, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions_ws, dtype=np.float64).reshape(-1, 3)
    n = len(o)
    tmax = np.broadcast_to(np.asarray(t_max, float), (n,)).astype(np.float64)
    t = np.broadcast_to(np.asarray(t_min, float), (n,)).astype(np.float64).copy()
    out = []
    live = np.arange(n)
    for _ in range(int(max_runs)):
        if not len(live):
            break
        e, hit = first_transition(act, o[live], d[live], t_min=t[live], t_max=tmax[live], active=True)
        col = np.full(n, np.nan)
        col[live[hit]] = e[hit]
        out.append(col)
        live = live[hit]
        if not len(live):
            break
        x, ok = first_transition(act, o[live], d[live], t_min=col[live], t_max=tmax[live], active=False)
        t[live[ok]] = x[ok] + 1e-9
        live = live[ok]
    return np.stack(out, axis=1) if out else np.full((n, 0), np.nan)


def occluding_voxels(grid: SparseGrid) -> ActiveSet:
    """The active voxels of a motion field that hide what lies behind them: the character's own.

    An export grows its velocity by ``vdbflow_dilation`` (grid metadata) 6-neighbour shells of halo
    (:mod:`vdbflow.export.dilate`).  That
    halo is air: a contrail just behind a wing tip, or beside it, lies in it, and a test against it
    hid the first 20-50 pixels of the demo's contrails at every frame although nothing of the bird
    was in front of them.  So the halo is taken off again by as many 6-neighbour erosions: a closing
    of the character's voxels, which never loses one of them (erosion undoes the dilation's shells and
    only fills gaps narrower than the halo).  A grid without that record (another exporter's) is
    used as it is.

    The erosion is done once per grid (the set is kept while ``grid`` lives: a frame's previews and
    every frame drawn at the same substep ask for it again).

    Returns
    -------
    ActiveSet
    """
    n = grid.metadata.get("vdbflow_dilation")
    try:
        n = int(n) if n is not None else 0
    except (TypeError, ValueError):
        n = 0
    if n <= 0 or not len(grid.leaf_origins) and not len(grid.tile_origins):
        return ActiveSet(grid)
    with _ERODED_LOCK:
        got = _ERODED.get(grid)
    if got is None:
        got = ActiveSet(_eroded(grid.expand_tiles(), n))  # holds a new grid, not ``grid``: weakly kept
        with _ERODED_LOCK:
            got = _ERODED.setdefault(grid, got)
    return got


#: :func:`occluding_voxels`' eroded sets, by grid (SparseGrid compares by identity), while it lives
_ERODED: "weakref.WeakKeyDictionary[SparseGrid, ActiveSet]" = weakref.WeakKeyDictionary()
_ERODED_LOCK = threading.Lock()


_FACES = ((0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1))


def _eroded(grid: SparseGrid, iterations: int) -> SparseGrid:
    """``grid`` with its active mask eroded ``iterations`` times by the 6-neighbourhood (a voxel stays
    active when it and its six face neighbours are; a missing leaf is inactive); leaves only."""
    leaf = grid.leaf_origins.astype(np.int64) >> 3
    keys = leaf_keys(leaf)
    order = np.argsort(keys)
    keys, leaf = keys[order], leaf[order]
    L = len(keys)
    m = grid.leaf_masks[order]
    rows = []  # per face direction: the neighbouring leaf's row, or L (an all-inactive row)
    for ax, s in _FACES:
        d = np.zeros(3, np.int64)
        d[ax] = s
        k = leaf_keys(leaf + d)
        i = np.minimum(np.searchsorted(keys, k), max(L - 1, 0))
        rows.append(np.where(keys[i] == k, i, L))
    for _ in range(int(iterations)):
        ext = np.concatenate([m, np.zeros((1, 8, 8, 8), bool)])
        out = m.copy()
        for (ax, s), nb in zip(_FACES, rows):
            inner_d, inner_s = [slice(None)] * 4, [slice(None)] * 4
            edge_d, edge_s = [slice(None)] * 4, [slice(None)] * 4
            if s > 0:  # voxel x's neighbour is x + 1; at x = 7 it is the next leaf's 0
                inner_d[ax + 1], inner_s[ax + 1], edge_d[ax + 1], edge_s[ax + 1] = slice(0, 7), slice(1, 8), 7, 0
            else:
                inner_d[ax + 1], inner_s[ax + 1], edge_d[ax + 1], edge_s[ax + 1] = slice(1, 8), slice(0, 7), 0, 7
            out[tuple(inner_d)] &= m[tuple(inner_s)]
            out[tuple(edge_d)] &= ext[nb][tuple(edge_s)]
        m = out
    return dataclasses.replace(
        grid, leaf_origins=grid.leaf_origins[order], leaf_values=grid.leaf_values[order], leaf_masks=m
    )


def occluded(grid: SparseGrid | ActiveSet, camera, xyz_ws, *, margin_voxels: float = 2.0) -> np.ndarray:
    """Which points are hidden from the camera by the active voxels of ``grid``.

    A point is hidden when the ray from the camera to it enters an active
    voxel more than ``margin_voxels`` voxel edges before reaching it (the
    margin keeps lines drawn on the field's surface -- lifted onto its first
    active voxel -- from hiding themselves).  A grid's voxels are those of
    :func:`occluding_voxels`: the character's, without the halo its export
    grew; an :class:`ActiveSet` is used as it is.

    Parameters
    ----------
    grid : SparseGrid or ActiveSet
    camera : Camera
    xyz_ws : ndarray of shape (N, 3)
    margin_voxels : float

    Returns
    -------
    ndarray of shape (N,) bool
    """
    act = grid if isinstance(grid, ActiveSet) else occluding_voxels(grid)
    p = np.asarray(xyz_ws, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(p), bool)
    ok = np.all(np.isfinite(p), axis=1)
    if not ok.any() or act.bbox is None:
        return out
    p = p[ok]
    if camera.projection == "perspective":
        o = np.broadcast_to(camera.position, p.shape)
        d = p - o
        dist = np.linalg.norm(d, axis=1)
        front = camera.world_to_camera_points(p)[:, 2] < 0
    else:
        fwd = -camera.camera_to_world[:3, 2] / np.linalg.norm(camera.camera_to_world[:3, 2])
        _, z = camera.world_to_screen(p)
        o = p - z[:, None] * fwd
        d = np.broadcast_to(fwd, p.shape)
        dist = z
        front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = d / np.where(dist > 0, dist, 1.0)[:, None]
    margin = float(margin_voxels) * float(act.grid.transform.voxel_size.min())
    t_max = dist - margin
    test = front & (t_max > 0)
    hid = np.zeros(len(p), bool)
    if test.any():
        _, hit = first_active_hit(act, o[test], u[test], t_min=0.0, t_max=t_max[test])
        hid[test] = hit
    out[ok] = hid
    return out


@dataclass(frozen=True, eq=False)
class DepthOccluder:
    """A z-buffer that hides what lies behind it: a stage's meshes at one time, seen by that time's camera.

    Attributes
    ----------
    depth : ndarray of shape (H, W)
        Planar depth (along the camera's axis, :meth:`Camera.world_to_pixel`'s) of the nearest
        surface at each pixel's centre, ``inf`` where there is none
        (:func:`vdbflow.export.motion2d.depth_buffer`).
    tolerance : float
        World units: a point less than this behind the surface at its pixel is not hidden (>= 0).
        A line drawn on the character, lifted onto its motion field's first voxels and inset into
        them, lies about on the surface; a contrail's first samples lie where the tip was.
    """

    depth: np.ndarray
    tolerance: float

    def __post_init__(self) -> None:
        d = np.array(self.depth, dtype=np.float32)
        if d.ndim != 2 or d.size == 0:
            raise StrokeError(f"an occluding depth buffer must have shape (H, W), got {d.shape}")
        t = float(self.tolerance)
        if not (math.isfinite(t) and t >= 0):
            raise StrokeError(f"the occlusion depth tolerance must be a number >= 0, got {self.tolerance!r}")
        d.setflags(write=False)
        object.__setattr__(self, "depth", d)
        object.__setattr__(self, "tolerance", t)


def depth_occluded(occluder: DepthOccluder, px, depth, width: float, height: float) -> np.ndarray:
    """Which projected points lie behind an occluder's surface by more than its tolerance.

    Parameters
    ----------
    occluder : DepthOccluder
    px : ndarray of shape (N, 2)
        Pixel positions on a ``width x height`` canvas (the occluder's buffer is scaled onto it; NaN
        or outside it: not hidden).
    depth : ndarray of shape (N,)
        The points' planar depths (as :meth:`Camera.world_to_pixel` gives them).

    Returns
    -------
    ndarray of shape (N,) bool
    """
    p = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    ok = np.all(np.isfinite(p), axis=1)
    surface = np.full(len(p), np.inf)
    surface[ok] = _sample_depth_image(occluder.depth, p[ok], (float(width), float(height)))
    with np.errstate(invalid="ignore"):
        return z > surface.astype(np.float64) + occluder.tolerance


def _inset_hits(act: ActiveSet, o, d, t, inset: float) -> np.ndarray:
    """Move hits up to ``inset`` further along their rays while staying inside active voxels."""
    xf = act.grid.transform
    step = 0.5 * float(xf.voxel_size.min())
    n = int(np.ceil(inset / step))
    check_allocation(len(t) * 64, "insetting hits")
    out = t.copy()
    alive = np.ones(len(t), bool)
    for k in range(1, n + 1):
        tk = t + min(k * step, inset)
        q = xf.world_to_index(o + tk[:, None] * d)
        ok = act.contains(np.floor(q + 0.5).astype(np.int64))
        alive &= ok
        out = np.where(alive, tk, out)
        if not alive.any():
            break
    return out


def _voxel_of(xf, xyz) -> np.ndarray:
    return np.floor(xf.world_to_index(xyz) + 0.5).astype(np.int64)


def snap_onto_field(
    support: SparseGrid | ActiveSet, origins, directions, t, *, tolerance: float = SNAP_TOLERANCE, inset: float = 0.0
):
    """Move ray points that lie outside ``support``'s active voxels to the nearest active depth on their ray.

    Point ``i`` is ``origins[i] + t[i] * directions[i]``.  A point whose voxel
    is inactive is searched for along its ray, both ways, in steps of half a
    voxel, up to ``tolerance * t[i]`` away; the first active voxel found (the
    nearest; toward the origin on a tie) takes it, then ``inset`` further the
    same way while the ray stays active.

    Returns
    -------
    t : ndarray of shape (N,)
        The new ray parameters (unchanged for points inside or with nothing near).
    moved : ndarray of shape (N,) bool
    """
    act = support if isinstance(support, ActiveSet) else ActiveSet(support)
    xf = act.grid.transform
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(t, dtype=np.float64).reshape(-1).copy()
    moved = np.zeros(len(t), bool)
    if not len(t) or act.bbox is None or not tolerance > 0:
        return t, moved
    check_allocation(len(t) * 96, "snapping points onto the field")
    # a point on an active voxel's face (a field hit without inset) counts as on the field
    eps = 1e-6 * float(xf.voxel_size.min()) / np.linalg.norm(d, axis=1)
    out = np.isfinite(t) & (t > 0)
    for e in (0.0, -1.0, 1.0):
        out &= ~act.contains(_voxel_of(xf, o + (t + e * eps)[:, None] * d))
    if not out.any():
        return t, moved
    idx = np.nonzero(out)[0]
    dl = np.linalg.norm(d[idx], axis=1)
    step = 0.5 * float(xf.voxel_size.min()) / dl  # half a voxel, in ray units
    n_steps = np.ceil(float(tolerance) * t[idx] / step).astype(np.int64)
    found = np.zeros(len(idx), bool)
    t_new = t[idx].copy()
    sign = np.zeros(len(idx))
    for k in range(1, int(n_steps.max()) + 1):
        live = ~found & (k <= n_steps)
        if not live.any():
            break
        for sg in (-1.0, 1.0):
            cand = t[idx] + sg * k * step
            ok = live & ~found & (cand > 0)
            if not ok.any():
                continue
            j = np.nonzero(ok)[0]
            hit = act.contains(_voxel_of(xf, o[idx[j]] + cand[j, None] * d[idx[j]]))
            j = j[hit]
            t_new[j], sign[j], found[j] = cand[j], sg, True
    if inset > 0 and found.any():
        j = np.nonzero(found)[0]
        # _inset_hits walks along +d: walk along sign * d with the parameter's sign flipped to match
        sg = sign[j]
        tt = _inset_hits(act, o[idx[j]], sg[:, None] * d[idx[j]], sg * t_new[j], float(inset) * float(dl[j].min()))
        t_new[j] = sg * tt
    t[idx[found]] = t_new[found]
    moved[idx[found]] = True
    return t, moved


def _sample_depth_image(depth, px, canvas):
    img = np.asarray(depth, dtype=np.float64)
    if img.ndim == 3:
        img = img[..., 0]
    if img.ndim != 2 or img.size == 0:
        raise StrokeError(f"a depth image must have shape (H, W), got {img.shape}")
    h, w = img.shape
    x = np.floor(px[:, 0] * (w / canvas[0])).astype(np.int64)
    y = np.floor(px[:, 1] * (h / canvas[1])).astype(np.int64)
    ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    out = np.full(len(px), np.nan)
    out[ok] = img[y[ok], x[ok]]
    return out


def _depth_image(depth):
    if depth is None or isinstance(depth, np.ndarray):
        return depth
    if isinstance(depth, (str, os.PathLike)):
        raise StrokeError(
            f"{os.fspath(depth)}: lift_strokes takes a depth image as an array; "
            "read the file with vdbflow.adapters.oiio.read_depth_exr"
        )
    return np.asarray(depth)


def _screen_points(cam, act, depth_img, canvas):
    """What of the character is on screen: ``(pixels (N, 2), depth (N,), voxel (N,) bool, a KD-tree
    of the pixels)``, or None where nothing is in front of the camera.

    The centres of the active voxels of ``act`` (an :class:`ActiveSet` over a whole grid), projected
    (the ray through the chosen one's pixel gives the depth: the front surface a viewer sees
    there), then the finite pixels of ``depth_img`` at their own depth.
    """
    from scipy.spatial import cKDTree

    w, h = canvas
    near, far = cam.clipping_range
    pxs, zs, vox = [], [], []
    if act is not None and act.bbox is not None and len(act.grid.leaf_origins) + len(act.grid.tile_origins):
        ijk = act.voxels()
        check_allocation(len(ijk) * 64, "projecting the field's voxels")
        px, z = cam.world_to_pixel(act.grid.transform.index_to_world(ijk.astype(np.float64)), w, h)
        ok = np.all(np.isfinite(px), axis=1) & (z > near) & (z <= far)
        pxs.append(px[ok])
        zs.append(z[ok])
        vox.append(np.ones(int(ok.sum()), bool))
    if depth_img is not None:
        img = np.asarray(depth_img, dtype=np.float64)
        img = img[..., 0] if img.ndim == 3 else img
        yy, xx = np.nonzero(np.isfinite(img) & (img > 0) & (img <= far))
        hi, wi = img.shape
        pxs.append(np.stack([(xx + 0.5) * (w / wi), (yy + 0.5) * (h / hi)], axis=1))
        zs.append(img[yy, xx])
        vox.append(np.zeros(len(yy), bool))
    px = np.concatenate(pxs) if pxs else np.zeros((0, 2))
    if not len(px):
        return None
    return px, np.concatenate(zs), np.concatenate(vox), cKDTree(px)


def _place_in_air(s, cam, act, screen, src: str, source, in_air: str) -> float:
    """The depth of a stroke where no control point got one and no fallback depth was given
    (``screen``: a callable giving :func:`_screen_points` for a canvas)."""
    where = f"{os.fspath(source)}: " if source is not None else ""
    if in_air == "refuse":
        raise StrokeError(
            f"{where}stroke {s.name!r}: no control point got a depth from {src}; "
            "give the stroke a depth (data-depth) or a fallback depth"
        )
    w, h = s.canvas
    smp = s.evaluate(s.sample_params(16))
    on = (smp[:, 0] >= 0) & (smp[:, 0] <= w) & (smp[:, 1] >= 0) & (smp[:, 1] <= h)
    if not on.any():
        raise StrokeError(
            f"{where}stroke {s.name!r} lies wholly off the {w:g}x{h:g} canvas: nothing on screen to place "
            "it beside; give it a depth (data-depth) or a fallback depth, or draw it on the canvas"
        )
    if s.depth_hint is not None:
        z, why = float(s.depth_hint), "its depth hint (no run of the field near it on its rays)"
    else:
        pts = screen((w, h))
        if pts is None:
            raise StrokeError(
                f"{where}stroke {s.name!r}: no control point got a depth from {src} and nothing of it is on "
                "screen to place the stroke beside; give the stroke a depth (data-depth) or a fallback depth"
            )
        px, zs, vox, tree = pts
        dist, j = tree.query(smp[on])
        i = int(np.argmin(dist))
        q = px[j[i]]
        z = float(zs[j[i]])
        if vox[j[i]]:  # a voxel: where the ray through its centre's pixel enters the field
            near, far = cam.clipping_range
            o, d, dpu = cam.pixel_rays(q[None], w, h)
            t, hit = first_active_hit(act, o, d, t_min=near / dpu, t_max=far / dpu)
            z = float(t[0] * dpu[0]) if hit[0] else z
        why = f"the character's at its nearest point on screen ({dist[i]:.1f} px away, pixel {q[0]:.0f},{q[1]:.0f})"
    warnings.warn(
        f"{where}stroke {s.name!r} is wholly in the air (no control point got a depth from {src}): "
        f"placed at depth {z:.4g}, {why}; give it data-depth to choose another",
        InAirWarning,
        stacklevel=3,
    )
    return z


def lift_strokes(
    strokes2d,
    camera,
    time: float | None = None,
    *,
    field: SparseGrid | ActiveSet | None = None,
    depth=None,
    fallback_depth: float | Mapping[str, float] | None = None,
    preserve_projection: bool = True,
    inset: float = 0.0,
    perspective_widths: bool = False,
    support: SparseGrid | ActiveSet | None = None,
    snap: float = SNAP_TOLERANCE,
    in_air: str = "nearest",
    source=None,
) -> list[Stroke]:
    """Lift key-frame strokes into world space (see the module docstring).

    Parameters
    ----------
    strokes2d : sequence of Stroke2D
        Strokes in the pixel space of their ``canvas``.
    camera : Camera or CameraTrack
        The camera (a track is evaluated at ``time``).
    time : float or None
        The key frame's time in seconds (needed for a :class:`CameraTrack`).
    field : SparseGrid, ActiveSet or None
        The motion field at the key frame (its active voxels are the surface; an
        :class:`ActiveSet` of it, built once by the caller, is used as it is).
    depth : ndarray of shape (H, W) or None
        A planar depth image (distance along the viewing axis) covering the canvas.
    fallback_depth : float, mapping or None
        Depth for strokes where no point got one.
    preserve_projection : bool
        Divide weights by depth so the lifted curve projects onto the drawing.
    inset : float
        World distance to move field hits further along their rays, into the
        field, as far as the ray stays in active voxels (the first active
        voxel is the outer edge of the dilated halo; an inset of about
        ``(band + dilation) * voxel`` reaches the surface, and a thin part is
        never passed through).
    perspective_widths : bool
        Give each stroke ``style.width_depth`` = its mean lifted depth, so its
        drawn width scales with distance (see :class:`~vdbflow.core.strokes.StrokeStyle`).
    support : SparseGrid, ActiveSet or None
        The field the lifted points will be carried through, at the key time
        (for example the history window's merged grid); control points outside
        its active voxels are moved onto it along their rays (:func:`snap_onto_field`).
    snap : float
        How far (a fraction of its depth) a point may move to reach ``support``; 0 turns it off.
    in_air : {"nearest", "refuse"}
        A stroke where no control point got a depth and ``fallback_depth`` gives none: placed at the
        depth of the character's nearest point on screen (``field``'s nearest active voxel, or the
        depth image's nearest finite pixel) with an :class:`InAirWarning`, or refused.
    source : str, path or None
        The key frame's file, named in the warning and errors.

    Returns
    -------
    list of Stroke
    """
    cam = camera.at(time) if time is not None else camera
    if not hasattr(cam, "pixel_rays"):
        raise StrokeError("lift_strokes needs a Camera, or a CameraTrack and a time")
    if in_air not in IN_AIR_CHOICES:
        raise StrokeError(f"in_air must be one of {', '.join(IN_AIR_CHOICES)}, got {in_air!r}")
    depth_img = _depth_image(depth)
    act = None if field is None else field if isinstance(field, ActiveSet) else ActiveSet(field)
    sup = None
    if support is not None and snap > 0:
        same = support is field or (act is not None and support is act.grid)
        sup = act if same else support if isinstance(support, ActiveSet) else ActiveSet(support)
    screens = {}

    def screen(canvas):
        if canvas not in screens:
            screens[canvas] = _screen_points(cam, act, depth_img, canvas)
        return screens[canvas]

    out = []
    for s in strokes2d:
        if not isinstance(s, Stroke2D):
            raise StrokeError(f"lift_strokes takes Stroke2D objects, got {type(s).__name__}")
        px = s.points
        w, h = s.canvas
        z = np.full(len(px), np.nan)
        if s.depth is not None:
            z[:] = s.depth
        else:
            if depth_img is not None:
                z = _sample_depth_image(depth_img, px, s.canvas)
            if act is not None:
                need = ~(np.isfinite(z) & (z > 0))
                if need.any():
                    o, d, dpu = cam.pixel_rays(px[need], w, h)
                    near, far = cam.clipping_range
                    if s.depth_hint is None:
                        t, hit = first_active_hit(act, o, d, t_min=near / dpu, t_max=far / dpu)
                    else:
                        ent = active_entries(act, o, d, t_min=near / dpu, t_max=far / dpu)
                        hit = np.any(np.isfinite(ent), axis=1)
                        gap = np.where(np.isfinite(ent), np.abs(ent * dpu[:, None] - s.depth_hint), np.inf)
                        # only runs near the hint count; the others leave the point to the fallback
                        gap[gap > HINT_TOLERANCE * s.depth_hint] = np.inf
                        hit = np.isfinite(gap).any(axis=1)
                        t = (
                            np.where(hit, ent[np.arange(len(ent)), np.argmin(gap, axis=1)], np.nan)
                            if ent.shape[1]
                            else np.full(len(o), np.nan)
                        )
                    if inset > 0 and hit.any():
                        t[hit] = _inset_hits(act, o[hit], d[hit], t[hit], float(inset))
                    zz = np.where(hit, t * dpu, np.nan)
                    z[need] = zz
            ok = np.isfinite(z) & (z > 0) & (z <= cam.clipping_range[1])
            if not ok.all():
                if ok.any():
                    okp = px[ok]
                    miss = np.nonzero(~ok)[0]
                    dd = np.linalg.norm(px[miss][:, None, :] - okp[None], axis=2)
                    z[miss] = z[ok][np.argmin(dd, axis=1)]
                else:
                    fb = fallback_depth.get(s.name) if isinstance(fallback_depth, Mapping) else fallback_depth
                    if fb is None:
                        src = (
                            "the depth image and the motion field"
                            if (act is not None and depth_img is not None)
                            else "the motion field"
                            if act is not None
                            else "the depth image"
                            if depth_img is not None
                            else "nothing (no field, depth image or explicit depth given)"
                        )
                        z[:] = _place_in_air(s, cam, act, screen, src, source, in_air)
                    else:
                        fb = float(fb)
                        if not fb > 0:
                            raise StrokeError(f"stroke {s.name!r}: fallback depth must be positive, got {fb}")
                        z[:] = fb
        if sup is not None:
            o, d, dpu = cam.pixel_rays(px, w, h)
            t, moved = snap_onto_field(sup, o, d, z / dpu, tolerance=float(snap), inset=float(inset))
            z = np.where(moved, t * dpu, z)
        xyz = cam.pixel_to_world(px, z, w, h)
        wts = s.weights
        if preserve_projection and cam.projection == "perspective":
            wts = wts / z
            wts = wts / wts.max()
        style = s.style
        if perspective_widths:
            import dataclasses

            style = dataclasses.replace(style, width_depth=float(np.mean(z)))
        out.append(
            Stroke(
                xyz,
                weights=wts,
                degree=s.degree,
                knots=s.knots,
                closed=s.closed,
                style=style,
                name=s.name,
                emission=s.emission,
            )
        )
    return out

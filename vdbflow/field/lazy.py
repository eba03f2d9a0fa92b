"""The history window sampled lazily: merged only at the leaves the points can reach.

Owns :class:`LazyWindow`, used by :func:`vdbflow.advect_sequence` when the sequence has a history
index (:mod:`vdbflow.io.history`) and the window's merge is per voxel.  The merge of
:class:`~vdbflow.field.window.HistoryWindow` is per voxel when no remembered voxel moves (no
``shift``, and ``anchor="world"`` or no frame): a voxel of the window at chain position ``p`` is
the voxel of the newest grid in ``[p - max_age, p]`` active there (with the frame's re-basing terms
added merge by merge), and a leaf is there when one of its voxels is.  The window restricted to a
set of leaves is then the merge of the grids restricted to those leaves, bit for bit, so each
interval merges only the leaves its points' RK stages can reach:

* the reach is bounded from the velocities of the leaves held (a convex blend of their voxels
  bounds every sample; a stage's position is within ``|h| max_i sum_j |a_ij|`` of its step's, a
  step's within ``|h| sum_i |b_i|`` of the last) and mapped to index space by each stage's frame
  map; the leaves of the sampler's stencil around it are gathered, and gathered again with the
  velocities of the larger set until the reach stays inside it;
* leaves join the held set with their history merged from the index (the last ``max_age + 1``
  grids of the chain) and are kept (points move little between intervals); each interval then
  merges one grid's leaves of the held set.

The sampler is :func:`vdbflow.field.integrate.velocity_field` of the restricted window, whose padded
atlas holds every value a sample inside the reach reads: the kernel's arithmetic, and so its bits,
are those of the full merge.  It needs every inactive voxel (and the background) to be +0.0, as an
exported cache's are (the index records it); elsewhere the whole window is merged as before.
"""

from __future__ import annotations

import numba
import numpy as np

from ..core.arrays import frozen
from ..core.grid import SparseGrid, keys_to_leaf, leaf_keys
from .frames import frame_relative
from .window import HistoryWindow, WindowState, history_kernel

__all__ = ["LazyWindow", "applies"]

#: leaves added around the reach when the held set grows (fewer growths, each a history merge)
GROW = 1
#: substep intervals ahead whose expected leaves join the held set when it grows
AHEAD = 48


def applies(seq, window: HistoryWindow | None, fr, outside: str) -> bool:
    """Whether an advection through ``window`` can sample it lazily (see the module docstring)."""
    hist = getattr(seq, "history", None)
    return (
        window is not None
        and hist is not None
        and hist.zero_inactive
        and window.shift is None
        and (window.anchor == "world" or fr is None)
        and (fr is None or outside == "frame")
        and len(hist) == len(seq)
    )


class LazyWindow:
    """The window of one chain of merges, held at a growing set of leaves.

    Parameters
    ----------
    seq : MotionSequence
        With a history index.
    window : HistoryWindow
    fr : Frame or None
        The reference frame (each grid is made relative to it when ``relative``).
    relative : bool
    chain : list of int
        The grids in the order they are merged (the pre-roll, then the integration's).
    start : WindowState or None
        The whole window at ``chain``'s position ``start_pos`` when the caller has it (its leaves
        are taken from it instead of merged again).
    """

    def __init__(self, seq, window, fr, relative: bool, chain: list, *, start=None, start_pos: int = 0):
        self.seq, self.window, self.fr, self.relative = seq, window, fr, relative
        self.hist = seq.history
        self.chain = list(chain)
        self.pos = {k: p for p, k in enumerate(self.chain)}
        self.keys = np.zeros(0, np.int64)  # the held leaves, sorted
        self.start, self.start_pos = start, start_pos
        g0 = self.hist.meta["grids"][0]
        self._attrs = {
            "name": g0["name"],
            "value_type": g0["value_type"],
            "grid_class": g0["grid_class"],
            "vector_type": g0["vector_type"],
        }
        self._bg = [np.asarray(g["background"], self.hist.values.dtype) for g in self.hist.meta["grids"]]
        self.growths = 0  # times the held set grew (each merges the new leaves' history)
        self._frame_terms: dict = {}

    # -- grids and states at the held leaves ----------------------------------------------------
    def grid(self, k: int, keys: np.ndarray) -> SparseGrid:
        """Grid ``k`` at the leaves ``keys`` (sorted), made relative to the frame when asked."""
        h = self.hist
        rows = h.rows(k, keys)
        g = SparseGrid(
            transform=self.seq.transform,
            leaf_origins=h.origins[rows],
            leaf_values=h.values[rows],
            leaf_masks=h.masks[rows],
            background=self._bg[k],
            **self._attrs,
        )
        if self.relative:
            g = frame_relative(g, self.fr, float(self.seq.times[k]))
        return g

    def merge(self, state: WindowState | None, k: int, keys: np.ndarray) -> WindowState:
        return self.window.merge(state, self.grid(k, keys), time=float(self.seq.times[k]), frame=self.fr)

    def history(self, keys: np.ndarray, p: int) -> WindowState:
        """The window at chain position ``p`` restricted to ``keys``: the last ``max_age + 1``
        merges, from an empty window (every voxel refreshed earlier has aged out by ``p``)."""
        if self.start is not None and p == self.start_pos:
            return restrict(self.start, keys)
        age = self.window.max_age
        p0 = 0 if age is None else max(0, p - age)
        if p == 0:  # the chain's first grid starts the window with all its leaves, active or not
            return self.merge(None, self.chain[0], keys)
        return self._history(keys, p0, p)

    def _terms(self, q: int, C: int):
        """What merge ``q`` of the chain does besides its voxels (kept per position): how its grid
        is made relative to the frame (mode, ``Vi``, ``vo``, the in-leaf offsets' term) and its
        re-basing map (zeros at the chain's start)."""
        got = self._frame_terms.get(q)
        if got is None:
            ts, tr, k = self.seq.times, self.seq.transform, self.chain[q]
            t = float(ts[k])
            mode, Vi, vo, off = 0, np.zeros((3, 3)), np.zeros(3), np.zeros((512, 3))
            if self.relative and C == 3:  # as frame_relative computes it
                D = self.fr.velocity_matrix(t, side=0)
                Vi = D[:3, :3] @ tr.linear
                vo = D[:3, :3] @ tr.translation + D[:3, 3]
                mode = 1 if not np.any(Vi) else 2
                if mode == 2:
                    off = (_OFFSETS @ Vi.T).reshape(512, 3)
            rel = np.zeros((3, 4))
            if q:  # from the time of the merge before it
                rel = self.window._rebase(_Time(float(ts[self.chain[q - 1]])), _Grid(C, tr), t, self.fr)
            got = self._frame_terms[q] = (mode, Vi, vo, off, rel, C == 3 and bool(np.any(rel != 0.0)))
        return got

    def _history(self, keys: np.ndarray, p0: int, p: int) -> WindowState:
        """:meth:`history` in one pass (:func:`vdbflow.field.window.history_kernel`) over the grids
        of positions ``p0 .. p`` (``p > 0``; ``p0 = 0`` or ``p - max_age``)."""
        h, ts, tr = self.hist, self.seq.times, self.seq.transform
        Q, n = p - p0 + 1, len(keys)
        ks = self.chain[p0 : p + 1]
        where = np.full((Q, n), -1, np.int64)
        rows = []
        count = 0
        for qi, k in enumerate(ks):
            mine = h.substep_keys(k)
            if not len(mine):
                continue
            pos = np.minimum(np.searchsorted(mine, keys), len(mine) - 1)
            hit = np.nonzero(mine[pos] == keys)[0]
            where[qi, hit] = count + np.arange(len(hit))
            rows.append(pos[hit] + int(h.starts[k]))
            count += len(hit)
        rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        C = int(h.meta["components"])
        vals = np.ascontiguousarray(h.values[rows]).reshape(len(rows), 512, C)
        msk = np.ascontiguousarray(h.masks[rows]).reshape(len(rows), 512)
        org = (keys_to_leaf(keys) << 3).astype(np.int32)
        mode = np.zeros(Q, np.int8)
        vo = np.zeros((Q, 3))
        base = np.zeros((Q, n, 3))
        off = np.zeros((Q, 512, 3))
        rel = np.zeros((Q, 3, 4))
        do_rel = np.zeros(Q, np.bool_)
        for qi in range(Q):
            mode[qi], Vi, vo[qi], off[qi], rel[qi], do_rel[qi] = self._terms(p0 + qi, C)
            if mode[qi] == 2:  # as frame_relative computes it
                base[qi] = org.astype(np.float64) @ Vi.T + vo[qi]
        out_val = np.empty((n * 512, C), h.values.dtype)
        out_msk = np.empty(n * 512, np.bool_)
        out_age = np.empty(n * 512, np.int32)
        history_kernel(
            vals, msk, where, mode, vo, base, off, rel, do_rel, org.astype(np.float64), out_val, out_msk, out_age
        )
        keep = out_msk.reshape(n, 512).any(axis=1)
        vshape = (8, 8, 8) if C == 1 else (8, 8, 8, C)
        g = SparseGrid(
            transform=tr,
            leaf_origins=org[keep],
            leaf_values=out_val.reshape(n, *vshape)[keep],
            leaf_masks=out_msk.reshape(n, 8, 8, 8)[keep],
            background=self._bg[ks[-1]],
            **self._attrs,
        )
        ages = out_age.reshape(n, 8, 8, 8)[keep]
        return WindowState(grid=g, ages=frozen(ages), carry=frozen(np.zeros(3)), time=float(ts[ks[-1]]), merges=p + 1)

    def grow(self, state: WindowState | None, p: int, need: np.ndarray, ahead=None) -> WindowState:
        """``state`` (the window at position ``p`` at the held leaves) with the leaves of ``need``
        it does not hold yet (and :data:`GROW` more around them) added; ``ahead()``, when given,
        names leaves the points are expected to reach soon, added with them (fewer growths)."""
        new = np.setdiff1d(need, self.keys, assume_unique=True)
        if not len(new):
            return state
        if ahead is not None:
            need = np.union1d(need, ahead())
        around = dilate(need, GROW)
        if state is not None and len(self.keys) > 2 * len(around):  # let go of the leaves left behind
            self.keys = np.intersect1d(self.keys, around, assume_unique=True)
            state = restrict(state, self.keys)
        new = np.setdiff1d(around, self.keys, assume_unique=True)
        self.growths += 1
        added = self.history(new, p)
        self.keys = np.union1d(self.keys, new)
        return added if state is None else union(state, added)


#: (8, 8, 8, 3) float64: each voxel's offset in its leaf, as frame_relative builds it
_R8 = np.arange(8.0)
_OFFSETS = np.stack(np.meshgrid(_R8, _R8, _R8, indexing="ij"), axis=-1)


class _Time:
    """What :meth:`HistoryWindow._rebase` reads of the window before a merge: its time."""

    def __init__(self, time: float):
        self.time = time


class _Grid:
    """What :meth:`HistoryWindow._rebase` reads of the merged grid."""

    def __init__(self, components: int, transform):
        self.components, self.transform = components, transform


def _keys_of(g: SparseGrid) -> np.ndarray:
    return leaf_keys(g.leaf_origins.astype(np.int64) >> 3)


def restrict(state: WindowState, keys: np.ndarray) -> WindowState:
    """``state`` at the leaves of ``keys`` (sorted) only."""
    g = state.grid
    have = _keys_of(g)
    sel = np.nonzero(np.isin(have, keys))[0]
    sub = g.replace(leaf_origins=g.leaf_origins[sel], leaf_values=g.leaf_values[sel], leaf_masks=g.leaf_masks[sel])
    return WindowState(grid=sub, ages=frozen(state.ages[sel]), carry=state.carry, time=state.time, merges=state.merges)


def union(a: WindowState, b: WindowState) -> WindowState:
    """Two windows at disjoint leaves, of the same time, as one (leaves sorted by key)."""
    ga, gb = a.grid, b.grid
    keys = np.concatenate([_keys_of(ga), _keys_of(gb)])
    order = np.argsort(keys, kind="stable")
    g = ga.replace(
        leaf_origins=np.concatenate([ga.leaf_origins, gb.leaf_origins])[order],
        leaf_values=np.concatenate([ga.leaf_values, gb.leaf_values])[order],
        leaf_masks=np.concatenate([ga.leaf_masks, gb.leaf_masks])[order],
    )
    ages = np.concatenate([a.ages, b.ages])[order]
    return WindowState(grid=g, ages=frozen(ages), carry=a.carry, time=a.time, merges=a.merges)


def dilate(keys: np.ndarray, n: int) -> np.ndarray:
    """The leaf keys within ``n`` leaves (per axis) of ``keys``, sorted."""
    if n <= 0 or not len(keys):
        return keys
    ijk = keys_to_leaf(keys)
    r = np.arange(-n, n + 1)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.unique(leaf_keys((ijk[:, None, :] + off[None]).reshape(-1, 3)))


def max_speed(*grids: SparseGrid) -> float:
    """The largest value norm over the active voxels of ``grids`` (a bound of every sample)."""
    m = 0.0
    for g in grids:
        if g.leaf_count and g.components == 3:
            m = max(m, _max_norm(g.leaf_values.reshape(-1, 3), g.leaf_masks.reshape(-1)))
    return m


@numba.njit(cache=True, nogil=True)
def _max_norm(vals, msk):  # pragma: no cover - compiled
    m = 0.0
    for i in range(msk.shape[0]):
        if msk[i]:
            x = np.float64(vals[i, 0])
            y = np.float64(vals[i, 1])
            z = np.float64(vals[i, 2])
            m = max(m, x * x + y * y + z * z)
    return np.sqrt(m) * (1.0 + 1e-12)


def reach_keys(xyz_is: np.ndarray, maps, radius: float) -> np.ndarray:
    """The leaf keys a sample can read when the integrator's state stays within ``radius`` (index
    units, Euclidean) of ``xyz_is`` (N, 3): for each map ``G`` (3, 4) of ``maps`` (None: the
    identity) the box around ``G y`` and the sampler's stencil (-1 .. +2 voxels)."""
    if not len(xyz_is):
        return np.zeros(0, np.int64)
    lo = hi = None
    for G in [None] if maps is None else maps:
        if G is None:
            c, half = xyz_is, np.full(3, radius)
        else:
            c = xyz_is @ G[:, :3].T + G[:, 3]
            half = np.abs(G[:, :3]).sum(axis=1) * radius
        a, b = c - half, c + half
        lo = a if lo is None else np.minimum(lo, a)
        hi = b if hi is None else np.maximum(hi, b)
    l0 = (np.floor(lo).astype(np.int64) - 1) >> 3
    l1 = (np.floor(hi).astype(np.int64) + 2) >> 3
    boxes = np.unique(np.concatenate([l0, l1], axis=1), axis=0)
    out = []
    for bx in boxes:
        rx, ry, rz = (np.arange(bx[i], bx[i + 3] + 1) for i in range(3))
        out.append(np.stack(np.meshgrid(rx, ry, rz, indexing="ij"), axis=-1).reshape(-1, 3))
    return np.unique(leaf_keys(np.concatenate(out)))


def covered(keys: np.ndarray, held: np.ndarray) -> bool:
    """Whether every key of ``keys`` is among the sorted ``held``."""
    if not len(keys):
        return True
    if not len(held):
        return False
    pos = np.searchsorted(held, keys)
    pos[pos >= len(held)] = len(held) - 1
    return bool(np.all(held[pos] == keys))

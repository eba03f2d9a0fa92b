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
  bounds every sample, a staggered grid's component by component, so within sqrt(3) of the largest
  voxel: the bound is stretched by that; a stage's position is within ``|h| max_i sum_j |a_ij|``
  of its step's, a step's within ``|h| sum_i |b_i|`` of the last) and mapped to index space by each stage's frame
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

import functools

from ..core.jit import numba
import numpy as np

from ..core.arrays import frozen
from ..core.grid import SparseGrid, keys_to_leaf, leaf_keys
from ..core.limits import check_allocation
from ._kernels import PAD
from .frames import frame_relative
from .sampling import atlas_field
from .window import (
    NO_MAPS,
    HistoryWindow,
    WindowState,
    history_kernel,
    interval_kernel,
    reach_kernel,
    rebase_maps,
    sq_norm3,
)

__all__ = ["LazyWindow", "WindowVoxels", "applies"]

#: leaves added around the reach when the held set grows (fewer growths, each a history merge)
GROW = 1

#: the bytes of frame bases (one per chain position and leaf) past which an interval does not bring
#: held leaves that lagged out of reach up to date merge by merge but merges them again from the
#: index (:meth:`LazyWindow._history`, whose bases, as large, are checked against the memory cap)
BASE_BYTES = 64 << 20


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
        self.start, self.start_pos = start, start_pos
        g0 = self.hist.meta["grids"][0]
        self._attrs = {
            "name": g0["name"],
            "value_type": g0["value_type"],
            "grid_class": g0["grid_class"],
            "vector_type": g0["vector_type"],
        }
        self._bg = [np.asarray(g["background"], self.hist.values.dtype) for g in self.hist.meta["grids"]]
        self.growths = 0  # times the held set grew (each merges the new leaves' history in reach)
        self.caught = 0  # leaves whose history was merged when they came into reach (in fields())
        h = self.hist
        C = int(h.meta["components"])
        self._ikeys = np.asarray(h.keys)
        self._ivals = np.asarray(h.values).reshape(-1, 512, C)
        self._imsk = np.asarray(h.masks).reshape(-1, 512)
        self._chain = np.asarray(self.chain, np.int64)
        self._frame_terms: dict = {}
        #: the held leaves' padded atlases at p and p + 1 (a block per slot) and their field tuples:
        #: [held layout, leaves in the tables, pa_val, pa_msk, pb_val, pb_msk, fa, fb, and two need
        #: masks per slot]
        self._atlas = None
        self._kept = None  # (held layout, p + 1, need mask per slot): the last interval's p + 1 atlas
        #: the atlases' buffers (pa_val, pa_msk, pb_val, pb_msk and the two need masks), reused by the
        #: atlases of a later held layout that fits in them
        self._atlas_bufs = None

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
        return self._history(keys, p0, p).state(self)

    def held_at(self, keys: np.ndarray, p: int) -> "Held":
        """:meth:`history` as a :class:`Held` (every leaf of ``keys``, present or not)."""
        age = self.window.max_age
        if (self.start is not None and p == self.start_pos) or p == 0:
            return Held.of(self, self.history(keys, p), keys, p)
        return self._history(keys, 0 if age is None else max(0, p - age), p)

    def _all_terms(self, C: int) -> dict:
        """What each merge of the chain does besides its voxels, for every position, made once: how
        its grid is made relative to the frame (``mode``, ``Vi``, ``vo``, the in-leaf offsets' term
        ``off``) and its re-basing map (``rel``, ``do_rel``; zeros at the chain's start); one velocity
        matrix per position (a merge's re-basing map takes the one before it and its own)."""
        got = self._frame_terms.get(C)
        if got is not None:
            return got
        ts, tr, Q = self.seq.times, self.seq.transform, len(self.chain)
        mode = np.zeros(Q, np.int8)
        Vi = np.zeros((Q, 3, 3))
        vo = np.zeros((Q, 3))
        off = np.zeros((Q, 512, 3))
        rel = np.zeros((Q, 3, 4))
        relative = self.relative and C == 3
        rebase = self.window.anchor == "world" and self.fr is not None and C == 3
        if self.fr is not None and (relative or rebase):
            # every position at once: the stacked products are the per-matrix ones, bit for bit
            D = np.stack([self.fr.velocity_matrix(float(ts[k]), side=0) for k in self.chain])
            if relative:  # as frame_relative computes it
                Vi[:] = D[:, :3, :3] @ tr.linear
                vo[:] = D[:, :3, :3] @ tr.translation + D[:, :3, 3]
                turns = np.any(Vi.reshape(Q, 9), axis=1)
                mode[:] = np.where(turns, 2, 1)
                if turns.any():
                    off[turns] = (_OFFSETS[None] @ Vi[turns].transpose(0, 2, 1)[:, None, None]).reshape(-1, 512, 3)
            if rebase and Q > 1:  # from the time of the merge before it (HistoryWindow._rebase)
                rel[1:] = rebase_maps(D[:-1], D[1:], tr)
        do_rel = (C == 3) & np.any(rel.reshape(Q, 12) != 0.0, axis=1)
        turns = np.concatenate([[0], np.cumsum(mode == 2)])  # positions before each of mode 2
        got = self._frame_terms[C] = dict(mode=mode, Vi=Vi, vo=vo, off=off, rel=rel, do_rel=do_rel, turns=turns)
        return got

    def _bases(self, org: np.ndarray, q0: int, q1: int) -> np.ndarray:
        """(q1 - q0 + 1, n, 3): ``org`` (n, 3) float64 leaf origins' frame-relative base at the chain
        positions ``q0 .. q1``, as :func:`~vdbflow.field.frames.frame_relative` computes it (one
        matrix product per position; two rows at least, as a grid's many leaves take the same BLAS
        path: a single row's product rounds differently)."""
        t = self._all_terms(3)
        n = len(org)
        o = org if n >= 2 else np.concatenate([org, np.zeros((2 - n, 3))])
        b = np.matmul(o[None], t["Vi"][q0 : q1 + 1].transpose(0, 2, 1)) + t["vo"][q0 : q1 + 1, None, :]
        return np.ascontiguousarray(b[:, :n])

    def _history(self, keys: np.ndarray, p0: int, p: int) -> "Held":
        """:meth:`history` in one pass (:func:`vdbflow.field.window.history_kernel`) over the grids
        of positions ``p0 .. p`` (``p > 0``; ``p0 = 0`` or ``p - max_age``)."""
        h = self.hist
        Q, n = p - p0 + 1, len(keys)
        ks = self.chain[p0 : p + 1]
        where = np.full((Q, n), -1, np.int64)
        _find_rows(h.keys, h.starts, np.asarray(ks, np.int64), keys, where)
        C = int(h.meta["components"])
        org = (keys_to_leaf(keys) << 3).astype(np.int32)
        t = self._all_terms(C)
        mode, vo, off = t["mode"][p0 : p + 1], t["vo"][p0 : p + 1], t["off"][p0 : p + 1]
        rel, do_rel = t["rel"][p0 : p + 1], t["do_rel"][p0 : p + 1]
        check_allocation(Q * n * 24, f"the frame bases of {n} leaves' history over {Q} merges")
        base = self._bases(org.astype(np.float64), p0, p) if np.any(mode == 2) else np.zeros((Q, n, 3))
        out_val = np.empty((n * 512, C), h.values.dtype)
        out_msk = np.empty(n * 512, np.bool_)
        out_age = np.empty(n * 512, np.int32)
        history_kernel(  # reads the index's rows in place (plain views of its maps): no copy of them
            self._ivals,
            self._imsk,
            where,
            mode,
            vo,
            base,
            off,
            rel,
            do_rel,
            org.astype(np.float64),
            out_val,
            out_msk,
            out_age,
        )
        msk = out_msk.reshape(n, 512)
        return Held(keys, org, out_val.reshape(n, 512, C), msk, out_age.reshape(n, 512), msk.any(axis=1), p)

    def fields(self, held: "Held", sel: np.ndarray, p: int, nxt: bool):
        """The sampler's field tuples of one interval (:func:`vdbflow.field.window.interval_kernel`):
        the window at chain position ``p`` at the held leaves ``sel`` (their slots in ``held``, in
        their keys' order: the need leaves), and at ``p + 1`` when ``nxt`` (else the first again), with the
        largest speed of their active voxels (a bound of every sample, as :func:`max_speed`).  The
        leaves of ``sel`` are brought to ``p``, and when ``nxt`` on to ``p + 1`` (the next interval's
        start: its window is not merged again).  A leaf merged past ``p`` (by an earlier call at
        ``p`` whose reach did not hold), or more than ``max_age`` merges behind, takes its history
        at ``p`` from the index instead (the same window).

        The two padded atlases span the held leaves and are kept until the held set changes; each
        interval writes the blocks of its reach's leaves in place (the other blocks hold an older
        window or zeros, and no sample inside the reach reads them, nor the faces toward a leaf out
        of reach, which are the background's).  The tuples are valid until the next call."""
        h = self.hist
        sel = np.asarray(sel, np.int64)
        m, C = len(sel), held.val.shape[2]
        t = self._all_terms(C)
        hi = p + 1 if nxt else p
        lo = hi
        if m:
            was = held.at[sel]
            lag = p if self.window.max_age is None else self.window.max_age
            least = int(was.min())
            if least < p - lag or int(was.max()) > p:  # (a leaf at -1 lags by any max_age)
                redo = (was > p) | ((was >= 0) & (was < p - lag))
                held.at[sel[redo]] = -1
                least = int(held.at[sel].min())
            if least < 0:  # leaves without their history
                self._catch_up(held, sel, p)
                lo = self._lowest(held, sel, p, hi)
            else:
                lo = min(least + 1, hi)
        if m and (hi - lo + 1) * m * 24 > BASE_BYTES and _turns(t, lo, hi):
            # the frame's bases from the most lagging leaf on would be large: leaves that lag by more
            # than the bound allows take their history from the index instead (the same window)
            was = held.at[sel]
            far = sel[(was >= 0) & (was < hi + 1 - max(1, BASE_BYTES // (24 * m)))]
            held.at[far] = -1
            self._catch_up(held, sel, p)
            lo = self._lowest(held, sel, p, hi)
        if m and _turns(t, lo, hi):
            base = self._bases(held.forg[sel], lo, hi)
        else:  # (read only where a grid is made relative to a turning frame)
            base = np.empty((hi - lo + 1, m, 3))
        at = self._atlas
        if at is None or at[0] is not held.layout:  # the held arrays are new: so are the atlases' tables
            cap = held.capacity
            bufs = self._atlas_bufs
            if bufs is None or len(bufs[-1]) < cap or bufs[0].dtype != held.val.dtype or bufs[0].shape[1] != C:
                # the buffers of an earlier layout are reused when they are large enough: every block an
                # interval samples is written before it is read, whatever the block held before
                check_allocation(2 * cap * PAD * (C * held.val.dtype.itemsize + 1), "the lazy window's sampler atlases")
                vals = [np.zeros((cap * PAD, C), held.val.dtype) for _ in range(2)]
                msks = [np.zeros(cap * PAD, np.bool_) for _ in range(2)]
                bufs = self._atlas_bufs = (
                    vals[0],
                    msks[0],
                    vals[1],
                    msks[1],
                    np.zeros(cap, np.bool_),
                    np.zeros(cap, np.bool_),
                )
            views = [b[: cap * PAD] for b in bufs[:4]] + [b[:cap] for b in bufs[4:]]
            for need in views[4:]:  # no slot of a new layout was a need leaf (the buffers' bits are an old one's)
                need[:] = False
            at = self._atlas = [held.layout, -1, *views[:4], None, None, *views[4:]]
        if at[1] != held.n:  # leaves joined (in the next slots): the atlases' tables again
            name, bg = self._attrs["name"], np.zeros(C, held.val.dtype)  # every background is +0.0
            at[1], at[6], at[7] = (
                held.n,
                atlas_field(name, held.org, at[2], at[3], bg),
                atlas_field(name, held.org, at[4], at[5], bg),
            )
        kept, self._kept = self._kept, None
        prev = _NO_PREV
        if kept is not None and kept[0] is held.layout and kept[1] == p:
            # the last interval's window at p + 1 is this one's at p: its atlas is kept as the first
            # (the kernel writes again only the blocks whose leaf or neighbours' need changed)
            at[2:8] = [at[4], at[5], at[2], at[3], at[7], at[6]]
            prev = kept[2]
        # the need masks (per slot), two by turns: the kernel writes this interval's into the one
        # that is not the last's
        need = at[8] if prev is not at[8] else at[9]
        _, _, pa_val, pa_msk, pb_val, pb_msk, fa, fb = at[:8]
        best = interval_kernel(
            held.keys, held.skeys, held.sslot, held.val, held.msk, held.age, held.act, held.pres, held.at, held.nrm,
            sel, p,
            nxt, lo, base, self._ikeys, h.starts, self._ivals, self._imsk, self._chain,
            t["mode"], t["vo"], t["off"], t["rel"], t["do_rel"],
            -1 if self.window.max_age is None else int(self.window.max_age),
            held.forg, pa_val, pa_msk, pb_val, pb_msk, prev, need,
        )  # fmt: skip
        held.p = p
        if nxt:  # the next interval's window at p is this one's at p + 1: its atlas is kept
            self._kept = (held.layout, p + 1, need)
        return fa, fb if nxt else fa, float(np.sqrt(best) * (1.0 + 1e-12))

    def _lowest(self, held: "Held", sel: np.ndarray, p: int, hi: int) -> int:
        """The first chain position an interval at ``p`` (to ``hi``) merges at the leaves ``sel``:
        after the one each is at, or its history's first (:meth:`_first`) for a leaf without one."""
        if not len(sel):
            return hi
        was = held.at[sel]
        return min(int(np.where(was < 0, self._first(p), was + 1).min()), hi)

    def compact(self, held: "Held", sel: np.ndarray, nxt: bool) -> tuple:
        """The field tuples the last :meth:`fields` call made, copied at the held leaves ``sel`` only
        (its atlases span the held leaves and are written in place by the next call): the same values
        at every leaf a sample inside the reach reads (what :class:`vdbflow.field.atlasmemo.AtlasMemo`
        keeps)."""
        layout, n, pa_val, pa_msk, pb_val, pb_msk, fa, fb = self._atlas[:8]
        if layout is not held.layout or n != held.n:
            raise AssertionError("the lazy window's atlases are not the held leaves'")
        n, C = len(pa_val) // PAD, pa_val.shape[1]
        org, name = held.org[sel], self._attrs["name"]

        def one(v, m, f):
            return atlas_field(
                name, org, v.reshape(n, PAD, C)[sel].reshape(-1, C), m.reshape(n, PAD)[sel].ravel(), f[3]
            )

        a = one(pa_val, pa_msk, fa)
        return a, (one(pb_val, pb_msk, fb) if nxt else a)

    def field(self, held: "Held", need: np.ndarray) -> SparseGrid:
        """The window's grid at the held leaves of ``need`` that it has (sorted by key)."""
        sel = held.slots_of(need)
        sel = sel[held.pres[sel]]
        C = held.val.shape[2]
        vshape = (8, 8, 8) if C == 1 else (8, 8, 8, C)
        return SparseGrid(
            transform=self.seq.transform,
            leaf_origins=held.org[sel],
            leaf_values=held.val[sel].reshape(len(sel), *vshape),
            leaf_masks=held.msk[sel].reshape(len(sel), 8, 8, 8),
            background=self._bg[self.chain[held.p]],
            **self._attrs,
        )

    def grow(self, held: "Held | None", p: int, need: np.ndarray) -> "Held":
        """``held`` (the window at position ``p`` at the held leaves) with the leaves of ``need``
        it does not hold yet (and :data:`GROW` more around them) added."""
        if held is not None and covered(need, held.skeys):
            return held
        around = dilate(need, GROW)
        if held is not None and held.n > 2 * len(around):  # let go of the leaves left behind
            held.keep(held.slots_of(around))
        self.growths += 1
        # held without their history: fields() merges it when they come into reach, the reach's new
        # leaves with the held ones that came into reach, in one pass
        if held is None:
            held = Held.pending(around, p, self._ivals.shape[2], self._ivals.dtype)
        else:
            held.append(np.setdiff1d(around, held.skeys, assume_unique=True))
        return held

    def _catch_up(self, held: "Held", sel: np.ndarray, p: int) -> None:
        """The history (at position ``p``) of the leaves ``sel`` of ``held`` that have none yet
        (:meth:`Held.pending`): a leaf's window at ``p`` is its history there however it got there.
        Merged by :func:`~vdbflow.field.window.interval_kernel` in its pass (they are left at -1)
        but at the chain's first position or the given start's, or where the frame's bases of the
        last ``max_age + 1`` positions would pass :data:`BASE_BYTES`: then here."""
        sub = sel[held.at[sel] < 0]
        if not len(sub):
            return
        self.caught += len(sub)
        if not self._history_here(len(sel), p):
            return
        got = self.held_at(held.keys[sub], p)
        held.val[sub], held.msk[sub], held.age[sub] = got.val, got.msk, got.age
        held.pres[sub], held.act[sub], held.at[sub] = got.pres, got.act, got.at

    def _first(self, p: int) -> int:
        """The first position of the window at ``p``: the last ``max_age + 1`` merges'."""
        return 0 if self.window.max_age is None else max(0, p - self.window.max_age)

    def _history_here(self, m: int, p: int) -> bool:
        """Whether :meth:`_catch_up` merges a history at ``p`` itself (see there) for an interval of
        ``m`` need leaves."""
        if p == 0 or (self.start is not None and p == self.start_pos):
            return True
        q0 = self._first(p)
        return (p + 2 - q0) * m * 24 > BASE_BYTES and _turns(self._all_terms(3), q0, min(p + 1, len(self.chain) - 1))


class WindowVoxels:
    """The active voxels of the window at one chain position, merged only at the leaves asked.

    What :class:`vdbflow.draw.lift.ActiveSet` reads of the window pre-rolled up to the key (the
    lift's support): its transform, the whole window's active index bounding box (``bbox``, (2, 3)
    int64 or None; :attr:`SparseGrid.index_bbox` of the whole merge, the union of the boxes of the
    grids it merges: the last ``max_age + 1``) and the active masks of some leaves
    (:meth:`masks`, from :meth:`LazyWindow.held_at`), so a lift that casts a few rays merges the
    leaves along them only, bit for bit the whole merge's.
    """

    def __init__(self, lw: LazyWindow, p: int):
        self.lw, self.p = lw, p
        self.transform = lw.seq.transform
        h, age = lw.hist, lw.window.max_age
        ks = np.asarray(lw.chain[0 if age is None else max(0, p - age) : p + 1], np.int64)
        box = np.zeros((2, 3), np.int64)
        self.bbox = box if _mask_bbox(lw._imsk, np.asarray(h.origins), h.starts, ks, box) else None
        self.merged = 0  # leaves merged so far

    def masks(self, keys: np.ndarray) -> np.ndarray:
        """(n, 8, 8, 8) bool: the window's active voxels at the leaves ``keys`` (sorted, unique)."""
        self.merged += len(keys)
        if not len(keys):
            return np.zeros((0, 8, 8, 8), np.bool_)
        return self.lw.held_at(np.asarray(keys, np.int64), self.p).msk.reshape(-1, 8, 8, 8)


class Held:
    """The window at a set of leaves, dense: per leaf its values (n, 512, C), active mask and ages
    (n, 512), whether the window has the leaf (``pres``: one of its voxels is active, or the chain's
    first grid has it) and the chain position ``at`` (n,) it is merged up to (``p`` when made;
    :meth:`LazyWindow.fields` brings the leaves it samples to its interval's position, which ``p``
    then holds: a leaf out of reach is not merged until it is in reach again; -1 for a leaf whose
    history is not merged yet, :meth:`pending`).

    The leaves sit in slots (the arrays' rows): sorted by key when made, and a leaf that joins
    (:meth:`append`) takes the next free slot, so the arrays, and the lazy window's atlases of them,
    are extended in place (capacity doubling; :attr:`layout` changes when they are made anew); the
    leaves kept when the others are let go (:meth:`keep`) move to the first slots of the same arrays
    (a new layout, whose atlases reuse the last ones' buffers).  ``skeys`` are the keys sorted,
    ``sslot`` each one's slot (:meth:`slots_of`)."""

    _FIELDS = ("keys", "org", "forg", "val", "msk", "age", "pres", "act", "at", "nrm")

    def __init__(self, keys, org, val, msk, age, pres, p: int, act=None, at=None, nrm=None):
        n = len(keys)
        self.p = p
        self._bufs = {
            "keys": keys,
            "org": org,
            "forg": org.astype(np.float64),
            "val": val,
            "msk": msk,
            "age": age,
            #: whether each leaf had an active voxel in the window it was made from (not updated by
            #: the intervals' merges: read only of a fresh :meth:`LazyWindow._history`'s)
            "pres": np.asarray(pres, np.bool_),
            #: whether each leaf has an active voxel (``pres`` but at the chain's first grid)
            "act": np.array(pres if act is None else act, np.bool_),
            "at": np.full(n, p, np.int64) if at is None else at,
            #: the largest squared norm of the active voxels of each leaf's last atlas block at the
            #: next interval's position (interval_kernel: what a kept block's norm is)
            "nrm": np.zeros(n) if nrm is None else nrm,
        }
        self.n = n
        self.skeys, self.sslot = keys, np.arange(n)
        self.layout = object()  # the arrays' identity: new when they are made anew
        self._views()

    def _views(self) -> None:
        for name in self._FIELDS:
            setattr(self, name, self._bufs[name][: self.n])

    @property
    def capacity(self) -> int:
        return len(self._bufs["keys"])

    def slots_of(self, keys: np.ndarray) -> np.ndarray:
        """The slots of those of the sorted ``keys`` that are held, in the keys' order."""
        return self.sslot[_positions(self.skeys, keys)]

    @classmethod
    def of(cls, lw: LazyWindow, state: WindowState, keys: np.ndarray, p: int) -> "Held":
        """``state`` (a window at position ``p``) at the leaves ``keys`` (sorted)."""
        g = state.grid
        n, C = len(keys), g.components
        have = _keys_of(g)
        rows = np.searchsorted(keys, have)
        ok = (rows < n) & (keys[np.minimum(rows, max(n - 1, 0))] == have) if n else np.zeros(len(have), bool)
        val = np.zeros((n, 512, C), g.dtype)
        msk = np.zeros((n, 512), np.bool_)
        age = np.zeros((n, 512), np.int32)
        pres = np.zeros(n, np.bool_)
        val[rows[ok]] = g.leaf_values[ok].reshape(-1, 512, C)
        msk[rows[ok]] = g.leaf_masks[ok].reshape(-1, 512)
        age[rows[ok]] = state.ages[ok].reshape(-1, 512)
        pres[rows[ok]] = True
        org = (keys_to_leaf(keys) << 3).astype(np.int32)
        return cls(keys, org, val, msk, age, pres, p, msk.any(axis=1))

    @classmethod
    def pending(cls, keys: np.ndarray, p: int, C: int, dtype) -> "Held":
        """The leaves ``keys`` (sorted) held at position ``p`` without their history yet (``at``
        -1: merged by :meth:`LazyWindow.fields` when they come into reach)."""
        n = len(keys)
        org = (keys_to_leaf(keys) << 3).astype(np.int32)
        val, msk, age = np.zeros((n, 512, C), dtype), np.zeros((n, 512), np.bool_), np.zeros((n, 512), np.int32)
        return cls(keys, org, val, msk, age, np.zeros(n, np.bool_), p, np.zeros(n, np.bool_), np.full(n, -1, np.int64))

    def append(self, keys: np.ndarray) -> None:
        """The leaves ``keys`` (sorted, none held) joined in the next slots, without their history
        (:meth:`pending`'s); the arrays made anew, twice as large, when they are full."""
        n, k = self.n, len(keys)
        if not k:
            return
        if n + k > self.capacity:
            cap = max(2 * self.capacity, n + k, 16)
            row = sum(b[:1].nbytes for b in self._bufs.values())
            check_allocation(cap * row, "the lazy window's held leaves")
            for name, b in self._bufs.items():
                grown = np.zeros((cap, *b.shape[1:]), b.dtype)  # free slots: zeros, as pending leaves are
                grown[:n] = b[:n]
                self._bufs[name] = grown
            self.layout = object()
        org = (keys_to_leaf(keys) << 3).astype(np.int32)
        b = self._bufs
        b["keys"][n : n + k], b["org"][n : n + k], b["forg"][n : n + k] = keys, org, org
        b["at"][n : n + k] = -1
        b["pres"][n : n + k] = b["act"][n : n + k] = False
        for name in ("val", "msk", "age", "nrm"):  # (a slot let go of by keep() holds its old leaf's)
            b[name][n : n + k] = 0
        self.n = n + k
        allk = np.concatenate([self.skeys, keys])
        order = np.argsort(allk, kind="stable")
        self.skeys = allk[order]
        self.sslot = np.concatenate([self.sslot, np.arange(n, n + k)])[order]
        self._views()

    def keep(self, sel) -> None:
        """Only the leaves of the slots ``sel`` (in their keys' order) held, moved to the first slots
        of the same arrays (:attr:`layout` changes; the capacity stays: no arrays made anew)."""
        sel = np.asarray(sel, np.int64)
        k = len(sel)
        for b in self._bufs.values():
            b[:k] = b[sel]  # (the rows are gathered first, then written)
        self.n = k
        self.skeys, self.sslot = self._bufs["keys"][:k].copy(), np.arange(k)
        self.layout = object()
        self._views()

    def state(self, lw: LazyWindow) -> WindowState:
        """As a :class:`WindowState` of the leaves it has."""
        sel = self.sslot[self.pres[self.sslot]]
        g = lw.field(self, self.skeys)
        age = self.age[sel].reshape(len(sel), 8, 8, 8)
        t = float(lw.seq.times[lw.chain[self.p]])
        return WindowState(grid=g, ages=frozen(age), carry=frozen(np.zeros(3)), time=t, merges=self.p + 1)


#: (8, 8, 8, 3) float64: each voxel's offset in its leaf, as frame_relative builds it
_R8 = np.arange(8.0)
_OFFSETS = np.stack(np.meshgrid(_R8, _R8, _R8, indexing="ij"), axis=-1)


def _turns(terms: dict, lo: int, hi: int) -> bool:
    """Whether a grid of the chain positions ``lo .. hi`` is made relative to a frame that turns
    (``mode`` 2 of :meth:`LazyWindow._all_terms` ``terms``: it takes the leaves' frame-relative bases)."""
    n2 = terms["turns"]
    return bool(n2[hi + 1] > n2[lo])


def _keys_of(g: SparseGrid) -> np.ndarray:
    return leaf_keys(g.leaf_origins.astype(np.int64) >> 3)


def restrict(state: WindowState, keys: np.ndarray) -> WindowState:
    """``state`` at the leaves of ``keys`` (sorted) only."""
    g = state.grid
    have = _keys_of(g)
    sel = np.nonzero(np.isin(have, keys))[0]
    sub = g.replace(leaf_origins=g.leaf_origins[sel], leaf_values=g.leaf_values[sel], leaf_masks=g.leaf_masks[sel])
    return WindowState(grid=sub, ages=frozen(state.ages[sel]), carry=state.carry, time=state.time, merges=state.merges)


def dilate(keys: np.ndarray, n: int) -> np.ndarray:
    """The leaf keys within ``n`` leaves (per axis) of ``keys``, sorted."""
    if n <= 0 or not len(keys):
        return keys
    ijk = keys_to_leaf(keys)
    off = _around(n)
    return np.unique(leaf_keys((ijk[:, None, :] + off[None]).reshape(-1, 3)))


@functools.lru_cache(maxsize=4)
def _around(n: int) -> np.ndarray:
    """((2n + 1)^3, 3) int64: the leaf offsets within ``n`` leaves per axis (read only)."""
    r = np.arange(-n, n + 1)
    return frozen(np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3))


def max_speed(*grids: SparseGrid) -> float:
    """The largest value norm over the active voxels of ``grids`` (a bound of every collocated
    sample; the tests' oracle of the speed bound ``interval_kernel`` returns)."""
    m = 0.0
    for g in grids:
        if g.leaf_count and g.components == 3:
            m = max(m, _max_norm(g.leaf_values.reshape(-1, 3), g.leaf_masks.reshape(-1)))
    return m


@numba.njit(cache=True, nogil=True)
def _find_rows(all_keys, starts, ks, keys, where):  # pragma: no cover - compiled
    """The index rows of the leaves ``keys`` (sorted) in the substeps ``ks`` (Q,), by binary search
    in each substep's sorted keys ``all_keys[starts[k]:starts[k + 1]]``, into ``where`` (Q, n): leaf
    ``j``'s row in grid ``q`` (left -1 where the grid has no such leaf)."""
    n = keys.shape[0]
    for q in range(ks.shape[0]):
        a = starts[ks[q]]
        b = starts[ks[q] + 1]
        for j in range(n):
            lo = a
            hi = b
            while lo < hi:
                mid = (lo + hi) >> 1
                if all_keys[mid] < keys[j]:
                    lo = mid + 1
                else:
                    hi = mid
            if lo < b and all_keys[lo] == keys[j]:
                where[q, j] = lo


@numba.njit(cache=True, nogil=True)
def _mask_bbox(msk, origins, starts, ks, box):  # pragma: no cover - compiled
    """The inclusive index box (into ``box`` (2, 3)) of the active voxels of the index rows of the
    substeps ``ks``; False when there is none."""
    found = False
    for q in range(ks.shape[0]):
        for r in range(starts[ks[q]], starts[ks[q] + 1]):
            for v in range(512):
                if msk[r, v]:
                    c0 = origins[r, 0] + (v >> 6)
                    c1 = origins[r, 1] + ((v >> 3) & 7)
                    c2 = origins[r, 2] + (v & 7)
                    if not found:
                        box[0, 0] = box[1, 0] = c0
                        box[0, 1] = box[1, 1] = c1
                        box[0, 2] = box[1, 2] = c2
                        found = True
                    else:
                        box[0, 0] = min(box[0, 0], c0)
                        box[1, 0] = max(box[1, 0], c0)
                        box[0, 1] = min(box[0, 1], c1)
                        box[1, 1] = max(box[1, 1], c1)
                        box[0, 2] = min(box[0, 2], c2)
                        box[1, 2] = max(box[1, 2], c2)
    return found


@numba.njit(cache=True, nogil=True)
def _max_norm(vals, msk):  # pragma: no cover - compiled
    m = 0.0
    for i in range(msk.shape[0]):
        if msk[i]:
            m = max(m, sq_norm3(vals[i, 0], vals[i, 1], vals[i, 2]))
    return np.sqrt(m) * (1.0 + 1e-12)


def reach_keys(xyz_is: np.ndarray, maps, radius: float) -> np.ndarray:
    """The leaf keys a sample can read when the integrator's state stays within ``radius`` (index
    units, Euclidean) of ``xyz_is`` (N, 3): for each map ``G`` (3, 4) of ``maps`` (None: the
    identity) the box around ``G y`` and the sampler's stencil (-1 .. +2 voxels), within the
    leaf keys' range (no grid has a leaf beyond it) (:func:`vdbflow.field.window.reach_box`; the
    tests' listing of what :func:`reach` finds among the held leaves)."""
    if not len(xyz_is):
        return np.zeros(0, np.int64)
    return np.unique(reach_kernel(np.ascontiguousarray(xyz_is, np.float64), _maps_of(maps), float(radius), _NO_KEYS)[0])


def reach(held: np.ndarray, xyz_is: np.ndarray, maps, radius: float):
    """The leaves of :func:`reach_keys` looked up among the sorted keys ``held``, in one pass:
    ``(positions, True)``, their positions in ``held`` (ascending, once each) when it has every one,
    else ``(keys, False)``, :func:`reach_keys`'s sorted keys."""
    if not len(xyz_is):
        return np.zeros(0, np.int64), True
    got, ok = reach_kernel(np.ascontiguousarray(xyz_is, np.float64), _maps_of(maps), float(radius), held)
    return (got, True) if ok else (np.unique(got), False)


def _maps_of(maps) -> np.ndarray:
    """(M, 3, 4) float64 contiguous: the reach's maps (None: none, the identity)."""
    if maps is None:
        return NO_MAPS
    return np.ascontiguousarray(np.asarray(maps, np.float64).reshape(-1, 3, 4))


_NO_KEYS = np.zeros(0, np.int64)
_NO_PREV = np.zeros(0, np.bool_)


def _positions(keys: np.ndarray, sub: np.ndarray) -> np.ndarray:
    """The positions in the sorted unique ``keys`` of those keys that are in the sorted ``sub``
    (ascending; ``np.nonzero(np.isin(keys, sub))[0]``, by binary search)."""
    if not len(keys) or not len(sub):
        return np.zeros(0, np.int64)
    pos = np.minimum(np.searchsorted(keys, sub), len(keys) - 1)
    return pos[keys[pos] == sub]


def covered(keys: np.ndarray, held: np.ndarray) -> bool:
    """Whether every key of ``keys`` is among the sorted ``held``."""
    if not len(keys):
        return True
    if not len(held):
        return False
    pos = np.searchsorted(held, keys)
    pos[pos >= len(held)] = len(held) - 1
    return bool(np.all(held[pos] == keys))

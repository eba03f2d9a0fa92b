"""The history window (thesis section 4.3): velocity that outlives the geometry.

This module owns :class:`HistoryWindow` (the settings) and :class:`WindowState`
(the merged grid after some substeps).  Each substep the window becomes
``merge(window, grid_t)``: voxels active in the newer grid replace the older
values, every other voxel keeps the last value it had, so points left behind
a moving character keep following its past motion (contrails, trails, hair).

* ``max_age`` (substeps) deactivates voxels that have not been refreshed for
  more than that many merges;
* ``shift`` moves the remembered voxels before each merge -- a constant offset
  per merge in index voxels, or a callable giving the world position of a
  moving reference (a camera) at a time.  Only whole voxels are applied; the
  fractional remainder is carried to the next merge, so nothing is resampled;
* ``anchor`` says where remembered velocities live: ``"world"`` (default)
  keeps them where the geometry left them in the world, as the world motion
  the geometry had there: when the merged grids are relative to a moving
  frame (``merge(..., frame=)``), each remembered voxel is re-expressed
  relative to the frame at the new grid's time (``u += v_F(x, t_old) -
  v_F(x, t_new)``, docs/reference-frames.md); ``"frame"`` carries
  them along with the advection's reference frame (:mod:`vdbflow.field.frames`) by
  the frame's translation between merges (whole voxels, with the same carried
  remainder as ``shift``).  A frame that rotates or scales between merges is
  refused with a :class:`~vdbflow.field.frames.FrameError`: re-indexing a sparse
  grid by a rotation would resample it.

The merge works leaf by leaf on the atlas (a union of sorted leaf keys), so it
costs time proportional to the active voxels, never to the bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.jit import numba
import numpy as np

from ..core.arrays import frozen, readonly_view
from ..core.errors import FrameError, TransformMismatchError, VdbflowError
from ..core.grid import SparseGrid, keys_to_leaf, leaf_keys
from ..core.keys import KEY_BIAS
from ..core.limits import check_allocation
from ._kernels import PAD

__all__ = ["HistoryWindow", "WindowState", "ANCHORS"]

# literals in this file, so that numba's cache (which sees only this file's source) compiles the
# kernels again when they change, checked against their one definition (docs/architecture.md)
_PAD = 729  # rows per leaf of the sampler's padded atlas
_KEY_BIAS = 1 << 20  # the 21-bit key packing's bias
if _PAD != PAD or _KEY_BIAS != KEY_BIAS:  # pragma: no cover
    raise ImportError("field.window's kernel constants differ from field._kernels.PAD / core.keys.KEY_BIAS")

ANCHORS = ("world", "frame")

# a frame whose linear part changes by more than this between merges is not a translation
_TRANSLATION_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class WindowState:
    """The window after some merges (frozen).

    Attributes
    ----------
    grid : SparseGrid
        The merged velocity grid (leaves only; tiles of the inputs are expanded).
    ages : ndarray of shape (L, 8, 8, 8), int32
        Merges since each voxel was last refreshed (0 = active in the latest grid),
        aligned with ``grid``'s leaves; meaningless where the voxel is inactive.
    carry : ndarray of shape (3,), float64
        Fractional shift (index voxels) not applied yet.
    time : float or None
        Time of the latest merged grid (``grid.metadata['vdbflow_time']`` or the
        time passed to :meth:`HistoryWindow.merge`).
    merges : int
        Number of grids merged so far.
    """

    grid: SparseGrid
    ages: np.ndarray
    carry: np.ndarray
    time: float | None
    merges: int


def _as_offset(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise VdbflowError(f"{what} must be three finite numbers, got {v!r}")
    return a


@dataclass(frozen=True)
class HistoryWindow:
    """Settings of the history window.

    Parameters
    ----------
    max_age : int or None
        Deactivate voxels not refreshed for more than this many substeps
        (None keeps them forever).
    shift : None, array-like of shape (3,), or callable
        ``(3,)``: a constant offset in index voxels applied to the remembered
        voxels at every merge (fractional parts are accumulated).  A callable
        ``shift(time) -> (3,)`` gives the world position of a moving reference
        (e.g. the camera); the window moves by its change between merges.
    anchor : {"world", "frame"}
        ``"world"``: remembered velocities stay where the geometry left them.
        ``"frame"``: they move with the reference frame passed to :meth:`merge`
        (``frame=``; translating frames only).  Added to ``shift``.
    """

    max_age: int | None = None
    shift: object = None
    anchor: str = "world"

    def __post_init__(self) -> None:
        if self.anchor not in ANCHORS:
            raise VdbflowError(f"history-window anchor must be one of {ANCHORS}, got {self.anchor!r}")
        if self.max_age is not None:
            ok = isinstance(self.max_age, (int, np.integer, float, np.floating)) and not isinstance(self.max_age, bool)
            if not ok or not np.isfinite(self.max_age) or self.max_age < 0 or int(self.max_age) != self.max_age:
                raise VdbflowError(f"max_age must be a whole number of substeps >= 0 (or None), got {self.max_age!r}")
            object.__setattr__(self, "max_age", int(self.max_age))
        if self.shift is not None and not callable(self.shift):
            object.__setattr__(self, "shift", tuple(_as_offset(self.shift, "shift")))

    # -- the step ------------------------------------------------------------------------
    def start(self, grid: SparseGrid, *, time: float | None = None) -> WindowState:
        """The window holding just ``grid``."""
        return self.merge(None, grid, time=time)

    def merge(
        self, window: WindowState | None, grid: SparseGrid, *, time: float | None = None, frame=None
    ) -> WindowState:
        """``merge(window, grid)``: the newer grid's active voxels replace, the others age.

        Parameters
        ----------
        window : WindowState or None
            The window so far (None starts a new one from ``grid``).
        grid : SparseGrid
            The next substep's velocity grid, on the window's transform.
        time : float, optional
            The grid's time in seconds (default: its ``vdbflow_time`` metadata);
            needed only by a callable ``shift`` and by ``anchor="frame"``.
        frame : vdbflow.field.frames.Frame or None
            The reference frame the grids' velocities are relative to (None: the world).
            ``anchor="frame"`` moves the remembered voxels with it; ``anchor="world"``
            re-expresses their velocities relative to it at ``time``.

        Returns
        -------
        WindowState
        """
        if not isinstance(grid, SparseGrid):
            raise VdbflowError(f"merge needs a vdbflow.SparseGrid, got {type(grid).__name__}")
        if time is None and "vdbflow_time" in grid.metadata:
            time = float(grid.metadata["vdbflow_time"])
        grid = grid.expand_tiles()
        if window is None:
            ages = np.zeros(grid.leaf_masks.shape, np.int32)
            return WindowState(grid=grid, ages=frozen(ages), carry=frozen(np.zeros(3)), time=time, merges=1)
        old = window.grid
        if old.transform != grid.transform:
            raise TransformMismatchError(
                f"history window: grid {grid.name!r} has transform {grid.transform.describe()}, "
                f"the window {old.transform.describe()}"
            )
        if old.value_type != grid.value_type:
            raise VdbflowError(
                f"history window: grid {grid.name!r} holds {grid.value_type}, the window {old.value_type}"
            )
        # 1. move the remembered voxels
        d = self._shift_voxels(window, grid, time) + self._frame_voxels(window, grid, time, frame)
        rel = self._rebase(window, grid, time, frame)
        total = window.carry + d
        whole = np.rint(total).astype(np.int64)
        carry = total - whole
        o_org, o_val, o_msk, o_age = old.leaf_origins, old.leaf_values, old.leaf_masks, window.ages
        if np.any(whole):
            o_org, o_val, o_msk, o_age = _translate(old, window.ages, whole)
        # 2. union of leaves
        bg = grid.background
        ka = leaf_keys(o_org.astype(np.int64) >> 3)
        kb = leaf_keys(grid.leaf_origins.astype(np.int64) >> 3)
        keys = np.union1d(ka, kb)
        U = len(keys)
        check_allocation(U * 512 * (grid.dtype.itemsize * grid.components + 5), "the history window")
        ia = np.searchsorted(keys, ka)
        ib = np.searchsorted(keys, kb)
        vshape = o_val.shape[4:]
        C = grid.components
        vals = np.empty((U, 8, 8, 8, *vshape), grid.dtype)
        msk = np.empty((U, 8, 8, 8), np.bool_)
        age = np.empty((U, 8, 8, 8), np.int32)
        # 3. one pass over the union: the newer grid's active voxels replace, the window's
        #    others age by one (and go when older than max_age), inactive voxels keep a
        #    stored value (the newer grid's where it has the leaf)
        _merge_kernel(
            readonly_view(o_val, -1, C),
            readonly_view(o_msk, -1),
            readonly_view(o_age, -1),
            readonly_view(ia, -1),
            readonly_view(grid.leaf_values, -1, C),
            readonly_view(grid.leaf_masks, -1),
            readonly_view(ib, -1),
            readonly_view(bg, C),
            -1 if self.max_age is None else int(self.max_age),
            readonly_view(o_org.astype(np.float64), -1, 3),
            rel,
            vals.reshape(-1, C),
            msk.reshape(-1),
            age.reshape(-1),
        )
        keep = msk.reshape(U, 512).any(axis=1)
        if not keep.all():
            keys, vals, msk, age = keys[keep], vals[keep], msk[keep], age[keep]
        origins = (keys_to_leaf(keys) << 3).astype(np.int32)
        merged = SparseGrid(
            name=grid.name,
            transform=grid.transform,
            value_type=grid.value_type,
            leaf_origins=origins,
            leaf_values=vals,
            leaf_masks=msk,
            background=bg,
            grid_class=grid.grid_class,
            vector_type=grid.vector_type,
            metadata=grid.metadata,
        )
        return WindowState(grid=merged, ages=frozen(age), carry=frozen(carry), time=time, merges=window.merges + 1)

    def _shift_voxels(self, window: WindowState, grid: SparseGrid, time) -> np.ndarray:
        if self.shift is None:
            return np.zeros(3)
        if not callable(self.shift):
            return np.asarray(self.shift, np.float64)
        if time is None or window.time is None:
            raise VdbflowError(
                "a callable history-window shift needs the grids' times (vdbflow_time metadata or merge(..., time=))"
            )
        a = _as_offset(self.shift(window.time), "shift(time)")
        b = _as_offset(self.shift(time), "shift(time)")
        return grid.transform.vector_to_index(b - a)

    def _rebase(self, window: WindowState, grid: SparseGrid, time, frame) -> np.ndarray:
        """The affine map (3, 4) of index position that re-expresses remembered frame-relative
        velocities at the new time: ``v_F(x, t_old) - v_F(x, t_new)`` (zeros: nothing to do)."""
        if self.anchor != "world" or frame is None or grid.components != 3:
            return np.zeros((3, 4))
        if time is None or window.time is None:
            raise FrameError(
                "a history window of frame-relative velocities needs the grids' times "
                "(vdbflow_time metadata or merge(..., time=))"
            )
        return rebase_map(
            frame.velocity_matrix(window.time, side=0), frame.velocity_matrix(time, side=0), grid.transform
        )

    def _frame_voxels(self, window: WindowState, grid: SparseGrid, time, frame) -> np.ndarray:
        if self.anchor != "frame" or frame is None:
            return np.zeros(3)
        if time is None or window.time is None:
            raise FrameError(
                "a history window anchored in the frame needs the grids' times "
                "(vdbflow_time metadata or merge(..., time=))"
            )
        m = frame.motion(window.time, time)
        if np.abs(m[:3, :3] - np.eye(3)).max() > _TRANSLATION_TOL:
            raise FrameError(
                f"history window anchored in frame {frame.name!r}: the frame rotates or scales "
                f"between t={window.time:.9g} and {time:.9g} s; anchor='frame' supports "
                "translating frames only (use anchor='world')"
            )
        return grid.transform.vector_to_index(m[:3, 3])


def rebase_map(d_old: np.ndarray, d_new: np.ndarray, transform) -> np.ndarray:
    """The re-basing map (3, 4) of index position between two merges whose frame has the velocity
    matrices ``d_old`` and ``d_new`` (:meth:`~vdbflow.field.frames.Frame.velocity_matrix`, 4x4):
    ``v_F(x, t_old) - v_F(x, t_new)`` (zeros: nothing to do)."""
    dD = d_old - d_new
    if np.abs(dD).max() <= _TRANSLATION_TOL * max(1.0, np.abs(d_old).max()):
        # a frame of constant velocity (rounding of a finite difference aside): values stay bit for bit
        return np.zeros((3, 4))
    out = np.empty((3, 4))
    out[:, :3] = dD[:3, :3] @ transform.linear
    out[:, 3] = dD[:3, :3] @ transform.translation + dD[:3, 3]
    return out


def rebase_maps(d_old: np.ndarray, d_new: np.ndarray, transform) -> np.ndarray:
    """:func:`rebase_map` of many pairs at once: ``d_old``, ``d_new`` (Q, 4, 4) -> (Q, 3, 4) (numpy's
    stacked products are each matrix's own, bit for bit: test_lazy checks it)."""
    dD = d_old - d_new
    Q = len(dD)
    out = np.zeros((Q, 3, 4))
    # a frame of constant velocity (rounding of a finite difference aside): values stay bit for bit
    tol = _TRANSLATION_TOL * np.maximum(1.0, np.abs(d_old).reshape(Q, -1).max(axis=1, initial=0.0))
    moving = np.abs(dD).reshape(Q, -1).max(axis=1, initial=0.0) > tol
    if moving.any():
        L = dD[moving, :3, :3]
        out[moving, :, :3] = L @ transform.linear
        out[moving, :, 3] = L @ transform.translation + dD[moving, :3, 3]
    return out


@numba.njit(cache=True, inline="always")
def _add_rebasing(out_val, o, rel, x0, y0, z0, v):
    """Add a merge's re-basing map ``rel`` (3, 4) at voxel ``v`` of the leaf at index origin
    ``(x0, y0, z0)`` to ``out_val[o]``: one expression for every kernel that re-expresses a remembered
    voxel, so the whole merge and the lazy one give the same bits."""
    xi = x0 + (v >> 6)
    yi = y0 + ((v >> 3) & 7)
    zi = z0 + (v & 7)
    for c in range(3):
        out_val[o, c] += rel[c, 0] * xi + rel[c, 1] * yi + rel[c, 2] * zi + rel[c, 3]


@numba.njit(cache=True)
def _merge_kernel(o_val, o_msk, o_age, ia, n_val, n_msk, ib, bg, max_age, o_org, rel, out_val, out_msk, out_age):
    """One pass over the union of leaves (see :meth:`HistoryWindow.merge`).  ``rel`` (3, 4): an
    affine map of index position added to every remembered (not refreshed) active voxel's value
    (all zeros: values kept as they are)."""
    U = out_msk.shape[0] // 512
    C = out_val.shape[1]
    do_rel = C == 3
    if do_rel:
        do_rel = False
        for r in range(3):
            for c in range(4):
                if rel[r, c] != 0.0:
                    do_rel = True
    src_old = np.full(U, -1, np.int64)
    src_new = np.full(U, -1, np.int64)
    for r in range(ia.shape[0]):
        src_old[ia[r]] = r
    for r in range(ib.shape[0]):
        src_new[ib[r]] = r
    for u in range(U):
        a = src_old[u]
        b = src_new[u]
        for v in range(512):
            o = u * 512 + v
            if b >= 0 and n_msk[b * 512 + v]:
                for c in range(C):
                    out_val[o, c] = n_val[b * 512 + v, c]
                out_msk[o] = True
                out_age[o] = 0
                continue
            if a >= 0 and o_msk[a * 512 + v]:
                g = o_age[a * 512 + v] + 1
                if max_age < 0 or g <= max_age:
                    for c in range(C):
                        out_val[o, c] = o_val[a * 512 + v, c]
                    if do_rel:  # re-expressed relative to the frame at the new time
                        _add_rebasing(out_val, o, rel, o_org[a, 0], o_org[a, 1], o_org[a, 2], v)
                    out_msk[o] = True
                    out_age[o] = g
                    continue
                for c in range(C):  # too old: forgotten
                    out_val[o, c] = bg[c]
            elif b >= 0:
                for c in range(C):
                    out_val[o, c] = n_val[b * 512 + v, c]
            elif a >= 0:
                for c in range(C):
                    out_val[o, c] = o_val[a * 512 + v, c]
            else:
                for c in range(C):
                    out_val[o, c] = bg[c]
            out_msk[o] = False
            out_age[o] = 0


def _translate(grid: SparseGrid, ages: np.ndarray, d: np.ndarray):
    """The leaves of ``grid`` (and their ages) moved by whole voxels ``d``.

    A multiple of 8 moves the origins only.  Otherwise each leaf splits into at
    most eight blocks that land in neighbouring destination leaves; the blocks
    are copied as slices for all leaves at once (cost proportional to the leaves).
    """
    d = np.asarray(d, np.int64)
    org = grid.leaf_origins.astype(np.int64)
    if not np.any(d & 7):
        return (org + d).astype(np.int32), grid.leaf_values, grid.leaf_masks, ages
    s = d & 7  # within-leaf part of the shift, 0..7 per axis
    base = (org + d - s) >> 3  # destination leaf of each leaf's voxel (0, 0, 0)
    parts = [(0,) if s[ax] == 0 else (0, 1) for ax in range(3)]
    combos = [(a, b, c) for a in parts[0] for b in parts[1] for c in parts[2]]
    dest_keys = [leaf_keys(base + np.array(cmb)) for cmb in combos]
    keys = np.unique(np.concatenate(dest_keys))
    n = len(keys)
    check_allocation(n * 512 * (grid.dtype.itemsize * grid.components + 5), "shifting the history window")
    vals = np.empty((n, 8, 8, 8, *grid.leaf_values.shape[4:]), grid.dtype)
    vals[...] = grid.background
    msk = np.zeros((n, 8, 8, 8), np.bool_)
    age = np.zeros((n, 8, 8, 8), np.int32)

    def span(ax, part):
        # source and destination index ranges along one axis for block ``part``
        k = int(s[ax])
        return (slice(0, 8 - k), slice(k, 8)) if part == 0 else (slice(8 - k, 8), slice(0, k))

    for cmb, dk in zip(combos, dest_keys):
        rows = np.searchsorted(keys, dk)
        (sx, dx), (sy, dy), (sz, dz) = (span(ax, cmb[ax]) for ax in range(3))
        vals[rows, dx, dy, dz] = grid.leaf_values[:, sx, sy, sz]
        msk[rows, dx, dy, dz] = grid.leaf_masks[:, sx, sy, sz]
        age[rows, dx, dy, dz] = ages[:, sx, sy, sz]
    return (keys_to_leaf(keys) << 3).astype(np.int32), vals, msk, age


@numba.njit(cache=True)
def history_kernel(vals, msk, where, mode, vo, base, off, rel, do_rel, org, out_val, out_msk, out_age):
    """The window after the merges of ``Q`` grids (positions ``0 .. Q-1`` of a chain, the first
    merged into an empty window) at ``n`` leaves, in one pass: what :meth:`HistoryWindow.merge`
    gives there, merge after merge, when no remembered voxel moves and every inactive voxel is
    +0.0 (see :mod:`vdbflow.field.lazy`).

    ``vals`` (R, 512, C) / ``msk`` (R, 512): the index's rows (read in place); ``where`` (Q, n):
    the row of leaf ``j`` of grid ``q`` (-1: none).  Each grid is made relative to the frame as
    :func:`vdbflow.field.frames.frame_relative` does at its active voxels (``mode[q]`` 0: not,
    1: minus ``vo[q]``, 2: minus ``base[q, j] + off[q, v]``); ``rel[q]`` (3, 4) is merge ``q``'s
    re-basing map (added to the remembered voxels when ``do_rel[q]``), ``org`` (n, 3) the leaves'
    origins.  A voxel holds the newest active grid's value, plus the re-basing of every later
    merge, and its age; the others are inactive at +0.0."""
    Q = where.shape[0]
    n = where.shape[1]
    have = np.empty(Q, np.int64)
    rows = np.empty(Q, np.int64)
    for j in range(n):
        nh = 0  # the grids that have leaf j, newest first
        for q in range(Q - 1, -1, -1):
            if where[q, j] >= 0:
                have[nh] = q
                rows[nh] = where[q, j]
                nh += 1
        ov = out_val[j * 512 : (j + 1) * 512]
        om = out_msk[j * 512 : (j + 1) * 512]
        oa = out_age[j * 512 : (j + 1) * 512]
        _leaf_history(
            vals, msk, have, rows, nh, Q - 1, 0, mode, vo, base, j, off, rel, do_rel, org[j, 0], org[j, 1], org[j, 2],
            ov, om, oa,
        )  # fmt: skip


@numba.njit(cache=True)
def _leaf_history(vals, msk, have, rows, nh, last, bq, mode, vo, base, j, off, rel, do_rel, x0, y0, z0, ov, om, oa):
    """One leaf of :func:`history_kernel` (and of :func:`interval_kernel`'s catching up): the window at
    position ``last`` from the ``nh`` grids that have the leaf, ``have`` (positions, newest first)
    and ``rows`` (their index rows), into ``ov`` (512, C) / ``om`` / ``oa`` (512,); ``base[q - bq, j]``
    is the leaf's frame-relative base at position ``q``, ``(x0, y0, z0)`` its origin.  Returns
    whether it has an active voxel."""
    C = ov.shape[1]
    act = False
    for v in range(512):
        found = -1
        r = -1
        for i in range(nh):
            if msk[rows[i], v]:
                found = have[i]
                r = rows[i]
                break
        if found < 0:
            for c in range(C):
                ov[v, c] = 0.0
            om[v] = False
            oa[v] = 0
            continue
        m = mode[found]
        for c in range(C):
            if m == 0:
                ov[v, c] = vals[r, v, c]
            elif m == 1:
                ov[v, c] = np.float64(vals[r, v, c]) - vo[found, c]
            else:
                ov[v, c] = np.float64(vals[r, v, c]) - (base[found - bq, j, c] + off[found, v, c])
        if C == 3:
            for q in range(found + 1, last + 1):
                if do_rel[q]:
                    _add_rebasing(ov, v, rel[q], x0, y0, z0, v)
        om[v] = True
        oa[v] = last - found
        act = True
    return act


#: no maps for :func:`reach_box`: the identity
NO_MAPS = np.zeros((0, 3, 4))


@numba.njit(cache=True)
def _merge_leaf(
    o_val, o_msk, o_age, s, ivals, imsk, r, mode, vo, base, off, rel, do_rel, max_age, org, out_val, out_msk, out_age, d
):
    """One merge at held leaf ``s`` (its 512 voxels of ``o_*``), written to leaf ``d`` of ``out_*``
    (the same arrays and leaf: in place): what :meth:`HistoryWindow.merge` gives there when no
    remembered voxel moves and every inactive voxel is +0.0 (see :mod:`vdbflow.field.lazy`).  ``r``:
    the leaf's row of the new grid in ``ivals`` / ``imsk`` (-1: none), made relative to the frame as
    in :func:`history_kernel` (``mode``, ``vo``, ``base`` (3,), ``off``); ``rel`` (3, 4) the merge's
    re-basing map (added to the remembered voxels when ``do_rel``).  Returns whether the leaf has an
    active voxel after."""
    C = out_val.shape[2]
    act = False
    ov, om, oa = out_val[d], out_msk[d], out_age[d]  # one view per leaf, not per voxel
    pv, pm, pa = o_val[s], o_msk[s], o_age[s]
    nv, nm = ivals[max(r, 0)], imsk[max(r, 0)]  # read only when r >= 0
    x0, y0, z0 = org[s, 0], org[s, 1], org[s, 2]
    for v in range(512):
        if r >= 0 and nm[v]:
            for c in range(C):
                if mode == 0:
                    ov[v, c] = nv[v, c]
                elif mode == 1:
                    ov[v, c] = np.float64(nv[v, c]) - vo[c]
                else:
                    ov[v, c] = np.float64(nv[v, c]) - (base[c] + off[v, c])
            om[v] = True
            oa[v] = 0
            act = True
            continue
        if pm[v]:
            g = pa[v] + 1
            if max_age < 0 or g <= max_age:
                for c in range(C):
                    ov[v, c] = pv[v, c]
                if do_rel and C == 3:
                    _add_rebasing(ov, v, rel, x0, y0, z0, v)
                om[v] = True
                oa[v] = g
                act = True
                continue
        for c in range(C):
            ov[v, c] = 0.0
        om[v] = False
        oa[v] = 0
    return act


@numba.njit(cache=True)
def _merge3(pv, pm, pa, nv, nm, has, mode, vo, base, off, rel, do_rel, max_age, x0, y0, z0, bv, bm, blk, sc):
    """:func:`_merge_leaf` of a leaf of 3-vectors (the velocity's) in place, its components written
    out: the leaf's 512 voxels (``pv`` (512, 3), ``pm``, ``pa``; at index origin ``(x0, y0, z0)``)
    merged with the new grid's (``nv``, ``nm``; read when ``has``), and written to the padded atlas
    block ``blk`` of ``bv`` / ``bm`` as well when ``blk >= 0`` (:func:`_own_block`).  The re-basing
    map's terms are :func:`_add_rebasing`'s, their products made once per row of the leaf (``sc``
    (3, 3, 8) scratch): the same operations in the same order, so the same bits.  Returns whether
    the leaf has an active voxel after, and the largest squared norm of its active voxels (0.0 when
    ``blk < 0``)."""
    act = False
    best = 0.0
    if do_rel:
        for c in range(3):
            for i in range(8):
                sc[c, 0, i] = rel[c, 0] * (x0 + i)
                sc[c, 1, i] = rel[c, 1] * (y0 + i)
                sc[c, 2, i] = rel[c, 2] * (z0 + i)
    r0 = rel[0, 3]
    r1 = rel[1, 3]
    r2 = rel[2, 3]
    for a in range(8):
        for b in range(8):
            for cc in range(8):
                v = a * 64 + b * 8 + cc
                if has and nm[v]:
                    if mode == 0:
                        pv[v, 0] = nv[v, 0]
                        pv[v, 1] = nv[v, 1]
                        pv[v, 2] = nv[v, 2]
                    elif mode == 1:
                        pv[v, 0] = np.float64(nv[v, 0]) - vo[0]
                        pv[v, 1] = np.float64(nv[v, 1]) - vo[1]
                        pv[v, 2] = np.float64(nv[v, 2]) - vo[2]
                    else:
                        pv[v, 0] = np.float64(nv[v, 0]) - (base[0] + off[v, 0])
                        pv[v, 1] = np.float64(nv[v, 1]) - (base[1] + off[v, 1])
                        pv[v, 2] = np.float64(nv[v, 2]) - (base[2] + off[v, 2])
                    pm[v] = True
                    pa[v] = 0
                    act = True
                elif pm[v] and (max_age < 0 or pa[v] < max_age):
                    pa[v] += 1
                    if do_rel:
                        pv[v, 0] = np.float64(pv[v, 0]) + (((sc[0, 0, a] + sc[0, 1, b]) + sc[0, 2, cc]) + r0)
                        pv[v, 1] = np.float64(pv[v, 1]) + (((sc[1, 0, a] + sc[1, 1, b]) + sc[1, 2, cc]) + r1)
                        pv[v, 2] = np.float64(pv[v, 2]) + (((sc[2, 0, a] + sc[2, 1, b]) + sc[2, 2, cc]) + r2)
                    act = True
                else:
                    pv[v, 0] = 0.0
                    pv[v, 1] = 0.0
                    pv[v, 2] = 0.0
                    pm[v] = False
                    pa[v] = 0
                if blk >= 0:
                    d = blk * _PAD + a * 81 + b * 9 + cc
                    bv[d, 0] = pv[v, 0]
                    bv[d, 1] = pv[v, 1]
                    bv[d, 2] = pv[v, 2]
                    bm[d] = pm[v]
                    if pm[v]:
                        best = max(best, sq_norm3(pv[v, 0], pv[v, 1], pv[v, 2]))
    return act, best


@numba.njit(cache=True)
def _index_row(ikeys, a, b, key):
    """The row of ``key`` among the sorted ``ikeys[a:b]`` (-1: not there)."""
    lo = a
    hi = b
    while lo < hi:
        mid = (lo + hi) >> 1
        if ikeys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo if lo < b and ikeys[lo] == key else -1


@numba.njit(cache=True)
def _leaf_key(ox, oy, oz):
    """The packed key (:func:`vdbflow.core.grid.leaf_keys`) of the leaf at index origin ``o``."""
    return (((ox >> 3) + _KEY_BIAS) << 42) | (((oy >> 3) + _KEY_BIAS) << 21) | ((oz >> 3) + _KEY_BIAS)


#: the two helpers under public names, for field.atlasmemo's reach look-up (the kernels here call
#: them by their own)
index_row, leaf_key = _index_row, _leaf_key


@numba.njit(cache=True)
def _pad_block(pv, pm, val, msk, rows, j, blk, keys, org, C):
    """The +1 face, edge and corner of need leaf ``j``'s padded block ``blk``: the voxels of the need
    leaf there (``keys`` sorted; its values ``val[rows[i]]``), else the background (+0.0, inactive)."""
    for n in range(1, 8):
        da = n >> 2
        db = (n >> 1) & 1
        dc = n & 1
        nx = org[j, 0] + 8 * da
        ny = org[j, 1] + 8 * db
        nz = org[j, 2] + 8 * dc
        nb = -1
        if max(nx, ny, nz) >> 3 < _KEY_BIAS:  # else beyond the keys' range: no leaf
            nb = _index_row(keys, 0, keys.shape[0], _leaf_key(nx, ny, nz))
        for a in range(8 * da, 8 + da):
            for b in range(8 * db, 8 + db):
                for c in range(8 * dc, 8 + dc):
                    d = blk * _PAD + a * 81 + b * 9 + c
                    if nb >= 0:
                        ra = (a & 7) * 64 + (b & 7) * 8 + (c & 7)
                        for q in range(C):
                            pv[d, q] = val[rows[nb], ra, q]
                        pm[d] = msk[rows[nb], ra]
                    else:
                        for q in range(C):
                            pv[d, q] = 0.0
                        pm[d] = False


@numba.njit(cache=True, inline="always")
def sq_norm3(a, b, c):
    """The squared norm of a stored 3-vector (float32 or float64 components), taken in float64: the
    speed bound's arithmetic, shared by the lazy window's kernels."""
    x = np.float64(a)
    y = np.float64(b)
    z = np.float64(c)
    return x * x + y * y + z * z


@numba.njit(cache=True)
def _own_block(pv, pm, val, msk, s, j):
    """Leaf ``s``'s 512 voxels into padded block ``j``; returns their largest squared norm among the
    active ones (0.0: none, or not 3-vectors)."""
    C = val.shape[2]
    best = 0.0
    for a in range(8):
        for b in range(8):
            for c in range(8):
                v = a * 64 + b * 8 + c
                d = j * _PAD + a * 81 + b * 9 + c
                for q in range(C):
                    pv[d, q] = val[s, v, q]
                pm[d] = msk[s, v]
                if msk[s, v] and C == 3:
                    best = max(best, sq_norm3(val[s, v, 0], val[s, v, 1], val[s, v, 2]))
    return best


@numba.njit(cache=True)
def interval_kernel(
    hkeys,
    skeys,
    sslot,
    val,
    msk,
    age,
    act,
    pres,
    at,
    nrm,
    sel,
    p,
    nxt,
    lo,
    base,
    ikeys,
    istarts,
    ivals,
    imsk,
    chain,
    mode,
    vo,
    off,
    rel,
    do_rel,
    max_age,
    org,
    pa_val,
    pa_msk,
    pb_val,
    pb_msk,
    prev,
    cur,
):
    """The lazy window's fields of one interval in one pass (see :mod:`vdbflow.field.lazy`): each
    need leaf ``sel[j]`` (a slot; in their keys' order) of the held window (per slot its key
    ``hkeys``, ``val`` (n, 512, C), ``msk`` / ``age`` (n, 512), ``act`` / ``pres`` (n,), and its chain
    position ``at`` (n,), the largest squared norm ``nrm`` (n,) of its last pb block's active voxels;
    ``skeys`` the keys sorted, ``sslot`` their slots) is
    brought to position ``p`` in place, merge by merge (a leaf at -1, without its history yet, takes
    it from the grids of the last ``max_age + 1`` positions, as :func:`history_kernel` does; grid
    rows found in the index ``ikeys`` / ``istarts`` / ``ivals`` / ``imsk`` of the
    chain's substeps ``chain``), and, when ``nxt``, once more to position ``p + 1``, in place too
    (after the window at ``p`` is written to its atlas).  Per-position terms (as
    :meth:`LazyWindow._all_terms`): ``mode``, ``vo``, ``off``, ``rel``, ``do_rel``; ``base`` (G, m, 3)
    the frame-relative base of need leaf ``j`` at position ``lo + g``.  In the padded sampler atlases
    of the held leaves (a block of :data:`vdbflow.field._kernels.PAD` rows per leaf) of the window at
    ``p`` (``pa_*``) and ``p + 1`` (``pb_*``, when ``nxt``) the need leaves' blocks are written (the
    others are left as they are: no sample inside the reach reads them); returns the largest squared
    norm of their active voxels (float64).  ``prev`` (n,) bool, when not empty: the need leaves of
    the last interval, whose ``pb_*`` atlas (the window at ``p``, now ``pa_*``) is kept: a block of
    ``pa_*`` is written again only when its leaf or one of its +1 neighbours joined or left the
    need set (the others are already what they would be written as).  ``cur`` (n or more,) bool:
    this interval's need leaves are written into it (the next interval's ``prev``)."""
    m = sel.shape[0]
    C = val.shape[2]
    keys = np.empty(m, np.int64)
    sc = np.empty((3, 3, 8))
    p0 = 0 if max_age < 0 else max(0, p - max_age)
    have = np.empty(p - p0 + 1, np.int64)
    rows = np.empty(p - p0 + 1, np.int64)
    for j in range(m):
        s = sel[j]
        keys[j] = hkeys[s]
        if at[s] < 0:  # no history yet: the window at p from the last max_age + 1 grids
            nh = 0
            for q in range(p, p0 - 1, -1):
                r = _index_row(ikeys, istarts[chain[q]], istarts[chain[q] + 1], keys[j])
                if r >= 0:
                    have[nh] = q
                    rows[nh] = r
                    nh += 1
            act[s] = _leaf_history(
                ivals, imsk, have, rows, nh, p, lo, mode, vo, base, j, off, rel, do_rel,
                org[s, 0], org[s, 1], org[s, 2], val[s], msk[s], age[s],
            )  # fmt: skip
            pres[s] = act[s]
            at[s] = p
        while at[s] < p:
            q = at[s] + 1
            r = _index_row(ikeys, istarts[chain[q]], istarts[chain[q] + 1], keys[j])
            if (r >= 0 or act[s]) and C == 3:
                act[s] = _merge3(
                    val[s], msk[s], age[s], ivals[max(r, 0)], imsk[max(r, 0)], r >= 0, mode[q], vo[q],
                    base[q - lo, j], off[q], rel[q], do_rel[q], max_age, org[s, 0], org[s, 1], org[s, 2],
                    pa_val, pa_msk, -1, sc,
                )[0]  # fmt: skip
            elif r >= 0 or act[s]:
                act[s] = _merge_leaf(
                    val, msk, age, s, ivals, imsk, r, mode[q], vo[q], base[q - lo, j], off[q], rel[q], do_rel[q],
                    max_age, org, val, msk, age, s,
                )  # fmt: skip
            at[s] = q
    best = 0.0
    orgj = np.empty((m, 3), np.int64)
    for j in range(m):
        for c in range(3):
            orgj[j, c] = np.int64(org[sel[j], c])
    kept = np.zeros(m, np.bool_)  # need leaves whose pa block is the last interval's pb block
    for s in range(val.shape[0]):
        cur[s] = False
    for j in range(m):
        cur[sel[j]] = True
    if prev.shape[0]:
        for j in range(m):
            kept[j] = prev[sel[j]] and _same_faces(skeys, sslot, cur, prev, orgj, j)
    # the window at p: own voxels, then the faces (the need leaves' voxels at the same position)
    for j in range(m):
        if kept[j]:
            best = max(best, nrm[sel[j]])  # the kept block's, made with it
        else:
            best = max(best, _own_block(pa_val, pa_msk, val, msk, sel[j], sel[j]))
    for j in range(m):
        if not kept[j]:
            _pad_block(pa_val, pa_msk, val, msk, sel, j, sel[j], keys, orgj, C)
    if not nxt:
        return best
    # the window at p + 1, merged in place into the held leaves and their pb blocks
    q = p + 1
    for j in range(m):
        s = sel[j]
        r = _index_row(ikeys, istarts[chain[q]], istarts[chain[q] + 1], keys[j])
        if C == 3:
            act[s], nb = _merge3(
                val[s], msk[s], age[s], ivals[max(r, 0)], imsk[max(r, 0)], r >= 0, mode[q], vo[q],
                base[q - lo, j], off[q], rel[q], do_rel[q], max_age, org[s, 0], org[s, 1], org[s, 2],
                pb_val, pb_msk, s, sc,
            )  # fmt: skip
        else:
            act[s] = _merge_leaf(
                val, msk, age, s, ivals, imsk, r, mode[q], vo[q], base[q - lo, j], off[q], rel[q], do_rel[q],
                max_age, org, val, msk, age, s,
            )  # fmt: skip
            nb = _own_block(pb_val, pb_msk, val, msk, s, s)
        best = max(best, nb)
        nrm[s] = nb
        at[s] = q
    for j in range(m):
        _pad_block(pb_val, pb_msk, val, msk, sel, j, sel[j], keys, orgj, C)
    return best


@numba.njit(cache=True)
def _same_faces(skeys, sslot, cur, prev, org, j):
    """Whether each +1 neighbour (face, edge, corner) of need leaf ``j`` (index origin ``org[j]``) is
    a need leaf now (``cur``, per slot of the held leaves: sorted keys ``skeys``, their slots
    ``sslot``) exactly when it was (``prev``)."""
    for n in range(1, 8):
        nx = org[j, 0] + 8 * (n >> 2)
        ny = org[j, 1] + 8 * ((n >> 1) & 1)
        nz = org[j, 2] + 8 * (n & 1)
        if max(nx, ny, nz) >> 3 >= _KEY_BIAS:  # beyond the keys' range: no leaf
            continue
        r = _index_row(skeys, 0, skeys.shape[0], _leaf_key(nx, ny, nz))
        if r >= 0 and cur[sslot[r]] != prev[sslot[r]]:
            return False
    return True


@numba.njit(cache=True, inline="always")
def reach_box(xyz_is, n, maps, radius, l0, l1):
    """The leaves point ``n`` of ``xyz_is`` (N, 3) can reach, as an inclusive box of leaf coordinates
    (into ``l0``, ``l1`` (3,) int64): the box of every map ``G`` of ``maps`` (M, 3, 4 or more columns;
    none: the identity) around ``G y`` (half-width ``radius`` times each row's absolute sum),
    widened by the sampler's stencil (-1 .. +2 voxels), within the leaf keys' range (no grid has a
    leaf beyond it).  The one box arithmetic of :func:`reach_kernel` and of
    :meth:`vdbflow.field.atlasmemo.AtlasMemo.atlas_reached`.  Returns whether the box is finite."""
    M = maps.shape[0]
    finite = True
    for r in range(3):
        lo = np.inf
        hi = -np.inf
        for g in range(max(M, 1)):
            if M == 0:
                c = xyz_is[n, r]
                half = radius
            else:
                c = maps[g, r, 0] * xyz_is[n, 0] + maps[g, r, 1] * xyz_is[n, 1]
                c += maps[g, r, 2] * xyz_is[n, 2] + maps[g, r, 3]
                half = (abs(maps[g, r, 0]) + abs(maps[g, r, 1]) + abs(maps[g, r, 2])) * radius
            lo = min(lo, c - half)
            hi = max(hi, c + half)
        if not (np.isfinite(lo) and np.isfinite(hi)):
            finite = False
            lo = hi = 0.0
        lo = min(max(lo, -8.0 * _KEY_BIAS), 8.0 * _KEY_BIAS)  # no leaf beyond the keys' range
        hi = min(max(hi, -8.0 * _KEY_BIAS), 8.0 * _KEY_BIAS - 24.0)
        l0[r] = max((np.int64(np.floor(lo)) - 1) >> 3, -_KEY_BIAS)
        l1[r] = (np.int64(np.floor(hi)) + 2) >> 3
    return finite


@numba.njit(cache=True)
def reach_kernel(xyz_is, maps, radius, held):
    """The leaves of :func:`vdbflow.field.lazy.reach_keys` in one pass: every leaf of each point's
    :func:`reach_box`.  When each is among the sorted keys ``held``: ``(positions, True)``, their
    positions in ``held`` (ascending, once each); else ``(keys, False)``, the reach's leaf keys
    (unsorted, repeated where boxes overlap: sorting here would compile numba's sort)."""
    N = xyz_is.shape[0]
    l0 = np.empty((N, 3), np.int64)
    l1 = np.empty((N, 3), np.int64)
    total = 0
    for n in range(N):
        reach_box(xyz_is, n, maps, radius, l0[n], l1[n])
        cnt = 1
        for r in range(3):
            cnt *= max(l1[n, r] - l0[n, r] + 1, 0)
        total += cnt
    nh = held.shape[0]
    if nh:
        mark = np.zeros(nh, np.bool_)
        found = 0
        ok = True
        for n in range(N):
            for a in range(l0[n, 0], l1[n, 0] + 1):
                for b in range(l0[n, 1], l1[n, 1] + 1):
                    for c in range(l0[n, 2], l1[n, 2] + 1):
                        i = _index_row(held, 0, nh, ((a + _KEY_BIAS) << 42) | ((b + _KEY_BIAS) << 21) | (c + _KEY_BIAS))
                        if i < 0:
                            ok = False
                            break
                        if not mark[i]:
                            mark[i] = True
                            found += 1
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            out = np.empty(found, np.int64)
            i = 0
            for r in range(nh):
                if mark[r]:
                    out[i] = r
                    i += 1
            return out, True
    keys = np.empty(total, np.int64)
    i = 0
    for n in range(N):
        for a in range(l0[n, 0], l1[n, 0] + 1):
            for b in range(l0[n, 1], l1[n, 1] + 1):
                for c in range(l0[n, 2], l1[n, 2] + 1):
                    keys[i] = ((a + _KEY_BIAS) << 42) | ((b + _KEY_BIAS) << 21) | (c + _KEY_BIAS)
                    i += 1
    return keys, False

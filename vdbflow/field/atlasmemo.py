"""What ``vdbflow advect --watch`` keeps between its runs of the lazy window: each interval's sampler fields.

Owns :class:`AtlasMemo`, handed to :func:`vdbflow.advect_sequence` as ``fields_memo``.  Where the
history window is sampled lazily (:mod:`vdbflow.field.lazy`: merged only at the leaves the points
reach), the field tuples of each substep interval -- the window at the interval's first and second
grid, as padded sampler atlases at a set of leaves -- depend on the cache, the window, its start and
the reference frame, never on the points, except through *which* leaves they hold.  The memo keeps,
per chain (the direction and where the window starts) and interval, the fields an earlier call
made, at the leaves its points could reach plus :attr:`AtlasMemo.margin` voxels around them; a later
call whose points' reach is inside those leaves samples them as they are.  A sample reads only
leaves inside its reach, and an atlas at more leaves holds the same values at those (see
:mod:`vdbflow.field.lazy`), so the result is the one without the memo, bit for bit.  An interval
whose reach leaves the kept leaves is merged lazily as without the memo, and its fields replace the
kept ones.

It is a :class:`dict` too: where the window is not sampled lazily, :func:`advect_sequence` keeps whole
merged fields in it, as in a plain dict.  Both kinds count against one budget (:attr:`budget`, bytes):
past it, the lazy fields of other chains (an earlier key frame's) are let go, the oldest first, as far
as the new ones need, and then nothing more is kept (the intervals not kept are merged again on each
call, the same bits).
"""

from __future__ import annotations

from ..core.jit import numba
import numpy as np

from ..core.limits import memory_cap
from ._kernels import PAD
from .window import NO_MAPS, index_row, leaf_key, reach_box

__all__ = ["AtlasMemo", "reached"]

#: voxels kept around the reach (index units): a drawing moved by less keeps within the kept leaves
MARGIN = 2.0


class AtlasMemo(dict):
    """The fields of a lazy window's intervals kept between calls (see the module docstring).

    Parameters
    ----------
    budget : int or None
        Bytes kept at most, the atlases' and the whole fields' together (default half of
        :func:`vdbflow.core.limits.memory_cap`: 4 GiB).
    margin : float
        Voxels (index units) of reach added around the points' when fields are made to be kept.
    whole : bool
        Keep whole merged fields instead where they surely fit (:meth:`whole_fits`): a re-run then
        merges nothing however far the drawing moved.
    """

    def __init__(self, *, budget: int | None = None, margin: float = MARGIN, whole: bool = True):
        super().__init__()
        self.whole = bool(whole)
        self.budget = int(memory_cap() // 2 if budget is None else budget)
        self.margin = float(margin)
        self._atlases: dict = {}
        self._chains: dict = {}  # bytes kept per chain
        self._whole: dict = {}  # per history index and max_age: (the index, whether the whole fields fit)
        self._maps: dict = {}
        self._other: dict = {}
        self.hits = 0  # intervals sampled from kept fields
        self.misses = 0  # intervals merged (kept unless past the budget)

    def whole_fits(self, seq, window) -> bool:
        """Whether the whole merged fields of ``seq`` through ``window`` surely fit in half the budget
        (then they are kept whole, and a re-run merges nothing whatever the drawing): a bound from
        the history index's leaf counts, each window at most the leaves of its last ``max_age + 1``
        grids and of the whole cache (values, masks and ages of 3 float32 components a voxel)."""
        hist = getattr(seq, "history", None)
        if hist is None or not self.whole:
            return False
        key = (id(hist), window.max_age)  # (the bound is the window's)
        got = self._whole.get(key)
        if got is None:
            counts = np.diff(np.asarray(hist.starts, np.int64))
            age = len(counts) if window.max_age is None else int(window.max_age) + 1
            run = np.convolve(counts, np.ones(min(age, len(counts)), np.int64))[: len(counts)]
            distinct = len(np.unique(np.asarray(hist.keys))) if run.max(initial=0) > 0 else 0
            leaves = int(np.minimum(run, distinct).sum())
            got = self._whole[key] = (hist, leaves * 512 * (3 * 4 + 1 + 4) <= self.budget // 2)
        return got[1]

    @property
    def used(self) -> int:
        """Bytes kept (atlases and whole fields)."""
        return int(self.get("bytes", 0))

    def atlas(self, key, need: np.ndarray):
        """The kept ``(fa, fb, speed)`` of interval ``key`` when its leaves hold every key of ``need``
        (sorted), else None."""
        got = self._atlases.get(key)
        if got is None or not _covered(need, got[0]):
            return None
        return got[1]

    def atlas_reached(self, key, xyz_is: np.ndarray, maps, radius: float):
        """:meth:`atlas` for the leaves :func:`vdbflow.field.lazy.reach_keys` would give ``xyz_is``
        (N, 3), ``maps`` (M, 3, 4 or more columns; None: the identity) and ``radius``, without
        listing them: each point's box of leaves (:func:`vdbflow.field.window.reach_box`, the same
        arithmetic as ``reach_keys``'s) is looked up in the kept leaves."""
        got = self._atlases.get(key)
        return None if got is None or not reached(got[0], xyz_is, maps, radius) else got[1]

    def room(self, key, leaves: int, field: tuple) -> bool:
        """Whether interval ``key``'s two fields at ``leaves`` leaves, of ``field``'s value type, may
        fit in the budget, the other chains' let go (checked before they are copied)."""
        row = field[1].shape[1] * field[1].dtype.itemsize + 1
        return self.used - self._other_chains(key) + 2 * leaves * (PAD * row + 8) <= self.budget

    def _other_chains(self, key) -> int:
        return sum(b for c, b in self._chains.items() if c != key[0])

    def _drop(self, key) -> int:
        got = self._atlases.pop(key, None)
        if got is None:
            return 0
        self._chains[key[0]] -= got[2]
        return got[2]

    def keep_atlas(self, key, keys: np.ndarray, fields: tuple) -> bool:
        """Keep interval ``key`` (``(chain, grid)``)'s ``fields`` ``(fa, fb, speed)`` made at the sorted
        leaves ``keys`` (replacing what it kept of ``key``); past the budget, the fields of other chains
        (another key frame's or window start's) go first, the oldest first, and then nothing more is
        kept; whether kept."""
        if not self._atlases and not self._chains:  # the first: load the look-up's compiled code now, not in a re-run
            _reach_covered(np.zeros((1, 3)), NO_MAPS, 0.0, np.asarray(keys, np.int64))
        size = keys.nbytes + sum(_nbytes(f) for f in {id(f): f for f in fields[:2]}.values())
        used = self.used - self._drop(key)
        if used + size > self.budget and self._other_chains(key):
            for other in [k for k in self._atlases if k[0] != key[0]]:
                used -= self._drop(other)
                if used + size <= self.budget:
                    break
        if used + size > self.budget:
            self["bytes"] = used
            return False
        self._atlases[key] = (keys, fields, size)
        self._chains[key[0]] = self._chains.get(key[0], 0) + size
        self["bytes"] = used + size
        return True

    def maps(self, key, make):
        """The reference frame's stage maps of an interval (``key``: the reference time, the
        interval's start and step, steps and order), made by ``make()`` once and kept (they are the
        same every call, and a few kB an interval)."""
        got = self._maps.get(key)
        if got is None:
            got = self._maps[key] = make()
            got.flags.writeable = False
        return got

    def kept(self, key, make):
        """What ``make()`` returns, made once per ``key`` and kept (the caller's values that depend on
        the drawing not at all, or only through what ``key`` digests: the window pre-rolled up to the
        key, the key's grid, an emitted stroke's curves for its inputs); the newest 64 keys, outside
        the budget (a few MB each)."""
        got = self._other.get(key)
        if got is None:
            if len(self._other) >= 64:  # the oldest go first
                self._other.pop(next(iter(self._other)))
            got = self._other[key] = make()
        return got

    def atlas_count(self) -> int:
        return len(self._atlases)


def reached(held: np.ndarray, xyz_is: np.ndarray, maps, radius: float) -> bool:
    """Whether the sorted leaf keys ``held`` hold every leaf :func:`vdbflow.field.lazy.reach_keys`
    would give ``xyz_is`` (N, 3), ``maps`` (M, 3, 4 or more columns; None: the identity) and
    ``radius``, without listing them: each point's box of leaves
    (:func:`vdbflow.field.window.reach_box`, the same arithmetic as ``reach_keys``'s) is looked up."""
    G = NO_MAPS if maps is None else np.ascontiguousarray(np.asarray(maps, np.float64)[:, :12]).reshape(-1, 3, 4)
    return bool(_reach_covered(np.ascontiguousarray(xyz_is, np.float64), G, radius, held))


@numba.njit(cache=True, nogil=True)
def _reach_covered(xyz, G, radius, held):  # pragma: no cover - compiled
    """Whether every leaf of every point's reach box (:func:`vdbflow.field.window.reach_box`: the
    leaves :func:`vdbflow.field.lazy.reach_keys` lists) is among the sorted ``held``."""
    n_held = held.shape[0]
    l0 = np.empty(3, np.int64)
    l1 = np.empty(3, np.int64)
    for i in range(xyz.shape[0]):
        if not reach_box(xyz, i, G, radius, l0, l1):
            return False
        for x in range(l0[0], l1[0] + 1):
            for y in range(l0[1], l1[1] + 1):
                for z in range(l0[2], l1[2] + 1):
                    if index_row(held, 0, n_held, leaf_key(x << 3, y << 3, z << 3)) < 0:
                        return False
    return True


def _nbytes(field: tuple) -> int:
    return sum(int(getattr(a, "nbytes", 0)) for a in field)


def _covered(keys: np.ndarray, held: np.ndarray) -> bool:
    if not len(keys):
        return True
    if not len(held):
        return False
    pos = np.minimum(np.searchsorted(held, keys), len(held) - 1)
    return bool(np.all(held[pos] == keys))

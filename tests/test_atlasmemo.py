"""The lazy window's fields kept between calls (field.atlasmemo, ``advect --watch``): bit for bit a call without them."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import HistoryWindow
from vdbflow.field.atlasmemo import AtlasMemo
from vdbflow.field.frames import Frame
from vdbflow.field.options import Integration
from vdbflow.field.sequence import advect_sequence

from test_lazy import FPS, S, _grids, _points, _same, _turning, _with_history


@pytest.mark.parametrize(
    "frame, backward, preroll", [(None, False, 0.3), ("turning", False, None), ("turning", True, None)]
)
def test_a_changed_drawing_from_kept_fields_is_a_cold_run_bit_for_bit(tmp_path, rng, frame, backward, preroll):
    times = np.arange(S) / FPS
    _, indexed = _with_history(tmp_path, _grids(rng), times)
    fr = None if frame is None else Frame.from_callable(_turning, name="turning")
    kw = dict(window=HistoryWindow(max_age=8), frame=fr, order=4, method="active", progress=False)
    t0, t1 = (times[30] + 0.01, times[3]) if backward else (times[5] + 0.01, times[-1])
    kw["window_from"] = None if preroll is None else t0 - preroll
    pts = _points(rng)
    memo = AtlasMemo(whole=False)
    first = advect_sequence(indexed, pts, t0, t1, fields_memo=memo, **kw)
    _same(first, advect_sequence(indexed, pts, t0, t1, **kw))
    kept = memo.atlas_count()
    assert kept == (len(first.times) - 1) // Integration().steps_per_substep  # every interval's
    assert memo.misses == kept and memo.hits == 0 and memo.used > 0
    # the same drawing again: every interval from the kept fields
    memo.hits = memo.misses = 0
    _same(first, advect_sequence(indexed, pts, t0, t1, fields_memo=memo, **kw))
    assert memo.misses == 0 and memo.hits == kept
    # a changed drawing: points moved by a fraction of a voxel, from the kept fields
    for shift, kept_ones in ((0.1, True), (6.0, False)):  # then some moved by leaves: merged again
        moved = pts + rng.normal(scale=shift, size=pts.shape) * (np.arange(len(pts))[:, None] < 5)
        memo.hits = memo.misses = 0
        got = advect_sequence(indexed, moved, t0, t1, fields_memo=memo, **kw)
        _same(advect_sequence(indexed, moved, t0, t1, **kw), got)
        assert (memo.hits > 0) if kept_ones else (memo.misses > 0)
    # and the first drawing again, after fields were replaced
    _same(first, advect_sequence(indexed, pts, t0, t1, fields_memo=memo, **kw))


def test_past_its_budget_the_memo_keeps_nothing_more_and_the_result_is_the_same(tmp_path, rng):
    times = np.arange(S) / FPS
    _, indexed = _with_history(tmp_path, _grids(rng), times)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    ref = advect_sequence(indexed, pts, t0, t1, **kw)
    full = AtlasMemo(whole=False)
    advect_sequence(indexed, pts, t0, t1, fields_memo=full, **kw)
    budget = full.used // 3
    memo = AtlasMemo(budget=budget, whole=False)
    _same(ref, advect_sequence(indexed, pts, t0, t1, fields_memo=memo, **kw))
    assert 0 < memo.used <= budget and 0 < memo.atlas_count() < full.atlas_count()
    memo.hits = memo.misses = 0
    _same(ref, advect_sequence(indexed, pts, t0, t1, fields_memo=memo, **kw))
    assert memo.used <= budget
    assert memo.hits == memo.atlas_count() and memo.misses == full.atlas_count() - memo.atlas_count()
    none = AtlasMemo(budget=0, whole=False)
    _same(ref, advect_sequence(indexed, pts, t0, t1, fields_memo=none, **kw))
    assert none.used == 0 and none.atlas_count() == 0


def test_the_reach_is_looked_up_as_the_lazy_window_lists_it(rng):
    from vdbflow.field.lazy import reach_keys

    xyz = rng.uniform(-40.0, 40.0, (30, 3))
    maps = [None, rng.normal(size=(5, 33))]
    for m in maps:
        for r in (0.0, 0.7, 5.0):
            need = reach_keys(xyz, None if m is None else [g[:12].reshape(3, 4) for g in m], r)
            memo = AtlasMemo(whole=False)
            memo.keep_atlas("k", need, ("fa", "fb", 1.0))
            assert memo.atlas_reached("k", xyz, m, r) == ("fa", "fb", 1.0)
            assert memo.atlas("k", need) is not None
            memo.keep_atlas("k", need[1:], ("fa", "fb", 1.0))  # a leaf short: not kept
            assert memo.atlas_reached("k", xyz, m, r) is None and memo.atlas("k", need) is None


def test_past_its_budget_another_start_s_fields_replace_the_oldest_chain_s(tmp_path, rng):
    times = np.arange(S) / FPS
    _, indexed = _with_history(tmp_path, _grids(rng), times)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts = _points(rng)
    starts = (times[5] + 0.01, times[9] + 0.01)  # two key frames: two chains
    sizes = []
    for t0 in starts:
        one = AtlasMemo(whole=False)
        advect_sequence(indexed, pts, t0, times[-1], fields_memo=one, **kw)
        sizes.append(one.used)
    memo = AtlasMemo(budget=int(max(sizes) * 1.2), whole=False)  # room for one chain at a time
    for i, t0 in enumerate((*starts, starts[0])):
        memo.hits = memo.misses = 0
        got = advect_sequence(indexed, pts, t0, times[-1], fields_memo=memo, **kw)
        _same(advect_sequence(indexed, pts, t0, times[-1], **kw), got)
        assert memo.used <= memo.budget and memo.misses > 0
        assert memo.hits == 0 or i == 2  # the first start's fields that the second's left are taken
        memo.hits = memo.misses = 0  # and replaced as many as its own needed: all of them kept
        _same(got, advect_sequence(indexed, pts, t0, times[-1], fields_memo=memo, **kw))
        assert memo.misses == 0 and memo.hits > 0


def test_whole_fields_that_surely_fit_are_kept_whole(tmp_path, rng):
    times = np.arange(S) / FPS
    _, indexed = _with_history(tmp_path, _grids(rng), times)
    kw = dict(window=HistoryWindow(max_age=8), order=4, method="active", progress=False)
    pts, t0, t1 = _points(rng), times[5] + 0.01, times[-1]
    memo = AtlasMemo()
    assert memo.whole_fits(indexed, kw["window"])
    assert not AtlasMemo(budget=2 << 20).whole_fits(indexed, kw["window"])  # a few leaves' room: lazy
    ref = advect_sequence(indexed, pts, t0, t1, **kw)
    _same(ref, advect_sequence(indexed, pts, t0, t1, fields_memo=memo, **kw))
    assert memo.atlas_count() == 0 and memo.used > 0  # whole fields
    moved = pts + 6.0  # far: the whole fields serve it too
    _same(
        advect_sequence(indexed, moved, t0, t1, **kw), advect_sequence(indexed, moved, t0, t1, fields_memo=memo, **kw)
    )
    assert memo.hits == memo.misses == 0


def test_whether_whole_fields_fit_is_asked_per_window(tmp_path, rng):
    """The bound grows with ``max_age``: one memo asked of two windows answers each as a new memo would."""
    times = np.arange(S) / FPS
    _, indexed = _with_history(tmp_path, _grids(rng), times)
    short, long = HistoryWindow(max_age=0), HistoryWindow(max_age=None)
    budget = next(
        b
        for b in (1 << k for k in range(16, 40))
        if AtlasMemo(budget=b).whole_fits(indexed, short) and not AtlasMemo(budget=b).whole_fits(indexed, long)
    )
    for first, then in ((short, long), (long, short)):
        memo = AtlasMemo(budget=budget)
        assert [memo.whole_fits(indexed, w) for w in (first, then)] == [first is short, then is short]

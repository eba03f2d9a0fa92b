"""The lazy history window (field.lazy, io.history): bit for bit the whole window's merge."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import pytest

from vdbflow import HistoryWindow, SparseGrid, Transform
from vdbflow.core.grid import keys_to_leaf, leaf_keys
from vdbflow.field import lazy
from vdbflow.field.frames import Frame
from vdbflow.field.sequence import MotionSequence, advect_sequence, start_window
from vdbflow.io.history import HISTORY_DIR, HistoryWriter, open_history

TR = Transform.uniform(0.5)
S = 40
FPS = 24.0


def _grids(rng, *, inactive=0.0, step=(1, 0, 0), gain=1.0):
    """``S`` substep grids: a blob of voxels moving ``step`` voxels a substep (it crosses leaves),
    two thirds of it active, velocities of a few voxels a substep (times ``gain``) that change in time."""
    grids = []
    base = np.stack(np.meshgrid(*[np.arange(-12, 13)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    for s in range(S):
        ijk = base[rng.random(len(base)) < 0.66] + np.asarray(step) * s
        vals = (gain * (rng.normal(size=(len(ijk), 3)) * 4 + [12, 3, -2] + 4 * np.sin(s / 3))).astype(np.float32)
        g = SparseGrid.from_coords(ijk, vals, transform=TR, name="vel")
        if inactive:
            lv = np.array(g.leaf_values)
            lv[~g.leaf_masks] = inactive
            g = g.replace(leaf_values=lv)
        grids.append(g)
    return grids


def _with_history(tmp_path, grids, times, *, staggered=False, digest="d" * 32):
    seq = MotionSequence.from_grids(grids, times)
    w = HistoryWriter(tmp_path, digest)
    for g in grids:
        w.add(g)
    w.commit({"times": list(times), "offsets": [[0, 0, 0]] * len(grids), "split": False, "staggered": staggered})
    w.close()
    return seq, dataclasses.replace(seq, history=open_history(tmp_path, digest))


def _turning(t):
    """A frame that translates and turns faster and faster (its velocity changes every substep)."""
    a = 0.4 * t * t
    c, s = np.cos(a), np.sin(a)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    m[:3, 3] = [3 * t, -t * t, 0.5]
    return m


def _points(rng, n=60):
    return rng.uniform(-6.0, 6.0, (n, 3))


def _same(a, b):
    assert a.xyz_ws.shape == b.xyz_ws.shape
    np.testing.assert_array_equal(a.xyz_ws, b.xyz_ws)
    np.testing.assert_array_equal(a.inside, b.inside)
    np.testing.assert_array_equal(a.times, b.times)


@pytest.mark.parametrize(
    "max_age, frame, time_interpolation, backward, preroll",
    [
        (3, None, "linear", False, None),
        (10, "turning", "linear", False, 0.3),
        (None, None, "hold", False, 0.2),
        (6, "turning", "linear", True, None),
        (0, None, "linear", False, 0.25),
        (12, "turning", "hold", True, 1.4),
    ],
)
def test_the_lazy_window_is_the_whole_merge_bit_for_bit(
    tmp_path, rng, max_age, frame, time_interpolation, backward, preroll
):
    times = np.arange(S) / FPS
    whole, indexed = _with_history(tmp_path, _grids(rng), times)
    fr = None if frame is None else Frame.from_callable(_turning, name="turning")
    win = HistoryWindow(max_age=max_age)
    assert lazy.applies(indexed, win, fr, "frame") and not lazy.applies(whole, win, fr, "frame")
    t0, t1 = (times[30] + 0.01, times[3]) if backward else (times[5] + 0.01, times[-1])
    wf = None if preroll is None else (t0 + preroll if backward else t0 - preroll)
    kw = dict(window=win, frame=fr, time_interpolation=time_interpolation, order=4, method="active")
    pts = _points(rng)
    ref = advect_sequence(whole, pts, t0, t1, window_from=wf, progress=False, **kw)
    got = advect_sequence(indexed, pts, t0, t1, window_from=wf, progress=False, **kw)
    _same(ref, got)
    assert ref.inside.mean() > 0.15  # the points do see the field
    moved = np.linalg.norm(ref.xyz_ws[-1] - ref.xyz_ws[0], axis=1)
    assert moved.max() > 8 * 0.5  # at least a leaf: the lazy window grows
    if wf is not None:  # the window handed in, as advect_keyframe does
        st = start_window(whole, t0, window=win, window_from=wf, backward=backward, frame=fr)
        again = advect_sequence(indexed, pts, t0, t1, window_from=wf, window_state=st, progress=False, **kw)
        _same(ref, again)


def _uniform(voxels: float, substeps: int):
    """``S`` grids of one velocity along x, ``voxels`` a substep, in a box the points stay in for
    ``substeps``: a sample is the voxels' speed, so the stages run to the reach's edge."""
    ijk = np.stack(
        np.meshgrid(np.arange(-24, 24 + int(voxels * substeps)), *[np.arange(-14, 14)] * 2, indexing="ij"), -1
    )
    vals = np.zeros(ijk.shape, np.float32)
    vals[..., 0] = voxels * TR.voxel_size[0] * FPS
    return [SparseGrid.from_coords(ijk.reshape(-1, 3), vals.reshape(-1, 3), transform=TR, name="vel")] * S


@pytest.mark.parametrize(
    "order, steps, method, frame, field",
    [
        (1, 1, "active", None, "blob"),
        (2, 3, "trilinear", "turning", "blob"),
        (3, 1, "active", None, "fast"),
        (1, 3, "trilinear", "turning", "fast"),
        (2, 1, "active", None, "fast"),
        (3, 3, "trilinear", "turning", "blob"),
        (4, 3, "active", None, "fast"),
        (1, 1, "trilinear", None, "uniform"),
        (2, 3, "active", None, "uniform"),
        (3, 1, "trilinear", None, "uniform"),
        (4, 3, "active", None, "uniform"),
    ],
)
def test_the_lazy_window_is_the_whole_merge_for_every_scheme_and_step_count(
    tmp_path, rng, monkeypatch, order, steps, method, frame, field
):
    """The reach's radius differs most between schemes (RK3's ``A = 3``, RK2's end term) and step
    counts: each against the whole merge, in the blob of a voxel a substep, in one eight times as
    fast (a leaf an interval) and in a uniform field of four leaves a substep (every stage at the
    speed the reach is bounded by)."""
    monkeypatch.setattr(lazy, "GROW", 0)  # no leaves held beyond the reach
    times = np.arange(S) / FPS
    grids = _uniform(32.0, 12) if field == "uniform" else _grids(rng, gain=8.0 if field == "fast" else 1.0)
    whole, indexed = _with_history(tmp_path, grids, times)
    fr = None if frame is None else Frame.from_callable(_turning, name="turning")
    win = HistoryWindow(max_age=5)
    kw = dict(window=win, frame=fr, order=order, steps_per_substep=steps, method=method, progress=False)
    pts = _points(rng, 40)
    t0, t1 = times[5] + 0.01, times[15 if field == "uniform" else -1]
    ref = advect_sequence(whole, pts, t0, t1, window_from=times[2], **kw)
    got = advect_sequence(indexed, pts, t0, t1, window_from=times[2], **kw)
    _same(ref, got)
    assert ref.inside[steps].mean() > 0.3 and ref.inside.mean() > 0.05  # the points do see the field
    run = np.linalg.norm(np.diff(ref.xyz_ws, axis=0), axis=2).max() * steps / TR.voxel_size[0]  # voxels
    assert run > {"blob": 1.0, "fast": 8.0, "uniform": 31.9}[field]  # the fastest substep's


def test_the_window_is_merged_whole_where_the_lazy_one_does_not_apply(tmp_path, rng):
    times = np.arange(S) / FPS
    pts = _points(rng, 20)
    # a shifted window moves remembered voxels: merged whole, the same result
    whole, indexed = _with_history(tmp_path / "a", _grids(rng), times)
    win = HistoryWindow(max_age=5, shift=(3, 8, 0))
    assert not lazy.applies(indexed, win, None, "frame")
    _same(
        advect_sequence(whole, pts, times[2], times[-1], window=win, progress=False),
        advect_sequence(indexed, pts, times[2], times[-1], window=win, progress=False),
    )
    # inactive voxels that are not +0.0: the index says so, and the window is merged whole
    whole, indexed = _with_history(tmp_path / "b", _grids(rng, inactive=0.25), times)
    assert not indexed.history.zero_inactive
    assert not lazy.applies(indexed, HistoryWindow(max_age=5), None, "frame")
    # a point that stays put in the world where there is no velocity, in a moving frame
    whole, indexed = _with_history(tmp_path / "c", _grids(rng), times)
    fr = Frame.from_callable(_turning, name="turning")
    assert not lazy.applies(indexed, HistoryWindow(max_age=5), fr, "world")
    assert lazy.applies(indexed, HistoryWindow(max_age=5, anchor="frame"), None, "frame")
    assert not lazy.applies(indexed, HistoryWindow(max_age=5, anchor="frame"), fr, "frame")


def test_the_window_of_the_index_is_the_files_window(tmp_path, rng):
    times = np.arange(S) / FPS
    whole, indexed = _with_history(tmp_path, _grids(rng), times)
    win = HistoryWindow(max_age=7)
    a = start_window(whole, times[20], window=win, window_from=times[4])
    b = start_window(indexed, times[20], window=win, window_from=times[4])
    for k in ("leaf_origins", "leaf_values", "leaf_masks"):
        np.testing.assert_array_equal(getattr(a.grid, k), getattr(b.grid, k))
    np.testing.assert_array_equal(a.ages, b.ages)


def _cache(tmp_path):
    from test_cmd_advect_render import uniform_cache

    uniform_cache(tmp_path / "cache", step=(1, 0, 0))
    return tmp_path / "cache"


def test_a_cache_index_is_built_once_then_opens_without_headers_and_refuses_stale_files(tmp_path, monkeypatch):
    cache = _cache(tmp_path)
    seq = MotionSequence.open(cache)
    assert seq.history is None
    built = seq.with_history()
    assert built.history is not None and len(built.history) == len(seq)
    for k in range(len(seq)):  # the index holds the grids as the sequence reads them
        g, h = seq.grid(k), built.window_grid(k)
        order = np.argsort(g.leaf_origins[:, 0] * 1e6 + g.leaf_origins[:, 1] * 1e3 + g.leaf_origins[:, 2])
        horder = np.argsort(h.leaf_origins[:, 0] * 1e6 + h.leaf_origins[:, 1] * 1e3 + h.leaf_origins[:, 2])
        np.testing.assert_array_equal(g.leaf_values[order], h.leaf_values[horder])
        np.testing.assert_array_equal(g.leaf_masks[order], h.leaf_masks[horder])
    from vdbflow.io import vdb

    calls = []
    monkeypatch.setattr(vdb, "read_header", lambda *a, **k: calls.append(a) or [])
    again = MotionSequence.open(cache)  # a new process: the index is valid, no header is read
    assert again.history is not None and calls == []
    assert again.transform == seq.transform and all(np.array_equal(a, b) for a, b in zip(again.offsets, seq.offsets))
    monkeypatch.undo()
    # a file touched: another digest, the index is not read (and a new one replaces it)
    f = seq.sources[3]
    st = os.stat(f)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 1000))
    stale = MotionSequence.open(cache)
    assert stale.history is None
    rebuilt = stale.with_history()
    assert rebuilt.history is not None
    assert len([d for d in (cache / HISTORY_DIR).iterdir() if not d.name.startswith(".")]) == 1  # bounded


def test_an_index_is_sent_to_another_process_as_its_folder(tmp_path):
    import pickle

    indexed = MotionSequence.open(_cache(tmp_path)).with_history()
    blob = pickle.dumps(indexed)
    assert len(pickle.dumps(indexed.history)) < 1000 < indexed.history.values.nbytes  # not the leaves
    back = pickle.loads(blob)
    np.testing.assert_array_equal(back.history.values, indexed.history.values)
    assert back.history.folder == indexed.history.folder


def test_a_damaged_index_is_not_read(tmp_path):
    cache = _cache(tmp_path)
    built = MotionSequence.open(cache).with_history()
    folder = built.history.folder
    with open(folder / "values.bin", "r+b") as fh:
        fh.truncate(100)
    assert MotionSequence.open(cache).history is None


def test_two_writers_of_one_index_leave_one_valid_index(tmp_path, rng):
    grids = _grids(rng)[:3]
    ws = [HistoryWriter(tmp_path, "e" * 32) for _ in range(2)]
    for w in ws:
        for g in grids:
            w.add(g)
    meta = {"times": [0.0, 1.0, 2.0], "offsets": [[0, 0, 0]] * 3, "split": False, "staggered": False}
    assert ws[0].commit(meta) is not None
    assert ws[1].commit(meta) is None  # the first one's is kept
    for w in ws:
        w.close()
    h = open_history(tmp_path, "e" * 32)
    assert h is not None and len(h) == 3
    assert [d.name for d in (tmp_path / HISTORY_DIR).iterdir()] == ["e" * 32]  # no temporary folder left


def test_a_killed_build_s_folder_goes_with_the_next_commit_once_stale(tmp_path, rng):
    """A build killed before its rename leaves a temporary folder: the next commit removes it when it is
    older than STALE_BUILD_SECONDS (a younger one may be another process's build under way)."""
    from vdbflow.io import history

    grids = _grids(rng)[:2]
    meta = {"times": [0.0, 1.0], "offsets": [[0, 0, 0]] * 2, "split": False, "staggered": False}
    killed, running = (HistoryWriter(tmp_path, d * 32) for d in "ab")
    for w in (killed, running):
        w.add(grids[0])
        for fh in w.files.values():
            fh.flush()
    old = time.time() - history.STALE_BUILD_SECONDS - 60
    for p in [killed.tmp, *killed.tmp.iterdir()]:
        os.utime(p, (old, old))
    w = HistoryWriter(tmp_path, "c" * 32)
    for g in grids:
        w.add(g)
    assert w.commit(meta) is not None
    left = sorted(d.name for d in (tmp_path / HISTORY_DIR).iterdir())
    assert left == sorted(["c" * 32, running.tmp.name])  # the killed one gone, the running one kept
    assert not killed.tmp.exists()
    for x in (killed, running, w):
        x.close()


def _chain_case(tmp_path, rng, max_age, frame, first: int):
    """Random grids with a history index, the window, and a lazy window over the chain ``first .. S - 1``:
    ``(times, grids, frame or None, window, chain, LazyWindow)``."""
    times = np.arange(S) / FPS
    grids = _grids(rng)
    _, indexed = _with_history(tmp_path, grids, times)
    fr = None if frame is None else Frame.from_callable(_turning, name="turning")
    win = HistoryWindow(max_age=max_age)
    chain = list(range(first, S))
    return times, grids, fr, win, chain, lazy.LazyWindow(indexed, win, fr, fr is not None, chain)


def _merged_states(times, grids, fr, win, chain) -> list:
    """The whole window's state at each position of ``chain`` (each grid made relative to ``fr``)."""
    from vdbflow.field.frames import frame_relative

    states, state = [], None
    for k in chain:
        g = grids[k] if fr is None else frame_relative(grids[k], fr, float(times[k]))
        state = win.merge(state, g, time=float(times[k]), frame=fr)
        states.append(state)
    return states


@pytest.mark.parametrize("max_age, frame", [(4, None), (9, "turning"), (None, "turning"), (0, "turning")])
def test_a_leaf_s_history_in_one_pass_is_the_chain_of_merges(tmp_path, rng, max_age, frame):
    from vdbflow.field.frames import frame_relative

    times, grids, fr, win, chain, lw = _chain_case(tmp_path, rng, max_age, frame, 3)

    state = None
    for p, k in enumerate(chain):
        g = grids[k] if fr is None else frame_relative(grids[k], fr, float(times[k]))
        state = win.merge(state, g, time=float(times[k]), frame=fr)
        if p in (1, 5, 17, len(chain) - 1):
            have = lazy._keys_of(state.grid)
            keys = np.unique(np.concatenate([rng.choice(have, len(have) // 2, replace=False), have[:1] + 99]))
            got = lw.history(keys, p)
            ref = lazy.restrict(state, keys)
            assert got.grid.leaf_count == ref.grid.leaf_count > 0
            for a in ("leaf_origins", "leaf_values", "leaf_masks"):
                np.testing.assert_array_equal(getattr(got.grid, a), getattr(ref.grid, a))
            np.testing.assert_array_equal(got.ages[got.grid.leaf_masks], ref.ages[ref.grid.leaf_masks])
            assert got.time == ref.time


@pytest.mark.parametrize(
    "max_age, frame, tight",
    [(4, None, False), (9, "turning", False), (None, "turning", False), (9, "turning", True), (None, "turning", True)],
)
def test_an_interval_s_fields_bring_the_leaves_out_of_reach_up_to_date_bit_for_bit(
    tmp_path, rng, monkeypatch, max_age, frame, tight
):
    # tight: the frame bases' bound so small that every lagging leaf is merged again from the index
    from vdbflow.field._kernels import sample3_many
    from vdbflow.field.sampling import sampler_index

    if tight:
        monkeypatch.setattr(lazy, "BASE_BYTES", 1)

    times, grids, fr, win, chain, lw = _chain_case(tmp_path, rng, max_age, frame, 2)
    states = _merged_states(times, grids, fr, win, chain)
    keys = lazy.dilate(lazy._keys_of(states[3].grid), 1)
    held = lw.held_at(keys, 3)
    # a third of the leaves sampled at 5, all of them at 21 (the others merged 18 times at once, or
    # from the index when they lag more than max_age), half of them at 21 again (a reach that did not
    # hold: those leaves, merged on to 22 by the first call, merged again at 21 from the index), then
    # those and a fifth of the others at 22, from the window at 22 that 21's second field kept
    steps = ((5, keys[::3]), (21, keys), (21, keys[::2]), (22, np.union1d(keys[::2], keys[1::2][::5])))
    for p, sub in steps:
        pos = held.slots_of(sub)
        before = held.at[pos].copy()
        fa, fb, speed = lw.fields(held, pos, p, True)
        assert np.all(held.at[pos] == p + 1)  # brought to p, and on to the next interval's start
        retry = p == 21 and len(sub) < len(keys)
        assert np.all(before == (p + 1 if retry else p)) if retry or p == 22 else before.min() < p
        # the window at p + 1 is the next interval's at p: its atlas is kept (22 samples from 21's:
        # the blocks of the leaves that joined the reach, and of those next to them, written again)
        assert lw._kept is not None and lw._kept[1] == p + 1 and lw._kept[2].sum() == len(sub)
        ijk = keys_to_leaf(sub) * 8
        # cells whose lower corner is in a leaf of the reach (what the reach guarantees a sample reads)
        pts = (ijk[rng.integers(0, len(sub), 400)] + rng.uniform(0.0, 8.0, (400, 3))).astype(np.float64)
        for f, st in ((fa, states[p]), (fb, states[p + 1])):
            ref = lazy.restrict(st, sub).grid
            got, want = np.empty((400, 3)), np.empty((400, 3))
            gi, wi = np.zeros(400, np.bool_), np.zeros(400, np.bool_)
            sample3_many(f, pts, 1, got, gi)
            sample3_many(sampler_index(ref).field, pts, 1, want, wi)
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(gi, wi)
            assert wi.mean() > 0.05 and np.abs(want).max() > 1.0  # the field is there
        assert speed == lazy.max_speed(lazy.restrict(states[p], sub).grid, lazy.restrict(states[p + 1], sub).grid)
    if tight:  # the leaves that lagged were merged again from the index, not caught up merge by merge
        assert lw.caught > len(keys[::3])
    # the blocks 22 keeps from 21's atlas: leaves of both reaches whose +1 neighbours (face, edge,
    # corner) among the held are in both or in neither
    was, now = set(keys[::2].tolist()), set(steps[-1][1].tolist())
    held_keys = set(keys.tolist())
    near = [leaf + np.array([n >> 2, (n >> 1) & 1, n & 1]) for leaf in keys_to_leaf(steps[-1][1]) for n in range(1, 8)]
    near = leaf_keys(np.array(near)).reshape(-1, 7)
    kept = np.array(
        [
            k in was and all((x in was) == (x in now) for x in row if x in held_keys)
            for k, row in zip(steps[-1][1], near)
        ]
    )
    assert 0 < kept.sum() < len(kept)

    def speed_at_22(poisoned):
        """22's speed bound replayed on a new lazy window, with the carried norms of the leaves
        ``poisoned`` (of 22's) set far too large beforehand."""
        again = lazy.LazyWindow(lw.seq, win, fr, fr is not None, chain)
        h = again.held_at(keys, 3)
        for p, sub in steps[:-1]:
            again.fields(h, h.slots_of(sub), p, True)
        pos = h.slots_of(steps[-1][1])
        h.nrm[pos[poisoned]] = 1e30
        return again.fields(h, pos, 22, True)[2]

    assert speed_at_22(kept) > 1e14  # a kept block's bound is the norm carried with it
    assert speed_at_22(~kept) == speed  # the others' are made again from their voxels


@pytest.mark.parametrize("max_age, frame", [(5, None), (9, "turning")])
def test_a_held_set_kept_in_place_reuses_its_arrays_and_atlases_and_samples_as_the_whole_merge(
    tmp_path, rng, max_age, frame
):
    from vdbflow.field._kernels import sample3_many
    from vdbflow.field.sampling import sampler_index

    times, grids, fr, win, chain, lw = _chain_case(tmp_path, rng, max_age, frame, 2)
    states = _merged_states(times, grids, fr, win, chain)
    keys = lazy.dilate(lazy._keys_of(states[3].grid), 1)
    held = lw.held_at(keys, 3)
    fa, fb, _ = lw.fields(held, held.slots_of(keys), 3, True)
    bufs, cap = lw._atlas_bufs, held.capacity
    # every other leaf kept, moved to the first slots (a new layout, the same arrays): its atlases are
    # views of the same buffers, whose blocks hold the larger set's windows until an interval writes them
    before = {name: getattr(held, name).copy() for name in lazy.Held._FIELDS}
    held.keep(np.arange(0, held.n, 2))
    assert (
        held.capacity == cap and np.array_equal(held.skeys, held.keys) and np.array_equal(held.sslot, np.arange(held.n))
    )
    for name, b in before.items():
        np.testing.assert_array_equal(getattr(held, name), b[::2])
    sub = held.skeys[::2]
    for p in (4, 5):
        fa, fb, speed = lw.fields(held, held.slots_of(sub), p, True)
        assert lw._atlas_bufs is bufs and np.shares_memory(fa[1], bufs[0]) | np.shares_memory(fa[1], bufs[2])
        ijk = keys_to_leaf(sub) * 8
        pts = (ijk[rng.integers(0, len(sub), 400)] + rng.uniform(0.0, 8.0, (400, 3))).astype(np.float64)
        for f, st in ((fa, states[p]), (fb, states[p + 1])):
            got, want = np.empty((400, 3)), np.empty((400, 3))
            gi, wi = np.zeros(400, np.bool_), np.zeros(400, np.bool_)
            sample3_many(f, pts, 1, got, gi)
            sample3_many(sampler_index(lazy.restrict(st, sub).grid).field, pts, 1, want, wi)
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(gi, wi)
            assert wi.mean() > 0.05 and np.abs(want).max() > 1.0  # the field is there
    # leaves that join take the slots let go of, pending (zeros), as new ones; past the capacity the
    # arrays, and then the atlases' buffers, are made anew
    n = held.n
    new = np.setdiff1d(lazy.dilate(keys, 3), held.skeys)
    assert len(new) > cap - n
    held.append(new[: cap - n])
    assert held.capacity == cap and np.all(held.at[n:] == -1) and not held.val[n:].any() and not held.msk[n:].any()
    held.append(new[cap - n :])
    lw.fields(held, held.slots_of(new[:3]), 6, True)
    assert held.capacity > cap and lw._atlas_bufs is not bufs and len(lw._atlas_bufs[-1]) == held.capacity


@pytest.mark.parametrize("max_age, frame, backward", [(6, None, False), (None, "turning", False), (9, "turning", True)])
def test_the_key_s_window_merged_along_the_lift_s_rays_lifts_as_the_whole_merge(
    tmp_path, rng, max_age, frame, backward
):
    from vdbflow.core.camera import Camera
    from vdbflow.core.strokes import Stroke2D, StrokeStyle
    from vdbflow.draw.lift import ActiveSet, active_entries, first_active_hit, lift_strokes
    from vdbflow.field.sequence import start_voxels

    times = np.arange(S) / FPS
    whole, indexed = _with_history(tmp_path, _grids(rng), times)
    fr = None if frame is None else Frame.from_callable(_turning, name="turning")
    win = HistoryWindow(max_age=max_age)
    t0, wf = (times[12] + 0.01, times[30]) if backward else (times[24] + 0.01, times[4])
    kw = dict(window=win, window_from=wf, backward=backward, frame=fr)
    ref = ActiveSet(start_window(whole, t0, **kw).grid)
    voxels = start_voxels(indexed, t0, **kw)
    got = ActiveSet.of_leaves(voxels)
    np.testing.assert_array_equal(got.bbox, ref.bbox)
    assert start_voxels(whole, t0, **kw) is None  # no index: merged whole
    cam = Camera.look_at((8, 2, 30), (8, 0, 0), focal_length=35, horizontal_aperture=36, vertical_aperture=20)
    canvas = (96.0, 54.0)
    strokes = [
        Stroke2D(rng.uniform((30, 20), (60, 34), (12, 2)), canvas=canvas, style=StrokeStyle(), name=f"s{i}", **extra)
        for i, extra in enumerate([{}, {"depth": 21.0}, {"depth_hint": 30.0}, {"depth": 22.5}])
    ]
    key = ActiveSet(indexed.grid(int(np.searchsorted(times, t0)) - (0 if backward else 1)))
    a = lift_strokes(strokes, cam, field=key, support=ref, fallback_depth=30.0)
    b = lift_strokes(strokes, cam, field=key, support=got, fallback_depth=30.0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.points, y.points)
        np.testing.assert_array_equal(x.weights, y.weights)
    plain = lift_strokes(strokes, cam, field=key, snap=0.0, fallback_depth=30.0)
    assert any(not np.array_equal(x.points, y.points) for x, y in zip(a, plain))  # the window did snap points
    # only the leaves along the strokes' rays were merged
    assert 0 < voxels.merged < 0.8 * ref.grid.leaf_count
    # the runs along rays (the anchor candidates' search) and the first hits, as the whole set's
    o, d, _ = cam.pixel_rays(rng.uniform((0, 0), canvas, (300, 2)), *canvas)
    np.testing.assert_array_equal(active_entries(ref, o, d), active_entries(got, o, d))
    t_ref, hit = first_active_hit(ref, o, d)
    np.testing.assert_array_equal(first_active_hit(got, o, d)[0], t_ref)
    assert hit.mean() > 0.2  # the rays do meet the window
    vox = rng.integers(ref.bbox[0] - 4, ref.bbox[1] + 5, (2000, 3))
    np.testing.assert_array_equal(ref.contains(vox), got.contains(vox))


def test_a_grown_leaf_s_history_is_merged_when_it_comes_into_reach_bit_for_bit(tmp_path, rng, monkeypatch):
    times = np.arange(S) / FPS
    whole, indexed = _with_history(tmp_path, _grids(rng), times)
    fr = Frame.from_callable(_turning, name="turning")
    caught = []
    catch_up = lazy.LazyWindow._catch_up

    def counted(self, held, sel, p):
        before = int(np.sum(held.at[sel] < 0))
        catch_up(self, held, sel, p)
        caught.append(before)

    monkeypatch.setattr(lazy.LazyWindow, "_catch_up", counted)
    kw = dict(window=HistoryWindow(max_age=8), frame=fr, order=4, method="active", progress=False)
    t0, wf = times[6] + 0.01, times[2]
    pts = _points(rng)
    ref = advect_sequence(whole, pts, t0, times[-1], window_from=wf, **kw)
    got = advect_sequence(indexed, pts, t0, times[-1], window_from=wf, **kw)
    _same(ref, got)
    assert sum(caught) > 0  # leaves held around the reach got their history later, in reach
    # a grown set's leaves are all held without their history; the interval's fields merge the
    # reach's (and only those) in one pass
    lw = lazy.LazyWindow(indexed, HistoryWindow(max_age=8), fr, True, list(range(2, S)))
    need = lazy._keys_of(whole.grid(5))[::4]
    held = lw.grow(None, 3, need)
    assert np.all(held.at < 0)
    caught.clear()
    lw.fields(held, held.slots_of(need), 3, True)
    inside = np.isin(held.keys, need)
    assert caught == [len(need)] and lw.caught == len(need)
    # merged at 3, then on to 4 (the next interval's start); the others still without their history
    assert np.all(held.at[inside] == 4) and np.all(held.at[~inside] < 0) and (~inside).any()


@pytest.mark.parametrize("with_maps", [False, True])
def test_the_reach_lists_every_leaf_a_sample_within_its_radius_reads(rng, with_maps):
    """An oracle of ``reach_box`` apart from its box arithmetic: states drawn in each point's ball
    (half on its sphere), mapped by each map, and the leaves of the sampler's stencil around them
    (-1 .. +2 voxels) are all listed, and the listing stays within a leaf of what they reach."""
    xyz = rng.uniform(-40.0, 40.0, (20, 3))
    maps = rng.normal(size=(5, 3, 4)) if with_maps else None
    stencil = np.stack(np.meshgrid(*[np.arange(-1, 3)] * 3, indexing="ij"), -1).reshape(-1, 3)
    for r in (0.0, 0.7, 5.0):
        d = rng.normal(size=(20, 400, 3))
        d /= np.linalg.norm(d, axis=2, keepdims=True)
        d[:, 200:] *= rng.uniform(0.0, 1.0, (20, 200, 1)) ** (1 / 3)
        z = (xyz[:, None] + r * d).reshape(-1, 3)
        xs = [z] if maps is None else [z @ G[:, :3].T + G[:, 3] for G in maps]
        cells = np.concatenate([np.floor(x).astype(np.int64) for x in xs])
        read = np.unique(leaf_keys(((cells[:, None] + stencil[None]) >> 3).reshape(-1, 3)))
        need = lazy.reach_keys(xyz, maps, r)
        assert np.isin(read, need).all()
        lo, hi = keys_to_leaf(read).min(axis=0) - 1, keys_to_leaf(read).max(axis=0) + 1
        assert np.all((keys_to_leaf(need) >= lo) & (keys_to_leaf(need) <= hi))


@pytest.mark.parametrize("with_maps", [False, True])
def test_the_reach_is_found_among_the_held_leaves_as_it_is_listed(rng, with_maps):
    xyz = rng.uniform(-40.0, 40.0, (20, 3))
    maps = rng.normal(size=(5, 3, 4)) if with_maps else None
    for r in (0.0, 0.7, 5.0):
        need = lazy.reach_keys(xyz, maps, r)
        held = np.union1d(need, lazy.dilate(need[:3], 2))
        pos, ok = lazy.reach(held, xyz, maps, r)
        assert ok and np.array_equal(held[pos], need)
        keys, ok = lazy.reach(np.delete(held, np.searchsorted(held, need[len(need) // 2])), xyz, maps, r)
        assert not ok and np.array_equal(keys, need)  # a leaf short: the reach listed, to grow by
        assert not lazy.reach(np.zeros(0, np.int64), xyz, maps, r)[1]


def test_a_staggered_sample_faster_than_its_voxels_stays_in_the_reach_bit_for_bit(tmp_path, monkeypatch):
    """A staggered sample blends each component with its own weights, so its norm can pass the
    largest voxel's (by up to sqrt(3)): three columns of voxels along k, (s, 0, 0) at (4, 3, k),
    (0, s, 0) at (3, 4, k) and (0, 0, s) at (3, 3, k), sampled "active" at (3.5, 3.5, k), give
    (s, s, s / 3), 1.453 s, and a rotated transform turns that velocity into index k: the points run
    along k 1.45 times as far as the voxels' speed allows, 70 voxels an interval."""
    monkeypatch.setattr(lazy, "GROW", 0)  # no leaves held beyond the reach: its edge is the test's
    vs, n = 0.5, 4  # (the line the points run on is unstable: a few intervals)
    v = np.array([1.0, 1.0, 1.0 / 3.0])
    s = 70 * vs * FPS / np.linalg.norm(v)
    c3 = v / np.linalg.norm(v)
    c1 = np.array([1.0, -1.0, 0.0]) / np.sqrt(2.0)
    m = np.eye(4)
    m[:3, :3] = vs * np.stack([c1, np.cross(c3, c1), c3], axis=1)  # index k along the sample
    tr = Transform.affine(m)
    ks = np.arange(-16, 440)
    ijk = np.concatenate(
        [np.stack([np.full_like(ks, i), np.full_like(ks, j), ks], 1) for i, j in ((4, 3), (3, 4), (3, 3))]
    )
    vals = np.zeros((len(ijk), 3), np.float32)
    for c in range(3):
        vals[c * len(ks) : (c + 1) * len(ks), c] = s
    grids = [SparseGrid.from_coords(ijk, vals, transform=tr, name="vel", grid_class="staggered") for _ in range(n)]
    times = np.arange(n) / FPS
    whole, indexed = _with_history(tmp_path, grids, times, staggered=True, digest="f" * 32)
    win = HistoryWindow(max_age=2)
    assert whole.staggered and lazy.applies(indexed, win, None, "frame")
    pts = tr.index_to_world(np.array([[3.5, 3.5, 0.0], [3.5, 3.5, 20.0]]))
    kw = dict(window=win, order=4, method="active", progress=False)
    ref = advect_sequence(whole, pts, times[0], times[-1], **kw)
    got = advect_sequence(indexed, pts, times[0], times[-1], **kw)
    run = tr.world_to_index(ref.xyz_ws[-1])[:, 2] - tr.world_to_index(pts)[:, 2]
    assert ref.inside.all() and np.all(run > 1.45 * s * (times[-1] - times[0]) / vs)  # faster than the voxels
    _same(ref, got)


@pytest.mark.parametrize("order, steps", [(4, 1), (4, 3), (2, 1), (1, 2)])
def test_a_point_at_the_reach_s_edge_reads_leaves_the_bound_just_covers_bit_for_bit(
    tmp_path, monkeypatch, order, steps
):
    """The collocated reach bound at its edge: in a uniform field along i of V voxels a substep,
    every stage runs at the voxels' speed, so a point's interval ends V voxels on, exactly the bound
    (``B = max(A, B) = 1`` for these schemes).  The point starts half a voxel past a leaf's origin,
    so its last samples read the leaf whose first voxel is V - 0.5 ahead: in the reach (its radius
    1.25 times the bound, and the stencil's 2 voxels beyond) only while the bound is at least
    (V - 2.5) / (1.25 V), 0.77, of what it is.  Shrunk below that (0.75 and 0.7 checked), the lazy
    window does not hold that leaf, and the point's samples there differ from the whole merge's."""
    monkeypatch.setattr(lazy, "GROW", 0)  # no leaves held beyond the reach: its edge is the test's
    V, n = 64, 5
    ijk = np.stack(np.meshgrid(np.arange(-16, 16 + V * n), *[np.arange(-10, 10)] * 2, indexing="ij"), -1)
    vals = np.zeros(ijk.shape, np.float32)
    vals[..., 0] = V * TR.voxel_size[0] * FPS
    g = SparseGrid.from_coords(ijk.reshape(-1, 3), vals.reshape(-1, 3), transform=TR, name="vel")
    times = np.arange(n + 1) / FPS
    whole, indexed = _with_history(tmp_path, [g] * (n + 1), times)
    win = HistoryWindow(max_age=2)
    assert lazy.applies(indexed, win, None, "frame")
    pts = TR.index_to_world(np.array([[0.5, 0.5, 0.5], [0.5, -7.5, 4.5]]))
    kw = dict(window=win, order=order, steps_per_substep=steps, method="trilinear", progress=False)
    ref = advect_sequence(whole, pts, times[0], times[n], **kw)
    got = advect_sequence(indexed, pts, times[0], times[n], **kw)
    run = np.diff(TR.world_to_index(ref.xyz_ws.reshape(-1, 3)).reshape(ref.xyz_ws.shape)[:, :, 0], axis=0)
    assert ref.inside.all() and np.allclose(run[steps - 1 :: steps].reshape(-1), V / steps, rtol=1e-9)  # at the edge
    _same(ref, got)

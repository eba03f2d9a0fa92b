from __future__ import annotations

import json

import numpy as np
import pytest

import vdbflow
from vdbflow import (
    HistoryWindow,
    MotionSequence,
    SequenceError,
    SparseGrid,
    Transform,
    TransformMismatchError,
    VdbflowError,
    advect_points,
    advect_sequence,
)
from vdbflow.field.sequence import ResampleWarning, Trajectory

TR = Transform.uniform(0.5, (0.25, 0.0, -0.5))


def _block(v, tr=TR, lo=-20, hi=20, t=None):
    r = np.arange(lo, hi)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    vals = np.broadcast_to(np.asarray(v, np.float32), (len(ijk), 3))
    meta = {} if t is None else {"vdbflow_time": float(t)}
    return SparseGrid.from_coords(ijk, vals, transform=tr, name="vel", metadata=meta)


def _swirl(tr=TR, span=14, scale=1.0, phase=0.0):
    r = np.arange(-span, span + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    p = tr.index_to_world(ijk)
    vel = scale * np.stack([-p[:, 1], p[:, 0] + phase, 0.3 * np.sin(p[:, 0])], 1)
    return SparseGrid.from_coords(ijk, vel.astype(np.float32), transform=tr, name="vel")


def test_identical_grids_equal_the_static_integrator(rng):
    g = _swirl()
    seq = MotionSequence.from_grids([g, g, g], [0.0, 0.1, 0.2])
    p0 = rng.uniform(-3, 3, (30, 3))
    tj = advect_sequence(seq, p0, 0.0, 0.2, steps_per_substep=2, method="trilinear")
    assert isinstance(tj, Trajectory)
    assert tj.times.shape == (5,) and tj.xyz_ws.shape == (5, 30, 3) and tj.inside.shape == (5, 30)
    np.testing.assert_allclose(tj.times, [0, 0.05, 0.1, 0.15, 0.2], atol=1e-15)
    np.testing.assert_array_equal(tj.xyz_ws[0], p0)
    np.testing.assert_allclose(tj.final, advect_points(g, p0, 0.05, 4), rtol=0, atol=1e-12)
    np.testing.assert_allclose(tj.xyz_ws[2], advect_points(g, p0, 0.05, 2), rtol=0, atol=1e-12)
    assert tj.inside.all()
    with pytest.raises((AttributeError, TypeError, ValueError)):
        tj.xyz_ws[0, 0, 0] = 1.0


@pytest.mark.parametrize("order,exact", [(1, False), (2, True), (3, True), (4, True)])
def test_linear_time_blend_integrates_a_quadratic_exactly(order, exact):
    v0, v1 = np.array([1.0, 0.0, 0.5]), np.array([-1.0, 2.0, 0.5])
    seq = MotionSequence.from_grids([_block(v0), _block(v1)], [0.0, 1.0])
    p0 = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, 0.5]])
    tj = advect_sequence(seq, p0, 0.0, 1.0, order=order, steps_per_substep=4)
    t = tj.times[:, None, None]
    want = p0[None] + v0 * t + (v1 - v0) * t**2 / 2
    err = np.abs(tj.xyz_ws - want).max()
    assert (err < 1e-6) == exact
    # backward from the end retraces it
    back = advect_sequence(seq, tj.final, 1.0, 0.0, order=order, steps_per_substep=4)
    np.testing.assert_allclose(back.times, tj.times[::-1], atol=1e-15)
    if exact:
        np.testing.assert_allclose(back.xyz_ws[::-1], tj.xyz_ws, atol=1e-6)


def test_hold_uses_the_grid_at_each_interval_start():
    v0, v1 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    seq = MotionSequence.from_grids([_block(v0), _block(v1)], [0.0, 1.0])
    p0 = np.zeros((1, 3))
    fwd = advect_sequence(seq, p0, 0.0, 1.0, time_interpolation="hold", steps_per_substep=3)
    np.testing.assert_allclose(fwd.final, [v0], atol=1e-6)
    back = advect_sequence(seq, p0, 1.0, 0.0, time_interpolation="hold")
    np.testing.assert_allclose(back.final, [-v1], atol=1e-6)
    np.testing.assert_array_equal(back.times, [1.0, 0.0])


def test_partial_intervals_and_time_grid():
    g = _block([1.0, 0, 0])
    seq = MotionSequence.from_grids([g] * 4, [0.0, 0.1, 0.2, 0.3])
    tj = advect_sequence(seq, np.zeros((2, 3)), 0.05, 0.25, steps_per_substep=2)
    # each (partial) substep interval gets steps_per_substep steps
    np.testing.assert_allclose(tj.times, [0.05, 0.075, 0.1, 0.15, 0.2, 0.225, 0.25], atol=1e-15)
    np.testing.assert_allclose(tj.final[:, 0], 0.2, atol=1e-6)
    np.testing.assert_allclose(tj.at(0.15)[:, 0], 0.1, atol=1e-6)
    same = advect_sequence(seq, np.zeros((2, 3)), 0.1, 0.1)
    assert same.times.tolist() == [0.1] and same.xyz_ws.shape == (1, 2, 3)


def test_inside_flags_and_the_edge_of_the_field():
    # active voxels -4..3 along x: voxel centres up to x = 1.75, the first inactive one at 2.25
    seq = MotionSequence.from_grids([_block([4.0, 0, 0], lo=-4, hi=4)] * 2, [0.0, 1.0])
    p0 = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    tri = advect_sequence(seq, p0, 0.0, 1.0, steps_per_substep=8, method="trilinear")
    act = advect_sequence(seq, p0, 0.0, 1.0, steps_per_substep=8, method="active")
    for tj in (tri, act):
        assert tj.inside[0].tolist() == [True, False]
        np.testing.assert_array_equal(tj.xyz_ws[:, 1], np.tile([30.0, 0, 0], (9, 1)))
    # trilinear fades toward the background and stalls in the last cell; active carries
    # the point out of the region at full speed, where it stops outside
    assert tri.inside[:, 0].all() and 1.75 < tri.final[0, 0] < 2.25
    assert not act.inside[-1, 0] and 2.25 <= act.final[0, 0] < 2.25 + 0.5


def test_history_window_keeps_past_motion():
    a = _block([1.0, 0, 0], lo=-8, hi=8)
    b = _block([0.0, 1.0, 0], lo=40, hi=48)  # the motion has moved away
    seq = MotionSequence.from_grids([a, b, b], [0.0, 1.0, 2.0])
    p0 = np.zeros((1, 3))
    plain = advect_sequence(seq, p0, 1.0, 2.0)
    np.testing.assert_array_equal(plain.final, p0)  # nothing active around the point
    win = advect_sequence(seq, p0, 0.0, 2.0, window=HistoryWindow(), steps_per_substep=4)
    np.testing.assert_allclose(win.final, [[2.0, 0, 0]], atol=1e-5)
    aged = advect_sequence(seq, p0, 0.0, 2.0, window=HistoryWindow(max_age=0), steps_per_substep=4)
    np.testing.assert_allclose(aged.final, [[0.5, 0, 0]], atol=1e-5)  # a fades out over [0, 1]


def _write(tmp_path, grids, names=None):
    paths = []
    for k, g in enumerate(grids):
        p = tmp_path / (names[k] if names else f"vel.{k:04d}.vdb")
        vdbflow.write_grids(p, [g])
        paths.append(p)
    return paths


def test_from_files_reexpresses_whole_voxel_offsets_exactly(tmp_path, rng):
    g = _swirl()
    for d in ((8, -16, 0), (3, 1, -5)):
        moved_tr = Transform.uniform(0.5, TR.translation - 0.5 * np.array(d))
        moved = SparseGrid.from_coords(g.coords() + np.array(d), g.values(), transform=moved_tr, name="vel")
        paths = _write(tmp_path, [g, moved, g], names=["a.vdb", f"b{d[1]}.vdb", "c.vdb"])
        seq = MotionSequence.from_files(paths, [0.0, 0.1, 0.2])
        back = seq.grid(1)
        assert back.transform == TR
        np.testing.assert_array_equal(back.coords()[np.lexsort(back.coords().T)], g.coords()[np.lexsort(g.coords().T)])
        p0 = rng.uniform(-3, 3, (10, 3))
        got = advect_sequence(seq, p0, 0.0, 0.2, steps_per_substep=2)
        want = advect_sequence(MotionSequence.from_grids([g, g, g], [0.0, 0.1, 0.2]), p0, 0.0, 0.2, steps_per_substep=2)
        np.testing.assert_allclose(got.xyz_ws, want.xyz_ws, atol=1e-12)


def test_mismatched_transform_is_rejected_naming_the_file_or_resampled(tmp_path, rng):
    g = _swirl()
    other = _swirl(tr=Transform.uniform(0.5, TR.translation + 0.2))
    paths = _write(tmp_path, [g, other])
    with pytest.raises(TransformMismatchError, match=r"vel\.0001\.vdb.*translation.*translation"):
        MotionSequence.from_files(paths, [0.0, 1.0])
    with pytest.warns(ResampleWarning, match="resampling"):
        seq = MotionSequence.from_files(paths, [0.0, 1.0], resample=True)
    r = seq.grid(1)
    assert r.transform == TR
    p = rng.uniform(-4, 4, (50, 3))
    a, _ = vdbflow.sample(r, p, method="active")
    b, _ = vdbflow.sample(other, p, method="active")
    assert np.abs(a - b).max() < 0.2  # interpolated, not re-indexed
    scaled = _swirl(tr=Transform.uniform(0.25))
    with pytest.raises(TransformMismatchError, match="voxel size"):
        MotionSequence.from_grids([g, scaled], [0, 1])


def test_open_reads_the_cache_manifest(tmp_path, rng):
    from vdbflow.io.manifest import make_manifest, write_manifest

    man = make_manifest(tmp_path, fps=24.0, substeps=2, voxel_size=0.5, transform=TR, frames=(1, 2))
    g = _swirl()
    for s in man.samples:
        s.path.parent.mkdir(parents=True, exist_ok=True)
        vdbflow.write_grids(s.path, [g.replace(metadata={"vdbflow_time": s.time})])
    write_manifest(man)
    seq = MotionSequence.open(tmp_path)
    assert len(seq) == 4 and seq.cache_dir == tmp_path.absolute()
    np.testing.assert_allclose(seq.times, man.times)
    p0 = rng.uniform(-2, 2, (5, 3))
    tj = advect_sequence(seq, p0, man.times[0], man.times[-1])
    np.testing.assert_allclose(tj.final, advect_points(g, p0, man.dt, 3), atol=1e-12)
    assert json.loads((tmp_path / "motion.json").read_text())["grid"] == "vel"


def test_bad_arguments(rng):
    g = _swirl(span=3)
    seq = MotionSequence.from_grids([g, g], [0.0, 1.0])
    p = np.zeros((1, 3))
    with pytest.raises(SequenceError, match="outside the sequence"):
        advect_sequence(seq, p, 0.0, 2.0)
    with pytest.raises(VdbflowError, match="time_interpolation"):
        advect_sequence(seq, p, 0.0, 1.0, time_interpolation="cubic")
    with pytest.raises(VdbflowError, match="steps_per_substep"):
        advect_sequence(seq, p, 0.0, 1.0, steps_per_substep=0)
    with pytest.raises(VdbflowError, match="HistoryWindow"):
        advect_sequence(seq, p, 0.0, 1.0, window="on")
    with pytest.raises(VdbflowError, match="MotionSequence"):
        advect_sequence([g, g], p, 0.0, 1.0)
    with pytest.raises(SequenceError, match="strictly increasing"):
        MotionSequence.from_grids([g, g], [1.0, 1.0])
    with pytest.raises(SequenceError, match="2 grids but 3 times"):
        MotionSequence.from_grids([g, g], [0.0, 1.0, 2.0])
    with pytest.raises(SequenceError, match="not a 3-vector"):
        MotionSequence.from_grids(
            [SparseGrid.from_coords(np.zeros((1, 3), int), np.ones(1, np.float32), transform=TR)], [0.0]
        )


def test_missing_file_is_a_vdbflow_error(tmp_path):
    with pytest.raises(VdbflowError, match="nope.vdb"):
        MotionSequence.from_files([tmp_path / "nope.vdb"], [0.0])


@pytest.mark.parametrize("window", [None, HistoryWindow(max_age=2)])
def test_streaming_keeps_only_the_grids_in_use(tmp_path, monkeypatch, rng, window):
    import weakref

    grids = [_swirl(span=6, phase=0.1 * k) for k in range(10)]
    paths = _write(tmp_path, grids)
    del grids
    seq = MotionSequence.from_files(paths, np.linspace(0.0, 0.9, 10))
    alive, refs = [], []
    read = MotionSequence._read

    def tracking(self, k):
        alive.append(sum(r() is not None for r in refs))
        g = read(self, k)
        refs.append(weakref.ref(g))
        return g

    monkeypatch.setattr(MotionSequence, "_read", tracking)
    tj = advect_sequence(seq, rng.uniform(-1, 1, (20, 3)), 0.0, 0.9, window=window)
    assert len(refs) == 10 and tj.xyz_ws.shape == (10, 20, 3)
    # when a grid is read, at most the two grids of the current step are still held
    assert max(alive) <= 2, alive


def test_progress_bar_can_be_forced(capsys, rng):
    g = _swirl(span=3)
    seq = MotionSequence.from_grids([g, g, g], [0.0, 0.5, 1.0])
    tj = advect_sequence(seq, rng.uniform(-1, 1, (3, 3)), 0.0, 1.0, progress=True)
    assert tj.xyz_ws.shape == (3, 3, 3)
    assert "advect" in capsys.readouterr().err
    advect_sequence(seq, rng.uniform(-1, 1, (3, 3)), 0.0, 1.0, progress=False)
    assert capsys.readouterr().err == ""


def test_public_names_are_the_functions_after_the_modules_are_imported():
    import vdbflow.field.inbetweening  # noqa: F401 - the modules imported before the names
    import vdbflow.field.integrate  # noqa: F401
    import vdbflow.field.sampling  # noqa: F401

    assert callable(vdbflow.sample) and vdbflow.sample.__module__ == "vdbflow.field.sampling"
    assert vdbflow.inbetween.__module__ == "vdbflow.field.inbetweening"
    assert vdbflow.Trajectory is Trajectory


@pytest.mark.parametrize("order", [1, 2, 3, 4])
@pytest.mark.parametrize("steps", [1, 3])
def test_the_lazy_window_s_reach_bounds_every_stage_and_the_end_of_an_interval(rng, order, steps):
    from vdbflow.field.integrate import TABLEAUX
    from vdbflow.field.sequence import _stage_reach, _stage_terms

    tab = TABLEAUX[order]
    h = -0.3 if steps == 3 else 0.7
    geo = _stage_reach(_stage_terms(tab), steps * h, h)
    far = 0.0
    for _ in range(300):  # stage derivatives of norm at most 1, the worst directions among them
        y = np.zeros(3)
        for _s in range(steps):
            ks = []
            for row in tab.a:
                stage = y + h * sum((a * k for a, k in zip(row, ks)), np.zeros(3))
                far = max(far, np.linalg.norm(stage))
                k = rng.normal(size=3)
                ks.append(k / np.linalg.norm(k) * (1.0 if rng.random() < 0.5 else rng.random()))
                if rng.random() < 0.5:  # aligned with the displacement so far: the far cases
                    ks[-1] = np.sign(h) * (stage / max(np.linalg.norm(stage), 1e-300) if stage.any() else ks[-1])
            y = y + h * sum((b * k for b, k in zip(tab.b, ks)), np.zeros(3))
        far = max(far, np.linalg.norm(y))
    assert far <= geo * (1 + 1e-12)
    # and it is tight: derivatives of norm 1 along u, signed as each step's b (the last step's as the
    # row of the largest A when A > B), take the state exactly that far
    B, AB = _stage_terms(tab)
    rows = [sum(abs(x) for x in row) for row in tab.a]
    worst = max(range(len(rows)), key=rows.__getitem__)
    u, y, far = np.array([0.6, 0.0, 0.8]), np.zeros(3), 0.0
    for s in range(steps):
        coef = tab.a[worst] if s == steps - 1 and rows[worst] > B else tab.b
        ks = [np.sign(h) * (1.0 if i >= len(coef) or coef[i] >= 0 else -1.0) * u for i in range(len(tab.b))]
        for row in tab.a:
            far = max(far, np.linalg.norm(y + h * sum((a * k for a, k in zip(row, ks)), np.zeros(3))))
        y = y + h * sum((b * k for b, k in zip(tab.b, ks)), np.zeros(3))
        far = max(far, np.linalg.norm(y))
    assert far == pytest.approx(geo, rel=1e-12)


def test_samples_lazily_is_advect_sequence_s_rule(tmp_path, rng):
    """Lazily where the merge is per voxel and the memo is none, a store on disk or an AtlasMemo whose whole
    fields would not surely fit; a plain dict (whole merged fields) or whole fields that fit are merged whole."""
    from test_lazy import FPS, S, _grids, _with_history
    from vdbflow.field.atlasmemo import AtlasMemo
    from vdbflow.field.sequence import samples_lazily
    from vdbflow.field.windowstore import WindowStore

    times = np.arange(S) / FPS
    whole, indexed = _with_history(tmp_path, _grids(rng), times)
    win = HistoryWindow(max_age=8)
    memos = [None, WindowStore(tmp_path), AtlasMemo(whole=False), {}, AtlasMemo()]
    assert [samples_lazily(indexed, win, fields_memo=m) for m in memos] == [True, True, True, False, False]
    assert not samples_lazily(whole, win) and not samples_lazily(indexed, None)
    assert not samples_lazily(indexed, win, outside="world", frame=lambda t: np.eye(4))
    assert not samples_lazily(indexed, win, window_state=object())  # a start without its window_from
    assert samples_lazily(indexed, win, window_state=object(), window_from=times[2])

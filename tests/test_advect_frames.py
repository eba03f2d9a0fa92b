"""Advection in a moving reference frame (advect_sequence(frame=, outside=))."""

from __future__ import annotations

import numpy as np
import pytest

from _frames_reference import TR, block, rigid, swirl, track, translating
from vdbflow import HistoryWindow, MotionSequence, SparseGrid, advect_sequence
from vdbflow.field.frames import Frame, FrameError, as_frame, frame_relative


# -- advection in a frame ---------------------------------------------------------------------


def _seq(grids, dt=0.1, **kw):
    return MotionSequence.from_grids(grids, dt * np.arange(len(grids)), **kw)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_a_frame_equal_to_the_world_gives_the_world_result(rng, order):
    seq = _seq([swirl(0.0), swirl(0.5), swirl(1.0)])
    p0 = rng.uniform(-3, 3, (40, 3))
    world = advect_sequence(seq, p0, 0.0, 0.2, order=order, steps_per_substep=3)
    same = advect_sequence(seq, p0, 0.0, 0.2, order=order, steps_per_substep=3, frame=lambda t: np.eye(4))
    np.testing.assert_allclose(same.xyz_ws, world.xyz_ws, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(same.inside, world.inside)


@pytest.mark.parametrize("frame", [rigid, track()], ids=["callable", "track"])
def test_no_velocity_rides_with_the_frame_or_stays_in_the_world(frame):
    seq = _seq([block([0, 0, 0], lo=100, hi=104)] * 11)  # the points never see an active voxel
    p0 = np.array([[1.0, 2.0, 3.0], [-2.0, 0.5, -1.0]])
    f = as_frame(frame)
    ride = advect_sequence(seq, p0, 0.0, 1.0, frame=frame, steps_per_substep=2)
    want = np.stack([p0 @ f.motion(0.0, t)[:3, :3].T + f.motion(0.0, t)[:3, 3] for t in ride.times])
    np.testing.assert_allclose(ride.xyz_ws, want, rtol=0, atol=1e-10)
    assert not ride.inside.any()
    stay = advect_sequence(seq, p0, 0.0, 1.0, frame=frame, outside="world")
    err = np.abs(stay.xyz_ws - p0).max()
    # RK4 through a rigid motion: exact for the track's piecewise-linear translation, small otherwise
    assert err < (1e-6 if frame is rigid else 1e-4)
    # and backward
    back = advect_sequence(seq, p0, 1.0, 0.0, frame=frame)
    want = np.stack([p0 @ f.motion(1.0, t)[:3, :3].T + f.motion(1.0, t)[:3, 3] for t in back.times])
    np.testing.assert_allclose(back.xyz_ws, want, rtol=0, atol=1e-10)


def test_a_field_co_moving_with_the_frame_gives_no_relative_motion():
    """The world velocity is the frame's own rigid velocity everywhere: points ride with it."""
    f = Frame.from_callable(rigid)
    ts = np.linspace(0.0, 1.0, 11)
    r = np.arange(-40, 40)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    grids = [
        SparseGrid.from_coords(
            ijk, f.rigid_velocity(TR.index_to_world(ijk), t).astype(np.float32), transform=TR, name="vel"
        )
        for t in ts
    ]
    seq = MotionSequence.from_grids(grids, ts)
    p0 = np.array([[1.0, 2.0, 3.0], [-2.0, 0.5, -1.0], [4.0, -3.0, 0.0]])
    tj = advect_sequence(seq, p0, 0.0, 1.0, frame=f, steps_per_substep=2)
    for t, x in zip(tj.times, tj.xyz_ws):
        m = f.motion(0.0, t)
        np.testing.assert_allclose(x, p0 @ m[:3, :3].T + m[:3, 3], atol=1e-5)  # float32 storage
    assert tj.inside.all()
    # a camera-relative cache of the same motion stores zeros: the same trajectories
    zeros = MotionSequence.from_grids(
        [g.replace(leaf_values=np.zeros_like(g.leaf_values)) for g in grids], ts, camera_relative="frame"
    )
    tz = advect_sequence(zeros, p0, 0.0, 1.0, frame=f, steps_per_substep=2)
    np.testing.assert_allclose(tz.xyz_ws, tj.xyz_ws, atol=1e-5)


def test_world_and_camera_relative_sequences_agree():
    """Subtracting v_F on the fly equals a sequence that stores v - v_F (a translating frame)."""
    f = Frame.from_callable(translating)
    ts = np.linspace(0.0, 1.0, 11)
    world = [swirl(0.3 * k) for k in range(11)]
    rel = [frame_relative(g, f, t) for g, t in zip(world, ts)]
    p0 = np.array([[1.0, 2.0, 0.5], [-2.0, 0.5, -1.0], [0.5, -1.5, 0.0]])
    w = HistoryWindow(max_age=3)
    a = advect_sequence(MotionSequence.from_grids(world, ts), p0, 0.0, 1.0, frame=f, window=w)
    b = advect_sequence(MotionSequence.from_grids(rel, ts, camera_relative="frame"), p0, 0.0, 1.0, frame=f, window=w)
    np.testing.assert_allclose(a.xyz_ws, b.xyz_ws, atol=1e-12)
    np.testing.assert_array_equal(a.inside, b.inside)
    # where the field covers the points, the frame is only a change of coordinates: the world
    # result again, up to the float32 rounding of the relative velocities
    c = advect_sequence(MotionSequence.from_grids(world, ts), p0, 0.0, 1.0, window=w)
    np.testing.assert_allclose(c.xyz_ws, a.xyz_ws, atol=1e-5)


def test_a_camera_relative_cache_of_another_prim_is_refused():
    seq = _seq([block([0, 0, 0])] * 2, camera_relative="/cams/shot")
    f = Frame.from_callable(rigid, name="/bird")
    with pytest.raises(FrameError, match="relative to '/cams/shot'"):
        advect_sequence(seq, np.zeros((1, 3)), 0.0, 0.1, frame=f)
    with pytest.raises(Exception, match="outside must be"):
        advect_sequence(seq, np.zeros((1, 3)), 0.0, 0.1, frame=rigid, outside="nowhere")


def test_advecting_with_a_frame_anchored_window():
    """Remembered velocity carried with the frame: a point riding with the frame keeps seeing it."""
    vs = 0.5

    def frame(t):
        m = np.eye(4)
        m[0, 3] = 10 * vs * t  # one voxel per 0.1 s, the substep
        return m

    f = as_frame(frame)
    ts = np.linspace(0.0, 1.0, 11)
    # only the first grid has data, moving with the frame's own velocity around the point
    first = block([10 * vs, 0.0, 0.0], lo=-6, hi=6)
    empty = block([0, 0, 0], lo=200, hi=201)
    seq = MotionSequence.from_grids([first] + [empty] * 10, ts)
    p0 = np.array([[0.1, 0.2, 0.0]])
    tw = advect_sequence(seq, p0, 0.0, 1.0, frame=f, window=HistoryWindow(anchor="frame"), outside="world")
    assert tw.inside[:-1].all()  # the remembered block moved along with the point
    tw0 = advect_sequence(seq, p0, 0.0, 1.0, frame=f, window=HistoryWindow(anchor="world"), outside="world")
    assert not tw0.inside[-1].any()


# -- the two cache routes ---------------------------------------------------------------------


def test_world_cache_and_camera_relative_export_agree_over_a_clip(tmp_path):
    """Exported both ways with a moving (accelerating) camera, the two routes give the same
    trajectories: the world cache made frame-relative as it enters vs the --camera-relative cache."""
    from vdbflow import array_motion, export_motion
    from vdbflow.export.motion import CameraPath

    fps = 24.0
    pts = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    tcs = np.arange(1, 9, dtype=float)
    sec = (tcs - 1) / fps
    P = pts[None] + np.array([12.0, 3.0, 0.0]) * sec[:, None, None]
    P[:, :, 2] += 1.5 * np.sin(6 * sec)[:, None] * pts[None, :, 0]  # a flapping plate
    motion = array_motion(tcs, P, tris, fps=fps)
    vel, acc = np.array([10.0, -2.0, 1.0]), np.array([-30.0, 12.0, 0.0])

    def cam(tc):
        s = (tc - 1) / fps
        m = np.eye(4)
        m[:3, 3] = vel * s + 0.5 * acc * s * s + [0, 0, 40]
        return m

    opts = dict(voxel_size=0.5, substeps=4, dilation=3, progress=False, write_usd=False)
    export_motion(motion, tmp_path / "world", **opts)
    export_motion(motion, tmp_path / "rel", camera=CameraPath("/cam", cam, "accelerating"), **opts)
    sw = MotionSequence.open(tmp_path / "world")
    sr = MotionSequence.open(tmp_path / "rel")
    assert sw.camera_relative is None and sr.camera_relative == "/cam"
    f = Frame.from_callable(lambda t: cam(t * fps), name="/cam")
    rng = np.random.default_rng(7)
    p0 = np.concatenate(
        [rng.uniform([-2.5, -2.5, -1], [2.5, 2.5, 1], (60, 3)), [[9.0, 9.0, 9.0]]]
    )  # one point far outside
    # the export's camera velocity is one-sided at the source's first and last substeps
    # (first order: off by |acc| dt / 2 there), so the clip leaves those two grids out
    t0, t1 = float(sw.times[1]), float(sw.times[-2])
    for window in (None, HistoryWindow(), HistoryWindow(anchor="frame", max_age=6)):
        for outside in ("frame", "world"):
            a = advect_sequence(sw, p0, t0, t1, frame=f, window=window, outside=outside)
            b = advect_sequence(sr, p0, t0, t1, frame=f, window=window, outside=outside)
            assert np.abs(a.xyz_ws - b.xyz_ws).max() < 1e-3 * 0.5  # 1e-3 voxel
            np.testing.assert_array_equal(a.inside, b.inside)
            assert a.inside.any() and not a.inside.all()
    # the far point rides with the camera (outside="frame") or stays (outside="world")
    ride = advect_sequence(sr, p0[-1:], t0, t1, frame=f)
    np.testing.assert_allclose(ride.final[0] - p0[-1], f.motion(t0, t1)[:3, 3], atol=1e-9)
    # a frame named after another prim does not match the camera-relative cache
    with pytest.raises(FrameError, match="relative to '/cam'"):
        advect_sequence(sr, p0, t0, t1, frame=Frame.from_callable(f.matrix, name="/elsewhere"))


@pytest.mark.parametrize("frame", [rigid, translating], ids=["rotating", "accelerating"])
def test_a_world_anchored_window_remembers_world_motion(frame):
    """Remembered velocity is the motion the geometry had there, whatever the frame does later:
    a point inside a wake that only the first grid wrote moves as in the world, although the
    frame accelerates (and rotates) afterwards, because each merge re-expresses the remembered
    frame-relative velocities at the new time (``v - v_F(x, t_now)``, not ``v_F`` of their own time)."""
    swirl0 = swirl(0.3, span=24)
    empty = block([0, 0, 0], lo=300, hi=301)
    seq = _seq([swirl0] + [empty] * 10)
    p0 = np.array([[0.3, 0.2, -0.1], [1.0, -0.5, 0.4], [-0.7, 0.1, 0.2]])
    world = advect_sequence(seq, p0, 0.0, 1.0, window=HistoryWindow(), steps_per_substep=2)
    framed = advect_sequence(seq, p0, 0.0, 1.0, window=HistoryWindow(), steps_per_substep=2, frame=frame)
    assert world.inside.all() and framed.inside.all()
    # (to the blend of v_F between substeps, linear in time: 4e-4 here; without re-expressing, 0.4;
    # smooth frames: at a camera track's sample time v_F has a kink that a blend cannot follow)
    np.testing.assert_allclose(framed.xyz_ws, world.xyz_ws, rtol=0, atol=2e-3)
    # the merge itself: a remembered voxel holds v - v_F(x, t_new) after each merge
    f = as_frame(frame)
    w = HistoryWindow()
    g0 = frame_relative(block([1.0, 2.0, 3.0], lo=0, hi=1), f, 0.0)
    s = w.merge(w.merge(w.start(g0, time=0.0), empty, time=0.4, frame=f), empty, time=0.7, frame=f)
    x = TR.index_to_world(np.zeros((1, 3)))
    want = np.array([1.0, 2.0, 3.0]) - f.rigid_velocity(x, 0.7)[0]
    got = {tuple(c): v for c, v in zip(s.grid.coords(), s.grid.values())}[(0, 0, 0)]
    np.testing.assert_allclose(got, want, atol=1e-5)
    # anchored in the frame, the remembered values are the frame-relative ones of their own time
    wf = HistoryWindow(anchor="frame")
    ft = as_frame(translating)
    g0 = frame_relative(block([1.0, 2.0, 3.0], lo=0, hi=1), ft, 0.0)
    s = wf.merge(wf.start(g0, time=0.0), empty, time=0.5, frame=ft)
    vals = s.grid.values()
    np.testing.assert_allclose(vals[np.abs(vals).sum(axis=1) > 0], g0.values(), atol=1e-6)

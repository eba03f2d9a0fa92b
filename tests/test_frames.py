"""Reference frames: the frame abstraction, frame-relative grids and the history window's anchor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _frames_reference import TR, rigid, swirl, track
from vdbflow import HistoryWindow, SparseGrid
from vdbflow.field.frames import Frame, FrameError, as_frame, frame_relative


# -- the frame abstraction -------------------------------------------------------------------


def test_track_derivative_is_analytic_and_matches_finite_differences():
    tr = track()
    fa = Frame.from_track(tr)
    fc = Frame.from_callable(lambda t: tr.at(t).camera_to_world, step=1e-6)
    for t in (0.2, 0.7):
        for side in (-1, 0, 1):
            np.testing.assert_allclose(fa.velocity_matrix(t, side=side), fc.velocity_matrix(t, side=side), atol=2e-8)
    # at a sample time the two sides differ and side=0 is their mean
    left, right = fa.velocity_matrix(0.5, side=-1), fa.velocity_matrix(0.5, side=1)
    assert np.abs(left - right).max() > 0.1
    np.testing.assert_allclose(fa.velocity_matrix(0.5), 0.5 * (left + right), atol=1e-15)
    # before / after the track the camera holds: no velocity
    assert not fa.velocity_matrix(-1.0).any() and not fa.velocity_matrix(2.0, side=1).any()
    # at the first and last samples the derivative is the inner side's (not a mean with the hold)
    np.testing.assert_array_equal(fa.velocity_matrix(0.0), fa.velocity_matrix(0.0, side=1))
    np.testing.assert_array_equal(fa.velocity_matrix(1.0 + 1e-13), fa.velocity_matrix(1.0, side=-1))
    assert np.abs(fa.velocity_matrix(1.0)).max() > 0.1
    # a callable with a span does the same at its ends
    fs = Frame.from_callable(lambda t: tr.at(t).camera_to_world, step=1e-6, span=(0.0, 1.0))
    np.testing.assert_allclose(fs.velocity_matrix(0.0), fa.velocity_matrix(0.0), atol=2e-8)
    np.testing.assert_allclose(fs.velocity_matrix(1.0), fa.velocity_matrix(1.0), atol=2e-8)
    for t in (0.0, 0.3, 0.5, 0.99, 1.0, 2.0, -1.0):
        np.testing.assert_allclose(fa.matrix(t), tr.at(t).camera_to_world, atol=1e-12)


def test_rigid_velocity_of_a_spinning_translating_frame():
    f = Frame.from_callable(rigid)
    t = 0.6
    x = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 1.0]])
    # a point attached to the frame: x(t') = F(t') F(t)^-1 x; its velocity by a fine difference
    h = 1e-6
    want = ((f.motion(t, t + h) - f.motion(t, t - h)) / (2 * h))[:3] @ np.c_[x, np.ones(2)].T
    np.testing.assert_allclose(f.rigid_velocity(x, t), want.T, atol=1e-7)
    # analytically: omega x (x - p) + p'
    p = rigid(t)[:3, 3]
    dp = np.array([1.5, -0.5, 0.25]) + np.array([0.0, 0.8, 0.0]) * t
    np.testing.assert_allclose(f.rigid_velocity(x, t), np.cross([0, 0, 0.7], x - p) + dp, atol=1e-8)


def test_as_frame_and_bad_frames():
    assert as_frame(None) is None and as_frame("world") is None
    f = as_frame(track())
    assert isinstance(f, Frame) and f.name == "camera" and as_frame(f) is f
    assert as_frame(rigid).name == "frame"
    with pytest.raises(FrameError, match="unknown frame 'cam'"):
        as_frame("cam")
    with pytest.raises(FrameError, match="got int"):
        as_frame(3)
    with pytest.raises(FrameError, match="singular"):
        Frame.from_callable(lambda t: np.diag([0.0, 1, 1, 1])).matrix(0.0)
    with pytest.raises(FrameError, match="finite 4x4"):
        Frame.from_callable(lambda t: np.eye(3)).matrix(0.0)
    with pytest.raises(FrameError, match="positive"):
        Frame.from_callable(rigid, step=0)
    with pytest.raises(FrameError, match="span must be"):
        Frame.from_callable(rigid, span=(1.0, 0.0))
    with pytest.raises(FrameError, match="side"):
        as_frame(rigid).velocity_matrix(0.0, side=2)


def test_frame_relative_subtracts_the_rigid_velocity_at_voxel_centres():
    g = swirl()
    f = Frame.from_callable(rigid)
    r = frame_relative(g, f, 0.4)
    np.testing.assert_array_equal(r.coords(), g.coords())
    want = g.values().astype(np.float64) - f.rigid_velocity(TR.index_to_world(g.coords()), 0.4)
    np.testing.assert_allclose(r.values(), want, atol=2e-6)
    assert r.values().dtype == np.float32 and r.metadata["vdbflow_relative_to"] == "frame"


# -- the history window's anchor ------------------------------------------------------------


def test_window_anchored_in_the_frame_moves_with_a_translating_frame():
    vs = 0.5

    def frame(t):  # moves +x by 2 voxels per 0.1 s
        m = np.eye(4)
        m[0, 3] = 20 * vs * t
        return m

    f = as_frame(frame)
    g0 = SparseGrid.from_coords([[0, 0, 0]], [[1.0, 0, 0]], transform=TR, name="vel")
    g1 = SparseGrid.from_coords([[10, 10, 10]], [[0.0, 1, 0]], transform=TR, name="vel")
    for anchor, where in (("world", [0, 0, 0]), ("frame", [2, 0, 0])):
        w = HistoryWindow(anchor=anchor)
        s = w.merge(w.start(g0, time=0.0), g1, time=0.1, frame=f)
        got = {tuple(c): tuple(v) for c, v in zip(s.grid.coords(), s.grid.values())}
        assert got == {tuple(where): (1.0, 0.0, 0.0), (10, 10, 10): (0.0, 1.0, 0.0)}
    # fractional motion is carried to the next merge, as with shift
    w = HistoryWindow(anchor="frame")
    s = w.start(g0, time=0.0)
    s = w.merge(s, g1, time=0.02, frame=f)  # 0.4 voxel: not yet
    assert (0, 0, 0) in {tuple(c) for c in s.grid.coords()}
    s = w.merge(s, g1, time=0.04, frame=f)  # 0.8 voxel in all: one voxel
    assert (1, 0, 0) in {tuple(c) for c in s.grid.coords()}
    # without a frame (the world) nothing moves
    s = w.merge(w.start(g0, time=0.0), g1, time=0.1)
    assert (0, 0, 0) in {tuple(c) for c in s.grid.coords()}


def test_window_anchored_in_a_rotating_frame_is_refused():
    g = SparseGrid.from_coords([[0, 0, 0]], [[1.0, 0, 0]], transform=TR, name="vel")
    w = HistoryWindow(anchor="frame")
    with pytest.raises(FrameError, match="translating frames only"):
        w.merge(w.start(g, time=0.0), g, time=0.1, frame=as_frame(rigid))
    with pytest.raises(Exception, match="anchor must be one of"):
        HistoryWindow(anchor="camera")


def test_a_sequence_records_what_its_velocities_are_relative_to():
    from vdbflow import MotionSequence, SequenceError

    g = swirl(span=2)
    assert MotionSequence.from_grids([g, g], [0.0, 0.1]).camera_relative is None
    assert MotionSequence.from_grids([g, g], [0.0, 0.1], camera_relative="/cam").camera_relative == "/cam"
    with pytest.raises(SequenceError, match="camera_relative must be"):
        MotionSequence.from_grids([g, g], [0.0, 0.1], camera_relative=3)


def test_the_rotation_vector_of_a_matrix_is_scipys():
    """frames' own log map (no scipy.spatial at start-up) against scipy's, angles from 0 to pi."""
    from scipy.spatial.transform import Rotation

    from vdbflow.field.frames import _matrix_rotvec, _rotvec_matrix

    rng = np.random.default_rng(5)
    axes = rng.normal(size=(400, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.concatenate([[0.0, 1e-9, 1e-4, 1e-3, 2e-3, np.pi - 1e-6, np.pi], rng.uniform(0, np.pi, 393)])
    for v in axes * angles[:, None]:
        r = Rotation.from_rotvec(v).as_matrix()
        got, want = _matrix_rotvec(r), Rotation.from_matrix(r).as_rotvec()
        if np.linalg.norm(want) > np.pi - 1e-5:  # at pi, v and -v are the same rotation
            assert np.allclose(_rotvec_matrix(got), r, atol=1e-12, rtol=0)
        else:
            np.testing.assert_allclose(got, want, atol=1e-14, rtol=0)
        assert np.allclose(_rotvec_matrix(got), r, atol=1e-14, rtol=0)


def test_the_adjugate_inverse_is_np_cross_s_bit_for_bit():
    from vdbflow.field.frames import _inv3

    rng = np.random.default_rng(9)
    for m in rng.normal(size=(2000, 3, 3)) * 10 ** rng.uniform(-3, 3, (2000, 1, 1)):
        c = np.array([np.cross(m[1], m[2]), np.cross(m[2], m[0]), np.cross(m[0], m[1])]).T
        np.testing.assert_array_equal(_inv3(m), c / float(np.dot(m[0], c[:, 0])))
        np.testing.assert_allclose(_inv3(m) @ m, np.eye(3), atol=1e-6)


def test_a_track_frames_states_kept_for_the_next_process_are_its_own_bit_for_bit(tmp_path):
    from vdbflow.field.frames import stage_maps

    tr = track()
    ts = np.concatenate([np.linspace(-0.1, 1.1, 37), [0.5, 0.5, 1.0]])
    sides = np.resize([-1, 0, 1], len(ts))

    def ask(fr):
        out = [(fr.matrix(t), fr.velocity_matrix(t, side=int(s))) for t, s in zip(ts, sides)]
        return out, stage_maps(fr, TR, 0.25, ts, sides)

    first = Frame.from_track(tr)
    want = ask(first)
    assert not first.load_states(tmp_path)  # nothing kept yet
    assert first.save_states(tmp_path) and first.states_file(tmp_path).is_file()
    assert not first.save_states(tmp_path)  # nothing new since
    second = Frame.from_track(track())  # another process's track, equal
    assert second.load_states(tmp_path)
    got = ask(second)
    assert not second._intervals  # every state was taken from the file: nothing was interpolated
    for (fa, da), (fb, db) in zip(want[0], got[0]):
        assert np.array_equal(fa, fb) and np.array_equal(da, db)
    assert np.array_equal(want[1], got[1])
    assert not second.save_states(tmp_path)  # it added none
    # a frame that holds states already keeps its own values and takes the rest from the file
    third = Frame.from_track(track())
    own = third._track_state(float(ts[3]), int(sides[3]))
    own_map = stage_maps(third, TR, 0.25, ts[:2], sides[:2])
    held = {k: v for k, v in third._maps.items()}
    assert third.load_states(tmp_path)
    assert third._track_state(float(ts[3]), int(sides[3])) is own
    assert all(third._maps[c][k] is v for c, m in held.items() for k, v in m.items())
    assert len(third._states) == len(second._states) and np.array_equal(own_map, want[1][:2])
    assert all(np.array_equal(a, b) for (a, _), (b, _) in zip(want[0], ask(third)[0]))
    # a moved camera is another track: its states are not those
    moved = track()
    m = moved.cameras[2].camera_to_world.copy()
    m[0, 3] += 1e-9
    cams = (*moved.cameras[:2], moved.cameras[2].replace(camera_to_world=m))
    other = Frame.from_track(type(moved)(moved.times, cams))
    assert other.states_file(tmp_path) != first.states_file(tmp_path)
    assert not other.load_states(tmp_path)
    # an unreadable file is no states
    first.states_file(tmp_path).write_bytes(b"not a zip")
    assert not Frame.from_track(track()).load_states(tmp_path)
    # a callable frame keeps none
    assert Frame.from_callable(lambda t: np.eye(4)).states_file(tmp_path) is None


def test_a_track_is_hashed_once_for_the_frames_made_of_it(tmp_path, monkeypatch):
    """``--watch`` keeps its camera track and makes a new Frame of it each run: the track's times and
    matrices are hashed once (the states file's name the same), an equal track is hashed for itself,
    and the memo of the digests does not keep a track alive."""
    import gc
    import weakref

    from vdbflow.core.camera import CameraTrack

    stacked = CameraTrack.stacked

    class Counting:  # the tracks' matrices asked for (the digest hashes the track's stacked matrices)
        stacks = 0

        @staticmethod
        def stacked(self):
            Counting.stacks += 1
            return stacked(self)

    tr = track()
    name = Frame.from_track(tr).states_file(tmp_path)
    monkeypatch.setattr(CameraTrack, "stacked", Counting.stacked)
    assert [Frame.from_track(tr).states_file(tmp_path) for _ in range(3)] == [name] * 3
    assert Counting.stacks == 0  # not hashed again
    assert Frame.from_track(track()).states_file(tmp_path) == name and Counting.stacks == 1
    monkeypatch.undo()
    gone = weakref.ref(tr)
    del tr
    gc.collect()
    assert gone() is None


def test_a_folder_keeps_the_states_of_the_tracks_last_used_and_not_its_cameras(tmp_path, monkeypatch):
    """The folder (``CACHE/.vdbflow-cameras``) also holds the camera memo's files: the states files
    are bounded among themselves (loading one is a use), and a camera file is neither counted nor
    removed."""
    import os

    from vdbflow.core.camera import CameraTrack
    from vdbflow.field import frames

    monkeypatch.setattr(frames, "_KEPT_FILES", 2)
    camera_file = tmp_path / ("0123456789abcdef" * 2 + ".npz")  # a kept camera's name
    camera_file.write_bytes(b"the camera memo's")
    os.utime(camera_file, (1e9, 1e9))  # older than any states file
    base = track()
    made = [Frame.from_track(CameraTrack(base.times + 0.01 * k, base.cameras)) for k in range(3)]
    names = [fr.states_file(tmp_path) for fr in made]
    for k, fr in enumerate(made[:2]):
        fr.matrix(0.3)
        assert fr.save_states(tmp_path)
        os.utime(names[k], (1e9 + 1 + k, 1e9 + 1 + k))
    assert Frame.from_track(CameraTrack(base.times, base.cameras)).load_states(tmp_path)  # track 0 used again
    made[2].matrix(0.3)
    assert made[2].save_states(tmp_path)
    assert sorted(tmp_path.iterdir()) == sorted([camera_file, names[0], names[2]])  # track 1 went


def test_kept_states_hold_the_newest_stage_map_contexts_only(tmp_path):
    from vdbflow.field import frames
    from vdbflow.field.frames import stage_maps

    fr = Frame.from_track(track())
    refs = np.linspace(0.0, 1.0, frames._KEPT_CONTEXTS + 3)
    rows = {float(t): stage_maps(fr, TR, float(t), [0.1, 0.6], [1, -1]) for t in refs}
    assert fr.save_states(tmp_path)
    again = Frame.from_track(track())
    assert again.load_states(tmp_path)
    assert sorted(c[1] for c in again._maps) == sorted(rows)[-frames._KEPT_CONTEXTS :]
    for t in sorted(rows)[-frames._KEPT_CONTEXTS :]:
        assert np.array_equal(stage_maps(again, TR, t, [0.1, 0.6], [1, -1]), rows[t])


def test_no_states_are_kept_without_the_source_to_key_them_on(tmp_path, monkeypatch):
    from vdbflow.field import frames

    fr = Frame.from_track(track())
    fr.matrix(0.3)
    monkeypatch.setattr(frames, "__file__", str(tmp_path / "missing.py"))
    assert fr.states_file(tmp_path) is None
    assert not fr.save_states(tmp_path) and not fr.load_states(tmp_path)
    assert not list(tmp_path.iterdir())


def test_kept_states_are_keyed_on_the_camera_code_and_library_versions(tmp_path, monkeypatch):
    """The states come from core.camera's polar decomposition (numpy's and scipy's LAPACK): another
    camera.py or another numpy/scipy names another file, so stale states are never loaded."""
    import scipy

    from vdbflow.core import camera as camera_module

    fr = Frame.from_track(track())
    name = fr.states_file(tmp_path)
    other = tmp_path / "camera.py"
    other.write_bytes(Path(camera_module.__file__).read_bytes() + b"\n# edited\n")
    monkeypatch.setattr(camera_module, "__file__", str(other))
    assert fr.states_file(tmp_path) not in (None, name)
    monkeypatch.undo()
    assert fr.states_file(tmp_path) == name
    monkeypatch.setattr(scipy, "__version__", scipy.__version__ + ".post-test")
    assert fr.states_file(tmp_path) not in (None, name)


def test_a_tracks_velocity_between_its_sides_is_made_once_and_read_only():
    """``velocity_matrix(t, side=0)`` inside a track: the mean of its two sides, kept per time (the lazy
    window asks for every substep of its chains again), read-only as the sides' own are, the same bits."""
    fr = Frame.from_track(track())
    t = 0.3
    a = fr.velocity_matrix(t, side=0)
    assert fr.velocity_matrix(t, side=0) is a and not a.flags.writeable
    want = 0.5 * (Frame.from_track(track()).velocity_matrix(t, side=-1) + fr.velocity_matrix(t, side=1))
    assert a.tobytes() == want.tobytes() and np.any(a != 0)
    end = float(fr._track.times[0])  # at the first sample: its inner side, not a mean
    assert fr.velocity_matrix(end, side=0).tobytes() == fr.velocity_matrix(end, side=1).tobytes()

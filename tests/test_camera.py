"""Cameras: projection against USD's Gf.Camera, round trips, animated USD cameras."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import CameraError
from vdbflow.core.camera import Camera, CameraTrack

from pxr import Gf, Usd, UsdGeom

from vdbflow.adapters.usd.camera import camera_from_gf, read_usd_camera


def random_gf_camera(rng, projection):
    xf = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(*rng.normal(size=3)), float(rng.uniform(0, 360))))
    xf.SetTranslateOnly(Gf.Vec3d(*rng.normal(size=3) * 5))
    return Gf.Camera(
        xf,
        projection,
        horizontalAperture=float(rng.uniform(10, 40)),
        verticalAperture=float(rng.uniform(8, 30)),
        horizontalApertureOffset=float(rng.uniform(-3, 3)),
        verticalApertureOffset=float(rng.uniform(-3, 3)),
        focalLength=float(rng.uniform(15, 120)),
        clippingRange=Gf.Range1f(0.1, 1000),
    )


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_projection_matches_gf_camera(rng, projection):
    gp = Gf.Camera.Perspective if projection == "perspective" else Gf.Camera.Orthographic
    for _ in range(10):
        gcam = random_gf_camera(rng, gp)
        cam = camera_from_gf(gcam)
        assert cam.projection == projection
        fr = gcam.frustum
        view, proj = fr.ComputeViewMatrix(), fr.ComputeProjectionMatrix()
        vp = view * proj
        # random points in front of the camera
        local = np.c_[rng.uniform(-3, 3, (200, 2)), -rng.uniform(0.5, 50, 200)]
        pts = cam.camera_to_world_points(local)
        ndc, depth = cam.world_to_screen(pts)
        want = np.array([vp.Transform(Gf.Vec3d(*p)) for p in pts])
        np.testing.assert_allclose(ndc, want[:, :2], rtol=1e-9, atol=1e-9)
        want_depth = np.array([-view.Transform(Gf.Vec3d(*p))[2] for p in pts])
        np.testing.assert_allclose(depth, want_depth, rtol=1e-9, atol=1e-9)


def test_pixel_round_trip_and_rays(rng):
    cam = Camera.look_at(
        (1, 2, 10),
        (0, 0, 0),
        focal_length=35,
        horizontal_aperture=36,
        vertical_aperture=24,
        horizontal_aperture_offset=1.0,
    )
    px = rng.uniform(0, [640, 480], (50, 2))
    d = rng.uniform(1, 20, 50)
    xyz = cam.pixel_to_world(px, d, 640, 480)
    px2, d2 = cam.world_to_pixel(xyz, 640, 480)
    np.testing.assert_allclose(px2, px, atol=1e-9)
    np.testing.assert_allclose(d2, d, atol=1e-9)
    o, u, dpu = cam.pixel_rays(px, 640, 480)
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1)
    hit = o + u * (d / dpu)[:, None]
    np.testing.assert_allclose(hit, xyz, atol=1e-9)
    # the image centre (with no offset) looks at the target
    cam0 = cam.replace(horizontal_aperture_offset=0.0)
    c, _ = cam0.world_to_pixel([[0, 0, 0]], 640, 480)
    np.testing.assert_allclose(c, [[320, 240]], atol=1e-9)


def test_orthographic_rays_are_parallel(rng):
    cam = Camera.look_at(
        (0, 0, 10),
        (0, 0, 0),
        projection="orthographic",
        horizontal_aperture=40,
        vertical_aperture=30,
        clipping_range=(0, 100),
    )
    o, u, _ = cam.pixel_rays(rng.uniform(0, 100, (5, 2)), 100, 75)
    np.testing.assert_allclose(u, np.tile([0, 0, -1], (5, 1)), atol=1e-12)
    px, _ = cam.world_to_pixel([[2.0, 1.5, 0.0]], 100, 75)  # window is 4 x 3 world units
    np.testing.assert_allclose(px, [[100, 0]], atol=1e-9)


def test_from_spec_and_errors():
    cam = Camera.from_spec("eye=0,0,10; target=0,0,0; focal=35; aperture=36x24; clip=0.1,500")
    assert cam.focal_length == 35 and cam.vertical_aperture == 24 and cam.clipping_range == (0.1, 500)
    with pytest.raises(CameraError, match="unknown camera parameter"):
        Camera.from_spec("eye=0,0,1;target=0,0,0;zoom=2")
    with pytest.raises(CameraError, match="need eye"):
        Camera.from_spec("focal=35")
    with pytest.raises(CameraError, match="focal_length"):
        Camera(np.eye(4), focal_length=0)


def test_camera_track_interpolates():
    a = Camera.look_at((0, 0, 10), (0, 0, 0))
    b = Camera.look_at((10, 0, 0), (0, 0, 0))
    tr = CameraTrack([0.0, 1.0], (a, b))
    assert tr.at(0.0) is a and tr.at(5.0) is b
    mid = tr.at(0.5)
    np.testing.assert_allclose(mid.position, [5, 0, 5])
    r = mid.camera_to_world[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(-r[:, 2], np.array([-1, 0, -1]) / np.sqrt(2), atol=1e-12)
    back = CameraTrack.from_arrays(**tr.to_arrays())
    np.testing.assert_allclose(back.at(1.0).camera_to_world, b.camera_to_world)


def test_from_arrays_builds_the_cameras_camera_would(rng):
    """from_arrays checks and inverts a whole track at once: every camera equals the one Camera()
    builds from the same numbers, bit for bit, and a bad camera anywhere in the track still raises
    Camera's own error."""
    n = 50
    cams = [
        Camera.look_at(
            rng.normal(size=3) * 10 + [0, 0, 30],
            rng.normal(size=3),
            focal_length=float(rng.uniform(20, 80)),
            horizontal_aperture_offset=float(rng.normal()),
            clipping_range=(float(rng.uniform(0.1, 1)), 1e5),
        )
        for _ in range(n)
    ]
    arrays = CameraTrack(np.arange(n) / 24.0, tuple(cams)).to_arrays()
    back = CameraTrack.from_arrays(**arrays)
    names = [f.name for f in __import__("dataclasses").fields(Camera)]
    for a, b in zip(cams, back.cameras):
        for name in names:
            va, vb = getattr(a, name), getattr(b, name)
            if isinstance(va, np.ndarray):
                assert np.array_equal(va, vb) and not vb.flags.writeable
            else:
                assert va == vb and type(va) is type(vb), name
        assert np.array_equal(a._world_to_camera, b._world_to_camera)
        np.testing.assert_array_equal(
            a.world_to_pixel([[1.0, 2.0, 3.0]], 640, 480)[0], b.world_to_pixel([[1.0, 2.0, 3.0]], 640, 480)[0]
        )
    bad = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in arrays.items()}
    bad["lens"][37, 0] = -1.0
    with pytest.raises(CameraError, match="focal_length must be positive"):
        CameraTrack.from_arrays(**bad)
    bad = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in arrays.items()}
    bad["matrices"][12, 3, 0] = 0.5
    with pytest.raises(CameraError, match="affine"):
        CameraTrack.from_arrays(**bad)


def test_read_animated_usd_camera(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "cam.usda"))
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    cam = UsdGeom.Camera.Define(stage, "/World/cam")
    op = cam.AddTranslateOp()
    for f, x in ((1, 0.0), (3, 8.0)):
        op.Set(Gf.Vec3d(x, 0, 10), f)
    cam.GetFocalLengthAttr().Set(35.0)
    stage.GetRootLayer().Save()
    track = read_usd_camera(tmp_path / "cam.usda")
    np.testing.assert_allclose(track.times, np.array([1, 2, 3]) / 24)
    np.testing.assert_allclose(track.at(2 / 24).position, [4, 0, 10])
    assert track.at(1 / 24).focal_length == 35
    with pytest.raises(CameraError, match="not a Camera prim"):
        read_usd_camera(tmp_path / "cam.usda", "/World")
    with pytest.raises(CameraError, match="no such USD file"):
        read_usd_camera(tmp_path / "nope.usda")


def test_demo_bird_camera(tmp_path):
    from vdbflow.app import scenes

    path = scenes.write_bird_scene(tmp_path / "bird.usda", frames=3)
    track = read_usd_camera(path, scenes.CAMERA)
    np.testing.assert_allclose(track.times, np.array([1, 2, 3]) / scenes.FPS)
    for f in (1, 2, 3):
        cam = track.at(f / scenes.FPS)
        np.testing.assert_allclose(cam.camera_to_world, scenes.camera_matrix(f), atol=1e-9)
        assert cam.focal_length == 35 and cam.aspect == pytest.approx(16 / 9)
        ours = scenes.scene_camera(f)  # the analytic camera the scene authors
        np.testing.assert_allclose(ours.camera_to_world, cam.camera_to_world, atol=1e-9)
        lens = ("focal_length", "horizontal_aperture", "vertical_aperture")
        assert [getattr(ours, k) for k in lens] == pytest.approx([getattr(cam, k) for k in lens])
        assert tuple(ours.clipping_range) == pytest.approx(tuple(cam.clipping_range))
        px, depth = cam.world_to_pixel(scenes.bird_points(f), 1920, 1080)
        # the tracking camera frames the bird: in front, inside the image
        assert np.all(depth > 40) and np.all(depth < 80)
        assert np.all((px >= 0) & (px <= [1920, 1080]))


def _animated_camera(path, x1=8.0, *, sublayer=None):
    """A camera translating from x=0 to ``x1`` over frames 1..3; its animation in ``sublayer`` when given."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    if sublayer is not None:
        from pxr import Sdf

        Sdf.Layer.CreateNew(str(sublayer)).Save()
        stage.GetRootLayer().subLayerPaths.append(sublayer.name)
        stage.SetEditTarget(Usd.EditTarget(Sdf.Layer.FindOrOpen(str(sublayer))))
    op = UsdGeom.Camera.Define(stage, "/cam").AddTranslateOp()
    for f, x in ((1, 0.0), (3, x1)):
        op.Set(Gf.Vec3d(x, 0, 10), f)
    stage.Save()
    return path


def _arrays_equal(a: CameraTrack, b: CameraTrack) -> bool:
    x, y = a.to_arrays(), b.to_arrays()
    return all(np.array_equal(x[k], y[k]) for k in x)


def test_a_camera_kept_in_a_memo_folder_is_the_one_read_until_a_layer_changes(tmp_path):
    import os

    memo = tmp_path / "memo"
    stage = _animated_camera(tmp_path / "shot.usda", sublayer=tmp_path / "anim.usda")
    times = np.array([1, 1.5, 2, 3]) / 24
    first = read_usd_camera(stage, "/cam", times=times, memo_dir=memo)
    assert len(list(memo.glob("*.npz"))) == 1
    again = read_usd_camera(stage, "/cam", times=times, memo_dir=memo)
    assert _arrays_equal(again, first) and _arrays_equal(again, read_usd_camera(stage, "/cam", times=times))
    # other times or another prim are other entries
    read_usd_camera(stage, "/cam", times=times[:2], memo_dir=memo)
    assert len(list(memo.glob("*.npz"))) == 2
    # the animation changed in the sublayer (the root file untouched): read again
    _animated_camera(tmp_path / "other.usda", x1=16.0, sublayer=tmp_path / "anim2.usda")
    os.replace(tmp_path / "anim2.usda", tmp_path / "anim.usda")
    moved = read_usd_camera(stage, "/cam", times=times, memo_dir=memo)
    assert moved.at(3 / 24).position[0] == 16.0
    assert _arrays_equal(read_usd_camera(stage, "/cam", times=times, memo_dir=memo), moved)
    # a kept file that is not one (truncated) is read past
    for f in memo.glob("*.npz"):
        f.write_bytes(f.read_bytes()[:100])
    assert _arrays_equal(read_usd_camera(stage, "/cam", times=times, memo_dir=memo), moved)


def _three_cameras_read(stage, memo) -> list:
    """The names of the memo's files of three cameras read at frames 1, 2 and 3 (other times), each
    last used after the one before (modification times 1e9 + 0, 1, 2)."""
    import os

    names = []
    for k, t in enumerate((1, 2, 3)):
        before = {f.name for f in memo.glob("*")}
        read_usd_camera(stage, "/cam", times=[t / 24], memo_dir=memo)
        (new,) = {f.name for f in memo.glob("*")} - before
        os.utime(memo / new, (1e9 + k, 1e9 + k))  # distinct last uses, the newest read newest
        names.append(new)
    return names


def test_a_memo_folder_keeps_the_most_recently_used_cameras(tmp_path, monkeypatch):
    from vdbflow.adapters.usd import camera

    monkeypatch.setattr(camera, "MEMO_FILES", 2)
    memo = tmp_path / "memo"
    stage = _animated_camera(tmp_path / "shot.usda")
    names = _three_cameras_read(stage, memo)
    # the first camera read went; no temporary file is left; the kept ones are plain .npz files
    assert sorted(f.name for f in memo.iterdir()) == sorted(names[1:])
    with np.load(memo / names[2], allow_pickle=False) as z:
        assert {"times", "matrices", "lens", "projection", "layers"} <= set(z.files)
    assert read_usd_camera(stage, "/cam", times=[3 / 24], memo_dir=memo).at(3 / 24).position[0] == 8.0


def test_a_memo_folder_prunes_its_cameras_only(tmp_path, monkeypatch):
    """The folder also keeps camera frames' states (``frame-<digest>.npz``, Frame.save_states): the
    cameras' bound neither counts nor removes them, however old they are."""
    import os

    from vdbflow.adapters.usd import camera

    monkeypatch.setattr(camera, "MEMO_FILES", 2)
    memo = tmp_path / "memo"
    memo.mkdir()
    states = [memo / f"frame-{k:032x}.npz" for k in range(3)]
    for k, f in enumerate(states):
        f.write_bytes(b"a frame's states")
        os.utime(f, (1e8 + k, 1e8 + k))  # older than every camera
    stage = _animated_camera(tmp_path / "shot.usda")
    names = _three_cameras_read(stage, memo)
    assert sorted(f.name for f in memo.iterdir()) == sorted([*names[1:], *(f.name for f in states)])


def test_a_kept_camera_is_read_without_pxr(tmp_path):
    import subprocess
    import sys

    stage = _animated_camera(tmp_path / "shot.usda")
    read_usd_camera(stage, "/cam", times=[1 / 24, 3 / 24], memo_dir=tmp_path / "memo")
    code = (
        "import sys; from vdbflow.adapters.usd.camera import read_usd_camera; "
        f"t = read_usd_camera({str(stage)!r}, '/cam', times=[1 / 24, 3 / 24], memo_dir={str(tmp_path / 'memo')!r}); "
        "print(t.at(3 / 24).position[0], 'pxr' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["8.0", "False"]


def test_a_memo_folder_that_cannot_be_written_keeps_nothing_and_the_camera_is_read(tmp_path):
    stage = _animated_camera(tmp_path / "shot.usda")
    blocked = tmp_path / "a-file"
    blocked.write_text("")  # a folder beneath a file cannot be made, as on read-only storage (even as root)
    track = read_usd_camera(stage, "/cam", memo_dir=blocked / "memo")
    assert track.at(3 / 24).position[0] == 8.0 and blocked.read_text() == ""


@pytest.mark.parametrize("ortho", [False, True])
def test_world_to_pixel_each_is_each_cameras_projection_bit_for_bit(ortho):
    from vdbflow.core.camera import CameraStack, world_to_pixel_each

    rng = np.random.default_rng(3)
    spec = "eye={},{},{};target=0,0,0;focal={}" + (";ortho" if ortho else "")
    cams = [Camera.from_spec(spec.format(*rng.normal(size=3) * 20 + 30, 20 + 5 * i)) for i in range(12)]
    xyz = rng.normal(size=(12, 257, 3)) * 5.0
    xyz[0, 0] = 2.0 * cams[0].position  # behind a pinhole camera: NaN as there
    got = world_to_pixel_each(cams, xyz, 960, 540)
    want = np.stack([c.world_to_pixel(p, 960, 540)[0] for c, p in zip(cams, xyz)])
    assert got.shape == (12, 257, 2)
    assert np.array_equal(got, want, equal_nan=True)
    assert np.isnan(got[0, 0]).all() != ortho
    with pytest.raises(CameraError, match="cameras"):
        world_to_pixel_each(cams[:2], xyz, 960, 540)
    # a stack made once and sliced: the same pixels, and each camera's depths
    stack = CameraStack.of(cams)
    part = stack.take(np.array([7, 2]))
    assert len(stack) == 12 and len(part) == 2
    px, z = part.world_to_pixel(xyz[[7, 2]], 960, 540)
    assert np.array_equal(px, want[[7, 2]], equal_nan=True) and np.array_equal(
        world_to_pixel_each(part, xyz[[7, 2]], 960, 540), px
    )
    assert np.array_equal(z[1], cams[2].world_to_pixel(xyz[2], 960, 540)[1])
    assert np.array_equal(stack.windows, np.stack([c.window() for c in cams]))
    with pytest.raises(CameraError, match="one projection"):
        CameraStack.of([cams[0], cams[1].replace(projection="orthographic" if not ortho else "perspective")])


def test_polar_decomposition_is_scipys_bit_for_bit():
    from scipy.linalg import polar

    from vdbflow.core.camera import polar_decomposition

    rng = np.random.default_rng(5)
    ms = [rng.normal(size=(3, 3)) for _ in range(200)]
    ms += [np.linalg.qr(rng.normal(size=(3, 3)))[0] * rng.uniform(0.1, 10) for _ in range(100)]
    ms += [Camera.look_at(rng.normal(size=3) * 50, (0, 0, 0)).camera_to_world[:3, :3] for _ in range(50)]
    for m in ms:
        r, s = polar(m)
        if np.linalg.det(r) < 0:
            r, s = -r, -s
        got = polar_decomposition(m)
        assert np.array_equal(got[0], r) and np.array_equal(got[1], s)
        assert np.linalg.det(got[0]) > 0


def test_a_camera_stack_at_times_is_the_track_at_each_time():
    from vdbflow.core.camera import CameraStack

    cams = [Camera.from_spec(f"eye={x},1,10;target=0,0,0;focal={30 + 5 * x}") for x in range(3)]
    track = CameraTrack([0.0, 0.5, 1.0], tuple(cams))
    t = np.array([0.0, 0.25, 0.5, 0.9, 1.0, 2.0, -1.0])  # samples, between them, outside
    got, want = CameraStack.at(track, t), CameraStack.of([track.at(x) for x in t])
    assert np.array_equal(got.world_to_camera, want.world_to_camera) and np.array_equal(got.windows, want.windows)
    assert np.array_equal(got.world_to_camera[2], cams[1]._world_to_camera)
    still = CameraStack.at(cams[0], t[:3])
    assert len(still) == 3 and np.array_equal(still.windows[2], cams[0].window())
    assert len(CameraStack.at(track, [])) == 0


@pytest.mark.parametrize("built", ["cameras", "from_arrays"])
def test_a_tracks_stacks_are_its_cameras_values_bit_for_bit(rng, built):
    """CameraTrack.stacked(): the cameras' matrices, inverses and lens, read-only; from_arrays keeps the
    ones it built the cameras from.  to_arrays and CameraStack.at at the track's own times take them:
    the same bits as walking the cameras (CameraStack.of)."""
    from vdbflow.core.camera import CameraStack

    n = 20
    cams = tuple(
        Camera.look_at(
            rng.normal(size=3) * 10 + [0, 0, 30], rng.normal(size=3), focal_length=float(rng.uniform(20, 80))
        )
        for _ in range(n)
    )
    track = CameraTrack(np.arange(n) / 24.0, cams)
    if built == "from_arrays":
        track = CameraTrack.from_arrays(**track.to_arrays())
    st = track.stacked()
    assert track.stacked() is st and not any(a.flags.writeable for a in st.values())
    assert np.array_equal(st["matrices"], np.stack([c.camera_to_world for c in track.cameras]))
    assert np.array_equal(st["inverses"], np.stack([c._world_to_camera for c in track.cameras]))
    arrays = track.to_arrays()
    assert arrays["matrices"].flags.writeable and arrays["matrices"] is not st["matrices"]
    lens = [[c.focal_length, c.horizontal_aperture, c.vertical_aperture, c.horizontal_aperture_offset,
             c.vertical_aperture_offset, *c.clipping_range] for c in track.cameras]  # fmt: skip
    assert np.array_equal(arrays["lens"], np.array(lens))
    got, want = CameraStack.at(track, track.times.copy()), CameraStack.of(track.cameras)
    assert got.world_to_camera.tobytes() == want.world_to_camera.tobytes()
    assert got.windows.tobytes() == want.windows.tobytes() and got.projection == want.projection
    some = CameraStack.at(track, track.times[3:7])  # not the track's times: each camera at its time
    assert np.array_equal(some.world_to_camera, want.world_to_camera[3:7])
    # a track sent to another process (a frame pool's worker) is its times and cameras: the stacks
    # are made again there
    import pickle

    back = pickle.loads(pickle.dumps(track))
    assert "_stacked" not in back.__dict__ and st["inverses"].tobytes() not in pickle.dumps(track)
    assert back.stacked()["inverses"].tobytes() == st["inverses"].tobytes()

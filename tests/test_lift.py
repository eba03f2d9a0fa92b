"""Depth lifting: first active voxel along the ray, depth images, explicit depth, fallbacks."""

from __future__ import annotations

import numpy as np
import pytest

from vdbflow import StrokeError
from vdbflow.core.camera import Camera
from vdbflow.core.grid import SparseGrid
from vdbflow.draw.lift import ActiveSet, InAirWarning, Lift, first_active_hit, lift_strokes
from vdbflow.core.strokes import Stroke2D, StrokeStyle
from vdbflow.core.transform import Transform


def cube_grid(half=1, voxel=0.5, translation=(0, 0, 0)):
    r = np.arange(-half, half + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    vel = np.zeros((len(ijk), 3), np.float32)
    return SparseGrid.from_coords(ijk, vel, transform=Transform.uniform(voxel, translation), name="vel")


def test_hits_the_face_of_a_cube():
    g = cube_grid()  # active cubes cover world [-0.75, 0.75]^3
    cam = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=20)
    px = np.array([[50.0, 50.0], [60.0, 45.0], [0.5, 0.5]])
    o, d, dpu = cam.pixel_rays(px, 100, 100)
    t, hit = first_active_hit(g, o, d)
    assert hit.tolist() == [True, True, False]
    p = o[:2] + d[:2] * t[:2, None]
    np.testing.assert_allclose(p[:, 2], 0.75, atol=1e-12)  # on the front face
    np.testing.assert_allclose((t * dpu)[:2], 9.25, atol=1e-12)  # depth along the axis


def test_dda_agrees_with_dense_marching(rng):
    ijk = rng.integers(-12, 12, (300, 3))
    g = SparseGrid.from_coords(ijk, np.ones(300, np.float32), transform=Transform.uniform(0.3, (0.1, -0.2, 0.05)))
    act = ActiveSet(g)
    o = rng.uniform(-8, 8, (200, 3))
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    t, hit = first_active_hit(act, o, d, t_max=20)
    ts = np.arange(0, 20, 0.002)
    for i in range(200):
        q = g.transform.world_to_index(o[i] + ts[:, None] * d[i])
        inside = act.contains(np.floor(q + 0.5).astype(np.int64))
        if inside.any():
            first = ts[np.argmax(inside)]
            assert hit[i] and first - 0.002 - 1e-9 <= t[i] <= first + 1e-9
        else:
            assert not hit[i] or t[i] > 20 - 0.05


def test_active_tiles_are_hit():
    g = SparseGrid(
        name="t",
        transform=Transform.uniform(1.0),
        value_type="float",
        leaf_origins=np.zeros((0, 3)),
        leaf_values=np.zeros((0, 8, 8, 8)),
        leaf_masks=np.zeros((0, 8, 8, 8), bool),
        tile_origins=[[8, 8, 8]],
        tile_sizes=[8],
        tile_values=[1.0],
    )
    t, hit = first_active_hit(g, [[10.0, 10.0, -5.0]], [[0.0, 0.0, 1.0]])
    assert hit[0] and t[0] == pytest.approx(12.5)


def stroke(px, **kw):
    return Stroke2D(np.asarray(px, float), canvas=(100, 100), style=StrokeStyle(), **kw)


CAM = Camera.look_at((0, 0, 10), (0, 0, 0), focal_length=50, horizontal_aperture=20, vertical_aperture=20)


def test_lift_onto_field_with_nearest_fallback():
    g = cube_grid()
    # three points on the cube, one far outside it: it takes its nearest hit neighbour's depth
    s = stroke([[50, 50], [55, 50], [60, 50], [2, 50]], name="a")
    (lifted,) = lift_strokes([s], CAM, field=g)
    _, depth = CAM.world_to_screen(lifted.points)
    np.testing.assert_allclose(depth, 9.25, atol=1e-12)
    # projection is preserved: the curve projects onto the 2D curve
    u = np.linspace(0, 1, 33)
    px, _ = CAM.world_to_pixel(lifted.evaluate(u), 100, 100)
    np.testing.assert_allclose(px, s.evaluate(u), atol=1e-9)


def test_projection_preserved_with_varying_depth():
    s = stroke([[10, 10], [40, 80], [70, 20], [90, 60]], name="v")
    depth = np.tile(np.linspace(4, 9, 100)[None, :], (100, 1))  # depth varies with x
    (lifted,) = lift_strokes([s], CAM, depth=depth)
    _, z = CAM.world_to_screen(lifted.points)
    assert np.ptp(z) > 2
    u = np.linspace(0, 1, 57)
    px, _ = CAM.world_to_pixel(lifted.evaluate(u), 100, 100)
    np.testing.assert_allclose(px, s.evaluate(u), atol=1e-9)
    (plain,) = lift_strokes([s], CAM, depth=depth, preserve_projection=False)
    px2, _ = CAM.world_to_pixel(plain.evaluate(u), 100, 100)
    assert np.abs(px2 - s.evaluate(u)).max() > 0.1  # without the weights it would drift


def test_explicit_and_fallback_depth():
    g = cube_grid()
    a = stroke([[1, 1], [2, 2], [3, 3], [4, 4]], name="explicit", depth=20)
    b = stroke([[1, 1], [2, 2], [3, 3], [4, 4]], name="miss")
    la, lb = lift_strokes([a, b], CAM, field=g, fallback_depth={"miss": 15})
    np.testing.assert_allclose(CAM.world_to_screen(la.points)[1], 20)
    np.testing.assert_allclose(CAM.world_to_screen(lb.points)[1], 15)
    with pytest.raises(StrokeError, match="'miss': no control point got a depth from the motion field"):
        lift_strokes([b], CAM, field=g, in_air="refuse")
    with pytest.raises(StrokeError, match="no field, depth image or explicit depth"):
        lift_strokes([b], CAM)


def test_a_stroke_wholly_in_the_air_takes_the_depth_of_the_characters_nearest_part_on_screen():
    g = cube_grid()  # on screen about pixels 30..70 of 100, its front face at depth 9.25
    on = stroke([[45, 50], [50, 52], [55, 50], [60, 52]], name="on")
    speed = stroke([[80, 50], [84, 50], [88, 50], [92, 50]], name="speed")  # beside the cube, in the air
    with pytest.warns(InAirWarning) as rec:
        la, lb = lift_strokes([on, speed], CAM, field=g, source="key.svg")
    assert len(rec) == 1
    msg = str(rec[0].message)
    assert msg.startswith("key.svg: stroke 'speed' is wholly in the air") and "placed at depth 9.25" in msg
    # the nearest voxel's centre on screen is on the cube's right column: the ray through it enters the
    # front face, the surface a viewer sees there
    np.testing.assert_allclose(CAM.world_to_screen(lb.points)[1], 9.25, atol=1e-9)
    u = np.linspace(0, 1, 21)  # a constant depth: the drawing is kept
    np.testing.assert_allclose(CAM.world_to_pixel(lb.evaluate(u), 100, 100)[0], speed.evaluate(u), atol=1e-9)
    # every stroke that got a depth is what the refusing lift (the old one) gives, bit for bit
    (ref,) = lift_strokes([on], CAM, field=g, in_air="refuse")
    np.testing.assert_array_equal(la.points, ref.points)
    np.testing.assert_array_equal(la.weights, ref.weights)
    # a fallback depth, where given, wins, without a warning
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (fb,) = lift_strokes([speed], CAM, field=g, fallback_depth=15.0)
    np.testing.assert_allclose(CAM.world_to_screen(fb.points)[1], 15.0)
    # the nearer the character, the nearer the stroke: the cube moved back, the line follows it
    far = cube_grid(translation=(0, 0, -4))
    with pytest.warns(InAirWarning, match="placed at depth 13.25"):
        (lf,) = lift_strokes([speed], CAM, field=far)
    np.testing.assert_allclose(CAM.world_to_screen(lf.points)[1], 13.25, atol=1e-9)


def test_the_in_air_depth_does_not_depend_on_the_leaves_order_or_tiles():
    """A grid with an active tile and its leaves in one order, and the same voxels as leaves in another
    (a history index's grid): one list of voxels (ActiveSet.voxels), one lift of an in-air stroke."""
    g = cube_grid()  # on screen about pixels 30..70 of 100; the tile behind it, lower left
    tiled = SparseGrid(
        name="vel",
        transform=g.transform,
        value_type="vec3s",
        leaf_origins=g.leaf_origins,
        leaf_values=g.leaf_values,
        leaf_masks=g.leaf_masks,
        tile_origins=[[-8, -8, -16]],
        tile_sizes=[8],
        tile_values=[[0.0, 0.0, 0.0]],
    )
    ex = tiled.expand_tiles()
    flipped = SparseGrid(
        name="vel",
        transform=g.transform,
        value_type="vec3s",
        leaf_origins=ex.leaf_origins[::-1],
        leaf_values=ex.leaf_values[::-1],
        leaf_masks=ex.leaf_masks[::-1],
    )
    a, b = ActiveSet(tiled), ActiveSet(flipped)
    assert not np.array_equal(tiled.coords(), flipped.coords())  # the grids list them in other orders
    va = a.voxels()
    assert np.array_equal(va, b.voxels())
    assert len(va) == len(np.unique(va, axis=0)) == 3**3 + 8**3  # the cube's and the tile's, once each
    assert np.array_equal(va, np.unique(va, axis=0))  # sorted by i, then j, then k
    speed = stroke([[80, 50], [84, 50], [88, 50], [92, 50]], name="speed")
    got = []
    for act in (a, b):
        with pytest.warns(InAirWarning):
            (lifted,) = lift_strokes([speed], CAM, field=act)
        got.append(lifted.points)
    np.testing.assert_array_equal(got[0], got[1])


def test_in_air_strokes_over_a_depth_image_and_with_a_depth_hint():
    z = np.full((100, 100), np.inf, np.float32)
    z[:, :50] = 6.0
    speed = stroke([[80, 50], [84, 50], [88, 50], [92, 50]], name="speed")
    with pytest.warns(InAirWarning, match="from the depth image.*placed at depth 6"):
        (lz,) = lift_strokes([speed], CAM, depth=z)
    np.testing.assert_allclose(CAM.world_to_screen(lz.points)[1], 6.0)
    # a depth hint that no run of the field meets: the hint itself is the artist's depth
    with pytest.warns(InAirWarning, match="placed at depth 12, its depth hint"):
        (lh,) = lift_strokes([speed.replace(depth_hint=12.0)], CAM, field=cube_grid())
    np.testing.assert_allclose(CAM.world_to_screen(lh.points)[1], 12.0)


def test_unusable_in_air_strokes_are_refused():
    g = cube_grid()
    off = stroke([[120, 50], [130, 50], [140, 50], [150, 50]], name="off")
    with pytest.raises(StrokeError, match="key.svg: stroke 'off' lies wholly off the 100x100 canvas"):
        lift_strokes([off], CAM, field=g, source="key.svg")
    # nothing of the field in front of the camera: nothing to place the stroke beside
    behind = cube_grid(translation=(0, 0, 20))
    with pytest.raises(StrokeError, match="'speed'.*nothing of it is on screen"):
        lift_strokes([stroke([[80, 50], [84, 50], [88, 50], [92, 50]], name="speed")], CAM, field=behind)
    with pytest.raises(StrokeError, match="in_air must be one of nearest, refuse"):
        lift_strokes([off], CAM, field=g, in_air="guess")
    with pytest.raises(StrokeError, match="in_air must be one of nearest, refuse"):
        Lift(in_air="guess")
    with pytest.raises(StrokeError, match="control points must be finite"):
        stroke([[80, 50], [np.nan, 50], [88, 50], [92, 50]], name="nan")


def test_depth_exr(tmp_path):
    from vdbflow.adapters.oiio import read_depth_exr, write_image

    z = np.full((50, 50), 6.0, np.float32)
    z[:, 25:] = np.inf  # background
    write_image(tmp_path / "z.exr", z[..., None], channels=("Z",))
    s = stroke([[10, 10], [20, 50], [30, 50], [90, 90]], name="z")
    (lifted,) = lift_strokes([s], CAM, depth=read_depth_exr(tmp_path / "z.exr"))
    np.testing.assert_allclose(CAM.world_to_screen(lifted.points)[1], 6.0)
    with pytest.raises(StrokeError, match="z.exr: lift_strokes takes a depth image as an array"):
        lift_strokes([s], CAM, depth=tmp_path / "z.exr")


def test_lines_drawn_on_the_bird_lie_on_it():
    from scipy.spatial import cKDTree

    from vdbflow.app import scenes

    pts = scenes.bird_points(1)
    xf = Transform.uniform(0.5)
    ijk = np.unique(np.floor(xf.world_to_index(pts) + 0.5).astype(np.int64), axis=0)
    # a one-voxel halo, as the exporter's dilation would give
    off = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)])
    ijk = np.unique((ijk[:, None, :] + off[None]).reshape(-1, 3), axis=0)
    g = SparseGrid.from_coords(ijk, np.zeros((len(ijk), 3), np.float32), transform=xf, name="vel")
    cam = Camera(
        scenes.camera_matrix(1),
        focal_length=35,
        horizontal_aperture=36,
        vertical_aperture=20.25,
        clipping_range=(1, 2000),
    )
    px, _ = cam.world_to_pixel(pts, 960, 540)
    centre = px.mean(axis=0)
    s = Stroke2D(centre + np.array([[-20, 0], [-10, 2], [0, 0], [10, -2.0]]), canvas=(960, 540), name="on-body")
    (lifted,) = lift_strokes([s], cam, field=g)
    d, _ = cKDTree(pts).query(lifted.points)
    assert d.max() < 2.0  # on the surface's halo, not somewhere along the ray
    _, z = cam.world_to_screen(lifted.points)
    assert np.all(z < 60)  # in front of the bird's centre line


def test_inset_moves_into_the_field_but_not_through_it():
    g = cube_grid(half=1)  # 3 voxels thick: world z in [-0.75, 0.75]
    s = stroke([[50, 50], [51, 50], [52, 50], [53, 50]], name="a")
    (a,) = lift_strokes([s], CAM, field=g, inset=0.5)
    np.testing.assert_allclose(CAM.world_to_screen(a.points)[1], 9.25 + 0.5, atol=1e-4)  # along near-axis rays
    (b,) = lift_strokes([s], CAM, field=g, inset=5.0)  # would leave the back face at 10.75
    z = CAM.world_to_screen(b.points)[1]
    assert np.all(z <= 10.75) and np.all(z >= 10.5)


def test_active_entries_find_every_run(rng):
    from vdbflow.draw.lift import active_entries, first_transition

    # three slabs along z: [-10,-8], [0,1], [6,6] (index), voxel 1, at x,y in -3..3
    zs = [*range(-10, -7), 0, 1, 6]
    r = np.arange(-3, 4)
    ijk = np.stack(np.meshgrid(r, r, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    g = SparseGrid.from_coords(ijk, np.zeros(len(ijk), np.float32), transform=Transform.uniform(1.0))
    o = np.array([[0.0, 0.0, 20.0], [0.2, -0.3, 20.0], [50.0, 0.0, 20.0]])
    d = np.tile([0.0, 0.0, -1.0], (3, 1))
    e = active_entries(g, o, d)
    np.testing.assert_allclose(e[0, :3], [20 - 6.5, 20 - 1.5, 20 + 7.5])
    np.testing.assert_allclose(e[1, :3], e[0, :3])
    assert np.all(np.isnan(e[2]))
    # leaving a run: the first inactive voxel after entering the middle slab
    x, hit = first_transition(g, o[:1], d[:1], t_min=18.5, active=False)
    assert hit[0] and x[0] == pytest.approx(20.5)
    x, hit = first_transition(g, o[:1], d[:1], t_min=0.0, active=False)  # starts outside the box
    assert x[0] == 0.0


def test_depth_hint_picks_the_nearest_run():
    zs = [4, 5, -8, -7]  # a near part and a far part along the view axis
    r = np.arange(-2, 3)
    ijk = np.stack(np.meshgrid(r, r, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    g = SparseGrid.from_coords(ijk, np.zeros((len(ijk), 3), np.float32), transform=Transform.uniform(0.5))
    s = stroke([[50, 50], [50.5, 50], [51, 50], [51.5, 50]], name="far-wing", depth_hint=14.0)
    (far,) = lift_strokes([s], CAM, field=g)
    (near,) = lift_strokes([s.replace(depth_hint=None)], CAM, field=g)
    np.testing.assert_allclose(CAM.world_to_screen(near.points)[1], 10 - 2.75, atol=1e-3)
    np.testing.assert_allclose(CAM.world_to_screen(far.points)[1], 10 + 3.25, atol=1e-3)
    # a hint far from every run lifts nothing (here: the stroke falls back to its fallback depth)
    (none,) = lift_strokes([s.replace(depth_hint=30.0)], CAM, field=g, fallback_depth=30.0)
    np.testing.assert_allclose(CAM.world_to_screen(none.points)[1], 30.0)


def test_points_outside_the_carrying_field_snap_onto_it_along_their_rays():
    # the field the points are carried through: a cube at depth 9.25..10.75 in front of the camera
    g = cube_grid()
    s = stroke([[50, 50], [55, 50], [60, 50], [2, 50]], name="s", depth=8.5)
    (plain,) = lift_strokes([s], CAM, support=g, snap=0.0)
    np.testing.assert_allclose(CAM.world_to_screen(plain.points)[1], 8.5)
    (snapped,) = lift_strokes([s], CAM, support=g)
    _, z = CAM.world_to_screen(snapped.points)
    # the three points over the cube moved onto it (8.5 is within 20 % of 9.25); the fourth has nothing near
    assert np.all((z[:3] >= 9.25 - 1e-9) & (z[:3] <= 9.25 + 0.25 + 1e-9)), z
    assert z[3] == pytest.approx(8.5)
    q = np.floor(g.transform.world_to_index(snapped.points[:3]) + 0.5).astype(np.int64)
    assert ActiveSet(g).contains(q).all()
    # the drawing does not change: the lifted curve still projects onto the 2D one
    u = np.linspace(0, 1, 41)
    px, _ = CAM.world_to_pixel(snapped.evaluate(u), 100, 100)
    np.testing.assert_allclose(px, s.evaluate(u), atol=1e-9)
    # behind the cube, a point comes forward onto its back face; too far away, it stays
    (back,) = lift_strokes([stroke([[50, 50], [51, 50], [52, 50], [53, 50]], name="b", depth=11.5)], CAM, support=g)
    assert CAM.world_to_screen(back.points)[1] == pytest.approx([10.5] * 4, abs=0.26)
    (far,) = lift_strokes([stroke([[50, 50], [51, 50], [52, 50], [53, 50]], name="f", depth=6.0)], CAM, support=g)
    np.testing.assert_allclose(CAM.world_to_screen(far.points)[1], 6.0)


def test_snapping_with_an_inset_goes_into_the_field_the_way_it_came():
    from vdbflow.draw.lift import snap_onto_field

    g = cube_grid(half=3)  # covers world [-1.75, 1.75]^3: depth 8.25..11.75 from the camera at z=10
    o = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 10.0], [0.0, 0.0, 10.0]])
    d = np.array([[0.0, 0.0, -1.0]] * 3)
    t, moved = snap_onto_field(g, o, d, [7.5, 12.5, 10.0], inset=1.0)
    assert moved.tolist() == [True, True, False]  # the third is inside already
    # in front: the first active voxel (at most half a voxel past its face), then 1 unit further in
    assert 8.25 + 1.0 - 1e-9 <= t[0] <= 8.25 + 0.25 + 1.0 + 1e-9
    assert 11.75 - 0.25 - 1.0 - 1e-9 <= t[1] <= 11.75 - 1.0 + 1e-9  # behind: from the back face, 1 toward the camera
    assert t[2] == 10.0


def test_lift_group_checks_its_numbers():
    import dataclasses

    from vdbflow.draw.lift import SNAP_TOLERANCE, Lift

    lift = Lift(inset_voxels=1)
    assert lift.inset_voxels == 1.0 and lift.snap == SNAP_TOLERANCE and lift.perspective_widths is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        lift.snap = 0.0
    for bad, match in ((dict(inset_voxels=-1), "inset_voxels must be a number >= 0"), (dict(snap="x"), "snap must")):
        with pytest.raises(StrokeError, match=match):
            Lift(**bad)

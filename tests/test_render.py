"""Rendering: depth order per stroke and per segment, pixel statistics, sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vdbflow import RenderError
from vdbflow.core.camera import Camera
from vdbflow.draw.render import display_list, rasterize, render_frame, sample_stroke, srgb_to_linear, strokes_over_time
from vdbflow.core.strokes import Stroke, StrokeStyle, circle_nurbs

W, H = 200, 100
CAM = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=18)
RED = StrokeStyle(color=(1, 0, 0), width=6, canvas_width=W)
BLUE = StrokeStyle(color=(0, 0, 1), width=6, canvas_width=W)


def line(px0, px1, z0, z1, style, name):
    pts = CAM.pixel_to_world([px0, px1], [z0, z1], W, H)
    return Stroke(pts, degree=1, style=style, name=name)


def test_nearer_stroke_is_on_top_whatever_the_list_order():
    near = line((20, 50), (180, 50), 15, 15, RED, "near")
    far = line((100, 10), (100, 90), 25, 25, BLUE, "far")
    for order in ([near, far], [far, near]):
        img, items = render_frame(order, CAM, W, H)
        assert [it.name for it in items] == ["far", "near"]
        np.testing.assert_allclose(img[50, 100], [1, 0, 0, 1], atol=1e-6)  # crossing: red
        np.testing.assert_allclose(img[20, 100], [0, 0, 1, 1], atol=1e-6)  # blue alone
        np.testing.assert_allclose(img[50, 60], [1, 0, 0, 1], atol=1e-6)


def test_per_segment_order_for_a_stroke_through_another_depth():
    # the red line runs from depth 10 (left) to 30 (right); two blue lines at depth 20
    slanted = line((10, 50), (190, 50), 10, 30, RED, "slanted")
    left = line((50, 10), (50, 90), 20, 20, BLUE, "left")
    right = line((150, 10), (150, 90), 20, 20, BLUE, "right")
    img, items = render_frame([slanted, left, right], CAM, W, H, per_span=64, segment_samples=4)
    np.testing.assert_allclose(img[50, 50, :3], [1, 0, 0], atol=1e-6)  # red in front on the left
    np.testing.assert_allclose(img[50, 150, :3], [0, 0, 1], atol=1e-6)  # red behind on the right
    # the red stroke is split into a far run and a near run around the blue ones
    names = [it.name for it in items]
    assert names.count("slanted") >= 2 and names[0] == "slanted" and names[-1] == "slanted"


def test_pixel_statistics_of_a_filled_circle():
    pts, w, knots = circle_nurbs((0, 0), 3.0)
    pts3 = np.c_[pts, np.zeros(len(pts))]
    st = StrokeStyle(color=(0, 0, 0), opacity=0.0, width=0, fill=(0.2, 0.6, 1.0), fill_opacity=0.5)
    s = Stroke(pts3, weights=w, knots=knots, closed=True, style=st, name="disc")
    img, _ = render_frame([s], CAM, W, H, tolerance=0.05)
    # radius in pixels: 3 units at depth 20, 36/50 window -> 14.4 units over 200 px
    r_px = 3.0 / (20 * 36 / 50) * W
    alpha = img[..., 3]
    assert alpha.sum() == pytest.approx(0.5 * math.pi * r_px**2, rel=0.01)  # coverage
    np.testing.assert_allclose(img[50, 100], [0.1, 0.3, 0.5, 0.5], atol=1e-6)  # premultiplied colour
    assert alpha.max() == pytest.approx(0.5, abs=1e-6) and alpha[0, 0] == 0
    edge = (alpha > 0.01) & (alpha < 0.49)
    assert edge.sum() > 2 * math.pi * r_px * 0.5  # anti-aliased rim
    # colour is uniform wherever the shape fully covers
    full = alpha > 0.5 - 1e-6
    np.testing.assert_allclose(
        img[full][:, :3] / img[full][:, 3:], np.tile([0.2, 0.6, 1.0], (full.sum(), 1)), atol=1e-5
    )


def test_stroke_width_and_semi_transparent_pieces_blend_once():
    st = StrokeStyle(color=(0, 1, 0), opacity=0.5, width=4, canvas_width=W)
    s = line((20, 50), (180, 50), 20, 20, st, "g")
    img, items = render_frame([s], CAM, W, H, per_span=64, segment_samples=2)
    assert len(items) == 1  # all pieces merged into one draw
    col = img[:, 100, 3]
    assert col.sum() == pytest.approx(0.5 * 4, rel=0.02)
    assert img[..., 3].max() == pytest.approx(0.5, abs=1e-6)  # no double blending at joins
    # at twice the resolution the width doubles
    img2, _ = render_frame([s], CAM, 2 * W, 2 * H)
    assert img2[:, 200, 3].sum() == pytest.approx(0.5 * 8, rel=0.02)


def test_adaptive_sampling_meets_tolerance():
    pts, w, knots = circle_nurbs((0, 0), 5.0)
    s = Stroke(np.c_[pts, np.zeros(len(pts))], weights=w, knots=knots, closed=True)
    u, px, _ = sample_stroke(s, CAM, W, H, tolerance=0.01)
    um = 0.5 * (u[:-1] + u[1:])
    pm, _ = CAM.world_to_pixel(s.evaluate(um), W, H)
    assert np.linalg.norm(pm - 0.5 * (px[:-1] + px[1:]), axis=1).max() <= 0.01
    u2, _, _ = sample_stroke(s, CAM, W, H, tolerance=1.0)
    assert len(u2) < len(u)


def test_points_behind_the_camera_are_dropped():
    s = Stroke(np.array([[0, 0, 0.0], [0, 0, 40.0]]), degree=1, style=RED)
    items = display_list([s], CAM, W, H, per_span=100)
    assert items and all(np.all(np.isfinite(p)) for it in items for p in it.polylines)


def test_plate_and_linear_exr_conversion():
    plate = np.full((H, W, 3), 0.25, np.float32)
    img = rasterize([], W, H, plate=plate)
    np.testing.assert_allclose(img, np.broadcast_to([0.25, 0.25, 0.25, 1.0], img.shape))
    lin = srgb_to_linear(np.array([[[0.5, 0.5, 0.5, 0.5]]], np.float32))
    np.testing.assert_allclose(lin[0, 0], [1.0 * 0.5, 0.5, 0.5, 0.5], atol=1e-6)  # sRGB 1.0 -> 1.0
    with pytest.raises(RenderError, match="plate"):
        rasterize([], W, H, plate=np.zeros((3, 3, 3)))


def test_strokes_over_time():
    a = line((20, 50), (180, 50), 20, 20, RED, "a")
    b = line((100, 10), (100, 90), 20, 20, BLUE, "b")
    xyz = np.stack([np.concatenate([a.points, b.points]) + [0, t, 0] for t in range(3)])
    frames = strokes_over_time([a, b], xyz)
    assert len(frames) == 3 and frames[2][1].name == "b"
    np.testing.assert_allclose(frames[2][1].points, b.points + [0, 2, 0])
    with pytest.raises(RenderError, match="expected"):
        strokes_over_time([a], xyz)


def test_occluder_hides_what_is_behind_the_field():
    from vdbflow.core.grid import SparseGrid
    from vdbflow.core.transform import Transform

    # a slab of active voxels around z = 0, covering the middle of the image (x in -1..1)
    r = np.arange(-4, 5)
    ijk = np.stack(np.meshgrid(r, np.arange(-20, 21), [-1, 0, 1], indexing="ij"), axis=-1).reshape(-1, 3)
    field = SparseGrid.from_coords(ijk, np.zeros((len(ijk), 3), np.float32), transform=Transform.uniform(0.25))
    behind = Stroke(np.array([[-5.0, 0.5, -3], [5.0, 0.5, -3]]), degree=1, style=RED, name="behind")
    front = Stroke(np.array([[-5.0, -0.5, 3], [5.0, -0.5, 3]]), degree=1, style=BLUE, name="front")
    on = Stroke(np.array([[-0.8, 0.0, 0.375], [0.8, 0.0, 0.375]]), degree=1, style=RED, name="on")  # on its face
    img, items = render_frame([behind, front, on], CAM, W, H, per_span=200, occluder=field)
    hx = W / 2  # image centre column
    ph, _ = CAM.world_to_pixel([[0, 0.5, -3]], W, H)
    pf, _ = CAM.world_to_pixel([[0, -0.5, 3]], W, H)
    row_b, row_f = int(ph[0, 1]), int(pf[0, 1])
    assert img[row_b, int(hx), 3] == 0  # hidden behind the slab
    assert img[row_b, 50, 3] > 0.9  # visible beside it
    assert img[row_f, int(hx), 3] > 0.9  # the stroke in front stays whole
    assert img[H // 2, int(hx), 3] > 0.9  # a line drawn on the field is not hidden by it
    names = [it.name for it in items]
    assert names.count("behind") == 1 and len(next(it for it in items if it.name == "behind").polylines) == 2


def _haloed_box(k: int = 3):
    """``(core, grown, field)``: a box of voxels (index space), the box grown by ``k`` 6-neighbour
    shells, and the grown box as an export writes it (0.25 units; ``vdbflow_dilation`` = ``k``)."""
    from vdbflow.core.grid import SparseGrid
    from vdbflow.core.transform import Transform

    core = np.stack(np.meshgrid(np.arange(-5, 13), np.arange(-9, 10), np.arange(-1, 2), indexing="ij"), axis=-1)
    core = core.reshape(-1, 3)
    lo, hi = core.min(axis=0), core.max(axis=0)
    span = np.stack(np.meshgrid(*(np.arange(a - k, b + k + 1) for a, b in zip(lo, hi)), indexing="ij"), axis=-1)
    span = span.reshape(-1, 3)
    out = np.maximum(lo - span, 0) + np.maximum(span - hi, 0)  # 6-neighbour (Manhattan) distance to the box
    grown = span[out.sum(axis=1) <= k]
    vals = np.zeros((len(grown), 3), np.float32)
    return (
        core,
        grown,
        SparseGrid.from_coords(grown, vals, transform=Transform.uniform(0.25), metadata={"vdbflow_dilation": k}),
    )


def test_the_export_s_halo_hides_nothing():
    """An exported grid's halo (``vdbflow_dilation`` 6-neighbour shells) is air: occlusion tests the
    character's voxels, the active set eroded as many times -- a box comes back exactly, across leaves."""
    from vdbflow.core.grid import SparseGrid
    from vdbflow.draw.lift import ActiveSet, occluded, occluding_voxels

    core, grown, field = _haloed_box()
    tr, vals, hi = field.transform, np.zeros((len(grown), 3), np.float32), core.max(axis=0)
    kept = occluding_voxels(field)
    assert kept.contains(core).all() and kept._masks.sum() == len(core)  # exactly the box
    # a point in the air beside the box (in its halo), at the box's depth: hidden by the halo before
    side = tr.index_to_world(np.array([[hi[0] + 2.0, 0.0, 0.0]]))
    assert occluded(ActiveSet(field), CAM, side, margin_voxels=0.5)[0]
    assert not occluded(field, CAM, side, margin_voxels=0.5)[0]
    behind = tr.index_to_world(np.array([[4.0, 0.0, -12.0]]))  # behind the box itself: still hidden
    assert occluded(field, CAM, behind, margin_voxels=0.5)[0]
    plain = SparseGrid.from_coords(grown, vals, transform=tr)  # no record of a halo: used as it is
    assert occluding_voxels(plain)._masks.sum() == len(grown)


def test_the_halo_is_eroded_once_per_grid(monkeypatch):
    """A frame's display lists (its PNG, the preview's thumbnail) and the frames drawn at one substep
    test the same grid: its halo is eroded once while it lives, and what is hidden is unchanged."""
    import gc

    from vdbflow.draw import lift

    calls = []
    eroded = lift._eroded
    monkeypatch.setattr(lift, "_eroded", lambda g, n: calls.append(n) or eroded(g, n))
    _, _, field = _haloed_box()
    behind = Stroke(np.array([[-6.0, 0.3, -3], [8.0, 0.3, -3]]), degree=1, style=RED, name="behind")
    lists = [display_list([behind], CAM, W, H, per_span=100, occluder=field) for _ in range(3)]
    assert calls == [3]  # one erosion for three lists
    assert lift.occluding_voxels(field) is lift.occluding_voxels(field)
    fresh = display_list([behind], CAM, W, H, per_span=100, occluder=lift.ActiveSet(eroded(field, 3)))
    halo = display_list([behind], CAM, W, H, per_span=100, occluder=lift.ActiveSet(field))
    for items in lists:  # as the grid's own erosion hides: the middle of the line behind the box
        assert _lengths(items) == _lengths(fresh) and len(_lengths(items)) == 2
        assert sum(_lengths(items)) > sum(_lengths(halo)) + 10  # (not as its halo would)
    _, _, other = _haloed_box()  # an equal grid that is another object: its own erosion
    display_list([behind], CAM, W, H, per_span=100, occluder=other)
    assert calls == [3, 3]
    n = len(lift._ERODED)
    del field, other
    gc.collect()
    assert len(lift._ERODED) == n - 2  # not kept beyond its grid


def test_perspective_widths():
    st = StrokeStyle(color=(0, 1, 0), width=4, canvas_width=W, width_depth=20)
    near = line((20, 30), (180, 30), 20, 20, st, "at-ref")
    far = line((20, 70), (180, 70), 40, 40, st, "twice-as-far")
    img, items = render_frame([near, far], CAM, W, H)
    assert img[:, 100, 3][:50].sum() == pytest.approx(4, rel=0.03)
    assert img[:, 100, 3][50:].sum() == pytest.approx(2, rel=0.03)
    # a stroke receding in depth is cut into runs of (nearly) equal width
    slant = line((20, 50), (180, 50), 10, 40, st, "slant")
    items = display_list([slant], CAM, W, H, per_span=64, segment_samples=4)
    widths = [it.width_px for it in items]
    assert len(items) > 3 and widths == sorted(widths) and widths[0] < 2.2 and widths[-1] > 7


def _slab_with_gap(gap: int):
    """Active voxels (0.25 units) around z = 0 over x in -6..6, but for a gap of ``gap`` voxel columns at x = 0."""
    from vdbflow.core.grid import SparseGrid
    from vdbflow.core.transform import Transform

    xs = [i for i in range(-24, 25) if not (0 <= i < gap)]
    ijk = np.stack(np.meshgrid(xs, np.arange(-20, 21), [-1, 0, 1], indexing="ij"), axis=-1).reshape(-1, 3)
    return SparseGrid.from_coords(ijk, np.zeros((len(ijk), 3), np.float32), transform=Transform.uniform(0.25))


def _lengths(items):
    return [float(np.sum(np.hypot(*np.diff(p, axis=0).T))) for it in items for p in it.polylines]


def test_specks_beside_hidden_parts_are_dropped():
    # a line behind the slab shows only through its gap: a piece shorter than twice the stroke width
    # (6 px) is a speck the voxels cannot decide, and is not drawn; a longer one is
    behind = Stroke(np.array([[-5.0, 0.5, -3], [5.0, 0.5, -3]]), degree=1, style=RED, name="behind")
    short = long = 0
    for gap in range(1, 9):
        field = _slab_with_gap(gap)
        every = _lengths(display_list([behind], CAM, W, H, per_span=200, occluder=field, speck_widths=0))
        assert len(every) == 1  # the piece in the gap, kept when asked to keep every piece
        drawn = _lengths(display_list([behind], CAM, W, H, per_span=200, occluder=field))
        if every[0] < 2 * 6:
            assert drawn == []
            short += 1
        else:
            assert drawn == every
            long += 1
        wider = _lengths(display_list([behind], CAM, W, H, per_span=200, occluder=field, speck_widths=8))
        assert wider == ([] if every[0] < 8 * 6 else every)
    assert short >= 2 and long >= 2  # both cases met
    # a short stroke that nothing hides is drawn, occluder or not
    dot = line((20, 20), (24, 20), 15, 15, RED, "dot")
    for occ in (None, _slab_with_gap(4)):
        assert len(_lengths(display_list([dot], CAM, W, H, per_span=50, occluder=occ))) == 1


# -- width and opacity along a stroke (StrokeStyle.profile) ---------------------------------------


def _uniform_scene():
    """The scene of ``tests/data/render_uniform_styles.npz``: uniform styles only (an opaque stroke
    across depths, a semi-transparent one, one with perspective widths, a filled disc), 120 x 60."""
    w, h = 120, 60
    cam = Camera.look_at((0, 0, 20), (0, 0, 0), focal_length=50, horizontal_aperture=36, vertical_aperture=18)

    def curve(pxs, zs, style, name):
        return Stroke(cam.pixel_to_world(pxs, zs, w, h), degree=2, style=style, name=name)

    out = [
        curve(
            [(10, 50), (60, 5), (110, 45)], [15, 20, 25], StrokeStyle(color=(1, 0, 0), width=5, canvas_width=w), "arc"
        ),
        curve(
            [(5, 30), (60, 40), (115, 20)],
            [18, 18, 18],
            StrokeStyle(color=(0, 0.5, 1), opacity=0.5, width=3, canvas_width=w),
            "half",
        ),
        curve(
            [(10, 10), (60, 20), (110, 8)],
            [10, 20, 30],
            StrokeStyle(color=(0, 1, 0), width=4, canvas_width=w, width_depth=20.0),
            "persp",
        ),
    ]
    pts, wts, knots = circle_nurbs((0, 0), 1.5)
    disc = StrokeStyle(color=(0.2, 0.2, 0.2), width=2, fill=(1, 0.8, 0.1), fill_opacity=0.7, canvas_width=w)
    out.append(Stroke(np.c_[pts, np.zeros(len(pts))], weights=wts, knots=knots, closed=True, name="disc", style=disc))
    return out, cam, w, h


def test_uniform_styles_render_bit_for_bit_as_before_profiles():
    from pathlib import Path

    import skia

    # the reference was rendered by the code before StrokeStyle.profile existed (the same scene), with
    # the skia-python it names: bit for bit with that one; another release may anti-alias a little
    # differently, so there within 1/255
    ref = np.load(Path(__file__).parent / "data" / "render_uniform_styles.npz")
    strokes, cam, w, h = _uniform_scene()
    img, items = render_frame(strokes, cam, w, h)
    assert all(it.widths is None and it.opacities is None for it in items)
    assert img.dtype == ref["image"].dtype and img.shape == ref["image"].shape
    if str(ref["skia_version"]) == str(skia.__version__):
        assert np.array_equal(img, ref["image"])
    else:
        assert np.abs(img - ref["image"]).max() <= 1 / 255


def _tapered(profile, width=10.0, opacity=1.0):
    st = StrokeStyle(color=(0, 1, 0), opacity=opacity, width=width, canvas_width=W, profile=profile)
    return line((20, 50), (180, 50), 20, 20, st, "t")


def test_width_and_opacity_follow_the_profile_along_the_stroke():
    # width 10 -> 2 px and opacity 1 -> 0.25 from the start (u = 0) to the end (u = 1) of a straight line
    s = _tapered([(0.0, 1.0, 1.0), (1.0, 0.2, 0.25)])
    img, items = render_frame([s], CAM, W, H, per_span=64, segment_samples=4)
    assert len(items) == 1 and items[0].widths is not None  # pieces of every width merged: one draw
    a = img[..., 3]
    for x in (40, 60, 100, 140, 160):
        u = (x - 20) / 160
        col = a[:, x]
        assert col.max() == pytest.approx(1 - 0.75 * u, abs=1 / 255 + 1e-3)  # the opacity there
        assert col.sum() / col.max() == pytest.approx(10 * (1 - 0.8 * u), abs=0.05)  # the width there
    # premultiplied colour: green all along
    cov = a > 0.01
    np.testing.assert_allclose(img[cov][:, 1], img[cov][:, 3], atol=1e-6)
    assert np.all(img[cov][:, [0, 2]] == 0)


def test_a_profile_blends_once_where_its_pieces_overlap():
    # a sharp bend of a semi-transparent, width-varying stroke: discs and trapezoids overlap, one fill
    st = StrokeStyle(color=(1, 0, 0), opacity=0.5, width=12, canvas_width=W, profile=[(0, 1, 1), (1, 0.5, 1)])
    pts = CAM.pixel_to_world([(20, 80), (100, 20), (180, 80)], [20, 20, 20], W, H)
    s = Stroke(pts, degree=1, style=st, name="bend")
    img, _ = render_frame([s], CAM, W, H, per_span=32)
    a = img[..., 3]
    assert a.max() == pytest.approx(0.5, abs=1e-6)  # no double blending
    assert a[50, 60] == pytest.approx(0.5, abs=1e-6) and a[22, 100] == pytest.approx(0.5, abs=1e-6)  # no holes
    # opaque, with opacity varying too: covered all through the bend, never more than opaque
    st2 = StrokeStyle(color=(1, 0, 0), width=12, canvas_width=W, profile=[(0, 1, 1), (1, 0.5, 0.5)])
    img2, _ = render_frame([Stroke(pts, degree=1, style=st2, name="bend")], CAM, W, H, per_span=32)
    assert img2[..., 3].max() <= 1.0 + 1e-6
    assert img2[50, 60, 3] == pytest.approx(0.875, abs=0.02)  # u = 0.25: opacity factor 1 - 0.5 u


def test_a_profile_of_ones_draws_like_the_uniform_stroke():
    flat = _tapered([(0.0, 1.0, 1.0), (1.0, 1.0, 1.0)], width=6, opacity=0.5)
    plain = line((20, 50), (180, 50), 20, 20, StrokeStyle(color=(0, 1, 0), opacity=0.5, width=6, canvas_width=W), "t")
    a, _ = render_frame([flat], CAM, W, H, per_span=64)
    b, _ = render_frame([plain], CAM, W, H, per_span=64)
    # the same coverage (the outline is a union of discs and trapezoids, not skia's stroker: within AA)
    assert np.abs(a[..., 3] - b[..., 3]).max() < 0.06
    assert a[..., 3].sum() == pytest.approx(b[..., 3].sum(), rel=0.01)


def test_profile_widths_scale_with_depth_per_point():
    st = StrokeStyle(color=(0, 0, 1), width=4, canvas_width=W, width_depth=20.0, profile=[(0, 1, 1), (1, 1, 0.5)])
    s = line((20, 50), (180, 50), 10, 40, st, "d")
    items = display_list([s], CAM, W, H, per_span=64)
    ws = np.concatenate([np.asarray(w) for it in items for w in it.widths])
    assert ws.max() == pytest.approx(4 * 20 / 10, rel=0.02) and ws.min() == pytest.approx(4 * 20 / 40, rel=0.02)


# -- colour along a stroke (StrokeStyle.color_profile) --------------------------------------------


def test_colour_follows_the_colour_profile_along_the_stroke():
    # red -> blue from the start (u = 0) to the end (u = 1), opacity 1 -> 0.5, width 8 -> 4
    st = StrokeStyle(
        color=(0.5, 0, 0.5),
        width=8,
        canvas_width=W,
        profile=[(0, 1, 1), (1, 0.5, 0.5)],
        color_profile=[(0, 1, 0, 0), (1, 0, 0, 1)],
    )
    s = line((20, 50), (180, 50), 20, 20, st, "c")
    img, items = render_frame([s], CAM, W, H, per_span=64, segment_samples=4)
    assert len(items) == 1 and items[0].colors is not None
    for x in (30, 60, 100, 140, 170):
        u = (x - 20) / 160
        r, g, b, a = (float(v) for v in img[50, x])
        assert a == pytest.approx(1 - 0.5 * u, abs=2 / 255)
        assert r / a == pytest.approx(1 - u, abs=2 / 255) and b / a == pytest.approx(u, abs=2 / 255)
        assert g == 0
    # no colour outside the outline, and coverage as without colours (the same outline)
    plain = line((20, 50), (180, 50), 20, 20, StrokeStyle(width=8, canvas_width=W, profile=st.profile), "c")
    ref, _ = render_frame([plain], CAM, W, H, per_span=64, segment_samples=4)
    assert np.abs(img[..., 3] - ref[..., 3]).max() <= 2 / 255
    assert np.all(img[..., :3] <= img[..., 3:4] + 1e-6)


def test_a_colour_profile_alone_keeps_the_uniform_width_and_opacity():
    st = StrokeStyle(width=6, opacity=0.5, canvas_width=W, color_profile=[(0, 0, 1, 0), (1, 1, 1, 0)])
    s = line((20, 50), (180, 50), 20, 20, st, "c")
    img, items = render_frame([s], CAM, W, H, per_span=64)
    assert items[0].widths is not None and np.allclose(np.concatenate(items[0].widths), 6)
    a = img[..., 3]
    assert a.max() == pytest.approx(0.5, abs=1 / 255)
    assert img[50, 25, 0] / a[50, 25] < 0.1 and img[50, 175, 0] / a[50, 175] > 0.9
    assert np.all(img[..., 2] == 0)


def _wall_occluder(z_wall, tolerance, x_px=(80, 120)):
    """A z-buffer of a wall at depth ``z_wall`` covering columns ``x_px`` of the frame."""
    from vdbflow.draw.lift import DepthOccluder

    depth = np.full((H, W), np.inf, np.float32)
    depth[:, x_px[0] : x_px[1]] = z_wall
    return DepthOccluder(depth, tolerance)


def test_a_mesh_in_front_hides_a_mesh_behind_does_not():
    """The stage's meshes' z-buffer (a DepthOccluder) hides what lies behind their surface, at the pixel
    where the sample is drawn; nothing of a stroke in front of it; the voxels are not consulted."""
    occ = _wall_occluder(20.0, 0.5)
    behind = line((10, 30), (190, 30), 25, 25, RED, "behind")
    front = line((10, 70), (190, 70), 15, 15, BLUE, "front")
    img, items = render_frame([behind, front], CAM, W, H, per_span=200, occluder=occ)
    assert img[30, 100, 3] == 0 and img[30, 40, 3] > 0.9 and img[30, 160, 3] > 0.9  # hidden behind the wall only
    assert img[70, 100, 3] > 0.9  # in front of it: drawn
    it = next(i for i in items if i.name == "behind")
    assert len(it.polylines) == 2  # cut in two where the wall is
    xs = np.concatenate([p[:, 0] for p in it.polylines])
    assert not np.any((xs > 81) & (xs < 119))
    # the wall's far side of the frame (inf) hides nothing; a wall behind both hides nothing
    img2, _ = render_frame([behind, front], CAM, W, H, per_span=200, occluder=_wall_occluder(30.0, 0.5))
    np.testing.assert_array_equal(img2, render_frame([behind, front], CAM, W, H, per_span=200)[0])


def test_depth_tolerance_keeps_what_lies_just_behind_the_surface():
    from vdbflow import StrokeError
    from vdbflow.draw.lift import DepthOccluder, depth_occluded

    just = line((10, 50), (190, 50), 20.3, 20.3, RED, "just behind")
    for tol, hidden in ((0.5, False), (0.2, True)):
        img, _ = render_frame([just], CAM, W, H, per_span=200, occluder=_wall_occluder(20.0, tol))
        assert (img[50, 100, 3] == 0) == hidden
    # the test itself: depth > surface + tolerance; NaN pixels and pixels off the buffer are not hidden
    occ = _wall_occluder(20.0, 0.5)
    px = np.array([[100.0, 5], [100, 5], [100, 5], [np.nan, 5], [-3, 5], [100, 500]])
    z = np.array([20.4, 20.6, 19.0, 99, 99, 99])
    np.testing.assert_array_equal(depth_occluded(occ, px, z, W, H), [False, True, False, False, False, False])
    # a buffer of another size is scaled onto the canvas
    half = DepthOccluder(occ.depth[::2, ::2], 0.5)
    np.testing.assert_array_equal(depth_occluded(half, px, z, W, H), depth_occluded(occ, px, z, W, H))
    for bad in (-1.0, float("nan")):
        with pytest.raises(StrokeError, match="tolerance"):
            DepthOccluder(occ.depth, bad)
    with pytest.raises(StrokeError, match="shape"):
        DepthOccluder(np.zeros(4), 0.5)


def _with_a_dot(colors: bool):
    """A display item of a red -> blue line and a one-point piece (its samples coincide on screen) at
    (150, 50), green, 8 px wide, opacity 0.75."""
    from vdbflow.draw.render import DrawItem

    st = StrokeStyle(
        width=8, canvas_width=W, profile=[(0, 1, 1), (1, 1, 0.5)], color_profile=[(0, 1, 0, 0), (1, 0, 0, 1)]
    )
    line_px, dot_px = np.array([[20.0, 50.0], [60.0, 50.0], [100.0, 50.0]]), np.array([[150.0, 50.0]] * 3)
    cols = (np.array([[1.0, 0, 0], [0.5, 0, 0.5], [0, 0, 1.0]]), np.array([[0, 1.0, 0]] * 3)) if colors else None
    return DrawItem(
        "stroke", (line_px, dot_px), 20.0, st, "d", 8.0,
        widths=(np.full(3, 8.0), np.full(3, 8.0)),
        opacities=(np.array([1.0, 0.75, 0.5]), np.full(3, 0.75)),
        colors=cols,
    )  # fmt: skip


@pytest.mark.parametrize("colors", [True, False])
def test_a_one_point_piece_beside_a_varying_one_is_drawn_as_a_dot_of_its_width(colors):
    img = rasterize([_with_a_dot(colors)], W, H)
    r, g, b, a = (float(v) for v in img[50, 150])
    assert a == pytest.approx(0.75, abs=2 / 255)  # its own opacity
    if colors:
        assert g / a == pytest.approx(1, abs=2 / 255) and r == b == 0  # its own colour
    cover = img[40:61, 140:161, 3] > 0.5
    assert cover.sum() == pytest.approx(math.pi * 16, rel=0.15)  # a disc of its width (8 px)
    assert img[50, 30, 3] > 0.9 and img[50, 125, 3] == 0  # the line as before, nothing between


def _point_by_point(skia, polys, close):
    ref = skia.Path()
    for p in polys:
        ref.moveTo(float(p[0, 0]), float(p[0, 1]))
        for x, y in p[1:]:
            ref.lineTo(float(x), float(y))
        if close:
            ref.close()
    return ref


@pytest.mark.parametrize("close", [False, True])
def test_polyline_path_is_the_path_of_moveto_and_lineto(close):
    skia = pytest.importorskip("skia")
    from vdbflow.draw.render import polyline_path

    rng = np.random.default_rng(7)
    for lengths in ([1], [2], [880], [5, 1, 3], [1, 1], [3, 1]):
        polys = [rng.normal(size=(n, 2)) * 300 + 0.1 for n in lengths]
        assert polyline_path(skia, polys, close=close) == _point_by_point(skia, polys, close), lengths
    for _ in range(100):
        polys = [rng.normal(size=(n, 2)) * 300 for n in rng.integers(1, 6, size=rng.integers(1, 5))]
        assert polyline_path(skia, polys, close=close) == _point_by_point(skia, polys, close)


def test_polyline_path_point_by_point_where_skia_serializes_otherwise(monkeypatch):
    skia = pytest.importorskip("skia")
    from vdbflow.draw import render

    monkeypatch.setattr(render, "_SERIAL", [False])
    polys = [np.array([[1.0, 2.0], [3.5, 4.0], [6.0, 1.0]]), np.array([[9.0, 9.0], [10.0, 12.0]])]
    for close in (False, True):
        assert render.polyline_path(skia, polys, close=close) == _point_by_point(skia, polys, close)


def _same_items(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.kind, x.name, x.style) == (y.kind, y.name, y.style)
        assert np.float64(x.depth).tobytes() == np.float64(y.depth).tobytes()
        assert np.float64(x.width_px).tobytes() == np.float64(y.width_px).tobytes()
        assert len(x.polylines) == len(y.polylines)
        for p, q in zip(x.polylines, y.polylines):
            np.testing.assert_array_equal(p, q)
        for f in ("widths", "opacities", "colors"):
            u, v = getattr(x, f), getattr(y, f)
            assert (u is None) == (v is None)
            for p, q in zip(u or (), v or ()):
                np.testing.assert_array_equal(p, q)


@pytest.mark.parametrize("seed", range(6))
def test_the_display_list_is_the_piece_by_piece_one_bit_for_bit(seed):
    """display_list's table of pieces gives the items (order, depths, polylines, widths) of the piece by
    piece computation it replaced (tests/_display_list_reference.py), fills, profiles, depth-scaled
    widths, an occluder, points behind the camera and specks included."""
    from _display_list_reference import display_list as reference

    from vdbflow.draw.lift import DepthOccluder

    rng = np.random.default_rng(seed)
    styles = [
        RED,
        StrokeStyle(color=(0, 1, 0), width=4, canvas_width=W, width_depth=20.0),
        StrokeStyle(color=(1, 0, 0), opacity=0.5, width=12, canvas_width=W, profile=[(0, 1, 1), (1, 0.5, 0.7)]),
        StrokeStyle(
            color=(0, 0, 1),
            width=5,
            canvas_width=W,
            profile=[(0, 1, 1), (1, 0.5, 0.5)],
            color_profile=[(0, 1, 0, 0), (1, 0, 0, 1)],
        ),
        StrokeStyle(color=(0, 0, 1), width=3, canvas_width=W, fill=(1, 1, 0), fill_opacity=0.5),
        StrokeStyle(color=(1, 1, 1), width=4, canvas_width=W, width_depth=20.0, profile=[(0, 1, 1), (1, 1, 0.5)]),
    ]
    strokes = []
    for i in range(8):
        n = int(rng.integers(2, 9))
        px = rng.uniform((-20, -20), (W + 20, H + 20), size=(n, 2))
        z = rng.uniform(-5 if i == 0 else 5, 40, size=n)  # the first may pass behind the camera
        pts = CAM.pixel_to_world(px, z, W, H)
        st = styles[i % len(styles)]
        strokes.append(Stroke(pts, degree=min(3, n - 1), style=st, name=f"s{i}", closed=st.fill is not None and n >= 4))
    depth = np.full((H, W), np.inf)
    depth[20:70, 60:140] = rng.uniform(10, 30)  # a wall some strokes pass behind
    for occluder in (None, DepthOccluder(depth, 0.5)):
        for n_seg in (1, 3, 8):
            kw = dict(segment_samples=n_seg, occluder=occluder, per_span=int(rng.integers(4, 20)))
            _same_items(display_list(strokes, CAM, W, H, **kw), reference(strokes, CAM, W, H, **kw))


def test_sample_stroke_s_kept_basis_gives_the_curve_s_own_points():
    """sample_stroke keeps the parameters and basis of a knot vector for the curves that share it (a
    stroke over a clip): their points are each curve's own evaluate, bit for bit."""
    from vdbflow.draw.render import _SAMPLING

    rng = np.random.default_rng(5)
    a = Stroke(rng.uniform(-3, 3, size=(7, 3)), style=RED, name="a")
    b = a.replace(points=rng.uniform(-3, 3, size=(7, 3)), weights=rng.uniform(0.5, 2.0, size=7))
    for s in (a, b, a, b):
        u, px, z = sample_stroke(s, CAM, W, H, per_span=12)
        ref_u = s.sample_params(12)
        ref_px, ref_z = CAM.world_to_pixel(s.evaluate(ref_u), W, H)
        np.testing.assert_array_equal(u, ref_u)
        np.testing.assert_array_equal(z, ref_z)
        np.testing.assert_array_equal(px[np.isfinite(px[:, 0])], ref_px[np.isfinite(px[:, 0])])
    assert (a.knots.tobytes(), a.degree, 7, 12) in _SAMPLING and not u.flags.writeable


def test_samples_evaluated_for_many_frames_at_once_are_each_curve_s_own():
    """evaluate_samples: the strokes of many frames that share a knot vector in a few numpy calls, the
    values of each curve's own evaluate bit for bit; display_list given them draws the same items."""
    from vdbflow.draw.render import evaluate_samples

    rng = np.random.default_rng(9)
    a = Stroke(rng.uniform(-3, 3, size=(7, 3)), style=RED, name="a")
    b = Stroke(rng.uniform(-3, 3, size=(5, 3)), degree=2, style=BLUE, name="b")
    frames = [
        [
            s.replace(points=s.points + rng.normal(size=s.points.shape), weights=rng.uniform(0.5, 2, len(s.points)))
            for s in (a, b)
        ]
        for _ in range(5)
    ]
    got = evaluate_samples(frames, per_span=10)
    for ss, ev in zip(frames, got):
        for s, (u, xyz) in zip(ss, ev):
            np.testing.assert_array_equal(u, s.sample_params(10))
            np.testing.assert_array_equal(xyz, s.evaluate(s.sample_params(10)))
        _same_items(display_list(ss, CAM, W, H, per_span=10, evaluated=ev), display_list(ss, CAM, W, H, per_span=10))

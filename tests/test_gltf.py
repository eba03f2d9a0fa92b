"""``vdbflow import-gltf`` (issue 12.4): the shared wasp (a real Quaternius glTF), skinning checked
against this test's own reading of the file, and a small glTF written here for every interpolation,
morph targets and broken weights."""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom
from scipy.spatial.transform import Rotation

from vdbflow import ExportError
from vdbflow.adapters.gltf import GltfScene, import_gltf
from vdbflow.cli import main

WASP = Path(__file__).parents[1] / "data" / "wasp" / "Wasp.glb"
FLY = "WaspArmature|Wasp_Flying"


def _raw(g, i):
    """Accessor ``i`` read directly (tightly packed float/uint data, as the wasp has)."""
    acc = g.accessors[i]
    view = g.bufferViews[acc.bufferView]
    n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
    dt = {5126: np.float32, 5121: np.uint8, 5123: np.uint16}[acc.componentType]
    assert view.byteStride in (None, n * np.dtype(dt).itemsize)
    return np.frombuffer(
        g.binary_blob(), dt, count=acc.count * n, offset=(view.byteOffset or 0) + (acc.byteOffset or 0)
    ).reshape(acc.count, n)


def _reference_points_t0(clip):
    """The clip's pose at t = 0 (every key list starts at 0 s) skinned by plain LBS, per primitive."""
    from pygltflib import GLTF2

    g = GLTF2().load(str(WASP))
    anim = next(a for a in g.animations if a.name == clip)
    trs = {
        i: [np.array(n.translation or [0, 0, 0]), np.array(n.rotation or [0, 0, 0, 1]), np.array(n.scale or [1, 1, 1])]
        for i, n in enumerate(g.nodes)
    }
    for c in anim.channels:
        s = anim.samplers[c.sampler]
        assert _raw(g, s.input)[0, 0] == 0.0
        k = {"translation": 0, "rotation": 1, "scale": 2}[c.target.path]
        trs[c.target.node][k] = _raw(g, s.output)[0].astype(np.float64)
    parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}

    def world(i):
        t, r, s = trs[i]
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(r).as_matrix() @ np.diag(s)
        m[:3, 3] = t
        return m if i not in parent else world(parent[i]) @ m

    skin = g.skins[0]
    ibm = _raw(g, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    mats = np.stack([world(j) for j in skin.joints]) @ ibm
    out = []
    for p in g.meshes[0].primitives:
        pos = _raw(g, p.attributes.POSITION).astype(np.float64)
        j = _raw(g, p.attributes.JOINTS_0).astype(np.int64)
        w = _raw(g, p.attributes.WEIGHTS_0).astype(np.float64)
        ok = np.isfinite(w).all(axis=1)
        w = np.where(ok[:, None], w, 0) / np.where(ok, w.sum(axis=1), 1)[:, None]
        h = np.c_[pos, np.ones(len(pos))]
        q = np.einsum("nk,nkij,nj->ni", w, mats[j], h)[:, :3]
        out.append((q, ok))
    return out


def test_wasp_first_frame_is_the_clip_pose_at_t0(tmp_path, capsys):
    out = tmp_path / "wasp.usdc"
    rc = main(
        [
            "import-gltf",
            str(WASP),
            "--clip",
            FLY,
            "--out",
            str(out),
            "--substeps",
            "2",
            "--frames",
            "1:5",
            "--repair-weights",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "9 time samples, 4 meshes, 7472 points, 6 vertices' weights repaired" in text
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    ref = _reference_points_t0(FLY)
    assert len(meshes) == len(ref) == 4
    for m, (q, ok) in zip(meshes, ref):
        assert m.GetPointsAttr().GetTimeSamples() == [1 + k / 2 for k in range(9)]
        got = np.array(m.GetPointsAttr().Get(1.0), np.float64)
        assert got.shape == q.shape
        np.testing.assert_allclose(got[ok], q[ok], atol=2e-5 * np.abs(q).max())
        assert np.isfinite(got).all()  # the repaired vertices too
    # something (the wings) moves between frames 1 and 2: real motion, not a static pose
    moved = max(
        np.abs(np.array(m.GetPointsAttr().Get(1.0)) - np.array(m.GetPointsAttr().Get(2.0))).max() for m in meshes
    )
    assert moved > 0.1


def test_wasp_broken_weights_are_named_and_clips_listed(tmp_path):
    with pytest.raises(
        ExportError,
        match=r"Wasp.glb: mesh 'Wasp' primitive 0: 3 of 5423 vertices have no skin "
        r"weights .*--repair-weights",
    ):
        GltfScene(WASP)
    s = GltfScene(WASP, repair_weights=True)
    assert s.repaired == 6 and set(s.clips) == {FLY, "WaspArmature|Wasp_Attack", "WaspArmature|Wasp_Death"}
    with pytest.raises(ExportError, match="no animation clip 'Walk' .*Wasp_Flying"):
        s.use_clip("Walk")
    with pytest.raises(ExportError, match="several clips"):
        import_gltf(WASP, tmp_path / "x.usda", repair_weights=True)
    assert s.use_clip(FLY) == pytest.approx(1.5)
    tip = s.node_position("Wing.L_end", 0.1)
    assert tip.shape == (3,) and np.isfinite(tip).all()


# -- a tiny glTF written here ----------------------------------------------------------------------


def _tiny_gltf(path, *, interpolation="LINEAR", weights=None, morph=True):
    """One triangle skinned to two joints (j0 at the origin, j1 translated by the clip), one morph target."""
    from pygltflib import (
        GLTF2,
        Accessor,
        Animation,
        AnimationChannel,
        AnimationChannelTarget,
        AnimationSampler,
        Asset,
        Attributes,
        Buffer,
        BufferView,
        Mesh,
        Node,
        Primitive,
        Scene,
        Skin,
    )

    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    joints = np.array([[0, 1, 0, 0]] * 3, np.uint8)
    w = np.array([[1, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 1, 0, 0]], np.float32) if weights is None else weights
    ibm = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    target = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1]], np.float32)
    times = np.array([0.0, 1.0, 2.0], np.float32)
    if interpolation == "CUBICSPLINE":  # (in-tangent, value, out-tangent) per key
        trans = np.array(
            [[0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0], [2, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]],
            np.float32,
        )
        mw = np.array([[0], [0], [0], [0], [1], [0], [0], [1], [0]], np.float32)
    else:
        trans = np.array([[0, 0, 0], [2, 0, 0], [0, 0, 0]], np.float32)
        mw = np.array([[0], [1], [1]], np.float32)
    blobs = [pos, np.array([0, 1, 2], np.uint16), joints, w, ibm, times, trans, target, mw]
    data, views, off = b"", [], 0
    for b in blobs:
        raw = b.tobytes()
        raw += b"\0" * (-len(raw) % 4)
        views.append(BufferView(buffer=0, byteOffset=off, byteLength=len(b.tobytes())))
        data += raw
        off += len(raw)
    acc = [
        Accessor(bufferView=0, componentType=5126, count=3, type="VEC3", min=[0, 0, 0], max=[1, 1, 0]),
        Accessor(bufferView=1, componentType=5123, count=3, type="SCALAR"),
        Accessor(bufferView=2, componentType=5121, count=3, type="VEC4"),
        Accessor(bufferView=3, componentType=5126, count=3, type="VEC4"),
        Accessor(bufferView=4, componentType=5126, count=2, type="MAT4"),
        Accessor(bufferView=5, componentType=5126, count=3, type="SCALAR", min=[0], max=[2]),
        Accessor(bufferView=6, componentType=5126, count=len(trans), type="VEC3"),
        Accessor(bufferView=7, componentType=5126, count=3, type="VEC3"),
        Accessor(bufferView=8, componentType=5126, count=len(mw), type="SCALAR"),
    ]
    prim = Primitive(
        attributes=Attributes(POSITION=0, JOINTS_0=2, WEIGHTS_0=3),
        indices=1,
        targets=[{"POSITION": 7}] if morph else [],
    )
    g = GLTF2(
        asset=Asset(version="2.0"),
        scene=0,
        scenes=[Scene(nodes=[0, 1, 2])],
        nodes=[Node(name="j0"), Node(name="j1"), Node(name="tri", mesh=0, skin=0)],
        meshes=[Mesh(primitives=[prim], weights=[0.0] if morph else None)],
        skins=[Skin(joints=[0, 1], inverseBindMatrices=4)],
        accessors=acc,
        bufferViews=views,
        buffers=[
            Buffer(byteLength=len(data), uri="data:application/octet-stream;base64," + base64.b64encode(data).decode())
        ],
    )
    samplers = [AnimationSampler(input=5, output=6, interpolation=interpolation)]
    channels = [AnimationChannel(sampler=0, target=AnimationChannelTarget(node=1, path="translation"))]
    if morph:
        samplers.append(AnimationSampler(input=5, output=8, interpolation=interpolation))
        channels.append(AnimationChannel(sampler=1, target=AnimationChannelTarget(node=2, path="weights")))
    g.animations = [Animation(name="go", samplers=samplers, channels=channels)]
    g.save(str(path))
    return path


@pytest.mark.parametrize(
    "interp, t, dx, mz",
    [
        ("LINEAR", 0.25, 0.5, 0.25),  # halfway up the first key interval's lerp: 2 * 0.25
        ("STEP", 0.75, 0.0, 0.0),  # holds the first key
        ("STEP", 1.5, 2.0, 1.0),
        # Hermite on [0, 1]: p0 = 0, m0 = out-tangent 1 (x dt = 1), p1 = 2, m1 = in-tangent 0; at s = 0.5:
        # h00 0.5, h10 0.125, h01 0.5, h11 -0.125 -> 0.125 * 1 + 0.5 * 2 = 1.125
        ("CUBICSPLINE", 0.5, 1.125, 0.5),
    ],
)
def test_interpolations_skinning_and_morph(tmp_path, interp, t, dx, mz):
    s = GltfScene(_tiny_gltf(tmp_path / "t.gltf", interpolation=interp))
    s.use_clip("go")
    (p,) = s.points_at(t)
    # vertex 0 on j0 (still), vertex 2 on j1 (moved by dx), vertex 1 halfway; all lifted by the morph weight
    np.testing.assert_allclose(p, [[0, 0, mz], [1 + dx / 2, 0, mz], [dx, 1, mz]], atol=1e-6)


def test_tiny_gltf_bad_weights(tmp_path):
    nan = np.array([[1, 0, 0, 0], [np.nan, 0.5, 0, 0], [0, 1, 0, 0]], np.float32)
    with pytest.raises(ExportError, match=r"t.gltf: mesh .* 1 of 3 vertices have partly NaN"):
        GltfScene(_tiny_gltf(tmp_path / "t.gltf", weights=nan))
    zero = np.array([[1, 0, 0, 0], [0, 0, 0, 0], [0, 2, 0, 0]], np.float32)
    path = _tiny_gltf(tmp_path / "z.gltf", weights=zero)
    with pytest.raises(ExportError, match="1 of 3 vertices have no skin weights"):
        GltfScene(path)
    s = GltfScene(path, repair_weights=True)
    s.use_clip("go")
    (p,) = s.points_at(1.0)  # vertex 1 takes its nearest neighbour's (vertex 0's, j0) weights; row 2 normalised
    np.testing.assert_allclose(p, [[0, 0, 1], [1, 0, 1], [2, 1, 1]], atol=1e-6)


def test_import_adds_a_side_camera_that_keeps_the_character_in_view(tmp_path, capsys):
    from vdbflow.adapters.usd.camera import read_usd_camera
    from vdbflow.adapters.usd.stage import stage_motion

    out = tmp_path / "wasp.usda"
    args = ["import-gltf", str(WASP), "--out", str(out), "--clip", FLY, "--frames", "1:9", "--repair-weights"]
    assert main([*args, "--camera", "side"]) == 0
    assert "camera /camera" in capsys.readouterr().out
    track = read_usd_camera(out, "/camera")
    motion = stage_motion(out)
    for f in range(1, 10):
        cam = track.at(f / 24.0)
        pts = np.concatenate([p.world_points(f) for p in motion.prims])
        px, _ = cam.world_to_pixel(pts, 960, 540)
        assert px.min(axis=0).min() > 0 and (px.max(axis=0) < (960, 540)).all()  # all of it in frame
        assert (px.max(axis=0) - px.min(axis=0)).max() > 150  # and not a speck
        # level, and across the wasp's long (X) axis: the side view
        forward = -cam.camera_to_world[:3, 2]
        assert abs(forward[1]) < 1e-9 and abs(forward[0]) < 0.2
    # a placed camera
    assert main([*args, "--camera", "eye=0,3,9;target=0,3,0;focal=50"]) == 0
    cam = read_usd_camera(out, "/camera").at(0.1)
    np.testing.assert_allclose(cam.position, [0, 3, 9], atol=1e-6)
    assert cam.focal_length == pytest.approx(50)

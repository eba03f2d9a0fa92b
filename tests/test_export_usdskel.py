"""UsdSkel input (issue 12.3): a skinned 2-joint arm with a blend shape exports the same velocities as
the same motion baked to points (by this test's own linear blend skinning), to float precision."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from vdbflow.adapters.usd.stage import export_stage, stage_motion
from vdbflow.io.manifest import read_manifest
from vdbflow.io.vdb import read_grid

SUBSTEPS = 2
TIMES = [1 + k / SUBSTEPS for k in range(7)]  # 1 .. 4, every substep of the export
JOINTS = ["shoulder", "shoulder/elbow"]
ELBOW = np.array([2.0, 0.0, 0.0])


def _anim(t):
    """Joint local (translation, quaternion (w, x, y, z)) per joint, and the blend-shape weight."""
    a = 0.3 + 0.35 * (t - 1)  # never axis-aligned: no voxel sits exactly between two faces
    return (
        [np.array([0.0, 0.3 * (t - 1), 0.1 * (t - 1) ** 2]), ELBOW],
        [np.array([np.cos(a / 2), 0, 0, np.sin(a / 2)]), np.array([np.cos(a), 0, np.sin(a), 0])],
        0.5 + 0.5 * np.sin(2 * t),
    )


def _arm_mesh():
    xs = np.linspace(0, 4, 9)
    pts = np.array([[x, y, z] for x in xs for (y, z) in ((-0.3, -0.3), (0.3, -0.3), (0.3, 0.3), (-0.3, 0.3))])
    faces = []
    for i in range(len(xs) - 1):
        for k in range(4):
            a, b = 4 * i + k, 4 * i + (k + 1) % 4
            faces += [a, b, b + 4, a + 4]
    w1 = np.clip((pts[:, 0] - 1) / 2, 0, 1)  # shoulder -> elbow between x = 1 and 3
    weights = np.stack([1 - w1, w1], axis=1)
    bulge_idx = np.nonzero(np.abs(pts[:, 0] - 2) < 0.6)[0]
    bulge = np.c_[np.zeros(len(bulge_idx)), np.sign(pts[bulge_idx, 1]) * 0.2, np.sign(pts[bulge_idx, 2]) * 0.2]
    return pts, faces, weights, bulge_idx, bulge


def _stage_common(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(24)
    stage.SetStartTimeCode(TIMES[0])
    stage.SetEndTimeCode(TIMES[-1])
    return stage


def write_skel_arm(path, *, skel_offset=(0.0, 0.0, 0.0)):
    stage = _stage_common(path)
    root = UsdSkel.Root.Define(stage, "/arm")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Xformable(root.GetPrim()).AddTranslateOp().Set(Gf.Vec3d(*skel_offset))
    skel = UsdSkel.Skeleton.Define(stage, "/arm/skel")
    skel.CreateJointsAttr(JOINTS)
    skel.CreateBindTransformsAttr([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(*ELBOW))])
    skel.CreateRestTransformsAttr([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(*ELBOW))])
    anim = UsdSkel.Animation.Define(stage, "/arm/skel/anim")
    anim.CreateJointsAttr(JOINTS)
    anim.CreateBlendShapesAttr(["bulge"])
    tr, ro, sc = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    bw = anim.CreateBlendShapeWeightsAttr()
    for t in TIMES:
        trans, quats, w = _anim(t)
        tr.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in trans]), t)
        ro.Set(Vt.QuatfArray([Gf.Quatf(float(q[0]), *map(float, q[1:])) for q in quats]), t)
        sc.Set(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 2), t)
        bw.Set(Vt.FloatArray([float(w)]), t)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    pts, faces, weights, bulge_idx, bulge = _arm_mesh()
    mesh = UsdGeom.Mesh.Define(stage, "/arm/mesh")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr([4] * (len(faces) // 4))
    mesh.CreateFaceVertexIndicesAttr(faces)
    shape = UsdSkel.BlendShape.Define(stage, "/arm/mesh/bulge")
    shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(bulge.astype(np.float32)))
    shape.CreatePointIndicesAttr(Vt.IntArray(bulge_idx.tolist()))
    b = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray(np.tile([0, 1], len(pts)).tolist()))
    b.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray(weights.reshape(-1).tolist()))
    b.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    b.CreateBlendShapesAttr(["bulge"])
    b.CreateBlendShapeTargetsRel().SetTargets([shape.GetPath()])
    stage.GetRootLayer().Save()
    return path


def _rot(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def lbs_points(t, skel_offset=(0.0, 0.0, 0.0)):
    """This test's own skinning: blend shape, then the two joints' (world * inverse bind) blended."""
    pts, _, weights, bulge_idx, bulge = _arm_mesh()
    trans, quats, w = _anim(t)
    p = pts.copy()
    p[bulge_idx] += w * bulge
    r0, r1 = _rot(quats[0]), _rot(quats[1])
    # column vectors: world_j(x) = R x + T; shoulder = local0; elbow = local0 o local1
    world = [(r0, trans[0]), (r0 @ r1, r0 @ trans[1] + trans[0])]
    binds = [np.zeros(3), ELBOW]  # bind transforms are pure translations
    out = np.zeros_like(p)
    for j, ((r, tt), b) in enumerate(zip(world, binds)):
        out += weights[:, j : j + 1] * ((p - b) @ r.T + tt)
    return out + np.asarray(skel_offset)


def write_baked_arm(path, *, skel_offset=(0.0, 0.0, 0.0)):
    stage = _stage_common(path)
    root = UsdGeom.Xform.Define(stage, "/arm")
    stage.SetDefaultPrim(root.GetPrim())
    pts, faces, *_ = _arm_mesh()
    mesh = UsdGeom.Mesh.Define(stage, "/arm/mesh")
    mesh.CreateFaceVertexCountsAttr([4] * (len(faces) // 4))
    mesh.CreateFaceVertexIndicesAttr(faces)
    attr = mesh.CreatePointsAttr()
    for t in TIMES:
        attr.Set(Vt.Vec3fArray.FromNumpy(lbs_points(t, skel_offset).astype(np.float32)), t)
    stage.GetRootLayer().Save()
    return path


OFFSET = (1.03, -2.07, 0.51)


def test_skinned_points_are_usdskel_and_match_own_lbs(tmp_path):
    skel = write_skel_arm(tmp_path / "skel.usda", skel_offset=OFFSET)
    motion = stage_motion(skel)
    assert motion.names == ("/arm/mesh",)
    pm = motion.prims[0]
    for t in (1.0, 1.5, 2.5, 4.0):
        np.testing.assert_allclose(pm.points.at(t), lbs_points(t, OFFSET), atol=2e-6)
    # the blend shape really contributes (the check above would catch it missing)
    pts, _, _, idx, bulge = _arm_mesh()
    assert np.abs(bulge).max() == pytest.approx(0.2)
    # and UsdSkel's own baking agrees at an authored time
    mine = pm.points.at(2.5)
    stage = Usd.Stage.Open(str(skel))
    assert UsdSkel.BakeSkinning(stage.Traverse())
    baked = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/arm/mesh")).GetPointsAttr().Get(2.5), np.float64)
    local_to_world = np.array(UsdGeom.Xformable(stage.GetPrimAtPath("/arm/mesh")).ComputeLocalToWorldTransform(2.5))
    np.testing.assert_allclose(baked @ local_to_world[:3, :3] + local_to_world[3, :3], mine, atol=2e-6)


def bake_with_usdskel(skel, path):
    """The same motion baked to points by ``UsdSkel.BakeSkinning`` (points at every authored time code)."""
    stage = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(skel)))
    assert UsdSkel.BakeSkinning(stage.Traverse())
    stage.GetRootLayer().Export(str(path))
    check = Usd.Stage.Open(str(path))
    mesh = check.GetPrimAtPath("/arm/mesh")
    assert not check.GetPrimAtPath("/arm").IsA(UsdSkel.Root)  # baking turns the SkelRoot into an Xform
    assert UsdGeom.Mesh(mesh).GetPointsAttr().GetTimeSamples() == TIMES
    return path


@pytest.mark.parametrize("reference", ["UsdSkel.BakeSkinning", "own LBS"])
def test_usdskel_exports_the_velocities_of_the_baked_motion(tmp_path, reference):
    skel = write_skel_arm(tmp_path / "skel.usda", skel_offset=OFFSET)
    if reference == "own LBS":
        baked = write_baked_arm(tmp_path / "baked.usda", skel_offset=OFFSET)
    else:
        baked = bake_with_usdskel(skel, tmp_path / "baked.usda")
    opts = dict(voxel_size=0.25, substeps=SUBSTEPS, frames=(1, 3), progress=False)
    export_stage(skel, tmp_path / "c_skel", **opts)
    export_stage(baked, tmp_path / "c_baked", **opts)
    a, b = read_manifest(tmp_path / "c_skel"), read_manifest(tmp_path / "c_baked")
    assert len(a.samples) == len(b.samples) == 6
    vmax = 0.0
    for sa, sb in zip(a.samples, b.samples):
        ga, gb = read_grid(sa.path, "vel"), read_grid(sb.path, "vel")
        ia, va = _cv(ga)
        ib, vb = _cv(gb)
        np.testing.assert_array_equal(ia, ib)
        scale = np.abs(vb).max()
        assert scale > 1.0  # the arm moves
        err = np.abs(va - vb).max(axis=1)
        if reference == "own LBS":
            # float32 points from two skinning codes differ by ~1e-7: a voxel almost equidistant from two
            # faces may take the other face's velocity, so allow a handful such voxels in a file
            assert (err > 1e-5 * scale).sum() <= 2, (sa.time_code, (err > 1e-5 * scale).sum())
            np.testing.assert_allclose(np.median(err), 0, atol=1e-5 * scale)
        else:
            np.testing.assert_allclose(va, vb, rtol=0, atol=1e-6 * scale)
        vmax = max(vmax, scale)
    assert vmax > 3.0


def _cv(g):
    ijk, v = g.coords(), g.values()
    order = np.lexsort(ijk.T[::-1])
    return ijk[order], v[order]

"""USD adapter: the points of UsdSkel-skinned prims at any time code (linear blend skinning, blend shapes).

Owns :func:`skinned_sources`. Characters from Maya, Houdini or Blender come as a ``SkelRoot`` with a
``Skeleton``, a ``SkelAnimation`` and skinning primvars on the meshes, not as baked points. For every
skinning target of every skeleton binding, :class:`SkinnedPoints` computes, at any (fractional) time
code, what ``UsdSkel.BakeSkinning`` would bake there, with UsdSkel's own queries:

1. the mesh's ``points`` at that time (its rest shape),
2. plus the blend shapes (``UsdSkelBlendShapeQuery``: sub-shape weights from the animation's
   ``blendShapeWeights``, in-betweens included),
3. skinned by the skeleton's skinning transforms (``UsdSkelSkinningQuery.ComputeSkinnedPoints``:
   linear or dual-quaternion, as the prim asks; the joint animation interpolated by UsdSkel),
4. into world space by the skeleton's local-to-world transform (skinned points are in skeleton space,
   and a skinned prim's own transform does not apply to them).

The export samples these at its substep time codes, so velocities need no interpolation of baked
frames. Rigidly deformed prims (one joint for the whole prim) go the same way.
"""

from __future__ import annotations

import numpy as np

from ...core.errors import ExportError
from .xform import xform_times


class SkinnedPoints:
    """``at(time_code) -> ndarray (N, 3)`` world-space skinned points of one prim (keeps the cache alive)."""

    def __init__(self, stage, cache, skel_query, skinning_query, prim):
        from pxr import UsdGeom, UsdSkel

        self.stage, self.cache, self.skel_query, self.query = stage, cache, skel_query, skinning_query
        self.prim = prim
        self.name = str(prim.GetPath())
        self._points = UsdGeom.PointBased(prim).GetPointsAttr()
        self._skel_xf = UsdGeom.Xformable(skel_query.GetPrim())
        self._anim = skel_query.GetAnimQuery()
        self._blend = None
        if skinning_query.HasBlendShapes() and self._anim:
            self._blend = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(prim))
            self._blend_points = self._blend.ComputeBlendShapePointIndices()
            self._blend_offsets = self._blend.ComputeSubShapePointOffsets()
        rest = self._points.Get(self._points.GetTimeSamples()[0] if self._points.GetNumTimeSamples() else _default())
        self.count = 0 if rest is None else len(rest)

    def time_samples(self) -> list[float]:
        """The time codes where anything that moves the points is authored."""
        out: set[float] = set(float(t) for t in self._points.GetTimeSamples())
        if self._anim:
            out.update(float(t) for t in self._anim.GetJointTransformTimeSamples())
            out.update(float(t) for t in self._anim.GetBlendShapeWeightTimeSamples())
        out.update(float(t) for t in self.query.GetTimeSamples())
        out.update(xform_times(self.skel_query.GetPrim()))  # the skeleton's and its ancestors' transforms
        return sorted(out)

    def at(self, tc: float) -> np.ndarray:
        from pxr import Usd

        t = Usd.TimeCode(float(tc))
        pts = self._points.Get(t)
        if pts is None or len(pts) != self.count:
            raise ExportError(
                f"{self.name}: {0 if pts is None else len(pts)} points at frame {tc:g}, expected "
                f"{self.count} (the topology must stay constant)"
            )
        if self._blend is not None:
            weights = self._anim.ComputeBlendShapeWeights(t)
            mapper = self.query.GetBlendShapeMapper()
            if mapper is not None and not mapper.IsNull():
                weights = mapper.RemapFloat(weights, 0.0) if hasattr(mapper, "RemapFloat") else mapper.Remap(weights)
            sub_w, blend_i, sub_i = self._blend.ComputeSubShapeWeights(weights)
            if not self._blend.ComputeDeformedPoints(
                sub_w, blend_i, sub_i, self._blend_points, self._blend_offsets, pts
            ):
                raise ExportError(f"{self.name}: UsdSkel could not apply the blend shapes at frame {tc:g}")
        xforms = self.skel_query.ComputeSkinningTransforms(t)
        if not self.query.ComputeSkinnedPoints(xforms, pts, t):
            raise ExportError(
                f"{self.name}: UsdSkel could not skin the points at frame {tc:g} "
                "(joint influences or the skeleton's joints are inconsistent)"
            )
        a = np.array(pts, dtype=np.float64).reshape(-1, 3)
        m = np.array(self._skel_xf.ComputeLocalToWorldTransform(t), dtype=np.float64)  # row vectors
        w = a @ m[:3, :3] + m[3, :3]
        if not np.isfinite(w).all():
            raise ExportError(f"{self.name}: non-finite (NaN or infinite) skinned points at frame {tc:g}")
        return w


def _default():
    from pxr import Usd

    return Usd.TimeCode.Default()


def skinned_sources(stage) -> dict[str, SkinnedPoints]:
    """``prim path -> SkinnedPoints`` for every skinning target bound to a skeleton under a ``SkelRoot``."""
    from pxr import Usd, UsdSkel

    out: dict[str, SkinnedPoints] = {}
    cache = UsdSkel.Cache()
    pred = Usd.TraverseInstanceProxies()
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, pred)
        for binding in cache.ComputeSkelBindings(root, pred):
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            if not skel_query:
                raise ExportError(
                    f"{binding.GetSkeleton().GetPrim().GetPath()}: not a valid UsdSkel skeleton "
                    "(joints, bind or rest transforms missing or inconsistent)"
                )
            for q in binding.GetSkinningTargets():
                p = q.GetPrim()
                if not q.HasJointInfluences() and not q.HasBlendShapes():
                    continue
                out[str(p.GetPath())] = SkinnedPoints(stage, cache, skel_query, q, p)
    return out

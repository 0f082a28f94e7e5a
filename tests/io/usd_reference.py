"""Test helpers: small UsdSkel assets authored in code (one convention varied at a time), and
error measures. USD's own evaluation (the reference) is ``animkit.io.usd.usdskel_bake``."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt



def angle(a, b):
    """Angles (radians) between vectors, accurate near 0 (atan2 of |a×b| and a·b, float64)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))


def diagonal(points):
    flat = np.asarray(points).reshape(-1, 3)
    return float(np.linalg.norm(flat.max(0) - flat.min(0)))


# ---------------------------------------------------------------------------------------------
# Small assets authored in code


def author_arm(path, *, mesh_joints=None, anim_joints=None, constant=False, indexed=False,
               element_size=2, up_axis="Y", animate=True, skeleton_rel=True, root_offset=None,
               anim_rotations=True, blend_shapes=False, root_scale=None):
    """A 3-joint arm (a strip of 4 quads along +x) with a bend at the elbow over 5 frames.

    Options vary one convention at a time: ``mesh_joints`` (the mesh's own skel:joints order),
    ``anim_joints`` (the animation's joint order), ``constant`` influences, ``indexed``
    jointIndices/jointWeights primvars, ``up_axis``, ``animate`` (no animation source when
    False), ``skeleton_rel`` (no skel:skeleton when False), ``root_offset`` / ``root_scale``
    (xformOps on the SkelRoot; a non-uniform scale makes the skeleton's world transform
    non-rigid), ``anim_rotations`` (author the rotations or not), ``blend_shapes`` (two shapes,
    one sparse with an in-between at 0.5, listed by the mesh and the animation in different
    orders, weights animated from −0.25 to 1.5).
    """
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up_axis)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    stage.SetTimeCodesPerSecond(24)
    root = UsdSkel.Root.Define(stage, "/Arm")
    if root_offset is not None:
        UsdGeom.Xformable(root.GetPrim()).AddTranslateOp().Set(Gf.Vec3d(*root_offset))
    if root_scale is not None:
        UsdGeom.Xformable(root.GetPrim()).AddScaleOp().Set(Gf.Vec3f(*root_scale))
    names = ["shoulder", "shoulder/elbow", "shoulder/elbow/hand"]
    skel = UsdSkel.Skeleton.Define(stage, "/Arm/Skel")
    skel.CreateJointsAttr(names)
    world = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(x, 0, 0)) for x in (0.0, 2.0, 4.0)]
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(world))
    local = [world[0], Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(2, 0, 0)), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(2, 0, 0))]
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(local))
    if animate:
        anim = UsdSkel.Animation.Define(stage, "/Arm/Skel/Anim")
        order = anim_joints or names
        anim.CreateJointsAttr(order)
        trans = {n: Gf.Vec3f(0, 0, 0) if n == "shoulder" else Gf.Vec3f(2, 0, 0) for n in names}
        anim.CreateTranslationsAttr(Vt.Vec3fArray([trans[n] for n in order]))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 3))
        if anim_rotations:
            rot = anim.CreateRotationsAttr()
            for frame in range(1, 6):
                bend = Gf.Rotation(Gf.Vec3d(0, 0, 1), 20.0 * (frame - 1)).GetQuat()
                twist = Gf.Rotation(Gf.Vec3d(1, 0, 0), 30.0 * (frame - 1)).GetQuat()
                q = {"shoulder": Gf.Quatf(1), "shoulder/elbow": Gf.Quatf(bend), "shoulder/elbow/hand": Gf.Quatf(twist)}
                rot.Set(Vt.QuatfArray([q[n] for n in order]), frame)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    mesh = UsdGeom.Mesh.Define(stage, "/Arm/Mesh")
    xs = np.arange(5, dtype=np.float32) * 1.5
    pts = np.concatenate([np.stack([xs, np.full(5, -0.5), np.zeros(5)], 1),
                          np.stack([xs, np.full(5, 0.5), np.zeros(5)], 1)]).astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    mesh.CreateFaceVertexCountsAttr([4] * 4)
    mesh.CreateFaceVertexIndicesAttr(sum(([i, i + 1, i + 6, i + 5] for i in range(4)), []))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    if skeleton_rel:
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    # Two influences per point blending shoulder→elbow→hand along x (in skeleton joint order).
    x = np.concatenate([xs, xs])
    j0 = np.clip((x // 2).astype(np.int32), 0, 1)
    t = np.clip((x - 2 * j0) / 2, 0, 1).astype(np.float32)
    idx = np.stack([j0, j0 + 1], 1)
    w = np.stack([1 - t, t], 1).astype(np.float32)
    if element_size == 1:
        idx, w = idx[:, :1], np.ones((idx.shape[0], 1), np.float32)
    if mesh_joints is not None:
        # The mesh lists joints in its own order: express the indices in it.
        to_mesh = np.array([mesh_joints.index(n) for n in names], np.int32)
        idx = to_mesh[idx]
        binding.CreateJointsAttr(mesh_joints)
    k = idx.shape[1]
    if constant:
        ji = binding.CreateJointIndicesPrimvar(constant=True, elementSize=k)
        jw = binding.CreateJointWeightsPrimvar(constant=True, elementSize=k)
        ji.Set(Vt.IntArray([int(v) for v in idx[-1]]))
        jw.Set(Vt.FloatArray([float(v) for v in w[-1]]))
    else:
        ji = binding.CreateJointIndicesPrimvar(constant=False, elementSize=k)
        jw = binding.CreateJointWeightsPrimvar(constant=False, elementSize=k)
        if indexed:
            rows, inverse = np.unique(np.concatenate([idx, w], 1), axis=0, return_inverse=True)
            ji.Set(Vt.IntArray([int(v) for v in rows[:, :k].reshape(-1)]))
            jw.Set(Vt.FloatArray([float(v) for v in rows[:, k:].reshape(-1)]))
            # Indexed primvars index elements (k values each), one index per point.
            ji.SetIndices(Vt.IntArray([int(v) for v in inverse.reshape(-1)]))
            jw.SetIndices(Vt.IntArray([int(v) for v in inverse.reshape(-1)]))
        else:
            ji.Set(Vt.IntArray([int(v) for v in idx.reshape(-1)]))
            jw.Set(Vt.FloatArray([float(v) for v in w.reshape(-1)]))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    if blend_shapes:
        bulge = UsdSkel.BlendShape.Define(stage, "/Arm/Mesh/bulge")
        bulge.CreateOffsetsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0.5), Gf.Vec3f(0, 0, 0.8), Gf.Vec3f(0, 0.2, 0.5)]))
        bulge.CreatePointIndicesAttr(Vt.IntArray([1, 2, 7]))
        bulge.CreateInbetween("half").SetOffsets(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0.4)] * 3))
        bulge.GetInbetween("half").SetWeight(0.5)
        flat = UsdSkel.BlendShape.Define(stage, "/Arm/Mesh/flat")
        flat.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.tile(np.float32([[0.1, 0, 0]]), (10, 1))))
        binding.CreateBlendShapesAttr(["bulge", "flat"])
        binding.CreateBlendShapeTargetsRel().SetTargets([bulge.GetPath(), flat.GetPath()])
        anim = UsdSkel.Animation(stage.GetPrimAtPath("/Arm/Skel/Anim"))
        anim.CreateBlendShapesAttr(["flat", "bulge"])
        weights = anim.CreateBlendShapeWeightsAttr()
        for frame in range(1, 6):
            w = -0.25 + 0.4375 * (frame - 1)
            weights.Set(Vt.FloatArray([1.0 - w, w]), frame)
    stage.GetRootLayer().Save()
    return path

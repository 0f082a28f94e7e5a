"""Test helper (not library code): pull a UsdSkel rig's arrays out through pxr, and USD's own
skinning of it as the reference.

Everything USD-specific is converted here, the way the data README describes: row-vector
matrices are transposed, Gf quaternions become (x, y, z, w), the mesh's own ``skel:joints`` order
is remapped to the skeleton's, influences are expanded to one row per point, geomBindTransform is
kept separate (callers apply it first), and USD time codes become seconds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from animkit.anim.blendshapes import BlendShape, Inbetween
from animkit.anim.clip import Clip
from animkit.anim.skeleton import Skeleton


@dataclasses.dataclass
class Rig:
    asset: str
    prim_path: str
    points: np.ndarray            # (V, 3) float32 rest points (mesh space, before geomBind)
    faces: np.ndarray | None      # (T, 3) int32 fan-triangulated, None for non-meshes
    normals: np.ndarray | None    # (N, 3) float32, vertex or faceVarying
    normal_points: np.ndarray | None  # (N,) point index of each normal
    skeleton: Skeleton
    clip: Clip
    indices: np.ndarray           # (V, k) int32 in the Skeleton's stored order
    weights: np.ndarray           # (V, k) float32, as USD stores them
    geom_bind: np.ndarray         # (4, 4) column-vector
    method: str                   # "lbs" | "dqs"
    time_codes: np.ndarray        # (F,) USD time codes
    seconds: np.ndarray           # (F,) the same in seconds
    skel_to_world: np.ndarray     # (F, 4, 4) skeleton prim's local-to-world
    usd_skinning: np.ndarray      # (F, J, 4, 4) UsdSkel's skinning transforms, stored order
    blend_shapes: list
    blend_shape_weights: np.ndarray  # (F, S) weights of ``blend_shapes`` at each frame (USD's)


def _np(vt, dtype=np.float64):
    return np.array(vt, dtype=dtype)


def _matrices(vt):
    """Gf row-vector matrices → (n, 4, 4) column-vector float64."""
    return np.array([np.array(m) for m in vt], dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)


def _quats(vt):
    return np.array([[*q.GetImaginary(), q.GetReal()] for q in vt], dtype=np.float64).reshape(-1, 4)


def _triangulate(counts, indices):
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [np.stack([np.full(c - 2, s), s + np.arange(1, c - 1), s + np.arange(2, c)], 1)
            for s, c in zip(starts, counts) if c >= 3]
    return indices[np.concatenate(tris)].astype(np.int32)


def _clip(anim, tps):
    """The SkelAnimation's channels as a Clip (keys where any channel has samples)."""
    names = tuple(str(j) for j in anim.GetJointsAttr().Get() or [])
    attrs = (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr(),
             anim.GetBlendShapeWeightsAttr())
    key_codes = np.unique(np.concatenate([np.array(a.GetTimeSamples(), dtype=np.float64) for a in attrs]))
    if key_codes.size == 0:
        key_codes = np.array([0.0])

    def at(attr, convert, default):
        if attr.Get(key_codes[0]) is None:
            return None if default is None else np.broadcast_to(default, (len(key_codes),) + default.shape)
        return np.stack([convert(attr.Get(t)) for t in key_codes])

    j = len(names)
    t = at(anim.GetTranslationsAttr(), _np, np.zeros((j, 3)))
    r = at(anim.GetRotationsAttr(), _quats, np.tile([0.0, 0, 0, 1], (j, 1)))
    s = at(anim.GetScalesAttr(), _np, np.ones((j, 3)))
    anim_shapes = [str(n) for n in anim.GetBlendShapesAttr().Get() or []]
    w = at(anim.GetBlendShapeWeightsAttr(), _np, None)
    if w is None:
        w = np.zeros((len(key_codes), len(anim_shapes)))
    return Clip(key_codes / tps, names, t, r, s, tuple(anim_shapes), w)


def _blend_shapes(stage, binding, mesh_names):
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    shapes = []
    for name, path in zip(mesh_names, targets):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        idx = bs.GetPointIndicesAttr().Get()
        normals = bs.GetNormalOffsetsAttr().Get()
        between = []
        for ib in bs.GetInbetweens():
            ib_normals = ib.GetNormalOffsets()
            between.append(Inbetween(ib.GetWeight(), _np(ib.GetOffsets(), np.float32),
                                     None if not ib_normals else _np(ib_normals, np.float32)))
        offsets = bs.GetOffsetsAttr().Get()
        shapes.append(BlendShape(name, None if offsets is None else _np(offsets, np.float32),
                                 None if not idx else _np(idx, np.int32),
                                 None if not normals else _np(normals, np.float32), tuple(between)))
    return shapes


def load_rigs(asset):
    """Every skinned point-based prim of ``asset`` as a Rig (USD evaluated at every time code)."""
    stage = Usd.Stage.Open(str(asset))
    tps = stage.GetTimeCodesPerSecond()
    codes = np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 1)
    cache = UsdSkel.Cache()
    rigs = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, Usd.TraverseInstanceProxies())
        for binding in cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies()):
            skel = binding.GetSkeleton()
            skq = cache.GetSkelQuery(skel)
            joint_names = [str(j) for j in skq.GetJointOrder()]
            parents = np.array(skq.GetTopology().GetParentIndices(), dtype=np.int64)
            bind = skel.GetBindTransformsAttr().Get()
            rest = skel.GetRestTransformsAttr().Get()
            count = len(joint_names)
            skeleton = Skeleton(joint_names, parents,
                                _matrices(bind) if bind else np.tile(np.eye(4), (count, 1, 1)),
                                _matrices(rest) if rest else np.tile(np.eye(4), (count, 1, 1)))
            anim_query = skq.GetAnimQuery()
            for sq in binding.GetSkinningTargets():
                gprim = sq.GetPrim()
                if not gprim.IsA(UsdGeom.PointBased):
                    continue  # rigidly deformed xformables (Sphere, Cube, ...) have no points
                api = UsdSkel.BindingAPI(gprim)
                mesh_shapes = [str(n) for n in (sq.GetBlendShapeOrder() or [])]
                clip = (_clip(UsdSkel.Animation(anim_query.GetPrim()), tps) if anim_query
                        else Clip([0.0], (), np.zeros((1, 0, 3)), np.zeros((1, 0, 4))))
                points = _np(UsdGeom.PointBased(gprim).GetPointsAttr().Get(), np.float32)
                v = points.shape[0]
                if sq.HasJointInfluences():
                    idx, w = sq.ComputeVaryingJointInfluences(v)
                    k = sq.GetNumInfluencesPerComponent()
                    idx = np.array(idx, dtype=np.int64).reshape(v, k)
                    w = np.array(w, dtype=np.float32).reshape(v, k)
                    order = sq.GetJointOrder()
                    if order:  # the mesh's own skel:joints → skeleton joint index
                        to_skel = np.array([joint_names.index(str(n)) for n in order])
                        idx = to_skel[idx]
                    idx = skeleton.input_to_sorted[idx].astype(np.int32)
                else:
                    idx = np.zeros((v, 1), np.int32)
                    w = np.zeros((v, 1), np.float32)
                faces = normals = normal_points = None
                if gprim.IsA(UsdGeom.Mesh):
                    mesh = UsdGeom.Mesh(gprim)
                    counts = mesh.GetFaceVertexCountsAttr().Get()
                    fvi = mesh.GetFaceVertexIndicesAttr().Get()
                    faces = _triangulate(counts, fvi)
                    n = mesh.GetNormalsAttr().Get()
                    if n:
                        normals = _np(n, np.float32)
                        interp = mesh.GetNormalsInterpolation()
                        normal_points = np.arange(v) if interp == "vertex" else np.array(fvi, dtype=np.int64)
                        if normal_points.shape[0] != normals.shape[0]:
                            normals = normal_points = None
                xf_cache = UsdGeom.XformCache()
                skel_to_world, usd_skin = [], []
                for c in codes:
                    xf_cache.SetTime(Usd.TimeCode(c))
                    skel_to_world.append(np.array(xf_cache.GetLocalToWorldTransform(skel.GetPrim())).T)
                    usd_skin.append(_matrices(skq.ComputeSkinningTransforms(Usd.TimeCode(c)))[skeleton.order])
                shapes = _blend_shapes(stage, api, mesh_shapes) if sq.HasBlendShapes() else []
                weights = np.zeros((len(codes), len(shapes)))
                if shapes and anim_query:
                    mapper = sq.GetBlendShapeMapper()
                    for f, c in enumerate(codes):
                        anim_w = anim_query.ComputeBlendShapeWeights(Usd.TimeCode(c))
                        weights[f] = np.array(mapper.Remap(anim_w) if mapper else anim_w)
                rigs.append(Rig(
                    asset=str(asset), prim_path=str(gprim.GetPath()), points=points, faces=faces,
                    normals=normals, normal_points=normal_points, skeleton=skeleton, clip=clip,
                    indices=idx, weights=w, geom_bind=np.array(sq.GetGeomBindTransform()).T,
                    method="dqs" if sq.GetSkinningMethod() == UsdSkel.Tokens.dualQuaternion else "lbs",
                    time_codes=codes, seconds=codes / tps, skel_to_world=np.stack(skel_to_world),
                    usd_skinning=np.stack(usd_skin), blend_shapes=shapes, blend_shape_weights=weights,
                ))
    return rigs


def bake_reference(asset):
    """UsdSkel.BakeSkinning on an anonymous layer over ``asset``: prim path → (points (F, V, 3),
    normals (F, N, 3) or None), both in world space, at every time code of the stage."""
    source = Usd.Stage.Open(str(asset))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(str(asset))
    # Stage metadata lives on the root layer only: copy the asset's time range and rate.
    layer.startTimeCode = source.GetStartTimeCode()
    layer.endTimeCode = source.GetEndTimeCode()
    layer.timeCodesPerSecond = source.GetTimeCodesPerSecond()
    stage = Usd.Stage.Open(layer)
    stage.SetEditTarget(Usd.EditTarget(layer))
    codes = np.arange(stage.GetStartTimeCode(), stage.GetEndTimeCode() + 1)
    if not UsdSkel.BakeSkinning(stage.Traverse()):
        raise RuntimeError(f"UsdSkel.BakeSkinning failed on {asset}")
    out = {}
    xf_cache = UsdGeom.XformCache()
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.PointBased):
            continue
        pb = UsdGeom.PointBased(prim)
        pts, nrm = [], []
        for c in codes:
            xf_cache.SetTime(Usd.TimeCode(c))
            m = np.array(xf_cache.GetLocalToWorldTransform(prim))  # row-vector local → world
            p = _np(pb.GetPointsAttr().Get(Usd.TimeCode(c)))
            pts.append(p @ m[:3, :3] + m[3, :3])
            n = pb.GetNormalsAttr().Get(Usd.TimeCode(c))
            if n:
                # Normals go by the inverse transpose of the row-vector 3×3 (then renormalized).
                nw = _np(n) @ np.linalg.inv(m[:3, :3]).T
                nrm.append(nw / np.linalg.norm(nw, axis=1, keepdims=True))
        out[str(prim.GetPath())] = (np.stack(pts), np.stack(nrm) if nrm else None)
    return out


def usd_skin_points(method, geom_bind, skin_xforms, indices, weights, points):
    """UsdSkel.SkinPoints on one frame: ``skin_xforms`` (J, 4, 4) column-vector in the order the
    indices use. Returns (V, 3) float32 points in skeleton space."""
    token = UsdSkel.Tokens.dualQuaternion if method == "dqs" else UsdSkel.Tokens.classicLinear
    xforms = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(skin_xforms.transpose(0, 2, 1)))
    pts = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32))
    ok = UsdSkel.SkinPoints(token, Gf.Matrix4d(geom_bind.T.tolist()), xforms,
                            Vt.IntArray.FromNumpy(np.ascontiguousarray(indices, dtype=np.int32).ravel()),
                            Vt.FloatArray.FromNumpy(np.ascontiguousarray(weights, dtype=np.float32).ravel()),
                            indices.shape[1], pts)
    if not ok:
        raise RuntimeError("UsdSkel.SkinPoints failed")
    return np.array(pts, dtype=np.float32)

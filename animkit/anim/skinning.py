"""Skinning (RTR4 §4.4): linear blend (eq. 4.59), dual quaternion (Kavan et al. 2008) and
center-of-rotation (Le & Hodgins 2016) skinning, as pure functions of arrays.

Shared contract of ``lbs``, ``dqs`` and ``cor``:

- ``points`` (V, 3) in the bind pose (world space of the bind transforms; for USD: the mesh
  points after geomBindTransform), ``indices``/``weights`` (V, k), ``skin_xforms`` (J, 4, 4) or
  (F, J, 4, 4) column-vector skinning transforms B_i(t) M_i⁻¹.
- Result (V, 3) or (F, V, 3) in the points' dtype (float32 stays float32). With ``normals``
  (V, 3) the result is a tuple ``(points, normals)``, the normals unit length.
- Weights are used as given, like UsdSkel (no renormalization, negative weights allowed);
  ``normalize_weights=True`` rescales each vertex's weights to sum to 1 first.
- Bad input raises InputError naming the offending vertex (indices out of range, NaN weights,
  shape mismatches).

How the work is organised (the same for the three methods): a *plan* of the influences is built
once and memoized (keyed by a digest of indices, weights and joint count): joints that no
vertex uses are dropped, zero-weight slots vanish, vertices with a single non-zero influence are
grouped by joint and take a rigid path (one small product per joint), and the others become a
dense ``(V_multi, J_used)`` weight matrix. Per call, every frame's blend is then one matrix
product: for LBS of the points' features ``[w·p, w]`` with the joints' 3×4 matrices (so the
blended matrices are never formed), for DQS/CoR of the weights with the joints' (dual)
quaternions, one product per group of vertices sharing a largest-weight joint so the antipodal
sign flips against that joint are part of the matrix. ``animkit bench skin`` measures this
against gathering the k influences per vertex (see the benchmark's "blend strategy" table).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib

import numpy as np

from animkit.anim.influences import check_influences, normalize_weights as _normalize
from animkit.errors import InputError
from animkit.math import dualquat, quat, xform

#: Rigid-joint test of DQS: a joint whose 3×3 is a rotation to within this (relative) bound
#: skips the scale/shear blend; float32 round-off of composed TRS matrices is ~1e-7.
RIGID_TOLERANCE = 1e-6

#: Temporary arrays of one frame chunk hold about this many floats (bounds memory for long F).
_CHUNK_FLOATS = 1 << 22


# ---------------------------------------------------------------------------------------------
# input checks


def _points(points, name="points"):
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name}: expected shape (V, 3), got {p.shape}")
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    if not np.isfinite(p).all():
        raise InputError(f"{name}: vertex {int(np.argwhere(~np.isfinite(p))[0, 0])} is not finite")
    return p


def _xforms(skin_xforms):
    m = np.asarray(skin_xforms, dtype=np.float64)
    if m.ndim not in (3, 4) or m.shape[-2:] != (4, 4):
        raise InputError(f"skin_xforms: expected shape (J, 4, 4) or (F, J, 4, 4), got {m.shape}")
    return m


def _normals(normals, count, dtype):
    if normals is None:
        return None
    n = np.asarray(normals, dtype=dtype)
    if n.shape != (count, 3):
        raise InputError(f"normals: expected shape ({count}, 3) (one per point), got {n.shape}")
    return n


# ---------------------------------------------------------------------------------------------
# the influence plan


@dataclasses.dataclass(frozen=True, eq=False)
class SkinPlan:
    """Sparse structure of a set of influences (see the module docstring)."""

    vertex_count: int
    joints: np.ndarray          # (Ju,) joints used by some vertex with a non-zero weight
    single: np.ndarray          # (Vs,) vertices with one non-zero influence, sorted by joint
    single_weight: np.ndarray   # (Vs,) that weight
    single_bounds: np.ndarray   # (Ju + 1,) single[single_bounds[j]:single_bounds[j+1]] use joints[j]
    multi: np.ndarray           # (Vm,) the other vertices (≥ 2 non-zero influences)
    multi_weights: np.ndarray   # (Vm, Ju) float64 dense weights (summed over repeated slots)
    pivot: np.ndarray           # (Vm,) compact joint of each multi vertex's largest |weight|
    pivot_groups: tuple         # ((compact joint, row indices into multi), ...)


_PLANS: "collections.OrderedDict[bytes, SkinPlan]" = collections.OrderedDict()
_PLAN_CACHE_SIZE = 16


def digest(*arrays) -> bytes:
    """A digest of arrays' dtypes, shapes and bytes (the memoization key of plans)."""
    h = hashlib.blake2b(digest_size=20)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.view(np.uint8).reshape(-1) if a.size else b"")
    return h.digest()


def skin_plan(indices, weights, joint_count, *, normalize_weights=False, vertex_count=None) -> SkinPlan:
    """The (memoized) SkinPlan of validated influences; raises InputError on bad input."""
    idx, w = check_influences(indices, weights, joint_count=joint_count, vertex_count=vertex_count)
    key = digest(idx, w, np.array([joint_count, normalize_weights]))
    plan = _PLANS.get(key)
    if plan is not None:
        _PLANS.move_to_end(key)
        return plan
    w = w.astype(np.float64)
    if normalize_weights:
        w = _normalize(w)
    v = idx.shape[0]
    nonzero = w != 0
    joints = np.unique(idx[nonzero])
    compact = np.zeros(max(joint_count, 1), dtype=np.int64)
    compact[joints] = np.arange(joints.size)
    count = nonzero.sum(axis=1)
    # A vertex listing one joint in several slots is still single-influence: count distinct.
    first = np.where(nonzero, idx, -1).max(axis=1)
    same = np.where(nonzero, idx == first[:, None], True).all(axis=1)
    is_single = (count >= 1) & same
    single = np.flatnonzero(is_single)
    single_joint = compact[first[single]]
    order = np.argsort(single_joint, kind="stable")
    single, single_joint = single[order], single_joint[order]
    single_weight = w[single].sum(axis=1)
    bounds = np.searchsorted(single_joint, np.arange(joints.size + 1))
    multi = np.flatnonzero(~is_single & (count > 0))
    dense = np.zeros((multi.size, joints.size))
    rows = np.repeat(np.arange(multi.size), idx.shape[1])
    np.add.at(dense, (rows, compact[idx[multi]].reshape(-1)), w[multi].reshape(-1))
    pivot = np.argmax(np.abs(dense), axis=1) if multi.size else np.zeros(0, dtype=np.int64)
    groups = tuple((int(j), np.flatnonzero(pivot == j)) for j in np.unique(pivot))
    plan = SkinPlan(v, joints, single, single_weight, bounds, multi, dense, pivot, groups)
    for a in (joints, single, single_weight, bounds, multi, dense, pivot):
        a.flags.writeable = False
    _PLANS[key] = plan
    if len(_PLANS) > _PLAN_CACHE_SIZE:
        _PLANS.popitem(last=False)
    return plan


def _prepare(points, indices, weights, skin_xforms, normals, normalize_weights):
    p = _points(points)
    m = _xforms(skin_xforms)
    plan = skin_plan(indices, weights, m.shape[-3], normalize_weights=normalize_weights, vertex_count=p.shape[0])
    n = _normals(normals, p.shape[0], p.dtype)
    single_frame = m.ndim == 3
    m = m[None] if single_frame else m
    return p, m[:, plan.joints], plan, n, single_frame


def _chunks(frames, per_frame):
    step = max(1, _CHUNK_FLOATS // max(per_frame, 1))
    return [slice(s, min(s + step, frames)) for s in range(0, frames, step)]


def _finish(out, out_n, single_frame):
    if out_n is not None:
        length = np.linalg.norm(out_n, axis=-1, keepdims=True)
        out_n /= np.where(length > 0, length, 1)
    if single_frame:
        out = out[0]
        out_n = None if out_n is None else out_n[0]
    return out if out_n is None else (out, out_n)


# ---------------------------------------------------------------------------------------------
# linear blend skinning


def _lbs_multi(p, plan, mats, dtype):
    """Σ_j w_vj (A_j p_v + t_j) for the multi-influence vertices: one product (Vm, 4Ju) @
    (4Ju, 3F) of the points' weighted homogeneous features with the joints' 3×4 matrices.
    ``mats`` (F, Ju, 3, 4) (or (F, Ju, 3, 3) with p the normals)."""
    frames, joints, _, width = mats.shape
    feats = (plan.multi_weights[:, :, None] * (p[plan.multi] if width == 3 else
             np.concatenate([p[plan.multi], np.ones((plan.multi.size, 1), p.dtype)], 1))[:, None, :])
    feats = feats.reshape(plan.multi.size, joints * width).astype(dtype)
    x = mats.transpose(1, 3, 0, 2).reshape(joints * width, frames * 3).astype(dtype)
    return (feats @ x).reshape(plan.multi.size, frames, 3).transpose(1, 0, 2)


def _rigid_single(out, p, plan, mats, dtype, *, homogeneous):
    """Single-influence vertices: w (A_j p + t_j), one (Vs_j, 4) @ (4, 3F) product per joint."""
    frames = mats.shape[0]
    for j in range(plan.joints.size):
        rows = plan.single[plan.single_bounds[j]:plan.single_bounds[j + 1]]
        if rows.size == 0:
            continue
        w = plan.single_weight[plan.single_bounds[j]:plan.single_bounds[j + 1], None]
        x = mats[:, j, :3, :3].transpose(2, 0, 1).reshape(3, frames * 3)
        r = (p[rows] * w.astype(p.dtype)).astype(dtype) @ x.astype(dtype)
        r = r.reshape(rows.size, frames, 3)
        if homogeneous:
            r = r + w[:, :, None] * mats[None, :, j, :3, 3]
        out[:, rows] = r.transpose(1, 0, 2)


def lbs(points, indices, weights, skin_xforms, *, normals=None, normalize_weights=False):
    """Linear blend skinning, eq. 4.59: u = Σ wᵢ Bᵢ(t) Mᵢ⁻¹ p (see the module docstring for the
    shared contract). Normals are blended with each joint's inverse-transpose 3×3 (equal to the
    rotation for rigid joints, correct for scaled or sheared ones, §4.1.7) and renormalized."""
    p, m, plan, n, single_frame = _prepare(points, indices, weights, skin_xforms, normals, normalize_weights)
    dtype = p.dtype
    frames = m.shape[0]
    out = np.zeros((frames, plan.vertex_count, 3), dtype)
    out_n = None if n is None else np.zeros((frames, plan.vertex_count, 3), dtype)
    for chunk in _chunks(frames, plan.vertex_count * 6 + plan.joints.size * 24):
        mc = m[chunk]
        _rigid_single(out[chunk], p, plan, mc, dtype, homogeneous=True)
        if plan.multi.size:
            out[chunk, plan.multi] = _lbs_multi(p, plan, mc[..., :3, :], dtype)
        if n is not None:
            nm = xform.normal_matrix(mc)
            _rigid_single(out_n[chunk], n, plan, nm, dtype, homogeneous=False)
            if plan.multi.size:
                out_n[chunk, plan.multi] = _lbs_multi(n, plan, nm, dtype)
    return _finish(out, out_n, single_frame)


# ---------------------------------------------------------------------------------------------
# rotations of the joints and their per-vertex blend


def _polar(a):
    """A = R S with R a rotation and S symmetric positive definite (``a`` (..., 3, 3))."""
    u, sigma, vt = np.linalg.svd(a)
    r = u @ vt
    s = np.swapaxes(vt, -1, -2) @ (sigma[..., None] * vt)
    return r, s


def _joint_rotations(m):
    """Each joint's rotation R (F, Ju, 3, 3) and, when any joint scales or shears, the
    symmetric stretch S with A = R S (USD's DQS factorization), else None."""
    a = m[..., :3, :3]
    gram = np.swapaxes(a, -1, -2) @ a
    rigid = np.abs(gram - np.eye(3)).max() <= RIGID_TOLERANCE
    if rigid:
        return a, None
    r, s = _polar(a)
    return r, s


def _blend_by_pivot(plan, values):
    """Per multi vertex Σ_j w_vj s_j values_j, values (F, Ju, C), with s_j = ±1 so that each
    joint's quaternion lies in the hemisphere of the vertex's largest-weight joint (the
    antipodality rule of Kavan et al.). One (Vg, Ju) @ (Ju, F·C) product per pivot group.
    ``values[..., :4]`` must be the (real) quaternion. Returns (F, Vm, C)."""
    frames, joints, comps = values.shape
    out = np.empty((frames, plan.multi.size, comps), values.dtype)
    for j, rows in plan.pivot_groups:
        sign = np.where(np.einsum("fjc,fc->fj", values[..., :4], values[:, j, :4]) < 0, -1.0, 1.0)
        flipped = (values * sign[..., None].astype(values.dtype)).transpose(1, 0, 2).reshape(joints, frames * comps)
        blended = plan.multi_weights[rows].astype(values.dtype) @ flipped
        out[:, rows] = blended.reshape(rows.size, frames, comps).transpose(1, 0, 2)
    return out


def _stretch_blend(p, plan, stretch, dtype):
    """Σ_j w_vj S_j p_v (USD: scale/shear blended linearly, applied before the rigid part), for
    single (rows) and multi vertices: reuses the LBS product with zero translations."""
    out = np.zeros((stretch.shape[0], plan.vertex_count, 3), dtype)
    _rigid_single(out, p, plan, stretch, dtype, homogeneous=False)
    if plan.multi.size:
        out[:, plan.multi] = _lbs_multi(p, plan, stretch, dtype)
    return out


def _stretch_normals(n, plan, stretch, dtype):
    """Normals through the blended stretch: S_v⁻¹ n (S symmetric: its own inverse transpose)."""
    inv = xform.normal_matrix(_stretch_blend_matrices(plan, stretch))  # (F, V, 3, 3)
    return np.einsum("fvik,vk->fvi", inv, n).astype(dtype)


def _stretch_blend_matrices(plan, stretch):
    frames = stretch.shape[0]
    flat = stretch.reshape(frames, -1, 9)
    out = np.zeros((frames, plan.vertex_count, 9))
    for j in range(plan.joints.size):
        rows = plan.single[plan.single_bounds[j]:plan.single_bounds[j + 1]]
        w = plan.single_weight[plan.single_bounds[j]:plan.single_bounds[j + 1]]
        out[:, rows] = w[None, :, None] * flat[:, j, None, :]
    if plan.multi.size:
        out[:, plan.multi] = np.einsum("vj,fjc->fvc", plan.multi_weights, flat)
    return out.reshape(frames, plan.vertex_count, 3, 3)


# ---------------------------------------------------------------------------------------------
# dual quaternion skinning


def dqs(points, indices, weights, skin_xforms, *, normals=None, normalize_weights=False):
    """Dual quaternion skinning (Kavan et al. 2008, DLB) the way UsdSkel does it: each joint's
    3×3 is factored A = R S; the stretches S are blended linearly and applied first, then the
    normalized blend of the joints' rigid dual quaternions (R, t), each flipped into the
    hemisphere of the vertex's largest-weight joint. Normals: S⁻¹ first, then the rotation.
    See the module docstring for the shared contract."""
    p, m, plan, n, single_frame = _prepare(points, indices, weights, skin_xforms, normals, normalize_weights)
    dtype = p.dtype
    frames = m.shape[0]
    out = np.zeros((frames, plan.vertex_count, 3), dtype)
    out_n = None if n is None else np.zeros((frames, plan.vertex_count, 3), dtype)
    for chunk in _chunks(frames, plan.vertex_count * 24 + plan.joints.size * 24):
        mc = m[chunk]
        rot, stretch = _joint_rotations(mc)
        if stretch is None:
            src = np.broadcast_to(p, (mc.shape[0],) + p.shape)
        else:
            src = _stretch_blend(p, plan, stretch, np.float64)
        # Single-influence vertices: the joint's own rigid transform (normalizing a blend of one
        # dual quaternion gives it back), applied to the already stretched points.
        for j in range(plan.joints.size):
            rows = plan.single[plan.single_bounds[j]:plan.single_bounds[j + 1]]
            if rows.size:
                out[chunk, rows] = np.einsum("fik,fvk->fvi", rot[:, j], src[:, rows]) + mc[:, None, j, :3, 3]
        if plan.multi.size:
            dq = dualquat.from_rigid(quat.from_matrix(rot), mc[..., :3, 3])  # (F, Ju, 8)
            blended = _blend_by_pivot(plan, dq)  # transform_points normalizes it
            out[chunk, plan.multi] = dualquat.transform_points(blended, src[:, plan.multi])
        if n is not None:
            nsrc = (np.broadcast_to(n, (mc.shape[0],) + n.shape) if stretch is None
                    else _stretch_normals(n, plan, stretch, np.float64))
            for j in range(plan.joints.size):
                rows = plan.single[plan.single_bounds[j]:plan.single_bounds[j + 1]]
                if rows.size:
                    out_n[chunk, rows] = np.einsum("fik,fvk->fvi", rot[:, j], nsrc[:, rows])
            if plan.multi.size:
                out_n[chunk, plan.multi] = quat.rotate(blended[..., :4], nsrc[:, plan.multi])
    return _finish(out, out_n, single_frame)



# ---------------------------------------------------------------------------------------------
# center-of-rotation skinning


def _check_centers(centers, count):
    c = np.asarray(centers, dtype=np.float64)
    if c.shape != (count, 3):
        raise InputError(f"centers: expected shape ({count}, 3) (one per point, NaN for none), got {c.shape}")
    partial = np.isnan(c).any(axis=1) & ~np.isnan(c).all(axis=1)
    if partial.any() or np.isinf(c).any():
        v = int(np.flatnonzero(partial | np.isinf(c).any(axis=1))[0])
        raise InputError(f"centers: vertex {v} is {c[v].tolist()}; expected a finite point or all NaN")
    return c


def cor(points, indices, weights, skin_xforms, centers, *, normals=None, normalize_weights=False):
    """Center-of-rotation skinning (Le & Hodgins 2016): v' = R(q)(v − p*) + LBS(p*), q the blend
    of the joints' rotation quaternions, each flipped into the hemisphere of the vertex's
    largest-weight joint (its norm does not matter: the rotation is exact for any non-zero q).
    ``centers`` (V, 3) from ``animkit.anim.cor.centers_of_rotation``; a NaN row (single-joint
    vertices, vertices whose weights match no triangle) is skinned by LBS. Normals rotate by
    R(q) (LBS normals where LBS is used). See the module docstring for the shared contract."""
    p, m, plan, n, single_frame = _prepare(points, indices, weights, skin_xforms, normals, normalize_weights)
    c = _check_centers(centers, p.shape[0])
    dtype = p.dtype
    use = np.zeros(p.shape[0], dtype=bool)
    use[plan.multi] = np.isfinite(c[plan.multi]).all(axis=1)
    in_multi = use[plan.multi]
    rows = plan.multi[in_multi]
    # LBS(p*) for CoR vertices and LBS(v) for the rest is one LBS over the substituted points.
    q_points = p.copy()
    q_points[rows] = c[rows]
    offsets = (p[rows] - c[rows]).astype(dtype)
    frames = m.shape[0]
    out = np.zeros((frames, plan.vertex_count, 3), dtype)
    out_n = None if n is None else np.zeros((frames, plan.vertex_count, 3), dtype)
    for chunk in _chunks(frames, plan.vertex_count * 12 + plan.joints.size * 24):
        mc = m[chunk]
        _rigid_single(out[chunk], q_points, plan, mc, dtype, homogeneous=True)
        if n is not None:
            _rigid_single(out_n[chunk], n, plan, xform.normal_matrix(mc), dtype, homogeneous=False)
        if not plan.multi.size:
            continue
        out[chunk, plan.multi] = _lbs_multi(q_points, plan, mc[..., :3, :], dtype)
        if n is not None:
            out_n[chunk, plan.multi] = _lbs_multi(n, plan, xform.normal_matrix(mc), dtype)
        if not rows.size:
            continue
        rot, _ = _joint_rotations(mc)
        q = _blend_by_pivot(plan, quat.from_matrix(rot).astype(dtype))[:, in_multi]
        # Weights that cancel leave no rotation: those vertices keep their LBS position.
        ok = np.einsum("fvc,fvc->fv", q, q) > 0
        if not ok.all():
            q = np.where(ok[..., None], q, np.array([0, 0, 0, 1], dtype))
        rotated = quat.rotate(q, offsets)
        out[chunk, rows] += np.where(ok[..., None], rotated, 0)
        if n is not None:
            out_n[chunk, rows] = np.where(ok[..., None], quat.rotate(q, n[rows]), out_n[chunk, rows])
    return _finish(out, out_n, single_frame)

"""LBS, DQS and CoR skinning: the equations on random rigs, the shared contract, bad input."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.anim.skinning import cor, dqs, lbs
from animkit.errors import InputError
from animkit.math import quat, xform


def _rig(seed, v=200, j=6, k=3, frames=3, scale=False, dtype=np.float32):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(v, 3)).astype(dtype)
    indices = rng.integers(0, j, (v, k)).astype(np.int32)
    weights = rng.random((v, k)).astype(dtype)  # float32 weights sum to 1 only to ~1e-7
    weights[: v // 4, 1:] = 0  # a quarter of the vertices have one influence
    weights /= weights.sum(1, keepdims=True)
    rotations = quat.normalize(rng.normal(size=(frames, j, 4)))
    scales = rng.uniform(0.5, 2.0, (frames, j, 3)) if scale else None
    xforms = xform.compose_trs(rng.normal(size=(frames, j, 3)), rotations, scales)
    return points, indices, weights, xforms


def _lbs_reference(points, indices, weights, xforms):
    """Eq. 4.59 written out: Σ_k w_k (M[idx_k] p), gathered per vertex (slow, obvious)."""
    hom = np.concatenate([points.astype(np.float64), np.ones((len(points), 1))], 1)
    per = np.einsum("fvkij,vj->fvki", xforms[:, indices], hom)[..., :3]
    return np.einsum("vk,fvki->fvi", weights.astype(np.float64), per)


def _tolerance(dtype):
    # float32 points through float32 products of ~10 terms of size ~10: ~1e-5 absolute;
    # float64: round-off only.
    return 2e-5 if dtype == np.float32 else 1e-11


@given(st.integers(0, 10_000))
def test_lbs_is_equation_4_59(seed):
    points, indices, weights, xforms = _rig(seed, scale=True, dtype=np.float64)
    np.testing.assert_allclose(lbs(points, indices, weights, xforms),
                               _lbs_reference(points, indices, weights, xforms), atol=1e-11)


def test_lbs_keeps_dtype_and_single_frame_shape(float_dtype):
    points, indices, weights, xforms = _rig(1, dtype=float_dtype)
    many = lbs(points, indices, weights, xforms)
    one = lbs(points, indices, weights, xforms[1])
    assert many.dtype == float_dtype and one.dtype == float_dtype
    assert many.shape == (3, 200, 3) and one.shape == (200, 3)
    np.testing.assert_allclose(one, many[1], atol=_tolerance(float_dtype))
    np.testing.assert_allclose(many, _lbs_reference(points, indices, weights, xforms), atol=_tolerance(float_dtype))


@pytest.mark.parametrize("method", [lbs, dqs])
def test_one_shared_transform_moves_every_vertex_rigidly(method, float_dtype):
    # All joints with the same rigid transform: every blend reduces to it (weights sum to 1).
    points, indices, weights, xforms = _rig(2, dtype=float_dtype)
    same = np.broadcast_to(xforms[:, :1], xforms.shape)
    expected = xform.transform_points(same[:, 0][:, None], points.astype(np.float64))
    np.testing.assert_allclose(method(points, indices, weights, same), expected, atol=_tolerance(float_dtype))


def test_cor_with_shared_transform_is_rigid_too():
    points, indices, weights, xforms = _rig(3, dtype=np.float64)
    same = np.broadcast_to(xforms[:, :1], xforms.shape)
    centers = np.random.default_rng(0).normal(size=points.shape)
    expected = xform.transform_points(same[:, 0][:, None], points)
    np.testing.assert_allclose(cor(points, indices, weights, same, centers), expected, atol=1e-10)


def test_dqs_single_influence_is_the_joint_transform():
    points, indices, weights, xforms = _rig(4, dtype=np.float64)
    one = np.zeros_like(weights)
    one[:, 0] = 1
    expected = xform.transform_points(xforms[:, indices[:, 0]], points)
    np.testing.assert_allclose(dqs(points, indices, one, xforms), expected, atol=1e-10)


def test_dqs_of_two_rotations_about_one_axis_interpolates_the_angle():
    # Joint 1 rotates by θ about z through the origin; DLB of (1-w, w) is the rotation by
    # 2 atan2(w sin(θ/2), (1-w) + w cos(θ/2)) about z (the normalized quaternion blend).
    theta = 2.0
    w = np.linspace(0, 1, 11)
    points = np.tile([[1.0, 0, 0]], (11, 1))
    xforms = np.stack([np.eye(4), xform.compose_trs(np.zeros((1, 3)), quat.from_axis_angle([[0, 0, 1.0]], [theta]))[0]])
    out = dqs(points, np.tile([0, 1], (11, 1)), np.stack([1 - w, w], 1), xforms)
    phi = 2 * np.arctan2(w * np.sin(theta / 2), (1 - w) + w * np.cos(theta / 2))
    np.testing.assert_allclose(out, np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1), atol=1e-12)


def test_dqs_with_scaled_joint_scales_first_then_moves_rigidly():
    # One joint with a non-uniform scale: USD's DQS applies the blended stretch S, then R, t.
    s = np.array([2.0, 0.5, 1.5])
    q = quat.from_axis_angle([[1.0, 1, 0]], [0.7])
    m = xform.compose_trs(np.array([[1.0, 2, 3]]), q, s[None])[0]
    points = np.random.default_rng(5).normal(size=(20, 3))
    out = dqs(points, np.zeros((20, 1), np.int32), np.ones((20, 1)), m[None])
    np.testing.assert_allclose(out, xform.transform_points(m, points), atol=1e-12)


def test_lbs_normals_use_the_inverse_transpose_for_scaled_joints():
    # A plane z = x tilted 45°, scaled by 3 along x: the skinned normal is M^-T n, not M n.
    m = xform.compose_trs(np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]), np.array([[3.0, 1, 1]]))[0]
    points = np.array([[0, 0, 0], [1, 0, 1], [0, 1, 0]], float)
    normal = np.tile(np.array([-1, 0, 1]) / np.sqrt(2), (3, 1))
    out, n = lbs(points, np.zeros((3, 1), np.int32), np.ones((3, 1)), m[None], normals=normal)
    tangent = out[1] - out[0]
    assert abs(n[0] @ tangent) < 1e-12  # still perpendicular to the deformed surface
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_normals_are_unit_and_rotate_rigidly(method, float_dtype):
    points, indices, weights, xforms = _rig(6, dtype=float_dtype)
    normals = np.random.default_rng(1).normal(size=points.shape)
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(float_dtype)
    args = (points, indices, weights, xforms) + ((points.astype(np.float64),) if method == "cor" else ())
    out, n = {"lbs": lbs, "dqs": dqs, "cor": cor}[method](*args, normals=normals)
    assert n.dtype == float_dtype and n.shape == out.shape
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5 if float_dtype == np.float32 else 1e-12)
    # Single-influence vertices (the first quarter): the joint's rotation of the normal.
    rot = xforms[:, indices[:50, 0], :3, :3]
    np.testing.assert_allclose(n[:, :50], np.einsum("fvij,vj->fvi", rot, normals[:50]), atol=_tolerance(float_dtype))


def test_joints_no_vertex_uses_are_never_read():
    points, indices, weights, xforms = _rig(7, j=6)
    indices = np.where(indices == 5, 4, indices)  # joint 5 unused…
    indices[0, 2], weights[0, 2] = 3, 0.0          # …and a zero-weight slot naming joint 3
    xforms = xforms.copy()
    xforms[:, 5] = np.nan
    if not (weights[indices == 3] != 0).any():
        xforms[:, 3] = np.nan
    for method in (lbs, dqs):
        assert np.isfinite(method(points, indices, weights, xforms)).all()


def test_normalize_weights_option_rescales_each_vertex():
    points, indices, weights, xforms = _rig(8, dtype=np.float64)
    half = weights * 0.5
    np.testing.assert_allclose(lbs(points, indices, half, xforms, normalize_weights=True),
                               lbs(points, indices, weights, xforms), atol=1e-12)
    np.testing.assert_allclose(lbs(points, indices, half, xforms), 0.5 * lbs(points, indices, weights, xforms),
                               atol=1e-12)


def test_cor_with_nan_centers_is_lbs_and_with_axis_centers_rotates():
    points, indices, weights, xforms = _rig(9, dtype=np.float64)
    nan = np.full(points.shape, np.nan)
    np.testing.assert_allclose(cor(points, indices, weights, xforms, nan), lbs(points, indices, weights, xforms),
                               atol=1e-12)
    # With the center at the vertex itself, CoR is LBS of the vertex (the offset is zero).
    np.testing.assert_allclose(cor(points, indices, weights, xforms, points), lbs(points, indices, weights, xforms),
                               atol=1e-12)


def test_cor_is_rotation_about_lbs_of_center():
    # v' = R(q)(v - p*) + LBS(p*): check one multi-influence vertex by hand.
    points, indices, weights, xforms = _rig(10, dtype=np.float64, frames=1)
    centers = points + 0.3
    out = cor(points, indices, weights, xforms[0], centers)
    v = 150  # beyond the single-influence quarter
    rot = quat.from_matrix(xforms[0, indices[v], :3, :3])
    pivot = np.argmax(weights[v])
    rot = np.where((rot @ rot[pivot] < 0)[:, None], -rot, rot)
    q = (weights[v][:, None] * rot).sum(0)
    lbs_center = lbs(centers[v:v + 1], indices[v:v + 1], weights[v:v + 1], xforms[0])[0]
    np.testing.assert_allclose(out[v], quat.rotate(q, points[v] - centers[v]) + lbs_center, atol=1e-12)


@pytest.mark.parametrize("bad, message", [
    (dict(indices=np.array([[0, 9]] * 4)), "vertex 0"),
    (dict(weights=np.array([[1.0, 0], [np.nan, 0], [1, 0], [1, 0]])), "vertex 1"),
    (dict(weights=np.ones((4, 3))), "weights"),
    (dict(points=np.zeros((5, 3))), "points"),
    (dict(xforms=np.zeros((2, 3, 4))), "skin_xforms"),
])
def test_bad_input_raises_input_error_naming_it(bad, message):
    args = dict(points=np.zeros((4, 3)), indices=np.zeros((4, 2), np.int32), weights=np.tile([1.0, 0], (4, 1)),
                xforms=np.tile(np.eye(4), (2, 1, 1)))
    args.update(bad)
    for method in (lbs, dqs):
        with pytest.raises(InputError, match=message):
            method(args["points"], args["indices"], args["weights"], args["xforms"])
    with pytest.raises(InputError, match=message):
        cor(args["points"], args["indices"], args["weights"], args["xforms"], np.full(args["points"].shape, np.nan))


def test_negative_index_names_vertex():
    with pytest.raises(InputError, match="vertex 2"):
        lbs(np.zeros((3, 3)), np.array([[0], [0], [-1]]), np.ones((3, 1)), np.eye(4)[None])


@pytest.mark.parametrize("dense_joints", [10**9, -1])
def test_lbs_dense_and_block_strategies_agree_with_equation_4_59(dense_joints, monkeypatch):
    from animkit.anim import skinning

    monkeypatch.setattr(skinning, "DENSE_JOINTS", dense_joints)
    points, indices, weights, xforms = _rig(11, j=9, dtype=np.float64)
    np.testing.assert_allclose(lbs(points, indices, weights, xforms),
                               _lbs_reference(points, indices, weights, xforms), atol=1e-11)


def test_vertices_without_weights_follow_usd():
    # UsdSkel: LBS sums nothing (the origin); DQS leaves such a point where it is.
    points, indices, weights, xforms = _rig(12, dtype=np.float64)
    weights[7] = 0
    assert np.allclose(lbs(points, indices, weights, xforms)[:, 7], 0)
    np.testing.assert_allclose(dqs(points, indices, weights, xforms)[:, 7], np.broadcast_to(points[7], (3, 3)))


def test_private_soa_kernels_match_the_math_module():
    from animkit.anim.skinning import _dual_quaternion_components, _rotate_components
    from animkit.math import dualquat

    rng = np.random.default_rng(13)
    q = rng.normal(size=(5, 40, 4))
    dq = dualquat.from_rigid(q, rng.normal(size=(5, 40, 3))) * rng.uniform(0.5, 2, (5, 40, 1))  # unnormalized
    p = rng.normal(size=(40, 3))
    soa_p = p.T[:, None, :]
    np.testing.assert_allclose(_dual_quaternion_components(np.moveaxis(dq, -1, 0), soa_p),
                               dualquat.transform_points(dq, p), atol=1e-12)
    np.testing.assert_allclose(_rotate_components(np.moveaxis(q, -1, 0), soa_p), quat.rotate(q, p), atol=1e-12)


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_blend_takes_the_short_way_between_opposite_hemispheres(method):
    # Joints turned by +170° and -170° about z: their quaternions lie in opposite hemispheres
    # (q0·q1 = cos²85° − sin²85° < 0). Resolving antipodality against the pivot, the halfway
    # blend is the 180° turn (through the short 20° arc), never the 0° one the long way round.
    angles = np.radians([170.0, -170.0])
    xforms = xform.compose_trs(np.zeros((2, 3)), quat.from_axis_angle(np.tile([0, 0, 1.0], (2, 1)), angles))
    points = np.array([[1.0, 0, 0], [0, 2.0, 0]])
    indices = np.array([[0, 1], [1, 0]])
    weights = np.array([[0.6, 0.4], [0.6, 0.4]])
    args = (points, indices, weights, xforms) + ((np.zeros((2, 3)),) if method == "cor" else ())
    out = (dqs if method == "dqs" else cor)(*args)
    # First vertex (pivot +170°): 0.6 q0 + 0.4 (−q1) = (0, 0, sin 85°, 0.2 cos 85°), a turn by
    # 2 atan2(sin 85°, 0.2 cos 85°) ≈ 178°; the second (pivot −170°) mirrors it, ≈ −178°.
    phi0 = 2 * np.arctan2(np.sin(np.radians(85)), 0.2 * np.cos(np.radians(85)))
    expected0 = [np.cos(phi0), np.sin(phi0), 0]
    np.testing.assert_allclose(out[0], expected0, atol=1e-12)
    assert out[1] @ points[1] < -3.9  # the second point also turned by about 180°

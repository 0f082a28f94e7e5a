"""animkit.math.xform: TRS round trips, inverses, normal matrices, rotation_between (4.57–4.58).

Tolerances: float64 1e-12 and float32 2e-6 on quantities of order 1 (see
``reference.tolerance``); matrices with scale s are compared relative to s.
"""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from animkit.errors import InputError
from animkit.math import quat, xform

from .reference import (
    DTYPES, LD, ld_from_axis_angle, ld_to_matrix, nearly_opposite_pair, rotation_angle_error, tolerance,
    vector_angle, vectors,
)

dtypes = pytest.mark.parametrize("dtype", DTYPES)


@st.composite
def trs(draw, max_rows=6):
    """(translation, unit quaternion, scale) batches from a seed: scales in ±[0.1, 10].

    Drawn from a seeded generator rather than element by element: hypothesis then explores
    seeds and sizes quickly, and the edge cases (mirrors, half turns) have their own tests.
    """
    n = draw(st.integers(1, max_rows))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.uniform(-100, 100, (n, 3))
    s = rng.uniform(0.1, 10, (n, 3)) * rng.choice([-1.0, 1.0], (n, 3))
    return t, q, s


@dtypes
@given(parts=trs())
def test_compose_trs_is_translation_times_rotation_times_scale(dtype, parts):
    t, q, s = (p.astype(dtype) for p in parts)
    m = xform.compose_trs(t, q, s)
    assert m.dtype == dtype and m.shape == (len(q), 4, 4)
    want = np.zeros((len(q), 4, 4))
    want[:, :3, :3] = Rotation.from_quat(q.astype(np.float64)).as_matrix() * s[:, None, :]
    want[:, :3, 3] = t
    want[:, 3, 3] = 1
    # Entries scale with |s| ≤ 10: the rotation tolerance times 10.
    np.testing.assert_allclose(m, want, atol=10 * tolerance(dtype), rtol=tolerance(dtype))


def test_compose_trs_defaults_to_unit_scale_and_accepts_a_scalar():
    q = quat.from_axis_angle([0.0, 0, 1], 0.5)
    np.testing.assert_array_equal(xform.compose_trs([1.0, 2, 3], q), xform.compose_trs([1.0, 2, 3], q, [1.0, 1, 1]))
    np.testing.assert_array_equal(xform.compose_trs([1.0, 2, 3], q, 2.0), xform.compose_trs([1.0, 2, 3], q, [2.0, 2, 2]))


@dtypes
@given(parts=trs())
def test_decompose_trs_rebuilds_the_matrix_and_finds_the_rotation(dtype, parts):
    t, q, s = (p.astype(dtype) for p in parts)
    m = xform.compose_trs(t, q, s)
    t2, q2, s2 = xform.decompose_trs(m)
    assert t2.dtype == q2.dtype == s2.dtype == dtype
    np.testing.assert_allclose(xform.compose_trs(t2, q2, s2), m, atol=20 * tolerance(dtype), rtol=tolerance(dtype))
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(np.abs(s2), np.abs(s), rtol=4 * tolerance(dtype))
    # With positive scales the decomposition is the one that was composed (up to q's sign).
    # Two negative scales are a half turn, not a mirror, so they come back positive with a
    # different rotation; a mirror (odd number of negative scales) goes into a negative x scale.
    positive = (s > 0).all(-1)
    assert rotation_angle_error(q2[positive], q[positive]).max(initial=0) <= 10 * tolerance(dtype)
    mirrored = np.prod(np.sign(s), axis=-1) < 0
    assert (s2[mirrored, 0] < 0).all() and (s2[mirrored, 1:] > 0).all()
    assert (s2[~mirrored] > 0).all()


def test_decompose_trs_rejects_zero_scale_and_projections():
    m = np.eye(4)
    m[:, 1] = 0
    with pytest.raises(InputError, match="m: .*zero"):
        xform.decompose_trs(m)
    p = np.eye(4)
    p[3, 2] = -1
    with pytest.raises(InputError, match=r"m: last row is not \(0, 0, 0, 1\)"):
        xform.decompose_trs(p)


@dtypes
@given(parts=trs())
def test_affine_inverse_undoes_the_transform(dtype, parts):
    m = xform.compose_trs(*(p.astype(dtype) for p in parts))
    inv = xform.affine_inverse(m)
    assert inv.dtype == dtype
    # |t| ≤ 100 and scales in [0.1, 10]: m⁻¹ m = I up to cond(A) · |t| · eps ≈ 1e4 eps.
    np.testing.assert_allclose(inv @ m, np.broadcast_to(np.eye(4), m.shape), atol=1e4 * np.finfo(dtype).eps)
    np.testing.assert_allclose(inv.astype(np.float64), np.linalg.inv(m.astype(np.float64)),
                               atol=1e4 * np.finfo(dtype).eps, rtol=1e3 * np.finfo(dtype).eps)


def test_affine_inverse_rejects_singular_and_non_affine_matrices():
    singular = np.stack([np.eye(4), np.diag([1.0, 0, 1, 1])])
    with pytest.raises(InputError, match=r"m: linear part .* singular .* at index \(1,\)"):
        xform.affine_inverse(singular)
    with pytest.raises(InputError, match=r"m: last row"):
        xform.affine_inverse(np.ones((4, 4)))


def test_affine_inverse_accepts_tiny_but_regular_scales():
    m = xform.compose_trs([1.0, 2, 3], [0.0, 0, 0, 1], [1e-6, 1e-6, 1e-6])
    np.testing.assert_allclose(xform.affine_inverse(m) @ m, np.eye(4), atol=1e-9)


@dtypes
@given(parts=trs(), tangent=vectors(max_rows=1), normal=vectors(max_rows=1))
def test_normal_matrix_keeps_normals_perpendicular_to_transformed_surfaces(dtype, parts, tangent, normal):
    m = xform.compose_trs(*(p.astype(dtype) for p in parts))
    nm = xform.normal_matrix(m)
    assert nm.shape == m.shape[:-2] + (3, 3) and nm.dtype == dtype
    np.testing.assert_allclose(nm, np.linalg.inv(m[:, :3, :3].astype(np.float64)).transpose(0, 2, 1),
                               rtol=1e3 * np.finfo(dtype).eps, atol=1e3 * np.finfo(dtype).eps)
    # A tangent perpendicular to the normal stays perpendicular to it after transforming the
    # tangent by A and the normal by A⁻ᵀ (§4.1.7): (A u)·(A⁻ᵀ n) = u·n = 0.
    n = normal[0] / np.linalg.norm(normal[0])
    u = tangent[0] - np.dot(tangent[0], n) * n
    moved_u = xform.transform_vectors(m.astype(np.float64), u)
    moved_n = (nm.astype(np.float64) @ n)
    if np.linalg.norm(u) > 1e-3:  # a tangent parallel to the normal has no direction left
        cos = (moved_u * moved_n).sum(-1) / (np.linalg.norm(moved_u, axis=-1) * np.linalg.norm(moved_n, axis=-1))
        assert np.abs(cos).max() <= 1e3 * np.finfo(dtype).eps


def test_normal_matrix_accepts_3x3():
    a = np.diag([2.0, 4, 8])
    np.testing.assert_allclose(xform.normal_matrix(a), np.diag([0.5, 0.25, 0.125]))


@dtypes
@given(parts=trs(max_rows=3), p=vectors(max_rows=5))
def test_transform_points_and_vectors_match_homogeneous_products(dtype, parts, p):
    m = xform.compose_trs(*parts)  # float64 transforms, as by convention
    pts = p.astype(dtype) * 50
    got = xform.transform_points(m[:, None], pts)
    assert got.dtype == dtype and got.shape == (len(m), len(p), 3)
    homogeneous = np.concatenate([pts.astype(np.float64), np.ones((len(p), 1))], -1)
    want = np.einsum("mij,pj->mpi", m, homogeneous)[..., :3]
    # Coordinates up to |t| + 10·50·√3 ≈ 1e3: absolute bound tolerance · 1e3.
    np.testing.assert_allclose(got, want, atol=1e3 * tolerance(dtype))
    vec = xform.transform_vectors(m[:, None], pts)
    np.testing.assert_allclose(vec, np.einsum("mij,pj->mpi", m[:, :3, :3], pts.astype(np.float64)), atol=1e3 * tolerance(dtype))
    # One matrix for many points (the BLAS path) gives the same as the broadcast path.
    np.testing.assert_allclose(xform.transform_points(m[0], pts), got[0], atol=1e3 * tolerance(dtype))


def test_transform_points_broadcasts_frames_over_vertices():
    frames = xform.compose_trs(np.arange(12.0).reshape(4, 3), quat.from_axis_angle([0.0, 1, 0], np.arange(4.0)))
    pts = np.random.default_rng(1).normal(size=(7, 3)).astype(np.float32)
    got = xform.transform_points(frames[:, None], pts)
    assert got.shape == (4, 7, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got[2], xform.transform_points(frames[2], pts), atol=1e-6)


# --- rotation_between (eqs. 4.57–4.58) ---------------------------------------------------------


def check_rotation(r, s, t, dtype, scale=1.0):
    """r is a proper rotation taking the direction of s onto that of t."""
    r64 = r.astype(np.float64)
    eye = np.broadcast_to(np.eye(3), r64.shape)
    np.testing.assert_allclose(r64 @ np.swapaxes(r64, -1, -2), eye, atol=4 * tolerance(dtype))
    np.testing.assert_allclose(np.linalg.det(r64), 1, atol=4 * tolerance(dtype))
    moved = (r.astype(LD) @ s.astype(LD)[..., None])[..., 0]
    assert vector_angle(moved, t).max() <= 4 * tolerance(dtype) * scale


@dtypes
@given(s=vectors(), t=vectors())
def test_rotation_between_matrix_maps_s_onto_t_and_matches_the_quaternion(dtype, s, t):
    n = min(len(s), len(t))
    s, t = (s[:n] * 3).astype(dtype), t[:n].astype(dtype)
    r = xform.rotation_between(s, t)
    assert r.dtype == dtype and r.shape == (n, 3, 3)
    check_rotation(r, s, t, dtype)
    np.testing.assert_allclose(r, quat.to_matrix(quat.rotation_between(s, t)), atol=4 * tolerance(dtype))


@dtypes
@pytest.mark.parametrize("gap", [1e-9, 1e-12, 1e-15])
def test_rotation_between_matrix_nearly_opposite(dtype, gap):
    # h = 1/(1+e) with 1 + e = 5e-19 at π − 1e-9: only the |s + t|² form keeps it accurate.
    s_, t_ = nearly_opposite_pair(gap, dtype)
    r = xform.rotation_between(s_, t_)
    check_rotation(r, s_, t_, dtype)
    # Where the rounded inputs are still distinguishable from opposite (|ŝ + t̂| above a few
    # ulps), the matrix must be the exact shortest-arc rotation: axis ŝ × (ŝ + t̂), computed
    # in longdouble without cancellation, and angle between the inputs. Closer than that any
    # perpendicular axis is exact to working precision, and only the mapping above is checked.
    # (Not normalized in longdouble first: rounding unit vectors to 1e-19 would already tilt
    # an axis taken from a sum of length 1e-9 by 1e-10.)
    sl, tl = s_.astype(LD), t_.astype(LD)
    if np.sqrt(((sl + tl) ** 2).sum()) > 64 * np.finfo(dtype).eps:
        exact = ld_to_matrix(ld_from_axis_angle(np.cross(sl, sl + tl), vector_angle(s_, t_)))
        np.testing.assert_allclose(r, exact.astype(np.float64), atol=4 * tolerance(dtype))


@dtypes
def test_rotation_between_matrix_of_opposite_and_equal_vectors(dtype):
    s = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0, -0.8], [1e-30, 1, 1e-30]], dtype)
    half = xform.rotation_between(s, -s)
    check_rotation(half, s, -s, dtype)
    # A half turn about an axis ⟂ s: symmetric with trace −1.
    np.testing.assert_allclose(half, np.swapaxes(half, -1, -2), atol=tolerance(dtype))
    np.testing.assert_allclose(np.trace(half, axis1=-2, axis2=-1), -1, atol=tolerance(dtype))
    same = xform.rotation_between(s, 2 * s)
    np.testing.assert_allclose(same, np.broadcast_to(np.eye(3), same.shape), atol=tolerance(dtype))


def test_rotation_between_matrix_rejects_zero_vectors():
    with pytest.raises(InputError, match=r"^t: zero vector"):
        xform.rotation_between([1.0, 0, 0], [0.0, 0, 0])


@pytest.mark.parametrize("call", [
    lambda d: xform.compose_trs(np.zeros(3, d), np.array([0, 0, 0, 1], d), np.ones(3, d)),
    lambda d: xform.decompose_trs(np.eye(4, dtype=d))[1],
    lambda d: xform.affine_inverse(np.eye(4, dtype=d)),
    lambda d: xform.normal_matrix(np.eye(4, dtype=d)),
    lambda d: xform.rotation_between(np.array([1, 0, 0], d), np.array([0, 1, 0], d)),
])
@pytest.mark.parametrize("dtype, expected", [(np.float32, np.float32), (np.float64, np.float64), (np.int32, np.float64)])
def test_xform_keeps_float32_and_computes_everything_else_in_float64(call, dtype, expected):
    assert call(dtype).dtype == expected


def test_non_finite_matrix_spoils_only_its_own_points():
    m = np.stack([np.eye(4)] * 3)
    m[1, 0, 3] = np.nan
    got = xform.transform_points(m, np.ones(3))
    assert np.isnan(got[1, 0]) and np.isfinite(got[[0, 2]]).all() and np.isfinite(got[1, 1:]).all()
    inv = xform.affine_inverse(m)
    assert np.isfinite(inv[[0, 2]]).all() and np.isnan(inv[1]).any()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_cofactors_are_the_signed_minors_and_det_their_expansion(dtype):
    # Small integer entries: every product and difference is exact in both precisions, so the
    # cofactors must equal the textbook (-1)^(i+j) · minor_ij exactly (any batch shape, and a
    # transposed, non-contiguous view like the ones callers pass).
    from animkit.math.xform import _cofactors

    rng = np.random.default_rng(7)
    a = rng.integers(-9, 10, size=(4, 5, 3, 3)).astype(dtype)
    for view in (a, np.swapaxes(a, -1, -2)):
        cof, det = _cofactors(view)
        assert cof.dtype == det.dtype == dtype and cof.shape == view.shape and det.shape == view.shape[:-2]
        for idx in np.ndindex(view.shape[:-2]):
            m = view[idx].astype(np.int64)
            expected = np.array([[(-1) ** (i + j) * _det2(np.delete(np.delete(m, i, axis=0), j, axis=1))
                                  for j in range(3)] for i in range(3)])
            np.testing.assert_array_equal(cof[idx], expected)
            assert det[idx] == m[0] @ expected[0]  # Laplace expansion along the first row


def _det2(m):
    return m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]

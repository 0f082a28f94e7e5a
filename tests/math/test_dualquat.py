"""animkit.math.dualquat: rigid round trips, products, point transforms and Kavan's DLB.

Tolerances: reference.tolerance (f64 1e-12, f32 2e-6) for order-1 quantities; translations
and points up to 100 units are compared with that tolerance times their magnitude.
"""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from animkit.errors import InputError
from animkit.math import dualquat, quat, xform

from .reference import DTYPES, rotation_angle_error, tolerance

dtypes = pytest.mark.parametrize("dtype", DTYPES)


@st.composite
def rigid(draw, max_rows=6, shape=None):
    """(q, t) batches from a seed: unit quaternions (either sign) and translations in ±100."""
    n = draw(st.integers(1, max_rows))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    shape = (n,) if shape is None else shape
    q = rng.normal(size=shape + (4,))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q, rng.uniform(-100, 100, shape + (3,))


def is_unit(dq, dtype):
    r, d = dq[..., :4].astype(np.float64), dq[..., 4:].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), 1, atol=8 * np.finfo(dtype).eps)
    # The dual part is orthogonal to the real part (r·d = 0); d is of size |t|/2 ≤ 90.
    np.testing.assert_allclose((r * d).sum(-1), 0, atol=100 * 8 * np.finfo(dtype).eps)


@dtypes
@given(parts=rigid())
def test_from_rigid_round_trips_and_matches_the_matrix(dtype, parts):
    q, t = (p.astype(dtype) for p in parts)
    dq = dualquat.from_rigid(q, t)
    assert dq.dtype == dtype and dq.shape == (len(q), 8)
    is_unit(dq, dtype)
    q2, t2 = dualquat.to_rigid(dq)
    assert rotation_angle_error(q2, q).max() <= tolerance(dtype)
    np.testing.assert_allclose(t2, t, atol=100 * tolerance(dtype))
    np.testing.assert_allclose(dualquat.to_matrix(dq), xform.compose_trs(t, q), atol=100 * tolerance(dtype))


@dtypes
@given(a=rigid(max_rows=1), b=rigid(max_rows=1), points=st.integers(0, 2**32 - 1))
def test_multiply_composes_like_matrices_and_transform_points_agrees(dtype, a, b, points):
    da, db = dualquat.from_rigid(*(p.astype(dtype) for p in a)), dualquat.from_rigid(*(p.astype(dtype) for p in b))
    ma, mb = xform.compose_trs(a[1], a[0]), xform.compose_trs(b[1], b[0])
    prod = dualquat.multiply(da, db)
    # Composed translations reach |t_a| + |t_b| ≈ 350: scale the tolerance by that.
    np.testing.assert_allclose(dualquat.to_matrix(prod), ma @ mb, atol=400 * tolerance(dtype))
    p = np.random.default_rng(points).uniform(-10, 10, (5, 3)).astype(dtype)
    got = dualquat.transform_points(prod, p)
    assert got.dtype == dtype
    np.testing.assert_allclose(got, xform.transform_points(ma @ mb, p.astype(np.float64)), atol=400 * tolerance(dtype))


def test_transform_points_keeps_float32_vertices_float32():
    dq = dualquat.from_rigid(quat.from_axis_angle([0.0, 0, 1], 1.0), [1.0, 2, 3])
    assert dualquat.transform_points(dq, np.ones((4, 3), np.float32)).dtype == np.float32


@dtypes
@given(parts=rigid(), scale=st.floats(0.01, 100), tilt=st.floats(-1, 1))
def test_normalize_projects_onto_the_unit_dual_quaternions(dtype, parts, scale, tilt):
    dq = dualquat.from_rigid(*(p.astype(dtype) for p in parts))
    # Scale the whole thing and add a dual component along the real part (r·d ≠ 0).
    messy = dq * dtype(scale)
    messy[..., 4:] += dtype(tilt) * messy[..., :4]
    unit = dualquat.normalize(messy)
    is_unit(unit, dtype)
    # Same rotation and translation as before the mess.
    np.testing.assert_allclose(dualquat.to_matrix(unit), dualquat.to_matrix(dq), atol=100 * tolerance(dtype))


# --- blending (DLB) --------------------------------------------------------------------------


@dtypes
@given(parts=rigid(max_rows=5, shape=None), seed=st.integers(0, 2**32 - 1))
def test_blend_is_unit_and_ignores_the_sign_of_each_influence(dtype, parts, seed):
    rng = np.random.default_rng(seed)
    q, t = parts
    k = len(q)
    vertices = 7
    dq = np.broadcast_to(dualquat.from_rigid(q, t), (vertices, k, 8)).astype(dtype)
    w = rng.dirichlet(np.ones(k), vertices).astype(dtype)
    blended = dualquat.blend(dq, w)
    assert blended.shape == (vertices, 8) and blended.dtype == dtype
    is_unit(blended, dtype)
    # dq and −dq are the same motion: flipping any influence's sign changes nothing.
    signs = rng.choice([-1, 1], (vertices, k, 1)).astype(dtype)
    flipped = dualquat.blend(dq * signs, w)
    np.testing.assert_allclose(dualquat.to_matrix(flipped), dualquat.to_matrix(blended), atol=100 * tolerance(dtype))


def test_blend_resolves_antipodality_against_the_largest_weight():
    # Two rotations about z by ±170°: their quaternions are nearly antipodal. DLB must take the
    # short way between them (through 180°), whichever sign each is stored with, and the
    # largest weight decides the hemisphere: the blend of 0.9 · (+170°) and 0.1 · (−170°) is
    # near 180° − 0.2 · 10°, not near +136° (the long way through 0°).
    a = dualquat.from_rigid(quat.from_axis_angle([0.0, 0, 1], np.radians(170)), [0.0, 0, 0])
    b = dualquat.from_rigid(quat.from_axis_angle([0.0, 0, 1], np.radians(-170)), [0.0, 0, 0])
    for sb in (1, -1):
        got = dualquat.blend(np.stack([a, sb * b]), np.array([0.9, 0.1]))
        axis, angle = quat.to_axis_angle(got[:4])
        signed = angle * np.sign(axis[2])
        assert abs(signed - np.radians(172)) < np.radians(0.1)


@dtypes
def test_blend_of_rotations_about_a_common_centre_keeps_the_centre_fixed(dtype):
    # Joints rotating about the same point c: every DLB blend of them fixes c (Kavan et al.).
    c = np.array([1.0, -2.0, 0.5])
    rots = quat.from_axis_angle(np.array([[0, 0, 1], [1, 1, 0], [0.2, 1, 0.3]], float), [0.3, -1.2, 2.5])
    # x ↦ R (x − c) + c: translation c − R c.
    dq = dualquat.from_rigid(rots, c - quat.rotate(rots, c)).astype(dtype)
    w = np.random.default_rng(2).dirichlet(np.ones(3), 20).astype(dtype)
    blended = dualquat.blend(np.broadcast_to(dq, (20, 3, 8)), w)
    np.testing.assert_allclose(dualquat.transform_points(blended, c.astype(dtype)),
                               np.broadcast_to(c, (20, 3)), atol=10 * tolerance(dtype))


@dtypes
def test_blend_of_pure_translations_is_their_weighted_mean(dtype):
    t = np.random.default_rng(3).uniform(-10, 10, (4, 3))
    dq = dualquat.from_rigid(np.broadcast_to([0.0, 0, 0, 1], (4, 4)), t).astype(dtype)
    w = np.array([[0.1, 0.2, 0.3, 0.4], [1, 0, 0, 0]], dtype)
    _, got = dualquat.to_rigid(dualquat.blend(np.broadcast_to(dq, (2, 4, 8)), w))
    np.testing.assert_allclose(got, w.astype(np.float64) @ t, atol=10 * tolerance(dtype))


def test_blend_with_one_dominant_weight_or_one_influence_is_that_transform():
    q, t = quat.from_axis_angle([1.0, 2, 3], 0.7), np.array([1.0, 2, 3])
    dq = dualquat.from_rigid(q, t)
    np.testing.assert_allclose(dualquat.blend(dq[None, None], np.ones((1, 1))), dq[None], atol=1e-15)
    other = dualquat.from_rigid(quat.from_axis_angle([0.0, 1, 0], 2.0), [5.0, 0, 0])
    np.testing.assert_allclose(dualquat.blend(np.stack([other, dq]), np.array([0.0, 2.5])), dq, atol=1e-15)


def test_blend_of_a_large_mesh_matches_blending_vertex_by_vertex():
    rng = np.random.default_rng(4)
    joints = dualquat.from_rigid(quat.normalize(rng.normal(size=(10, 4))), rng.normal(size=(10, 3)))
    index = rng.integers(0, 10, (500, 4))
    w = rng.dirichlet(np.ones(4), 500).astype(np.float32)
    got = dualquat.blend(joints[index], w)
    for v in (0, 123, 499):
        np.testing.assert_allclose(got[v], dualquat.blend(joints[index[v]], w[v]), atol=1e-15)


def test_blend_rejects_all_zero_weights_and_mismatched_shapes():
    dq = np.broadcast_to(dualquat.from_rigid([0.0, 0, 0, 1], [0.0, 0, 0]), (3, 2, 8))
    w = np.array([[0.5, 0.5], [0, 0], [1, 0]])
    with pytest.raises(InputError, match=r"^weights: .*zero.* at index \(1,\)"):
        dualquat.blend(dq, w)
    with pytest.raises(InputError, match=r"^weights: expected shape"):
        dualquat.blend(dq, np.ones((3, 3)))


@pytest.mark.parametrize("call, name", [
    (lambda: dualquat.from_rigid([[0.0, 0, 0, 1], [0, 0, 0, 0]], [0.0, 0, 0]), "q"),
    (lambda: dualquat.to_rigid(np.zeros((2, 8))), "dq"),
    (lambda: dualquat.normalize(np.zeros(8)), "dq"),
    (lambda: dualquat.transform_points(np.zeros(8), [1.0, 2, 3]), "dq"),
])
def test_zero_real_part_raises_input_error_naming_the_argument(call, name):
    with pytest.raises(InputError, match=rf"^{name}: zero"):
        call()


def test_malformed_dual_quaternion_raises():
    with pytest.raises(InputError, match=r"^a: expected shape \(\.\.\., 8\)"):
        dualquat.multiply(np.zeros(7), np.zeros(8))


def test_non_finite_influence_spoils_only_its_vertex():
    dq = np.broadcast_to(dualquat.from_rigid(quat.from_axis_angle([0.0, 0, 1], 0.3), [1.0, 0, 0]), (4, 2, 8)).copy()
    dq[2, 1, 5] = np.nan
    got = dualquat.blend(dq, np.full((4, 2), 0.5))
    assert np.isnan(got[2]).any() and np.isfinite(got[[0, 1, 3]]).all()

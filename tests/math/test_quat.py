"""animkit.math.quat against extended-precision references, SciPy's Rotation, and the edges.

Tolerances: see ``reference.tolerance`` (f64 1e-12, f32 2e-6 radians) unless a test says
otherwise next to its assertion.
"""

import re

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation, Slerp

from animkit.errors import InputError
from animkit.math import quat

from .reference import (
    DTYPES, LD, ld_from_axis_angle, nearly_opposite_pair, ld_multiply, ld_normalize, ld_rotate, ld_slerp, ld_to_matrix,
    rotation_angle_error, tolerance, unit_quats, vector_angle, vectors,
)

dtypes = pytest.mark.parametrize("dtype", DTYPES)


def cast(a, dtype):
    return np.asarray(a).astype(dtype)


# --- algebra ---------------------------------------------------------------------------------


@dtypes
@given(p=unit_quats(), q=unit_quats())
def test_multiply_composes_rotations_like_scipy(dtype, p, q):
    n = min(len(p), len(q))
    p, q = cast(p[:n], dtype), cast(q[:n], dtype)
    got = quat.multiply(p, q)
    assert got.dtype == dtype and got.shape == (n, 4)
    assert rotation_angle_error(got, ld_multiply(p, q)).max() <= tolerance(dtype)
    # SciPy composes p * q as "apply q first", the same convention.
    want = (Rotation.from_quat(p.astype(np.float64)) * Rotation.from_quat(q.astype(np.float64))).as_quat()
    assert rotation_angle_error(got, want).max() <= tolerance(dtype)


def test_multiply_broadcasts_leading_axes():
    p = Rotation.random(5, random_state=1).as_quat()[:, None, :]
    q = Rotation.random(3, random_state=2).as_quat()
    got = quat.multiply(p, q)
    assert got.shape == (5, 3, 4)
    np.testing.assert_allclose(got[4, 2], quat.multiply(p[4, 0], q[2]), atol=1e-15)


def test_multiply_of_a_long_batch_matches_row_by_row():
    # More rows than one block of the blocked kernels: the blocks must tile the batch exactly.
    n = quat.BLOCK * 2 + 17
    p = Rotation.random(n, random_state=3).as_quat().reshape(n, 1, 4)
    q = Rotation.random(n, random_state=4).as_quat().reshape(n, 1, 4)
    np.testing.assert_allclose(quat.multiply(p, q), ld_multiply(p, q).astype(np.float64), atol=1e-15)


@dtypes
@given(q=unit_quats(), scale=st.floats(0.01, 100))
def test_inverse_undoes_any_nonzero_quaternion(dtype, q, scale):
    q = cast(q * scale, dtype)
    product = quat.multiply(q, quat.inverse(q))
    # q q⁻¹ = identity to the rounding of the scaled product: a few eps of each dtype.
    np.testing.assert_allclose(product, np.broadcast_to([0, 0, 0, 1], product.shape),
                               atol=50 * np.finfo(dtype).eps)


@dtypes
@given(q=unit_quats())
def test_conjugate_is_the_inverse_of_a_unit_quaternion(dtype, q):
    q = cast(q, dtype)
    np.testing.assert_allclose(quat.conjugate(q), quat.inverse(q), atol=10 * np.finfo(dtype).eps)


@dtypes
@given(q=unit_quats(), scale=st.floats(1e-3, 1e3))
def test_normalize_gives_unit_norm_and_keeps_direction(dtype, q, scale):
    got = quat.normalize(cast(q * scale, dtype))
    assert got.dtype == dtype
    np.testing.assert_allclose(np.linalg.norm(got.astype(np.float64), axis=-1), 1, atol=4 * np.finfo(dtype).eps)
    assert rotation_angle_error(got, q).max() <= tolerance(dtype)


def test_product_chain_of_1e5_steps_with_renormalization_stays_on_the_exact_rotation():
    # 1e5 successive products of a 1e-3 rad step, renormalized each time, for 8 axes at once.
    # Each step adds at most a few eps (2.2e-16) of angle error, so the bound after 1e5 steps
    # is 1e5 · 4 eps ≈ 9e-11 (rounding errors mostly cancel; the worst case adds up linearly).
    # float64 only: transforms are float64 by convention and a float32 chain's 1e5 · eps32
    # drift (1e-2) is what renormalization cannot fix.
    steps = 100_000
    axes = np.random.default_rng(5).normal(size=(8, 3))
    step = quat.from_axis_angle(axes, 1e-3)
    q = np.broadcast_to([0.0, 0, 0, 1], (8, 4))
    for _ in range(steps):
        q = quat.normalize(quat.multiply(step, q))
    exact = ld_from_axis_angle(axes, LD(steps) * LD(1e-3))
    # The float64 step itself is off from the exact 1e-3 rad step by up to 1 eps, which the
    # chain multiplies by 1e5 as well: the same 1e5 · 4 eps bound covers it.
    assert rotation_angle_error(q, exact).max() <= steps * 4 * np.finfo(np.float64).eps
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1, atol=4e-16)


# --- axis-angle, exp, log, power ---------------------------------------------------------------


@dtypes
@given(axis=vectors(), angle=st.floats(-2 * np.pi, 2 * np.pi))
def test_axis_angle_round_trip_and_agreement_with_scipy(dtype, axis, angle):
    axis = cast(axis, dtype)
    q = quat.from_axis_angle(axis, angle)
    assert q.dtype == dtype
    assert rotation_angle_error(q, ld_from_axis_angle(axis, angle)).max() <= tolerance(dtype)
    rotvec = axis.astype(np.float64) / np.linalg.norm(axis.astype(np.float64), axis=-1, keepdims=True) * angle
    assert rotation_angle_error(q, Rotation.from_rotvec(rotvec).as_quat()).max() <= tolerance(dtype)
    back_axis, back_angle = quat.to_axis_angle(q)
    assert ((back_angle >= 0) & (back_angle <= np.pi)).all()
    assert rotation_angle_error(quat.from_axis_angle(back_axis, back_angle), q).max() <= tolerance(dtype)


def test_to_axis_angle_of_identity_is_zero_about_x():
    axis, angle = quat.to_axis_angle([0.0, 0, 0, -2])
    assert angle == 0 and axis.tolist() == [1, 0, 0]


@pytest.mark.parametrize("angle", [1e-300, 1e-12, 1e-8])
def test_to_axis_angle_is_accurate_for_tiny_angles(angle):
    # acos(w) would give 0 below 1e-8 (cos rounds to 1); atan2 keeps full relative precision.
    _, got = quat.to_axis_angle(quat.from_axis_angle([0.0, 0, 1], angle))
    assert got == pytest.approx(angle, rel=1e-15)


@dtypes
@given(q=unit_quats())
def test_exp_inverts_log(dtype, q):
    q = cast(q, dtype)
    lq = quat.log(q)
    # |log q| real part is ln 1 = 0 for unit q, to the rounding of its norm.
    np.testing.assert_allclose(lq[..., 3], 0, atol=4 * np.finfo(dtype).eps)
    assert rotation_angle_error(quat.exp(lq), q).max() <= tolerance(dtype)


@given(v=vectors(), w=st.floats(-2, 2))
def test_exp_matches_its_series_definition(v, w):
    q = np.concatenate([v, np.full((len(v), 1), w)], axis=-1)
    # Σ q^k / k! to 40 terms in longdouble: |q| ≤ 3.5, so the remainder is below 1e-20.
    term = np.broadcast_to(np.array([0, 0, 0, 1], LD), q.shape).copy()
    total = term.copy()
    for k in range(1, 40):
        term = ld_multiply(term, q) / k
        total = total + term
    np.testing.assert_allclose(quat.exp(q), total.astype(np.float64), rtol=1e-13, atol=1e-13)


def test_log_of_minus_one_is_a_half_turn():
    got = quat.log([0.0, 0, 0, -1])
    np.testing.assert_allclose(got, [np.pi, 0, 0, 0])
    np.testing.assert_allclose(quat.exp(got), [0, 0, 0, -1], atol=1e-15)


@dtypes
@given(axis=vectors(max_rows=4), angle=st.floats(0, np.pi), t=st.floats(-3, 3))
def test_power_scales_the_rotation_angle(dtype, axis, angle, t):
    q = quat.from_axis_angle(cast(axis, dtype), angle)
    got = quat.power(q, t)
    assert got.dtype == dtype
    want = ld_from_axis_angle(cast(axis, dtype), LD(angle) * LD(t))
    # The error of q (≤ tol) is multiplied by |t| ≤ 3 in q^t.
    assert rotation_angle_error(got, want).max() <= 4 * tolerance(dtype)


@dtypes
@given(q=unit_quats(), v=vectors())
def test_rotate_matches_the_sandwich_product_and_scipy(dtype, q, v):
    n = min(len(q), len(v))
    q, v = cast(q[:n] * 3.0, dtype), cast(v[:n] * 10.0, dtype)
    got = quat.rotate(q, v)
    assert got.dtype == dtype
    want = ld_rotate(ld_normalize(q), v).astype(np.float64)
    scale = np.linalg.norm(v.astype(np.float64), axis=-1, keepdims=True)
    # Relative to |v|: a rotation error of θ moves v by θ |v|.
    assert (np.abs(got - want) / scale).max() <= 2 * tolerance(dtype)
    np.testing.assert_allclose(got, Rotation.from_quat(q.astype(np.float64)).apply(v.astype(np.float64)),
                               atol=2 * tolerance(dtype) * scale.max())


def test_rotate_keeps_float32_vertices_float32_under_a_float64_rotation():
    v = np.ones((10, 3), np.float32)
    assert quat.rotate(quat.from_axis_angle([0.0, 1, 0], 0.5), v).dtype == np.float32


# --- matrices ----------------------------------------------------------------------------------


@dtypes
@given(q=unit_quats(), scale=st.floats(0.1, 10))
def test_to_matrix_matches_the_book_and_scipy_for_any_norm(dtype, q, scale):
    m = quat.to_matrix(cast(q * scale, dtype))
    assert m.dtype == dtype and m.shape == (len(q), 3, 3)
    exact = ld_to_matrix(ld_normalize(cast(q * scale, dtype))).astype(np.float64)
    # Entries are sums of products of order 1: 4 eps per entry → 1e-12 leaves margin (f64).
    np.testing.assert_allclose(m, exact, atol=tolerance(dtype))
    np.testing.assert_allclose(m, Rotation.from_quat(q).as_matrix(), atol=tolerance(dtype))


def numpy_to_matrix(q):
    """The NumPy path of to_matrix, whatever the batch size."""
    return quat._blocked(quat._to_matrix_kernel, q.shape[:-1], (3, 3), q.dtype, (q, 1))


@pytest.mark.skipif(quat._native is None, reason="compiled kernels not built (or ANIMKIT_NO_NATIVE=1)")
@dtypes
@given(q=arrays(np.float64, st.tuples(st.integers(17, 300), st.just(4)),
                elements=st.floats(allow_nan=True, allow_infinity=True, width=32)))
def test_compiled_to_matrix_is_bit_equal_to_the_numpy_path(dtype, q):
    # The compiled kernel does the NumPy path's arithmetic in the same order (no FMA): every
    # entry, NaN and inf included, must be the same bits, at any norm.
    q = q.astype(dtype)
    with np.errstate(all="ignore"):
        try:
            expected = numpy_to_matrix(q)
        except InputError as e:  # a norm that underflows to 0 in this dtype: the same error
            with pytest.raises(InputError, match=re.escape(str(e))):
                quat.to_matrix(q)
            return
        np.testing.assert_array_equal(quat.to_matrix(q), expected)


@pytest.mark.skipif(quat._native is None, reason="compiled kernels not built (or ANIMKIT_NO_NATIVE=1)")
def test_compiled_to_matrix_names_the_batch_index_of_a_zero_quaternion():
    q = np.tile(np.array([0.1, 0.2, 0.3, 0.9]), (4, 25, 1))
    q[2, 7] = 0
    with pytest.raises(InputError, match=r"^q: zero quaternion is not a rotation at index \(2, 7\)"):
        quat.to_matrix(q)


@pytest.mark.skipif(quat._native is None, reason="compiled kernels not built (or ANIMKIT_NO_NATIVE=1)")
def test_compiled_to_matrix_takes_strided_and_integer_input():
    q = np.arange(400, dtype=np.int64).reshape(50, 8)[:, ::2]  # non-contiguous, integers → float64
    np.testing.assert_array_equal(quat.to_matrix(q), numpy_to_matrix(q.astype(np.float64)))


@dtypes
@given(q=unit_quats())
def test_from_matrix_inverts_to_matrix(dtype, q):
    m = ld_to_matrix(ld_normalize(q)).astype(dtype)
    got = quat.from_matrix(m)
    assert got.dtype == dtype
    np.testing.assert_allclose(np.linalg.norm(got.astype(np.float64), axis=-1), 1, atol=4 * np.finfo(dtype).eps)
    assert rotation_angle_error(got, q).max() <= tolerance(dtype)
    assert rotation_angle_error(got, Rotation.from_matrix(m.astype(np.float64)).as_quat()).max() <= tolerance(dtype)


def test_from_matrix_reads_the_upper_3x3_of_a_4x4():
    q = Rotation.random(4, random_state=6).as_quat()
    m = np.zeros((4, 4, 4))
    m[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    m[:, :3, 3] = 5.0
    m[:, 3, 3] = 1
    assert rotation_angle_error(quat.from_matrix(m), q).max() <= 1e-12


@dtypes
@given(axis=vectors(), delta=st.floats(0, 1e-7), tiny=st.sampled_from([0.0, 1e-12, 1e-7]))
def test_from_matrix_is_exact_within_1e7_of_a_half_turn(dtype, axis, delta, tiny):
    # Rotations within 1e-7 rad of 180°: the trace is −1 + O(1e-14), so q_w ≈ 0 and the
    # trace-based eq. 4.49 would divide by ~1e-8; the largest-component method must not care.
    # Axes include near-coordinate ones (components ~1e-12) where two q_i are tiny as well.
    axis = axis.copy()
    axis[:, 1:] *= tiny if tiny else 1
    exact = ld_from_axis_angle(axis, LD(np.pi) - LD(delta))
    m = ld_to_matrix(exact).astype(dtype)
    got = quat.from_matrix(m)
    trace = np.trace(m.astype(np.float64), axis1=-2, axis2=-1)
    assert (trace < -1 + 1e-6).all()
    # float64: 1e-13. The matrix entries are rounded once (eps/2 each) and the method divides
    # only by the largest component (≥ 1/2), so the angle error is a few eps ≈ 1e-15.
    # float32: 2e-6, the rounding of the matrix itself (6e-8 per entry) plus the method's own.
    limit = 1e-13 if dtype == np.float64 else tolerance(dtype)
    assert rotation_angle_error(got, exact).max() <= limit


@dtypes
def test_from_matrix_of_exact_half_turns_about_each_axis(dtype):
    m = np.array([np.diag([1, -1, -1]), np.diag([-1, 1, -1]), np.diag([-1, -1, 1])], dtype)
    got = quat.from_matrix(m)
    np.testing.assert_array_equal(np.abs(got), np.eye(3, 4))


@dtypes
@given(q=unit_quats(), seed=st.integers(0, 2**32 - 1))
def test_from_matrix_of_a_noisy_matrix_is_unit_and_near_the_rotation(dtype, q, seed):
    noise = np.random.default_rng(seed).normal(scale=1e-6, size=(len(q), 3, 3))
    m = (ld_to_matrix(ld_normalize(q)).astype(np.float64) + noise).astype(dtype)
    got = quat.from_matrix(m)
    np.testing.assert_allclose(np.linalg.norm(got.astype(np.float64), axis=-1), 1, atol=4 * np.finfo(dtype).eps)
    # The rotation part of a perturbation E is its skew part; with |E_ij| ≤ 6e-6 (6 sigma) the
    # angle moves by at most |skew(E)|·√2 ≤ 2e-5, and the diagonal/symmetric part by less.
    assert rotation_angle_error(got, q).max() <= 2e-5


def test_from_matrix_ignores_uniform_scale():
    q = Rotation.random(6, random_state=7).as_quat()
    m = Rotation.from_quat(q).as_matrix() * np.array([1e-3, 1, 7, 1e3, 2, 0.5])[:, None, None]
    assert rotation_angle_error(quat.from_matrix(m), q).max() <= 1e-12


@pytest.mark.parametrize("bad", [np.diag([1.0, 1, -1]), -np.eye(3), np.zeros((3, 3))])
def test_from_matrix_rejects_reflections_and_singular_matrices(bad):
    batch = np.stack([np.eye(3), bad])
    with pytest.raises(InputError, match=r"m: .*determinant.* at index \(1,\)"):
        quat.from_matrix(batch)


# --- slerp and squad ---------------------------------------------------------------------------


@dtypes
@given(q=unit_quats(), r=unit_quats(), t=st.floats(-1, 2))
def test_slerp_follows_the_shortest_great_arc(dtype, q, r, t):
    n = min(len(q), len(r))
    q, r = cast(q[:n], dtype), cast(r[:n], dtype)
    got = quat.slerp(q, r, t)
    assert got.dtype == dtype
    np.testing.assert_allclose(np.linalg.norm(got.astype(np.float64), axis=-1), 1, atol=4 * np.finfo(dtype).eps)
    # Half a turn apart (q·r ≈ 0) the shortest arc is ill-conditioned: skip rows with
    # |q·r| < 1e-3 in float32 / 1e-6 in float64 from the comparison with the reference.
    well = np.abs((q.astype(np.float64) * r).sum(-1)) > (1e-3 if dtype == np.float32 else 1e-6)
    err = rotation_angle_error(got, ld_slerp(q, r, t))[well]
    # t ∈ [−1, 2] scales the endpoint error by at most 3.
    assert (err <= 3 * tolerance(dtype)).all()


@given(q=unit_quats(max_rows=1), r=unit_quats(max_rows=1))
def test_slerp_agrees_with_scipy_on_a_key_sequence(q, r):
    times = np.linspace(0, 1, 11)
    # SciPy's Slerp also takes the shortest path between keys (via the relative rotation).
    want = Slerp([0, 1], Rotation.from_quat(np.concatenate([q, r])))(times).as_quat()
    got = quat.slerp(q[0], r[0], times)
    if abs(np.dot(q[0], r[0])) > 1e-6:
        assert rotation_angle_error(got, want).max() <= 1e-12


@dtypes
@given(q=unit_quats(), exponent=st.floats(-300, np.log10(1e-8)), t=st.floats(-1, 2))
def test_slerp_small_angle_stays_unit_and_exact(dtype, q, exponent, t):
    # r a rotation of below 1e-8 rad from q: the weights are 0/0 at exactly 0 and must fall
    # back to linear ones; the result must still be unit and on the arc.
    angle = 10.0 ** exponent
    step = quat.from_axis_angle([0.3, -0.2, 0.9], angle)
    q = cast(q, dtype)
    r = quat.multiply(cast(step, dtype), q)
    got = quat.slerp(q, r, t)
    np.testing.assert_allclose(np.linalg.norm(got.astype(np.float64), axis=-1), 1, atol=4 * np.finfo(dtype).eps)
    assert rotation_angle_error(got, ld_slerp(q, r, t)).max() <= tolerance(dtype)


@dtypes
@pytest.mark.parametrize("gap", [0.0, 1e-12, 1e-8])
def test_slerp_of_nearly_antipodal_quaternions_is_the_short_way_round(dtype, gap):
    # q·r ≈ −1 (quaternion angle within 1e-8 of π): the same rotation up to gap, so the result
    # must stay next to q for every t instead of swinging through a full turn.
    q = quat.normalize(cast([0.2, -0.4, 0.1, 0.9], dtype))
    r = -quat.multiply(quat.from_axis_angle(cast([1, 2, 3], dtype), gap), q)
    t = np.linspace(-1, 2, 13)
    got = quat.slerp(q, r, t)
    # The true result is within |t| gap ≤ 2e-8 of q; the float32 tolerance covers it there.
    assert rotation_angle_error(got, q).max() <= 2 * gap + tolerance(dtype)


@pytest.mark.parametrize("gap", [1e-8, 1e-10])
def test_slerp_half_a_turn_apart_moves_at_constant_speed(gap):
    # Rotations (π − gap) apart: q·r ≈ gap/2, the shortest arc is still defined and slerp must
    # rotate by t (π − gap) about the relative axis.
    q = quat.normalize([0.2, -0.4, 0.1, 0.9])
    axis = np.array([0.0, 0.6, 0.8])
    r = quat.multiply(quat.from_axis_angle(axis, np.pi - gap), q)
    t = np.linspace(-0.5, 1.5, 9)
    got = quat.slerp(q, r, t)
    want = ld_multiply(ld_from_axis_angle(axis, (LD(np.pi) - LD(gap)) * t.astype(LD)), q)
    assert rotation_angle_error(got, want).max() <= 1e-12


@dtypes
@given(q=unit_quats(), r=unit_quats(), t=st.floats(0, 1))
def test_slerp_treats_antipodal_inputs_as_the_same_rotation(dtype, q, r, t):
    n = min(len(q), len(r))
    q, r = cast(q[:n], dtype), cast(r[:n], dtype)
    well = np.abs((q.astype(np.float64) * r).sum(-1)) > 1e-3
    err = rotation_angle_error(quat.slerp(q, -r, t), quat.slerp(q, r, t))[well]
    assert (err <= 2 * tolerance(dtype)).all()


def test_slerp_endpoints_and_extrapolation():
    q = quat.from_axis_angle([0.0, 0, 1], 0.1)
    r = quat.from_axis_angle([0.0, 0, 1], 0.5)
    got = quat.slerp(q, r, [0, 1, 2, -1])
    want = quat.from_axis_angle([0.0, 0, 1], np.array([0.1, 0.5, 0.9, -0.3]))
    assert rotation_angle_error(got, want).max() <= 1e-15


def test_squad_tangent_of_constant_speed_keys_is_the_key_itself():
    # Evenly spaced keys about one axis: log(q⁻¹ q_prev) = −log(q⁻¹ q_next), so a_i = q_i.
    keys = quat.from_axis_angle([1.0, 2, 2], np.array([0.3, 0.9, 1.5]))
    a = quat.squad_tangent(keys[0], keys[1], keys[2])
    assert rotation_angle_error(a, keys[1]) <= 1e-15


@dtypes
@given(q=unit_quats(max_rows=3).filter(lambda a: len(a) == 3), flips=st.tuples(st.booleans(), st.booleans()))
def test_squad_tangent_ignores_the_sign_of_the_neighbours(dtype, q, flips):
    q = cast(q, dtype)
    # A neighbour exactly half a turn away (q·q_i = 0) lies on the hemisphere boundary, where
    # "aligned" has no answer; keep away from it.
    assume(abs(np.dot(q[0], q[1])) > 1e-3 and abs(np.dot(q[2], q[1])) > 1e-3)
    prev, nxt = (-q[0] if flips[0] else q[0]), (-q[2] if flips[1] else q[2])
    a = quat.squad_tangent(prev, q[1], nxt)
    assert rotation_angle_error(a, quat.squad_tangent(q[0], q[1], q[2])) <= 4 * tolerance(dtype)


@dtypes
@given(keys=unit_quats(max_rows=4).filter(lambda a: len(a) == 4), t=st.floats(0, 1))
def test_squad_passes_through_its_keys_and_stays_unit(dtype, keys, t):
    keys = cast(keys, dtype)
    a1 = quat.squad_tangent(keys[0], keys[1], keys[2])
    a2 = quat.squad_tangent(keys[1], keys[2], keys[3])
    ends = quat.squad(keys[1], keys[2], a1, a2, [0.0, 1.0])
    assert rotation_angle_error(ends, keys[1:3]).max() <= 4 * tolerance(dtype)
    mid = quat.squad(keys[1], keys[2], a1, a2, t)
    assert abs(np.linalg.norm(mid.astype(np.float64)) - 1) <= 4 * np.finfo(dtype).eps


def test_squad_with_keys_as_tangents_is_slerp():
    # With a_i = q_i and a_next = q_next both inner slerps coincide: squad reduces to slerp.
    q, r = quat.from_axis_angle([[1.0, 0, 0], [0, 1, 1]], [0.4, 2.0])
    t = np.linspace(0, 1, 7)
    assert rotation_angle_error(quat.squad(q, r, q, r, t), quat.slerp(q, r, t)).max() <= 1e-14


def test_squad_follows_a_constant_speed_rotation_exactly():
    # For constant-speed keys about one axis the tangents are the keys, so squad is that slerp.
    angles = np.array([0.0, 0.7, 1.4, 2.1])
    keys = quat.from_axis_angle([0.0, 0.0, 1.0], angles)
    a1 = quat.squad_tangent(keys[0], keys[1], keys[2])
    a2 = quat.squad_tangent(keys[1], keys[2], keys[3])
    t = np.linspace(0, 1, 5)
    want = ld_from_axis_angle([0.0, 0, 1], LD(0.7) + LD(0.7) * t.astype(LD))
    assert rotation_angle_error(quat.squad(keys[1], -keys[2], a1, -a2, t), want).max() <= 1e-14


# --- rotation_between ------------------------------------------------------------------------


@dtypes
@given(s=vectors(), t=vectors())
def test_rotation_between_maps_s_onto_t_by_the_shortest_arc(dtype, s, t):
    n = min(len(s), len(t))
    s, t = cast(s[:n] * 4, dtype), cast(t[:n], dtype)
    q = quat.rotation_between(s, t)
    assert q.dtype == dtype
    np.testing.assert_allclose(np.linalg.norm(q.astype(np.float64), axis=-1), 1, atol=4 * np.finfo(dtype).eps)
    moved = ld_rotate(q.astype(LD), s.astype(LD))
    # R ŝ = t̂ up to the angle tolerance; the rotation angle is the angle between s and t.
    assert vector_angle(moved, t).max() <= 2 * tolerance(dtype)
    _, angle = quat.to_axis_angle(q)
    np.testing.assert_allclose(angle, vector_angle(s, t), atol=2 * tolerance(dtype))


@dtypes
@pytest.mark.parametrize("gap", [1e-9, 1e-12])
def test_rotation_between_nearly_opposite_vectors(dtype, gap):
    # At π − 1e-9, 1 + s·t = 5e-19 underflows float64 resolution: eq. 4.56 computed from s·t
    # would be pure noise, so 1 + e must come from |s + t|².
    s32, t32 = nearly_opposite_pair(gap, dtype)
    q = quat.rotation_between(s32, t32)
    # The exact angle between the (rounded) inputs, in longdouble.
    want = vector_angle(s32, t32)
    _, angle = quat.to_axis_angle(q)
    assert abs(angle - want) <= tolerance(dtype)
    assert vector_angle(ld_rotate(q.astype(LD), s32.astype(LD)), t32) <= 2 * tolerance(dtype)


@dtypes
def test_rotation_between_opposite_vectors_uses_a_perpendicular_axis(dtype):
    s = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0, -0.8], [1e-30, 1, 1e-30]], dtype)
    q = quat.rotation_between(s, -s)
    axis, angle = quat.to_axis_angle(q)
    np.testing.assert_allclose(angle, np.pi, atol=tolerance(dtype))
    np.testing.assert_allclose((axis * s).sum(-1), 0, atol=tolerance(dtype))
    np.testing.assert_allclose(quat.rotate(q, s), -s, atol=tolerance(dtype))


def test_rotation_between_equal_vectors_is_the_identity():
    s = np.array([[1.0, 2, 3], [-5, 0, 1e-20]])
    np.testing.assert_array_equal(quat.rotation_between(s, s * 3), [[0, 0, 0, 1], [0, 0, 0, 1]])


# --- contracts: errors, dtypes, non-finite input --------------------------------------------


UNIT = np.array([0.0, 0.0, 0.0, 1.0])
ZERO_Q = np.array([[0.0, 0, 0, 1], [0, 0, 0, 0]])


@pytest.mark.parametrize("call, name", [
    (lambda: quat.normalize(ZERO_Q), "q"),
    (lambda: quat.inverse(ZERO_Q), "q"),
    (lambda: quat.to_matrix(ZERO_Q), "q"),
    (lambda: quat.log(ZERO_Q), "q"),
    (lambda: quat.to_axis_angle(ZERO_Q), "q"),
    (lambda: quat.rotate(ZERO_Q, [1.0, 0, 0]), "q"),
    (lambda: quat.slerp(UNIT, ZERO_Q, 0.5), "r"),
    (lambda: quat.slerp(ZERO_Q, UNIT, 0.5), "q"),
    (lambda: quat.squad_tangent(UNIT, UNIT, ZERO_Q), "q_next"),
    (lambda: quat.squad(UNIT, UNIT, ZERO_Q, UNIT, 0.5), "a_i"),
    (lambda: quat.from_axis_angle([[1.0, 0, 0], [0, 0, 0]], 1.0), "axis"),
    (lambda: quat.rotation_between([[1.0, 0, 0], [0, 0, 0]], [1.0, 0, 0]), "s"),
    (lambda: quat.rotation_between([1.0, 0, 0], [[1.0, 0, 0], [0, 0, 0]]), "t"),
])
def test_zero_input_raises_input_error_naming_the_argument(call, name):
    with pytest.raises(InputError, match=rf"^{name}: zero .* at index \(1,\)"):
        call()


@pytest.mark.parametrize("call, message", [
    (lambda: quat.multiply(np.zeros(3), UNIT), r"^p: expected shape \(\.\.\., 4\)"),
    (lambda: quat.to_matrix(np.zeros((2, 5))), r"^q: expected shape \(\.\.\., 4\)"),
    (lambda: quat.from_matrix(np.eye(2)), r"^m: expected shape \(\.\.\., 3, 3\) or \(\.\.\., 4, 4\)"),
    (lambda: quat.rotate(UNIT, ["a", "b", "c"]), r"^v: expected a real numeric array"),
])
def test_malformed_input_raises_input_error(call, message):
    with pytest.raises(InputError, match=message):
        call()


BATCH = Rotation.random(4, random_state=8).as_quat()


def partner(q):
    """A second quaternion of q's dtype (non-zero also as integers)."""
    return (np.array([1, 2, 3, 9]) * (1 if q.dtype.kind == "i" else 0.1)).astype(q.dtype)


CALLS = {
    "normalize": lambda q: quat.normalize(q),
    "inverse": lambda q: quat.inverse(q),
    "conjugate": lambda q: quat.conjugate(q),
    "multiply": lambda q: quat.multiply(q, partner(q)),
    "to_matrix": lambda q: quat.to_matrix(q),
    "from_matrix": lambda q: quat.from_matrix(quat.to_matrix(q)),
    "exp": lambda q: quat.exp(q),
    "log": lambda q: quat.log(q),
    "power": lambda q: quat.power(q, 0.3),
    "axis": lambda q: quat.to_axis_angle(q)[0],
    "angle": lambda q: quat.to_axis_angle(q)[1],
    "rotate": lambda q: quat.rotate(q, np.ones(3, q.dtype)),
    "slerp": lambda q: quat.slerp(q, partner(q), 0.3),
    "squad_tangent": lambda q: quat.squad_tangent(q, q, partner(q)),
    "squad": lambda q: quat.squad(q, q, q, partner(q), 0.3),
    "from_axis_angle": lambda q: quat.from_axis_angle(q[..., :3], q[..., 3]),
    "rotation_between": lambda q: quat.rotation_between(q[..., :3], q[..., 1:]),
}


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("dtype, expected", [(np.float32, np.float32), (np.float64, np.float64),
                                             (np.int64, np.float64), (np.float16, np.float64)])
def test_functions_keep_float32_and_compute_everything_else_in_float64(name, dtype, expected):
    q = (BATCH * 4).astype(dtype) if np.dtype(dtype).kind == "i" else BATCH.astype(dtype)
    q = np.where(np.abs(q).sum(-1, keepdims=True) == 0, 1, q).astype(dtype)
    assert CALLS[name](q).dtype == expected


@pytest.mark.parametrize("name", CALLS)
def test_non_finite_input_spoils_only_its_own_element(name):
    clean = np.tile(BATCH, (3, 1))
    spoiled = clean.copy()
    spoiled[5] = [np.nan, 0.1, 0.2, 0.9]
    spoiled[9] = [np.inf, 0.1, 0.2, 0.9]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        got = CALLS[name](spoiled)
    want = CALLS[name](clean)
    others = np.ones(len(clean), bool)
    others[[5, 9]] = False
    np.testing.assert_array_equal(got[others], want[others])
    assert not np.isfinite(got[5]).all()

"""affine_inverse / normal_matrix: the batch-wide proofs of the affine and regularity tests
accept and reject exactly what the per-matrix tests do, and the inverse is as accurate as the
previous formula (its 3×3 block is the same arithmetic; its translation is within the rounding
of a 3-term dot product of the previous one's).

Tolerances: γ₃ = 3u/(1 − 3u) bounds the rounding of a 3-term dot product in precision u
(Higham, Accuracy and Stability, eq. 3.5) relative to Σ|x_i||t_i|, whatever the order of the
sum or fused multiply-adds; the longdouble references add 3·2⁻⁶⁴ of the same magnitude.
"""

import numpy as np
import pytest

from animkit.errors import InputError
from animkit.math import xform
from animkit.math.xform import _cofactors

from .reference import LD


def _gamma3(dtype):
    u = np.finfo(dtype).eps / 2
    return 3 * u / (1 - 3 * u)


def _affine_batch(rng, n, dtype, log10_cond):
    """n affine matrices whose 3×3 has singular values 1, 10^-a, 10^-b (a, b ≤ log10_cond)."""
    u, _, vt = np.linalg.svd(rng.normal(size=(n, 3, 3)))
    s = 10.0 ** -rng.uniform(0, log10_cond, (n, 3))
    s[:, 0] = 1
    m = np.zeros((n, 4, 4))
    m[:, :3, :3] = u @ (s[:, :, None] * vt) * rng.uniform(0.1, 10, (n, 1, 1))
    m[:, :3, 3] = rng.uniform(-100, 100, (n, 3))
    m[:, 3, 3] = 1
    return m.astype(dtype)


def _ld_inverse_block(m):
    """Inverse of the 3×3 blocks by the adjugate in longdouble (≥ 1000× the precision)."""
    cof, det = _cofactors(m[..., :3, :3].astype(LD))
    return np.swapaxes(cof, -1, -2) / det[..., None, None]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("log10_cond", [0.5, 4])  # well-conditioned and ill-conditioned (1e4)
def test_affine_inverse_is_as_accurate_as_the_previous_formula(dtype, log10_cond):
    rng = np.random.default_rng(11)
    m = _affine_batch(rng, 400, dtype, log10_cond if dtype == np.float64 else min(log10_cond, 2))
    inv = xform.affine_inverse(m)
    cof, det = _cofactors(m[..., :3, :3])
    block = np.swapaxes(cof, -1, -2) / det[..., None, None]
    # The 3×3 block: the previous code's arithmetic (adjugate / det), bit for bit.
    np.testing.assert_array_equal(inv[..., :3, :3], block)
    np.testing.assert_array_equal(inv[..., 3, :], np.broadcast_to([0, 0, 0, 1], (400, 4)))
    t = m[..., :3, 3]
    previous_t = -(block @ t[..., None])[..., 0]  # the previous translation (matmul)
    magnitude = np.abs(block).astype(LD) @ np.abs(t).astype(LD)[..., None]
    bound = (_gamma3(dtype) + 3 * 2.0**-64) * magnitude[..., 0]
    exact_t = -(block.astype(LD) @ t.astype(LD)[..., None])[..., 0]
    # Each is one rounding of the same −A⁻¹ t (with the block as computed): within γ₃ of it.
    assert (np.abs(inv[..., :3, 3] - exact_t) <= bound).all()
    # Against the true inverse, the new error exceeds the previous one by at most the two
    # roundings' difference (2 γ₃ Σ|x||t|), element by element.
    true_t = -(_ld_inverse_block(m) @ t.astype(LD)[..., None])[..., 0]
    new_err = np.abs(inv[..., :3, 3] - true_t)
    old_err = np.abs(previous_t - true_t)
    assert (new_err <= old_err + 2 * bound).all()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_normal_matrix_is_the_cofactor_matrix_over_the_determinant(dtype):
    rng = np.random.default_rng(5)
    m = _affine_batch(rng, 50, dtype, 2)
    cof, det = _cofactors(m[..., :3, :3])
    expected = cof / det[..., None, None]
    np.testing.assert_array_equal(xform.normal_matrix(m), expected)
    np.testing.assert_array_equal(xform.normal_matrix(np.ascontiguousarray(m[..., :3, :3])), expected)


def test_mixed_scales_fail_the_batch_proof_but_every_matrix_is_regular():
    # A 1e-6 scale next to a 1e3 one: the batch's smallest |det| (1e-18) is far below
    # 1e-14 · 1e9, yet each matrix on its own passes (|det| = s³ > 1e-14 s³).
    m = np.stack([np.diag([1e-6, 1e-6, 1e-6, 1]), np.diag([1e3, 1e3, 1e3, 1])])
    inv = xform.affine_inverse(m)
    np.testing.assert_allclose(inv[0].diagonal(), [1e6, 1e6, 1e6, 1], rtol=1e-15)
    np.testing.assert_allclose(inv[1].diagonal(), [1e-3, 1e-3, 1e-3, 1], rtol=1e-15)


def test_a_singular_matrix_is_named_even_next_to_a_non_finite_one():
    m = np.stack([np.eye(4)] * 4)
    m[1, 0, 0] = np.nan  # passes through as NaN (its determinant is NaN)
    m[2, 1] = 0  # singular
    with pytest.raises(InputError, match=r"m: linear part \(upper 3x3\) is singular .* at index \(2,\)"):
        xform.affine_inverse(m)
    with pytest.raises(InputError, match=r"at index \(2,\)"):
        xform.normal_matrix(m)
    m[2] = np.eye(4)
    inv = xform.affine_inverse(m)
    assert np.isnan(inv[1]).any() and np.isfinite(inv[[0, 2, 3]]).all()


def test_last_row_round_off_is_accepted_and_a_projection_named_even_next_to_nan():
    m = np.stack([np.eye(4)] * 3)
    m[0, 3, :3] = [1e-12, -1e-17, 0]  # round-off (≤ 1e-9): affine
    np.testing.assert_array_equal(xform.affine_inverse(m)[0, 3], [0, 0, 0, 1])
    m[1, 3, 0] = np.nan  # a NaN maximum must not hide the projection after it
    m[2, 3, 2] = -1e-8
    with pytest.raises(InputError, match=r"m: last row is not \(0, 0, 0, 1\).* at index \(2,\)"):
        xform.affine_inverse(m)
    with pytest.raises(InputError, match=r"at index \(2,\)"):
        xform.decompose_trs(m)

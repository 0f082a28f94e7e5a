"""Blend shapes (eq. 4.61) with dense and sparse offsets, in-betweens, normal offsets; the linear
morph of eq. 4.60."""

import numpy as np
import pytest

from animkit.anim.blendshapes import BlendShape, Inbetween, apply_blend_shapes, linear_morph
from animkit.errors import InputError


def test_dense_and_sparse_offsets_add_weighted_deltas(float_dtype):
    rng = np.random.default_rng(0)
    neutral = rng.normal(size=(6, 3)).astype(float_dtype)
    dense = rng.normal(size=(6, 3)).astype(np.float32)
    sparse = rng.normal(size=(2, 3)).astype(np.float32)
    shapes = [BlendShape("a", dense), BlendShape("b", sparse, point_indices=[1, 4])]
    weights = np.array([[0.5, -1.0], [2.0, 1.5]])  # negative weights and weights > 1 are fine
    out = apply_blend_shapes(neutral, shapes, weights)
    assert out.dtype == float_dtype and out.shape == (2, 6, 3)
    for f in range(2):
        expected = neutral.astype(np.float64) + weights[f, 0] * dense
        expected[[1, 4]] += weights[f, 1] * sparse
        np.testing.assert_allclose(out[f], expected, atol=1e-6 if float_dtype == np.float32 else 1e-12)


def test_inbetweens_blend_the_two_bracketing_sub_shapes():
    # Sub-shapes at weights -0.5 (I1), 0 (rest), 0.5 (I2), 1 (primary), 1.5 (I3): a weight
    # between two of them mixes those two linearly; outside, the nearest pair extrapolates.
    primary = np.array([[1.0, 0, 0]])
    i1, i2, i3 = np.array([[0, 1.0, 0]]), np.array([[0, 0, 1.0]]), np.array([[2.0, 2, 2]])
    shape = BlendShape("s", primary, inbetweens=(Inbetween(1.5, i3), Inbetween(-0.5, i1), Inbetween(0.5, i2)))
    cases = {0.25: 0.5 * i2, 0.75: 0.5 * i2 + 0.5 * primary, 1.25: 0.5 * primary + 0.5 * i3,
             -0.25: 0.5 * i1, 2.0: -1.0 * primary + 2.0 * i3, -1.0: 2.0 * i1, 1.0: primary}
    weights = np.array(list(cases))[:, None]
    out = apply_blend_shapes(np.zeros((1, 3)), [shape], weights)
    np.testing.assert_allclose(out[:, 0], np.concatenate(list(cases.values())), atol=1e-12)


def test_without_inbetweens_the_weight_scales_the_offsets_linearly():
    shape = BlendShape("s", np.array([[1.0, 2, 3]]))
    out = apply_blend_shapes(np.zeros((1, 3)), [shape], np.array([[-0.499], [1.5]]))
    np.testing.assert_allclose(out[:, 0], [[-0.499, -0.998, -1.497], [1.5, 3, 4.5]], atol=1e-12)


def test_normal_offsets_move_and_renormalize_normals():
    shape = BlendShape("s", np.zeros((1, 3)), point_indices=[0], normal_offsets=np.array([[1.0, 0, 0]]))
    normals = np.array([[0, 0, 1.0], [0, 1.0, 0]])
    _, n = apply_blend_shapes(np.zeros((2, 3)), [shape], np.array([1.0]), normals=normals)
    np.testing.assert_allclose(n, [[1 / np.sqrt(2), 0, 1 / np.sqrt(2)], [0, 1, 0]], atol=1e-12)


def test_shapes_of_weight_zero_are_skipped():
    # A shape whose point indices do not fit this mesh would raise if it were evaluated.
    broken = BlendShape("broken", np.ones((1, 3)), point_indices=[99])
    out = apply_blend_shapes(np.zeros((3, 3)), [broken], np.zeros((4, 1)))
    np.testing.assert_array_equal(out, 0)
    with pytest.raises(InputError, match="point 99"):
        apply_blend_shapes(np.zeros((3, 3)), [broken], np.ones((4, 1)))


def test_repeated_point_indices_accumulate():
    shape = BlendShape("s", np.array([[1.0, 0, 0], [2.0, 0, 0]]), point_indices=[1, 1])
    out = apply_blend_shapes(np.zeros((2, 3)), [shape], np.array([1.0]))
    np.testing.assert_allclose(out[1], [3, 0, 0])


def test_linear_morph_is_equation_4_60_held_at_the_ends():
    p0, p1 = np.zeros((2, 3)), np.ones((2, 3))
    out = linear_morph(p0, p1, [0.0, 1.0, 1.5, 3.0, 9.0], 1.0, 3.0)
    np.testing.assert_allclose(out[:, 0, 0], [0, 0, 0.25, 1, 1])


def test_bad_blend_shapes_raise():
    with pytest.raises(InputError, match="weights"):
        apply_blend_shapes(np.zeros((2, 3)), [BlendShape("s", np.zeros((2, 3)))], np.zeros((3, 2)))
    with pytest.raises(InputError, match="in-betweens|inbetweens"):
        BlendShape("s", np.zeros((1, 3)), inbetweens=(Inbetween(1.0, np.zeros((1, 3))),))
    with pytest.raises(InputError, match="point_indices"):
        BlendShape("s", np.zeros((2, 3)), point_indices=[0])

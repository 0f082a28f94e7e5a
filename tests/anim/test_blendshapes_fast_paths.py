"""Sparse blend shapes: whether their point indices are distinct is decided once per shape
(strictly increasing → distinct without a sort, else np.unique); every order must still add
each offset to its point, repeated points accumulating (UsdSkel's rule). Exact: the offsets
are small integers, so every sum is exact in float32."""

import numpy as np
import pytest

from animkit.anim.blendshapes import BlendShape, apply_blend_shapes
from animkit.errors import InputError


@pytest.mark.parametrize("indices", [[0, 2, 3], [3, 0, 2], [2, 0, 2], [0, 1, 1], [3, 3, 3]])
def test_sparse_offsets_land_on_their_points_in_any_order(indices):
    offsets = np.array([[1, 0, 0], [0, 2, 0], [0, 0, 4]], np.float32)
    shape = BlendShape("s", offsets, np.array(indices))
    points = np.zeros((4, 3), np.float32)
    expected = np.zeros((2, 4, 3), np.float32)
    for k, i in enumerate(indices):
        expected[0, i] += 1.0 * offsets[k]
        expected[1, i] += 3.0 * offsets[k]
    got = apply_blend_shapes(points, [shape], np.array([[1.0], [3.0]]))
    np.testing.assert_array_equal(got, expected)


def test_a_point_index_beyond_the_mesh_is_named_on_every_evaluation():
    shape = BlendShape("s", np.ones((2, 3), np.float32), np.array([1, 5]))
    for _ in range(2):  # the second evaluation reads the remembered range
        with pytest.raises(InputError, match=r"s.point_indices: offset 1 names point 5, the mesh has 4"):
            apply_blend_shapes(np.zeros((4, 3), np.float32), [shape], np.array([1.0]))
    np.testing.assert_array_equal(apply_blend_shapes(np.zeros((6, 3), np.float32), [shape], np.array([1.0]))[5], [1, 1, 1])

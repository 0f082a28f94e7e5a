"""The fast paths behind load + bake: what they compute must stay what their definitions say."""

import numpy as np
import pytest

from animkit.anim.influences import Influences
from animkit.scene import Skin


@pytest.mark.parametrize("seed", range(5))
def test_used_joints_are_the_sorted_joints_with_a_nonzero_weight(seed):
    rng = np.random.default_rng(seed)
    indices = rng.integers(0, 30, size=(200, 4))
    weights = rng.uniform(size=(200, 4)).astype(np.float32)
    weights[rng.uniform(size=weights.shape) < 0.5] = 0  # zero slots name joints that must not count
    weights[0, 0] = -0.25  # negative weights are weights (UsdSkel allows them)
    used = Skin(Influences(indices, weights), np.eye(4)).used_joints()
    expected = sorted({int(j) for j, w in zip(indices.ravel(), weights.ravel()) if w != 0})
    assert used.tolist() == expected
    assert used.dtype == np.int32


def test_used_joints_of_weightless_influences_are_empty():
    used = Skin(Influences(np.zeros((3, 2), int), np.zeros((3, 2), np.float32)), np.eye(4)).used_joints()
    assert used.shape == (0,)

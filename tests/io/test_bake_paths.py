"""The fast paths behind load + bake: what they compute must stay what their definitions say."""

import numpy as np
import pytest

from animkit.anim.influences import Influences
from animkit.scene import Skin
from tests.conftest import shared_file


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


_ASSETS = ["CesiumMan.usdz", "RiggedSimple.usdz", "skel_blendshapes.usda", "skel_blendshapes_normals.usda",
           "skel_dqs.usda", "skel_lbs.usda", "skinned_arm.usda"]


@pytest.mark.parametrize("asset", _ASSETS)
@pytest.mark.parametrize("method", [None, "dqs", "cor"])
def test_bake_reading_points_only_equals_evaluating_the_full_load(asset, method):
    # bake leaves faces, normals and UVs unread (cor reads the triangles it needs): the points
    # it returns must be exactly those of evaluating what load reads (same arithmetic: bit-equal).
    from animkit.io import usd
    from animkit.scene import evaluate

    path = shared_file("usd", asset)
    scene = usd.load(path)
    codes = usd.time_codes(scene)[::4]
    baked = usd.bake(path, codes, method=method)
    assert sorted(baked) == sorted(m.path for m in scene.meshes)
    for mesh in scene.meshes:
        expected = evaluate(scene, mesh, codes / scene.frames_per_second, method=method)
        assert baked[mesh.path].dtype == np.float32
        np.testing.assert_array_equal(baked[mesh.path], expected)


def test_a_points_only_read_keeps_what_evaluation_needs_and_reads_no_surface():
    from animkit.io import usd

    path = shared_file("usd", "CesiumMan.usdz")
    full, points_only = usd.load(path), usd._read_scene(path, geometry=False)
    for a, b in zip(full.meshes, points_only.meshes):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.skin.influences.indices, b.skin.influences.indices)
        assert b.faces.shape == (0, 3) and b.normals is None and b.uvs is None
        assert a.faces.shape[0] > 0 and a.normals is not None

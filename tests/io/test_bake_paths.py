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


def _pieces_scene(*, clip, method, geom_bind, skel_to_world, pieces=4):
    """A Scene of ``pieces`` skinned meshes cut from one synthetic tube, all bound to one rig."""
    from animkit.anim import synthetic
    from animkit.scene import Mesh, Rig, Scene, TransformTrack

    rig, anim = synthetic.joint_chain(rings=12, joints=6)
    empty3, empty = np.zeros((0, 3), np.int32), np.zeros(0, np.int32)
    meshes = []
    for k, rows in enumerate(np.array_split(np.arange(rig.points.shape[0]), pieces)):
        skin = Skin(Influences(rig.indices[rows], rig.weights[rows]), geom_bind, method)
        meshes.append(Mesh(f"/Piece{k}", rig.points[rows].astype(np.float32), empty3, empty, empty3, empty,
                           TransformTrack.constant(), rig=0, skin=skin))
    world = TransformTrack(np.array([0.0, 2.0]), np.stack([np.eye(4), skel_to_world]))
    return Scene(tuple(meshes), (Rig("/Skel", rig.skeleton, anim if clip else None, world),)), anim.times


@pytest.mark.parametrize("method", ["lbs", "dqs"])
@pytest.mark.parametrize("clip", [True, False])
@pytest.mark.parametrize("stretched", [False, True])
def test_meshes_of_one_rig_skinned_together_equal_each_evaluated_alone(method, clip, stretched):
    # One skinning call over all the pieces' points: each vertex's arithmetic is its own, so
    # the pieces must be bit-equal to evaluating each mesh on its own. A stretched skeleton
    # transform takes DQS's path that applies it after skinning; a geomBindTransform and the
    # rest pose (no clip) take theirs.
    from animkit.scene import evaluate, evaluate_meshes

    geom_bind = np.eye(4)
    geom_bind[:3, 3] = [0.5, -0.25, 0.125]
    skel_to_world = np.diag([1.0, 2.0, 1.0, 1.0]) if stretched else np.eye(4)
    skel_to_world[:3, 3] = [1.0, 2.0, 3.0]
    scene, keys = _pieces_scene(clip=clip, method=method, geom_bind=geom_bind, skel_to_world=skel_to_world)
    times = np.linspace(keys[0], keys[-1], 7)
    done = []
    together = evaluate_meshes(scene, times, progress=done.append)
    assert list(together) == [m.path for m in scene.meshes] and done == [1] * len(scene.meshes)
    for mesh in scene.meshes:
        alone = evaluate(scene, mesh, times)
        assert together[mesh.path].dtype == np.float32
        np.testing.assert_array_equal(together[mesh.path], alone)


def test_skinning_together_keeps_meshes_of_other_influence_counts_and_blend_shapes_apart():
    # skel_lbs.usda: one rig, meshes of 3 and of 2 influences per point (the latter skinned
    # together); skel_blendshapes.usda: a blend-shape mesh evaluated on its own.
    from animkit.io import usd
    from animkit.scene import evaluate, evaluate_meshes

    for asset in ("skel_lbs.usda", "skel_blendshapes.usda"):
        scene = usd.load(shared_file("usd", asset))
        times = usd.time_codes(scene) / scene.frames_per_second
        together = evaluate_meshes(scene, times)
        for mesh in scene.meshes:
            np.testing.assert_array_equal(together[mesh.path], evaluate(scene, mesh, times))


@pytest.mark.parametrize("projective", [None, "rest", "to_world"])
def test_pose_kernel_equals_its_numpy_twin_for_affine_and_projective_matrices(projective):
    # animkit/native/_pose.c multiplies affine matrices without their last row's zeros and
    # applies the skeleton's world transform at the roots; a projective rest or world
    # transform must take the full products (the affine ones would drop its last row). The
    # twin's matmul may round each 4-term sum differently (BLAS) and applies the world
    # transform last: a few ulps per product over a 4-joint chain of O(1) entries, far below
    # 1e-12, while a dropped projective row would be off by ~1e-2.
    from animkit.anim import skeleton as module
    from animkit.anim.clip import Clip
    from animkit.math import quat, xform

    if module._native is None:
        pytest.skip("animkit.native._pose is not built")
    rng = np.random.default_rng(5)
    local = xform.compose_trs(rng.normal(size=(4, 3)), quat.normalize(rng.normal(size=(4, 4))), rng.uniform(0.5, 2, (4, 3)))
    parents = np.array([-1, 0, 1, 2])
    bind = np.stack([local[0], local[0] @ local[1], local[0] @ local[1] @ local[2], local[0] @ local[1] @ local[2] @ local[3]])
    rest = local.copy()
    if projective == "rest":
        rest[3, 3] = [0.1, -0.05, 0.02, 1.0]  # the undriven joint
    skel = module.Skeleton(["a", "a/b", "a/b/c", "a/b/c/d"], parents, bind, rest)
    keys = 5
    clip = Clip(np.arange(keys) / 24.0, ["a", "a/b", "a/b/c"], rng.normal(size=(keys, 3, 3)),
                quat.normalize(rng.normal(size=(keys, 3, 4))), rng.uniform(0.5, 2, (keys, 3, 3)))
    to_world = None if projective is None else xform.compose_trs(rng.normal(size=3), quat.normalize(rng.normal(size=4)))
    if projective == "to_world":
        to_world[3] = [0.03, 0.0, -0.02, 1.0]
    got = skel.evaluate(clip, to_world=to_world)
    ref = skel._evaluate_numpy(clip, None, None, "slerp", to_world, np.full((4, 4), np.nan))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())

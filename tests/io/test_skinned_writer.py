"""``usd.write_skinned_mesh``: a rig written as UsdSkel reads back as the same rig, and USD's own
skinning of the written file agrees with animkit's (the benchmark's synthetic characters are
made this way). Also: the reference bake keeps an asset's own time-code rate."""

import numpy as np
import pytest
from pxr import Usd, UsdSkel

from animkit.anim.skeleton import Skeleton
from animkit.anim.synthetic import joint_chain
from animkit.errors import InputError
from animkit.io import usd
from tests.io.usd_reference import diagonal

POINT_TOL = 1e-5  # of the bbox diagonal, as tests/io/test_usd.py (float32 on both sides)


def _small_chain():
    rig, clip = joint_chain(joints=6, rings=40, segments=12)
    return rig, clip.sample(np.arange(20) / 10.0)  # every key a whole time code at 10 fps


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_written_rig_reads_back_as_the_same_rig(tmp_path, method):
    rig, clip = _small_chain()
    path = usd.write_skinned_mesh(tmp_path / "chain.usda", rig.points, rig.faces, rig.skeleton, rig.indices,
                                  rig.weights, clip, method=method, frames_per_second=10.0)
    scene = usd.load(path)
    (mesh,), (loaded,) = scene.meshes, scene.rigs
    np.testing.assert_array_equal(mesh.points, rig.points)
    np.testing.assert_array_equal(mesh.faces, rig.faces)
    np.testing.assert_array_equal(mesh.skin.influences.indices, rig.indices)
    np.testing.assert_array_equal(mesh.skin.influences.weights, rig.weights)
    assert mesh.skin.method == method
    np.testing.assert_array_equal(loaded.skeleton.parents, rig.skeleton.parents)
    np.testing.assert_array_equal(loaded.skeleton.bind_transforms, rig.skeleton.bind_transforms)
    np.testing.assert_array_equal(loaded.skeleton.rest_transforms, rig.skeleton.rest_transforms)
    np.testing.assert_allclose(loaded.clip.times, clip.times, rtol=1e-15)
    # Keys are stored as float32 translations/quaternions and half scales (UsdSkel's types).
    np.testing.assert_allclose(loaded.clip.translations, clip.translations, atol=1e-6)
    assert np.abs(np.abs((loaded.clip.rotations * clip.rotations).sum(-1)) - 1).max() < 1e-6
    np.testing.assert_allclose(loaded.clip.scales, clip.scales, rtol=1e-3)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_usd_skins_the_written_rig_as_animkit_does_at_every_frame(tmp_path, method):
    rig, clip = _small_chain()
    path = usd.write_skinned_mesh(tmp_path / "chain.usdc", rig.points, rig.faces, rig.skeleton, rig.indices,
                                  rig.weights, clip, method=method, frames_per_second=10.0)
    ours = usd.bake(path)["/Root/Mesh"]
    ref, _, baked = usd.usdskel_bake(path)["/Root/Mesh"]
    # Every frame is baked at its own time code: the 10 fps asset under the reference's root
    # layer keeps its rate (a 24 fps root layer would rescale its samples by 2.4).
    assert baked.all() and ours.shape == ref.shape == (20, rig.points.shape[0], 3)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=POINT_TOL * diagonal(ref))


def test_joint_paths_are_built_from_the_parents(tmp_path):
    eye = np.tile(np.eye(4), (3, 1, 1))
    skeleton = Skeleton(["hip", "knee", "toe tip"], [-1, 0, 1], eye, eye)
    path = usd.write_skinned_mesh(tmp_path / "leg.usda", np.zeros((3, 3)), np.array([[0, 1, 2]]), skeleton,
                                  np.array([[0], [1], [2]]), np.ones((3, 1)))
    stage = Usd.Stage.Open(str(path))
    joints = list(UsdSkel.Skeleton(stage.GetPrimAtPath("/Root/Skeleton")).GetJointsAttr().Get())
    assert joints == ["hip", "hip/knee", "hip/knee/toe_tip"]
    # LBS is UsdSkel's default: nothing is authored for it.
    assert not stage.GetPrimAtPath("/Root/Mesh").GetAttribute("primvars:skel:skinningMethod").HasAuthoredValue()


def test_write_skinned_mesh_rejects_bad_input_naming_it(tmp_path):
    rig, clip = _small_chain()
    args = (rig.points, rig.faces, rig.skeleton, rig.indices, rig.weights, clip)
    with pytest.raises(InputError, match="path"):
        usd.write_skinned_mesh(tmp_path / "chain.abc", *args)
    with pytest.raises(InputError, match="method"):
        usd.write_skinned_mesh(tmp_path / "chain.usda", *args, method="cor")
    with pytest.raises(InputError, match="faces"):
        usd.write_skinned_mesh(tmp_path / "chain.usda", rig.points, rig.faces + rig.points.shape[0], *args[2:])
    with pytest.raises(InputError, match="indices"):
        usd.write_skinned_mesh(tmp_path / "chain.usda", rig.points, rig.faces, rig.skeleton, rig.indices + 6, *args[4:])
    assert not (tmp_path / "chain.usda").exists()  # nothing half-written


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_a_rig_written_in_parts_skins_each_part_as_usd_does_and_as_the_whole(tmp_path, method):
    rig, clip = _small_chain()
    parts = np.array_split(np.arange(rig.faces.shape[0]), 3)
    path = usd.write_skinned_mesh(tmp_path / "parts.usdc", rig.points, rig.faces, rig.skeleton, rig.indices,
                                  rig.weights, clip, method=method, frames_per_second=10.0, parts=parts)
    whole = usd.bake(usd.write_skinned_mesh(tmp_path / "whole.usdc", rig.points, rig.faces, rig.skeleton,
                                            rig.indices, rig.weights, clip, method=method,
                                            frames_per_second=10.0))["/Root/Mesh"]
    ours, reference = usd.bake(path), usd.usdskel_bake(path)
    assert sorted(ours) == sorted(reference) == [f"/Root/Mesh_{k}" for k in range(3)]
    scene = usd.load(path)
    for k, rows in enumerate(parts):
        used = np.unique(rig.faces[rows])
        mesh = scene.mesh(f"/Root/Mesh_{k}")
        # Each part holds the points its faces use, with their influences, and the same faces.
        np.testing.assert_array_equal(mesh.points, rig.points[used].astype(np.float32))
        np.testing.assert_array_equal(used[mesh.faces], rig.faces[rows])
        ref, _, baked = reference[mesh.path]
        np.testing.assert_allclose(ours[mesh.path], ref, rtol=0, atol=POINT_TOL * diagonal(ref))
        # A vertex's skinning depends on its own influences only: exactly the whole mesh's.
        np.testing.assert_array_equal(ours[mesh.path], whole[:, used])


def test_parts_must_index_the_faces(tmp_path):
    rig, clip = _small_chain()
    with pytest.raises(InputError, match=r"parts\[1\]: expected a 1-D integer array of face indices"):
        usd.write_skinned_mesh(tmp_path / "bad.usda", rig.points, rig.faces, rig.skeleton, rig.indices,
                               rig.weights, parts=[np.arange(3), np.array([rig.faces.shape[0]])])

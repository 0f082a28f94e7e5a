"""Evaluation shortcuts agree with the general path they stand in for.

- Sampling exactly at key times takes the keys (no interpolation); it must equal interpolating
  at those times, which the general path does when one time in the request is not a key.
- ``Clip.sample_arrays`` is ``Clip.sample`` without building a Clip.
- A clip that drives every joint in stored order skips the rest-pose copy; a clip that drives a
  subset or another order must leave the other joints at rest.
- The skinning transforms use a cached M⁻¹; they must equal ``B · inv(M)``.

Tolerances: interpolating at s = 0 or 1 reproduces a key to rounding (a few ulps of values
O(1), so 1e-12); products of a few 4×4 float64 matrices of entries O(1) agree to 1e-12.
"""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.anim.clip import Clip, aligned_rotations
from animkit.anim.skeleton import Skeleton
from animkit.math import quat, xform

TOL = 1e-12


def _clip(seed, keys=6, names=("a", "b", "c")):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.1, 1.0, keys))
    rotations = quat.normalize(rng.normal(size=(keys, len(names), 4)))
    rotations[1::2] *= -1  # hemisphere flips between keys
    return Clip(times, names, rng.normal(size=(keys, len(names), 3)), rotations,
                rng.uniform(0.5, 2, (keys, len(names), 3)), ("smile",), rng.normal(size=(keys, 1)))


def _skeleton(seed, names=("a", "b", "c", "d")):
    rng = np.random.default_rng(seed)
    count = len(names)
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, count)])
    rest = xform.compose_trs(rng.normal(size=(count, 3)), quat.normalize(rng.normal(size=(count, 4))))
    bind = xform.compose_trs(rng.normal(size=(count, 3)), quat.normalize(rng.normal(size=(count, 4))),
                             rng.uniform(0.5, 2, (count, 3)))
    return Skeleton(names, parents, bind, rest)


@pytest.mark.parametrize("mode", ["slerp", "squad"])
@given(seed=st.integers(0, 2**32 - 1))
def test_sampling_at_key_times_equals_interpolating_there(mode, seed):
    clip = _clip(seed)
    rng = np.random.default_rng(seed)
    picks = rng.permutation(clip.times.size)
    t = clip.times[picks]
    _, tr, rot, sc, w = clip.sample_arrays(t, rotation=mode)
    np.testing.assert_array_equal(tr, clip.translations[picks])
    np.testing.assert_array_equal(sc, clip.scales[picks])
    np.testing.assert_array_equal(w, clip.blend_shape_weights[picks])
    np.testing.assert_array_equal(rot, aligned_rotations(clip.rotations)[picks])
    # A time between keys forces the interpolating path for the whole request.
    between = np.append(t, 0.5 * (clip.times[0] + clip.times[1]))
    _, tr2, rot2, sc2, w2 = clip.sample_arrays(between, rotation=mode)
    np.testing.assert_allclose(tr2[:-1], tr, rtol=0, atol=TOL)
    np.testing.assert_allclose(sc2[:-1], sc, rtol=0, atol=TOL)
    np.testing.assert_allclose(w2[:-1], w, rtol=0, atol=TOL)
    np.testing.assert_allclose(rot2[:-1], rot, rtol=0, atol=TOL)


def test_times_outside_the_keys_hold_the_end_keys():
    clip = _clip(3)
    _, tr, rot, _, _ = clip.sample_arrays([clip.times[0] - 1, clip.times[-1] + 1])
    np.testing.assert_allclose(tr, clip.translations[[0, -1]], rtol=0, atol=TOL)
    np.testing.assert_allclose(np.abs(np.einsum("fjc,fjc->fj", rot, clip.rotations[[0, -1]])), 1, rtol=0, atol=TOL)


@pytest.mark.parametrize("mode", ["slerp", "squad"])
def test_sample_arrays_are_the_sampled_clip(mode):
    clip = _clip(5)
    t = np.linspace(clip.times[0] - 0.2, clip.times[-1] + 0.2, 17)
    sampled = clip.sample(t, rotation=mode)
    times, tr, rot, sc, w = clip.sample_arrays(t, rotation=mode)
    np.testing.assert_array_equal(times, sampled.times)
    np.testing.assert_array_equal(tr, sampled.translations)
    np.testing.assert_allclose(rot, sampled.rotations, rtol=0, atol=TOL)  # Clip renormalizes
    np.testing.assert_array_equal(sc, sampled.scales)
    np.testing.assert_array_equal(w, sampled.blend_shape_weights)


@pytest.mark.parametrize("names", [("a", "b", "c", "d"), ("d", "b", "a", "c"), ("c", "a")])
def test_local_transforms_place_driven_joints_and_keep_the_rest(names):
    skeleton = _skeleton(7)
    clip = _clip(8, names=names)
    local = skeleton.local_transforms(clip)
    composed = xform.compose_trs(clip.translations, clip.rotations, clip.scales)
    for stored, name in enumerate(skeleton.names):
        expected = composed[:, names.index(name)] if name in names else skeleton.rest_transforms[stored]
        np.testing.assert_allclose(local[:, stored], np.broadcast_to(expected, local[:, stored].shape),
                                   rtol=0, atol=TOL)


def test_skinning_transforms_are_world_times_inverse_bind():
    skeleton = _skeleton(9)
    clip = _clip(10, names=skeleton.names)
    world = skeleton.world_transforms(skeleton.local_transforms(clip))
    expected = world @ np.linalg.inv(skeleton.bind_transforms)
    for _ in range(2):  # the second call uses the cached inverse
        # 1e-10: inv(M) of scales down to 0.5 and four chained products grow entries to O(10).
        np.testing.assert_allclose(skeleton.skinning_transforms(world), expected, rtol=0, atol=1e-10)


def test_meshes_of_one_rig_share_one_evaluation_and_each_gets_its_own_result(monkeypatch):
    # Two meshes bound to disjoint joints of one rig: the rig is evaluated once for both, and
    # each mesh's points equal those of a scene that holds only that mesh (exact: the same
    # transforms reach the same skinning call).
    from animkit.anim.influences import Influences
    from animkit.scene import Mesh, Rig, Scene, Skin, TransformTrack, evaluate

    names = ("a", "b", "c", "d")
    skel = _skeleton(3, names)
    clip = _clip(4, names=names)
    rig = Rig("/Rig", skel, clip, TransformTrack.constant(xform.compose_trs([1.0, 2, 3], [0, 0, 0.6, 0.8])))
    rng = np.random.default_rng(5)

    def mesh(path, joints):
        points = rng.normal(size=(5, 3)).astype(np.float32)
        idx = np.array(joints)[rng.integers(0, len(joints), (5, 2))]
        return Mesh(path=path, points=points, faces=np.array([[0, 1, 2]], np.int32), triangle_face=np.zeros(1, np.int32),
                    corners=np.arange(3, dtype=np.int32)[None], corner_points=np.arange(3, dtype=np.int32),
                    local_to_world=TransformTrack.constant(), rig=0,
                    skin=Skin(Influences(idx, rng.uniform(0.2, 1, (5, 2)).astype(np.float32)), np.eye(4)))

    first, second = mesh("/A", [0, 1]), mesh("/B", [2, 3])
    both = Scene(meshes=(first, second), rigs=(rig,))
    t = np.linspace(clip.times[0], clip.times[-1], 7)
    calls = []
    original = Skeleton.evaluate
    monkeypatch.setattr(Skeleton, "evaluate", lambda self, *a, **k: calls.append(k.get("joints")) or original(self, *a, **k))
    shared = [evaluate(both, m, t) for m in (first, second)]
    assert len(calls) == 1 and set(calls[0].tolist()) == {0, 1, 2, 3}
    for m, got in zip((first, second), shared):
        alone = evaluate(Scene(meshes=(m,), rigs=(rig,)), m, t)
        np.testing.assert_array_equal(got, alone)

"""Skeleton topology (sorting, bad parents, cycles) and evaluation local → world → skinning."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.anim.clip import Clip
from animkit.anim.skeleton import Skeleton, topological_order
from animkit.errors import InputError
from animkit.math import quat, xform


def _random_tree(seed, count):
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, i)) for i in range(1, count)])  # sorted tree
    perm = rng.permutation(count)  # shuffled: input joint perm[i] is sorted joint i
    inv = np.argsort(perm)
    shuffled_parents = np.empty(count, dtype=np.int64)
    shuffled_parents[perm] = np.where(parents >= 0, perm[np.maximum(parents, 0)], -1)
    local = xform.compose_trs(rng.normal(size=(count, 3)), quat.normalize(rng.normal(size=(count, 4))))
    return shuffled_parents, local[inv], rng


def _world_by_recursion(parents, local):
    """World transforms by walking up each joint's chain (the obvious, slow way)."""
    out = []
    for j in range(len(parents)):
        m = local[j]
        p = parents[j]
        while p >= 0:
            m = local[p] @ m
            p = parents[p]
        out.append(m)
    return np.stack(out)


@given(st.integers(0, 10_000), st.integers(1, 30))
def test_any_joint_order_is_sorted_parents_first_and_mapped_back(seed, count):
    parents, local, _ = _random_tree(seed, count)
    names = [f"joint{i}" for i in range(count)]
    skel = Skeleton(names, parents, local, local)
    assert (skel.parents < np.arange(count)).all()
    # order / input_to_sorted map between input and stored joints.
    assert [skel.names[skel.input_to_sorted[i]] for i in range(count)] == names
    np.testing.assert_array_equal(skel.order[skel.input_to_sorted], np.arange(count))
    for stored, parent in enumerate(skel.parents):
        expected = parents[skel.order[stored]]
        assert (parent == -1) == (expected == -1)
        if parent >= 0:
            assert skel.order[parent] == expected
    world = skel.world_transforms(skel.rest_transforms)
    np.testing.assert_allclose(world, _world_by_recursion(parents, local)[skel.order], atol=1e-12)


@pytest.mark.parametrize("parents, message", [
    ([1, 2, 0], "cycle"),
    ([-1, 2, 1], "cycle"),
    ([-1, 1], "joint 1 has parent 1"),
    ([-1, 5], "joint 1 has parent 5"),
    ([-2, 0], "joint 0"),
])
def test_bad_parents_raise_input_error(parents, message):
    count = len(parents)
    eye = np.tile(np.eye(4), (count, 1, 1))
    with pytest.raises(InputError, match=message):
        Skeleton([f"j{i}" for i in range(count)], parents, eye, eye)


def test_duplicate_names_and_bad_matrices_raise():
    eye = np.tile(np.eye(4), (2, 1, 1))
    with pytest.raises(InputError, match="'a'"):
        Skeleton(["a", "a"], [-1, 0], eye, eye)
    with pytest.raises(InputError, match="bind_transforms"):
        Skeleton(["a", "b"], [-1, 0], eye[:1], eye)
    bad = eye.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(InputError, match="rest_transforms: joint 1"):
        Skeleton(["a", "b"], [-1, 0], eye, bad)


def test_bind_pose_gives_identity_skinning_transforms():
    parents, local, _ = _random_tree(5, 12)
    world = _world_by_recursion(parents, local)
    skel = Skeleton([str(i) for i in range(12)], parents, world, local)
    skin = skel.skinning_transforms(skel.world_transforms(skel.rest_transforms))
    np.testing.assert_allclose(skin, np.tile(np.eye(4), (12, 1, 1)), atol=1e-12)


def test_evaluate_all_frames_is_world_times_inverse_bind():
    parents, local, rng = _random_tree(6, 8)
    names = [f"j{i}" for i in range(8)]
    skel = Skeleton(names, parents, _world_by_recursion(parents, local), local)
    frames = 5
    rotations = quat.normalize(rng.normal(size=(frames, 8, 4)))
    translations = rng.normal(size=(frames, 8, 3))
    scales = rng.uniform(0.5, 2, size=(frames, 8, 3))
    # The clip names joints in its own (input) order.
    clip = Clip(np.arange(frames) / 24.0, names, translations, rotations, scales)
    got = skel.evaluate(clip)
    for f in range(frames):
        local_f = xform.compose_trs(translations[f], rotations[f], scales[f])
        world = _world_by_recursion(parents, local_f)[skel.order]
        np.testing.assert_allclose(got[f], world @ np.linalg.inv(skel.bind_transforms), atol=1e-10)


def test_joints_the_clip_does_not_animate_keep_their_rest_transform():
    eye = np.tile(np.eye(4), (2, 1, 1))
    rest = eye.copy()
    rest[1, :3, 3] = [0, 2, 0]
    skel = Skeleton(["a", "a/b"], [-1, 0], eye, rest)
    clip = Clip([0.0], ["a"], [[[1.0, 0, 0]]], [[[0, 0, 0, 1.0]]])
    world = skel.world_transforms(skel.local_transforms(clip))
    np.testing.assert_allclose(world[0, 1, :3, 3], [1, 2, 0])


def test_only_needed_joints_are_evaluated():
    parents = np.array([-1, 0, 1, 0])
    eye = np.tile(np.eye(4), (4, 1, 1))
    skel = Skeleton(list("abcd"), parents, eye, eye)
    world = skel.world_transforms(eye, joints=[skel.index("c")])
    # c needs its ancestors b and a; d is left out (NaN, so using it by mistake shows).
    for name in "abc":
        assert np.isfinite(world[skel.index(name)]).all()
    assert np.isnan(world[skel.index("d")]).all()


def _posed_rig(seed, count=14, keys=6):
    """A shuffled random tree (bind = rest pose) with a clip over part of its joints (in its
    own order, with scales), for the evaluation paths."""
    parents, local, rng = _random_tree(seed, count)
    names = [f"j{i}" for i in range(count)]
    skel = Skeleton(names, parents, _world_by_recursion(parents, local), local)
    driven = [names[i] for i in rng.permutation(count)[: count - 3]]
    clip = Clip(np.cumsum(rng.uniform(0.1, 0.5, keys)), driven, rng.normal(size=(keys, len(driven), 3)),
                quat.normalize(rng.normal(size=(keys, len(driven), 4))), rng.uniform(0.5, 2, (keys, len(driven), 3)))
    return skel, clip, rng


def _times(clip, where):
    # At the keys (the kernel reads them directly) or between and beyond them (sampled first).
    return clip.times if where == "keys" else np.linspace(clip.times[0] - 0.1, clip.times[-1] + 0.1, 9)


@pytest.mark.parametrize("path", ["compiled", "numpy"])
@pytest.mark.parametrize("where", ["keys", "between"])
def test_evaluate_to_world_and_fill_follow_their_definitions(monkeypatch, path, where):
    from animkit.anim import skeleton as module

    if path == "compiled" and module._native is None:
        pytest.skip("animkit.native._pose is not built")
    if path == "numpy":
        monkeypatch.setattr(module, "_native", None)
    skel, clip, rng = _posed_rig(3)
    t = _times(clip, where)
    used = np.array([2, 5, 11])
    to_world = xform.compose_trs(rng.normal(size=(t.size, 3)), quat.normalize(rng.normal(size=(t.size, 4))),
                                 rng.uniform(0.5, 2, (t.size, 3)))
    fill = np.arange(16.0).reshape(4, 4)
    got = skel.evaluate(clip, t, joints=used, to_world=to_world, fill=fill)
    local = skel.local_transforms(clip, t)
    world = np.stack([_world_by_recursion(skel.parents, m) for m in local])
    expected = to_world[:, None] @ world @ np.linalg.inv(skel.bind_transforms)
    # Products of ~10 well-scaled 4x4 matrices (entries O(10)) in float64: rounding is ~1e-14.
    np.testing.assert_allclose(got[:, used], expected[:, used], atol=1e-10)
    others = np.setdiff1d(np.arange(skel.joint_count), used)
    assert (got[:, others] == fill).all()
    one = skel.evaluate(clip, t, to_world=to_world[0])  # one matrix for every frame; no fill
    np.testing.assert_allclose(one, to_world[0] @ world @ np.linalg.inv(skel.bind_transforms), atol=1e-10)


@pytest.mark.parametrize("where", ["keys", "between"])
@given(seed=st.integers(0, 10_000))
def test_compiled_evaluate_equals_its_numpy_twin(where, seed):
    from animkit.anim import skeleton as module

    if module._native is None:
        pytest.skip("animkit.native._pose is not built")
    skel, clip, rng = _posed_rig(seed, count=1 + seed % 20)
    t = _times(clip, where)
    used = np.flatnonzero(rng.random(skel.joint_count) < 0.5)
    to_world = xform.compose_trs(rng.normal(size=3), quat.normalize(rng.normal(size=4)))
    got = skel.evaluate(clip, t, joints=used, to_world=to_world, fill=np.eye(4))
    ref = skel._evaluate_numpy(clip, t, used, "slerp", to_world, np.eye(4))
    # Same formulas (the TRS composition is quat.to_matrix's arithmetic in its order); only the
    # 4x4 products may round differently (NumPy's matmul may call BLAS, which may fuse or
    # reorder the 4-term sums): a few ulps per product, compounded down chains of <= 20 joints.
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * max(1.0, np.abs(ref).max()))


def test_compiled_pose_kernel_rejects_inconsistent_buffers():
    from animkit.anim import skeleton as module

    if module._native is None:
        pytest.skip("animkit.native._pose is not built")
    eye = np.tile(np.eye(4), (2, 1, 1))
    good = dict(trans=np.zeros((1, 2, 3)), rot=np.tile([0, 0, 0, 1.0], (1, 2, 1)), scale=np.ones((1, 2, 3)),
                keys=np.zeros(3, np.int64), where=np.array([0, 1]), rest=eye, parents=np.array([-1, 0]),
                mode=np.array([2, 2], np.uint8), inv_bind=eye, to_world=np.zeros(0), fill=np.eye(4),
                out=np.empty((3, 2, 4, 4)))

    def call(**change):
        a = {**good, **change}
        module._native.skinning_transforms(*a.values(), 1, 2)

    call()  # the consistent set runs
    for change in (dict(keys=np.array([0, 1, 0])), dict(where=np.array([0, 2])), dict(parents=np.array([1, -1])),
                   dict(parents=np.array([-1, 1])), dict(mode=np.array([0, 2], np.uint8)), dict(out=np.empty((2, 2, 4, 4))),
                   dict(trans=np.zeros((1, 1, 3))), dict(to_world=np.zeros((2, 4, 4)))):
        with pytest.raises(ValueError):
            call(**change)


def test_parents_given_first_are_ordered_by_depth_keeping_input_order():
    # Already parent-first (the UsdSkel case, taken by a one-pass shortcut): roots first, then
    # each level in input order, as for any other input.
    parents = np.array([-1, 0, 1, -1, 3, 0, 2])
    depth = np.array([0, 1, 2, 0, 1, 1, 3])
    order = topological_order(parents)
    np.testing.assert_array_equal(order, np.lexsort((np.arange(7), depth)))


def test_compiled_trs_composition_is_bit_equal_to_compose_trs():
    from animkit.anim import skeleton as module

    if module._native is None:
        pytest.skip("animkit.native._pose is not built")
    # Root joints with identity bind transforms: each skinning transform is the composed local
    # TRS times identities (exact), so any difference would be in the composition itself.
    rng = np.random.default_rng(7)
    count, keys = 9, 4
    eye = np.tile(np.eye(4), (count, 1, 1))
    skel = Skeleton([f"r{i}" for i in range(count)], -np.ones(count, np.int64), eye, eye)
    t, r, s = rng.normal(size=(keys, count, 3)), quat.normalize(rng.normal(size=(keys, count, 4))), rng.uniform(0.5, 2, (keys, count, 3))
    clip = Clip(np.arange(keys) / 24.0, skel.names, t, r, s)
    np.testing.assert_array_equal(skel.evaluate(clip), xform.compose_trs(clip.translations, clip.rotations, clip.scales))

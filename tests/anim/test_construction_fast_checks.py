"""Skeleton, Clip and influences validate by cheap proofs (a sum, a min/max, one pass over the
joints) and look for the offender only when a proof fails. These tests hit every fallback:
the errors still name the right joint, key, channel or vertex, and inputs that fail only the
proof (a finite sum that overflows, parents listed children first) are still accepted with the
results the definitions give.
"""

import numpy as np
import pytest

from animkit.anim.clip import Clip
from animkit.anim.influences import Influences, check_influences
from animkit.anim.skeleton import Skeleton, topological_order
from animkit.errors import InputError


def _skeleton(parents, bind=None):
    n = len(parents)
    eye = np.broadcast_to(np.eye(4), (n, 4, 4))
    return Skeleton([f"j{i}" for i in range(n)], np.array(parents), eye if bind is None else bind, eye)


def test_parents_before_children_sort_by_depth_keeping_input_order():
    # Depths 0, 1, 1, 2, 2, 1 → roots first, then each level in input order.
    np.testing.assert_array_equal(topological_order([-1, 0, 0, 1, 2, 0]), [0, 1, 2, 5, 3, 4])


def test_children_listed_first_take_the_general_path_to_the_same_order():
    # Input order 0: child of 2, 1: root, 2: child of 1 → depths 2, 0, 1.
    sk = _skeleton([2, -1, 1])
    assert sk.names == ("j1", "j2", "j0")
    np.testing.assert_array_equal(sk.parents, [-1, 0, 1])
    np.testing.assert_array_equal(sk.order, [1, 2, 0])
    np.testing.assert_array_equal(sk.input_to_sorted, [2, 0, 1])


@pytest.mark.parametrize("parents, message", [
    ([-1, 5], r"joint 1 has parent 5"),
    ([-1, -2], r"joint 1 has parent -2"),
    ([-1, 1], r"joint 1 has parent 1"),
    ([2, 0, 1], r"joint 0 is on a cycle"),
])
def test_bad_parents_are_named(parents, message):
    with pytest.raises(InputError, match=message):
        topological_order(parents)


def test_a_non_finite_matrix_names_its_joint_and_huge_finite_ones_are_accepted():
    bind = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    bind[2, 1, 3] = np.inf
    with pytest.raises(InputError, match=r"bind_transforms: joint 2 has a non-finite matrix entry"):
        _skeleton([-1, 0, 1], bind)
    bind[2, 1, 3] = 1e308
    bind[1, 0, 3] = 1e308  # the sum of entries overflows; every entry is finite
    sk = _skeleton([-1, 0, 1], bind)
    assert sk.bind_transforms[2, 1, 3] == 1e308


def test_joint_modes_mark_joints_two_and_their_other_ancestors_one():
    sk = _skeleton([-1, 0, 0, 1, 2])  # chains 0-1-3 and 0-2-4, already in stored (depth) order
    np.testing.assert_array_equal(sk._joint_modes(np.array([3])), [1, 1, 0, 2, 0])
    np.testing.assert_array_equal(sk._joint_modes(np.array([1, 4])), [1, 2, 1, 0, 2])
    np.testing.assert_array_equal(sk._joint_modes(None), [2] * 5)
    np.testing.assert_array_equal(sk._joint_modes(np.array([True, False, False, False, True])), [2, 0, 1, 0, 2])


def test_clip_joints_name_the_first_unknown_joint():
    sk = _skeleton([-1, 0])
    np.testing.assert_array_equal(sk._clip_joints(("j1", "j0")), [1, 0])
    with pytest.raises(InputError, match=r"joint name: 'nope' is not a joint"):
        sk._clip_joints(("j0", "nope"))


def _clip(times, **kw):
    k = len(times)
    args = dict(translations=np.zeros((k, 1, 3)), rotations=np.tile([0.0, 0, 0, 1], (k, 1, 1)))
    args.update(kw)
    return Clip(np.array(times, dtype=float), ("a",), **args)


@pytest.mark.parametrize("times, message", [
    ([0, np.nan, 2], r"times: key 1 is not finite"),
    ([0, 1, np.inf], r"times: key 2 is not finite"),
    ([-np.inf, 1], r"times: key 0 is not finite"),
    ([0, 2, 1], r"times: expected strictly increasing key times, key 2 is 1.0 after 2.0"),
    ([0, 1, 1], r"key 2 is 1.0 after 1.0"),
])
def test_bad_key_times_are_named(times, message):
    with pytest.raises(InputError, match=message):
        _clip(times)


def test_non_finite_channels_name_key_and_joint_and_huge_finite_keys_are_accepted():
    t = np.zeros((3, 1, 3))
    t[2, 0, 1] = np.nan
    with pytest.raises(InputError, match=r"translations: key 2, joint 0 is not finite"):
        _clip([0, 1, 2], translations=t)
    with pytest.raises(InputError, match=r"blend_shape_weights: key 1, channel 0 is not finite"):
        Clip(np.array([0.0, 1.0]), (), np.zeros((2, 0, 3)), np.zeros((2, 0, 4)),
             blend_shape_names=("s",), blend_shape_weights=np.array([[0.0], [np.inf]]))
    t[2, 0, 1] = 1e308
    t[1, 0, 1] = 1e308  # the sum overflows; every key is finite
    assert _clip([0, 1, 2], translations=t).translations[2, 0, 1] == 1e308


def test_the_zero_quaternion_is_named_and_huge_ones_normalize():
    r = np.tile([0.0, 0, 0, 1], (2, 2, 1))
    r[1, 1] = 0
    with pytest.raises(InputError, match=r"rotations: key 1, joint 1 is the zero quaternion"):
        Clip(np.array([0.0, 1.0]), ("a", "b"), np.zeros((2, 2, 3)), r)
    r[1, 1] = [0, 0, 3e-200, 4e-200]  # norm² underflows to 0: a zero quaternion as before
    with pytest.raises(InputError, match=r"key 1, joint 1 is the zero quaternion"):
        Clip(np.array([0.0, 1.0]), ("a", "b"), np.zeros((2, 2, 3)), r)
    r[1, 1] = [0, 0, 3, 4]
    np.testing.assert_allclose(Clip(np.array([0.0, 1.0]), ("a", "b"), np.zeros((2, 2, 3)), r).rotations[1, 1],
                               [0, 0, 0.6, 0.8], rtol=1e-15)


def test_key_indices_of_own_times_other_keys_and_between_keys():
    c = _clip([0.0, 0.5, 1.0])
    np.testing.assert_array_equal(c.key_indices(c.times), [0, 1, 2])
    np.testing.assert_array_equal(c.key_indices([1.0, 0.0, 0.5, 0.5]), [2, 0, 1, 1])
    assert c.key_indices([5.0]) is None  # after the last key: held, but not a key time
    assert c.key_indices([0.25]) is None
    assert c.key_indices([0.0, 0.5, 1.0000001]) is None  # the clip's shape, not its times
    np.testing.assert_array_equal(_clip([3.0]).key_indices([0.0, 7.0]), [0, 0])


def test_influences_name_the_vertex_of_a_bad_weight_or_index():
    idx = np.zeros((4, 2), np.int32)
    w = np.full((4, 2), 0.5, np.float32)
    w[3, 1] = np.nan
    with pytest.raises(InputError, match=r"weights: vertex 3 has a non-finite weight"):
        Influences(idx, w)
    w[3, 1] = 0.5
    idx[2, 0] = -1
    with pytest.raises(InputError, match=r"indices: vertex 2 has joint indices \[-1, 0\], expected values in ≥ 0"):
        Influences(idx, w)
    idx[2, 0] = 7
    assert Influences(idx, w).indices[2, 0] == 7  # no joint count: any index ≥ 0
    with pytest.raises(InputError, match=r"indices: vertex 2 has joint indices \[7, 0\], expected values in \[0, 7\)"):
        check_influences(idx, w, joint_count=7)
    assert check_influences(idx, w, joint_count=8)[0][2, 0] == 7

"""Clip sampling: keys reproduced, linear T/S and blend weights, slerp/squad R, held ends,
hemisphere flips between keys."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.anim.clip import Clip
from animkit.errors import InputError
from animkit.math import quat


def _clip(seed, keys=6, joints=3):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.1, 1.0, keys))
    rotations = quat.normalize(rng.normal(size=(keys, joints, 4)))
    return Clip(times, [f"j{j}" for j in range(joints)], rng.normal(size=(keys, joints, 3)), rotations,
                rng.uniform(0.5, 2, (keys, joints, 3)), ("smile", "blink"), rng.normal(size=(keys, 2)))


def _same_rotation(a, b, atol):
    # q and -q are one rotation: compare |q·r| with 1.
    assert np.abs(np.abs((a * b).sum(-1)) - 1).max() < atol


@pytest.mark.parametrize("mode", ["slerp", "squad"])
def test_sampling_at_the_keys_returns_the_keys(mode):
    clip = _clip(1)
    s = clip.sample(clip.times, rotation=mode)
    np.testing.assert_allclose(s.translations, clip.translations, atol=1e-12)
    np.testing.assert_allclose(s.scales, clip.scales, atol=1e-12)
    np.testing.assert_allclose(s.blend_shape_weights, clip.blend_shape_weights, atol=1e-12)
    _same_rotation(s.rotations, clip.rotations, 1e-12)


@given(st.integers(0, 10_000), st.floats(0.0, 1.0))
def test_between_keys_translation_is_linear_and_rotation_is_slerp(seed, u):
    clip = _clip(seed)
    t = clip.times[2] + u * (clip.times[3] - clip.times[2])
    s = clip.sample([t])
    np.testing.assert_allclose(s.translations[0], (1 - u) * clip.translations[2] + u * clip.translations[3], atol=1e-12)
    np.testing.assert_allclose(s.blend_shape_weights[0],
                               (1 - u) * clip.blend_shape_weights[2] + u * clip.blend_shape_weights[3], atol=1e-12)
    _same_rotation(s.rotations[0], quat.slerp(clip.rotations[2], clip.rotations[3], np.full(3, u)), 1e-12)


def test_before_and_after_the_keys_the_ends_hold():
    clip = _clip(2)
    s = clip.sample([clip.times[0] - 5, clip.times[-1] + 5])
    np.testing.assert_allclose(s.translations, clip.translations[[0, -1]], atol=0)
    _same_rotation(s.rotations, clip.rotations[[0, -1]], 1e-12)


@pytest.mark.parametrize("mode", ["slerp", "squad"])
def test_keys_in_opposite_hemispheres_take_the_short_way(mode):
    # Uniform 10° steps about z with every other key stored as -q: sampling halfway between the
    # second and third key must give 15° (squad reproduces a uniform rotation exactly, its
    # tangents then equal the keys), not a rotation the long way round.
    axis = np.array([[0, 0, 1.0]])
    keys = np.stack([(-1) ** k * quat.from_axis_angle(axis, [np.radians(10 * k)]) for k in range(4)])
    clip = Clip([0, 1, 2, 3], ["j"], np.zeros((4, 1, 3)), keys)
    mid = clip.sample([1.5], rotation=mode).rotations[0, 0]
    angle = 2 * np.arctan2(np.linalg.norm(mid[:3]), abs(mid[3]))
    assert angle == pytest.approx(np.radians(15), abs=1e-9)


def test_squad_is_smooth_across_a_key():
    # Slerp's angular velocity jumps at a key where the motion changes direction; squad's
    # tangents (eq. 4.54) make the curve C1, so the one-sided rates agree there.
    axis_z, axis_x = np.array([[0, 0, 1.0]]), np.array([[1.0, 0, 0]])
    keys = np.stack([quat.from_axis_angle(axis_z, [0.0]), quat.from_axis_angle(axis_z, [0.5]),
                     quat.multiply(quat.from_axis_angle(axis_x, [0.5]), quat.from_axis_angle(axis_z, [0.5])),
                     quat.from_axis_angle(axis_x, [0.8])])
    clip = Clip([0, 1, 2, 3], ["j"], np.zeros((4, 1, 3)), keys)
    h = 1e-5

    def jump(mode):
        q = clip.sample([1 - h, 1, 1 + h], rotation=mode).rotations[:, 0]
        q = q * np.sign((q * q[1]).sum(-1))[:, None]
        return np.linalg.norm((q[1] - q[0]) - (q[2] - q[1])) / h

    assert jump("squad") < 0.05 * jump("slerp")


def test_bad_clips_raise_input_error():
    with pytest.raises(InputError, match="strictly increasing"):
        Clip([0, 0], ["a"], np.zeros((2, 1, 3)), np.tile([0, 0, 0, 1.0], (2, 1, 1)))
    with pytest.raises(InputError, match="zero quaternion"):
        Clip([0], ["a"], np.zeros((1, 1, 3)), np.zeros((1, 1, 4)))
    with pytest.raises(InputError, match="translations"):
        Clip([0], ["a"], np.zeros((2, 1, 3)), np.tile([0, 0, 0, 1.0], (1, 1, 1)))
    with pytest.raises(InputError, match="rotation"):
        _clip(3).sample([0.0], rotation="cubic")


def test_key_indices_name_the_key_at_each_key_time_and_nothing_between():
    clip = _clip(4)
    picks = np.array([3, 0, 5, 5, 1])
    np.testing.assert_array_equal(clip.key_indices(clip.times[picks]), picks)
    assert clip.key_indices(np.append(clip.times[:2], clip.times[2] + 1e-9)) is None
    one = Clip([0.5], ["j"], [[[1.0, 2, 3]]], [[[0, 0, 0, 1.0]]])
    # A single key holds everywhere: every time reads it.
    np.testing.assert_array_equal(one.key_indices([-3.0, 0.5, 7.0]), [0, 0, 0])
    with pytest.raises(InputError, match="times"):
        clip.key_indices([0.0, np.nan])

"""The load path's shortcuts give what USD's own value resolution gives.

``usd.load`` reads an attribute's time samples straight from its one spec when that is the
only opinion and its keys are the stage's sample times; layer offsets, stronger opinions and
requests between samples must fall back to USD's resolved ``Get``. Triangle meshes skip the
fan triangulation. Values are compared exactly: both paths return the same float32 buffers
(no arithmetic happens), so any difference is a wrong sample, not rounding.
"""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdSkel, Vt

from animkit.io import usd
from tests.io.usd_reference import author_arm

ANIM = "/Arm/Skel/Anim"


def _resolved(attr, codes):
    return [np.asarray(attr.Get(c)) for c in codes]


def _over(tmp_path, offset=0.0, scale=1.0):
    """A root layer that sublayers the arm with a layer offset (stage time = scale·t + offset)."""
    arm = author_arm(tmp_path / "arm.usda")
    root = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    root.subLayerPaths.append(str(arm))
    root.subLayerOffsets[0] = Sdf.LayerOffset(offset, scale)
    root.Save()
    return tmp_path / "shot.usda"


def test_one_spec_read_equals_resolved_get_at_every_sample(tmp_path):
    stage = Usd.Stage.Open(str(author_arm(tmp_path / "arm.usda")))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetRotationsAttr()
    codes = list(attr.GetTimeSamples())
    for ours, ref in zip(usd._values_at(attr, codes), _resolved(attr, codes)):
        np.testing.assert_array_equal(np.asarray(ours), ref)


@pytest.mark.parametrize("offset, scale", [(10.0, 1.0), (0.0, 2.0)])
def test_layer_offset_samples_are_read_in_stage_time(tmp_path, offset, scale):
    stage = Usd.Stage.Open(str(_over(tmp_path, offset, scale)))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetRotationsAttr()
    codes = list(attr.GetTimeSamples())
    assert codes[0] == pytest.approx(scale * 1 + offset)  # the arm is keyed from time code 1
    for ours, ref in zip(usd._values_at(attr, codes), _resolved(attr, codes)):
        np.testing.assert_array_equal(np.asarray(ours), ref)


def test_codes_between_samples_are_interpolated_by_usd(tmp_path):
    stage = Usd.Stage.Open(str(author_arm(tmp_path / "arm.usda")))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetRotationsAttr()
    codes = [1.0, 1.5, 2.25, 4.0]
    for ours, ref in zip(usd._values_at(attr, codes), _resolved(attr, codes)):
        np.testing.assert_array_equal(np.asarray(ours), ref)


def test_stronger_opinion_replaces_the_sublayer_samples(tmp_path):
    path = _over(tmp_path)
    stage = Usd.Stage.Open(str(path))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetRotationsAttr()
    # The root layer keys its own rotations at two codes: USD then takes the strongest layer's
    # samples (two specs in the property stack), so load must resolve them, not read one spec.
    for code, angle in ((2.0, 0.3), (4.0, -0.7)):
        q = Gf.Quatf(float(np.cos(angle / 2)), 0.0, 0.0, float(np.sin(angle / 2)))
        attr.Set(Vt.QuatfArray([q] * 3), code)
    stage.GetRootLayer().Save()
    codes = list(attr.GetTimeSamples())
    assert codes == [2.0, 4.0] and len(attr.GetPropertyStack(Usd.TimeCode.EarliestTime())) == 2
    scene = usd.load(path)
    clip = scene.rigs[0].clip
    np.testing.assert_array_equal(clip.times * scene.frames_per_second, codes)
    # The clip keeps the animation's joint order; rotations are normalized on construction and
    # the authored ones are unit to float32 precision (~1e-7).
    resolved = np.stack(_resolved(attr, codes)).astype(np.float64)
    np.testing.assert_allclose(clip.rotations, resolved, rtol=0, atol=1e-6)


def test_offset_stage_loads_keys_at_shifted_times(tmp_path):
    plain = usd.load(author_arm(tmp_path / "arm.usda"))
    shifted = usd.load(_over(tmp_path, offset=10.0))
    np.testing.assert_allclose(shifted.rigs[0].clip.times, plain.rigs[0].clip.times + 10.0 / 24, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(shifted.rigs[0].clip.rotations, plain.rigs[0].clip.rotations)


def test_triangles_map_each_face_to_itself():
    indices = np.array([4, 0, 2, 1, 3, 5, 2, 2, 0])
    faces, face_of, corners = usd.triangulate(np.full(3, 3), indices)
    np.testing.assert_array_equal(faces, indices.reshape(3, 3))
    np.testing.assert_array_equal(face_of, [0, 1, 2])
    np.testing.assert_array_equal(indices[corners], faces)
    assert faces.dtype == face_of.dtype == corners.dtype == np.int32


def test_triangles_mixed_with_polygons_take_the_fan_path():
    faces, face_of, _ = usd.triangulate([3, 4], [0, 1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(faces, [[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    np.testing.assert_array_equal(face_of, [0, 1, 1])


def test_stacked_keys_equal_converting_each_key_and_refuse_ragged_or_mixed_keys():
    # Joining the keys' buffers must give exactly np.array of the list (the same float32/half
    # values widened to float64), and decline whatever that conversion would not do alike.
    rng = np.random.default_rng(2)
    for kind, dtype, width in ((Vt.Vec3fArray, np.float32, 3), (Vt.QuatfArray, np.float32, 4), (Vt.Vec3hArray, np.float16, 3)):
        keys = [kind.FromNumpy(rng.normal(size=(5, width)).astype(dtype)) for _ in range(4)]
        np.testing.assert_array_equal(usd._stacked(keys, 5, width), np.array(keys, dtype=np.float64))
    short = [Vt.Vec3fArray.FromNumpy(np.zeros((5, 3), np.float32)), Vt.Vec3fArray.FromNumpy(np.zeros((4, 3), np.float32))]
    mixed = [Vt.Vec3fArray.FromNumpy(np.zeros((2, 3), np.float32)), Vt.Vec3dArray.FromNumpy(np.zeros((2, 3)))]
    assert usd._stacked(short, 5, 3) is None
    assert usd._stacked(mixed, 2, 3) is None
    assert usd._stacked([None], 5, 3) is None


@pytest.mark.parametrize("offset, scale", [(0.0, 1.0), (10.0, 1.0), (0.0, 2.0)])
def test_channel_samples_are_the_stage_time_codes_and_resolved_values(tmp_path, offset, scale):
    # The one-call read keys the samples in stage time: directly for a spec in the root layer,
    # and only when they equal GetTimeSamples() for a sublayer's (offset or scaled) spec.
    path = author_arm(tmp_path / "arm.usda") if (offset, scale) == (0.0, 1.0) else _over(tmp_path, offset, scale)
    stage = Usd.Stage.Open(str(path))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetRotationsAttr()
    codes, values = usd._channel_samples(attr, stage.GetRootLayer())
    assert codes == list(attr.GetTimeSamples())
    if (offset, scale) == (0.0, 1.0):
        assert values is not None  # the root layer's own spec: read in one call
    assert values is None or all(np.array_equal(np.asarray(v), r) for v, r in zip(values, _resolved(attr, codes)))


def test_constant_channels_read_once_and_hold_at_every_key(tmp_path):
    # The arm's translations and scales are defaults, its rotations keyed at 5 codes: the
    # clip carries the default at each of them (what USD resolves there), read with one Get.
    path = author_arm(tmp_path / "arm.usda")
    stage = Usd.Stage.Open(str(path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(ANIM))
    assert usd._channel_samples(anim.GetTranslationsAttr(), stage.GetRootLayer())[0] == []
    clip = usd.load(path).rigs[0].clip
    assert clip.times.shape == (5,)
    for field, attr in (("translations", anim.GetTranslationsAttr()), ("scales", anim.GetScalesAttr())):
        resolved = np.stack(_resolved(attr, [1.0, 2.0, 3.0, 4.0, 5.0])).astype(np.float64)
        np.testing.assert_array_equal(getattr(clip, field), resolved)


def test_blocked_sample_is_not_read_from_the_spec(tmp_path):
    stage = Usd.Stage.Open(str(author_arm(tmp_path / "arm.usda")))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetRotationsAttr()
    attr.Set(Sdf.ValueBlock(), 3)
    assert usd._one_spec_samples(attr) is None
    codes = list(attr.GetTimeSamples())
    got = usd._values_at(attr, codes)
    assert got[codes.index(3.0)] is None
    for ours, ref in zip(got, _resolved(attr, codes)):
        if ours is not None:
            np.testing.assert_array_equal(np.asarray(ours), ref)

"""``bake`` reads a flat file (one layer that composes to itself) from its specs, without a
stage: what it reads must be exactly what the composed stage gives, and anything composition
could change must go to the stage.

Scenes are compared field by field with exact equality: both paths hand the same pxr values
to the same conversions, so any difference is a wrong read, not rounding.
"""

import dataclasses

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from animkit.io import usd
from tests.conftest import shared_file
from tests.io.usd_reference import author_arm

_FLAT_ASSETS = ["CesiumMan.usdz", "RiggedSimple.usdz", "skel_dqs.usda", "skel_lbs.usda", "skinned_arm.usda"]
#: Shared assets with blend shapes: read by the stage (the flat reader leaves them to it).
_STAGE_ASSETS = ["skel_blendshapes.usda", "skel_blendshapes_normals.usda"]
ARM = "/Arm"
ANIM = "/Arm/Skel/Anim"


def _same(a, b, where="scene"):
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    else:
        assert type(a) is type(b) and a == b, (where, a, b)


def _flat(path):
    return usd._flat_scene(Sdf.Layer.FindOrOpen(str(path)), path)


def _composed(path, monkeypatch):
    """The points-only read through a composed stage (the flat reader switched off)."""
    with monkeypatch.context() as m:
        m.setattr(usd, "_flat_scene", _not_flat)
        return usd._read_scene(path, geometry=False)


def _not_flat(*_):
    raise usd._NotFlat


@pytest.mark.parametrize("asset", _FLAT_ASSETS)
def test_flat_read_of_a_shared_asset_is_the_composed_read(asset, monkeypatch):
    path = shared_file("usd", asset)
    _same(_flat(path), _composed(path, monkeypatch))


@pytest.mark.parametrize("asset", _STAGE_ASSETS)
def test_blend_shapes_are_left_to_the_stage(asset):
    with pytest.raises(usd._NotFlat):
        _flat(shared_file("usd", asset))


@pytest.mark.parametrize("asset", _FLAT_ASSETS + _STAGE_ASSETS)
def test_one_call_sample_read_equals_get_at_every_sample(asset):
    # Every time-sampled attribute of every shared asset: the spec's samples read in one call
    # are USD's resolved value at each of its time codes.
    stage = Usd.Stage.Open(str(shared_file("usd", asset)))
    checked = 0
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            if attr.GetNumTimeSamples() == 0:
                continue
            stack = attr.GetPropertyStack(Usd.TimeCode.EarliestTime())
            codes, values = usd._spec_samples(stack[0])
            assert codes == list(attr.GetTimeSamples())
            for code, value in zip(codes, values):
                assert value == attr.Get(code), (attr.GetPath(), code)
            checked += 1
    assert checked


def test_synthetic_parts_flat_read_is_the_composed_read(tmp_path, monkeypatch):
    # Several meshes on one skeleton (the bench's per-mesh worst case), as write_skinned_mesh
    # authors them.
    from animkit.anim.synthetic import joint_chain

    rig, clip = joint_chain(rings=12)
    parts = np.array_split(np.arange(rig.faces.shape[0]), 3)
    path = usd.write_skinned_mesh(tmp_path / "parts.usdc", rig.points, rig.faces, rig.skeleton, rig.indices,
                                  rig.weights, clip.sample(np.arange(5) / 24.0), method="dqs", parts=parts)
    scene = _flat(path)
    assert len(scene.meshes) == 3 and {m.skin.method for m in scene.meshes} == {"dqs"}
    _same(scene, _composed(path, monkeypatch))


def test_unskinned_mesh_under_transforms_is_placed_as_the_stage_places_it(tmp_path, monkeypatch):
    # A mesh outside every SkelRoot keeps its world transform: the product of its ancestors'
    # matrices, as UsdGeom.XformCache computes it.
    stage = Usd.Stage.CreateNew(str(tmp_path / "placed.usda"))
    outer = UsdGeom.Xform.Define(stage, "/Outer")
    outer.AddTransformOp().Set(Gf.Matrix4d(Gf.Rotation(Gf.Vec3d(0, 0, 1), 30), Gf.Vec3d(1, 2, 3)))
    UsdGeom.Scope.Define(stage, "/Outer/Group")
    inner = UsdGeom.Xform.Define(stage, "/Outer/Group/Inner")
    inner.AddTransformOp().Set(Gf.Matrix4d(Gf.Rotation(Gf.Vec3d(1, 0, 0), -45), Gf.Vec3d(0, 0.5, 0)))
    mesh = UsdGeom.Mesh.Define(stage, "/Outer/Group/Inner/Tri")
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(1, 0, 0), Gf.Vec3f(0, 1, 0)]))
    stage.GetRootLayer().Save()
    path = tmp_path / "placed.usda"
    scene = _flat(path)
    assert scene.meshes[0].skin is None
    _same(scene, _composed(path, monkeypatch))


@pytest.mark.parametrize("metadata", [
    {"framesPerSecond": 30.0},  # timeCodesPerSecond falls back to framesPerSecond
    {"startTimeCode": 1.0},  # half a range: no authored range
    {"upAxis": "Z", "metersPerUnit": 1.0, "timeCodesPerSecond": 12.0},
    {},  # USD's fallbacks throughout
])
def test_stage_metadata_and_its_fallbacks_are_the_stages(tmp_path, monkeypatch, metadata):
    path = author_arm(tmp_path / "arm.usda")
    layer = Sdf.Layer.FindOrOpen(str(path))
    for key in ("startTimeCode", "endTimeCode", "timeCodesPerSecond", "upAxis"):
        layer.pseudoRoot.ClearInfo(key)
    for key, value in metadata.items():
        layer.pseudoRoot.SetInfo(key, value)
    layer.Save()
    scene = _flat(path)
    assert scene.frames_per_second == Usd.Stage.Open(str(path)).GetTimeCodesPerSecond()
    _same(scene, _composed(path, monkeypatch))


def _sublayered(tmp_path, offset=0.0):
    arm = author_arm(tmp_path / "arm.usda")
    root = Sdf.Layer.CreateNew(str(tmp_path / "shot.usda"))
    root.subLayerPaths.append(str(arm))
    root.subLayerOffsets[0] = Sdf.LayerOffset(offset, 1.0)
    root.Save()
    return tmp_path / "shot.usda"


def _referencing(tmp_path):
    author_arm(tmp_path / "arm.usda")
    stage = Usd.Stage.CreateNew(str(tmp_path / "ref.usda"))
    stage.DefinePrim(ARM).GetReferences().AddReference(str(tmp_path / "arm.usda"), ARM, Sdf.LayerOffset(3.0))
    stage.GetRootLayer().Save()
    return tmp_path / "ref.usda"


def _edited(tmp_path, edit):
    path = author_arm(tmp_path / "arm.usda")
    stage = Usd.Stage.Open(str(path))
    edit(stage)
    stage.GetRootLayer().Save()
    return path


def _value_clips(stage):
    # The animation's rotations come from a clip layer whose samples are shifted by 2 codes.
    clip = Sdf.Layer.CreateNew(str(stage.GetRootLayer().realPath).replace("arm.usda", "clip.usda"))
    clip_stage = Usd.Stage.Open(clip)
    anim = UsdSkel.Animation.Define(clip_stage, ANIM)
    for code in range(1, 6):
        q = Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 0, 1), 10.0 * code).GetQuat())
        anim.CreateRotationsAttr().Set(Vt.QuatfArray([q] * 3), code)
    clip.Save()
    clips = Usd.ClipsAPI(stage.GetPrimAtPath(ANIM))
    clips.SetClipAssetPaths([Sdf.AssetPath("./clip.usda")])
    clips.SetClipPrimPath(ANIM)
    clips.SetClipActive([(1.0, 0.0)])
    clips.SetClipTimes([(1.0, 3.0), (5.0, 7.0)])


def _variant(stage):
    vset = stage.GetPrimAtPath(ARM).GetVariantSets().AddVariantSet("pose")
    vset.AddVariant("bent")
    vset.SetVariantSelection("bent")
    with vset.GetVariantEditContext():
        UsdGeom.Xformable(stage.GetPrimAtPath(ARM)).AddTranslateOp().Set(Gf.Vec3d(0, 4, 0))


def _internal_inherit(stage):
    cls = stage.CreateClassPrim("/_arm_class")
    cls.CreateAttribute("primvars:skel:geomBindTransform", Sdf.ValueTypeNames.Matrix4d).Set(
        Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 0, 2)))
    stage.GetPrimAtPath(ARM).GetInherits().AddInherit("/_arm_class")


def _animated_root_transform(stage):
    op = UsdGeom.Xformable(stage.GetPrimAtPath(ARM)).AddTransformOp()
    for code in (1, 5):
        op.Set(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(code, 0, 0)), code)


def _translate_op(stage):
    UsdGeom.Xformable(stage.GetPrimAtPath(ARM)).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))


def _inactive_mesh(stage):
    stage.GetPrimAtPath("/Arm/Mesh").SetActive(False)


def _over_prim(stage):
    stage.OverridePrim("/Elsewhere").CreateAttribute("x", Sdf.ValueTypeNames.Float).Set(1.0)


def _point_cache(stage):
    points = UsdGeom.Mesh(stage.GetPrimAtPath("/Arm/Mesh")).GetPointsAttr()
    rest = np.asarray(points.Get(), np.float32)
    for code in (1, 5):
        points.Set(Vt.Vec3fArray.FromNumpy(rest + np.float32(code)), code)


def _blocked(block):
    def edit(stage):
        UsdSkel.BindingAPI(stage.GetPrimAtPath("/Arm/Mesh")).GetGeomBindTransformAttr().Set(block)
    return edit


def _indexed_weights(stage):
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Arm/Mesh"))
    binding.GetJointWeightsPrimvar().SetIndices(Vt.IntArray(list(range(10))))


@pytest.mark.parametrize("build", [
    lambda tmp: _sublayered(tmp),  # the asset is a sublayer: a stronger layer may override it
    lambda tmp: _sublayered(tmp, offset=10.0),  # a layer offset shifts its samples
    _referencing,  # a reference (with a layer offset) brings the prims in
    lambda tmp: _edited(tmp, _value_clips),  # value clips replace the channel's samples
    lambda tmp: _edited(tmp, _variant),  # a variant adds a transform
    lambda tmp: _edited(tmp, _internal_inherit),  # an inherited class prim adds a geomBindTransform
    lambda tmp: _edited(tmp, _animated_root_transform),  # the skeleton's world transform moves
    lambda tmp: _edited(tmp, _translate_op),  # a transform op the flat reader does not evaluate
    lambda tmp: _edited(tmp, _inactive_mesh),  # deactivation hides a subtree
    lambda tmp: _edited(tmp, _over_prim),  # an over is no defined prim
    lambda tmp: _edited(tmp, _point_cache),  # time-sampled points
    lambda tmp: _edited(tmp, _indexed_weights),  # an indexed primvar
    lambda tmp: _edited(tmp, _blocked(Sdf.ValueBlock())),  # a blocked default: no value
    lambda tmp: _edited(tmp, _blocked(Sdf.AnimationBlock())),  # an animation block as the default
    lambda tmp: author_arm(tmp / "arm.usda", blend_shapes=True),
])
def test_what_composition_could_change_is_read_by_the_stage(tmp_path, build):
    path = build(tmp_path)
    with pytest.raises(usd._NotFlat):
        _flat(path)
    # bake then reads through the stage: what load reads and evaluate computes from it.
    from animkit.scene import evaluate_meshes

    scene = usd.load(path)
    codes = usd.time_codes(scene)
    expected = evaluate_meshes(scene, codes / scene.frames_per_second)
    baked = usd.bake(path, codes)
    assert baked.keys() == expected.keys()
    for name, points in expected.items():
        np.testing.assert_array_equal(baked[name], points)


def test_unreadable_or_missing_files_still_raise_the_stage_errors(tmp_path):
    from animkit.errors import FormatError, InputError

    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n this is not usd\n")
    with pytest.raises(FormatError):
        usd.bake(bad)
    with pytest.raises(InputError):
        usd.bake(tmp_path / "missing.usda")


def test_a_bad_binding_in_a_flat_file_gets_the_stage_paths_error(tmp_path):
    # The flat reader refuses what it would have to report: the error is the stage path's own.
    from animkit.errors import FormatError

    path = _edited(tmp_path, lambda stage: UsdSkel.BindingAPI(stage.GetPrimAtPath("/Arm/Mesh"))
                   .GetJointIndicesPrimvar().Set(Vt.IntArray([0, 7] * 10)))
    with pytest.raises(FormatError, match="jointIndices"):
        usd.bake(path)


@pytest.mark.parametrize("flat", [True, False])
def test_a_non_finite_weight_names_its_point(tmp_path, flat):
    from animkit.errors import FormatError

    def nan_weight(stage):
        weights = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Arm/Mesh")).GetJointWeightsPrimvar()
        w = np.array(weights.Get(), np.float32)
        w[2 * 7 + 1] = np.nan  # point 7's second influence
        weights.Set(Vt.FloatArray.FromNumpy(w))
        if not flat:
            _translate_op(stage)  # sends the file to the stage's path

    path = _edited(tmp_path, nan_weight)
    with pytest.raises(FormatError, match=r"jointWeights' of point 7 is not finite"):
        usd.bake(path)
    with pytest.raises(FormatError, match=r"jointWeights' of point 7 is not finite"):
        usd.load(path)


_JOINT_SETS = [
    ["a", "a/b", "a/b/c", "a/d", "e", "e/f"],
    ["a", "a/b/c/d", "a/b"],  # a/b listed after a/b/c/d: UsdSkel gives the nearest listed ancestor (a)
    ["root", "root/x", "root/x/y", "other/y"],  # other/y: no listed ancestor, a root
    ["a/b", "a"],  # parent after child: mis-ordered
    ["a", "a", "a/b"],  # duplicate
    ["a", "a/../b", "/abs", "a/ b", "ü", "a/b.c"],  # not plain: UsdSkel reads them
    ["x, y", "z"],  # a token holding ", "
    [""],
]


@pytest.mark.parametrize("names", _JOINT_SETS)
def test_joint_tokens_and_parents_are_usdskels(names):
    tokens = Vt.TokenArray(names)
    assert usd._token_list(tokens) == names
    parents = usd._joint_parents(names)
    if parents is not None:
        topology = UsdSkel.Topology(tokens)
        assert topology.Validate()[0]
        assert parents == list(topology.GetParentIndices())


def test_token_lists_of_other_sequences_are_their_items():
    # Only a VtTokenArray's text is split: a list's or a VtStringArray's text quotes its items.
    assert usd._token_list(["a", "b, c"]) == ["a", "b, c"]
    assert usd._token_list(Vt.StringArray(["a", "b"])) == ["a", "b"]
    assert usd._token_list(None) == [] and usd._token_list(Vt.TokenArray()) == []


def test_joint_parents_decline_what_usdskel_must_explain():
    assert usd._joint_parents(["a/b", "a"]) is None  # mis-ordered
    assert usd._joint_parents(["a", "a"]) is None  # duplicate
    assert usd._joint_parents(["a", "../b"]) is None  # not a plain relative path
    assert usd._joint_parents(["a", "a/b"]) == [-1, 0]


@pytest.mark.parametrize("type_name", ["FloatArray", "IntArray", "Point3fArray", "Float3Array", "Half3Array",
                                       "QuatfArray", "Matrix4dArray", "Matrix4d", "TokenArray", "Token"])
def test_no_attribute_the_flat_reader_reads_can_hold_a_spline(type_name):
    # The flat reader takes an attribute's value from its default or time samples only: that is
    # complete because USD refuses splines on every type it reads (arrays, matrices, tokens).
    from pxr import Tf, Ts

    layer = Sdf.Layer.CreateAnonymous(".usda")
    spec = Sdf.AttributeSpec(Sdf.CreatePrimInLayer(layer, "/P"), "a", getattr(Sdf.ValueTypeNames, type_name))
    with pytest.raises(Tf.ErrorException):
        spec.SetSpline(Ts.Spline())
    assert not spec.HasSpline()


def test_channels_keyed_at_different_codes_merge_their_keys(tmp_path, monkeypatch):
    # Translations keyed at 1, 3, 5 and rotations at 1..5: the clip is keyed at the union, the
    # translations at 2 and 4 being USD's interpolation of theirs; the flat reader leaves such
    # a file to the stage (only USD interpolates), and both reads agree.
    def sparse_translations(stage):
        attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetTranslationsAttr()
        attr.Clear()
        for code in (1, 3, 5):
            attr.Set(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(2, 0.1 * code, 0), Gf.Vec3f(2, 0, 0)]), code)

    path = _edited(tmp_path, sparse_translations)
    scene = usd.load(path)
    clip = scene.rigs[0].clip
    np.testing.assert_array_equal(clip.times * scene.frames_per_second, [1, 2, 3, 4, 5])
    stage = Usd.Stage.Open(str(path))
    attr = UsdSkel.Animation(stage.GetPrimAtPath(ANIM)).GetTranslationsAttr()
    np.testing.assert_array_equal(clip.translations, np.stack([np.asarray(attr.Get(c), np.float64) for c in range(1, 6)]))
    with pytest.raises(usd._NotFlat):
        _flat(path)
    _same(usd._read_scene(path, geometry=False), _composed(path, monkeypatch))


def test_transform_ops_on_a_prim_that_is_not_xformable_move_nothing(tmp_path, monkeypatch):
    # USD gives a Scope (not Xformable) no transform even when it authors ops: neither does the
    # flat reader.
    stage = Usd.Stage.CreateNew(str(tmp_path / "scope.usda"))
    scope = UsdGeom.Scope.Define(stage, "/Group").GetPrim()
    scope.CreateAttribute("xformOp:transform", Sdf.ValueTypeNames.Matrix4d).Set(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(5, 0, 0)))
    scope.CreateAttribute("xformOpOrder", Sdf.ValueTypeNames.TokenArray).Set(["xformOp:transform"])
    mesh = UsdGeom.Mesh.Define(stage, "/Group/Tri")
    mesh.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(1, 0, 0), Gf.Vec3f(0, 1, 0)]))
    stage.GetRootLayer().Save()
    path = tmp_path / "scope.usda"
    scene = _flat(path)
    np.testing.assert_array_equal(scene.meshes[0].local_to_world.matrices[0], np.eye(4))
    _same(scene, _composed(path, monkeypatch))

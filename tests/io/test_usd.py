"""animkit.io.usd against USD's own skinning, on Pixar's UsdSkel test assets, CesiumMan and small
assets authored here (one UsdSkel convention each), plus the errors bad assets must raise.

Tolerances (from the issue, justified by float32): points within 1e-5 of the bounding-box
diagonal — both sides compute in float32 with different operation orders, ~1e-7 relative error
per operation, a few dozen operations deep; normals within 1e-4 rad for the same reason
(measured ~1e-7).
"""

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from animkit.errors import FormatError, InputError
from animkit.io import usd
from animkit.scene import CORNER, evaluate
from tests.conftest import shared_file
from tests.io.usd_reference import angle, author_arm, diagonal

POINT_TOL = 1e-5   # of the bbox diagonal
NORMAL_TOL = 1e-4  # radians

ASSETS = ["skel_lbs.usda", "skel_dqs.usda", "skel_blendshapes.usda", "skel_blendshapes_normals.usda",
          "skinned_arm.usda", "CesiumMan.usdz", "RiggedSimple.usdz"]

# USD method token for each animkit method: the reference re-bakes the asset with it.
USD_METHOD = {"lbs": "classicLinear", "dqs": "dualQuaternion"}


def _compare(path, method=None):
    scene = usd.load(path)
    codes = usd.time_codes(scene)
    reference = usd.usdskel_bake(path, codes, skinning_method=None if method is None else USD_METHOD[method])
    for mesh in scene.meshes:
        points, normals = evaluate(scene, mesh, codes / scene.frames_per_second, method=method, normals=True)
        ref_points, ref_normals, mask = reference[mesh.path]
        # BakeSkinning writes samples only where the skeleton has them (USD interpolates the
        # points linearly in between): compare at the frames it baked.
        tol = POINT_TOL * diagonal(ref_points[mask])
        np.testing.assert_allclose(points[mask], ref_points[mask], rtol=0, atol=tol, err_msg=f"{path.name} {mesh.path}")
        if ref_normals is not None:
            assert normals is not None, f"{mesh.path}: USD skinned normals, animkit kept none"
            assert angle(normals[mask], ref_normals[mask]).max() <= NORMAL_TOL, mesh.path
    return scene


@pytest.mark.parametrize("asset", ASSETS)
def test_bake_with_the_assets_own_method_matches_usdskel(asset):
    _compare(shared_file("usd", asset))


@pytest.mark.parametrize("method", ["lbs", "dqs"])
@pytest.mark.parametrize("asset", ["skel_lbs.usda", "skel_dqs.usda", "CesiumMan.usdz", "RiggedSimple.usdz"])
def test_bake_with_a_chosen_method_matches_usdskel_using_it(asset, method):
    _compare(shared_file("usd", asset), method)


def test_bake_returns_world_points_for_every_mesh_at_every_time_code():
    path = shared_file("usd", "skel_lbs.usda")
    baked = usd.bake(path)
    assert set(baked) == {"/Root/Mesh", "/Root/MeshWithFaceVaryingNormals", "/Root/MeshWithNormals"}
    # The stage's range is 1..30: one frame per time code, float32.
    assert all(p.shape[0] == 30 and p.dtype == np.float32 for p in baked.values())
    some = usd.bake(path, times=[1, 15.5], method="dqs")
    assert some["/Root/Mesh"].shape == (2, 40, 3)


def test_load_reads_faceVarying_normals_per_corner_and_uvs():
    scene = usd.load(shared_file("usd", "skel_lbs.usda"))
    mesh = scene.mesh("/Root/MeshWithFaceVaryingNormals")
    assert mesh.normals_interpolation == CORNER and mesh.normals.shape == (40, 3)
    assert mesh.corner_points.shape == (40,)
    cesium = usd.load(shared_file("usd", "CesiumMan.usdz")).meshes[0]
    assert cesium.uvs.shape == (3273, 2) and cesium.faces.shape == (4672, 3)
    assert cesium.skin.influences.indices.shape == (3273, 4)


def test_blend_shape_bake_equals_the_assets_ground_truth_point_cache():
    # Pixar's file carries the expected result as a point cache (/GroundTruth/Mesh): an
    # independent check of blend shapes with in-betweens at weights -0.499 and 1.5.
    baked = usd.bake(shared_file("usd", "skel_blendshapes.usda"))
    truth, ours = baked["/GroundTruth/Mesh"], baked["/TestPlane/Mesh"]
    np.testing.assert_allclose(ours, truth, rtol=0, atol=POINT_TOL * diagonal(truth))


# ---------------------------------------------------------------------------------------------
# One convention at a time, on assets authored here


REVERSED = ["shoulder/elbow/hand", "shoulder", "shoulder/elbow"]


@pytest.mark.parametrize("variant", [
    {},
    {"mesh_joints": REVERSED},                        # the mesh's own skel:joints order
    {"anim_joints": REVERSED},                        # the animation's own joint order
    {"constant": True},                               # constant (rigid) influences
    {"indexed": True},                                # indexed jointIndices/jointWeights
    {"element_size": 1},                              # one influence per point
    {"root_offset": (1.0, 2.0, 3.0)},                 # a transformed SkelRoot
    {"root_scale": (2.0, 1.0, 0.5)},                  # a non-rigid skeleton-to-world transform
    {"animate": False},                               # no animation: the rest pose
    {"blend_shapes": True},                           # blend shapes, then skinning
], ids=lambda v: "-".join(v) or "plain")
def test_each_usdskel_convention_matches_usdskel(tmp_path, variant):
    path = author_arm(tmp_path / "arm.usda", **variant)
    _compare(path)
    _compare(path, "dqs")


def test_cor_moves_single_influence_points_exactly_like_lbs(tmp_path):
    # CoR only changes points blended between joints (a point of one joint has no center of
    # rotation and is skinned rigidly), so those must match LBS to float32 round-off.
    path = author_arm(tmp_path / "arm.usda")
    scene = usd.load(path)
    mesh = scene.meshes[0]
    single = (mesh.skin.influences.weights != 0).sum(axis=1) == 1
    assert single.any() and not single.all()
    lbs, cor = usd.bake(path, method="lbs")[mesh.path], usd.bake(path, method="cor")[mesh.path]
    np.testing.assert_allclose(cor[:, single], lbs[:, single], atol=1e-6)
    assert np.isfinite(cor).all()


def test_z_up_stage_is_rotated_to_y_up(tmp_path):
    y = usd.bake(author_arm(tmp_path / "y.usda"))["/Arm/Mesh"]
    z = usd.bake(author_arm(tmp_path / "z.usda", up_axis="Z"))["/Arm/Mesh"]
    # Same numbers authored z up: (x, y, z) → (x, z, −y).
    np.testing.assert_allclose(z, np.stack([y[..., 0], y[..., 2], -y[..., 1]], -1), atol=1e-6)
    assert usd.load(tmp_path / "z.usda").source_up_axis == "Z"


def test_several_skeletons_in_one_stage_each_drive_their_mesh(tmp_path):
    arm = author_arm(tmp_path / "arm.usda")
    stage = Usd.Stage.CreateNew(str(tmp_path / "two.usda"))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    for name, offset in (("A", (0, 0, 0)), ("B", (0, 5, 0))):
        prim = stage.DefinePrim(f"/{name}")  # typeless: the reference makes it a SkelRoot
        prim.GetReferences().AddReference(str(arm), "/Arm")
        UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*offset))
    stage.GetRootLayer().Save()
    scene = _compare(tmp_path / "two.usda")
    assert len(scene.rigs) == 2 and len(scene.meshes) == 2
    baked = usd.bake(tmp_path / "two.usda")
    np.testing.assert_allclose(baked["/B/Mesh"] - baked["/A/Mesh"], np.broadcast_to([0, 5, 0], (5, 10, 3)), atol=1e-5)


def _arm_under(tmp_path, outer_type, bind_on):
    """The arm (no skel:skeleton of its own) referenced as </Top/World/Arm> under </Top> (an
    Xform) and </Top/World> (``outer_type``), its skeleton bound on the prim ``bind_on``."""
    arm = author_arm(tmp_path / "arm.usda", skeleton_rel=False)
    stage = Usd.Stage.CreateNew(str(tmp_path / "top.usda"))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    stage.DefinePrim("/Top", "Xform")
    stage.DefinePrim("/Top/World", outer_type)
    stage.DefinePrim("/Top/World/Arm").GetReferences().AddReference(str(arm), "/Arm")
    UsdSkel.BindingAPI.Apply(stage.GetPrimAtPath(bind_on)).CreateSkeletonRel().SetTargets(["/Top/World/Arm/Skel"])
    stage.GetRootLayer().Save()
    return tmp_path / "top.usda"


@pytest.mark.parametrize("outer_type, bind_on", [("Xform", "/Top/World/Arm"), ("SkelRoot", "/Top/World")],
                         ids=["on-the-skel-root", "on-an-outer-skel-root"])
def test_bindings_inherit_down_from_the_outermost_skel_root(tmp_path, outer_type, bind_on):
    # UsdSkel populates each outermost SkelRoot's subtree: a binding on it (or on a SkelRoot
    # nested in it) reaches the mesh, and animkit skins it as USD does.
    scene = _compare(_arm_under(tmp_path, outer_type, bind_on))
    assert scene.meshes[0].skin is not None


@pytest.mark.parametrize("outer_type", ["Xform", "SkelRoot"])
def test_a_binding_above_the_outermost_skel_root_binds_nothing(tmp_path, outer_type):
    # USD leaves the mesh unskinned (its binding lies outside every SkelRoot's scope); animkit
    # says so instead of skinning it as if the binding applied.
    path = _arm_under(tmp_path, outer_type, "/Top" if outer_type == "SkelRoot" else "/Top/World")
    ref, _, _ = usd.usdskel_bake(path, [1.0, 5.0])["/Top/World/Arm/Mesh"]
    np.testing.assert_array_equal(ref[0], ref[1])  # USD did not pose it
    with pytest.raises(FormatError, match=r"</Top/World/Arm/Mesh>.*no 'skel:skeleton' binding.*within its SkelRoot"):
        usd.load(path)


def test_triangulate_fans_each_polygon_and_maps_triangles_to_faces():
    counts = [3, 4, 5, 2]  # a 2-corner face is degenerate: no triangle
    indices = list(range(14))
    faces, face_of, corners = usd.triangulate(counts, indices)
    assert faces.shape == (1 + 2 + 3, 3)
    np.testing.assert_array_equal(face_of, [0, 1, 1, 2, 2, 2])
    np.testing.assert_array_equal(faces[3:], [[7, 8, 9], [7, 9, 10], [7, 10, 11]])
    np.testing.assert_array_equal(corners, faces)  # indices are the identity here


def test_triangulated_polygon_keeps_its_area():
    # A regular hexagon of circumradius 1 has area 3√3/2; the fan must tile it exactly.
    a = np.arange(6) * np.pi / 3
    pts = np.stack([np.cos(a), np.sin(a), np.zeros(6)], 1)
    faces, _, _ = usd.triangulate([6], [0, 1, 2, 3, 4, 5])
    cross = np.cross(pts[faces[:, 1]] - pts[faces[:, 0]], pts[faces[:, 2]] - pts[faces[:, 0]])
    assert np.isclose(0.5 * cross[:, 2].sum(), 3 * np.sqrt(3) / 2, rtol=1e-12)
    assert (cross[:, 2] > 0).all()  # counter-clockwise kept


# ---------------------------------------------------------------------------------------------
# Point caches out and back in


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_write_point_cache_round_trips_points_normals_and_times(tmp_path, suffix):
    rng = np.random.default_rng(5)
    positions = rng.normal(size=(4, 6, 3)).astype(np.float32)
    normals = rng.normal(size=(4, 6, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    faces = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]], np.int32)
    times = np.array([0.5, 1.0, 1.5, 2.0])  # seconds → time codes 12, 24, 36, 48 at 24 fps
    out = tmp_path / f"cache{suffix}"
    usd.write_point_cache(out, {"/Root/Thing": positions, "plain name": positions[:, ::-1]}, times,
                          faces=faces, normals={"/Root/Thing": normals})
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
    stage = Usd.Stage.Open(str(out))
    assert stage.GetStartTimeCode() == 12 and stage.GetEndTimeCode() == 48
    scene = usd.load(out)
    thing = scene.mesh("/Root/Thing")
    np.testing.assert_array_equal(thing.point_samples, positions)  # float32 stored exactly
    np.testing.assert_array_equal(thing.faces, faces)
    np.testing.assert_allclose(thing.point_times, times)
    np.testing.assert_array_equal(thing.normal_samples, normals)
    baked = usd.bake(out, times=[12, 24, 36, 48])
    np.testing.assert_array_equal(baked["/Root/Thing"], positions)
    np.testing.assert_array_equal(baked["/Root/plain_name"], positions[:, ::-1])


def test_point_cache_under_an_animated_transform_is_placed_in_world_space(tmp_path):
    positions = np.random.default_rng(3).normal(size=(5, 4, 3)).astype(np.float32)
    codes = np.arange(1.0, 6.0)
    usd.write_point_cache(tmp_path / "pc.usda", {"/Shot/Group/quad": positions}, codes / 24,
                          faces=np.array([[0, 1, 2], [0, 2, 3]]))
    stage = Usd.Stage.Open(str(tmp_path / "pc.usda"))
    group = UsdGeom.Xformable(stage.GetPrimAtPath("/Shot/Group"))
    spin = group.AddRotateYOp()
    move = UsdGeom.Xformable(stage.GetPrimAtPath("/Shot")).AddTranslateOp()
    for c in (1.0, 3.0, 5.0):  # keys on some frames only: in between, USD interpolates the ops
        spin.Set(30.0 * c, c)
    move.Set(Gf.Vec3d(0, 1, 0), 1.0)
    move.Set(Gf.Vec3d(4, 1, 0), 5.0)
    stage.GetRootLayer().Save()
    reference, _, _ = usd.usdskel_bake(tmp_path / "pc.usda", codes)["/Shot/Group/quad"]
    ours = usd.bake(tmp_path / "pc.usda", codes)["/Shot/Group/quad"]
    np.testing.assert_allclose(ours, reference, atol=POINT_TOL * diagonal(reference))


def test_written_point_cache_passes_usds_own_validators(tmp_path):
    # What usdview, Houdini and Blender rely on: a stage USD's validation framework accepts.
    validation = pytest.importorskip("pxr.UsdValidation")
    positions = np.random.default_rng(2).normal(size=(3, 4, 3)).astype(np.float32)
    out = usd.write_point_cache(tmp_path / "pc.usdc", {"/Shot/quad": positions}, [0, 1 / 24, 2 / 24],
                                faces=np.array([[0, 1, 2], [0, 2, 3]]),
                                normals={"/Shot/quad": positions / np.linalg.norm(positions, axis=-1, keepdims=True)})
    registry = validation.ValidationRegistry()
    context = validation.ValidationContext(registry.GetOrLoadAllValidators())
    errors = context.Validate(Usd.Stage.Open(str(out)))
    assert not errors, [(e.GetName(), e.GetMessage()) for e in errors]


def test_point_cache_round_trip_through_the_codec_stays_within_its_bound(tmp_path):
    cache = pytest.importorskip("animkit.cache")
    if not hasattr(cache, "encode"):
        pytest.skip("animkit.cache.encode is not available yet")
    path = shared_file("usd", "CesiumMan.usdz")
    scene = usd.load(path)
    mesh = scene.meshes[0]
    baked = usd.bake(path)[mesh.path]
    akc = tmp_path / "cesium.akc"
    cache.encode(akc, baked, mesh.faces, bits=14)
    reader = cache.CacheReader(akc)
    decoded = cache.decode(akc)
    times = usd.time_codes(scene) / scene.frames_per_second
    usd.write_point_cache(tmp_path / "back.usdc", {mesh.path: decoded}, times, faces=mesh.faces)
    back = usd.bake(tmp_path / "back.usdc")[mesh.path]
    np.testing.assert_array_equal(back, decoded)
    # The decoded positions are within the codec's stated bound of the bake (per coordinate).
    assert np.abs(back.astype(np.float64) - baked).max() <= float(np.max(reader.error_bound)) * (1 + 1e-6)
    reference = usd.usdskel_bake(path, usd.time_codes(scene))[mesh.path][0]
    assert np.abs(back - reference).max() <= float(np.max(reader.error_bound)) + POINT_TOL * diagonal(reference)


def test_write_point_cache_rejects_bad_input_naming_it(tmp_path):
    p = np.zeros((2, 3, 3), np.float32)
    f = np.array([[0, 1, 2]])
    with pytest.raises(InputError, match="usdz|expected a .usda"):
        usd.write_point_cache(tmp_path / "x.usdz", {"m": p}, [0, 1], faces=f)
    with pytest.raises(InputError, match=r"meshes\['m'\]"):
        usd.write_point_cache(tmp_path / "x.usda", {"m": p}, [0, 1, 2], faces=f)
    with pytest.raises(InputError, match=r"faces\['m'\]"):
        usd.write_point_cache(tmp_path / "x.usda", {"m": p}, [0, 1], faces=np.array([[0, 1, 3]]))
    with pytest.raises(InputError, match="no triangles for mesh 'm'"):
        usd.write_point_cache(tmp_path / "x.usda", {"m": p}, [0, 1], faces={"other": f})
    with pytest.raises(InputError, match="increasing"):
        usd.write_point_cache(tmp_path / "x.usda", {"m": p}, [1, 1], faces=f)
    assert not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------------
# Bad assets: one clear error naming the prim and the field


def _set_joint_index(stage):
    attr = stage.GetPrimAtPath("/Arm/Mesh").GetAttribute("primvars:skel:jointIndices")
    values = list(attr.Get())
    values[7] = 3  # point 3's second slot; the skeleton has 3 joints
    attr.Set(Vt.IntArray(values))


def _drop_a_weight(stage):
    attr = stage.GetPrimAtPath("/Arm/Mesh").GetAttribute("primvars:skel:jointWeights")
    attr.Set(Vt.FloatArray(list(attr.Get())[:-1]))


def _bind_to_the_root(stage):
    stage.GetPrimAtPath("/Arm/Mesh").GetRelationship("skel:skeleton").SetTargets(["/Arm"])


def _short_rotation_sample(stage):
    stage.GetPrimAtPath("/Arm/Skel/Anim").GetAttribute("rotations").Set(Vt.QuatfArray([Gf.Quatf(1)]), 3)


@pytest.mark.parametrize("options, edit, message", [
    ({"skeleton_rel": False}, None, r"</Arm/Mesh>.*no 'skel:skeleton' binding"),
    ({}, _bind_to_the_root, r"skel:skeleton targets </Arm>.*expected a Skeleton"),
    ({}, _set_joint_index, r"</Arm/Mesh>.*jointIndices.*point 3.*\[0, 3\)"),
    ({}, _drop_a_weight, r"jointWeights' has 19 values, not a multiple of its elementSize 2"),
    ({"anim_rotations": False}, None, r"animation </Arm/Skel/Anim>: 'rotations' has no samples"),
    ({}, _short_rotation_sample, r"'rotations' at time 3.0 has 1 values, expected 3"),
], ids=["missing-binding", "binding-to-non-skeleton", "joint-index-out-of-range",
        "weights-not-a-multiple-of-elementSize", "animation-without-samples", "sample-of-wrong-size"])
def test_bad_asset_raises_one_error_naming_prim_and_field(tmp_path, options, edit, message):
    path = author_arm(tmp_path / "a.usda", **options)
    if edit is not None:
        stage = Usd.Stage.Open(str(path))
        edit(stage)
        stage.GetRootLayer().Save()
    with pytest.raises(FormatError, match=message):
        usd.load(path)


def test_unreadable_and_missing_files(tmp_path):
    junk = tmp_path / "junk.usda"
    junk.write_text("#usda 1.0\n(\n def nonsense {{{\n")
    with pytest.raises(FormatError, match="junk.usda"):
        usd.load(junk)
    with pytest.raises(InputError, match="does not exist"):
        usd.load(tmp_path / "absent.usd")


def test_unknown_method_is_rejected():
    with pytest.raises(InputError, match="method"):
        usd.bake(shared_file("usd", "skinned_arm.usda"), method="quaternion")


def test_animation_joints_the_skeleton_lacks_are_ignored_as_usdskel_does(tmp_path):
    # An extra joint, first in the animation's order, with its own (wild) keys: UsdSkel drops
    # it by name; the clip must neither carry it nor shift the others' channels.
    path = author_arm(tmp_path / "ghost.usda", anim_joints=["shoulder/elbow/hand", "shoulder", "shoulder/elbow"])
    stage = Usd.Stage.Open(str(path))
    anim = stage.GetPrimAtPath("/Arm/Skel/Anim")
    joints = anim.GetAttribute("joints")
    joints.Set(["ghost"] + list(joints.Get()))
    extra = {"translations": Gf.Vec3f(9, 9, 9), "rotations": Gf.Quatf(0, 1, 0, 0), "scales": Gf.Vec3h(3, 3, 3)}
    for name, value in extra.items():
        attr = anim.GetAttribute(name)
        for t in attr.GetTimeSamples() or [Usd.TimeCode.Default()]:
            attr.Set(type(attr.Get(t))([value] + list(attr.Get(t))), t)
    stage.GetRootLayer().Save()
    scene = _compare(path)
    assert scene.rigs[0].clip.joint_names == ("shoulder/elbow/hand", "shoulder", "shoulder/elbow")
    baked = usd.bake(path)["/Arm/Mesh"]
    np.testing.assert_array_equal(baked, evaluate(scene, scene.meshes[0], scene.frame_times()))

"""animkit's skeleton evaluation, blend shapes and LBS/DQS against UsdSkel on the real rigs of
../shared/data/usd (the arrays are pulled out through pxr by tests/anim/usd_rig.py)."""

import numpy as np
import pytest

pytest.importorskip("pxr")

from animkit.anim.blendshapes import apply_blend_shapes  # noqa: E402
from animkit.anim.skinning import dqs, lbs  # noqa: E402
from animkit.math import xform  # noqa: E402
from tests.anim.usd_rig import bake_reference, load_rigs, usd_skin_points  # noqa: E402
from tests.conftest import shared_file  # noqa: E402

ASSETS = ["skel_lbs.usda", "skel_dqs.usda", "skel_blendshapes.usda", "skel_blendshapes_normals.usda",
          "skinned_arm.usda", "CesiumMan.usdz", "RiggedSimple.usdz"]

# The bar: points within 1e-5 of the bounding-box diagonal on every frame, normals within
# 1e-4 rad. Both sides compute in float32 points with float64 transforms, so the expected gap is
# float32 round-off (~1e-7 relative); skinned_arm.usda is the exception that uses the margin: its
# authored quaternion (0.7071, 0.7071, 0, 0) has norm 1 - 1e-5, which USD turns into a matrix
# without normalizing, while animkit normalizes keys (a rotation is what the key means), so its
# last frames differ by ~1e-5 of the diagonal.
POINT_TOL = 1e-5
NORMAL_TOL = 1e-4


#: The assets whose meshes carry normals (vertex or face-varying).
NORMAL_ASSETS = ["skel_lbs.usda", "skel_dqs.usda", "skel_blendshapes_normals.usda"]

_LOADED = {}


def _load(name):
    if name not in _LOADED:
        path = shared_file("usd", name)
        _LOADED[name] = (path, load_rigs(path), bake_reference(path))
    return _LOADED[name]


@pytest.fixture(params=ASSETS)
def asset(request):
    return _load(request.param)


@pytest.fixture(params=NORMAL_ASSETS)
def normal_asset(request):
    return _load(request.param)


def _posed_inputs(rig):
    """Rest points (and normals) after blend shapes, per frame: (F, V, 3) [, (F, N, 3)]."""
    frames = len(rig.seconds)
    if rig.blend_shapes:
        if rig.normals is not None and rig.normals.shape == rig.points.shape:  # vertex normals
            return apply_blend_shapes(rig.points, rig.blend_shapes, rig.blend_shape_weights, normals=rig.normals)
        points = apply_blend_shapes(rig.points, rig.blend_shapes, rig.blend_shape_weights)
    else:
        points = np.broadcast_to(rig.points, (frames,) + rig.points.shape)
    normals = None if rig.normals is None else np.broadcast_to(rig.normals, (frames,) + rig.normals.shape)
    return points, normals


def _method(rig):
    return dqs if rig.method == "dqs" else lbs


def _angle(a, b):
    """Angle between unit vectors, robust near 0 (arccos of a float32 dot is not)."""
    a = a.astype(np.float64)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), (a * b).sum(-1))


def test_skeleton_evaluation_matches_usd_skinning_transforms(asset):
    _, rigs, _ = asset
    for rig in rigs:
        if rig.skeleton.joint_count == 0:
            continue
        ours = rig.skeleton.evaluate(rig.clip, rig.seconds)
        # float32 keys (quatf, float3) through a 3-joint chain: ~1e-6; skinned_arm's non-unit key
        # (see POINT_TOL) moves matrix entries by up to 4e-5.
        tol = 1e-4 if rig.asset.endswith("skinned_arm.usda") else 1e-5
        scale = max(1.0, np.abs(rig.usd_skinning[..., :3, 3]).max())
        np.testing.assert_allclose(ours, rig.usd_skinning, atol=tol * scale, err_msg=rig.prim_path)


def test_points_match_usd_bake_skinning_on_every_frame(asset):
    _, rigs, reference = asset
    for rig in rigs:
        points, _ = _posed_inputs(rig)
        expected = reference[rig.prim_path][0]
        lo, hi = expected.reshape(-1, 3).min(0), expected.reshape(-1, 3).max(0)
        diagonal = np.linalg.norm(hi - lo)
        bind = xform.transform_points(rig.geom_bind, points)
        if rig.skeleton.joint_count:
            xforms = rig.skeleton.evaluate(rig.clip, rig.seconds)
            if not rig.blend_shapes:
                skinned = _method(rig)(bind[0], rig.indices, rig.weights, xforms)  # all frames at once
            else:  # the rest shape changes per frame
                skinned = np.stack([_method(rig)(bind[f], rig.indices, rig.weights, xforms[f])
                                    for f in range(len(rig.seconds))])
        else:
            skinned = bind
        world = xform.transform_points(rig.skel_to_world[:, None], skinned)
        error = np.abs(world - expected).max(axis=(1, 2)) / diagonal
        assert error.max() <= POINT_TOL, f"{rig.prim_path}: worst frame {error.argmax()} at {error.max():.2e}"


def test_normals_match_usd_bake_skinning_on_every_frame(normal_asset):
    _, rigs, reference = normal_asset
    checked = 0
    for rig in rigs:
        expected = reference[rig.prim_path][1]
        if rig.normals is None or expected is None:
            continue
        points, normals = _posed_inputs(rig)
        corner = rig.normal_points  # vertex normals: arange(V); face-varying: the corner's point
        gb_normals = xform.normal_matrix(rig.geom_bind)
        xforms = rig.skeleton.evaluate(rig.clip, rig.seconds) if rig.skeleton.joint_count else None
        out = []
        for f in range(len(rig.seconds)):
            n = xform.transform_vectors(gb_normals, normals[f])
            if xforms is not None:
                bind = xform.transform_points(rig.geom_bind, points[f][corner])
                _, n = _method(rig)(bind, rig.indices[corner], rig.weights[corner], xforms[f], normals=n)
            n = xform.transform_vectors(xform.normal_matrix(rig.skel_to_world[f]), n)
            out.append(n / np.linalg.norm(n, axis=-1, keepdims=True))
        angle = _angle(np.stack(out), expected)
        assert angle.max() <= NORMAL_TOL, f"{rig.prim_path}: {angle.max():.2e} rad"
        checked += 1
    assert checked, "the asset has no mesh with normals to compare"


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_lbs_and_dqs_match_usd_skin_points_on_cesium_man(method):
    rig = load_rigs(shared_file("usd", "CesiumMan.usdz"))[0]
    fn = lbs if method == "lbs" else dqs
    bind = xform.transform_points(rig.geom_bind, rig.points)
    ours = fn(bind, rig.indices, rig.weights, rig.usd_skinning)  # every frame in one call
    diagonal = np.linalg.norm(np.ptp(rig.points, axis=0))
    for f in range(0, len(rig.seconds), 7):
        theirs = usd_skin_points(method, rig.geom_bind, rig.usd_skinning[f], rig.indices, rig.weights, rig.points)
        assert np.abs(ours[f] - theirs).max() <= POINT_TOL * diagonal


def test_lbs_uses_weights_as_given_like_usd():
    # Weights summing to 0.7 and a negative weight: USD does not renormalize for LBS.
    rng = np.random.default_rng(3)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    indices = rng.integers(0, 3, (50, 2)).astype(np.int32)
    weights = np.tile(np.array([0.9, -0.2], np.float32), (50, 1))
    xforms = np.tile(np.eye(4), (3, 1, 1))
    xforms[:, :3, 3] = rng.normal(size=(3, 3))
    theirs = usd_skin_points("lbs", np.eye(4), xforms, indices, weights, points)
    np.testing.assert_allclose(lbs(points, indices, weights, xforms), theirs, atol=1e-5)
    normalized = lbs(points, indices, weights, xforms, normalize_weights=True)
    assert not np.allclose(normalized, theirs, atol=1e-3)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_scaled_and_sheared_joints_match_usd_skin_points(method):
    # Joints with non-uniform scale and shear and 3 influences per point: UsdSkel's DQS blends
    # the scale/shear part linearly and applies it before the rigid dual quaternion part.
    from animkit.math import quat

    rng = np.random.default_rng(21)
    j, v = 5, 300
    shear = np.tile(np.eye(4), (j, 1, 1))
    shear[:, 0, 1] = rng.uniform(-0.3, 0.3, j)
    xforms = xform.compose_trs(rng.normal(size=(j, 3)), quat.normalize(rng.normal(size=(j, 4))),
                               rng.uniform(0.6, 1.6, (j, 3))) @ shear
    points = rng.normal(size=(v, 3)).astype(np.float32)
    indices = np.stack([rng.choice(j, 3, replace=False) for _ in range(v)]).astype(np.int32)
    weights = rng.random((v, 3)).astype(np.float32)
    weights /= weights.sum(1, keepdims=True)
    fn = lbs if method == "lbs" else dqs
    theirs = usd_skin_points(method, np.eye(4), xforms, indices, weights, points)
    # float32 points through float64 transforms on both sides: ~1e-6 of the points' spread.
    np.testing.assert_allclose(fn(points, indices, weights, xforms), theirs, atol=1e-5)

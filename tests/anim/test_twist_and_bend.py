"""The analytic two-bone cylinder: LBS's candy wrapper under a 180° twist, DQS's bulge under a
120° bend, and what center-of-rotation skinning does in both (volumes by the divergence theorem)."""

import numpy as np
import pytest

from animkit.anim.cor import centers_of_rotation
from animkit.anim.skinning import cor, dqs, lbs
from animkit.anim.synthetic import bent_bones_distance, child_rotation_xforms, closed_mesh_volume, two_bone_cylinder

RINGS, SEGMENTS = 81, 48


@pytest.fixture(scope="module")
def rig():
    rig = two_bone_cylinder(rings=RINGS, segments=SEGMENTS)
    return rig, centers_of_rotation(rig.points, rig.faces, rig.indices, rig.weights)


def _volume_change(rig, out):
    return closed_mesh_volume(out, rig.faces) / closed_mesh_volume(rig.points, rig.faces) - 1


def test_lbs_twist_collapses_to_the_analytic_candy_wrapper(rig):
    rig, _ = rig
    out = lbs(rig.points, rig.indices, rig.weights, child_rotation_xforms(rig, [1, 0, 0], np.pi))
    # LBS of the identity and a half turn about the axis maps a ring with weight w to the ring
    # scaled by s = 1 - 2w (it passes through the axis at w = 1/2). Between two rings scaled
    # s_i, s_{i+1} the side faces are planar trapezoids, so the slab's volume is
    # h A (s_i² + s_i s_{i+1} + s_{i+1}²) / 3, A the ring polygon's area: the whole volume is
    # known exactly; only float32 round-off (~1e-6 relative) separates it from the mesh.
    ring_w = rig.weights[:-2:SEGMENTS, 1].astype(np.float64)
    s = 1 - 2 * ring_w
    h = 2.0 / (RINGS - 1)
    area = 0.5 * SEGMENTS * 0.25**2 * np.sin(2 * np.pi / SEGMENTS)
    expected = h * area * (s[:-1] ** 2 + s[:-1] * s[1:] + s[1:] ** 2).sum() / 3
    assert closed_mesh_volume(out, rig.faces) == pytest.approx(expected, rel=1e-5)
    # …which is a large loss: the candy wrapper.
    assert _volume_change(rig, out) < -0.10
    waist = np.linalg.norm(out[:-2, 1:], axis=1).reshape(RINGS, SEGMENTS)[RINGS // 2]
    assert waist.max() < 1e-6  # the middle ring collapses onto the axis


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_dqs_and_cor_keep_twist_volume_within_two_percent(rig, method):
    rig, centers = rig
    xforms = child_rotation_xforms(rig, [1, 0, 0], np.pi)
    out = (dqs(rig.points, rig.indices, rig.weights, xforms) if method == "dqs"
           else cor(rig.points, rig.indices, rig.weights, xforms, centers))
    # Both turn each ring rigidly about the axis (DQS: the blend of two coaxial rotations is a
    # rotation about that axis; CoR: the centers lie on the axis, see test_cor), so each ring
    # keeps its radius; the only loss is the twisted side faces between rings.
    radius = np.linalg.norm(out[:-2, 1:].astype(np.float64), axis=1)
    np.testing.assert_allclose(radius, 0.25, rtol=1e-5)
    assert abs(_volume_change(rig, out)) < 0.02


def test_elbow_bent_120_degrees_cor_keeps_volume_better_than_lbs_and_bulges_less_than_dqs(rig):
    rig, centers = rig
    angle = np.radians(120)
    xforms = child_rotation_xforms(rig, [0, 0, 1], angle)
    out = {"lbs": lbs(rig.points, rig.indices, rig.weights, xforms),
           "dqs": dqs(rig.points, rig.indices, rig.weights, xforms),
           "cor": cor(rig.points, rig.indices, rig.weights, xforms, centers)}
    change = {m: _volume_change(rig, o) for m, o in out.items()}
    # LBS blends the two joint matrices linearly: on the inside of the bend the blended matrix is
    # singular-ish (the elbow collapses), so LBS loses volume.
    assert change["lbs"] < -0.02
    # CoR rotates each vertex rigidly about its center: it loses much less.
    assert abs(change["cor"]) < 0.5 * abs(change["lbs"])
    # DQS turns every blended vertex about the joint itself (the blend of coaxial rotations
    # through the joint): its distance to the joint is kept exactly, so vertices of the outer
    # side of the elbow swing out of the tube — the bulge.
    joint = np.array([1.0, 0, 0])
    np.testing.assert_allclose(np.linalg.norm(out["dqs"] - joint, axis=1),
                               np.linalg.norm(rig.points - joint, axis=1), atol=1e-5)
    bulge = {m: bent_bones_distance(o[:-2], angle).max() / 0.25 - 1 for m, o in out.items()}
    assert bulge["dqs"] > 0.05
    assert bulge["cor"] < 0.5 * bulge["dqs"]

"""The compiled CoR and rigid-DQS kernels' own paths (animkit/native/_skin.c): the AVX2 and
AVX-512 copies of every kernel against the baseline ones, CoR's shared weight rows, its rotation matrix from the unnormalized
blend (hemisphere alignment, near-zero and cancelling blends) and the vertices it skins by LBS."""

import numpy as np
import pytest

from animkit.anim import skinning
from animkit.math import quat, xform

pytestmark = pytest.mark.skipif(skinning._native is None,
                                reason="compiled kernels not built (or ANIMKIT_NO_NATIVE=1)")


def _rig(seed, *, v=90, j=5, k=3, frames=21, dtype=np.float32, per_frame=False, repeat=True):
    """A random rig whose weight rows repeat (each row used by 3 vertices, as at UV seams, with
    the center its row determines), some single-influence, zero-weight and weightless vertices,
    and NaN centers; 21 frames: one full block of 16 frames and a partial one."""
    rng = np.random.default_rng(seed)
    shape = (frames, v, 3) if per_frame else (v, 3)
    points = rng.normal(size=shape).astype(dtype)
    normals = rng.normal(size=shape).astype(dtype)
    indices = rng.integers(0, j, (v, k)).astype(np.int32)
    weights = rng.uniform(0.05, 1.0, (v, k)).astype(np.float32)
    centers = rng.normal(size=(v, 3))
    if repeat:
        rows = rng.permutation(v) % (v // 3)  # three vertices per row, scattered over the mesh
        indices, weights, centers = indices[rows], weights[rows], centers[rows]
    weights[:6, 1:] = 0  # single influence
    weights[6:12, 1] = 0  # a zero-weight slot
    weights[-2:] = 0  # weightless
    centers[12:18] = np.nan  # skinned by LBS
    xforms = xform.compose_trs(rng.normal(size=(frames, j, 3)), quat.normalize(rng.normal(size=(frames, j, 4))))
    return points, normals, indices, weights, xforms, centers


@pytest.fixture
def simd():
    """Switch the kernels' instruction set inside a test (restored after)."""
    saved = skinning._native.simd()
    yield skinning._native.simd
    skinning._native.simd(saved)


def _cpu_has(level):
    if skinning._native is None:
        return False
    saved = skinning._native.simd()
    try:
        skinning._native.simd(level)
        return True
    except ValueError:
        return False
    finally:
        skinning._native.simd(saved)


@pytest.mark.parametrize("level", [
    pytest.param(level, marks=pytest.mark.skipif(not _cpu_has(level), reason=f"this CPU has no {level}"))
    for level in ("avx2", "avx512")])
@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("per_frame", [False, True])
@pytest.mark.parametrize("frames", [21, 29])  # a last block of 5 frames (8 lanes computed), of 13 (16 lanes)
def test_simd_kernels_give_the_baseline_kernels_bits(simd, level, method, dtype, per_frame, frames):
    # Same arithmetic per lane in every copy (no FMA), only the vector width differs: equal bits.
    points, normals, indices, weights, xforms, centers = _rig(1, dtype=dtype, per_frame=per_frame, frames=frames)
    extra = (centers,) if method == "cor" else ()
    fn = getattr(skinning, method)
    results = []
    for name in ("baseline", level):
        simd(name)
        results.append(fn(points, indices, weights, xforms, *extra, normals=normals))
    for got, want in zip(results[1], results[0]):
        assert got.dtype == dtype
        np.testing.assert_array_equal(got, want)


def test_simd_rejects_an_unknown_instruction_set():
    with pytest.raises(ValueError, match="unknown instruction set"):
        skinning._native.simd("avx9")


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("per_frame", [False, True])
def test_cor_shared_weight_rows_give_the_bits_of_each_vertex_alone(dtype, per_frame):
    # A vertex repeating a row applies the LBS(p*) and R its row's first vertex computed; the same
    # arithmetic as computing them itself, so the results are bit-identical without sharing.
    points, normals, indices, weights, xforms, centers = _rig(2, dtype=dtype, per_frame=per_frame)
    plan = skinning.skin_plan(indices, weights, xforms.shape[1])
    assert plan.row_slots[1] > 0
    shared = skinning.cor(points, indices, weights, xforms, centers, normals=normals)
    saved = plan.row_slots
    object.__setattr__(plan, "row_slots", (saved[0], 0))  # no slots: every vertex on its own
    try:
        alone = skinning.cor(points, indices, weights, xforms, centers, normals=normals)
    finally:
        object.__setattr__(plan, "row_slots", saved)
    for got, want in zip(shared, alone):
        np.testing.assert_array_equal(got, want)


def test_cor_does_not_share_a_row_whose_centers_differ():
    # The kernel shares a row's rotation only between vertices with equal centers (centers are an
    # input: user-given ones need not follow the weights): compare with the NumPy path. Tolerance:
    # float64 round-off of ~50 operations on terms <= 20, as in test_skin_native.
    points, normals, indices, weights, xforms, centers = _rig(3, dtype=np.float64)
    centers = centers + np.random.default_rng(0).normal(scale=0.1, size=centers.shape)
    got = skinning.cor(points, indices, weights, xforms, centers)
    saved, skinning._native = skinning._native, None
    try:
        want = skinning.cor(points, indices, weights, xforms, centers)
    finally:
        skinning._native = saved
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)


def test_row_slots_number_the_repeated_rows_by_first_vertex():
    indices = np.array([[0, 1], [1, 2], [0, 1], [2, 2], [1, 2], [0, 1], [0, 0]], np.int32)
    weights = np.array([[0.5, 0.5], [0.3, 0.7], [0.5, 0.5], [1, 0], [0.3, 0.7], [0.5, 0.5], [0.4, 0.6]], np.float32)
    slot, count = skinning.skin_plan(indices, weights, 3).row_slots
    # rows 0/2/5 and 1/4 repeat; vertex 3 and 6 have one joint (no blend), so no slot
    assert count == 2
    assert slot.tolist() == [0, 1, 0, -1, 1, 0, -1]


def _two_joint_rig(rotations, weights, dtype):
    """One vertex blended by two joints rotating about z by ``rotations`` (radians, per frame
    (F, 2)), with translations; center p* and point v given."""
    frames = rotations.shape[0]
    axis = np.array([0.0, 0.0, 1.0])
    q = np.concatenate([np.sin(rotations / 2)[..., None] * axis, np.cos(rotations / 2)[..., None]], -1)
    t = np.array([[0.1, -0.2, 0.3], [-0.4, 0.5, 0.2]])
    xforms = xform.compose_trs(np.broadcast_to(t, (frames, 2, 3)), q)
    points = np.array([[0.3, 1.2, -0.5]], dtype)
    center = np.array([[0.1, 0.4, 0.2]])
    return points, np.array([[0, 1]], np.int32), np.array([weights], np.float32), xforms, center


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# float32: the result is ~40 float32 operations on terms <= 2 (points and translations <= 1.2,
# weights summing to 1): 40 * 2 * 6e-8 = 5e-6, bounded at 1e-5; float64: 1e-13.
TOLERANCE = {np.float32: 1e-5, np.float64: 1e-13}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_cor_aligns_quaternions_in_opposite_hemispheres(dtype):
    # Joints turned by +a and by 2 pi - a: the same rotation as -a, but a quaternion of the other
    # sign (w = cos(pi - a/2) < 0). Aligned to the pivot's hemisphere, the equal-weight blend
    # follows the shorter arc between +a and -a: through 0 for a < 90 degrees, v' = LBS(p*) +
    # (v - p*) (without alignment: a half turn), through the half turn for a > 90.
    a = np.radians([10.0, 40.0, 89.0, 120.0, 170.0])
    rotations = np.stack([a, 2 * np.pi - a], 1)
    points, indices, weights, xforms, center = _two_joint_rig(rotations, [0.5, 0.5], dtype)
    got = skinning.cor(points, indices, weights, xforms, center)
    lbs_center = 0.5 * (xform.transform_points(xforms[:, 0], center[0]) + xform.transform_points(xforms[:, 1], center[0]))
    turn = np.stack([_rotation_z(0.0 if x < np.pi / 2 else np.pi) for x in a])
    want = lbs_center + np.einsum("fij,j->fi", turn, points[0] - center[0])
    assert got.dtype == dtype
    np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=TOLERANCE[dtype])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_cor_rotates_by_the_normalized_blend_of_unequal_weights(dtype):
    # Weights 0.25 / 0.75 of turns a and b about one axis: the normalized blend of their
    # quaternions is the turn 2 atan2(0.25 sin(a/2) + 0.75 sin(b/2), 0.25 cos(a/2) + 0.75 cos(b/2)).
    a, b = np.radians([30.0, 100.0, 160.0]), np.radians([-20.0, 60.0, 175.0])
    points, indices, weights, xforms, center = _two_joint_rig(np.stack([a, b], 1), [0.25, 0.75], dtype)
    got = skinning.cor(points, indices, weights, xforms, center)
    angle = 2 * np.arctan2(0.25 * np.sin(a / 2) + 0.75 * np.sin(b / 2), 0.25 * np.cos(a / 2) + 0.75 * np.cos(b / 2))
    lbs_center = 0.25 * xform.transform_points(xforms[:, 0], center[0]) + 0.75 * xform.transform_points(xforms[:, 1], center[0])
    want = lbs_center + np.einsum("fij,j->fi", np.stack([_rotation_z(x) for x in angle]), points[0] - center[0])
    np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=TOLERANCE[dtype])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("weight", [1e-6, 1e-20])
def test_cor_of_a_near_zero_blend(dtype, weight):
    # Two joints with the same rotation q and tiny weights w: the blend is 2 w q. At w = 1e-6 the
    # rotation from the unnormalized blend is still exact: R(q). At w = 1e-20, |2 w q|^2 = 4e-40
    # is below the smallest normal float32 (where 2/|q|^2 overflowed to inf and the result to
    # NaN): the blend counts as zero and leaves the offset unrotated; in float64 4e-40 is a normal
    # number and the rotation exact again. Finite in the compiled kernel and the NumPy path.
    frames = 3
    turn = np.radians([20.0, 70.0, 130.0])
    q = np.stack([np.zeros(frames), np.zeros(frames), np.sin(turn / 2), np.cos(turn / 2)], -1)
    xforms = xform.compose_trs(np.zeros((frames, 2, 3)), np.stack([q, q], 1))
    points = np.array([[0.3, 1.2, -0.5]], dtype)
    center = np.array([[0.1, 0.4, 0.2]])
    weights = np.array([[weight, weight]], np.float32)
    turns = np.stack([_rotation_z(x) for x in turn])
    offset = points[0].astype(np.float64) - center[0]
    lbs_center = 2 * float(weights[0, 0]) * np.einsum("fij,j->fi", turns, center[0])  # ~2 w p*: ~0
    rotates = not (dtype == np.float32 and weight < 1e-19)
    want = lbs_center + (np.einsum("fij,j->fi", turns, offset) if rotates else offset)
    for native in (skinning._native, None):
        saved, skinning._native = skinning._native, native
        try:
            got = skinning.cor(points, np.array([[0, 1]], np.int32), weights, xforms, center)
        finally:
            skinning._native = saved
        assert np.isfinite(got).all()
        np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=TOLERANCE[dtype])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_cor_skins_vertices_without_a_center_or_blend_by_lbs_bits(dtype):
    # NaN centers, one-influence vertices and weightless ones take the kernel's LBS path, the same
    # arithmetic as lbs(): equal bits. Their normals (blended inverse transposes) take the same
    # products in another order (w (N n) against N (w n)): ~10 roundings of unit-size terms,
    # renormalized: 1e-6 in float32, 1e-14 in float64.
    points, normals, indices, weights, xforms, centers = _rig(4, dtype=dtype, repeat=False)
    lbs_vertices = ~np.isfinite(centers).all(1) | ((weights != 0).sum(1) < 2)
    got_p, got_n = skinning.cor(points, indices, weights, xforms, centers, normals=normals)
    want_p, want_n = skinning.lbs(points, indices, weights, xforms, normals=normals)
    np.testing.assert_array_equal(got_p[:, lbs_vertices], want_p[:, lbs_vertices])
    np.testing.assert_allclose(got_n[:, lbs_vertices], want_n[:, lbs_vertices], rtol=0,
                               atol=1e-6 if dtype == np.float32 else 1e-14)
    everything = skinning.cor(points, indices, weights, xforms, np.full_like(centers, np.nan))
    np.testing.assert_array_equal(everything, want_p)


@pytest.mark.parametrize("method", ["dqs", "cor"])
def test_zero_weight_slots_change_no_bit(method):
    # Zero-weight slots never reach the kernels (the plan's CSR holds non-zero weights only).
    points, normals, indices, weights, xforms, centers = _rig(5, repeat=False)
    padded_i = np.concatenate([indices, (indices + 1) % xforms.shape[1]], 1)
    padded_w = np.concatenate([weights, np.zeros_like(weights)], 1)
    extra = (centers,) if method == "cor" else ()
    fn = getattr(skinning, method)
    for got, want in zip(fn(points, padded_i, padded_w, xforms, *extra, normals=normals),
                         fn(points, indices, weights, xforms, *extra, normals=normals)):
        np.testing.assert_array_equal(got, want)


def test_rigid_dqs_prepared_in_the_kernel_matches_the_prepared_path():
    # Rigid joints: the kernel makes the dual quaternions itself (joint_quaternions, the
    # from_rigid formula) and aligns them per (joint, pivot) pair; the NumPy path makes them by
    # quat.from_matrix and dualquat.from_rigid and aligns per vertex. float64 round-off of ~50
    # operations on terms <= 20, as in test_skin_native: 1e-11.
    points, normals, indices, weights, xforms, _ = _rig(6, dtype=np.float64, repeat=False)
    got = skinning.dqs(points, indices, weights, xforms, normals=normals)
    saved, skinning._native = skinning._native, None
    try:
        want = skinning.dqs(points, indices, weights, xforms, normals=normals)
    finally:
        skinning._native = saved
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-11)


def test_rigid_dqs_kernel_refuses_a_scaling_joint():
    points, _, indices, weights, xforms, _ = _rig(7, repeat=False)
    xforms = xforms.copy()
    xforms[:, 2, :3, :3] *= 1.01  # not a rotation: the caller splits the stretch off
    plan = skinning.skin_plan(indices, weights, xforms.shape[1])
    m = np.ascontiguousarray(xforms[:, plan.joints])
    out = np.empty((m.shape[0], points.shape[0], 3), np.float32)
    status = skinning._native.rigid_dual_quaternion(*skinning._kernel_args(plan, m, np.float32), points, False, None,
                                                    False, out, None, False, m, None, *plan.pairs,
                                                    skinning.RIGID_TOLERANCE, 1)
    assert status == -2


def _numpy_path(fn, *args, **kwargs):
    saved, skinning._native = skinning._native, None
    try:
        return fn(*args, **kwargs)
    finally:
        skinning._native = saved


@pytest.mark.parametrize("frames", [1, 63, 64, 65, 130])  # the kernel makes quaternions 64 frames a pass
@pytest.mark.parametrize("method", ["cor", "dqs"])
def test_joint_quaternions_made_by_passes_of_frames_match_the_numpy_path(method, frames):
    # The kernel's quaternions (joint_quaternions: a branch-free pass over up to 64 frames of a
    # joint) against the NumPy path's quat.from_matrix: float64 round-off of ~50 operations on
    # terms <= 20, as in test_rigid_dqs_prepared_in_the_kernel_matches_the_prepared_path: 1e-11.
    points, normals, indices, weights, xforms, centers = _rig(8, dtype=np.float64, frames=frames, repeat=False)
    extra = (centers,) if method == "cor" else ()
    fn = getattr(skinning, method)
    got = fn(points, indices, weights, xforms, *extra, normals=normals)
    want = _numpy_path(fn, points, indices, weights, xforms, *extra, normals=normals)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-11)


@pytest.mark.parametrize("frame", [0, 63, 64, 129])
def test_a_joint_scaled_in_one_late_frame_sends_cor_to_the_polar_rotations(frame):
    # A joint that is not a rotation in a single frame of a later pass: the kernel must notice it
    # there (not only in the first 64 frames) and hand back to the polar decomposition, whose
    # results the NumPy path gives too. A stretch of determinant 1, so that only the test of
    # A^T A = I finds it (a determinant off 1 is redone one frame at a time).
    points, normals, indices, weights, xforms, centers = _rig(9, dtype=np.float64, frames=130, repeat=False)
    xforms = xforms.copy()
    xforms[frame, 1, :3, :3] = xforms[frame, 1, :3, :3] @ np.diag([1.05, 1 / 1.05, 1.0])
    got = skinning.cor(points, indices, weights, xforms, centers, normals=normals)
    want = _numpy_path(skinning.cor, points, indices, weights, xforms, centers, normals=normals)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-11)

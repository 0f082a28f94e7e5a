"""The compiled skinning kernels (animkit/native/_skin.c) against their NumPy reference path:
the same lbs/dqs/cor results on rigs with every special case (single-influence, weightless,
zero-weight and repeated slots, negative weights, stretching joints, per-frame points and
normals), the same errors, and buffers the kernels refuse."""

import contextlib

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.anim import skinning
from animkit.errors import InputError
from animkit.math import quat, xform

pytestmark = pytest.mark.skipif(skinning._native is None,
                                reason="compiled kernels not built (or ANIMKIT_NO_NATIVE=1)")


def _rig(seed, *, v=70, j=6, k=4, frames=5, scale=False, per_frame=False):
    """A random rig: float32 points/normals (per frame with ``per_frame``), transforms (F, J, 4, 4)."""
    rng = np.random.default_rng(seed)
    shape = (frames, v, 3) if per_frame else (v, 3)
    points = rng.normal(size=shape).astype(np.float32)
    normals = rng.normal(size=shape).astype(np.float32)
    indices = rng.integers(0, j, (v, k)).astype(np.int32)
    weights = rng.uniform(-0.2, 1.0, (v, k)).astype(np.float32)  # some negative, as USD allows
    weights[: v // 5, 1:] = 0  # single-influence vertices (rigid path)
    weights[v // 5: v // 3, 2:] = 0  # zero-weight slots are skipped
    indices[v // 3: v // 2, 1] = indices[v // 3: v // 2, 0]  # a joint named twice: its weights add
    weights[-3:] = 0  # weightless vertices
    rotations = quat.normalize(rng.normal(size=(frames, j, 4)))
    scales = rng.uniform(0.5, 2.0, (frames, j, 3)) if scale else None
    xforms = xform.compose_trs(rng.normal(size=(frames, j, 3)), rotations, scales)
    centers = rng.normal(size=(v, 3))
    centers[::4] = np.nan  # vertices without a center are skinned by LBS
    return points, normals, indices, weights, xforms, centers


def _run(method, points, indices, weights, xforms, centers, normals):
    if method == "cor":
        return skinning.cor(points, indices, weights, xforms, centers, normals=normals)
    return getattr(skinning, method)(points, indices, weights, xforms, normals=normals)


@contextlib.contextmanager
def _numpy_path():
    """Inside the block lbs/dqs/cor run their NumPy path (a plain context manager, so that
    hypothesis examples do not share a function-scoped fixture)."""
    saved, skinning._native = skinning._native, None
    try:
        yield
    finally:
        skinning._native = saved


def _reference(method, *args):
    """The NumPy path's result on the same inputs, computed in float64."""
    with _numpy_path():
        points, indices, weights, xforms, centers, normals = args
        return _run(method, points.astype(np.float64), indices, weights, xforms, centers,
                    normals.astype(np.float64))


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
@pytest.mark.parametrize("scale", [False, True])
@pytest.mark.parametrize("per_frame", [False, True])
@given(seed=st.integers(0, 2**32 - 1))
def test_compiled_float32_stays_within_float32_round_off_of_the_float64_reference(method, scale, per_frame, seed):
    # The kernels compute float32 input in float32 (4 SIMD lanes), like the NumPy path does. The
    # NumPy path run in float64 on the same values is the reference: each result depends on
    # ~30 float32 operations (blend of <= 4 influences, the rotation) on terms of magnitude
    # <= 20 (points ~4, translations ~4, scales <= 2, |weights| summed <= 4), each rounding by
    # at most 2^-24 relative: 30 * 20 * 6e-8 = 3.6e-5, bounded at 4e-5. Unit normals: the same
    # 30 roundings of 6e-8, amplified at most 4x by a stretch's inverse (scales 0.5-2): 1e-5 —
    # for a blended normal of about the input's length. Renormalizing a blend that nearly
    # cancels (negative weights: LBS's inverse transposes, also CoR's LBS vertices) divides
    # that absolute error by its length |b| / |n| (seed 4828: |b| / |n| = 0.0014, error
    # 1.3e-5), so the bound there is 1e-5 |n| / |b|.
    points, normals, indices, weights, xforms, centers = _rig(seed, scale=scale, per_frame=per_frame)
    if method == "dqs" and scale:
        weights = np.abs(weights)  # a blend of stretches that cancels has no inverse (tested below)
    args = (points, indices, weights, xforms, centers, normals)
    got_p, got_n = _run(method, *args)
    want_p, want_n = _reference(method, *args)
    assert got_p.dtype == got_n.dtype == np.float32
    np.testing.assert_allclose(got_p, want_p, rtol=0, atol=4e-5)
    tolerance = 1e-5
    if method != "dqs":
        shrink = _linear_normal_shrink(indices, weights, xforms, normals)
        tolerance = np.where(shrink > 0, 1e-5 * np.maximum(1, 1 / np.maximum(shrink, 1e-300)), 0)[..., None]
    assert (np.abs(got_n - want_n) <= tolerance).all(), np.abs(got_n - want_n).max()


def _linear_normal_shrink(indices, weights, xforms, normals):
    """|Σ_k w_k N_k n| / |n| (F, V) in float64, N the joints' inverse transposes: how much the
    linear blend of a normal shrinks it before it is renormalized."""
    n = normals.astype(np.float64)
    nm = xform.normal_matrix(xforms.astype(np.float64))[:, indices]  # (F, V, k, 3, 3)
    blend = np.einsum("vk,fvkij->fvij", weights.astype(np.float64), nm)
    b = np.einsum("fvij,fvj->fvi" if n.ndim == 3 else "fvij,vj->fvi", blend, n)
    return np.linalg.norm(b, axis=-1) / np.linalg.norm(n, axis=-1)


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
@pytest.mark.parametrize("per_frame", [False, True])
def test_compiled_float64_matches_the_numpy_path(method, per_frame):
    # Same arithmetic in double, summed in another order: round-off of ~50 operations on terms
    # <= 20 (see above), 50 * 20 * 1.1e-16 ~ 1e-13; bounded at 1e-11.
    points, normals, indices, weights, xforms, centers = _rig(7, scale=True, per_frame=per_frame)
    points, normals = points.astype(np.float64), normals.astype(np.float64)
    weights = np.abs(weights)
    args = (points, indices, weights, xforms, centers, normals)
    got_p, got_n = _run(method, *args)
    want_p, want_n = _reference(method, *args)
    assert got_p.dtype == np.float64
    np.testing.assert_allclose(got_p, want_p, rtol=0, atol=1e-11)
    np.testing.assert_allclose(got_n, want_n, rtol=0, atol=1e-11)


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_compiled_single_frame_and_weight_normalization_match_the_numpy_path(method):
    points, normals, indices, weights, xforms, centers = _rig(11)

    def run():
        if method == "cor":
            return skinning.cor(points, indices, weights, xforms[2], centers, normalize_weights=True)
        return getattr(skinning, method)(points, indices, weights, xforms[2], normalize_weights=True)

    got = run()
    with _numpy_path():
        want = run()
    assert got.shape == (points.shape[0], 3)
    # float32 on both sides, in different orders: ~20 roundings of 6e-8 on terms <= 50.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-4)


def test_compiled_cor_of_a_blend_that_cancels_leaves_the_offset_unrotated():
    # Two joints with one rotation and weights +1/-1: the blended quaternion is zero, so the
    # offset v - p* is not rotated and the LBS of the center (here 0) carries the rest.
    rot = xform.compose_trs([1.0, 2.0, 3.0], [0.0, 0.0, np.sin(0.4), np.cos(0.4)])
    xforms = np.stack([rot, rot])
    points = np.array([[0.5, -1.0, 2.0]])
    center = np.array([[0.1, 0.2, 0.3]])
    got = skinning.cor(points, [[0, 1]], [[1.0, -1.0]], xforms, center)
    np.testing.assert_allclose(got, points - center, atol=1e-15)


def test_compiled_dqs_names_a_singular_stretch_blend_like_the_numpy_path():
    # Weights +0.5/-0.5 on two joints of equal scale blend the stretch to zero: its normal has no
    # inverse transpose. The kernel reports it and the NumPy path raises its error.
    xforms = xform.compose_trs(np.zeros((2, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)), np.full((2, 3), 2.0))
    args = (np.ones((1, 3)), [[0, 1]], [[0.5, -0.5]], xforms)
    with _numpy_path():
        with pytest.raises(InputError) as numpy_error:
            skinning.dqs(*args, normals=np.ones((1, 3)))
    with pytest.raises(InputError) as compiled_error:
        skinning.dqs(*args, normals=np.ones((1, 3)))
    assert str(compiled_error.value) == str(numpy_error.value)
    assert "singular" in str(compiled_error.value)


def _kernel_inputs():
    points, _, indices, weights, xforms, _ = _rig(3)
    plan = skinning.skin_plan(indices, weights, xforms.shape[1])
    m = xforms[:, plan.joints]
    mats = skinning._frame_minor(m[..., :3, :], np.float32)
    out = np.empty((m.shape[0], points.shape[0], 3), np.float32)
    return plan, m, mats, points, out


def test_kernel_rejects_buffers_of_the_wrong_length():
    plan, m, mats, points, out = _kernel_inputs()
    args = skinning._kernel_args(plan, m, np.float32)
    skinning._native.linear(*args, mats, True, points, False, out, False, False)  # the right sizes pass
    with pytest.raises(ValueError, match="mats holds"):
        skinning._native.linear(*args, mats[:-1], True, points, False, out, False, False)
    with pytest.raises(ValueError, match="points holds"):
        skinning._native.linear(*args, mats, True, points[:-1], False, out, False, False)
    with pytest.raises(ValueError, match="out holds"):
        skinning._native.linear(*args, mats, True, points, False, out[:-1], False, False)
    with pytest.raises(ValueError, match="holds"):  # float32 data declared as float64
        skinning._native.linear(*args, mats, True, points, False, out, True, False)


def test_kernel_rejects_influences_out_of_range():
    plan, m, mats, points, out = _kernel_inputs()
    start, joint, weight, pivot = skinning._kernel_args(plan, m, np.float32)[:4]
    sizes = (plan.vertex_count, m.shape[1], m.shape[0])
    bad_joint = joint.copy()
    bad_joint[5] = m.shape[1]
    with pytest.raises(ValueError, match="joint index out of range"):
        skinning._native.linear(start, bad_joint, weight, pivot, *sizes, mats, True, points, False, out, False, False)
    bad_start = start.copy()
    bad_start[3] = bad_start[4] + 1
    with pytest.raises(ValueError, match="start must not decrease"):
        skinning._native.linear(bad_start, joint, weight, pivot, *sizes, mats, True, points, False, out, False, False)
    bad_pivot = pivot.copy()
    bad_pivot[0] = -1
    with pytest.raises(ValueError, match="pivot joint out of range"):
        skinning._native.linear(start, joint, weight, bad_pivot, *sizes, mats, True, points, False, out, False, False)
    with pytest.raises(ValueError, match="sizes too large"):
        skinning._native.linear(start, joint, weight, pivot, plan.vertex_count, m.shape[1], 2**62, mats, True,
                                points, False, out, False, False)


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 1.0], [0.0, np.inf, 1.0]])
def test_compiled_cor_names_a_partial_or_infinite_center_like_the_numpy_path(bad):
    # The kernel checks the centers itself (one pass, before skinning anything); its message is
    # the NumPy path's, naming the vertex.
    points, _, indices, weights, xforms, centers = _rig(5)
    centers = np.where(np.isnan(centers), 0.0, centers)
    centers[9] = bad
    with _numpy_path():
        with pytest.raises(InputError) as numpy_error:
            skinning.cor(points, indices, weights, xforms, centers)
    with pytest.raises(InputError) as compiled_error:
        skinning.cor(points, indices, weights, xforms, centers)
    assert str(compiled_error.value) == str(numpy_error.value)
    assert "vertex 9" in str(compiled_error.value)


def test_compiled_cor_names_a_reflecting_joint_like_quat_from_matrix():
    # A reflection passes the rigidity test (A^T A = I) but has no rotation quaternion: the
    # kernel hands it back and quat.from_matrix raises its error.
    points, _, indices, weights, xforms, centers = _rig(6)
    xforms = xforms.copy()
    xforms[:, :, :3, 0] *= -1
    with pytest.raises(InputError, match="determinant <= 0"):
        skinning.cor(points, indices, weights, xforms, centers)


def test_cor_kernel_rejects_pairs_out_of_range():
    points, _, indices, weights, xforms, centers = _rig(3)
    plan = skinning.skin_plan(indices, weights, xforms.shape[1])
    m = np.ascontiguousarray(xforms[:, plan.joints])
    out = np.empty((m.shape[0], points.shape[0], 3), np.float32)
    pair, pairs = plan.pairs

    def call(pair, pairs):
        return skinning._native.center_of_rotation(*skinning._kernel_args(plan, m, np.float32), points, False, None,
                                                   False, out, None, False, m, None, pair, pairs, None, centers,
                                                   *plan.row_slots, skinning.RIGID_TOLERANCE, 1)

    assert call(pair, pairs) == -1  # the right arrays pass
    bad_pair = pair.copy()
    bad_pair[np.flatnonzero(pair >= 0)[0]] = pairs.shape[0]
    with pytest.raises(ValueError, match="pair index out of range"):
        call(bad_pair, pairs)
    bad_pairs = pairs.copy()
    bad_pairs[0, 1] = m.shape[1]
    with pytest.raises(ValueError, match="pair joint out of range"):
        call(pair, bad_pairs)
    with pytest.raises(ValueError, match="pairs holds"):
        call(pair, pairs.reshape(-1)[:-1])

"""lbs, dqs and cor on per-frame points (F, V, 3): frame f's points skinned by frame f's
transforms, equal to skinning each frame on its own; mismatched frame counts are named."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from animkit.anim import skinning
from animkit.anim.cor import centers_of_rotation
from animkit.anim.skinning import cor, dqs, lbs
from animkit.errors import InputError
from animkit.math import quat, xform


def _rig(seed, *, v=60, j=5, k=3, frames=4, scale=False, dtype=np.float32):
    """A random rig whose points and normals differ per frame (as after blend shapes)."""
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(frames, v, 3)).astype(dtype)
    normals = rng.normal(size=(frames, v, 3)).astype(dtype)
    indices = rng.integers(0, j, (v, k)).astype(np.int32)
    weights = rng.random((v, k)).astype(np.float32)
    weights[: v // 4, 1:] = 0  # single-influence vertices take the rigid path
    weights[-2:] = 0  # weightless vertices stay put (DQS) / collapse (LBS)
    weights /= np.maximum(weights.sum(1, keepdims=True), 1e-30)
    rotations = quat.normalize(rng.normal(size=(frames, j, 4)))
    scales = rng.uniform(0.5, 2.0, (frames, j, 3)) if scale else None
    xforms = xform.compose_trs(rng.normal(size=(frames, j, 3)), rotations, scales)
    return points, normals, indices, weights, xforms


def _centers(points, indices, weights):
    """Centers of rotation of a ring of triangles over the (frame 0) rest points."""
    v = points.shape[-2]
    faces = np.stack([np.arange(v), (np.arange(v) + 1) % v, (np.arange(v) + 2) % v], 1).astype(np.int32)
    return centers_of_rotation(points[0], faces, indices, weights)


def _methods(points, indices, weights):
    centers = _centers(points, indices, weights)
    return {
        "lbs": lbs,
        "dqs": dqs,
        "cor": lambda p, i, w, m, **kw: cor(p, i, w, m, centers, **kw),
    }


def _tolerance(dtype):
    # Both sides compute the same sums in the points' dtype but in a different order (a blended
    # matrix applied to p against blended weighted features; one frame chunk against another):
    # float32, ~10 terms of magnitude ~10 (points ~3, translations ~3, scales up to 2), relative
    # rounding 6e-8 each: ~1e-5 absolute; float64: ~1e-13, bounded at 1e-10.
    return 3e-5 if dtype == np.float32 else 1e-10


def _frame_by_frame(fn, points, indices, weights, xforms, normals=None):
    """The single-frame results stacked (the slow, obvious meaning of per-frame points)."""
    results = [fn(points[f], indices, weights, xforms[f], **({} if normals is None else {"normals": normals[f]}))
               for f in range(points.shape[0])]
    if normals is None:
        return np.stack(results)
    return np.stack([r[0] for r in results]), np.stack([r[1] for r in results])


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
@pytest.mark.parametrize("scale", [False, True])
@pytest.mark.parametrize("with_normals", [False, True])
@pytest.mark.parametrize("float_dtype", [np.float32, np.float64])
@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_per_frame_points_equal_each_frame_skinned_alone(method, scale, with_normals, float_dtype, seed):
    points, normals, indices, weights, xforms = _rig(seed, scale=scale, dtype=float_dtype)
    normals = normals if with_normals else None
    fn = _methods(points, indices, weights)[method]
    got = fn(points, indices, weights, xforms, **({} if normals is None else {"normals": normals}))
    want = _frame_by_frame(fn, points, indices, weights, xforms, normals)
    got, want = (got, want) if with_normals else ((got,), (want,))
    for g, e, shape in zip(got, want, (points.shape, points.shape)):
        assert g.dtype == float_dtype and g.shape == shape
        # Unit normals carry the same rounding, relative to length 1.
        np.testing.assert_allclose(g, e, atol=_tolerance(float_dtype))


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_static_normals_with_per_frame_points_and_the_reverse(method, float_dtype):
    points, normals, indices, weights, xforms = _rig(3, dtype=float_dtype)
    fn = _methods(points, indices, weights)[method]
    static_n = np.broadcast_to(normals[0], normals.shape)
    want_p, want_n = _frame_by_frame(fn, points, indices, weights, xforms, static_n)
    got_p, got_n = fn(points, indices, weights, xforms, normals=normals[0])
    np.testing.assert_allclose(got_p, want_p, atol=_tolerance(float_dtype))
    np.testing.assert_allclose(got_n, want_n, atol=_tolerance(float_dtype))
    static_p = np.broadcast_to(points[0], points.shape)
    want_p, want_n = _frame_by_frame(fn, static_p, indices, weights, xforms, normals)
    got_p, got_n = fn(points[0], indices, weights, xforms, normals=normals)
    np.testing.assert_allclose(got_p, want_p, atol=_tolerance(float_dtype))
    np.testing.assert_allclose(got_n, want_n, atol=_tolerance(float_dtype))


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_one_transform_set_serves_every_frame_of_per_frame_points(method):
    points, _, indices, weights, xforms = _rig(4, dtype=np.float64)
    fn = _methods(points, indices, weights)[method]
    got = fn(points, indices, weights, xforms[1])
    want = _frame_by_frame(fn, points, indices, weights, np.broadcast_to(xforms[1], xforms.shape))
    np.testing.assert_allclose(got, want, atol=_tolerance(np.float64))


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_many_joints_take_the_blocked_path_with_the_same_result(method, monkeypatch, float_dtype):
    # Above DENSE_JOINTS the blend runs per pivot group in plan order: force it on a small rig.
    points, normals, indices, weights, xforms = _rig(5, j=8, dtype=float_dtype)
    fn = _methods(points, indices, weights)[method]
    want_p, want_n = _frame_by_frame(fn, points, indices, weights, xforms, normals)
    monkeypatch.setattr(skinning, "DENSE_JOINTS", 2)
    got_p, got_n = fn(points, indices, weights, xforms, normals=normals)
    np.testing.assert_allclose(got_p, want_p, atol=_tolerance(float_dtype))
    np.testing.assert_allclose(got_n, want_n, atol=_tolerance(float_dtype))


def test_per_frame_lbs_is_equation_4_59():
    # Independent of the single-frame code: Σ_k w_k (M_f[idx_k] p_f), gathered per vertex.
    points, _, indices, weights, xforms = _rig(6, scale=True, dtype=np.float64)
    hom = np.concatenate([points, np.ones(points.shape[:2] + (1,))], -1)
    want = np.einsum("vk,fvki->fvi", weights.astype(np.float64),
                     np.einsum("fvkij,fvj->fvki", xforms[:, indices], hom)[..., :3])
    np.testing.assert_allclose(lbs(points, indices, weights, xforms), want, atol=1e-11)


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_mismatched_frame_counts_are_named(method):
    points, normals, indices, weights, xforms = _rig(7)
    fn = _methods(points, indices, weights)[method]
    with pytest.raises(InputError, match="points: 4 frames, expected 3"):
        fn(points, indices, weights, xforms[:3])
    with pytest.raises(InputError, match="normals: 3 frames, expected 4"):
        fn(points, indices, weights, xforms, normals=normals[:3])
    with pytest.raises(InputError, match="normals"):
        fn(points, indices, weights, xforms, normals=normals[:, :-1])
    with pytest.raises(InputError, match="points"):
        fn(points[:, :-1], indices, weights, xforms)


def test_dqs_with_stretching_joints_leaves_weightless_normals_as_they_are(float_dtype):
    # A weightless vertex's blended stretch is zero (no inverse); DQS keeps it in place, normal too.
    points, normals, indices, weights, xforms = _rig(8, scale=True, dtype=float_dtype)
    got_p, got_n = dqs(points, indices, weights, xforms, normals=normals)
    unit = normals[:, -2:] / np.linalg.norm(normals[:, -2:], axis=-1, keepdims=True)
    np.testing.assert_array_equal(got_p[:, -2:], points[:, -2:])
    np.testing.assert_allclose(got_n[:, -2:], unit, atol=_tolerance(float_dtype))

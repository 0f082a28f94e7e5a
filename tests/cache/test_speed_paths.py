"""The codec's fast paths against their definitions: the encoder's sampled temporal residuals,
and the fused rigid-motion kernel on the cases it treats specially (degenerate keyframe
triangles, vertices left without a usable triangle in the middle of a level, one triangle per
vertex, mixed temporal orders), bit for bit against the slow reference decoder."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from animkit import cache
from animkit.cache import predict, reference

from .helpers import grid_mesh, wave


def temporal_by_definition(x, k, t):
    """Residual source of frame t >= 1 (data_formats/akc.md §Temporal orders): x_t, x_t - x_(t-1),
    or x_t - 2 x_(t-1) + x_(t-2) (x_1 - x_0 for the first motion frame)."""
    if k == 0:
        return x[:, t]
    if k == 1 or t == 1:
        return x[:, t] - x[:, t - 1]
    return x[:, t] - 2 * x[:, t - 1] + x[:, t - 2]


@given(frames=st.integers(2, 12), orders=st.tuples(*[st.sampled_from(predict.TEMPORAL_ORDERS)] * 3),
       seed=st.integers(0, 2**32 - 1))
def test_sampled_temporal_residuals_follow_the_order_definitions(frames, orders, seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 1 << 16, size=(5, frames, 3))
    picks = np.flatnonzero(rng.random(frames - 1) < 0.5)  # motion indices, frame = pick + 1
    got = predict.temporal_forward(x, orders, picks)
    expected = np.zeros((5, picks.size, 3), dtype=np.int64)
    for j, pick in enumerate(picks):
        for axis, k in enumerate(orders):
            expected[:, j, axis] = temporal_by_definition(x, k, pick + 1)[:, axis]
    np.testing.assert_array_equal(got, expected)
    # Exact integers: sampling first and computing on all frames then sampling must agree.
    np.testing.assert_array_equal(got, predict.temporal_forward(x, orders)[:, picks])


def collapsed_keyframe_wave(frames):
    """A waving grid whose keyframe squeezes the left half onto a line (its triangles degenerate,
    so those vertices fall back to the neighbours' motion) plus a lone triangle (one
    parallelogram-free component) and an isolated vertex."""
    rest, faces = grid_mesh(7)
    p = wave(rest, frames).astype(np.float64)
    left = rest[:, 0] < 0.5
    p[0, left, 1] = 0.0
    p[0, left, 2] = 0.5
    extra = np.array([[2.0, 0.0, 0.0], [2.5, 0.1, 0.0], [2.0, 0.3, 0.4], [-1.0, -1.0, -1.0]])
    motion = 0.03 * np.arange(frames)[:, None, None] * np.array([1.0, -0.5, 0.25])
    p = np.concatenate([p, extra[None] + motion], axis=1)
    v = rest.shape[0]
    faces = np.concatenate([faces, [[v, v + 1, v + 2]]])
    return p.astype(np.float32), faces


@pytest.mark.parametrize("temporal", ["intra", "previous", "extrapolate", "auto"])
def test_rigid_kernel_matches_the_reference_on_degenerate_and_lonely_vertices(tmp_path, temporal):
    positions, faces = collapsed_keyframe_wave(9)
    path = tmp_path / "rigid.akc"
    cache.encode(path, positions, faces, spatial="rigid", temporal=temporal, keyframe_interval=5)
    with cache.CacheReader(path) as reader:
        motion = [g["motion"] for g in reader.info()["groups"]]
    assert all(m[0].endswith("+rigid") for m in motion if m)
    np.testing.assert_array_equal(cache.decode(path), reference.decode(path))


def test_rigid_fallback_rows_are_the_keyframe_plus_mean_neighbour_motion():
    # A fan around vertex 0 whose keyframe is flat on a line: no usable triangle anywhere, so
    # every vertex after the seed is predicted by the spec's fallback, which is exact for a
    # translation of the whole mesh (every neighbour moved by the same integer vector).
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    key = np.array([[10, 10, 10], [11, 10, 10], [12, 10, 10], [13, 10, 10], [14, 10, 10]])
    tables = predict.SpatialTables(cache.traversal.build(faces, 5))
    t = tables.t
    rigid = predict.RigidMotion(tables, key[t.order])
    assert not rigid.valid.any()
    shift = np.array([3, -2, 5])
    x = np.stack([key, key + shift], axis=1)[t.order]
    pred = rigid.predict_all(x)
    later = np.arange(1, 5)  # ranks with earlier neighbours
    np.testing.assert_array_equal(pred[later, 1], x[later, 1])
    np.testing.assert_array_equal(pred[0], np.repeat(x[0, :1], 2, axis=0))  # the seed keeps X0

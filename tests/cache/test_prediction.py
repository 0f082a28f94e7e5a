"""Predictor math: what each predictor must get exactly right, and the traversal's invariants."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from animkit.cache import entropy, predict, traversal

from .helpers import grid_mesh


def tables_for(n):
    rest, faces = grid_mesh(n)
    return rest, faces, predict.SpatialTables(traversal.build(faces, rest.shape[0]))


def test_parallelogram_predicts_integer_affine_fields_exactly():
    # On a regular grid every parallelogram a + b - c reproduces an affine function exactly, and
    # the mean of exact predictions is exact: every vertex with a parallelogram has residual 0.
    rest, faces, tables = tables_for(9)
    ij = np.rint(rest[:, [0, 2]] * 8).astype(np.int64)
    field = ij @ np.array([[3, -7, 11], [5, 2, -4]]) + np.array([100, 200, 300])
    z = field[tables.t.order][:, None, :]
    r = tables.residuals(z, (predict.SPATIAL_PARALLELOGRAM,) * 3)[:, 0]
    has = tables.has_parallelogram
    assert has.mean() > 0.9
    assert (r[has] == 0).all()


def test_parallelogram_of_motion_is_exact_for_affine_motion():
    rest, faces, tables = tables_for(7)
    ij = np.rint(rest[:, [0, 2]] * 6).astype(np.int64)
    frames = np.stack([ij @ np.array([[1 + t, 2, 0], [0, 3, -t]]) + 5 * t for t in range(5)])  # (F, V, 3)
    x = frames[:, tables.t.order].transpose(1, 0, 2)
    y = predict.temporal_forward(x, (1, 1, 1))
    r = tables.residuals(y, (predict.SPATIAL_PARALLELOGRAM,) * 3)
    assert (r[tables.has_parallelogram] == 0).all()


def test_extrapolation_is_exact_for_constant_velocity():
    x = (np.arange(6)[None, :, None] * np.array([3, -2, 7]) + 10).repeat(4, axis=0)  # (V, n, 3)
    y = predict.temporal_forward(x, (2, 2, 2))
    assert (y[:, 1:] == 0).all()  # only the first motion is not predicted
    np.testing.assert_array_equal(predict.temporal_inverse(x[:, 0], y, (2, 2, 2)), x[:, 1:])


@given(st.integers(-2**40, 2**40), st.integers(1, 1000))
def test_rounded_mean_is_the_mean_rounded_half_up(total, count):
    from fractions import Fraction
    import math

    assert predict.rounded_mean(total, count) == math.floor(Fraction(total, count) + Fraction(1, 2))


@given(st.lists(st.integers(-2**31, 2**31 - 1), min_size=1, max_size=50))
def test_zigzag_and_planes_round_trip(values):
    r = np.array(values, dtype=np.int64)[:, None]
    data, planes = entropy.to_planes(r)
    np.testing.assert_array_equal(entropy.from_planes(data, planes, r.shape), r)
    assert (entropy.zigzag(r) >= 0).all()


@given(st.integers(1, 15), st.integers(0, 2**32 - 1))
def test_traversal_predictors_read_only_earlier_levels(vertices, seed):
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, vertices, size=(rng.integers(0, 3 * vertices), 3))
    t = traversal.build(faces, vertices)
    assert sorted(t.order.tolist()) == list(range(vertices))
    level_of_rank = np.repeat(np.arange(t.level_count), np.diff(t.level_starts))
    for rank, other in [(t.nbr_rank, t.nbr_other), (t.par_rank, t.par_a), (t.par_rank, t.par_b), (t.par_rank, t.par_c)]:
        assert (level_of_rank[other] < level_of_rank[rank]).all()


def test_wavefront_gives_parallelograms_to_almost_every_horse_vertex(shared_data):
    from ..conftest import shared_file

    faces = np.load(shared_file("caches", "horse_gallop.npz"))["faces"]
    t = predict.SpatialTables(traversal.build(faces, int(faces.max()) + 1))
    # The design claim of akc.md §Traversal (a breadth-first order gives about two thirds).
    assert t.has_parallelogram.mean() > 0.99


def test_rigid_mode_carries_a_rotating_mesh_to_rounding_error():
    # A curved sheet turned by up to 90 degrees: the parallelogram of the motion leaves
    # (R - I) times the local curvature, the rigid predictor only the rounding of the grid.
    rest, faces, tables = tables_for(9)
    sheet = rest * 4000.0
    sheet[:, 1] = 0.0004 * ((sheet[:, 0] - 2000) ** 2 + (sheet[:, 2] - 2000) ** 2)
    frames = []
    for angle in np.linspace(0, np.pi / 2, 6):
        c, s = np.cos(angle), np.sin(angle)
        rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        frames.append(np.rint(sheet @ rot.T + [30000, 30000, 30000]))
    x = np.stack(frames).astype(np.int64)[:, tables.t.order].transpose(1, 0, 2)
    err = x - predict.RigidMotion(tables, x[:, 0]).predict_all(x)
    par = tables.residuals(predict.temporal_forward(x, (1, 1, 1)), (predict.SPATIAL_PARALLELOGRAM,) * 3)
    has = tables.has_parallelogram
    # Each frame's grid rounding (±0.5 per coordinate at a, b, c and v) moves a carried point by
    # a few units at most for triangles of ~500 units whose coefficients stay below ~2.
    assert np.abs(err[has]).max() <= 4
    assert np.abs(par[has]).max() > 20 * np.abs(err[has]).max()


@given(st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_incremental_levels_equal_the_rule_as_specified(vertices, seed):
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, vertices, size=(rng.integers(0, 3 * vertices + 1), 3))
    src, dst = traversal.edges(faces, vertices)
    quads = traversal.parallelograms(faces)
    np.testing.assert_array_equal(traversal.levels(vertices, src, dst, quads),
                                  traversal._levels_by_definition(vertices, src, dst, quads))


def test_encoder_codes_frames_of_independent_noise_intra():
    # Every frame is a constant plus fresh noise: coded on its own (with any spatial mode) a
    # value carries one frame's noise, as a difference to the previous frame the sum of two
    # (half a bit more), and the extrapolation three. So the encoder, which skips intra
    # candidates only when the keyframe shows they cannot win, must choose intra on every axis.
    from animkit.cache import codec

    rest, faces, tables = tables_for(20)
    rng = np.random.default_rng(7)
    frames = np.array([5000, 7000, 9000]) + np.rint(rng.normal(0, 30, (9,) + rest.shape)).astype(np.int64)
    x = np.ascontiguousarray(frames[:, tables.t.order].transpose(1, 0, 2))
    assert codec.choose_predictors(x, tables).orders == (0, 0, 0)

"""Round trips: decoded == the encoder's reconstruction (bit for bit, also by the slow reference
decoder written from the spec) and |decoded - input| <= the stored error bound."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import animkit.cache as cache
from animkit.cache import reference

from .helpers import expected_reconstruction, grid_mesh, submesh, wave


def check_round_trip(path, positions, faces, **options):
    cache.encode(path, positions, faces, **options)
    decoded = cache.decode(path)
    assert decoded.dtype == np.float32 and decoded.shape == np.shape(positions)
    np.testing.assert_array_equal(decoded, expected_reconstruction(path, positions))
    np.testing.assert_array_equal(reference.decode(path), decoded)
    with cache.CacheReader(path) as reader:
        bound = reader.error_bound
        # The bound is half a grid step plus float32 output rounding (akc.md §Quantization).
        assert bound <= reader.header.step / 2 + 1e-6 * max(1.0, np.abs(positions).max())
    err = np.abs(decoded.astype(np.float64) - np.asarray(positions, dtype=np.float64)).max()
    assert err <= bound
    return decoded


def test_one_vertex_one_frame_decodes_exactly(tmp_path):
    p = np.float32([[[1.5, -2.0, 3.25]]])
    out = check_round_trip(tmp_path / "a.akc", p, np.zeros((0, 3), np.int32))
    np.testing.assert_array_equal(out, p)  # a zero-extent box is represented exactly by lo


def test_one_frame_mesh(tmp_path):
    rest, faces = grid_mesh(5)
    check_round_trip(tmp_path / "a.akc", wave(rest, 1), faces)


def test_triangle_soup_every_triangle_its_own_component(tmp_path):
    rng = np.random.default_rng(1)
    p = rng.normal(size=(6, 30, 3)).astype(np.float32)
    faces = np.arange(30).reshape(10, 3)
    check_round_trip(tmp_path / "a.akc", p, faces, keyframe_interval=4)


def test_non_manifold_fan_and_isolated_vertex(tmp_path):
    fan = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5], [0, 1, 6], [2, 2, 3]])
    rng = np.random.default_rng(2)
    p = (rng.normal(size=(1, 8, 3)) + 0.01 * np.arange(7)[:, None, None]).astype(np.float32)
    check_round_trip(tmp_path / "a.akc", p, fan, keyframe_interval=3)


def test_constant_sequence_residuals_vanish(tmp_path):
    rest, faces = grid_mesh(8)
    p = np.repeat(wave(rest, 1), 20, axis=0)
    check_round_trip(tmp_path / "a.akc", p, faces)
    one = tmp_path / "one.akc"
    cache.encode(one, p[:1], faces)
    # 19 repeated frames cost only their (all-zero) motion planes: far less than one frame.
    assert (tmp_path / "a.akc").stat().st_size < one.stat().st_size + 200


def test_huge_span_with_tiny_motion(tmp_path, float_dtype):
    rest, faces = grid_mesh(6)
    p = (rest * 1e6)[None] + 1e-3 * np.arange(5)[:, None, None] * rest[None, :, :1]
    p = p.astype(float_dtype)
    out = check_round_trip(tmp_path / "a.akc", p, faces)
    # 16 bits over 1e6 units: a step of 15.3, so the motion is below the grid and the error is
    # at most half a step plus float32 rounding at 1e6 (ulp 0.0625).
    assert np.abs(out - p).max() <= 1e6 / 65535 / 2 + 0.0625


@pytest.mark.parametrize("spatial", ["none", "average", "parallelogram"])
@pytest.mark.parametrize("temporal", ["intra", "previous", "extrapolate"])
@pytest.mark.parametrize("interval", [1, 3, 0])
def test_every_forced_predictor_round_trips(tmp_path, spatial, temporal, interval):
    rest, faces = grid_mesh(5)
    check_round_trip(tmp_path / "a.akc", wave(rest, 7), faces, keyframe_interval=interval,
                     spatial=spatial, temporal=temporal, bits=12)


@pytest.mark.parametrize("bits", [1, 2, 7, 11, 16])
def test_bits_set_the_error_bound(tmp_path, bits, float_dtype):
    rest, faces = grid_mesh(5)
    p = wave(rest, 4, float_dtype)
    check_round_trip(tmp_path / "a.akc", p, faces, bits=bits)
    extent = float((p.reshape(-1, 3).max(0) - p.reshape(-1, 3).min(0)).max())
    with cache.CacheReader(tmp_path / "a.akc") as reader:
        assert reader.header.step == pytest.approx(extent / (2**bits - 1), rel=1e-12)


def test_max_error_picks_the_fewest_bits_that_meet_it(tmp_path):
    rest, faces = grid_mesh(5)
    p = wave(rest, 3)
    stats = cache.encode(tmp_path / "a.akc", p, faces, max_error=1e-3)
    assert stats.error_bound <= 1e-3
    extent = float((p.reshape(-1, 3).max(0) - p.reshape(-1, 3).min(0)).max())
    # One bit fewer would give half a step of extent / (2**(b-1) - 1) / 2 > 1e-3.
    assert extent / (2 ** (stats.bits - 1) - 1) / 2 > 1e-3


@settings(max_examples=25)
@given(st.integers(1, 12), st.integers(1, 6), st.integers(0, 4), st.integers(3, 16), st.integers(0, 2**32 - 1))
def test_random_meshes_match_the_reference_decoder(tmp_path_factory, vertices, frames, interval, bits, seed):
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, vertices, size=(rng.integers(0, 2 * vertices + 1), 3))
    walk = np.cumsum(rng.normal(scale=0.1, size=(frames, vertices, 3)), axis=0)
    p = (rng.normal(size=(1, vertices, 3)) + walk).astype(np.float32)
    check_round_trip(tmp_path_factory.mktemp("h") / "a.akc", p, faces, keyframe_interval=interval, bits=bits)


def test_horse_round_trip_and_reference_on_a_submesh(tmp_path, shared_data):
    from ..conftest import shared_file

    data = np.load(shared_file("caches", "horse_gallop.npz"))
    p, faces = data["positions"][::5], data["faces"]  # every 5th frame keeps the test short
    path = tmp_path / "h.akc"
    cache.encode(path, p, faces, keyframe_interval=4)
    decoded = cache.decode(path)
    np.testing.assert_array_equal(decoded, expected_reconstruction(path, p))
    with cache.CacheReader(path) as reader:
        assert np.abs(decoded - p).max() <= reader.error_bound
    # The pure-Python reference is slow: check it on the first 1200 triangles.
    sp, sf = submesh(p[:4], faces, 1200)
    check_round_trip(tmp_path / "s.akc", sp, sf, keyframe_interval=3)


def test_samba_round_trip(tmp_path, shared_data):
    from ..conftest import shared_file

    data = np.load(shared_file("caches", "samba.npz"))
    p, faces = data["positions"][::25], data["faces"]
    path = tmp_path / "s.akc"
    cache.encode(path, p, faces, keyframe_interval=3, level=3)
    decoded = cache.decode(path)
    np.testing.assert_array_equal(decoded, expected_reconstruction(path, p))
    with cache.CacheReader(path) as reader:
        assert np.abs(decoded - p).max() <= reader.error_bound


@pytest.mark.parametrize("temporal", ["previous", "extrapolate"])
def test_rigid_mode_on_box_sized_triangles_matches_the_reference(tmp_path, temporal):
    # Triangles as large as the 16-bit grid: |e1 x e2|^2 exceeds 2^63, so the rigid predictor
    # must compute in binary64 as the spec says (integers would overflow and disagree).
    rng = np.random.default_rng(7)
    rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.3], [0.5, 0.5, 1.0]])
    faces = np.array([[0, 1, 2], [2, 1, 3], [0, 2, 4], [2, 3, 4], [3, 1, 4], [1, 0, 4]])
    p = (rest[None] + 0.05 * rng.normal(size=(6, 5, 3))).astype(np.float32)
    check_round_trip(tmp_path / "a.akc", p, faces, spatial="rigid", temporal=temporal, keyframe_interval=0)

"""The compiled codec kernels (animkit/native/_codec.c) against their NumPy twins, which stay the
reference: equal traversals, bit-equal decoded frames, byte-equal files, the same answer on
corrupt residuals, and forged predictor lists refused before anything is read out of bounds."""

import contextlib
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from animkit import cache
from animkit.cache import codec, container, entropy, predict, quantize, traversal
from animkit.errors import AnimkitError

from ..conftest import shared_file
from .helpers import expected_reconstruction, grid_mesh, wave
from .test_speed_paths import collapsed_keyframe_wave

pytestmark = pytest.mark.skipif(predict._native is None,
                                reason="animkit.native._codec not built (no compiler) or ANIMKIT_NO_NATIVE=1")

MODULES = (traversal, predict, codec, entropy, quantize)


@contextlib.contextmanager
def numpy_path():
    """Inside ``with numpy_path():`` every codec module runs its NumPy path."""
    saved = [module._native for module in MODULES]
    for module in MODULES:
        module._native = None
    try:
        yield
    finally:
        for module, kernel in zip(MODULES, saved):
            module._native = kernel


def encode_both(tmp_path, positions, faces, **options):
    """The same input encoded by the compiled and the NumPy encoder: (path, bytes) of each."""
    native_path, numpy_file = tmp_path / "native.akc", tmp_path / "numpy.akc"
    cache.encode(native_path, positions, faces, **options)
    with numpy_path():
        cache.encode(numpy_file, positions, faces, **options)
    return native_path, numpy_file


def decode_both(path):
    native = cache.decode(path)
    with numpy_path():
        return native, cache.decode(path)


def test_compiled_codec_matches_numpy_on_the_real_horse(tmp_path):
    # The real mesh and its first 12 frames (two groups): the traversal, rigid, parallelogram and
    # temporal kernels on real motion (the encoder picks rigid motion here).
    d = np.load(shared_file("caches", "horse_gallop.npz"))
    positions, faces = d["positions"][:12], d["faces"]
    native_file, numpy_file = encode_both(tmp_path, positions, faces, keyframe_interval=8)
    assert native_file.read_bytes() == numpy_file.read_bytes()
    native, reference = decode_both(native_file)
    np.testing.assert_array_equal(native, reference)
    with cache.CacheReader(native_file) as reader:
        assert any(m and m[0].endswith("+rigid") for m in (g["motion"] for g in reader.info()["groups"]))


PREDICTORS = [(t, s) for t in ("intra", "previous", "extrapolate") for s in ("none", "average", "parallelogram", "rigid")]


@pytest.mark.parametrize("temporal, spatial", PREDICTORS + [("auto", "auto")])
def test_compiled_codec_matches_numpy_for_every_predictor(tmp_path, temporal, spatial):
    # A waving grid with a collapsed keyframe half (rigid fallback rows), a lone triangle and an
    # isolated vertex, in groups of 5 and a short last group.
    positions, faces = collapsed_keyframe_wave(12)
    native_file, numpy_file = encode_both(tmp_path, positions, faces, keyframe_interval=5,
                                          temporal=temporal, spatial=spatial)
    assert native_file.read_bytes() == numpy_file.read_bytes()
    native, reference = decode_both(native_file)
    np.testing.assert_array_equal(native, reference)


@pytest.mark.parametrize("case", ["one vertex", "one frame", "soup", "constant", "uvs and normals"])
def test_compiled_codec_matches_numpy_on_edge_cases(tmp_path, case):
    rest, faces = grid_mesh(5)
    positions, options = wave(rest, 6), {}
    if case == "one vertex":
        positions, faces = positions[:, :1], np.zeros((0, 3), dtype=np.int64)
    elif case == "one frame":
        positions = positions[:1]
    elif case == "soup":  # every triangle its own component: no parallelogram anywhere
        positions = positions[:, faces.reshape(-1)]
        faces = np.arange(faces.size).reshape(-1, 3)
    elif case == "constant":
        positions = np.repeat(positions[:1], 6, axis=0)
    else:
        normals = np.stack([np.cross(np.roll(p, 1, 0) - p, np.roll(p, 2, 0) - p) + [0, 0, 1e-3] for p in positions])
        options = dict(normals=normals / np.linalg.norm(normals, axis=-1, keepdims=True), uvs=rest[:, [0, 2]])
    native_file, numpy_file = encode_both(tmp_path, positions, faces, keyframe_interval=4, **options)
    assert native_file.read_bytes() == numpy_file.read_bytes()
    native, reference = decode_both(native_file)
    np.testing.assert_array_equal(native, reference)


def group_payload(path):
    with cache.CacheReader(path) as reader:
        offset, first, count = reader._layout.groups[0]
        payload, _ = container.read_chunk(reader._handle, offset, reader._file_size, b"GRUP")
        return payload, reader.header, reader._tables, first, count


def decode_or_error(payload, header, tables, first, count, threads=1):
    try:
        return codec.decode_group(payload, header, tables, first, count, threads=threads).positions()
    except AnimkitError as exc:
        return type(exc)


@pytest.mark.parametrize("key", [(0, 0, 0), (1, 1, 1), (2, 2, 2), (0, 1, 2)])
def test_compiled_rigid_keyframe_matches_numpy_for_every_keyframe_mode(tmp_path, monkeypatch, key):
    # The encoder keeps the cheapest keyframe mode; here it is made to keep ``key`` with rigid
    # motion, and both decoders must return the same frames (those the encoder quantized).
    chosen = codec.choose_predictors
    monkeypatch.setattr(codec, "choose_predictors",
                        lambda *args, **options: dataclasses.replace(chosen(*args, **options), key=key))
    positions, faces = collapsed_keyframe_wave(6)
    path = tmp_path / "k.akc"
    cache.encode(path, positions, faces, keyframe_interval=6, spatial="rigid", temporal="previous")
    payload, header, tables, first, count = group_payload(path)
    assert tuple(payload[8:11]) == key and set(payload[11:14]) == {0x13}  # previous + rigid
    native = codec.decode_group(payload, header, tables, first, count).positions()
    with numpy_path():
        reference = codec.decode_group(payload, header, tables, first, count).positions()
    np.testing.assert_array_equal(native, reference)
    np.testing.assert_array_equal(native, expected_reconstruction(path, positions))
    # The motion sums parse_group takes ahead are those the kernel computes when not given.
    parsed = codec.parse_group(payload, header, first, count)
    alone = np.empty_like(native)
    predict._native.decode_group(parsed.raw, parsed.planes, count, key, parsed.choice.orders, (3, 3, 3),
                                 header.bits, tables.lists, tables.order, np.array(header.lo), header.step, alone, 2)
    np.testing.assert_array_equal(alone, native)


@pytest.mark.parametrize("spatial", ["parallelogram", "rigid"])
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_compiled_decoder_answers_corrupt_residuals_as_numpy_does(tmp_path_factory, spatial, seed):
    # Forged residual bytes behind a valid stream header (as a file with recomputed CRCs would
    # carry): both decoders must agree, value for value or by raising FormatError, since the
    # compiled one does NumPy's wrapping int64 arithmetic.
    positions, faces = collapsed_keyframe_wave(6)
    path = tmp_path_factory.mktemp("corrupt") / "c.akc"
    cache.encode(path, positions, faces, keyframe_interval=6, spatial=spatial, temporal="extrapolate")
    payload, header, tables, first, count = group_payload(path)
    rng = np.random.default_rng(seed)
    stream_at = codec.GROUP_HEAD.size + codec.STREAM_LEN.size
    planes = payload[14]
    raw = bytearray(entropy.decompress(payload[stream_at:], 3 * planes * count * header.vertex_count, "test"))
    hits = rng.integers(0, len(raw), size=rng.integers(1, 12))
    for at in hits:
        raw[at] = int(rng.integers(0, 256))
    stream = entropy.compress(bytes(raw), 3)
    forged = payload[:codec.GROUP_HEAD.size] + codec.STREAM_LEN.pack(len(stream)) + stream
    native = decode_or_error(forged, header, tables, first, count)
    threaded = decode_or_error(forged, header, tables, first, count, threads=2)
    if isinstance(native, type):
        assert threaded is native
    else:
        np.testing.assert_array_equal(threaded, native)
    with numpy_path():
        reference = decode_or_error(forged, header, tables, first, count)
    if isinstance(native, type):
        assert native is reference
    else:
        np.testing.assert_array_equal(native, reference)


def lists_of(tables):
    return tuple(np.array(a, copy=True) for a in tables.lists)


def test_spatial_kernel_refuses_forged_predictor_lists():
    rest, faces = grid_mesh(4)
    tables = predict.SpatialTables(traversal.build(faces, rest.shape[0]))
    z = np.zeros((rest.shape[0], 2, 3), dtype=np.int64)
    out = np.empty_like(z)
    run = lambda lists: predict._native.spatial(z, out, lists, 2, 3, (2, 2, 2), (2, 2, 2), False)  # noqa: E731
    run(tables.lists)
    forged = []
    later = lists_of(tables)  # a parallelogram corner naming its own rank (not an earlier one)
    r = int(np.flatnonzero(np.diff(later[2]) > 0)[0])
    later[3][later[2][r]] = r
    forged.append(later)
    beyond = lists_of(tables)  # a neighbour index past the end
    beyond[1][-1] = rest.shape[0] + 5
    forged.append(beyond)
    backwards = lists_of(tables)  # offsets that run backwards
    backwards[0][3], backwards[0][4] = backwards[0][4], backwards[0][3] - 1
    forged.append(backwards)
    short = lists_of(tables)  # an offset table of the wrong length
    forged.append((short[0][:-1],) + short[1:])
    for lists in forged:
        with pytest.raises(ValueError, match="predictor lists"):
            run(lists)


def test_group_kernel_refuses_a_stream_of_the_wrong_size():
    rest, faces = grid_mesh(4)
    tables = predict.SpatialTables(traversal.build(faces, rest.shape[0]))
    v, n = rest.shape[0], 3
    out = np.empty((n, v, 3), dtype=np.float32)
    args = (1, n, (2, 2, 2), (1, 1, 1), (2, 2, 2), 16, tables.lists, tables.order, np.zeros(3), 1.0, out)
    assert predict._native.decode_group(bytes(3 * n * v), *args) == 0
    with pytest.raises(ValueError, match="3\\*planes\\*n\\*V"):
        predict._native.decode_group(bytes(3 * n * v - 1), *args)


@given(st.lists(st.integers(-2**31, 2**31 - 1), min_size=1, max_size=300), st.integers(1, 3))
def test_compiled_cost_model_and_planes_equal_numpy(values, axes):
    r = np.array(values, dtype=np.int64)[: len(values) // axes * axes].reshape(-1, axes)
    if r.size == 0:
        return
    native_bits, native_planes = entropy.estimated_bits(r), entropy.to_planes(r)
    with numpy_path():
        np.testing.assert_array_equal(native_bits, entropy.estimated_bits(r))  # same bits, not approximately
        assert native_planes == entropy.to_planes(r)


@given(frames=st.integers(2, 9), orders=st.tuples(*[st.sampled_from(predict.TEMPORAL_ORDERS)] * 3),
       seed=st.integers(0, 2**32 - 1))
def test_compiled_temporal_residuals_equal_numpy(frames, orders, seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(-2**20, 2**20, size=(7, frames, 3))
    picks = np.flatnonzero(rng.random(frames - 1) < 0.6)
    got = [predict.temporal_forward(x, orders, p) for p in (picks, None)]
    with numpy_path():
        for g, p in zip(got, (picks, None)):
            np.testing.assert_array_equal(g, predict.temporal_forward(x, orders, p))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compiled_quantizer_equals_numpy_and_names_bad_values_the_same_way(dtype):
    rng = np.random.default_rng(5)
    p = (rng.random((4, 50, 3)) * 7 - 3).astype(dtype)
    grid = quantize.grid_for(p.reshape(-1, 3).min(0), p.reshape(-1, 3).max(0), 11)
    native = quantize.quantize(p, grid)
    bad = p.copy()
    bad[2, 17, 1] = np.nan
    with numpy_path():
        np.testing.assert_array_equal(native, quantize.quantize(p, grid))
        with pytest.raises(AnimkitError) as reference:
            quantize.quantize(bad, grid, first_frame=10)
    with pytest.raises(AnimkitError) as compiled:
        quantize.quantize(bad, grid, first_frame=10)
    assert str(compiled.value) == str(reference.value)
    assert "frame 12, vertex 17" in str(compiled.value)


def test_compiled_rigid_errors_hand_values_beyond_binary64_to_the_reference():
    # Grid indices never exceed 2^16, but the encoder's function accepts any int64: past 2^53,
    # where binary64 stops being exact, it must give the NumPy reference's answer.
    positions, faces = collapsed_keyframe_wave(4)
    tables = predict.SpatialTables(traversal.build(faces, positions.shape[1]))
    x = codec.rank_major(np.rint(positions * 1000).astype(np.int64) + 2**60, tables)
    with numpy_path():
        expected = predict.rigid_errors(tables, x)
    np.testing.assert_array_equal(predict.rigid_errors(tables, x), expected)

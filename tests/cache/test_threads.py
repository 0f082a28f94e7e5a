"""Threads in the codec: a group's frames split between decoder threads give exactly the frames
of one thread, of the NumPy path and of the slow reference decoder (and the grid reconstruction
of the input the spec prescribes), whatever the thread count, group length or predictor; threaded
encoding writes the same bytes as serial encoding."""

import contextlib

import numpy as np
import pytest

from animkit import cache
from animkit.cache import codec, entropy, predict, quantize, reference, traversal
from animkit.errors import FormatError, InputError

from ..conftest import shared_file
from .helpers import expected_reconstruction, submesh
from .test_codec_native import decode_or_error, group_payload, numpy_path
from .test_speed_paths import collapsed_keyframe_wave

compiled = pytest.mark.skipif(predict._native is None,
                              reason="animkit.native._codec not built (no compiler) or ANIMKIT_NO_NATIVE=1")

#: more threads than frames (64) included: the kernel gives each thread at least one frame
THREADS = (2, 3, 64)


@pytest.fixture(autouse=True)
def threads_on_small_groups(monkeypatch):
    # The test meshes are small: make the codec use the threads it is given on them too.
    monkeypatch.setattr(predict, "MIN_THREADED_VERTEX_FRAMES", 0)


def test_small_groups_are_coded_on_one_thread(monkeypatch):
    monkeypatch.setattr(predict, "MIN_THREADED_VERTEX_FRAMES", 100)
    assert predict.kernel_threads(4, 99) == 1 and predict.kernel_threads(4, 100) == 4


def test_a_huge_thread_count_is_capped_not_an_overflow(tmp_path):
    positions, faces = collapsed_keyframe_wave(5)
    path = tmp_path / "w.akc"
    cache.encode(path, positions, faces, keyframe_interval=0, threads=10**12)
    np.testing.assert_array_equal(cache.decode(path, threads=10**12), expected_reconstruction(path, positions))


def decoded_every_way(path):
    """The frames of ``path`` by one thread, asserted equal to every other thread count and to
    the NumPy path."""
    serial = cache.decode(path, threads=1)
    for threads in THREADS:
        np.testing.assert_array_equal(cache.decode(path, threads=threads), serial, err_msg=f"threads={threads}")
        with cache.CacheReader(path, threads=threads) as reader:
            np.testing.assert_array_equal(np.stack(list(reader)), serial, err_msg=f"streamed, threads={threads}")
    with numpy_path():
        np.testing.assert_array_equal(cache.decode(path), serial, err_msg="NumPy path")
    return serial


@compiled
@pytest.mark.parametrize("frames", [1, 2, 3, 7])
@pytest.mark.parametrize("temporal, spatial", [
    ("previous", "rigid"), ("extrapolate", "rigid"), ("intra", "rigid"),
    ("previous", "parallelogram"), ("extrapolate", "average"), ("auto", "auto")])
def test_threaded_decode_equals_serial_numpy_and_reference_on_short_groups(tmp_path, frames, temporal, spatial):
    # One group of 1, 2, 3 or 7 frames (threads > frames - 1 for all but the longest), with
    # degenerate keyframe triangles (rigid fallback rows), a lone triangle and an isolated vertex.
    positions, faces = collapsed_keyframe_wave(frames)
    path = tmp_path / "wave.akc"
    cache.encode(path, positions, faces, keyframe_interval=0, temporal=temporal, spatial=spatial)
    decoded = decoded_every_way(path)
    np.testing.assert_array_equal(reference.decode(path), decoded)
    np.testing.assert_array_equal(decoded, expected_reconstruction(path, positions))


@compiled
@pytest.mark.parametrize("name, frames", [("horse_gallop.npz", 24), ("samba.npz", 12)])
def test_threaded_decode_equals_serial_and_numpy_on_real_caches(tmp_path, name, frames):
    # The benchmark's settings (16 bits, groups of 32: here one group) on the real meshes; the
    # encoder picks rigid motion on both.
    d = np.load(shared_file("caches", name))
    positions = d["positions"][:frames]
    path = tmp_path / "real.akc"
    cache.encode(path, positions, d["faces"], bits=16)
    decoded = decoded_every_way(path)
    np.testing.assert_array_equal(decoded, expected_reconstruction(path, positions))


@compiled
def test_threaded_decode_equals_the_reference_on_a_real_submesh(tmp_path):
    # The pure-Python reference is slow: the first 1500 triangles of the horse, 9 frames in
    # groups of 5 and 4.
    d = np.load(shared_file("caches", "horse_gallop.npz"))
    positions, faces = submesh(d["positions"][:9], d["faces"], 1500)
    path = tmp_path / "sub.akc"
    cache.encode(path, positions, faces, keyframe_interval=5)
    np.testing.assert_array_equal(reference.decode(path), decoded_every_way(path))


@compiled
@pytest.mark.parametrize("motion_frame", [0, -1])
def test_threaded_decoder_rejects_corrupt_residuals_as_the_serial_one_does(tmp_path, motion_frame):
    # The x residual of the first or last motion frame of every rank forged to +(2^(8P-1) - 1)
    # >= 32767 grid steps (P >= 2 planes: the seeds' keyframe residuals need them on a 16-bit
    # grid), so the vertices past the middle of the box leave 0..65535 in that frame (previous
    # frame order: and the ones after it, for the first). The last frame is met by the last
    # thread only; the first by the thread that takes the ranks' anchors, which the others wait
    # for (they must stop, not wait for ever). Every thread count must raise FormatError as the
    # serial decoder and the NumPy path do.
    positions, faces = collapsed_keyframe_wave(9)
    path = tmp_path / "c.akc"
    cache.encode(path, positions, faces, keyframe_interval=0, spatial="rigid", temporal="previous", bits=16)
    payload, header, tables, first, n = group_payload(path)
    stream_at = codec.GROUP_HEAD.size + codec.STREAM_LEN.size
    planes, v = payload[14], header.vertex_count
    assert planes >= 2
    raw = bytearray(entropy.decompress(payload[stream_at:], 3 * planes * n * v, "test"))
    for rank in range(v):
        at = v + rank * (n - 1) + (n - 1 + motion_frame) % (n - 1)  # axis x, after the keyframe, vertex-major
        for plane in range(planes):
            raw[plane * n * v + at] = 0xFE if plane == 0 else 0xFF
    stream = entropy.compress(bytes(raw), 3)
    forged = payload[:codec.GROUP_HEAD.size] + codec.STREAM_LEN.pack(len(stream)) + stream
    assert decode_or_error(forged, header, tables, first, n, threads=1) is FormatError
    with numpy_path():
        assert decode_or_error(forged, header, tables, first, n) is FormatError
    for threads in THREADS:
        assert decode_or_error(forged, header, tables, first, n, threads=threads) is FormatError


@compiled
@pytest.mark.parametrize("frames", [1, 2, 5])
def test_threaded_rigid_errors_equal_the_reference_predictor(frames):
    positions, faces = collapsed_keyframe_wave(frames)
    grid = quantize.grid_for(positions.reshape(-1, 3).min(0), positions.reshape(-1, 3).max(0), 16)
    tables = predict.SpatialTables(traversal.build(faces, positions.shape[1]))
    x = np.ascontiguousarray(quantize.quantize(positions, grid).transpose(1, 0, 2)[tables.t.order])
    expected = x - predict.RigidMotion(tables, x[:, 0]).predict_all(x)
    for threads in (1,) + THREADS:
        np.testing.assert_array_equal(predict.rigid_errors(tables, x, threads=threads), expected)


@pytest.mark.parametrize("path", ["compiled", "numpy"])
@pytest.mark.parametrize("interval", [0, 4])
def test_threaded_encoding_writes_the_serial_bytes(tmp_path, path, interval):
    # One group (interval 0: scoring and the normals stream in threads) and several (groups in
    # threads too), with normals and UVs, on the compiled and the NumPy path.
    if path == "compiled" and predict._native is None:
        pytest.skip("animkit.native._codec not built")
    positions, faces = collapsed_keyframe_wave(9)
    normals = np.broadcast_to(np.array([0.0, 0.6, 0.8], dtype=np.float32), positions.shape)
    uvs = positions[0, :, :2]
    options = dict(keyframe_interval=interval, normals=normals, uvs=uvs)
    outputs = []
    with numpy_path() if path == "numpy" else contextlib.nullcontext():
        for threads in (1, 2, 3):
            out = tmp_path / f"t{threads}.akc"
            cache.encode(out, positions, faces, threads=threads, **options)
            outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_bad_thread_counts_are_refused_naming_the_argument(tmp_path, threads):
    positions, faces = collapsed_keyframe_wave(2)
    path = tmp_path / "w.akc"
    cache.encode(path, positions, faces, threads=1)
    with pytest.raises(InputError, match="threads"):
        cache.decode(path, threads=threads)
    with pytest.raises(InputError, match="threads"):
        cache.CacheReader(path, threads=threads)
    with pytest.raises(InputError, match="threads"):
        cache.encode(tmp_path / "x.akc", positions, faces, threads=threads)


def test_residual_stream_compression_is_the_same_frame_for_any_thread_count():
    # 1.3 MB, more than two of zstd's 512 KiB jobs: each thread count splits the same jobs
    # differently between its workers, and the frame must not show it.
    rng = np.random.default_rng(4)
    data = np.minimum(rng.geometric(0.08, 1_300_000), 255).astype(np.uint8).tobytes()
    frames = [entropy.compress_residuals(data, codec.DEFAULT_LEVEL, threads) for threads in (1, 2, 3)]
    assert frames[0] == frames[1] == frames[2]
    assert entropy._job_size(len(data)) < len(data)
    assert entropy.decompress(frames[0], len(data), "test") == data


@pytest.mark.parametrize("frames, interval", [(9, 6), (12, 6), (9, 3), (17, 4)])  # 2, 2, 3 and 5 groups
@pytest.mark.parametrize("welded", [False, True])
def test_groups_read_two_at_a_time_equal_the_one_thread_read(tmp_path, frames, interval, welded):
    # A whole read on two threads decodes whole groups in pairs, one per thread, the last one
    # alone when their count is odd: every frame must be the one-thread read's, bit for bit.
    positions, faces = collapsed_keyframe_wave(frames)
    if welded:  # copies of the first triangles' corners as a component of their own: a 3.0 file
        corners = np.unique(faces[:6])
        faces = np.concatenate([faces, np.searchsorted(corners, faces[:6]) + positions.shape[1]])
        positions = np.concatenate([positions, positions[:, corners]], axis=1)
    path = tmp_path / "pairs.akc"
    cache.encode(path, positions, faces, keyframe_interval=interval, spatial="rigid", bits=16)
    with cache.CacheReader(path) as reader:
        assert (reader.header.weld is not None) == welded
    one = cache.decode(path, threads=1)
    np.testing.assert_array_equal(cache.decode(path, threads=2).view(np.uint32), one.view(np.uint32))
    np.testing.assert_array_equal(one, expected_reconstruction(path, positions))

"""Corrupt, truncated and hostile files raise FormatError; bad input raises InputError."""

import struct
import zlib

import numpy as np
import pytest

import animkit.cache as cache
from animkit.errors import FormatError, InputError

from .helpers import bit_flip_editors, grid_mesh, wave


@pytest.fixture(scope="module")
def small_file(tmp_path_factory):
    rest, faces = grid_mesh(4)
    path = tmp_path_factory.mktemp("robust") / "small.akc"
    normals = np.broadcast_to(np.float32([0, 1, 0]), (5, 16, 3))
    cache.encode(path, wave(rest, 5), faces, keyframe_interval=2, bits=10, normals=normals,
                 uvs=rest[:, [0, 2]])
    return path.read_bytes()


def decode_bytes(tmp_path, data):
    path = tmp_path / "x.akc"
    path.write_bytes(data)
    with cache.CacheReader(path) as reader:
        reader.read()
        reader.normals()
        return reader


def test_small_file_decodes(tmp_path, small_file):
    decode_bytes(tmp_path, small_file)


def test_small_file_covers_the_version_2_face_chunk(small_file):
    # The truncation and mutation tests below run over this file: it must hold the 2.0 format's
    # cache-method FACE chunk (first payload byte 0x81 after HEAD), so those tests cover it.
    face_at = 8 + 12 + 84 + 4
    assert struct.unpack_from("<HH", small_file, 20) == (2, 0)
    assert small_file[face_at:face_at + 4] == b"FACE" and small_file[face_at + 12] == 0x81


def test_truncation_at_every_byte_offset_raises_format_error(tmp_path, small_file):
    for cut in range(len(small_file)):
        with pytest.raises(FormatError):
            decode_bytes(tmp_path, small_file[:cut])


def test_random_byte_mutations_raise_format_error(tmp_path, small_file):
    # Any changed byte sits in the signature, a chunk header, a payload, a CRC or the trailer,
    # and each of those is checked, so every mutation must be caught (never a wrong decode).
    rng = np.random.default_rng(1234)
    for _ in range(2000):
        data = bytearray(small_file)
        for at in rng.integers(0, len(data), size=rng.integers(1, 4)):
            data[at] ^= int(rng.integers(1, 256))
        with pytest.raises(FormatError):
            decode_bytes(tmp_path, bytes(data))


def rewrite_chunk(data, tag, edit):
    """Apply ``edit`` to the payload of chunk ``tag`` and fix its CRC: a forged, 'valid' file."""
    at = 8
    while True:
        found, length = struct.unpack_from("<4sQ", data, at)
        if found == tag:
            payload = bytearray(data[at + 12:at + 12 + length])
            edit(payload)
            head = struct.pack("<4sQ", tag, len(payload))
            crc = struct.pack("<I", zlib.crc32(bytes(payload), zlib.crc32(head)))
            return data[:at] + head + bytes(payload) + crc + data[at + 16 + length:]
        at += 16 + length


def test_forged_face_payload_mutations_raise_format_error_or_decode_valid_faces(tmp_path, small_file):
    # With the FACE CRC recomputed (a forger), a mutated payload must still end in FormatError,
    # or decode to some triangle list within 0..V-1 (the file stays self-consistent).
    for mutate in bit_flip_editors(77, 300, 64):
        try:
            reader = decode_bytes(tmp_path, rewrite_chunk(small_file, b"FACE", mutate))
        except FormatError:
            continue
        assert reader.faces.min() >= 0 and reader.faces.max() < 16


def test_forged_face_method_of_version_2_in_a_version_1_file_is_rejected(tmp_path, small_file):
    def version_1(payload):
        payload[0:2] = struct.pack("<H", 1)

    with pytest.raises(FormatError, match="method"):
        decode_bytes(tmp_path, rewrite_chunk(small_file, b"HEAD", version_1))


def test_file_without_groups_is_rejected(tmp_path):
    import io

    from animkit.math.mesh import bounding_box

    rest, faces = grid_mesh(3)
    p = wave(rest, 2)
    buf = io.BytesIO()
    enc = cache.Encoder(buf, faces, p.shape[1], bounding_box(p))
    enc.writer.finish()    # the index of zero groups that Encoder.finish refuses to write
    with pytest.raises(FormatError, match="no group"):
        decode_bytes(tmp_path, buf.getvalue())


def test_forged_huge_vertex_count_is_rejected_before_allocating(tmp_path, small_file):
    def huge(payload):
        payload[4:8] = struct.pack("<I", 2**32 - 1)

    with pytest.raises(FormatError):
        decode_bytes(tmp_path, rewrite_chunk(small_file, b"HEAD", huge))


@pytest.mark.parametrize("field, offset, value", [
    ("step", 68, 1e300),            # finite, but lo + q·step overflows float32: infinite points
    ("step", 68, 0.5),              # finite and harmless-looking, but not the grid of lo, hi, bits
    ("error bound", 76, 1e-9),      # a bound the decoder cannot keep
    ("lo/hi", 44, 1e39),            # hi[0] beyond float32
])
def test_forged_grid_that_does_not_follow_from_the_box_is_rejected(tmp_path, small_file, field, offset, value):
    # step and error_bound are recomputed from lo, hi and bits (akc.md §HEAD); with the CRC fixed,
    # only that check stands between a forger and infinite or out-of-bound output.
    def forge(payload):
        payload[offset:offset + 8] = struct.pack("<d", value)

    with pytest.raises(FormatError, match="HEAD"):
        decode_bytes(tmp_path, rewrite_chunk(small_file, b"HEAD", forge))


@pytest.mark.parametrize("offset, value", [(33, 1e300), (33, 0.25), (17, 1e39)])
def test_forged_uv_grid_that_does_not_follow_from_its_box_is_rejected(tmp_path, small_file, offset, value):
    # UVS_ payload: bits u8, lo[2] f64 at 1, hi[2] f64 at 17, step f64 at 33 (akc.md §UVS_).
    def forge(payload):
        payload[offset:offset + 8] = struct.pack("<d", value)

    with pytest.raises(FormatError, match="UVS_"):
        decode_bytes(tmp_path, rewrite_chunk(small_file, b"UVS_", forge))


def test_forged_bits_outside_range_is_rejected(tmp_path, small_file):
    def bad_bits(payload):
        payload[16] = 40

    with pytest.raises(FormatError, match="bits"):
        decode_bytes(tmp_path, rewrite_chunk(small_file, b"HEAD", bad_bits))


def test_forged_unknown_predictor_is_rejected(tmp_path, small_file):
    def bad_mode(payload):
        payload[8] = 9

    with pytest.raises(FormatError, match="predictor"):
        decode_bytes(tmp_path, rewrite_chunk(small_file, b"GRUP", bad_mode))


def test_not_an_akc_file(tmp_path):
    with pytest.raises(FormatError, match="signature"):
        decode_bytes(tmp_path, b"hello world, this is not a cache file at all")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_names_first_frame_and_vertex(tmp_path, bad):
    rest, faces = grid_mesh(3)
    p = wave(rest, 4)
    p[2, 5, 1] = bad
    p[3, 1, 0] = bad
    with pytest.raises(InputError, match=r"frame 2, vertex 5"):
        cache.encode(tmp_path / "a.akc", p, faces)
    assert not (tmp_path / "a.akc").exists()


@pytest.mark.parametrize("kwargs, match", [
    (dict(bits=0), "bits"), (dict(bits=17), "bits"), (dict(keyframe_interval=-1), "keyframe_interval"),
    (dict(level=0), "level"), (dict(spatial="fancy"), "spatial"), (dict(temporal="x"), "temporal"),
    (dict(max_error=-1.0), "max_error"), (dict(max_error=1e-30), "max_error"),
])
def test_bad_options_raise_input_error(tmp_path, kwargs, match):
    rest, faces = grid_mesh(3)
    with pytest.raises(InputError, match=match):
        cache.encode(tmp_path / "a.akc", wave(rest, 2), faces, **kwargs)


def test_bad_shapes_and_faces_raise_input_error(tmp_path):
    rest, faces = grid_mesh(3)
    with pytest.raises(InputError, match="positions"):
        cache.encode(tmp_path / "a.akc", rest, faces)
    with pytest.raises(InputError, match="faces"):
        cache.encode(tmp_path / "a.akc", wave(rest, 2), faces + 100)
    with pytest.raises(InputError, match="uvs"):
        cache.encode(tmp_path / "a.akc", wave(rest, 2), faces, uvs=np.zeros((3, 2)))


@pytest.mark.parametrize("motion", [(0x13, 0x13, 0x13), (0x22, 0x22, 0x22), (0x01, 0x00, 0x02)])
def test_forged_residuals_with_valid_checksums_raise_format_error(tmp_path, motion):
    # A hostile writer can make every CRC match; huge residuals must still end in FormatError
    # (decoded values leave the grid), without overflow warnings or crashes on the way.
    import io
    import warnings

    from animkit.cache import codec, entropy
    from animkit.math.mesh import bounding_box

    rest, faces = grid_mesh(4)
    p = wave(rest, 6)
    buf = io.BytesIO()
    enc = cache.Encoder(buf, faces, p.shape[1], bounding_box(p), keyframe_interval=0)
    n, v, planes = 6, p.shape[1], 4
    # Keyframe residuals 0 (a valid, all-zero keyframe), motion residuals as large as 4 planes allow.
    section = b"\x00" * v + b"\xff" * (v * (n - 1))
    stream = entropy.compress(section * (3 * planes), 3)
    payload = codec.GROUP_HEAD.pack(0, n, 2, 2, 2, *motion, planes, 0) + codec.STREAM_LEN.pack(len(stream)) + stream
    enc.writer.add_group(payload, 0, n)
    enc.writer.finish()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FormatError):
            decode_bytes(tmp_path, buf.getvalue())

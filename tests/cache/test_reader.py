"""CacheReader: seeking decodes one group, streaming holds one group, metadata without decoding."""

import numpy as np
import pytest

import animkit.cache as cache
from animkit.cache import codec
from animkit.errors import FormatError, InputError
from animkit.math.mesh import vertex_normals

from .helpers import expected_reconstruction, grid_mesh, wave


@pytest.fixture()
def encoded(tmp_path):
    rest, faces = grid_mesh(6)
    p = wave(rest, 23)
    path = tmp_path / "w.akc"
    cache.encode(path, p, faces, keyframe_interval=5, bits=14)
    return path, p, faces


@pytest.fixture()
def count_group_decodes(monkeypatch):
    # The reader parses (reads, checks, decompresses) a group before reconstructing it, on a
    # worker thread when it reads ahead: counting the parses counts every group it touches.
    calls = []
    original = codec.parse_group

    def counting(payload, header, first, count, **options):
        calls.append(first)
        return original(payload, header, first, count, **options)

    monkeypatch.setattr(codec, "parse_group", counting)
    return calls


def test_indexing_and_slicing_match_full_decode(encoded):
    path, p, faces = encoded
    full = expected_reconstruction(path, p)
    with cache.CacheReader(path) as r:
        assert len(r) == 23
        np.testing.assert_array_equal(r[7], full[7])
        np.testing.assert_array_equal(r[-1], full[-1])
        np.testing.assert_array_equal(r[3:19:4], full[3:19:4])
        np.testing.assert_array_equal(r[[22, 0, 11]], full[[22, 0, 11]])
        np.testing.assert_array_equal(r.faces, faces)
    np.testing.assert_array_equal(cache.decode(path, frames=slice(4, 9)), full[4:9])
    np.testing.assert_array_equal(cache.decode(path, frames=[2, 3]), full[[2, 3]])


def test_seeking_one_frame_decodes_only_its_group(encoded, count_group_decodes):
    path, _, _ = encoded
    with cache.CacheReader(path) as r:
        r[17]
    assert count_group_decodes == [15]  # frames 15..19 form the fourth group of 5


def test_reading_ahead_parses_each_group_once_and_decodes_the_same(encoded, count_group_decodes):
    # With two threads, decode() reads and decompresses the first group's chunk while the
    # traversal is built and each next group while the one before is reconstructed.
    path, p, _ = encoded
    full = expected_reconstruction(path, p)
    np.testing.assert_array_equal(cache.decode(path, threads=2), full)
    assert sorted(count_group_decodes) == [0, 5, 10, 15, 20]
    np.testing.assert_array_equal(cache.decode(path, frames=[21, 3], threads=2), full[[21, 3]])
    assert sorted(count_group_decodes) == [0, 0, 5, 10, 15, 20, 20]


def test_a_corrupt_group_read_ahead_raises_format_error(encoded):
    path, _, _ = encoded
    with cache.CacheReader(path) as r:
        offset = r._layout.groups[3][0]
    data = bytearray(path.read_bytes())
    data[offset + 40] ^= 0xFF  # inside the fourth group's payload: its CRC no longer matches
    path.write_bytes(bytes(data))
    for threads in (1, 2):
        with pytest.raises(FormatError, match="CRC"):
            cache.decode(path, threads=threads)
        with cache.CacheReader(path, threads=threads, prefetch=slice(None)) as r:
            r[0:15]  # the groups before it decode
            with pytest.raises(FormatError, match="CRC"):
                r[15]


def test_groups_decoded_two_at_a_time_raise_the_error_of_either(encoded, monkeypatch):
    # With two threads a whole read decodes groups in pairs (the second on a worker): a group
    # failing on either side fails the read with its own error, after the other side finished.
    path, p, _ = encoded
    full = expected_reconstruction(path, p)
    original = codec.reconstruct_group
    for bad in (0, 5, 20):  # first or second of a pair, or the last, unpaired group
        def failing(parsed, *args, **kwargs):
            if parsed.first_frame == bad:
                raise FormatError(f"group {bad} is corrupt")
            return original(parsed, *args, **kwargs)

        monkeypatch.setattr(codec, "reconstruct_group", failing)
        with pytest.raises(FormatError, match=f"group {bad} "):
            cache.decode(path, threads=2)
        monkeypatch.setattr(codec, "reconstruct_group", original)
        np.testing.assert_array_equal(cache.decode(path, threads=2), full)


def test_a_group_reconstructed_into_the_callers_array_is_the_same(encoded):
    path, _, _ = encoded
    with cache.CacheReader(path) as r:
        parsed = r._parse(1)
        expected = codec.reconstruct_group(parsed, r.header, r._tables).frames
        out = np.full((5, r.vertex_count, 3), np.nan, dtype=np.float32)
        group = codec.reconstruct_group(parsed, r.header, r._tables, out=out)
        assert group.frames is out
        np.testing.assert_array_equal(out, expected)
        with pytest.raises(InputError, match="out"):
            codec.reconstruct_group(parsed, r.header, r._tables, out=np.empty((5, r.vertex_count, 3)))


def test_iteration_streams_one_group_at_a_time(encoded, count_group_decodes):
    path, p, _ = encoded
    full = expected_reconstruction(path, p)
    with cache.CacheReader(path) as r:
        frames = list(r)
        assert r._cached is not None and r._cached[0] == 4  # only the last group is held
    assert count_group_decodes == [0, 5, 10, 15, 20]
    np.testing.assert_array_equal(np.stack(frames), full)


def test_info_reports_bound_before_decoding(encoded, count_group_decodes):
    path, p, _ = encoded
    with cache.CacheReader(path) as r:
        info = r.info()
    assert count_group_decodes == []
    assert info["frames"] == 23 and info["group_count"] == 5 and info["bits"] == 14
    assert [g["frames"] for g in info["groups"]] == [5, 5, 5, 5, 3]
    assert info["ratio"] == pytest.approx(23 * 36 * 12 / path.stat().st_size)
    assert np.abs(cache.decode(path) - p).max() <= info["error_bound"]
    parts = ("header", "faces", "groups", "index")
    assert sum(info["sizes"][k] for k in parts) == path.stat().st_size
    # Streams are the groups minus their 16-byte chunk framing and 24-byte group headers.
    assert info["sizes"]["positions streams"] == info["sizes"]["groups"] - 5 * (16 + 24)


def test_out_of_range_frames_raise_input_error(encoded):
    path, _, _ = encoded
    with cache.CacheReader(path) as r:
        with pytest.raises(InputError, match="frames"):
            r[23]
        with pytest.raises(InputError, match="frames"):
            r.read([0.5])


def test_normals_recomputed_when_not_stored(encoded):
    path, _, faces = encoded
    with cache.CacheReader(path) as r:
        assert not r.has_normals
        np.testing.assert_allclose(r.normals([3]), vertex_normals(r[[3]], faces), atol=0)


def test_stored_normals_within_octahedral_precision(tmp_path):
    rest, faces = grid_mesh(5)
    p = wave(rest, 6)
    normals = vertex_normals(p, faces)
    cache.encode(tmp_path / "n.akc", p, faces, normals=normals, normal_bits=12)
    with cache.CacheReader(tmp_path / "n.akc") as r:
        got = r.normals()
    # Rounding to the 12-bit grid moves the folded point by at most half a cell (1/4095) per
    # component, sqrt(2)/4095 in the square; unfolding onto the sphere stretches distances by at
    # most about 2 (Cigolle et al. 2014), so the angle error is below 2*sqrt(2)/4095 < 4/4095.
    angle = np.arccos(np.clip((got * normals).sum(-1), -1, 1))
    assert angle.max() < 2 * 2 / 4095
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1, atol=1e-6)


def test_uvs_on_their_own_grid(tmp_path):
    rest, faces = grid_mesh(5)
    uvs = (rest[:, [0, 2]] * [2.0, 0.5] + [0.1, -0.3]).astype(np.float32)
    cache.encode(tmp_path / "u.akc", wave(rest, 2), faces, uvs=uvs)
    with cache.CacheReader(tmp_path / "u.akc") as r:
        # 16-bit grid over the UV box (largest extent 2): half a step is 2 / 65535 / 2.
        assert np.abs(r.uvs - uvs).max() <= 2 / 65535 / 2 + 1e-7

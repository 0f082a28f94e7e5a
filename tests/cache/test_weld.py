"""Welding (akc.md §WELD, version 3.0): vertices equal on the grid in every frame are coded once,
and the decoded file is bit-identical to the unwelded coding of the same input."""

import struct

import numpy as np
import pytest
import zstandard

import animkit.cache as cache
from animkit.cache import container, quantize, reference, weld
from animkit.errors import FormatError, InputError
from animkit.math.mesh import bounding_box
from tests.conftest import shared_file

from . import helpers
from .helpers import bit_flip_editors
from . import test_robustness as robustness
from .test_robustness import rewrite_chunk

# The conformance files' split cube: 24 vertices on 8 corners (glTF's per-face vertices).
split_cube, turning = helpers.split_cube, helpers.turning


def grid_of(positions, bits=16):
    return quantize.grid_for(*bounding_box(positions), bits)


def decode_all(path):
    with cache.CacheReader(path) as reader:
        return reader.read(), reader.faces, reader.normals(), reader.uvs, reader.info()


def test_cube_duplicates_map_to_the_smallest_vertex_on_their_corner():
    cube, _, _, _ = split_cube()
    positions = turning(cube, 5)
    found = weld.find(positions, grid_of(positions))
    # Derived from the construction: a vertex is a duplicate unless it is the first (smallest
    # index) on its corner; its representative is that first vertex.
    corner = np.unique(cube, axis=0, return_inverse=True)[1].reshape(-1)
    first_on_corner = np.array([np.flatnonzero(corner == c)[0] for c in corner])
    expected = np.flatnonzero(first_on_corner != np.arange(24))
    np.testing.assert_array_equal(found.duplicates, expected)
    np.testing.assert_array_equal(found.representatives, first_on_corner[expected])
    assert found.coded_count == 8
    q = quantize.quantize(positions, grid_of(positions))
    np.testing.assert_array_equal(found.expand(found.coded_frames(q)), q)


def test_vertices_that_part_after_frame_0_are_not_welded_but_those_still_together_are():
    # Vertices 1, 2, 3 share frame 0's point; 1 leaves it in frame 2, 2 and 3 stay together:
    # only 3 is a duplicate (of 2, the smallest vertex of its whole trajectory).
    positions = np.zeros((4, 5, 3), np.float32)
    positions[:, 0] = [5, 5, 5]
    positions[:, 4] = [0, 1, 0]
    positions[2:, 1, 0] = 1.0
    found = weld.find(positions, grid_of(positions))
    np.testing.assert_array_equal(found.duplicates, [3])
    np.testing.assert_array_equal(found.representatives, [2])


def test_distinct_vertices_are_not_welded():
    rest, faces = helpers.grid_mesh(5)
    positions = helpers.wave(rest, 4)
    assert weld.find(positions, grid_of(positions)) is None


def test_points_closer_than_half_a_step_are_welded_as_the_grid_merges_them():
    # Exact with respect to the quantized stream: two inputs on the same grid point decode to
    # the same value with or without welding, so they are welded.
    positions = np.float32([[[0, 0, 0], [1, 1, 1], [1, 1, 1 - 1e-6]]])
    found = weld.find(positions, grid_of(positions, bits=8))
    np.testing.assert_array_equal(found.duplicates, [2])


@pytest.mark.parametrize("keyframe_interval", [4, 0])
@pytest.mark.parametrize("spatial", ["auto", "rigid", "average"])
def test_welded_file_decodes_bit_identical_to_the_unwelded_coding(tmp_path, keyframe_interval, spatial):
    cube, faces, _, _ = split_cube()
    positions = turning(cube, 9)
    kwargs = dict(keyframe_interval=keyframe_interval, spatial=spatial, bits=14)
    cache.encode(tmp_path / "w.akc", positions, faces, **kwargs)
    cache.encode(tmp_path / "u.akc", positions, faces, weld=False, **kwargs)
    welded, unwelded = decode_all(tmp_path / "w.akc"), decode_all(tmp_path / "u.akc")
    assert (welded[4]["version"], unwelded[4]["version"]) == ("3.0", "2.0")
    np.testing.assert_array_equal(welded[0], unwelded[0])
    # Both equal the quantization formula of the spec (lo + round((p - lo)/step)·step).
    np.testing.assert_array_equal(welded[0], helpers.expected_reconstruction(tmp_path / "w.akc", positions))
    np.testing.assert_array_equal(reference.decode(tmp_path / "w.akc"), welded[0])
    np.testing.assert_array_equal(welded[1], faces)


def test_normals_and_uvs_keep_their_per_vertex_values_across_the_seams(tmp_path):
    cube, faces, uvs, normals = split_cube()
    positions = turning(cube, 5)
    frames_normals = np.broadcast_to(normals, (5,) + normals.shape)
    cache.encode(tmp_path / "w.akc", positions, faces, normals=frames_normals, uvs=uvs)
    cache.encode(tmp_path / "u.akc", positions, faces, normals=frames_normals, uvs=uvs, weld=False)
    welded, unwelded = decode_all(tmp_path / "w.akc"), decode_all(tmp_path / "u.akc")
    assert welded[4]["weld"] == {"coded_vertices": 8, "duplicates": 16}
    for got, want in zip(welded[:4], unwelded[:4]):
        np.testing.assert_array_equal(got, want)
    # The duplicates' normals differ from their representatives' (hard edges): stored per vertex.
    # Octahedral at 12 bits: the grid step is 2/(2^12 - 1) per component, and 0 falls between
    # two grid values, so an axis-aligned normal decodes within one step of itself.
    np.testing.assert_allclose(welded[2][0], normals, atol=2 / (2**12 - 1))


def test_triangles_that_become_degenerate_are_returned_as_given(tmp_path):
    cube, faces, _, _ = split_cube()
    positions = turning(np.concatenate([cube, cube[:1]]), 3)  # vertex 24 sits on vertex 0
    triangles = np.concatenate([faces, [[24, 0, 1], [0, 24, 2]]])
    cache.encode(tmp_path / "w.akc", positions, triangles)
    cache.encode(tmp_path / "u.akc", positions, triangles, weld=False)
    with cache.CacheReader(tmp_path / "w.akc") as reader:
        np.testing.assert_array_equal(reader.faces, triangles)
        assert reader.header.weld.coded_count == 8
        np.testing.assert_array_equal(reader.read(), cache.decode(tmp_path / "u.akc"))


def test_mesh_without_duplicates_gives_the_same_version_2_bytes(tmp_path):
    rest, faces = helpers.grid_mesh(5)
    positions = helpers.wave(rest, 6)
    cache.encode(tmp_path / "a.akc", positions, faces, keyframe_interval=4)
    cache.encode(tmp_path / "b.akc", positions, faces, keyframe_interval=4, weld=False)
    data = (tmp_path / "a.akc").read_bytes()
    assert data == (tmp_path / "b.akc").read_bytes()
    assert struct.unpack_from("<HH", data, 20) == container.VERSION


def test_streaming_encoder_refuses_frames_that_break_the_weld(tmp_path):
    import io

    cube, faces, _, _ = split_cube()
    positions = turning(cube, 4)
    found = weld.find(positions[:2], grid_of(positions))
    moved = positions.copy()
    duplicate = int(found.duplicates[0])
    moved[3, duplicate] += np.float32(0.01)   # a duplicate leaves its corner in frame 3
    encoder = cache.Encoder(io.BytesIO(), faces, 24, bounding_box(moved), weld=found)
    encoder.write_frames(moved[:2])
    with pytest.raises(InputError, match=f"frame 3, vertex {duplicate} "):
        encoder.write_frames(moved[2:])


def test_weld_for_another_vertex_count_is_refused():
    import io

    cube, faces, _, _ = split_cube()
    positions = turning(cube, 2)
    found = weld.find(positions, grid_of(positions))
    with pytest.raises(InputError, match="weld"):
        cache.Encoder(io.BytesIO(), faces[:2], 23, bounding_box(positions[:, :23]), weld=found)


def test_cesium_man_welded_decodes_as_unwelded(tmp_path):
    # A real glTF character (UV seams split 3273 vertices on 2338 points): the welded file
    # decodes bit-identically to the unwelded one. 12 frames keep the test short.
    usd = pytest.importorskip("animkit.io.usd")
    path = shared_file("usd", "CesiumMan.usdz")
    positions = next(iter(usd.bake(path).values()))[:12]
    faces = usd.load(path).meshes[0].faces
    cache.encode(tmp_path / "w.akc", positions, faces, keyframe_interval=8)
    cache.encode(tmp_path / "u.akc", positions, faces, keyframe_interval=8, weld=False)
    welded, unwelded = decode_all(tmp_path / "w.akc"), decode_all(tmp_path / "u.akc")
    assert welded[4]["weld"]["coded_vertices"] < 3273
    np.testing.assert_array_equal(welded[0], unwelded[0])
    np.testing.assert_array_equal(welded[1], unwelded[1])


# -- hostile files ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def welded_file(tmp_path_factory):
    cube, faces, uvs, normals = split_cube()
    path = tmp_path_factory.mktemp("weld") / "cube.akc"
    cache.encode(path, turning(cube, 5), faces, keyframe_interval=2, bits=10,
                 normals=np.broadcast_to(normals, (5, 24, 3)), uvs=uvs)
    return path.read_bytes()


def decode_bytes(tmp_path, data):
    path = tmp_path / "x.akc"
    path.write_bytes(data)
    with cache.CacheReader(path) as reader:
        return reader.read(), reader.normals(), reader.faces, reader.header


def test_welded_fixture_holds_a_weld_chunk(tmp_path, welded_file):
    positions, _, _, header = decode_bytes(tmp_path, welded_file)
    assert header.version == container.WELDED_VERSION and header.weld.coded_count == 8


def test_truncation_of_a_welded_file_at_every_byte_offset_raises_format_error(tmp_path, welded_file):
    robustness.test_truncation_at_every_byte_offset_raises_format_error(tmp_path, welded_file)


def test_random_byte_mutations_of_a_welded_file_raise_format_error(tmp_path, welded_file):
    # The 2.0 file's 2000 mutations, on the welded file: its WELD chunk is under a CRC too.
    robustness.test_random_byte_mutations_raise_format_error(tmp_path, welded_file)


def weld_stream(gaps, spans, planes=1):
    data = bytearray()
    for column in (gaps, spans):
        z = [2 * r if r >= 0 else -2 * r - 1 for r in column]
        for p in range(planes):
            data += bytes((value >> (8 * p)) & 0xFF for value in z)
    return zstandard.ZstdCompressor().compress(bytes(data))


def with_weld_payload(data, payload):
    """The file with its WELD payload replaced (valid CRC), the groups' offsets in INDX and the
    trailer moved by the change of length: a forger's self-consistent file."""
    at = 8
    while struct.unpack_from("<4s", data, at)[0] != b"WELD":
        at += 16 + struct.unpack_from("<Q", data, at + 4)[0]
    old = struct.unpack_from("<Q", data, at + 4)[0]
    shift = len(payload) - old
    data = rewrite_chunk(data, b"WELD", lambda p: p.__setitem__(slice(None), payload))
    (index_at,) = struct.unpack_from("<Q", data, len(data) - 16)

    def moved(index):
        for g in range(struct.unpack_from("<I", index, 4)[0]):
            struct.pack_into("<Q", index, 8 + 16 * g, struct.unpack_from("<Q", index, 8 + 16 * g)[0] + shift)

    data = rewrite_chunk(data, b"INDX", moved)
    return data[:-16] + struct.pack("<Q", index_at + shift) + data[-8:]


def forged_weld(data, coded, count, gaps, spans, planes=1):
    return with_weld_payload(data, weld.WELD_HEAD.pack(coded, count, planes) + weld_stream(gaps, spans, planes))


def test_rewritten_weld_chunk_with_the_same_map_decodes_the_same(tmp_path, welded_file):
    # The forging helper itself: the fixture's own map recoded with two byte planes (a zero high
    # plane: another length, so the groups move) gives the same frames.
    found = decode_bytes(tmp_path, welded_file)[3].weld
    gaps = np.diff(found.duplicates, prepend=-1) - 1
    spans = found.duplicates - found.representatives - 1
    again = forged_weld(welded_file, 8, 16, gaps.tolist(), spans.tolist(), planes=2)
    assert len(again) != len(welded_file)
    np.testing.assert_array_equal(decode_bytes(tmp_path, again)[0], decode_bytes(tmp_path, welded_file)[0])


@pytest.mark.parametrize("coded, count, gaps, spans, match", [
    (8, 15, [1] * 15, [0] * 15, "vertex_count"),          # V' + D != V
    (0, 24, [0] * 24, [0] * 24, "vertex_count"),          # no representative
    (8, 16, [1] + [0] * 15, [0] * 15 + [30], "outside"),  # representative below 0
    (8, 16, [30] + [0] * 15, [0] * 16, "outside"),        # duplicate past V
    (8, 16, [-1] + [0] * 15, [0] * 16, "negative"),       # duplicates not increasing
    (8, 16, [1] + [0] * 15, [0] * 16, "itself a duplicate"),  # duplicates 1..16, 2's representative 1
])
def test_forged_weld_maps_with_valid_checksums_are_rejected(tmp_path, welded_file, coded, count, gaps, spans, match):
    # Duplicates are cumsum(gap + 1) - 1, representatives duplicate - span - 1 (akc.md §WELD).
    with pytest.raises(FormatError, match=match):
        decode_bytes(tmp_path, forged_weld(welded_file, coded, count, gaps, spans))


def test_forged_weld_claiming_a_huge_duplicate_count_is_rejected_before_allocating(tmp_path, welded_file):
    # V = 2^32 - 1 in HEAD and D = V - 8 in WELD, with the real (tiny) stream: the map's size
    # is checked against the stream's length before anything is allocated.
    big = 2**32 - 1 - 8

    def header(payload):
        payload[4:8] = struct.pack("<I", 2**32 - 1)

    data = rewrite_chunk(rewrite_chunk(welded_file, b"HEAD", header), b"WELD",
                         lambda p: p.__setitem__(slice(0, weld.WELD_HEAD.size), weld.WELD_HEAD.pack(8, big, 1)))
    with pytest.raises(FormatError, match="claims|holds"):
        decode_bytes(tmp_path, data)


def test_version_3_file_read_as_version_2_is_rejected(tmp_path, welded_file):
    # A 2.0 reader does not know the WELD chunk; a file whose major is forged to 2 fails at it.
    def version_2(payload):
        payload[0:2] = struct.pack("<H", 2)

    with pytest.raises(FormatError, match="expected tag"):
        decode_bytes(tmp_path, rewrite_chunk(welded_file, b"HEAD", version_2))


def test_unknown_major_version_is_rejected(tmp_path, welded_file):
    def version_4(payload):
        payload[0:2] = struct.pack("<H", 4)

    with pytest.raises(FormatError, match="version 4.0 is not supported"):
        decode_bytes(tmp_path, rewrite_chunk(welded_file, b"HEAD", version_4))


def test_forged_weld_payload_mutations_raise_format_error_or_decode_a_consistent_file(tmp_path, welded_file):
    # With the WELD CRC recomputed (a forger), a mutated map must end in FormatError or be some
    # valid map: then every vertex decodes to a point of the header's grid (indices 0..2^B - 1).
    for mutate in bit_flip_editors(99, 300, 40):
        try:
            positions, _, faces, header = decode_bytes(tmp_path, rewrite_chunk(welded_file, b"WELD", mutate))
        except FormatError:
            continue
        lo, top = np.array(header.lo), np.array(header.lo) + (2**header.bits - 1) * header.step
        assert positions.shape == (5, 24, 3) and faces.max() < 24
        # float32 rounding of lo + q·step: within the error bound's ulp term of the grid's ends.
        assert (positions >= lo - header.error_bound).all() and (positions <= top + header.error_bound).all()


def test_parallel_encoder_welds_a_sliceable_source_to_the_serial_bytes(tmp_path):
    from animkit.cache import parallel

    cube, faces, _, normals = split_cube()
    positions = turning(cube, 9)
    frame_normals = np.broadcast_to(normals, (9, 24, 3))
    options = dict(keyframe_interval=4, normals=frame_normals)
    cache.encode(tmp_path / "serial.akc", positions, faces, **options)
    parallel.encode_parallel(tmp_path / "par.akc", positions, faces, workers=2, **options)
    assert (tmp_path / "par.akc").read_bytes() == (tmp_path / "serial.akc").read_bytes()
    # An iterator of chunks is read once: not welded, the serial encoder's weld=False bytes.
    cache.encode(tmp_path / "unwelded.akc", positions, faces, weld=False, **options)
    parallel.encode_parallel(tmp_path / "it.akc", iter([positions[:5], positions[5:]]), faces,
                             bounds=bounding_box(positions), normals=frame_normals, keyframe_interval=4)
    assert (tmp_path / "it.akc").read_bytes() == (tmp_path / "unwelded.akc").read_bytes()


def test_info_shows_the_weld(tmp_path):
    from click.testing import CliRunner

    from animkit_cli.main import cli

    cube, faces, _, _ = split_cube()
    cache.encode(tmp_path / "w.akc", turning(cube, 3), faces)
    result = CliRunner().invoke(cli, ["info", str(tmp_path / "w.akc"), "--no-groups"])
    assert result.exit_code == 0, result.output
    assert "akc version 3.0" in result.output
    assert "welded: positions of 8 representatives stored, 16 duplicate vertices" in result.output
    assert "weld " in result.output.split("sizes:")[1]   # the WELD chunk's bytes


@pytest.mark.parametrize("threads", [1, 2])
def test_welded_file_reads_by_frame_slice_and_stream_like_the_whole_decode(tmp_path, threads):
    cube, faces, _, _ = split_cube()
    cache.encode(tmp_path / "w.akc", turning(cube, 10), faces, keyframe_interval=4)
    whole = cache.decode(tmp_path / "w.akc", threads=threads)
    with cache.CacheReader(tmp_path / "w.akc", threads=threads) as reader:
        np.testing.assert_array_equal(reader[5], whole[5])
        np.testing.assert_array_equal(reader[[9, 0, 4]], whole[[9, 0, 4]])
        np.testing.assert_array_equal(reader[2:7], whole[2:7])
        np.testing.assert_array_equal(np.stack(list(reader)), whole)
        # Normals recomputed (none stored) over the caller's triangles, not the welded ones: on
        # the split cube each face's 4 vertices get that face's normal, -x for face 0 in frame 0
        # (unturned). Corners are off their grid points by at most half a step (~1e-5 of a unit
        # edge), which tilts a normal by about as much: 1e-3 is a safe bound.
        np.testing.assert_allclose(reader.normals(0)[0, :4], np.tile([-1.0, 0, 0], (4, 1)), atol=1e-3)

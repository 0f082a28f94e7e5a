"""The FACE chunk's cache method: exact round trips of any triangle list, compiled kernel equal to
its pure-Python twin, and hostile payloads ending in FormatError (data_formats/akc.md §FACE)."""

import re

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.cache import entropy, faces as F
from animkit.cache.container import Header, VERSION
from animkit.errors import FormatError

from ..conftest import shared_file
from .helpers import grid_mesh

needs_native = pytest.mark.skipif(F._native is None, reason="animkit.native._faces not built (no compiler) "
                                                            "or ANIMKIT_NO_NATIVE=1")
PATHS = [pytest.param(True, marks=needs_native, id="native"), pytest.param(False, id="python")]


def header(t, v, version=VERSION):
    return Header(v, t, 32, 16, 0, 0, (0.0,) * 3, (1.0,) * 3, 1.0, 0.5, version)


def round_trip(faces, v, use_native):
    """Encode with the cache method and decode through the given path; returns the decoded (T, 3)."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    symbols, residuals = F.cache_encode(faces, v, use_native=use_native)
    out, code, where = F.cache_decode(symbols, residuals, v, use_native=use_native)
    assert (code, where) == (0, -1)
    return out.reshape(-1, 3)


def cache_payload(symbols, residuals, planes=None, count=None):
    """A cache-method FACE payload with exactly these symbols and residuals (a forger's tool)."""
    data, needed = entropy.to_planes(np.asarray(residuals, np.int64).reshape(-1, 1))
    planes = needed if planes is None else planes
    count = len(residuals) if count is None else count
    return F.CACHE_HEAD.pack(F.CACHE_METHOD, planes, count) + entropy.compress(bytes(symbols) + data, 3)


triangle_lists = st.integers(1, 40).flatmap(lambda v: st.tuples(
    st.just(v), st.lists(st.tuples(*[st.integers(0, v - 1)] * 3), max_size=60)))


@pytest.mark.parametrize("use_native", PATHS)
@given(triangle_lists)
def test_any_triangle_list_round_trips_exactly(use_native, case):
    # Soups, repeated indices, fans, duplicated triangles, any order: the decoded list is the
    # input itself (same triangles, order and corner order), so equality is exact.
    v, tris = case
    faces = np.array(tris, np.int64).reshape(-1, 3)
    np.testing.assert_array_equal(round_trip(faces, v, use_native), faces)


@pytest.mark.parametrize("use_native", PATHS)
@pytest.mark.parametrize("faces, v", [
    (np.zeros((0, 3)), 1),                                         # no triangles
    ([[0, 1, 2]], 3),                                              # one triangle
    ([[0, 0, 0], [1, 1, 2], [2, 1, 1]], 3),                        # degenerate triangles
    ([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5], [0, 1, 6]], 9),  # non-manifold fan + isolated 7, 8
    ([[2_999_999, 0, 1_500_000], [1_500_000, 0, 7], [2_999_999, 2_999_998, 0]], 3_000_000),  # huge indices
    ([[3 * i, 3 * i + 1, 3 * i + 2] for i in range(50)], 150),    # a soup in index order
])
def test_edge_case_lists_round_trip(use_native, faces, v):
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    np.testing.assert_array_equal(round_trip(faces, v, use_native), faces)


def test_twin_handles_indices_beyond_two_to_the_31():
    # Explicit residuals wrap modulo 2^32 (§FACE): a jump from 0 to 2^32 - 2 is the residual -2.
    # Only the pure-Python twin (dictionary state) is run: the kernel's tables are V entries.
    v = 2**32 - 1
    faces = np.array([[v - 1, 0, 2**31 + 5], [2**31 + 5, 0, v - 1]], np.int64)
    symbols, residuals = F.cache_encode(faces, v, use_native=False)
    assert residuals[0] == -2
    out, code, _ = F.cache_decode(symbols, residuals, v, use_native=False)
    assert code == 0 and out.tolist() == faces.reshape(-1).tolist()


@needs_native
@given(triangle_lists)
def test_kernel_encoder_equals_python_twin(case):
    v, tris = case
    faces = np.array(tris, np.int64).reshape(-1, 3)
    ours, twin = F.cache_encode(faces, v), F.cache_encode(faces, v, use_native=False)
    np.testing.assert_array_equal(ours[0], twin[0])
    np.testing.assert_array_equal(ours[1], twin[1])


@needs_native
@given(st.integers(1, 12), st.lists(st.sampled_from([0, 1, 2, 4, 5, 6, 20, 21, 22, 36, 37, 254, 255]),
                                     max_size=45),
       st.lists(st.integers(-20, 20), max_size=20))
def test_kernel_decoder_equals_python_twin_on_any_symbols(v, symbols, residuals):
    # Hostile streams included: both paths must agree on the faces up to the failing corner, the
    # error code and the corner it names.
    symbols = np.array(symbols[:len(symbols) - len(symbols) % 3], np.uint8)
    ours = F.cache_decode(symbols, residuals, v)
    twin = F.cache_decode(symbols, residuals, v, use_native=False)
    assert ours[1:] == twin[1:]
    stop = len(symbols) if ours[1] == 0 else ours[2]
    np.testing.assert_array_equal(ours[0][:stop], twin[0][:stop])


def test_grid_uses_cheap_symbols():
    # A 6x6 grid in row order: every corner but the first row's and the explicit ones is found in
    # the cache or among the neighbours, the case the method exists for.
    _, faces = grid_mesh(6)
    symbols, residuals = F.cache_encode(faces, 36)
    assert np.count_nonzero(symbols == F.SYM_EXPLICIT) == residuals.size < faces.size // 5


@pytest.mark.parametrize("name", ["horse_gallop.npz", "samba.npz"])
def test_real_meshes_round_trip_and_shrink(name):
    faces = np.load(shared_file("caches", name))["faces"]
    payload = F.encode_faces(faces, 16)
    np.testing.assert_array_equal(F.decode_faces(payload, header(len(faces), int(faces.max()) + 1)), faces)
    # The version-1.0 delta coding of the same list: 1 + zstd(planes of index differences).
    flat = faces.reshape(1, -1, 1).astype(np.int64)
    data, planes = entropy.to_planes(np.diff(flat, axis=1, prepend=0)[0])
    assert len(payload) < 0.8 * (1 + len(entropy.compress(data, 16)))


def test_encoder_writes_the_cache_method():
    _, faces = grid_mesh(4)
    assert F.encode_faces(faces, 3)[0] == F.CACHE_METHOD


def test_delta_method_still_decodes_in_both_versions():
    faces = np.array([[0, 1, 2], [2, 1, 3]])
    payload = bytes([1]) + entropy.compress(bytes([0, 2, 2, 0, 1, 4]), 3)   # akc.md's worked example
    for version in ((1, 0), (2, 0)):
        np.testing.assert_array_equal(F.decode_faces(payload, header(2, 4, version)), faces)


def test_cache_method_in_a_version_1_file_is_rejected():
    payload = F.encode_faces(np.array([[0, 1, 2]]), 3)
    with pytest.raises(FormatError, match="method"):
        F.decode_faces(payload, header(1, 3, (1, 0)))


CORNER_ERRORS = [
    ([5, 0, 0], [], "empty cache slot or neighbour"),    # neighbour of the previous corner at corner 0
    ([0, 21, 0], [], "empty cache slot or neighbour"),   # neighbour of corner 0 at corner 1
    ([0, 3, 0], [], "empty cache slot or neighbour"),    # cache slot 2 with one vertex cached
    ([0, 0, 6], [], "empty cache slot or neighbour"),    # neighbour index past a list
    ([0, 0, 0, 0, 0, 0], [], "outside 0..V-1"),           # the next new vertex is V
    ([0, 0, 255], [7], "outside 0..V-1"),                 # an explicit vertex past V
    ([0, 0, 255], [-1], "outside 0..V-1"),                # wraps to 2^32 - 1
    ([0, 0, 37], [], "unknown corner symbol"),
    ([0, 0, 254], [], "unknown corner symbol"),
]


@pytest.mark.parametrize("symbols, residuals, match", CORNER_ERRORS)
def test_forged_symbols_raise_format_error_naming_the_corner(symbols, residuals, match):
    t = len(symbols) // 3
    with pytest.raises(FormatError, match=rf"corner \d+ \(triangle \d+\): .*{re.escape(match)}"):
        F.decode_faces(cache_payload(symbols, residuals), header(t, 5))


@pytest.mark.parametrize("payload_of, match", [
    (lambda: cache_payload([0, 0, 255], []), "explicit residuals stored"),  # E differs from the 255s
    (lambda: cache_payload([0, 0, 0], [], count=4), "explicit count"),   # E > 3T
    (lambda: cache_payload([0, 0, 0], [], planes=0), "planes"),
    (lambda: cache_payload([0, 0, 0], [], planes=5), "planes"),
    (lambda: cache_payload([0, 0, 0], [])[:5], "truncated"),
    (lambda: cache_payload([0, 0, 0], [])[:-1], "zstd"),
    (lambda: cache_payload([0, 0, 0, 0], []), "zstd frame holds"),        # 4 symbols for T = 1
    (lambda: bytes([0x82]) + cache_payload([0, 0, 0], [])[1:], "method"),
    (lambda: b"", "empty"),
])
def test_forged_payloads_raise_format_error(payload_of, match):
    with pytest.raises(FormatError, match=match):
        F.decode_faces(payload_of(), header(1, 5))


def test_random_payload_mutations_raise_format_error_or_decode_in_range():
    # A forger can make the CRC match any payload: every mutated payload must end in FormatError
    # or in a valid triangle list (indices in 0..V-1); never another exception or a hang.
    _, faces = grid_mesh(5)
    good = F.encode_faces(faces, 3)
    h = header(len(faces), 25)
    rng = np.random.default_rng(99)
    decoded = 0
    for _ in range(1500):
        data = bytearray(good)
        for at in rng.integers(0, len(data), size=rng.integers(1, 4)):
            data[at] ^= int(rng.integers(1, 256))
        try:
            out = F.decode_faces(bytes(data), h)
        except FormatError:
            continue
        decoded += 1
        assert out.shape == faces.shape and out.min() >= 0 and out.max() < 25
    assert decoded < 1500


def test_kernel_rejects_inconsistent_buffers():
    if F._native is None:
        pytest.skip("animkit.native._faces not built")
    with pytest.raises(ValueError):
        F._native.encode(np.zeros(5, np.int64), 3, np.zeros(3, np.uint8), np.zeros(3, np.int64))
    with pytest.raises(ValueError):
        F._native.encode(np.array([0, 1, 9], np.int64), 3, np.zeros(3, np.uint8), np.zeros(3, np.int64))
    with pytest.raises(ValueError):
        F._native.decode(np.zeros(3, np.uint8), np.zeros(0, np.int64), 0, np.zeros(3, np.uint32))
    with pytest.raises(ValueError):
        F._native.decode(np.zeros(3, np.uint8), np.zeros(0, np.int64), 4, np.zeros(2, np.uint32))


def test_files_are_written_as_version_2(tmp_path):
    import animkit.cache as cache

    rest, faces = grid_mesh(3)
    cache.encode(tmp_path / "a.akc", np.repeat(rest[None], 2, 0).astype(np.float32), faces)
    with cache.CacheReader(tmp_path / "a.akc") as reader:
        assert reader.header.version == (2, 0) == VERSION
        np.testing.assert_array_equal(reader.faces, faces)


def fan_then_revisits(spokes):
    """A fan of `spokes` triangles around vertex 0, then triangles going back to its earlier
    spokes: vertex 0's adjacency outgrows the 16-entry window, so near(0) must forget old spokes."""
    fan = [[0, i, i + 1] for i in range(1, spokes + 1)]
    back = [[0, spokes + 1 - i, 1 + (7 * i) % spokes] for i in range(spokes)]
    return np.array(fan + back, np.int64), spokes + 2


@pytest.mark.parametrize("use_native", PATHS)
@pytest.mark.parametrize("spokes", [7, 8, 9, 17, 40])
def test_neighbour_window_past_sixteen_entries_round_trips(use_native, spokes):
    faces, v = fan_then_revisits(spokes)
    np.testing.assert_array_equal(round_trip(faces, v, use_native), faces)


@needs_native
@pytest.mark.parametrize("spokes", [9, 17, 40])
def test_kernel_equals_twin_on_every_neighbour_symbol_after_the_window_wraps(spokes):
    # After the fan, corner 1 of a triangle (0, x, .) may name any of near(0)'s 16 slots: the
    # kernel's ring must hold exactly the twin's last 16 entries, deduplicated newest first.
    faces, v = fan_then_revisits(spokes)
    symbols, residuals = F.cache_encode(faces[:spokes], v)
    for slot in range(F.WINDOW):
        probe = np.concatenate([symbols, [3, F.SYM_NEAR_PREV + slot, 0]]).astype(np.uint8)  # cache[2] = 0
        ours = F.cache_decode(probe, residuals, v + 1)
        twin = F.cache_decode(probe, residuals, v + 1, use_native=False)
        assert ours[1:] == twin[1:]
        stop = probe.size if ours[1] == 0 else ours[2]
        np.testing.assert_array_equal(ours[0][:stop], twin[0][:stop])


@needs_native
@pytest.mark.parametrize("name", ["horse_gallop.npz", "samba.npz"])
def test_kernel_equals_twin_on_the_shared_meshes(name):
    # The first 3000 triangles: every symbol kind occurs (see the round trip above for all).
    faces = np.load(shared_file("caches", name))["faces"][:3000].astype(np.int64)
    v = int(faces.max()) + 1
    ours, twin = F.cache_encode(faces, v), F.cache_encode(faces, v, use_native=False)
    np.testing.assert_array_equal(ours[0], twin[0])
    np.testing.assert_array_equal(ours[1], twin[1])
    assert len(set(ours[0].tolist()) & {F.SYM_NEW, F.SYM_CACHE, F.SYM_NEAR_PREV, F.SYM_EXPLICIT}) == 4
    decoded, twin_decoded = F.cache_decode(*ours, v), F.cache_decode(*ours, v, use_native=False)
    assert decoded[1:] == twin_decoded[1:] == (0, -1)
    np.testing.assert_array_equal(decoded[0], twin_decoded[0])


def test_decoded_faces_are_a_writable_int32_array():
    _, faces = grid_mesh(4)
    out = F.decode_faces(F.encode_faces(faces, 3), header(len(faces), 16))
    assert out.dtype == np.int32 and out.shape == (len(faces), 3)
    assert out.flags.c_contiguous and out.flags.writeable
    np.testing.assert_array_equal(out, faces)

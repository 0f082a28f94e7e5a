"""Late frame stealing: a rigid group decoded on one thread hands the frames keep+1..n-1 of its
ranks from r on to a free thread (codec.steal_slot / steal_help). Each (rank, frame) is the same
arithmetic whoever computes it, so the frames must equal the one-thread decode bit for bit
wherever the handoff is forced, and a corrupt frame on either side of it must raise the same
FormatError as one thread does."""

import itertools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from animkit import cache
from animkit.cache import codec, entropy, predict
from animkit.errors import FormatError

from ..conftest import shared_file
from .helpers import submesh
from .test_codec_native import group_payload

pytestmark = pytest.mark.skipif(predict._native is None,
                                reason="animkit.native._codec not built (no compiler) or ANIMKIT_NO_NATIVE=1")


def seamed(positions, faces, count):
    """The mesh with its first ``count`` vertices duplicated and the second half of the
    triangles using the copies: a welded file (the copies never part from their originals)."""
    v = positions.shape[1]
    faces = faces.copy()
    half = faces[faces.shape[0] // 2:]
    half[half < count] += v
    return np.concatenate([positions, positions[:, :count]], axis=1), faces


def rigid_file(tmp_path, frames, welded):
    d = np.load(shared_file("caches", "horse_gallop.npz"))
    positions, faces = submesh(d["positions"][:frames], d["faces"], 600)
    if welded:
        positions, faces = seamed(positions, faces, 40)
    path = tmp_path / "rigid.akc"
    cache.encode(path, positions, faces, keyframe_interval=0, spatial="rigid", temporal="previous", bits=16)
    with cache.CacheReader(path) as reader:
        assert (reader.header.weld is not None) == welded
    return path


def stolen(payload, header, tables, first, n, at, keep, motion_sums=False, take=True):
    """The group decoded on one thread, its frames keep+1.. of ranks at.. handed over (forced)
    to a helper thread, which decodes them (take) or leaves them to the owner; the positions."""
    parsed = codec.parse_group(payload, header, first, n, motion_sums=motion_sums)
    slot = codec.steal_slot(at=at, keep=keep, take=take)
    with ThreadPoolExecutor(1) as pool:
        helper = pool.submit(codec.steal_help, slot)
        try:
            # NaN-filled: a frame or row left unwritten cannot pass for the memory of an earlier decode
            out = np.full((n, header.vertex_count, 3), np.nan, dtype=np.float32)
            return codec.reconstruct_group(parsed, header, tables, threads=1, out=out, steal=slot).positions()
        finally:
            assert helper.result() is take


@pytest.mark.parametrize("frames", [8, 9])
@pytest.mark.parametrize("welded", [False, True])
@pytest.mark.parametrize("motion_sums", [False, True])
def test_frames_stolen_at_any_rank_equal_the_one_thread_decode(tmp_path, frames, welded, motion_sums):
    # Odd and even frame counts on either side (the SSE2 steps place two frames at a time, an
    # odd last one alone), sums computed per rank or given ahead, handoffs at the first, second,
    # middle and last rank; and the frames handed over but not taken, which the owner decodes.
    payload, header, tables, first, n = group_payload(rigid_file(tmp_path, frames, welded))
    serial = codec.decode_group(payload, header, tables, first, n, threads=1).positions()
    v = header.coded_vertex_count
    for at in (0, 1, v // 2, v - 1):
        for keep in (0, 1, n // 2, n - 2):
            for take in (True, False):
                np.testing.assert_array_equal(stolen(payload, header, tables, first, n, at, keep, motion_sums, take),
                                              serial, err_msg=f"handoff at rank {at}, owner keeps 1..{keep}, {take}")


def forged_motion_frame(payload, header, n, motion_frame):
    """The group's x residual of motion frame ``motion_frame`` (0: the first, -1: the last) of
    every rank forged to +(2^(8P-1) - 1) >= 32767 grid steps: the vertices past the middle of the
    box leave 0..65535 in that frame (test_threads' forgery)."""
    stream_at = codec.GROUP_HEAD.size + codec.STREAM_LEN.size
    planes, v = payload[14], header.coded_vertex_count
    assert planes >= 2
    raw = bytearray(entropy.decompress(payload[stream_at:], 3 * planes * n * v, "test"))
    for rank in range(v):
        at = v + rank * (n - 1) + (n - 1 + motion_frame) % (n - 1)
        for plane in range(planes):
            raw[plane * n * v + at] = 0xFE if plane == 0 else 0xFF
    stream = entropy.compress(bytes(raw), 3)
    return payload[:codec.GROUP_HEAD.size] + codec.STREAM_LEN.pack(len(stream)) + stream


@pytest.mark.parametrize("motion_frame", [0, -1])
@pytest.mark.parametrize("welded", [False, True])
def test_a_corrupt_frame_on_either_side_of_the_handoff_raises_as_one_thread_does(tmp_path, motion_frame, welded):
    # keep 0: every motion frame of the ranks from the handoff on is the helper's; keep n - 2:
    # all but the last are the owner's. The owner failing must stop the helper waiting for its
    # anchors (and the owner must wait for the helper before it returns).
    payload, header, tables, first, n = group_payload(rigid_file(tmp_path, 9, welded))
    forged = forged_motion_frame(payload, header, n, motion_frame)
    with pytest.raises(FormatError) as serial:
        codec.decode_group(forged, header, tables, first, n, threads=1)
    v = header.coded_vertex_count
    for at, keep, take in itertools.product((0, v // 2), (0, n - 2), (True, False)):
        parsed = codec.parse_group(forged, header, first, n, motion_sums=False)
        slot = codec.steal_slot(at=at, keep=keep, take=take)
        with ThreadPoolExecutor(1) as pool:
            helper = pool.submit(codec.steal_help, slot)
            with pytest.raises(FormatError) as split:
                codec.reconstruct_group(parsed, header, tables, threads=1, steal=slot)
            helper.result()
        assert str(split.value) == str(serial.value), (at, keep, take)


def test_a_slot_no_owner_opened_is_not_helped_and_an_unhelped_owner_decodes_alone(tmp_path):
    payload, header, tables, first, n = group_payload(rigid_file(tmp_path, 8, False))
    assert codec.steal_help(codec.steal_slot()) is False
    parsed = codec.parse_group(payload, header, first, n, motion_sums=False)
    slot = codec.steal_slot()
    alone = codec.reconstruct_group(parsed, header, tables, threads=1, steal=slot).positions()
    np.testing.assert_array_equal(alone, codec.decode_group(payload, header, tables, first, n).positions())
    assert codec.steal_help(slot) is False  # closed: the owner is done


def test_a_steal_argument_other_than_a_slot_is_refused():
    with pytest.raises(ValueError, match="steal_slot"):
        predict._native.steal_help(bytearray(8))

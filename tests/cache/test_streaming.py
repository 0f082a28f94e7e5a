"""Group-level encoding: streaming, threaded and hand-assembled files are byte-identical."""

import io

import numpy as np
import pytest

import animkit.cache as cache
from animkit.cache import container, predict, quantize, traversal
from animkit.errors import InputError
from animkit.math.mesh import bounding_box

from .helpers import grid_mesh, wave


@pytest.fixture(scope="module")
def sequence():
    rest, faces = grid_mesh(7)
    return wave(rest, 29), faces


@pytest.mark.parametrize("interval", [4, 0])
def test_streaming_in_random_chunks_matches_whole_array(tmp_path, sequence, interval):
    p, faces = sequence
    cache.encode(tmp_path / "whole.akc", p, faces, keyframe_interval=interval)
    buf = io.BytesIO()
    enc = cache.Encoder(buf, faces, p.shape[1], bounding_box(p), keyframe_interval=interval)
    rng = np.random.default_rng(5)
    at = 0
    while at < len(p):
        step = int(rng.integers(1, 7))
        enc.write_frames(p[at:at + step])
        at += step
        if interval:
            assert enc._pending_frames < interval  # never more than one group buffered
    enc.finish()
    assert buf.getvalue() == (tmp_path / "whole.akc").read_bytes()


def test_threads_do_not_change_the_bytes(tmp_path, sequence):
    p, faces = sequence
    cache.encode(tmp_path / "a.akc", p, faces, keyframe_interval=4, threads=1)
    cache.encode(tmp_path / "b.akc", p, faces, keyframe_interval=4, threads=2)
    assert (tmp_path / "a.akc").read_bytes() == (tmp_path / "b.akc").read_bytes()


def test_groups_encoded_out_of_order_assemble_to_the_same_file(tmp_path, sequence):
    p, faces = sequence
    cache.encode(tmp_path / "a.akc", p, faces, keyframe_interval=8)
    buf = io.BytesIO()
    enc = cache.Encoder(buf, faces, p.shape[1], bounding_box(p), keyframe_interval=8)
    tables = enc.tables
    q = quantize.quantize(p, enc.grid)[:, tables.t.order].transpose(1, 0, 2)
    starts = list(range(0, len(p), 8))
    payloads = {s: cache.encode_group(q[:, s:s + 8], s, tables) for s in reversed(starts)}
    for s in starts:
        enc.writer.add_group(payloads[s], s, min(8, len(p) - s))
    enc.writer.finish()
    assert buf.getvalue() == (tmp_path / "a.akc").read_bytes()


def test_frames_outside_the_given_bounds_raise(sequence):
    p, faces = sequence
    lo, hi = bounding_box(p[:3])
    enc = cache.Encoder(io.BytesIO(), faces, p.shape[1], (lo, hi))
    with pytest.raises(InputError, match="outside the bounds"):
        enc.write_frames(p[:3] + 1.0)

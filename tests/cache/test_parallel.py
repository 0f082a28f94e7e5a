"""Parallel and streaming encoding: the bytes equal the serial encoder's however the work was split.

The serial encoder (``animkit.cache.encode``) is the reference: every test compares whole files
byte for byte, so there is no tolerance to justify. Dask runs as a LocalCluster of 2 worker
processes on loopback (no dashboard), shared by the module; every wait on it is bounded.
"""

import os
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from animkit import cache
from animkit.cache import parallel
from animkit.errors import InputError, MissingDependencyError
from animkit.math.mesh import bounding_box, vertex_normals

from ..conftest import shared_file

TIMEOUT = 40  # seconds: bounds every Dask wait, so a broken cluster fails the test instead of hanging


def wave_sequence(frames=40, side=24, seed=0):
    """A (side x side) grid of triangles waving over time: smooth motion, open boundaries."""
    u, v = np.meshgrid(np.linspace(0, 1, side), np.linspace(0, 1, side), indexing="ij")
    t = np.arange(frames)[:, None, None] / 10.0
    height = 0.1 * np.sin(6 * u + t) * np.cos(4 * v - 0.5 * t)
    positions = np.stack(np.broadcast_arrays(u[None], v[None], height), axis=-1).reshape(frames, -1, 3)
    positions = positions + np.random.default_rng(seed).normal(0, 1e-3, positions.shape)
    i = np.arange(side - 1)[:, None] * side + np.arange(side - 1)[None, :]
    quads = np.stack([i, i + side, i + side + 1, i + 1], axis=-1).reshape(-1, 4)
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.int32)
    return positions.astype(np.float32), faces


def serial_bytes(path, positions, faces, **options):
    cache.encode(path, positions, faces, **options)
    return path.read_bytes()


def no_partial_files(folder):
    return [p.name for p in folder.iterdir() if p.name.endswith(".part")]


@pytest.mark.parametrize("options", [
    {"keyframe_interval": 8},
    {"keyframe_interval": 7, "max_error": 1e-3},       # a short last group, bits from the bound
    {"keyframe_interval": 0},                          # one group: all frames
    {"keyframe_interval": 16, "bits": 11, "spatial": "average", "temporal": "previous", "level": 3},
])
def test_local_workers_write_the_serial_bytes(tmp_path, options):
    positions, faces = wave_sequence()
    expected = serial_bytes(tmp_path / "serial.akc", positions, faces, **options)
    stats = parallel.encode_parallel(tmp_path / "par.akc", positions, faces, workers=2, **options)
    assert (tmp_path / "par.akc").read_bytes() == expected
    assert stats.file_bytes == len(expected)
    assert stats.raw_bytes == positions.nbytes


def test_normals_and_uvs_are_encoded_as_the_serial_encoder_does(tmp_path):
    positions, faces = wave_sequence(frames=20)
    normals = vertex_normals(positions, faces)
    uvs = positions[0, :, :2].copy()
    options = dict(keyframe_interval=6, normal_bits=10)
    expected = serial_bytes(tmp_path / "s.akc", positions, faces, normals=normals, uvs=uvs, **options)
    parallel.encode_parallel(tmp_path / "p.akc", positions, faces, normals=normals, uvs=uvs, workers=2,
                             **options)
    assert (tmp_path / "p.akc").read_bytes() == expected


def test_real_sequence_in_parallel_matches_serial(tmp_path):
    data = np.load(shared_file("caches", "samba.npz"))
    positions, faces = data["positions"][:20], data["faces"]  # 3 groups show what 175 frames would
    expected = serial_bytes(tmp_path / "s.akc", positions, faces, keyframe_interval=8)
    parallel.encode_parallel(tmp_path / "p.akc", positions, faces, workers=2, keyframe_interval=8)
    assert (tmp_path / "p.akc").read_bytes() == expected


def test_memory_mapped_npy_and_frame_iterator_stream_to_the_serial_bytes(tmp_path):
    positions, faces = wave_sequence()
    expected = serial_bytes(tmp_path / "s.akc", positions, faces, keyframe_interval=8)
    np.save(tmp_path / "long.npy", positions)
    parallel.encode_parallel(tmp_path / "a.akc", tmp_path / "long.npy", faces, keyframe_interval=8)
    assert (tmp_path / "a.akc").read_bytes() == expected
    # Chunks of 5 frames straddle the groups of 8: the encoder regroups them.
    chunks = (positions[i:i + 5] for i in range(0, len(positions), 5))
    parallel.encode_parallel(tmp_path / "b.akc", chunks, faces, keyframe_interval=8,
                             bounds=bounding_box(positions))
    assert (tmp_path / "b.akc").read_bytes() == expected


def test_a_cache_reader_is_a_frame_source(tmp_path):
    positions, faces = wave_sequence()
    cache.encode(tmp_path / "first.akc", positions, faces, keyframe_interval=8)
    decoded = cache.decode(tmp_path / "first.akc")
    expected = serial_bytes(tmp_path / "s.akc", decoded, faces, keyframe_interval=4)
    with cache.CacheReader(tmp_path / "first.akc") as reader:
        parallel.encode_parallel(tmp_path / "p.akc", reader, faces, keyframe_interval=4)
    assert (tmp_path / "p.akc").read_bytes() == expected


class CountingFrames:
    """A sliceable source that records how many frames were read ahead of those written."""

    def __init__(self, positions):
        self.positions, self.read, self.written, self.most_ahead = positions, 0, 0, 0

    def __len__(self):
        return len(self.positions)

    def __getitem__(self, index):
        chunk = self.positions[index]
        self.read = max(self.read, index.stop if index.stop is not None else len(self))
        self.most_ahead = max(self.most_ahead, min(self.read, len(self)) - self.written)
        return chunk

    def wrote(self, frames):
        self.written += frames


def test_groups_in_flight_are_bounded(tmp_path):
    positions, faces = wave_sequence(frames=64)
    source = CountingFrames(positions)
    lo, hi = bounding_box(positions)
    parallel.encode_parallel(tmp_path / "p.akc", source, faces, keyframe_interval=4, bounds=(lo, hi),
                             in_flight=3, progress=source.wrote)
    assert source.written == 64
    # At most in_flight groups are submitted and unwritten when the next one is read.
    assert source.most_ahead <= (3 + 1) * 4


@given(frames=st.integers(1, 9), chunk=st.integers(1, 4), seed=st.integers(0, 2**16))
def test_streaming_bounds_equal_the_whole_array_bounding_box(frames, chunk, seed):
    positions = np.random.default_rng(seed).normal(0, 10, (frames, 5, 3)).astype(np.float32)
    original = parallel.BOUNDS_CHUNK_FRAMES
    parallel.BOUNDS_CHUNK_FRAMES = chunk
    try:
        lo, hi = parallel.streaming_bounds(positions)
    finally:
        parallel.BOUNDS_CHUNK_FRAMES = original
    expect_lo, expect_hi = bounding_box(positions)
    assert np.array_equal(lo, expect_lo) and np.array_equal(hi, expect_hi)


def test_non_finite_frames_are_reported_as_the_serial_encoder_reports_them(tmp_path):
    positions, faces = wave_sequence()
    positions[29, 17, 1] = np.nan
    with pytest.raises(InputError) as serial:
        cache.encode(tmp_path / "s.akc", positions, faces)
    with pytest.raises(InputError) as par:
        parallel.encode_parallel(tmp_path / "p.akc", positions, faces, workers=2)
    assert str(par.value) == str(serial.value)
    assert "frame 29, vertex 17" in str(par.value)
    assert no_partial_files(tmp_path) == []


def test_frames_outside_given_bounds_fail_without_leaving_a_file(tmp_path):
    positions, faces = wave_sequence()
    lo, hi = bounding_box(positions[:10])
    with pytest.raises(InputError, match="outside the bounds"):
        parallel.encode_parallel(tmp_path / "p.akc", positions, faces, bounds=(lo, hi), workers=2,
                                 keyframe_interval=4)
    assert list(tmp_path.iterdir()) == []


def test_a_frame_iterator_needs_bounds():
    positions, faces = wave_sequence(frames=4)
    with pytest.raises(InputError, match="bounds="):
        parallel.encode_parallel("unused.akc", iter([positions]), faces)


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_worker_count_must_be_a_positive_integer(tmp_path, workers):
    positions, faces = wave_sequence(frames=4)
    with pytest.raises(InputError, match="workers"):
        parallel.encode_parallel(tmp_path / "p.akc", positions, faces, workers=workers)


# -- many files ---------------------------------------------------------------------------------

def write_shots(folder, count=3):
    """``count`` good .npz shots of different lengths; returns their paths."""
    paths = []
    for i in range(count):
        positions, faces = wave_sequence(frames=12 + 5 * i, seed=i)
        path = folder / f"shot{i}.npz"
        np.savez(path, positions=positions, faces=faces)
        paths.append(path)
    return paths


def write_bad_shots(folder):
    garbage = folder / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 this is not a zip archive")
    positions, faces = wave_sequence(frames=12)
    positions[7, 3, 0] = np.inf
    nan_shot = folder / "infinite.npz"
    np.savez(nan_shot, positions=positions, faces=faces)
    return garbage, nan_shot


def check_many(summary, good, bad, out, tmp_path):
    """The good shots are the serial encoder's bytes, the bad ones failed by name, no leftovers."""
    by_input = {os.path.basename(r.input): r for r in summary.results}
    for path in good:
        result = by_input[path.name]
        assert result.ok, result.message
        data = np.load(path)
        expected = serial_bytes(tmp_path / "ref.akc", data["positions"], data["faces"], keyframe_interval=8)
        assert (out / f"{path.stem}.akc").read_bytes() == expected
        assert result.file_bytes == len(expected) and result.frames == data["positions"].shape[0]
    for path in bad:
        assert not by_input[path.name].ok
        assert not (out / f"{path.stem}.akc").exists()
    assert {os.path.basename(r.input) for r in summary.failed} == {p.name for p in bad}
    assert summary.all_ok == (not bad)
    assert no_partial_files(out) == []


@pytest.fixture
def mixed_shots(tmp_path):
    """(shots folder, good .npz paths, bad .npz paths, empty output folder)."""
    shots, out = tmp_path / "shots", tmp_path / "out"
    shots.mkdir()
    out.mkdir()
    good = write_shots(shots)
    return shots, good, write_bad_shots(shots), out


@pytest.mark.parametrize("workers", [1, 2])
def test_local_many_bad_inputs_fail_alone(tmp_path, mixed_shots, workers):
    shots, good, bad, out = mixed_shots
    done = []
    summary = parallel.encode_many([str(shots / "*.npz")], out, workers=workers, keyframe_interval=8,
                                   progress=done.append)
    check_many(summary, good, bad, out, tmp_path)
    assert sum(done) == 5
    messages = {os.path.basename(r.input): r.message for r in summary.failed}
    assert "zip" in messages["garbage.npz"].lower()  # not an .npz (zip) archive
    assert "frame 7, vertex 3" in messages["infinite.npz"]


def test_a_local_worker_that_dies_is_replaced_and_its_job_rerun(tmp_path, monkeypatch):
    shots, out = tmp_path / "shots", tmp_path / "out"
    shots.mkdir()
    out.mkdir()
    good = write_shots(shots)
    marker = tmp_path / "killed-once"
    load = parallel.load_input

    def load_or_die(path):
        # Forked workers inherit this patch; the first job to load an input kills its process.
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return load(path)
        os._exit(13)

    monkeypatch.setattr(parallel, "load_input", load_or_die)
    monkeypatch.setattr(parallel.threading, "active_count", lambda: 1)  # fork, so the patch is inherited
    summary = parallel.encode_many(good, out, workers=2, keyframe_interval=8, timeout=TIMEOUT)
    assert marker.exists()
    check_many(summary, good, [], out, tmp_path)


def test_an_obj_glob_is_one_sequence_named_after_its_folder(tmp_path):
    positions, faces = wave_sequence(frames=5)
    shot = tmp_path / "walk_cycle"
    shot.mkdir()
    for i, frame in enumerate(positions):
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in frame] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
        (shot / f"frame_{i:03d}.obj").write_text("\n".join(lines) + "\n")
    pattern = str(shot / "frame_*.obj")
    assert parallel.expand_inputs([pattern]) == [pattern]
    out = tmp_path / "out"
    out.mkdir()
    summary = parallel.encode_many([pattern, write_shots(tmp_path, 1)[0]], out, workers=1)
    assert summary.all_ok, [r.message for r in summary.failed]
    assert len(cache.CacheReader(out / "walk_cycle.akc")) == 5


def test_two_inputs_with_one_output_name_are_refused(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first, second = write_shots(tmp_path / "a", 1)[0], write_shots(tmp_path / "b", 1)[0]
    with pytest.raises(InputError, match="both be written"):
        parallel.encode_many([first, second], tmp_path)


def test_unknown_codec_options_are_refused_before_any_work(tmp_path):
    with pytest.raises(InputError, match="bitz"):
        parallel.encode_many(write_shots(tmp_path, 1), tmp_path, bitz=12)


def test_without_dask_the_scheduler_option_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # makes the import fail
    with pytest.raises(MissingDependencyError, match=r"pip install 'animkit\[dask\]'"):
        parallel.connect("tcp://127.0.0.1:1")


# -- Dask ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("dask.distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, host="127.0.0.1")
    client = distributed.Client(cluster, timeout=TIMEOUT)
    client.wait_for_workers(2, timeout=TIMEOUT)
    yield client
    client.close()
    cluster.close(timeout=TIMEOUT)


def test_dask_groups_write_the_serial_bytes(tmp_path, dask_client):
    positions, faces = wave_sequence()
    expected = serial_bytes(tmp_path / "s.akc", positions, faces, keyframe_interval=8)
    parallel.encode_parallel(tmp_path / "p.akc", positions, faces, client=dask_client, keyframe_interval=8,
                             timeout=TIMEOUT)
    assert (tmp_path / "p.akc").read_bytes() == expected


def test_dask_many_bad_inputs_fail_alone(tmp_path, mixed_shots, dask_client):
    shots, good, bad, out = mixed_shots
    summary = parallel.encode_many(sorted(shots.glob("*.npz")), out, client=dask_client, keyframe_interval=8,
                                   timeout=TIMEOUT)
    check_many(summary, good, bad, out, tmp_path)


def kill_first_group_plugin(marker):
    """A worker plugin: the first group encoded anywhere kills its worker process (once, by marker).

    The kill happens inside the serial encoder's atomic write, so the dead worker leaves its
    temporary file behind: the run must still end with the right bytes and no leftovers.
    """
    from distributed.diagnostics.plugin import WorkerPlugin

    class KillFirstGroup(WorkerPlugin):
        name = "animkit-test-kill-first-group"

        def setup(self, worker):
            from animkit.cache import codec

            original = getattr(codec.encode_group, "unpatched", codec.encode_group)

            def encode_group(*args, **kwargs):
                try:
                    fd = os.open(marker, os.O_CREAT | os.O_EXCL)  # only the first caller gets it
                except FileExistsError:
                    return original(*args, **kwargs)
                os.close(fd)
                os._exit(13)

            encode_group.unpatched = original
            codec.encode_group = encode_group

        def teardown(self, worker):
            from animkit.cache import codec

            codec.encode_group = getattr(codec.encode_group, "unpatched", codec.encode_group)

    return KillFirstGroup()


def test_a_worker_killed_mid_job_is_replaced_and_the_job_rerun(tmp_path, dask_client):
    shots = tmp_path / "shots"
    shots.mkdir()
    good = write_shots(shots, 2)
    out = tmp_path / "out"
    out.mkdir()
    marker = tmp_path / "killed-once"
    plugin = kill_first_group_plugin(str(marker))
    dask_client.register_plugin(plugin)
    try:
        summary = parallel.encode_many(good, out, client=dask_client, keyframe_interval=8, timeout=TIMEOUT)
    finally:
        dask_client.unregister_worker_plugin(plugin.name)
    assert marker.exists()  # a worker really died
    check_many(summary, good, [], out, tmp_path)

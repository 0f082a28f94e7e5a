"""Encoding at studio scale: the groups of one long cache, or many caches, in parallel.

Groups of frames are independent by design (data_formats/akc.md), so a file is encoded as
``codec.encode_group`` tasks computed anywhere — inline, in local worker processes, or on a Dask
cluster — and assembled in frame order by ``container.ContainerWriter`` behind the header that
``codec.Encoder`` writes. The grid, the groups and each group's predictor choice are the serial
encoder's, so the bytes are identical to ``animkit.cache.encode`` whichever way they were made;
only the order of computation changes. Welding (akc.md §WELD) needs the vertices equal in every
frame before the first group is written: a sliceable source gets a pass over the trajectories of
frame 0's coincident vertices (nothing more without them); an iterator of chunks is not welded.

Memory: ``encode_parallel`` reads its source a group at a time (a memory-mapped .npy, any array
with frame slicing such as a CacheReader, or an iterable of frame chunks) and keeps at most
``in_flight`` groups submitted, so a long cache never has all its frames in memory.

Dask (``animkit[dask]``) is optional and imported only when a client or scheduler address is given.
"""

import collections
import concurrent.futures
import contextlib
import dataclasses
import glob
import hashlib
import inspect
import multiprocessing
import os
import threading
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from animkit.atomic import atomic_write
from animkit.errors import AnimkitError, InputError, require

from . import codec, predict, quantize, traversal
from . import weld as welding

#: Times Dask resubmits a task that raised (a worker that dies is rescheduled by Dask itself).
DEFAULT_RETRIES = 2
#: Frames read per chunk in the first (bounding-box) pass over a streamed source.
BOUNDS_CHUNK_FRAMES = 256


# -- one file, group by group -------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class GroupPlan:
    """Everything a worker needs to encode any group of one file (small; sent with each task)."""

    key: str              # digest of the connectivity (and weld): workers cache their tables under it
    faces: np.ndarray     # (T, 3) int64, the caller's
    vertex_count: int
    grid: quantize.Grid
    level: int
    normal_bits: int      # 0: no normals stored
    spatial: str
    temporal: str
    weld: object = None   # weld.Weld or None


_TABLES = collections.OrderedDict()  # per worker process: plan key → predict.SpatialTables
_TABLES_KEPT = 4


def _table_key(plan, attributes):
    return plan.key + ("/attributes" if attributes and plan.weld is not None else "")


def _tables(plan, *, attributes=False):
    """The positions' tables (over the welded triangles when welded), or with ``attributes`` the
    normals' (over the caller's triangles)."""
    # Building the traversal costs about as much as encoding a few frames: once per process and mesh.
    key = _table_key(plan, attributes)
    tables = _TABLES.get(key)
    if tables is None:
        if plan.weld is not None and not attributes:
            built = traversal.build(plan.weld.coded_faces(plan.faces), plan.weld.coded_count)
        else:
            built = traversal.build(plan.faces, plan.vertex_count)
        tables = predict.SpatialTables(built)
        _TABLES[key] = tables
        while len(_TABLES) > _TABLES_KEPT:
            _TABLES.popitem(last=False)
    return tables


def encode_group_task(plan, first_frame, positions, normals=None):
    """GRUP payload of frames ``first_frame ...`` (n, V, 3): the serial encoder's steps for one group."""
    q = quantize.quantize(positions, plan.grid, first_frame=first_frame)
    if plan.weld is not None:
        plan.weld.check_frames(q, first_frame)
        q = plan.weld.coded_frames(q)
    tables = _tables(plan)
    oct_q = None
    if plan.normal_bits:
        normals = np.asarray(normals)
        quantize.first_non_finite(normals, "normals", first_frame)
        oct_q = codec.rank_major(quantize.octahedral_encode(normals, plan.normal_bits),
                                 _tables(plan, attributes=True))
    return codec.encode_group(codec.rank_major(q, tables), first_frame, tables, level=plan.level,
                              normals=oct_q, spatial=plan.spatial, temporal=plan.temporal)


class _FrameSource:
    """Frames of a sequence read by range: an array-like (sliceable by frame) or chunk iterator."""

    def __init__(self, source, what):
        self.what = what
        if isinstance(source, (str, os.PathLike)):
            path = os.fspath(source)
            if not path.lower().endswith(".npy"):
                raise InputError(f"{what}: a path must be a .npy file (memory-mapped); load an .npz or "
                                 f"OBJ sequence with animkit.io.meshes.load_sequence, got {path!r}")
            try:
                source = np.load(path, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise InputError(f"{what}: cannot memory-map {path!r} ({exc})") from None
        self.sliceable = hasattr(source, "__getitem__") and hasattr(source, "__len__")
        self.source = source
        self.frame_count = len(source) if self.sliceable else None
        if self.sliceable and self.frame_count < 1:
            raise InputError(f"{what}: expected at least one frame, got none")
        self._iterator = None if self.sliceable else iter(source)
        self._buffer, self._buffered = [], 0
        self.vertex_count = None

    def _check(self, chunk):
        chunk = np.asarray(chunk)
        if chunk.ndim == 2:
            chunk = chunk[None]
        if chunk.ndim != 3 or chunk.shape[2] != 3 or chunk.shape[1] < 1 or chunk.dtype.kind not in "fiu":
            raise InputError(f"{self.what}: expected frames of shape (F, V, 3) of real numbers, got "
                             f"{chunk.dtype} {chunk.shape}")
        if self.vertex_count is None:
            self.vertex_count = chunk.shape[1]
        elif chunk.shape[1] != self.vertex_count:
            raise InputError(f"{self.what}: expected {self.vertex_count} vertices per frame, got {chunk.shape[1]}")
        return chunk

    def ranges(self, size):
        """(first frame, (n, V, 3) array) for consecutive ranges of ``size`` frames (the last shorter)."""
        if self.sliceable:
            for start in range(0, self.frame_count, size):
                yield start, self._check(self.source[start:start + size])
            return
        start = 0
        for chunk in self._iterator:
            chunk = self._check(chunk)
            self._buffer.append(chunk)
            self._buffered += chunk.shape[0]
            while self._buffered >= size:
                yield start, self._take(size)
                start += size
        if self._buffered:
            yield start, self._take(self._buffered)

    def _take(self, size):
        data = np.concatenate(self._buffer) if len(self._buffer) > 1 else self._buffer[0]
        rest = data[size:]
        self._buffer, self._buffered = ([rest], rest.shape[0]) if rest.shape[0] else ([], 0)
        return data[:size]


def streaming_bounds(source, *, what="positions"):
    """(lo, hi) float64 over every frame of a sliceable source, a chunk at a time.

    Equal to animkit.math.mesh.bounding_box of the whole array (min and max are exact), and
    non-finite input is reported as the serial encoder reports it (first bad frame and vertex).
    """
    frames = _FrameSource(source, what)
    if not frames.sliceable:
        raise InputError(f"{what}: an iterator of frames can be read only once; pass bounds=(lo, hi) "
                         f"or a sliceable array (np.load(..., mmap_mode='r'))")
    lo = hi = None
    for start, chunk in frames.ranges(BOUNDS_CHUNK_FRAMES):
        quantize.first_non_finite(chunk, what, start)
        flat = chunk.reshape(-1, 3)
        c_lo, c_hi = flat.min(0).astype(np.float64), flat.max(0).astype(np.float64)
        lo = c_lo if lo is None else np.minimum(lo, c_lo)
        hi = c_hi if hi is None else np.maximum(hi, c_hi)
    return lo, hi


class _Inline:
    """The executor of workers=1: compute on submit, in this process."""

    def submit(self, fn, *args):
        future = concurrent.futures.Future()
        try:
            future.set_result(fn(*args))
        except BaseException as exc:  # surfaces at .result(), as from a pool
            future.set_exception(exc)
        return future

    def shutdown(self):
        pass


class _DaskSubmitter:
    def __init__(self, client, retries):
        self.client, self.retries = client, retries

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, retries=self.retries, pure=False)

    def shutdown(self):
        pass


def _executor(workers, client, retries):
    if client is not None:
        return _DaskSubmitter(client, retries)
    if workers == 1:
        return _Inline()
    return _process_pool(workers)


def _check_workers(workers):
    if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool) or workers < 1:
        raise InputError(f"workers: expected an integer >= 1, got {workers!r}")
    return int(workers)


def _process_pool(workers):
    # Processes, not threads: measured on 2 cores, zstd-19 + NumPy group encoding scales better
    # in processes (animkit/bench/parallel.py times both). Fork is the fastest start and needs no
    # `if __name__ == "__main__"` guard in scripts, but forking a process that runs other threads
    # (a Dask client, say) can deadlock the child: then a fork server starts the workers.
    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("fork")
    else:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["animkit.cache.parallel"])
    return concurrent.futures.ProcessPoolExecutor(int(workers), mp_context=context)


def encode_parallel(path, positions_or_reader, faces, *, workers=1, client=None, bits=16,
                    keyframe_interval=32, max_error=None, level=codec.DEFAULT_LEVEL, normals=None,
                    normal_bits=codec.DEFAULT_NORMAL_BITS, uvs=None, spatial="auto", temporal="auto",
                    bounds=None, in_flight=None, retries=DEFAULT_RETRIES, timeout=None, weld=True, progress=None):
    """Encode like ``animkit.cache.encode(..., weld=False)`` (same options, same bytes), its
    groups in parallel.

    ``positions_or_reader``: an (F, V, 3) array, a memory-mapped .npy (array or path), any object
    sliceable by frame with ``len()`` (e.g. a CacheReader), or an iterable of (n, V, 3) chunks
    (then ``bounds=(lo, hi)`` is required: the grid must be fixed before the first group).
    Without ``bounds`` a first pass computes the box a chunk at a time. ``normals`` is a source of
    the same kind, frame-aligned with the positions, or None. ``workers`` local processes (1:
    this process), or ``client`` a dask.distributed Client. At most ``in_flight`` groups (default
    2 × workers) are read and not yet written, which bounds memory. ``timeout`` (seconds) bounds
    the wait for each group. ``weld`` as ``encode``'s (a sliceable source only: an iterator of
    chunks is read once, so it is not welded). ``progress`` is called with the number of frames
    written. Returns codec.EncodeStats.
    """
    start_time = time.perf_counter()
    if client is None:
        workers = _check_workers(workers)
    if bounds is None:
        bounds = streaming_bounds(positions_or_reader)
    lo, hi = (np.asarray(b, dtype=np.float64).reshape(-1) for b in bounds)
    if max_error is not None:
        bits = quantize.bits_for_error(lo, hi, max_error)
    quantize.check_bits(bits)
    frames = _FrameSource(positions_or_reader, "positions")
    normal_frames = _FrameSource(normals, "normals") if normals is not None else None
    found = streaming_weld(frames, quantize.grid_for(lo, hi, bits)) if weld and frames.sliceable else None
    if in_flight is None:
        in_flight = 2 * (_cluster_size(client) if client is not None else workers)
    if not isinstance(in_flight, (int, np.integer)) or in_flight < 1:
        raise InputError(f"in_flight: expected an integer >= 1, got {in_flight!r}")
    with atomic_write(path) as handle:
        encoder = None
        pending = collections.deque()  # (future, first frame, frame count), in frame order
        executor = _executor(workers, client, retries)
        try:
            for first, chunk, nrm in _groups(frames, normal_frames, keyframe_interval):
                if encoder is None:
                    # The serial encoder's own constructor writes HEAD, FACE and UVS_: the same bytes.
                    encoder = codec.Encoder(handle, faces, chunk.shape[1], (lo, hi), bits=bits,
                                            keyframe_interval=keyframe_interval, level=level,
                                            normals=normals is not None, normal_bits=normal_bits,
                                            uvs=uvs, spatial=spatial, temporal=temporal, weld=found,
                                            threads=1)  # no thread alive when worker processes fork
                    plan = _plan(encoder, normal_bits if normals is not None else 0)
                while len(pending) >= in_flight:
                    _write_next(encoder, pending, progress, timeout)
                pending.append((executor.submit(encode_group_task, plan, first, chunk, nrm), first,
                                chunk.shape[0]))
            while pending:
                _write_next(encoder, pending, progress, timeout)
        except BaseException:
            for future, _, _ in pending:
                future.cancel()
            raise
        finally:
            executor.shutdown()
        if encoder is None:
            raise InputError("positions: no frames were given")
        size = encoder.finish()
    raw = encoder.frames_written * encoder.vertex_count * 12
    return codec.EncodeStats(str(path), size, raw, encoder.grid.bits, encoder.grid.error_bound(),
                             time.perf_counter() - start_time)


def streaming_weld(frames, grid):
    """welding.find over a sliceable _FrameSource, reading frame 0 and then, only when some of
    its vertices coincide, their columns a chunk of frames at a time (the same Weld)."""
    first = frames.source[:1]
    found = welding.candidates(quantize.quantize(frames._check(first), grid)[0])
    if found is None:
        return None
    # Whole chunks quantized (a bad value is named by its own vertex), the candidates kept.
    trajectories = np.concatenate([quantize.quantize(chunk, grid, first_frame=start)[:, found]
                                   for start, chunk in frames.ranges(BOUNDS_CHUNK_FRAMES)])
    return welding.from_trajectories(found, trajectories, frames.vertex_count)


def _cluster_size(client):
    return max(1, len(client.scheduler_info().get("workers", {})))


def _groups(frames, normal_frames, keyframe_interval):
    if not isinstance(keyframe_interval, (int, np.integer)) or keyframe_interval < 0:
        raise InputError(f"keyframe_interval: expected an integer >= 0, got {keyframe_interval!r}")
    if keyframe_interval == 0:  # one group: all frames at once, as the serial encoder does
        size = frames.frame_count if frames.sliceable else 2**31
    else:
        size = int(keyframe_interval)
    normal_ranges = normal_frames.ranges(size) if normal_frames is not None else None
    for first, chunk in frames.ranges(size):
        nrm = None
        if normal_ranges is not None:
            _, nrm = next(normal_ranges, (None, None))
            if nrm is None or nrm.shape != chunk.shape:
                raise InputError(f"normals: expected frames of shape {chunk.shape} at frame {first}, got "
                                 f"{None if nrm is None else nrm.shape}")
        yield first, chunk, nrm


def _plan(encoder, normal_bits):
    faces = np.ascontiguousarray(encoder.faces, dtype=np.int64)
    digest = hashlib.blake2b(faces.tobytes(), digest_size=16)
    digest.update(str(encoder.vertex_count).encode())
    if encoder.weld is not None:
        digest.update(encoder.weld.duplicates.tobytes() + encoder.weld.representatives.tobytes())
    plan = GroupPlan(digest.hexdigest(), faces, encoder.vertex_count, encoder.grid, encoder.level,
                     normal_bits, encoder.spatial, encoder.temporal, encoder.weld)
    # The encoder built the tables already: inline tasks, and workers forked from here, reuse them.
    _TABLES[_table_key(plan, False)] = encoder.tables
    _TABLES[_table_key(plan, True)] = encoder.attribute_tables
    return plan


def _write_next(encoder, pending, progress, timeout):
    future, first, count = pending.popleft()
    encoder.add_encoded_group(future.result(timeout=timeout), first, count)
    if progress is not None:
        progress(count)


# -- many files -----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class JobResult:
    """The outcome of encoding one input: ``ok`` with sizes, or the message that failed it."""

    input: str
    output: str
    ok: bool
    message: str = ""
    frames: int = 0
    vertices: int = 0
    raw_bytes: int = 0
    file_bytes: int = 0
    seconds: float = 0.0

    @property
    def ratio(self):
        return self.raw_bytes / self.file_bytes if self.file_bytes else 0.0


@dataclasses.dataclass(frozen=True)
class EncodeSummary:
    """Per input, in the order given: what was written or why it failed."""

    results: tuple
    seconds: float

    @property
    def succeeded(self):
        return tuple(r for r in self.results if r.ok)

    @property
    def failed(self):
        return tuple(r for r in self.results if not r.ok)

    @property
    def all_ok(self):
        return not self.failed


SEQUENCE_SUFFIXES = (".obj", ".ply")


def expand_inputs(patterns):
    """Inputs from paths and globs: each .npz is one input; an OBJ/PLY glob is one sequence.

    ``'shots/*.npz'`` gives one input per file; ``'shot/frame_*.obj'`` gives one input (the
    glob) whose frames are the matching files. A pattern that matches nothing raises InputError.
    """
    if isinstance(patterns, (str, os.PathLike)):
        patterns = [patterns]
    inputs = []
    for pattern in patterns:
        text = os.fspath(pattern)
        if not glob.has_magic(text):
            inputs.append(text)
            continue
        matches = sorted(glob.glob(text))
        if not matches:
            raise InputError(f"input {text!r}: matches no file")
        if all(m.lower().endswith(SEQUENCE_SUFFIXES) for m in matches):
            inputs.append(text)
        else:
            inputs.extend(matches)
    if not inputs:
        raise InputError("inputs: expected at least one .npz file or OBJ/PLY glob")
    return inputs


def output_name(input):
    """The .akc name of an input: the .npz's stem, or the folder of an OBJ/PLY sequence."""
    path = Path(os.fspath(input))
    if glob.has_magic(str(path)) or path.suffix.lower() in SEQUENCE_SUFFIXES:
        # Frames of a sequence usually share a folder named after the shot (shot/frame_0001.obj).
        folder = path.parent
        while glob.has_magic(folder.name):
            folder = folder.parent
        stem = folder.resolve().name or path.stem
    else:
        stem = path.stem
    return f"{stem}.akc"


def _outputs(inputs, out_dir):
    out_dir = Path(out_dir)
    if out_dir.suffix.lower() == ".akc" and not out_dir.is_dir():
        if len(inputs) != 1:
            raise InputError(f"out_dir {str(out_dir)!r}: one .akc file can hold one input, got {len(inputs)}; "
                             f"give a folder")
        return [out_dir]
    if not out_dir.is_dir():
        raise InputError(f"out_dir {str(out_dir)!r}: not an existing folder")
    outputs, seen = [], {}
    for item in inputs:
        out = out_dir / output_name(item)
        if out in seen:
            raise InputError(f"inputs {seen[out]!r} and {item!r} would both be written to {str(out)!r}; "
                             f"encode them into different folders")
        seen[out] = item
        outputs.append(out)
    return outputs


def stored_attributes(seq, normals, uvs, what):
    # Which normals/UVs to store, as `animkit encode` decides it (None: when the input has them).
    from animkit.math.mesh import vertex_normals

    positions = seq["positions"]
    stored_normals = None
    if normals or (normals is None and "normals" in seq):
        stored_normals = seq.get("normals")
        if stored_normals is None:
            stored_normals = vertex_normals(positions, seq["faces"])
        elif stored_normals.ndim == 2:
            stored_normals = np.broadcast_to(stored_normals, positions.shape)
    stored_uvs = None
    if uvs or (uvs is None and "uvs" in seq):
        if "uvs" not in seq:
            raise InputError(f"uvs: {what} has no UVs")
        stored_uvs = seq["uvs"]
        if stored_uvs.ndim == 3:
            if not (stored_uvs == stored_uvs[:1]).all():
                raise InputError(f"uvs: {what} has UVs that change over time, which .akc does not store")
            stored_uvs = stored_uvs[0]
    return stored_normals, stored_uvs


def load_input(input):
    """The sequence of one input (animkit.io.meshes.load_sequence); a seam tests patch in workers."""
    from animkit.io import meshes

    return meshes.load_sequence(input)


def encode_file(input, output, options, *, workers=1, client=None, retries=DEFAULT_RETRIES):
    """Encode one input file to ``output``; a bad input gives a failed JobResult, never a raise.

    Unexpected errors (not AnimkitError or OSError) do raise, so that Dask retries the task.
    """
    start = time.perf_counter()
    options = dict(options)
    normals, uvs = options.pop("normals", None), options.pop("uvs", None)
    try:
        seq = load_input(input)
        stored_normals, stored_uvs = stored_attributes(seq, normals, uvs, input)
        positions = seq["positions"]
        if workers == 1 and client is None:
            stats = codec.encode(output, positions, seq["faces"], normals=stored_normals, uvs=stored_uvs,
                                 **options)
        else:
            options.pop("threads", None)  # the workers are the concurrency
            stats = encode_parallel(output, positions, seq["faces"], workers=workers, client=client,
                                    normals=stored_normals, uvs=stored_uvs, retries=retries, **options)
    except (AnimkitError, OSError) as exc:
        return JobResult(str(input), str(output), False, f"{type(exc).__name__}: {exc}",
                         seconds=time.perf_counter() - start)
    return JobResult(str(input), str(output), True, "", positions.shape[0], positions.shape[1],
                     stats.raw_bytes, stats.file_bytes, time.perf_counter() - start)


def _remove_leftovers(output):
    # A worker killed while writing cannot clean up after atomic_write: drop its temporary file.
    for leftover in output.parent.glob(f".{glob.escape(output.name)}.*.part"):
        with contextlib.suppress(FileNotFoundError):
            leftover.unlink()


def encode_many(inputs, out_dir, *, client=None, workers=1, retries=DEFAULT_RETRIES, timeout=None,
                progress=None, **codec_options):
    """Encode each input (an .npz, or an OBJ/PLY glob; globs of .npz expand) to ``out_dir/NAME.akc``.

    ``out_dir`` may instead be an .akc path when there is exactly one input.

    Work goes to ``client`` (a dask.distributed Client or a scheduler address) or to ``workers``
    local processes; one input alone is encoded group-parallel instead. A bad input fails its
    own job (its message in the summary) and the others finish; tasks that raise unexpectedly are
    retried ``retries`` times, and a worker that dies is replaced and its job run again. Outputs
    are written atomically, so a failed job leaves no file. ``codec_options`` are those of
    ``animkit.cache.encode`` with ``normals`` / ``uvs`` as True, False or None (store them when
    the input has them). ``timeout`` (seconds) bounds the whole run. ``progress`` is called with
    1 per input finished. Returns an EncodeSummary.
    """
    start = time.perf_counter()
    _check_options(codec_options)
    inputs = expand_inputs(inputs)
    outputs = _outputs(inputs, out_dir)
    own_client = isinstance(client, str)
    if own_client:
        client = connect(client)
    try:
        if len(inputs) == 1:
            results = [encode_file(inputs[0], outputs[0], codec_options, workers=workers, client=client,
                                   retries=retries)]
            if progress is not None:
                progress(1)
        elif client is not None:
            results = _many_on_dask(client, inputs, outputs, codec_options, retries, timeout, progress)
        else:
            results = _many_local(workers, inputs, outputs, codec_options, retries, timeout, progress)
    finally:
        if own_client:
            client.close()
        for out in outputs:
            _remove_leftovers(out)
    return EncodeSummary(tuple(results), time.perf_counter() - start)


def _check_options(options):
    known = set(inspect.signature(codec.encode).parameters) - {"path", "positions", "faces", "progress"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"codec options: unknown {', '.join(unknown)}; expected some of {', '.join(sorted(known))}")
    for name in ("normals", "uvs"):
        if options.get(name) not in (None, True, False):
            raise InputError(f"{name}: expected True, False or None (store when the input has them), "
                             f"got {type(options[name]).__name__}")


def connect(address, *, timeout=30):
    """A dask.distributed Client for a scheduler address (Dask is the optional animkit[dask])."""
    distributed = require("dask.distributed", feature="--scheduler", extra="dask")
    try:
        return distributed.Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise InputError(f"scheduler {address!r}: cannot connect ({exc})") from None


def _crashed(input, output, exc):
    return JobResult(str(input), str(output), False, f"{type(exc).__name__}: {exc}")


def _many_local(workers, inputs, outputs, options, retries, timeout, progress):
    workers = _check_workers(workers)
    results = [None] * len(inputs)
    if workers == 1:
        for i, (item, out) in enumerate(zip(inputs, outputs)):
            try:
                results[i] = encode_file(item, out, options)
            except Exception as exc:  # a bug, not a bad input: report it, finish the others
                results[i] = _crashed(item, out, exc)
            if progress is not None:
                progress(1)
        return results
    deadline = None if timeout is None else time.monotonic() + timeout
    attempts = [0] * len(inputs)
    todo = list(range(len(inputs)))
    while todo:
        # A worker process that dies breaks the whole pool: start a new one for the jobs it took.
        again = []
        with _process_pool(min(int(workers), len(todo))) as pool:
            futures = {pool.submit(encode_file, inputs[i], outputs[i], options): i for i in todo}
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                for future in concurrent.futures.as_completed(futures, timeout=left):
                    i = futures[future]
                    try:
                        results[i] = future.result()
                    except BrokenProcessPool as exc:
                        attempts[i] += 1
                        if attempts[i] <= retries:
                            again.append(i)
                            continue
                        results[i] = _crashed(inputs[i], outputs[i], exc)
                    except Exception as exc:  # a bug, not a bad input: report it, finish the others
                        results[i] = _crashed(inputs[i], outputs[i], exc)
                    if progress is not None:
                        progress(1)
            except concurrent.futures.TimeoutError:
                for future in futures:
                    future.cancel()
                for i in todo:
                    if results[i] is None:
                        results[i] = JobResult(inputs[i], str(outputs[i]), False, f"timed out after {timeout} s")
                return results
        todo = sorted(again)
    return results


def _many_on_dask(client, inputs, outputs, options, retries, timeout, progress):
    distributed = require("dask.distributed", feature="--scheduler", extra="dask")
    futures = {client.submit(encode_file, item, str(out), options, retries=retries, pure=False): i
               for i, (item, out) in enumerate(zip(inputs, outputs))}
    results = [None] * len(inputs)
    try:
        for future in distributed.as_completed(futures, timeout=timeout):
            i = futures[future]
            try:
                results[i] = future.result()
            except Exception as exc:  # retries exhausted, or the worker died too often (KilledWorker)
                results[i] = _crashed(inputs[i], outputs[i], exc)
            if progress is not None:
                progress(1)
    except (TimeoutError, distributed.TimeoutError):
        for future, i in futures.items():
            if results[i] is None:
                future.cancel()
                results[i] = JobResult(inputs[i], str(outputs[i]), False, f"timed out after {timeout} s")
    return results

"""`animkit bench parallel`: encoding a long cache serially, on 2 local processes and on Dask.

A shared sequence is repeated to a long one (5,000 frames; --quick: 96) and encoded
by the serial encoder (``animkit.cache.encode``, the anchor), the codec's own thread pool
(``threads=2``), ``encode_parallel`` in this process (streaming), with 2 worker processes, and on
a 2-worker Dask LocalCluster, all in the same run; every output is checked byte-identical to the
serial one. A second table measures the peak resident memory of a fresh process that encodes
sequences of growing length streaming, against the whole-array encoder.
"""

import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from animkit.bench import Table, median_time

SOURCE = "samba.npz"
FULL_FRAMES = 5000
QUICK_FRAMES = 96
ROUNDS_FULL = 3
ROUNDS_QUICK = 1


class RepeatedFrames:
    """Frames of a short sequence repeated: ``frames[i] = base[i % len(base)]``, never all in memory."""

    def __init__(self, base, frame_count):
        self.base, self.frame_count = base, int(frame_count)

    def __len__(self):
        return self.frame_count

    def __getitem__(self, index):
        start, stop, step = index.indices(self.frame_count)
        return self.base[np.arange(start, stop, step) % len(self.base)]


def _dask_client(stack, table):
    """A client of a 2-worker LocalCluster on loopback, closed with ``stack``; None without Dask."""
    try:
        import dask.distributed as distributed
    except ImportError:
        table.notes.append("dask.distributed is not installed (pip install 'animkit[dask]'): no Dask row")
        return None
    cluster = stack.enter_context(distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"))
    client = stack.enter_context(distributed.Client(cluster))
    client.wait_for_workers(2, timeout=60)
    return client


def _load(data_dir):
    path = Path(data_dir) / "caches" / SOURCE
    if not path.exists():
        return None
    data = np.load(path)
    return data["positions"], data["faces"]


def run(*, data_dir, quick, report):
    from animkit import cache
    from animkit.cache import parallel

    timing = report.add(Table(
        "parallel: encoding a long cache (same bytes every way)",
        ["method", "frames", "vertices", "seconds", "MB/s (float32)", "speed-up vs serial", "same bytes"]))
    loaded = _load(data_dir)
    if loaded is None:
        timing.notes.append(f"{Path(data_dir) / 'caches' / SOURCE} is absent: nothing measured")
        return
    base, faces = loaded
    load_before = os.getloadavg()[0]
    frames = QUICK_FRAMES if quick else FULL_FRAMES
    source = RepeatedFrames(base, frames)
    raw_mb = frames * base.shape[1] * 12 / 1e6
    whole = source[0:frames]
    rounds = ROUNDS_QUICK if quick else ROUNDS_FULL
    with tempfile.TemporaryDirectory(prefix="animkit-bench-parallel-") as tmp, \
            contextlib.ExitStack() as stack:
        tmp = Path(tmp)
        runs = {
            "serial: cache.encode threads=1": ("serial.akc", lambda out: cache.encode(out, whole, faces, threads=1)),
            "cache.encode threads=2 (threads)": ("threads.akc", lambda out: cache.encode(out, whole, faces, threads=2)),
            "encode_parallel workers=1 (streaming)":
                ("stream.akc", lambda out: parallel.encode_parallel(out, source, faces, workers=1)),
            "encode_parallel workers=2 (processes)":
                ("workers.akc", lambda out: parallel.encode_parallel(out, source, faces, workers=2)),
        }
        client = _dask_client(stack, timing)
        if client is not None:
            runs["encode_parallel on a 2-worker Dask LocalCluster"] = (
                "dask.akc", lambda out: parallel.encode_parallel(out, source, faces, client=client))
        # Rounds interleave the methods, so a change in the machine's load hits all of them alike.
        samples = {name: [] for name in runs}
        for _ in range(rounds):
            for name, (file_name, fn) in runs.items():
                samples[name].append(median_time(lambda: fn(tmp / file_name), repeat=1, warmup=0))
        expected = (tmp / "serial.akc").read_bytes()
        serial = statistics.median(samples["serial: cache.encode threads=1"])
        for name, (file_name, _) in runs.items():
            value = statistics.median(samples[name])
            same = "yes" if (tmp / file_name).read_bytes() == expected else "NO"
            timing.add(name, frames, base.shape[1], value, raw_mb / value, serial / value, same)
    timing.notes.append(f"{SOURCE} ({base.shape[0]} frames) repeated to {frames} frames; 16 bits, keyframe "
                        f"interval 32, zstd level of the codec's default; median of {rounds} interleaved round(s), "
                        f"Dask cluster start-up not timed")
    timing.notes.append("speed-up = serial seconds / method seconds, measured in this run on this machine")
    timing.notes.append(f"{os.cpu_count()} CPUs; 1-minute load average {load_before:.1f} before and "
                        f"{os.getloadavg()[0]:.1f} after the timings (speed-ups need idle cores)")
    _memory_table(report, data_dir, quick)


MEMORY_SCRIPT = """
import json, sys, numpy as np
from animkit.bench.parallel import RepeatedFrames, peak_rss_kb
from animkit import cache
from animkit.cache import parallel
mode, frames, path, out = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
data = np.load(path)
base, faces = data["positions"], data["faces"]
before = peak_rss_kb()
source = RepeatedFrames(base, frames)
# Fast settings (zstd level 1, fixed predictors): memory, not ratio, is measured here.
options = dict(level=1, spatial="parallelogram", temporal="previous")
if mode == "whole":
    cache.encode(out, source[0:frames], faces, **options)
else:
    parallel.encode_parallel(out, source, faces, workers=1, **options)
peak = peak_rss_kb()
print(json.dumps({"before_kb": before, "peak_kb": peak}))
"""


def peak_rss_kb():
    """This process's peak resident set in kB: VmHWM where /proc has it (it restarts at exec, while
    Linux carries ru_maxrss over from the parent that forked us), else ru_maxrss."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def peak_memory(mode, frames, source_path, out_path):
    """Peak RSS (MB) of a fresh Python that encodes ``frames`` frames ("whole" or "streaming"),
    and its RSS before encoding (interpreter, NumPy and the short source sequence)."""
    done = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, mode, str(frames), str(source_path), str(out_path)],
                          capture_output=True, text=True, check=True, timeout=1800)
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    return figures["peak_kb"] / 1024, figures["before_kb"] / 1024


def _memory_table(report, data_dir, quick):
    table = report.add(Table(
        "parallel: peak memory of the streaming encoder against sequence length",
        ["encoder", "frames", "float32 MB", "peak RSS MB", "RSS before encoding MB", "peak - before MB"]))
    source_path = Path(data_dir) / "caches" / SOURCE
    sizes = (96, 384) if quick else (500, 2000, 5000)
    with tempfile.TemporaryDirectory(prefix="animkit-bench-memory-") as tmp:
        vertices = None
        for frames in sizes:
            for mode in ("whole", "streaming"):
                peak, before = peak_memory(mode, frames, source_path, Path(tmp) / "m.akc")
                if vertices is None:
                    with np.load(source_path) as data:
                        vertices = data["positions"].shape[1]
                name = "cache.encode (whole array)" if mode == "whole" else "encode_parallel workers=1 (streaming)"
                table.add(name, frames, frames * vertices * 12 / 1e6, peak, before, peak - before)
    table.notes.append("peak resident set (VmHWM) of a fresh process per row; 'before' includes the interpreter, NumPy and the "
                       f"{SOURCE} frames the repeated sequence is drawn from; zstd level 1 and fixed predictors "
                       "keep these runs short (the memory of a group does not depend on them)")

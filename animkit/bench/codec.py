"""`animkit bench codec`: the .akc codec against the tools users have today, in the same run.

Per sequence (horse first 24 frames — its 48 frames are two identical cycles, so 24 is the fair
figure —, horse 48, samba, and CesiumMan's 48-frame bake: a smooth glTF character whose UV seams
split its vertices, so it is welded) and setting (bits 11, 14, 16; each predictor forced; keyframe
interval 8, 32, 0): ratio (raw float32 bytes / file bytes), max error as a fraction of the
bounding-box diagonal, encode and decode MB/s of raw float32. Anchors on the same grid: zstd-19 of
the raw float32; frame deltas + zigzag + byte planes + zstd-19; meshoptimizer's vertex codec on
the quantized frame deltas + zstd-19; Draco per frame (connectivity in every frame). The goals of
issue 4 are checked in a summary table: ratio ≥ 1.5× the best anchor, ≥ 10× raw on smooth
sequences, decode ≥ 0.5× zstd's decompression speed of the raw float32, encode ≥ 10 MB/s.
"""

import importlib
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import zstandard

from animkit import cache
from animkit.bench import Table, interleaved_medians, median_time
from animkit.bench.plots import scatter
from animkit.cache import entropy, quantize
from animkit.cache.codec import DEFAULT_LEVEL, default_threads
from animkit.math.mesh import bounding_box

ANCHOR_LEVEL = 19
#: Decode timings are medians of at least this many runs, --quick included.
DECODE_REPEAT = 5
#: The goals table's encode columns alternate the thread counts this many times (at least): with
#: 3, one disturbed run on the shared machine moved a median by a third.
GOAL_ENCODE_ROUNDS = 5
PREDICTORS = [(t, s) for t in ("intra", "previous", "extrapolate") for s in ("none", "average", "parallelogram", "rigid")]


def _optional(name):
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


def cesium_man(data_dir):
    """CesiumMan baked by animkit.io.usd (48 frames, 3273 vertices) and its triangles, or (None,
    why it is skipped): it needs usd-core and the shared file."""
    path = Path(data_dir) / "usd" / "CesiumMan.usdz"
    if not path.exists():
        return None, f"cesium-48 skipped: {path} is absent"
    try:
        from animkit.io import usd
    except ImportError as exc:
        return None, f"cesium-48 skipped: USD is not available ({exc})"
    positions = next(iter(usd.bake(path).values()))
    return (positions, np.asarray(usd.load(path).meshes[0].faces)), None


def sequences(data_dir, quick):
    """(name, positions, faces) of every sequence found, and notes on those skipped."""
    path = Path(data_dir) / "caches"
    out, notes = [], []
    horse, samba = path / "horse_gallop.npz", path / "samba.npz"
    if horse.exists():
        d = np.load(horse)
        out.append(("horse-24", d["positions"][:24], d["faces"]))
        if not quick:
            out.append(("horse-48", d["positions"], d["faces"]))
    if samba.exists():
        d = np.load(samba)
        out.append(("samba" if not quick else "samba-48", d["positions"] if not quick else d["positions"][:48],
                    d["faces"]))
    cesium, why = cesium_man(data_dir)
    if cesium is not None:
        out.append(("cesium-48", *cesium))
    else:
        notes.append(why)
    return out, notes


class Measure:
    """Times and errors of one method on one sequence (MB/s are of the raw float32 stream)."""

    def __init__(self, positions, repeat):
        self.p = positions
        self.raw = positions.nbytes
        lo, hi = bounding_box(positions)
        self.diagonal = float(np.linalg.norm(hi - lo))
        self.repeat = repeat

    def row(self, encode, decode):
        """encode() → size in bytes; decode() → positions or None when the method cannot say."""
        start = time.perf_counter()
        size = encode()
        t_enc = time.perf_counter() - start
        if self.repeat > 1:
            t_enc = median_time(encode, repeat=self.repeat, warmup=0)
        out = decode()  # also the warm-up of the timed runs
        # Decoding takes milliseconds: one sample on a shared machine is noise, so the decode
        # side (animkit and anchors alike) is always a median of several runs.
        t_dec = median_time(decode, repeat=max(self.repeat, DECODE_REPEAT), warmup=0)
        err = float("nan") if out is None else float(np.abs(out.astype(np.float64) - self.p).max()) / self.diagonal
        return self.raw / size, err, self.raw / t_enc / 1e6, self.raw / t_dec / 1e6


def interleaved_mb(m, calls, rounds):
    """MB/s (of the raw float32) of each call, their runs alternated round by round and the
    medians taken, so that a shared machine's changing load falls on all of them alike."""
    return [m.raw / t / 1e6 for t in interleaved_medians(calls, rounds, warmup=0)]


def interleaved_decode_mb(m, methods, rounds=3 * DECODE_REPEAT):
    """Decode MB/s of each (encode, decode) pair (encoded first), interleaved_mb."""
    for enc, _ in methods:
        enc()
    return interleaved_mb(m, [dec for _, dec in methods], rounds)


def grid_of(positions, bits):
    lo, hi = bounding_box(positions)
    grid = quantize.grid_for(lo, hi, bits)
    return grid, quantize.quantize(positions, grid)


def anchor_zstd_raw(m):
    blob = {}

    def enc():
        blob["z"] = zstandard.ZstdCompressor(level=ANCHOR_LEVEL).compress(m.p.tobytes())
        return len(blob["z"])

    def dec():
        return np.frombuffer(zstandard.ZstdDecompressor().decompress(blob["z"]), np.float32).reshape(m.p.shape)

    return enc, dec


def anchor_delta_planes(m, bits):
    grid, q = grid_of(m.p, bits)
    blob = {}

    def enc():
        d = np.diff(q, axis=0, prepend=0).reshape(-1, 3)
        data, planes = entropy.to_planes(d)
        blob["z"], blob["planes"] = zstandard.ZstdCompressor(level=ANCHOR_LEVEL).compress(data), planes
        return len(blob["z"])

    def dec():
        raw = zstandard.ZstdDecompressor().decompress(blob["z"])
        d = entropy.from_planes(raw, blob["planes"], (q.size // 3, 3)).reshape(q.shape)
        return quantize.dequantize(np.cumsum(d, axis=0), grid)

    return enc, dec


def anchor_meshopt(m, bits, meshopt):
    grid, q = grid_of(m.p, bits)
    v = q.shape[1]
    blob = {}

    def enc():
        # Frame deltas wrap modulo 2^16 (lossless for grids of <= 16 bits); the vertex codec
        # wants a multiple of 4 bytes per vertex, so xyz are padded with a zero channel.
        d = np.diff(q, axis=0, prepend=0).astype(np.uint16)
        padded = np.zeros((q.shape[0], v, 4), np.uint16)
        padded[..., :3] = d
        frames = [meshopt.encode_vertex_buffer(padded[f], v, 8) for f in range(q.shape[0])]
        blob["sizes"] = [len(f) for f in frames]
        blob["z"] = zstandard.ZstdCompressor(level=ANCHOR_LEVEL).compress(b"".join(frames))
        return len(blob["z"]) + 4 * len(frames)  # + a frame size table

    def dec():
        raw = zstandard.ZstdDecompressor().decompress(blob["z"])
        at, out = 0, []
        for size in blob["sizes"]:
            # Not dtype=: meshoptimizer 0.26's Python wrapper then allocates vertex_count elements
            # instead of bytes and overruns its buffer; the default float32 view is reinterpreted.
            decoded = meshopt.decode_vertex_buffer(v, 8, raw[at:at + size])
            out.append(np.ascontiguousarray(decoded).view(np.uint16).reshape(v, 4)[:, :3])
            at += size
        d = np.stack(out).astype(np.int64)
        return quantize.dequantize(np.cumsum(d, axis=0) & 0xFFFF, grid)

    return enc, dec


def anchor_draco(m, faces, bits, draco):
    blob = {}

    def enc():
        blob["frames"] = [draco.encode(frame, faces, quantization_bits=bits, compression_level=7)
                          for frame in m.p]
        return sum(len(b) for b in blob["frames"])

    def dec():
        for b in blob["frames"]:
            draco.decode(b)
        return None  # Draco reorders vertices: its error is its grid's half step, not measured here

    return enc, dec


def animkit_method(m, faces, folder, threads=None, **options):
    """(encode, decode) of animkit with ``threads`` (None: the library default) on both sides."""
    path = Path(folder) / f"bench_{threads}.akc"

    def enc():
        cache.encode(path, m.p, faces, threads=threads, **options)
        return path.stat().st_size

    def dec():
        return cache.decode(path, threads=threads)

    return enc, dec



def run(*, data_dir, quick, report):
    meshopt, draco = _optional("meshoptimizer"), _optional("DracoPy")
    repeat = 1 if quick else 3
    seqs, skipped = sequences(data_dir, quick)
    columns = ["sequence", "method", "bits", "predictor", "keyframe interval", "ratio",
               "max error / diagonal", "encode MB/s", "decode MB/s"]
    main = Table("codec: animkit vs anchors (same grid, same run)", columns)
    sweep = Table("codec: predictors and keyframe intervals (16 bits)", columns)
    goals = Table("codec: issue 4 goals (16 bits, keyframe interval 32)",
                  ["sequence", "animkit ratio", "best anchor", "anchor ratio", "× best anchor (goal ≥ 1.5)",
                   "ratio vs raw (goal ≥ 10 smooth)", "ratio unwelded (2.0)", "ratio, one group", "decode MB/s",
                   "zstd raw decompress MB/s",
                   "decode / zstd (goal ≥ 0.5)", "encode MB/s (goal ≥ 10)", "decode / zstd, 1 thread",
                   "encode MB/s, 1 thread"])
    threads = default_threads()
    if not seqs:
        main.notes.append(f"no sequences found under {Path(data_dir) / 'caches'}")
    goals.notes += skipped
    if meshopt is None or draco is None:
        main.notes.append("meshoptimizer and/or DracoPy missing: install animkit[bench] for every anchor")
    bits_list = (16,) if quick else (11, 14, 16)
    plot = {}
    with tempfile.TemporaryDirectory() as folder:
        for name, p, faces in seqs:
            m = Measure(p, repeat)
            results = {}
            for bits in bits_list:
                methods = {"animkit": animkit_method(m, faces, folder, bits=bits, keyframe_interval=32,
                                                     level=DEFAULT_LEVEL),
                           "delta+planes+zstd19": anchor_delta_planes(m, bits)}
                if meshopt is not None:
                    methods["meshopt(delta)+zstd19"] = anchor_meshopt(m, bits, meshopt)
                if draco is not None:
                    methods["draco/frame cl7"] = anchor_draco(m, faces, bits, draco)
                if bits == 16:
                    methods["zstd19 raw float32"] = anchor_zstd_raw(m)
                    # The speed end of the trade-off: same predictors, zstd level 3.
                    methods["animkit --level 3"] = animkit_method(m, faces, folder, bits=16, keyframe_interval=32,
                                                                  level=3)
                for method, (enc, dec) in methods.items():
                    ratio, err, e_mb, d_mb = m.row(enc, dec)
                    shown_bits = "-" if method.startswith("zstd19 raw") else bits
                    is_ours = method.startswith("animkit")
                    main.add(name, method, shown_bits, "auto" if is_ours else "-", 32 if is_ours else "-",
                             ratio, err, e_mb, d_mb)
                    results[(method, bits)] = (ratio, err, e_mb, d_mb)
                    if not method.startswith("zstd19 raw"):  # lossless: no point on a log error axis
                        grid_err = err if err == err else 0.5 / (2**bits - 1)
                        plot.setdefault(name, {}).setdefault(method, []).append((grid_err, ratio))
            predictors = [("auto", "auto")] + ([] if quick else PREDICTORS)
            for temporal, spatial in predictors:
                for interval in ((8, 32, 0) if (temporal, spatial) == ("auto", "auto") else (32,)):
                    enc, dec = animkit_method(m, faces, folder, bits=16, keyframe_interval=interval,
                                              temporal=temporal, spatial=spatial)
                    sweep.add(name, "animkit", 16, f"{temporal}+{spatial}", interval, *m.row(enc, dec))
            ours = results[("animkit", 16)]
            anchors = {k[0]: v for k, v in results.items() if k[1] == 16 and not k[0].startswith("animkit")}
            best = max(anchors, key=lambda k: anchors[k][0])
            goal_methods = [animkit_method(m, faces, folder, threads=t, bits=16, keyframe_interval=32,
                                           level=DEFAULT_LEVEL) for t in (threads, 1)]
            ours_dec, serial_dec, zstd_dec = interleaved_decode_mb(m, goal_methods + [anchor_zstd_raw(m)])
            ours_enc, serial_enc = interleaved_mb(m, [enc for enc, _ in goal_methods], max(GOAL_ENCODE_ROUNDS, repeat))
            unwelded = m.raw / animkit_method(m, faces, folder, bits=16, keyframe_interval=32, weld=False)[0]()
            one_group = m.raw / animkit_method(m, faces, folder, bits=16, keyframe_interval=0)[0]()
            goals.add(name, ours[0], best, anchors[best][0], ours[0] / anchors[best][0], ours[0], unwelded, one_group,
                      ours_dec, zstd_dec, ours_dec / zstd_dec, ours_enc, serial_dec / zstd_dec, serial_enc)
    main.notes += [
        "ratio = raw float32 bytes / compressed bytes (animkit: the whole file, connectivity included; "
        "meshopt and delta anchors: vertex data only; Draco: connectivity in every frame)",
        "max error / diagonal is measured against the input; Draco's is not measured (it reorders vertices)",
        f"animkit zstd level {DEFAULT_LEVEL} (tuned for residual planes, entropy.RESIDUAL_LEVELS); anchors zstd "
        f"level {ANCHOR_LEVEL}; encode: medians of {repeat} run(s), decode: of {max(repeat, DECODE_REPEAT)}",
        "animkit's times are whole files: encode writes the file (atomically, fsync), decode opens it and builds "
        "the traversal; the anchors work in memory",
    ]
    goals.notes += ["horse-48 repeats its 24-frame cycle exactly; horse-24 is the fair horse figure",
                    "ratio unwelded: the same encode with weld=False (a 2.0 file); on a mesh without coincident "
                    "vertices (horse, samba) it is the same file, on cesium-48 the weld's gain; ratio, one group: "
                    "keyframe interval 0",
                    f"decode columns: animkit's whole-file decode and the zstd anchor's decompression alternated "
                    f"{3 * DECODE_REPEAT} times, medians (the other tables time each method on its own); encode "
                    f"columns: {threads} thread(s) and 1 thread alternated {max(GOAL_ENCODE_ROUNDS, repeat)} times, medians",
                    f"animkit threads: {threads} (codec.default_threads(), os.cpu_count() = {os.cpu_count()}) in "
                    "every table, except the '1 thread' columns (threads=1); zstd's decompression (anchor) is "
                    "single-threaded",
                    "with threads, decode reads, checks and decompresses groups on a worker thread ahead of their "
                    "reconstruction (the first two beside the FACE decode and traversal), reconstructs whole groups "
                    "two at a time, one per thread (samba-48, cesium-48: 32 + 16 frames), and splits the frames of "
                    "a group read alone (horse-24) between the threads after a serial keyframe pass; "
                    "single-threaded still: the FACE decode, the traversal and each keyframe",
                    "with threads, encode compresses a group's positions stream (about 55% of its CPU) in zstd's "
                    "multi-threaded mode (jobs of >= 512 KiB cut by size alone: a stream of over 512 KiB on both "
                    "threads, e.g. horse-24's 1.8 MB as two equal jobs), codes the FACE chunk beside the "
                    "bounding-box pass and scores the rigid predictor beside the others; single-threaded still: the "
                    "bounding box, traversal, quantization and residuals (about a quarter of horse-24's encode), "
                    "and a stream under 512 KiB"]
    for table in (goals, main, sweep):
        report.add(table)
    if _optional("matplotlib") is None:
        return
    for name, series in plot.items():
        path = report.plot_path(f"codec_ratio_vs_error_{name}")
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        scatter(path, series, xlabel="max error / bbox diagonal (Draco: grid half step / extent)",
                ylabel="ratio (raw float32 / compressed)", title=f"codec on {name}: ratio against error",
                logx=True, lines=True)

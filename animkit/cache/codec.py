"""Encoding and decoding of .akc files: groups of frames, whole files, and a streaming encoder.

A group is encoded by the pure function ``encode_group`` (quantized frames in → GRUP payload
bytes out), so groups can be encoded in any order, in threads or on other machines, and the file
assembled by ``ContainerWriter`` is byte-identical however it was produced. ``Encoder`` streams:
it takes frames in chunks of any size and never holds more than one group, but it needs the
bounding box up front (the grid must be fixed before the first group is written); ``encode``
computes the box from the whole array it is given.
"""

import contextlib
import dataclasses
import struct
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from animkit import native
from animkit.atomic import atomic_write
from animkit.errors import FormatError, InputError
from animkit.math.mesh import bounding_box

from . import container, entropy, predict, quantize, traversal
from . import weld as welding
from .faces import encode_faces

#: zstd level: 16, which entropy.compress_residuals tunes for the residual planes (stock 16 gave
#: smaller files than 17 and 19 on the shared horse and samba; 9-12 are 1.5-3% larger).
DEFAULT_LEVEL = 16
DEFAULT_NORMAL_BITS = 12
UV_BITS = 16
#: The encoder scores predictors on at most this many motion frames of a group (evenly spaced).
SCORE_FRAMES = 8

GROUP_HEAD = struct.Struct("<II3B3BBB")  # first frame, frame count, key modes, motion modes, planes, normal planes
STREAM_LEN = struct.Struct("<Q")
UV_HEAD = struct.Struct("<B2d2ddB")      # uv bits, lo[2], hi[2], step, planes

#: The compiled group decoder and dequantizer (animkit/native/_codec.c), or None (NumPy path).
_native = native.load("_codec")


#: Threads a decode (or encode) uses unless told (animkit.native.default_threads).
default_threads = native.default_threads


def check_level(level):
    if not isinstance(level, (int, np.integer)) or not 1 <= level <= 22:
        raise InputError(f"level: expected a zstd level 1..22, got {level!r}")


#: ``threads`` as an int >= 1 (None: default_threads()); InputError otherwise.
check_threads = native.check_threads


SPATIAL_BY_NAME = {name: mode for mode, name in predict.SPATIAL_NAMES.items()}
TEMPORAL_BY_NAME = {name: k for k, name in predict.TEMPORAL_NAMES.items()}


def motion_code(order, spatial):
    return order * 16 + spatial


def split_motion_code(code):
    return code // 16, code % 16


@dataclasses.dataclass(frozen=True)
class GroupChoice:
    """The predictors of one group, per axis: keyframe spatial modes, motion (order, spatial)."""

    key: tuple
    orders: tuple
    spatial: tuple
    #: the encoder's rigid-motion prediction errors (V, n, 3) when it chose that mode (not stored)
    rigid_errors: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)


def _resolve(name, table, what):
    if name == "auto":
        return None
    if name not in table:
        raise InputError(f"{what}: expected 'auto' or one of {', '.join(table)}, got {name!r}")
    return table[name]


INTRA = 0  # the temporal order that codes each motion frame on its own
#: An intra candidate is not scored when the keyframe's cost with its spatial mode, times the
#: scored frames, exceeds the best scored candidate by this factor on every axis: an intra frame
#: costs about what the keyframe costs (within 3% on the shared horse and samba, where intra is
#: 1.4-2.5x the best), so it cannot win, and the scoring of the encoder is a third shorter.
INTRA_HOPELESS = 1.2


def _intra_is_hopeless(estimate, options):
    best = np.min(np.stack(list(options.values())), axis=0)
    return bool((estimate > INTRA_HOPELESS * best).all())


def choose_predictors(x, tables, *, spatial="auto", temporal="auto", threads=1):
    """Pick, per axis, the predictors with the smallest estimated residual entropy.

    ``x`` is a group's quantized frames (V, n, 3), rank-major. The choice depends only on the
    group's own data, so groups stay independent and encoding stays deterministic. The rigid
    motion mode predicts all three axes together, so it is chosen for all axes or none. With
    ``threads`` > 1 the rigid candidate is scored in a second thread while this one scores the
    keyframe and the linear ones (the compiled kernels release the GIL); every score, and so the
    choice, is the same either way.
    """
    force_s = _resolve(spatial, SPATIAL_BY_NAME, "spatial")
    force_k = _resolve(temporal, TEMPORAL_BY_NAME, "temporal")
    key_candidates = predict.SPATIAL_MODES if force_s in (None, predict.SPATIAL_RIGID) else (force_s,)
    linear = predict.SPATIAL_MODES if force_s is None else tuple(m for m in (force_s,) if m != predict.SPATIAL_RIGID)
    use_rigid = force_s in (None, predict.SPATIAL_RIGID)
    k_candidates = predict.TEMPORAL_ORDERS if force_k is None else (force_k,)

    def key_choice():
        costs = {m: entropy.estimated_bits(tables.residuals(x[:, :1], (m,) * 3)) for m in key_candidates}
        return costs, tuple(int(min(costs, key=lambda m: (costs[m][a], m))) for a in range(3))

    if x.shape[1] == 1:
        return GroupChoice(key_choice()[1], (0, 0, 0), (0, 0, 0))
    # Score on a few evenly spaced motion frames.
    n = x.shape[1] - 1
    picks = np.unique(np.linspace(1, n, min(n, SCORE_FRAMES)).round().astype(int)) - 1

    def score_rigid(kernel_threads):
        err = predict.rigid_errors(tables, x, threads=kernel_threads)
        return err, {k: entropy.estimated_bits(predict.temporal_forward(err, (k,) * 3, picks)) for k in k_candidates}

    # The rigid candidate (about half the scoring work) starts first; the keyframe and the linear
    # candidates are scored meanwhile.
    pool = ThreadPoolExecutor(1) if use_rigid and threads > 1 else None
    rigid_scores = pool.submit(score_rigid, 1) if pool else None
    try:
        key_costs, key = key_choice()
        options = {}
        for k in sorted(k_candidates, key=lambda k: k == INTRA):  # intra last: it may be skipped
            y = None
            for mode in linear:
                if k == INTRA and options and _intra_is_hopeless(key_costs[mode] * picks.size, options):
                    continue
                if y is None:
                    y = predict.temporal_forward(x, (k,) * 3, picks)
                options[(k, mode)] = entropy.estimated_bits(tables.residuals(y, (mode,) * 3))
    finally:
        if pool:
            pool.shutdown(wait=True)
    chosen, total = None, np.inf
    if options:
        chosen = [min(options, key=lambda km: (options[km][a], km)) for a in range(3)]
        total = sum(options[km][a] for a, km in enumerate(chosen))
    rigid_errors = None
    if use_rigid:
        err, rigid = rigid_scores.result() if rigid_scores else score_rigid(threads)
        best = [min(rigid, key=lambda k: (rigid[k][a], k)) for a in range(3)]
        if sum(rigid[k][a] for a, k in enumerate(best)) < total:
            chosen = [(k, predict.SPATIAL_RIGID) for k in best]
            rigid_errors = err
    return GroupChoice(key, tuple(int(k) for k, _ in chosen), tuple(int(s) for _, s in chosen),
                       rigid_errors)


def group_residuals(x, tables, choice):
    """A group's residuals, rank-major: the keyframe's (V, 3) and the motion frames' (V, n-1, 3)."""
    key = tables.residuals(x[:, :1], choice.key)[:, 0]
    if x.shape[1] == 1:
        return key, x[:, 1:]
    if choice.spatial[0] == predict.SPATIAL_RIGID:
        err = choice.rigid_errors
        if err is None:
            err = predict.rigid_errors(tables, x)
        return key, predict.temporal_forward(err, choice.orders)
    return key, tables.residuals(predict.temporal_forward(x, choice.orders), choice.spatial)


def residual_stream(key, motion):
    """Keyframe (V, D) and motion (V, n-1, D) residuals → (n·V, D) in stream order: the
    keyframe's V values, then vertex-major motion (all motion frames of rank 0, then of rank 1,
    ...): a vertex's residuals are alike over time, and zstd's per-block statistics adapt better
    to them side by side. One copy of each part (the stream is the group's largest array)."""
    v, axes = key.shape
    out = np.empty((v * (1 + motion.shape[1]), axes), dtype=np.int64)
    out[:v] = key
    out[v:] = motion.reshape(-1, axes)
    return out


def stream_residuals(stream, n, v):
    """Inverse of residual_stream: (n·V, D) → (V, n, D)."""
    out = np.empty((v, n, stream.shape[1]), dtype=np.int64)
    out[:, 0] = stream[:v]
    out[:, 1:] = stream[v:].reshape(v, n - 1, stream.shape[1])
    return out


def encode_group(x, first_frame, tables, *, level=DEFAULT_LEVEL, normals=None,
                 spatial="auto", temporal="auto", threads=1):
    """One GRUP payload from a group's quantized frames ``x`` (V, n, 3) int64, rank-major.

    ``normals`` are the group's octahedral normals (V, n, 2) int64, rank-major, or None.
    ``threads`` > 1 scores predictors in two threads and compresses the normals stream while
    the positions stream is chosen and compressed; the bytes do not depend on it.
    """

    threads = predict.kernel_threads(threads, x.shape[0] * x.shape[1])

    def normal_stream():
        # Frame 0 as it is, later frames as differences to the previous frame (akc.md §Normals).
        ndata, count = entropy.to_planes(residual_stream(normals[:, 0], np.diff(normals, axis=1)))
        return entropy.compress_residuals(ndata, level, threads), count

    pool = ThreadPoolExecutor(1) if normals is not None and threads > 1 else None
    pending = pool.submit(normal_stream) if pool else None
    try:
        choice = choose_predictors(x, tables, spatial=spatial, temporal=temporal, threads=threads)
        data, planes = entropy.to_planes(residual_stream(*group_residuals(x, tables, choice)))
        stream = entropy.compress_residuals(data, level, threads)
    finally:
        if pool:
            pool.shutdown(wait=True)
    normal_part, normal_planes = b"", 0
    if normals is not None:
        nstream, normal_planes = pending.result() if pending else normal_stream()
        normal_part = STREAM_LEN.pack(len(nstream)) + nstream
    motion = tuple(motion_code(k, s) for k, s in zip(choice.orders, choice.spatial))
    head = GROUP_HEAD.pack(first_frame, x.shape[1], *choice.key, *motion, planes, normal_planes)
    return head + STREAM_LEN.pack(len(stream)) + stream + normal_part


def _read_stream(payload, at, what):
    if at + STREAM_LEN.size > len(payload):
        raise FormatError(f"{what}: stream length runs past the chunk")
    (length,) = STREAM_LEN.unpack_from(payload, at)
    at += STREAM_LEN.size
    if at + length > len(payload):
        raise FormatError(f"{what}: stream of {length} bytes runs past the chunk")
    return payload[at:at + length], at + length


@dataclasses.dataclass(frozen=True)
class DecodedGroup:
    first_frame: int
    frames: np.ndarray        # (n, V, 3) float32 positions in vertex order
    normals: np.ndarray | None  # (V, n, 2) octahedral indices, rank-major
    order: np.ndarray         # vertex of each rank
    choice: GroupChoice
    stream_bytes: dict

    def positions(self, local=slice(None)):
        """Frames ``local`` (indices within the group) as (k, V, 3) float32 in vertex order."""
        return self.frames[local]

    def octahedral(self, local=slice(None)):
        """Stored normals of frames ``local`` as (k, V, 2) octahedral indices in vertex order."""
        ranked = self.normals[:, local]
        out = np.empty((ranked.shape[1], ranked.shape[0], ranked.shape[2]), dtype=ranked.dtype)
        out[:, self.order] = ranked.transpose(1, 0, 2)
        return out


@dataclasses.dataclass(frozen=True)
class ParsedGroup:
    """A GRUP chunk with every field checked and its streams decompressed: all of a group's
    decoding that does not need the traversal (so it can run while the traversal is built)."""

    first_frame: int
    frame_count: int
    choice: GroupChoice
    planes: int
    raw: bytes                  # the positions stream's byte planes
    normals: np.ndarray | None  # (V, n, 2) octahedral indices, rank-major, checked
    stream_bytes: dict
    #: a rigid group's motion sums (3, V, n-1) for the compiled decoder (None: it computes them),
    #: taken here since they need no traversal (the reader parses while the traversal is built)
    motion_sums: np.ndarray | None = None


def decode_group(payload, header, tables, expected_first, expected_count, *, threads=1, normal_order=None):
    """Inverse of encode_group, validating every field before it allocates. The compiled decoder
    splits the group's frames between ``threads`` threads (the output does not depend on it);
    ``normal_order`` as reconstruct_group's (a welded file with normals)."""
    return reconstruct_group(parse_group(payload, header, expected_first, expected_count), header, tables,
                             threads=threads, normal_order=normal_order)


def parse_group(payload, header, expected_first, expected_count, *, motion_sums=True):
    """The first half of decode_group: header fields checked, streams decompressed (ParsedGroup).
    ``motion_sums``: also take a rigid group's motion sums for the compiled decoder, which then
    splits that work with its threads when it splits the group's frames (False: a group decoded
    on one thread, which takes each rank's sums as it decodes it, in its caches)."""
    what = f"GRUP at frame {expected_first}"
    if len(payload) < GROUP_HEAD.size:
        raise FormatError(f"{what}: chunk too short")
    first, n, *modes = GROUP_HEAD.unpack_from(payload)
    key, motion, planes, normal_planes = tuple(modes[0:3]), tuple(modes[3:6]), modes[6], modes[7]
    if first != expected_first or n != expected_count:
        raise FormatError(f"{what}: header says frames {first}+{n}, the index says {expected_first}+{expected_count}")
    if any(m not in predict.SPATIAL_MODES for m in key):
        raise FormatError(f"{what}: unknown keyframe predictor {key}")
    orders, spatial = zip(*(split_motion_code(c) for c in motion))
    if any(k not in predict.TEMPORAL_ORDERS for k in orders) or any(
            s not in predict.MOTION_SPATIAL_MODES for s in spatial) or (
            predict.SPATIAL_RIGID in spatial and set(spatial) != {predict.SPATIAL_RIGID}):
        raise FormatError(f"{what}: unknown motion predictor codes {motion}")
    if n == 1 and any(motion):
        raise FormatError(f"{what}: a one-frame group must have motion predictor codes 0")
    if not 1 <= planes <= entropy.MAX_PLANES:
        raise FormatError(f"{what}: byte plane count {planes} outside 1..{entropy.MAX_PLANES}")
    has_normals = bool(header.flags & container.FLAG_NORMALS)
    if has_normals != (normal_planes > 0) or normal_planes > entropy.MAX_PLANES:
        raise FormatError(f"{what}: normal plane count {normal_planes} does not match the header flags")
    # Positions of the coded vertices (V' in a welded file), normals of all V (akc.md §WELD).
    v, vn = header.coded_vertex_count, header.vertex_count
    stream, at = _read_stream(payload, GROUP_HEAD.size, what)
    raw = entropy.decompress(stream, 3 * planes * n * v, f"{what} positions")
    sizes = {"positions": len(stream) + STREAM_LEN.size}
    normals = None
    if has_normals:
        nstream, at = _read_stream(payload, at, what)
        nraw = entropy.decompress(nstream, 2 * normal_planes * n * vn, f"{what} normals")
        normals = np.cumsum(stream_residuals(entropy.from_planes(nraw, normal_planes, (n * vn, 2)), n, vn), axis=1)
        if normals.min() < 0 or normals.max() > (1 << header.normal_bits) - 1:
            raise FormatError(f"{what}: decoded normals leave their {header.normal_bits}-bit grid")
        sizes["normals"] = len(nstream) + STREAM_LEN.size
    if at != len(payload):
        raise FormatError(f"{what}: {len(payload) - at} unexpected bytes after the streams")
    sizes["group header"] = GROUP_HEAD.size
    sums = None
    if motion_sums and _native is not None and n > 1 and spatial[0] == predict.SPATIAL_RIGID:
        sums = np.empty((3, v, n - 1), dtype=np.int64)
        _native.motion_sums(raw, planes, n, orders, sums)
    return ParsedGroup(first, n, GroupChoice(key, tuple(orders), tuple(spatial)), planes, raw, normals, sizes, sums)


def reconstruct_group(parsed, header, tables, *, threads=1, out=None, normal_order=None, steal=None):
    """The second half of decode_group: the positions of a ParsedGroup (DecodedGroup), written
    into ``out`` when given (a C-contiguous (n, V, 3) float32 array, e.g. the caller's slice of a
    whole-file result, which saves a copy of every frame). In a welded file ``tables`` are the
    welded triangles' (V' vertices), the frames are expanded to all V, and ``normal_order`` is the
    rank order of the caller's triangles, which the normals stream follows (akc.md §WELD).
    ``steal``: a ``steal_slot()`` through which another thread, calling ``steal_help`` with it
    once free, may take over some of the frames of a rigid group decoded on one thread (the
    frames do not depend on it)."""
    what = f"GRUP at frame {parsed.first_frame}"
    frames = _decode_positions(parsed.raw, parsed.planes, parsed.frame_count, header, tables, parsed.choice, what,
                               threads, out, parsed.motion_sums, steal)
    return DecodedGroup(parsed.first_frame, frames, parsed.normals,
                        tables.t.order if normal_order is None else normal_order, parsed.choice, parsed.stream_bytes)


def steal_slot(*, at=None, keep=0, take=True):
    """A slot for ``reconstruct_group(steal=)`` and ``steal_help``, or None without the compiled
    decoder. ``at`` (tests): the handoff is forced at rank ``at``, the owner keeping frames
    1..``keep``, and both calls wait for each other (so each must be made); ``take=False``: the
    helper leaves what it is handed to the owner (as when the machine took its core)."""
    if _native is None:
        return None
    return _native.steal_slot(-1 if at is None else at, keep, take)


def steal_help(slot):
    """Decode the frames handed over by the group decoding with ``slot``, if it is a rigid group
    on one thread still early enough to split; returns whether any were."""
    return slot is not None and _native.steal_help(slot)


def _check_out(out, n, v):
    if out.shape != (n, v, 3) or out.dtype != np.float32 or not out.flags.c_contiguous:
        raise InputError(f"out: expected a C-contiguous ({n}, {v}, 3) float32 array, got {out.dtype} {out.shape}")


def _decode_positions(raw, planes, n, header, tables, choice, what, threads=1, out=None, motion_sums=None,
                      steal=None):
    """Positions (n, V, 3) float32 in vertex order from a positions stream's bytes ``raw`` (all V
    vertices: a welded file's coded ones expanded, akc.md §WELD)."""
    v, top, weld = header.coded_vertex_count, (1 << header.bits) - 1, header.weld
    if out is None:
        out = np.empty((n, header.vertex_count, 3), dtype=np.float32)
    else:
        _check_out(out, n, header.vertex_count)
    if _native is None:
        x = _reconstruct_group(raw, planes, n, v, top, tables, choice, what)
        grid = quantize.Grid(np.array(header.lo), np.array(header.hi), header.step, header.bits)
        frames = quantize.dequantize(x, grid).transpose(1, 0, 2)
        if weld is None:
            out[:, tables.t.order] = frames
        else:
            coded = np.empty((n, v, 3), dtype=np.float32)
            coded[:, tables.t.order] = frames
            weld.expand(coded, out)
        return out
    # Byte planes, prediction (spatial, temporal or rigid), range check, dequantization and (in
    # a welded file) the copies of the duplicates in one compiled pass, rank by rank: each coded
    # vertex is written straight to its representative's row of ``out``.
    rows = (tables.order, None, None) if weld is None else weld.rows(tables.order)
    status = _native.decode_group(raw, planes, n, choice.key, choice.orders, choice.spatial, header.bits,
                                  tables.lists, rows[0], np.array(header.lo, dtype=np.float64),
                                  float(header.step), out, predict.kernel_threads(threads, n * v), motion_sums,
                                  *rows[1:], steal)
    if status == 1:
        raise FormatError(f"{what}: decoded keyframe leaves 0..{top} (corrupt residuals)")
    if status:
        raise FormatError(f"{what}: decoded grid indices leave 0..{top} (corrupt residuals)")
    return out


def _reconstruct_group(raw, planes, n, v, top, tables, choice, what):
    """The NumPy path: grid indices (V, n, 3) rank-major, checked in range."""
    residuals = stream_residuals(entropy.from_planes(raw, planes, (n * v, 3)), n, v)
    if n > 1 and choice.spatial[0] == predict.SPATIAL_RIGID:
        z0 = tables.reconstruct(residuals[:, :1], choice.key)
        # The rigid coefficients come from the keyframe: reject a corrupt one before using it.
        if z0.min() < 0 or z0.max() > top:
            raise FormatError(f"{what}: decoded keyframe leaves 0..{top} (corrupt residuals)")
        x = predict.RigidMotion(tables, z0[:, 0]).reconstruct(residuals[:, 1:], choice.orders)
    elif n > 1 and choice.key == choice.spatial:
        # Same spatial predictor for keyframe and motion: one level-by-level pass for both.
        z = tables.reconstruct(residuals, choice.key)
        z[:, 1:] = predict.temporal_inverse(z[:, 0], z[:, 1:], choice.orders)
        x = z
    elif n > 1:
        z0 = tables.reconstruct(residuals[:, :1], choice.key)
        y = tables.reconstruct(residuals[:, 1:], choice.spatial)
        x = np.concatenate([z0, predict.temporal_inverse(z0[:, 0], y, choice.orders)], axis=1)
    else:
        x = tables.reconstruct(residuals, choice.key)
    if x.min() < 0 or x.max() > top:
        raise FormatError(f"{what}: decoded grid indices leave 0..{top} (corrupt residuals)")
    return x


def uvs_payload(uvs, tables, level):
    """UVS_ payload: UVs on their own 16-bit grid, parallelogram-predicted along the traversal."""
    grid = quantize.grid_for(uvs.min(0), uvs.max(0), UV_BITS)
    q = quantize.quantize(uvs[None], grid, what="uvs")[0, tables.t.order][:, None]
    data, planes = entropy.to_planes(tables.residuals(q, (predict.SPATIAL_PARALLELOGRAM,) * 2)[:, 0])
    head = UV_HEAD.pack(UV_BITS, *grid.lo, *grid.hi, grid.step, planes)
    return head + entropy.compress(data, level)


def read_uvs(payload, tables):
    if len(payload) < UV_HEAD.size:
        raise FormatError("UVS_: chunk too short")
    bits, l0, l1, h0, h1, step, planes = UV_HEAD.unpack_from(payload)
    if not 1 <= bits <= 16 or not 1 <= planes <= entropy.MAX_PLANES or not np.isfinite([l0, l1, h0, h1, step]).all():
        raise FormatError("UVS_: invalid grid or plane count")
    if l0 > h0 or l1 > h1 or max(abs(l0), abs(l1), abs(h0), abs(h1)) > container.FLOAT32_MAX:
        raise FormatError("UVS_: grid lo/hi must satisfy lo <= hi within the float32 range")
    if step != quantize.grid_for((l0, l1), (h0, h1), bits).step:
        # As for HEAD: the step follows from the box and bits; a forged one could make UVs infinite.
        raise FormatError(f"UVS_: step {step!r} does not follow from lo, hi and {bits} bits")
    v = tables.t.vertex_count
    raw = entropy.decompress(payload[UV_HEAD.size:], 2 * planes * v, "UVS_")
    q = tables.reconstruct(entropy.from_planes(raw, planes, (v, 2))[:, None], (predict.SPATIAL_PARALLELOGRAM,) * 2)
    if q.min() < 0 or q.max() > (1 << bits) - 1:
        raise FormatError("UVS_: decoded UVs leave their grid")
    grid = quantize.Grid(np.array([l0, l1]), np.array([h0, h1]), step, bits)
    out = np.empty((v, 2), dtype=np.float32)
    out[tables.t.order] = quantize.dequantize(q[:, 0], grid)
    return out


def _check_positions(positions, what="positions"):
    positions = np.asarray(positions)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[0] < 1 or positions.shape[1] < 1:
        raise InputError(f"{what}: expected an array of shape (F, V, 3) with F, V >= 1, got {positions.shape}")
    if positions.dtype.kind not in "fiu":
        raise InputError(f"{what}: expected real numbers, got dtype {positions.dtype}")
    return positions


def rank_major(frames, tables):
    """(n, V, D) frames in vertex order → (V, n, D) in traversal rank order, the layout
    ``encode_group`` takes (every encoder, serial or parallel, hands groups over this way)."""
    if _native is not None:
        frames = np.ascontiguousarray(frames, dtype=np.int64)
        out = np.empty((frames.shape[1], frames.shape[0], frames.shape[2]), dtype=np.int64)
        _native.rank_major(frames, tables.order, frames.shape[0], out)
        return out
    # One gather into a C-contiguous array: every kernel downstream reads it without a copy.
    return np.asarray(frames).transpose(1, 0, 2)[tables.t.order]


class Encoder:
    """Streaming encoder: ``write_frames`` any number of times, then ``finish``.

    The bounding box ``bounds=(lo, hi)`` must be known before the first frame (compute it in a
    first pass over the data, e.g. with animkit.math.mesh.bounding_box per chunk); frames outside
    it raise InputError. Memory stays at one group (``keyframe_interval`` frames); with
    ``keyframe_interval=0`` the single group is all frames, buffered until ``finish``.
    ``threads`` (default ``default_threads()``): the connectivity is compressed while the
    traversal is built and the first group encoded, groups are encoded concurrently, and within a
    group predictors are scored and streams compressed in parallel; the bytes never depend on it.
    ``faces_payload``: the FACE chunk's payload (``faces.encode_faces`` of these faces at this
    level), or a Future of it, when the caller started it already (``encode`` does, to code it
    while it computes the bounding box); None: the encoder codes it.
    ``weld``: a weld.Weld of the whole sequence (``weld.find``: vertices equal on the grid in
    every frame), whose duplicates are then not coded (a version 3.0 file, akc.md §WELD); the
    frames written must keep every duplicate on its representative (InputError otherwise).
    None: every vertex is coded (version 2.0).
    """

    def __init__(self, handle, faces, vertex_count, bounds, *, bits=16, keyframe_interval=32,
                 level=DEFAULT_LEVEL, normals=False, normal_bits=DEFAULT_NORMAL_BITS, uvs=None,
                 spatial="auto", temporal="auto", threads=None, faces_payload=None, weld=None):
        threads = check_threads(threads)
        if not isinstance(keyframe_interval, (int, np.integer)) or keyframe_interval < 0 or keyframe_interval > 2**31:
            raise InputError(f"keyframe_interval: expected an integer >= 0, got {keyframe_interval!r}")
        check_level(level)
        if normals and not 2 <= normal_bits <= 16:
            raise InputError(f"normal_bits: expected 2..16, got {normal_bits!r}")
        _resolve(spatial, SPATIAL_BY_NAME, "spatial")
        _resolve(temporal, TEMPORAL_BY_NAME, "temporal")
        self.vertex_count = int(vertex_count)
        self.faces = traversal.check_faces(faces, self.vertex_count)
        self.grid = quantize.grid_for(bounds[0], bounds[1], bits)
        if self.grid.lo.shape != (3,):
            raise InputError(f"bounds: expected two (3,) corners, got {self.grid.lo.shape}")
        self.level = int(level)
        # The FACE chunk's zstd (about a tenth of a short file's encode) runs beside the rest.
        self._faces_pool = ThreadPoolExecutor(1) if threads > 1 and faces_payload is None else None
        if faces_payload is None:
            faces_payload = (self._faces_pool.submit(encode_faces, self.faces, self.level) if self._faces_pool
                             else encode_faces(self.faces, self.level))
        self._faces_payload = faces_payload
        if weld is not None and weld.vertex_count != self.vertex_count:
            raise InputError(f"weld: made for {weld.vertex_count} vertices, the mesh has {self.vertex_count}")
        self.weld = weld
        # Positions are predicted along the traversal of the welded triangles; normals and UVs,
        # which differ across a seam, along that of the caller's triangles (akc.md §WELD).
        self.tables = predict.SpatialTables(traversal.build(self.faces, self.vertex_count) if weld is None else
                                            traversal.build(weld.coded_faces(self.faces), weld.coded_count))
        self.attribute_tables = self.tables
        if weld is not None and (normals or uvs is not None):
            self.attribute_tables = predict.SpatialTables(traversal.build(self.faces, self.vertex_count))
        self.interval = int(keyframe_interval)
        self.normals, self.normal_bits = bool(normals), int(normal_bits)
        self.spatial, self.temporal, self.threads = spatial, temporal, threads
        flags = (container.FLAG_NORMALS if normals else 0) | (container.FLAG_UVS if uvs is not None else 0)
        header = container.Header(
            self.vertex_count, int(self.faces.shape[0]), self.interval, self.grid.bits, flags,
            self.normal_bits if normals else 0, tuple(self.grid.lo), tuple(self.grid.hi),
            self.grid.step, self.grid.error_bound(),
            container.VERSION if weld is None else container.WELDED_VERSION, weld)
        uv_bytes = None
        if uvs is not None:
            uvs = np.asarray(uvs, dtype=np.float64)
            if uvs.shape != (self.vertex_count, 2):
                raise InputError(f"uvs: expected shape ({self.vertex_count}, 2) (one UV per vertex), got {uvs.shape}")
            quantize.first_non_finite(uvs[None], "uvs")
            uv_bytes = uvs_payload(uvs, self.attribute_tables, self.level)
        self._handle, self._header, self._uv_bytes = handle, header, uv_bytes
        self._weld_bytes = weld.payload(self.level) if weld is not None else None
        self._writer = None   # created with the first group, once the FACE payload is ready
        self._pending = []    # buffered (positions, normals) chunks of the group being filled
        self._pending_frames = 0
        self.frames_written = 0

    def write_frames(self, positions, normals=None, *, progress=None):
        """Add frames (F, V, 3) (and their unit normals when the encoder stores normals)."""
        positions = _check_positions(positions)
        if positions.shape[1] != self.vertex_count:
            raise InputError(f"positions: expected {self.vertex_count} vertices per frame, got {positions.shape[1]}")
        if self.normals:
            if normals is None or np.shape(normals) != positions.shape:
                raise InputError(f"normals: expected shape {positions.shape}, got "
                                 f"{None if normals is None else np.shape(normals)}")
        first = self.frames_written + self._pending_frames
        q = quantize.quantize(positions, self.grid, first_frame=first)
        if self.weld is not None:
            self.weld.check_frames(q, first)
            q = self.weld.coded_frames(q)
        oct_q = None
        if self.normals:
            quantize.first_non_finite(np.asarray(normals), "normals", first)
            oct_q = quantize.octahedral_encode(normals, self.normal_bits)
        self._pending.append((q, oct_q))
        self._pending_frames += positions.shape[0]
        if self.interval:
            self._flush(complete_only=True, progress=progress)

    def _flush(self, *, complete_only, progress=None):
        if not self._pending_frames:
            return
        # One chunk (encode's whole array) is used as it is: a copy of it costs a few ms.
        q = _joined([p[0] for p in self._pending])
        oct_q = _joined([p[1] for p in self._pending]) if self.normals else None
        size = self.interval or q.shape[0]
        full = q.shape[0] // size * size
        cut = full if complete_only else q.shape[0]
        starts = list(range(0, cut, size))
        base = self.frames_written

        def one(start):
            part = rank_major(q[start:start + size], self.tables)
            nrm = rank_major(oct_q[start:start + size], self.attribute_tables) if oct_q is not None else None
            return encode_group(part, base + start, self.tables, level=self.level, normals=nrm,
                                spatial=self.spatial, temporal=self.temporal, threads=self.threads), part.shape[1]

        if self.threads > 1 and len(starts) > 1:
            with ThreadPoolExecutor(self.threads) as pool:
                results = list(pool.map(one, starts))
        else:
            results = [one(start) for start in starts]
        for payload, count in results:
            self._append(payload, count)
            if progress is not None:
                progress(count)
        rest_q, rest_n = q[cut:], (oct_q[cut:] if oct_q is not None else None)
        self._pending = [(rest_q, rest_n)] if rest_q.shape[0] else []
        self._pending_frames = rest_q.shape[0]

    def add_encoded_group(self, payload, first_frame, frame_count):
        """Append a group encoded elsewhere (``encode_group``'s bytes, e.g. by a worker process)
        after the groups written so far; ``first_frame`` must be the next frame."""
        if self._pending_frames:
            raise InputError("add_encoded_group: frames given to write_frames are still buffered")
        if first_frame != self.frames_written:
            raise InputError(f"first_frame: groups must come in order, expected {self.frames_written}, got {first_frame}")
        self._append(payload, frame_count)

    @property
    def writer(self):
        """The ContainerWriter (header, FACE and UVS_ chunks written when first asked for)."""
        if self._writer is None:
            faces_payload = self._faces_payload
            if isinstance(faces_payload, Future):
                faces_payload = faces_payload.result()
            if self._faces_pool is not None:
                self._faces_pool.shutdown()
            self._writer = container.ContainerWriter(self._handle, self._header, faces_payload, self._uv_bytes,
                                                     self._weld_bytes)
        return self._writer

    def _append(self, payload, frame_count):
        self.writer.add_group(payload, self.frames_written, frame_count)
        self.frames_written += frame_count

    def finish(self, *, progress=None):
        """Encode what is buffered, write the index and trailer; returns the file size."""
        self._flush(complete_only=False, progress=progress)
        if self.frames_written == 0:
            raise InputError("positions: no frames were written")
        return self.writer.finish()


def _joined(chunks):
    return chunks[0] if len(chunks) == 1 else np.concatenate(chunks)


@dataclasses.dataclass(frozen=True)
class EncodeStats:
    path: str
    file_bytes: int
    raw_bytes: int
    bits: int
    error_bound: float
    seconds: float

    @property
    def ratio(self):
        return self.raw_bytes / self.file_bytes


def encode(path, positions, faces, *, bits=16, keyframe_interval=32, max_error=None,
           level=DEFAULT_LEVEL, normals=None, normal_bits=DEFAULT_NORMAL_BITS, uvs=None,
           spatial="auto", temporal="auto", threads=None, weld=True, progress=None):
    """Encode positions (F, V, 3) with fixed connectivity ``faces`` (T, 3) to the .akc ``path``.

    ``bits`` (1..16) sets the grid; ``max_error`` instead picks the fewest bits whose bound meets
    it. ``normals`` (F, V, 3) are stored octahedral with ``normal_bits`` per component; without
    them a reader recomputes normals from the positions. ``uvs`` (V, 2) are stored once.
    ``spatial``/``temporal`` force one predictor ("auto" lets the encoder choose per group and
    axis); ``threads`` as Encoder's (default ``default_threads()``; the bytes do not depend on
    it). ``weld``: code once the vertices that are the same grid point in every frame (UV and
    normal seams; a version 3.0 file when there are any, else 2.0; the decoded positions are
    the same either way); False: always 2.0. ``progress``
    is called with the number of frames just encoded. Returns EncodeStats.
    """
    start = time.perf_counter()
    positions = _check_positions(positions)
    threads = check_threads(threads)
    check_level(level)
    checked_faces = traversal.check_faces(faces, positions.shape[1])
    # With threads, the FACE chunk is coded while this thread passes over every frame for the
    # bounding box (it needs only the triangles; 10-15% of a short file's encode).
    with ThreadPoolExecutor(1) if threads > 1 else contextlib.nullcontext() as pool:
        faces_payload = pool.submit(encode_faces, checked_faces, int(level)) if pool else None
        lo, hi = bounding_box_named(positions)
        if max_error is not None:
            bits = quantize.bits_for_error(lo, hi, max_error)
        quantize.check_bits(bits)
        found = welding.find(positions, quantize.grid_for(lo, hi, bits)) if weld else None
        with atomic_write(path) as handle:
            encoder = Encoder(handle, checked_faces, positions.shape[1], (lo, hi), bits=bits,
                              keyframe_interval=keyframe_interval, level=level,
                              normals=normals is not None, normal_bits=normal_bits, uvs=uvs,
                              spatial=spatial, temporal=temporal, threads=threads, faces_payload=faces_payload,
                              weld=found)
            encoder.write_frames(positions, normals, progress=progress)
            size = encoder.finish(progress=progress)
    return EncodeStats(str(path), size, positions.shape[0] * positions.shape[1] * 12, encoder.grid.bits,
                       encoder.grid.error_bound(), time.perf_counter() - start)


def bounding_box_named(positions):
    """bounding_box, with non-finite input reported as (frame, vertex)."""
    try:
        return bounding_box(positions)
    except InputError:
        # Only on failure: the (frame, vertex) message costs a second pass over the input.
        quantize.first_non_finite(positions, "positions")
        raise

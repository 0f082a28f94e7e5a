"""Residuals → bytes: zigzag, byte planes, zstandard; and the cost model the encoder chooses by.

Zigzag maps small signed residuals to small unsigned ones (0, -1, 1, -2 → 0, 1, 2, 3). Splitting
each 32-bit value into byte planes (low byte of every value, then the next byte, ...) puts the
nearly-constant high bytes together, where zstd codes them in almost nothing, and leaves the low
plane to zstd's Huffman literals. Only as many planes as the largest value needs are stored.
"""

import numpy as np
import zstandard

from animkit import native
from animkit.errors import FormatError

#: The compiled plane splitter and histogram (animkit/native/_codec.c), or None (NumPy path).
_native = native.load("_codec")

MAX_PLANES = 4

#: zstd's largest possible expansion (an RLE block: 4 bytes → 128 KiB) with room to spare; a
#: stream claiming to decompress to more than this is rejected before any allocation.
MAX_EXPANSION = 1 << 15


def zigzag(r):
    r = np.asarray(r, dtype=np.int64)
    return (r << 1) ^ (r >> 63)


def unzigzag(z):
    z = np.asarray(z, dtype=np.int64)
    return (z >> 1) ^ -(z & 1)


def planes_needed(z):
    top = int(z.max()) if z.size else 0
    return max(1, (top.bit_length() + 7) // 8)


def to_planes(residuals):
    """(N, D) signed residuals in stream order → (bytes, planes): per axis, per plane (low first)."""
    if _native is not None:
        residuals = np.ascontiguousarray(residuals, dtype=np.int64)
        return _native.to_planes(residuals, residuals.shape[1])
    z = zigzag(residuals)
    count = planes_needed(z)
    if count > MAX_PLANES:
        raise ValueError("residual does not fit 32 bits")  # cannot happen for grids of <= 16 bits
    shifts = (8 * np.arange(count, dtype=np.int64))[None, :, None]
    out = ((z.T[:, None, :] >> shifts) & 0xFF).astype(np.uint8)  # (D, planes, N)
    return out.tobytes(), count


def from_planes(data, count, shape):
    """Inverse of to_planes for residuals of ``shape`` (N, D)."""
    n, axes = shape
    planes = np.frombuffer(data, dtype=np.uint8).reshape(axes, count, n)
    z = planes[:, 0].astype(np.int64)
    for plane in range(1, count):
        z |= planes[:, plane].astype(np.int64) << (8 * plane)
    return unzigzag(z).T


#: zstd level 16 (animkit's default) tuned for the groups' residual byte planes: btultra's
#: optimal parsing, which is what makes level 16 smaller than level 12 on them, with 64K-entry
#: match tables, a shallow search (2^4 candidates), matches of at least 6 bytes and a 64-byte
#: target, instead of the level's 4M-entry tables, 2^5 candidates and 5 / 48. The planes hold few
#: long repeats: on the shared horse and samba streams this is as small (-0.01% and -0.6%) and
#: 1.8 and 3x faster (tried against btopt, 14- to 18-bit tables, search 3 to 5).
RESIDUAL_LEVELS = {16: dict(strategy=zstandard.STRATEGY_BTULTRA, chain_log=16, hash_log=16, search_log=4,
                            min_match=6, target_length=64)}


def compress(data, level):
    """One zstd frame of ``data`` at zstd ``level`` (content size written, no checksum)."""
    params = zstandard.ZstdCompressionParameters.from_level(
        level, source_size=len(data), write_content_size=True, write_checksum=False
    )
    return zstandard.ZstdCompressor(compression_params=params).compress(data)


#: zstd's multi-threaded compressor cuts a stream into jobs of at least this size (its
#: ZSTDMT_JOBSIZE_MIN); each job is compressed on its own, with a prefix of what precedes it.
MIN_JOB = 512 << 10
#: The jobs' prefix is 1/8 of the window (zstd's overlap log 6): on the shared horse and samba
#: streams -11 bytes and +0.2% against one job, where full-window prefixes would make every job
#: as large as the window and so leave one job per group.
JOB_OVERLAP_LOG = 6


def _job_size(size):
    # An even number of equal jobs of at least MIN_JOB bytes: two threads finish together. It
    # depends on the size alone, never on the thread count, so the bytes do not either.
    pairs = max(1, size // (2 * MIN_JOB))
    return max(MIN_JOB, -(-size // (2 * pairs)))


def compress_residuals(data, level, threads=1):
    """compress() for a group's residual byte planes: the levels in RESIDUAL_LEVELS use their
    tuned parameters (window as the level picks it for the size), the others stock zstd.

    Always zstd's multi-threaded mode with ``threads`` workers (at least one): its jobs are cut
    by size alone and zstd's multi-threaded output is the same for any number of workers, so
    the frame does not depend on ``threads``; a stream of several jobs is compressed on up to
    ``threads`` cores at once.
    """
    base = zstandard.ZstdCompressionParameters.from_level(level, source_size=len(data))
    tuned = RESIDUAL_LEVELS.get(level)
    search = tuned if tuned is not None else dict(
        strategy=base.strategy, chain_log=base.chain_log, hash_log=base.hash_log, search_log=base.search_log,
        min_match=base.min_match, target_length=base.target_length)
    params = zstandard.ZstdCompressionParameters(
        window_log=base.window_log, write_content_size=True, write_checksum=False, threads=max(1, int(threads)),
        job_size=_job_size(len(data)), overlap_log=JOB_OVERLAP_LOG, **search)
    return zstandard.ZstdCompressor(compression_params=params).compress(data)


def decompress(data, expected_size, what):
    """Decompress one zstd frame that must hold exactly ``expected_size`` bytes."""
    if expected_size > MAX_EXPANSION * len(data) + 1024:
        raise FormatError(f"{what}: claims {expected_size} bytes from {len(data)} compressed bytes")
    try:
        params = zstandard.get_frame_parameters(data)
        if params.content_size not in (expected_size, zstandard.CONTENTSIZE_UNKNOWN):
            raise FormatError(f"{what}: zstd frame holds {params.content_size} bytes, expected {expected_size}")
        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=expected_size)
    except zstandard.ZstdError as exc:
        raise FormatError(f"{what}: corrupt zstd stream ({exc})") from None
    if len(out) != expected_size:
        raise FormatError(f"{what}: decompressed to {len(out)} bytes, expected {expected_size}")
    return out


def estimated_bits(residuals):
    """Order-0 entropy (bits) of each axis's zigzagged residuals: the encoder's cost model.

    Values above 2**12 share one bucket, charged their own bit length on top, so the estimate
    needs no large histogram yet still ranks wild predictors last.
    """
    axes = residuals.shape[-1]
    cap = 1 << 12
    if _native is not None:
        # The histogram (and the list of big values) in one compiled pass; the float formula
        # below is shared, so both paths give the same bits.
        flat = np.ascontiguousarray(residuals, dtype=np.int64).reshape(-1, axes)
        counts = np.empty((axes, cap + 1), dtype=np.int64)
        bigs = [np.frombuffer(b, dtype=np.int64) for b in _native.zigzag_histogram(flat, axes, cap, counts)]
        size = flat.shape[0]
    else:
        z = zigzag(residuals).reshape(-1, axes)
        counts = [np.bincount(np.minimum(z[:, axis], cap), minlength=cap + 1) for axis in range(axes)]
        bigs = [z[:, axis][z[:, axis] >= cap] for axis in range(axes)]
        size = z.shape[0]
    out = np.empty(axes)
    for axis in range(axes):
        c = counts[axis]
        p = c[c > 0] / size
        big = bigs[axis]
        out[axis] = -(p * np.log2(p)).sum() * size + (np.log2(big + 1.0).sum() if big.size else 0.0)
    return out

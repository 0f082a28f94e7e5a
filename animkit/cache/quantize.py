"""Quantization: float positions ↔ integers on a cubic grid, octahedral normals, UV grids.

Everything after this module works on integers, so the decoder rebuilds exactly what the encoder
predicted from. A grid is one step size for all three axes (a cube, as Draco does) so the error
bound is the same in every direction: half a step per coordinate.
"""

import dataclasses

import numpy as np

from animkit import native
from animkit.errors import InputError

#: The compiled quantizer (animkit/native/_codec.c), or None (NumPy path).
_native = native.load("_codec")

MIN_BITS = 1
MAX_BITS = 16


@dataclasses.dataclass(frozen=True)
class Grid:
    """Integer grid ``value = lo + q * step`` with ``0 <= q <= 2**bits - 1`` on every axis."""

    lo: np.ndarray  # (D,) float64
    hi: np.ndarray  # (D,) float64, the bounding box the grid was made for
    step: float     # 0.0 when the box has zero extent (every value is exactly lo)
    bits: int

    @property
    def max_q(self):
        return (1 << self.bits) - 1

    @property
    def half_step(self):
        return 0.5 * self.step

    def error_bound(self):
        """Largest |decoded - input| per coordinate after float32 output.

        Half a grid step from rounding to the grid, plus half a float32 ulp of the largest
        magnitude from writing the result as float32 (the input was float32 too).
        """
        largest = float(np.max(np.maximum(np.abs(self.lo), np.abs(self.hi)))) if self.lo.size else 0.0
        # float64 arithmetic in quantize/dequantize is off by a few ulps of `largest`: 2**-50 covers it.
        return self.half_step + 0.5 * float(np.spacing(np.float32(largest))) + largest * 2.0**-50


def check_bits(bits):
    if not isinstance(bits, (int, np.integer)) or isinstance(bits, bool) or not MIN_BITS <= bits <= MAX_BITS:
        raise InputError(f"bits: expected an integer from {MIN_BITS} to {MAX_BITS}, got {bits!r}")
    return int(bits)


def grid_for(lo, hi, bits):
    """The grid of ``bits`` bits over the box [lo, hi] (step = largest extent / (2**bits - 1))."""
    bits = check_bits(bits)
    lo = np.asarray(lo, dtype=np.float64).reshape(-1)
    hi = np.asarray(hi, dtype=np.float64).reshape(-1)
    if lo.shape != hi.shape or not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
        raise InputError(f"bounds: expected finite lo <= hi of equal shape, got lo={lo}, hi={hi}")
    extent = float((hi - lo).max()) if lo.size else 0.0
    return Grid(lo=lo, hi=hi, step=extent / ((1 << bits) - 1), bits=bits)


def bits_for_error(lo, hi, max_error):
    """The fewest bits whose grid over [lo, hi] keeps the error bound at or below ``max_error``."""
    if not (isinstance(max_error, (int, float)) and np.isfinite(max_error) and max_error > 0):
        raise InputError(f"max_error: expected a positive finite number, got {max_error!r}")
    for bits in range(MIN_BITS, MAX_BITS + 1):
        if grid_for(lo, hi, bits).error_bound() <= max_error:
            return bits
    best = grid_for(lo, hi, MAX_BITS).error_bound()
    raise InputError(
        f"max_error: {max_error:g} is below what {MAX_BITS} bits can guarantee on this bounding box "
        f"(at best {best:.3g})"
    )


def first_non_finite(values, what, first_frame=0):
    """Raise InputError naming the first (frame, vertex) whose coordinates are not finite."""
    finite = np.isfinite(values)
    if not finite.all():
        frame, vertex = (int(i) for i in np.argwhere(~finite.all(axis=-1))[0][:2])
        raise InputError(
            f"{what}: non-finite coordinate at frame {frame + first_frame}, vertex {vertex} "
            f"({values[frame, vertex].tolist()})"
        )


def quantize(values, grid, *, what="positions", first_frame=0):
    """(F, V, D) floats → (F, V, D) int64 grid indices; values outside the grid raise InputError."""
    values = np.asarray(values)
    if (_native is not None and grid.step > 0 and values.dtype in (np.float32, np.float64) and values.ndim == 3
            and values.shape[2] == grid.lo.size):
        # One compiled pass (the same binary64 formula); a bad value is named by the NumPy path.
        flat = np.ascontiguousarray(values)
        q = np.empty(values.shape, dtype=np.int64)
        if _native.quantize(flat, flat.dtype == np.float64, np.ascontiguousarray(grid.lo, dtype=np.float64),
                            float(grid.step), grid.max_q, q) < 0:
            return q
    first_non_finite(values, what, first_frame)
    if grid.step == 0.0:
        outside = np.abs(values - grid.lo) > 0
        q = np.zeros(values.shape, dtype=np.int64)
    else:
        q = np.rint((values - grid.lo) / grid.step).astype(np.int64)
        outside = (q < 0) | (q > grid.max_q)
    if outside.any():
        frame, vertex = (int(i) for i in np.argwhere(outside.any(axis=-1))[0][:2])
        raise InputError(
            f"{what}: frame {frame + first_frame}, vertex {vertex} lies outside the bounds "
            f"lo={grid.lo.tolist()}, hi={grid.hi.tolist()} given to the encoder"
        )
    return q


def dequantize(q, grid):
    """Grid indices → float32 values (computed in float64, rounded once to float32)."""
    return (grid.lo + np.asarray(q, dtype=np.float64) * grid.step).astype(np.float32)


# Octahedral normals (Meyer et al. 2010): the unit sphere folded onto a square, two integers per
# normal. A zero normal (a vertex no triangle touches) encodes like +z; decoding always gives unit.

def octahedral_encode(normals, bits):
    """(..., 3) unit vectors → (..., 2) int64 in [0, 2**bits - 1]."""
    n = np.asarray(normals, dtype=np.float64)
    first_non_finite(n.reshape((-1,) + n.shape[-2:]) if n.ndim >= 2 else n[None, None], "normals")
    l1 = np.abs(n).sum(axis=-1, keepdims=True)
    # Guard against division by zero for zero normals.
    p = n / np.where(l1 > 0, l1, 1.0)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    fx = np.where(z < 0, (1.0 - np.abs(y)) * np.where(x >= 0, 1.0, -1.0), x)
    fy = np.where(z < 0, (1.0 - np.abs(x)) * np.where(y >= 0, 1.0, -1.0), y)
    m = (1 << bits) - 1
    return np.rint((np.stack([fx, fy], axis=-1) * 0.5 + 0.5) * m).astype(np.int64)


def octahedral_decode(q, bits):
    """(..., 2) integers → (..., 3) float32 unit vectors."""
    m = (1 << bits) - 1
    f = np.asarray(q, dtype=np.float64) / m * 2.0 - 1.0
    x, y = f[..., 0], f[..., 1]
    z = 1.0 - np.abs(x) - np.abs(y)
    t = np.maximum(-z, 0.0)
    x = x - np.where(x >= 0, t, -t)
    y = y - np.where(y >= 0, t, -t)
    v = np.stack([x, y, z], axis=-1)
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)

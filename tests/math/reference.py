"""Independent references for the rotation tests: exact-as-possible values in extended precision.

Errors are measured against values built in ``np.longdouble`` (80-bit x87 on x86-64, 64-bit
mantissa, eps 1.1e-19), so the reference itself is ~1000× more precise than the float64 code
under test and its own rounding never eats into a tolerance.

The angle between two rotations is taken from their relative quaternion ``r = a b*`` as
``2 atan2(|r_v|, |r_w|)``, never ``acos``: near 0, ``acos(1 − x)`` turns a rounding of 1e-19 in
its argument into an angle of 4.7e-10, which would make a 1e-13 tolerance unmeasurable
(``rotation_angle_error``, shared with the benchmark).
"""

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

# The longdouble kernels are shared with `animkit bench math`, so that the benchmark's error
# columns and these tests measure the same thing.
from animkit.bench.math import (  # noqa: E402,F401
    LD, ld_conjugate, ld_from_axis_angle, ld_multiply, ld_normalize, ld_slerp, ld_to_matrix,
    rotation_angle_error,
)


def ld_rotate(q, v):
    """``q v q*`` in longdouble."""
    v = np.asarray(v, LD)
    pure = np.concatenate([v, np.zeros(v.shape[:-1] + (1,), LD)], -1)
    return ld_multiply(ld_multiply(q, pure), ld_conjugate(q))[..., :3]


def nearly_opposite_pair(gap, dtype):
    """Unit vectors (s, t) of ``dtype`` whose angle is π − gap, built in longdouble, then rounded."""
    s = np.array([0.36, 0.48, 0.8], LD)
    axis = np.cross([0.0, 0, 1], s.astype(np.float64))
    t = ld_rotate(ld_from_axis_angle(axis, LD(np.pi) - LD(gap)), s)
    return s.astype(dtype), t.astype(dtype)


def vector_angle(a, b):
    """Angle between vectors, longdouble ``2 atan2(|â − b̂|, |â + b̂|)`` (accurate at 0 and π)."""
    a, b = np.asarray(a, LD), np.asarray(b, LD)
    a = a / np.sqrt((a * a).sum(-1, keepdims=True))
    b = b / np.sqrt((b * b).sum(-1, keepdims=True))
    return (2 * np.arctan2(np.sqrt(((a - b) ** 2).sum(-1)), np.sqrt(((a + b) ** 2).sum(-1)))).astype(np.float64)


# --- hypothesis strategies -------------------------------------------------------------------

_coordinate = st.floats(-1, 1, allow_nan=False, width=64)


def batches(last, *, min_norm=0.1, max_rows=8):
    """(n, last) float64 arrays of rows with norm ≥ min_norm (away from the zero vector).

    Half the examples come element by element (hypothesis then tries 0, ±1, tiny values and
    shrinks failures), half from a seeded generator (cheap to draw, so more examples per second).
    """
    by_element = hnp.arrays(
        np.float64, st.tuples(st.integers(1, max_rows), st.just(last)), elements=_coordinate
    )
    seeded = st.tuples(st.integers(1, max_rows), st.integers(0, 2**32 - 1)).map(
        lambda ns: np.random.default_rng(ns[1]).uniform(-1, 1, (ns[0], last))
    )
    return st.one_of(by_element, seeded).filter(
        lambda a: bool((np.linalg.norm(a, axis=-1) >= min_norm).all())
    )


def unit_quats(max_rows=8):
    return batches(4, max_rows=max_rows).map(lambda a: a / np.linalg.norm(a, axis=-1, keepdims=True))


def vectors(max_rows=8):
    return batches(3, max_rows=max_rows)


DTYPES = [np.float32, np.float64]


def tolerance(dtype, f64=1e-12):
    """Angle tolerances of the issue, justified once here.

    float64: 1e-12 for well-conditioned operations. Each function is a fixed chain of at most
    ~40 roundings of eps = 2.2e-16 on values of order 1, so its error is a few 1e-15; 1e-12
    leaves two orders of magnitude of margin while still catching any formula that loses
    digits to cancellation (those err by 1e-8 and more). float32: 2e-6 ≈ 17 eps32 for the same
    reason (eps32 = 1.2e-7), including the rounding of the float64 reference input to float32.
    """
    return f64 if np.dtype(dtype) == np.float64 else 2e-6

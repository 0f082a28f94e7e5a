"""Affine 4×4 transforms for column vectors (``p' = M p``), RTR4 §4.1.

``M = T R S`` applies scale first, then rotation, then translation; the translation is the last
column. Every function keeps leading batch axes (broadcasting like NumPy) and follows the
package's dtype rule: float32 in → float32 out, anything else float64. Point and vector
transforms return the dtype of the points (float32 vertex data stays float32 under a float64
matrix) and do the arithmetic in the wider of the two.
"""

import numpy as np

from animkit.errors import InputError

from . import quat
from .quat import any_perpendicular, as_float_array, dot3, half_way, raise_where, result_dtype, unit_vectors

__all__ = [
    "compose_trs", "decompose_trs", "affine_inverse", "normal_matrix", "transform_points",
    "transform_vectors", "rotation_between",
]


def _matrices(m, name, dtype, shapes=((4, 4),)):
    m = as_float_array(m, name, None, dtype, "matrices")
    if m.ndim < 2 or m.shape[-2:] not in shapes:
        want = " or ".join(f"(..., {a}, {b})" for a, b in shapes)
        raise InputError(f"{name}: expected shape {want}, got {m.shape}")
    return m


#: The last row of every affine 4×4 matrix.
_AFFINE_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def _affine(m, name, dtype):
    """``m`` as (..., 4, 4) whose last row is (0, 0, 0, 1) (exactly, up to 1e-9 of round-off)."""
    m = _matrices(m, name, dtype)
    off = np.abs(m[..., 3, :] - _AFFINE_ROW.astype(dtype))
    # One maximum over the whole batch proves every matrix passes; only a failure (or a NaN,
    # which the maximum propagates and the per-matrix test lets pass) finds which one.
    if not off.max(initial=0) <= 1e-9:
        raise_where(off.max(axis=-1) > 1e-9, name, "last row is not (0, 0, 0, 1): not an affine transform")
    return m


def _terms(width, transpose):
    """Indices into a flattened (..., width, width) matrix of the factors (p, q, r, s) of each
    entry ``a[p] a[q] − a[r] a[s]`` of the cofactor matrix of its upper 3×3 (row-major), or of
    its adjugate (the cofactors transposed: ``a⁻¹ = adj / det``) with ``transpose``."""
    # Cofactor (i, j) of a 3×3 in row-major flat indices: the 2×2 minors with their signs
    # folded into the factor order.
    cof = np.array([[4, 8, 5, 7], [5, 6, 3, 8], [3, 7, 4, 6],
                    [2, 7, 1, 8], [0, 8, 2, 6], [1, 6, 0, 7],
                    [1, 5, 2, 4], [2, 3, 0, 5], [0, 4, 1, 3]])
    if transpose:
        cof = cof.reshape(3, 3, 4).transpose(1, 0, 2).reshape(9, 4)
    terms = width * (cof // 3) + cof % 3
    # Grouped (..., 2, 9, 2) → the two products of every entry come from one multiply.
    return np.ascontiguousarray(terms.reshape(9, 2, 2).transpose(1, 0, 2))


_COFACTOR_TERMS = {(w, t): _terms(w, t) for w in (3, 4) for t in (False, True)}


def _cofactor_entries(a, transpose=False):
    """``(entries (..., 9), det (...))``: the cofactor matrix (or with ``transpose`` the
    adjugate) of the upper 3×3 of ``a`` (..., 3, 3) or (..., 4, 4), flattened row-major, and
    the determinant of that 3×3 by its Laplace expansion along the first row.

    Written out (rather than ``np.linalg.inv``) because for batches of 3×3 matrices it is
    several times faster and gives the inverse transpose (``cof / det``) without a transpose.
    All nine entries come from one gather of their factors straight from ``a`` (a 4×4 needs no
    copy of its 3×3 block) and two array operations: for the small batches of a skeleton the
    number of NumPy calls, not their arithmetic, is most of the cost.
    """
    width = a.shape[-1]
    flat = a.reshape(a.shape[:-2] + (width * width,))
    f = np.take(flat, _COFACTOR_TERMS[width, transpose], axis=-1)
    products = f[..., 0] * f[..., 1]  # (..., 2, 9): a[p] a[q] and a[r] a[s] of every entry
    c = products[..., 0, :] - products[..., 1, :]
    # Cofactors (0, 0), (0, 1), (0, 2) are entries 0, 1, 2 of the cofactor matrix and 0, 3, 6
    # of the adjugate; added in the expansion's order (a sum over a short axis costs more).
    p = flat[..., :3] * (c[..., 0:7:3] if transpose else c[..., :3])
    return c, p[..., 0] + p[..., 1] + p[..., 2]


def _cofactors(a):
    """Cofactor matrix of (..., 3, 3) ``a`` and its determinant: ``a⁻¹ = cof(a)ᵀ / det``."""
    c, det = _cofactor_entries(a)
    return c.reshape(a.shape[:-2] + (3, 3)), det


def _invertible_cofactors(a, name, transpose):
    """:func:`_cofactor_entries` ``(entries, det)`` of ``a``, raising InputError naming ``name``
    and the first matrix whose upper 3×3 is singular."""
    c, det = _cofactor_entries(a, transpose)
    block = a[..., :3, :3]
    # A singular linear part has no inverse; compare |det| with the scale of the entries so a
    # tiny but well-conditioned matrix (a scale of 1e-6) is still accepted. The smallest |det|
    # of the batch against its largest entry proves every matrix regular in four NumPy calls:
    # with twice the threshold, no rounding of the cubes (float32, a vectorized pow) can let it
    # pass a matrix the test rejects. A non-finite entry makes its determinant NaN or infinite,
    # so the bound fails. Only a batch that fails it (mixed scales, a singular or a non-finite
    # matrix) is tested matrix by matrix.
    largest = float(np.abs(block).max(initial=0))
    if not float(np.abs(det).min(initial=np.inf)) > 2e-14 * (largest * largest * largest):
        scale = np.abs(block).max(axis=(-2, -1))
        # Non-finite matrices pass through as NaN, spoiling only their own results.
        raise_where(~(np.abs(det) > 1e-14 * scale**3) & np.isfinite(det), name,
                    "linear part (upper 3x3) is singular and has no inverse")
    return c, det


def compose_trs(translation, rotation_xyzw, scale=None):
    """``M = T R S`` (..., 4, 4) from translation (..., 3), quaternion (..., 4), scale (..., 3).

    ``scale`` may be None (1) or a scalar; the quaternion need not be unit (eq. 4.45 divides by
    its norm), but zero raises InputError.
    """
    parts = [translation, rotation_xyzw] + ([] if scale is None else [scale])
    dtype = result_dtype(*parts)
    t = as_float_array(translation, "translation", 3, dtype, "translations")
    r = quat.to_matrix(as_float_array(rotation_xyzw, "rotation_xyzw", 4, dtype, "quaternions (x, y, z, w)"))
    if scale is not None:
        s = as_float_array(scale, "scale", None, dtype, "scale factors")
        if s.ndim and s.shape[-1] != 3:
            raise InputError(f"scale: expected a scalar or shape (..., 3), got shape {s.shape}")
        r = r * s[..., None, :] if s.ndim else r * s
    batch = np.broadcast_shapes(t.shape[:-1], r.shape[:-2])
    m = np.zeros(batch + (4, 4), dtype)
    m[..., :3, :3] = r
    m[..., :3, 3] = t
    m[..., 3, 3] = 1
    return m


def decompose_trs(m):
    """``(translation (..., 3), rotation_xyzw (..., 4), scale (..., 3))`` with ``m = T R S``.

    The scale is the length of each column of the linear part. A negative determinant (a
    mirror) cannot be a rotation; by convention it goes into the x scale, which is then
    negative, so ``compose_trs`` of the result rebuilds ``m``. Shear is not representable: the
    rotation is then the nearest one :func:`animkit.math.quat.from_matrix` finds. A zero column
    (zero scale) raises InputError.
    """
    m = _affine(m, "m", result_dtype(m))
    a = m[..., :3, :3]
    s = np.sqrt((a * a).sum(axis=-2))
    raise_where((s == 0).any(axis=-1), "m", "a column of the linear part is zero (zero scale)")
    _, det = _cofactor_entries(m)
    s[..., 0] = np.where(det < 0, -s[..., 0], s[..., 0])
    return m[..., :3, 3].copy(), quat.from_matrix(a / s[..., None, :]), s


def affine_inverse(m):
    """Inverse of affine (..., 4, 4) ``m``: ``[A⁻¹, −A⁻¹ t; 0, 1]``.

    A last row other than (0, 0, 0, 1) (a projection) or a singular linear part raises
    InputError; use ``np.linalg.inv`` for general 4×4 matrices.
    """
    m = _affine(m, "m", result_dtype(m))
    adj, det = _invertible_cofactors(m, "m", transpose=True)
    inv_a = (adj / det[..., None]).reshape(m.shape[:-2] + (3, 3))
    out = np.empty(m.shape, m.dtype)
    out[..., :3, :3] = inv_a
    # A⁻¹ t by products and two sums (in order, without fused multiply-adds): a fraction of
    # matmul's cost on a skeleton's small batch; −(A⁻¹ t) is A⁻¹ (−t) exactly.
    p = inv_a * -m[..., None, :3, 3]
    np.add(p[..., 0] + p[..., 1], p[..., 2], out=out[..., :3, 3])
    out[..., 3, :] = _AFFINE_ROW
    return out


def normal_matrix(m):
    """(..., 3, 3) inverse transpose of the linear part of ``m`` (3×3 or 4×4), §4.1.7.

    Normals transform by it so they stay perpendicular to surfaces under non-uniform scale and
    shear; renormalize after. A singular linear part raises InputError.
    """
    m = _matrices(m, "m", result_dtype(m), ((3, 3), (4, 4)))
    cof, det = _invertible_cofactors(m, "m", transpose=False)
    return (cof / det[..., None]).reshape(m.shape[:-2] + (3, 3))


def _apply(m, x, name, translate):
    x_in = np.asarray(x)
    wide = result_dtype(m, x_in)
    m = _matrices(m, "m", wide, ((3, 4), (4, 4)) if translate else ((3, 3), (3, 4), (4, 4)))
    x = as_float_array(x_in, name, 3, wide, "3-vectors")
    if m.ndim == 2:
        # One matrix for many points: a single BLAS product.
        out = x @ m[:3, :3].T
        if translate:
            out += m[:3, 3]
    else:
        x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
        rows = [m[..., i, 0] * x0 + m[..., i, 1] * x1 + m[..., i, 2] * x2 for i in range(3)]
        if translate:
            rows = [row + m[..., i, 3] for i, row in enumerate(rows)]
        out = np.stack(rows, axis=-1)
    return out.astype(result_dtype(x_in), copy=False)


def transform_points(m, p):
    """``A p + t`` for points ``p`` (..., 3) and affine ``m`` (..., 4, 4) (or (..., 3, 4)).

    Affine only: the last row is not read (projections need homogeneous clip coordinates,
    which :mod:`animkit.math.projection` users compute with the full 4×4).
    """
    return _apply(m, p, "p", translate=True)


def transform_vectors(m, v):
    """``A v``: directions (..., 3) under the linear part of ``m`` (no translation).

    Not for normals under non-rigid transforms: use :func:`normal_matrix` for those.
    """
    return _apply(m, v, "v", translate=False)


def rotation_between(s, t):
    """(..., 3, 3) rotation taking direction ``s`` onto direction ``t`` (eqs. 4.57–4.58).

    ``R = e I + h v vᵀ + [v]×`` with ``v = s × t``, ``e = s·t``, ``h = 1/(1+e)``. Each factor
    is taken from a well-conditioned form: ``1 + e = |ŝ + t̂|²/2`` and ``1 − e = |ŝ − t̂|²/2``
    (no cancellation near 180° and 0° respectively), the direction of ``v`` from
    ``ŝ × (ŝ + t̂)`` (see :func:`animkit.math.quat.half_way`) and its length from
    ``|v|² = (1 + e)(1 − e)``. Tying all three to one pair (1 ± e) keeps ``R`` orthogonal even
    though ``ŝ`` and ``t̂`` are unit only to rounding, which 180° would otherwise amplify
    (``h`` grows as 1/gap²). Opposite directions get the rotation by π about an axis ``u``
    perpendicular to ``s``, ``R = 2 u uᵀ − I``; equal ones the identity. Zero vectors raise
    InputError naming ``s`` or ``t``.
    """
    dtype = result_dtype(s, t)
    s, t = unit_vectors(s, "s", dtype), unit_vectors(t, "t", dtype)
    v, d2, opposite = half_way(s, t)
    minus = s - t
    plus_e, minus_e = 0.5 * d2, 0.5 * dot3(minus, minus)
    unit = 0.5 * (plus_e + minus_e)  # = 1 for exactly unit inputs
    plus_e, minus_e = plus_e / unit, minus_e / unit
    length = np.sqrt(dot3(v, v))
    v = v * (np.sqrt(plus_e * minus_e) / np.where(length == 0, 1, length))[..., None]
    if np.any(opposite):
        # Rotation by π about unit u: e = −1, h v vᵀ = 2 u uᵀ (v = u, h = 2) and no [v]× term.
        u = np.broadcast_to(any_perpendicular(s), v.shape)
        v = np.where(opposite[..., None], u, v)
    e = np.where(opposite, -1, 0.5 * (plus_e - minus_e))
    h = np.where(opposite, 2, 1 / np.where(opposite, 1, plus_e))
    skew = (~opposite).astype(dtype)
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    r = np.empty(v.shape[:-1] + (3, 3), dtype)
    r[..., 0, 0] = e + h * vx * vx
    r[..., 0, 1] = h * vx * vy - skew * vz
    r[..., 0, 2] = h * vx * vz + skew * vy
    r[..., 1, 0] = h * vx * vy + skew * vz
    r[..., 1, 1] = e + h * vy * vy
    r[..., 1, 2] = h * vy * vz - skew * vx
    r[..., 2, 0] = h * vx * vz - skew * vy
    r[..., 2, 1] = h * vy * vz + skew * vx
    r[..., 2, 2] = e + h * vz * vz
    return r

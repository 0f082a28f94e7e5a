"""Quaternions ``(..., 4)`` in ``(x, y, z, w)`` order (scalar last), after RTR4 §4.3.

Every function is vectorized over leading axes (broadcasting like NumPy), keeps float32 in →
float32 out and computes everything else in float64. Components are written out explicitly
instead of going through ``einsum``/``matmul``: for 4-vectors that is both faster and keeps the
formulas readable next to the book's equations.

Bad finite input (a zero quaternion or zero vector where a direction is needed, a reflection
matrix) raises :class:`animkit.errors.InputError` naming the argument; NaN and inf propagate to
the elements they touch and nowhere else.
"""

import numpy as np

from animkit import native
from animkit.errors import InputError

_native = native.load("_quat")
#: Below this many quaternions the NumPy path is as fast (the compiled call has a fixed cost).
NATIVE_MIN = 16

__all__ = [
    "multiply", "conjugate", "inverse", "normalize", "from_axis_angle", "to_axis_angle",
    "exp", "log", "power", "rotate", "from_matrix", "to_matrix", "slerp", "squad_tangent",
    "squad", "rotation_between",
]


# ---------------------------------------------------------------------------------------------
# argument handling shared by the math modules


def result_dtype(*arrays):
    """float32 when every floating array argument is float32, float64 otherwise.

    Python scalars (and non-NumPy values) do not take part, so ``slerp(q32, r32, 0.5)`` stays
    float32; integer arrays count as "not float32" and compute in float64.
    """
    kinds = [a.dtype for a in arrays if isinstance(a, (np.ndarray, np.generic))]
    if kinds and all(k == np.float32 for k in kinds):
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def as_float_array(x, name, last, dtype, what):
    """``x`` as a float array of ``dtype`` whose last axis has length ``last`` (None: any shape)."""
    try:
        a = np.asarray(x)
    except Exception as exc:  # ragged lists and other non-arrays
        raise InputError(f"{name}: expected a numeric array of {what}, got {type(x).__name__}") from exc
    if a.dtype.kind not in "biuf":
        raise InputError(f"{name}: expected a real numeric array of {what}, got dtype {a.dtype}")
    if last is not None and (a.ndim == 0 or a.shape[-1] != last):
        raise InputError(f"{name}: expected shape (..., {last}) {what}, got shape {a.shape}")
    return a.astype(dtype, copy=False)


def raise_where(bad, name, message, at=None):
    """Raise InputError naming ``name`` and the first batch index where ``bad`` holds.

    ``at = (start, batch)`` says that ``bad`` is the block of the flattened batch ``batch``
    starting at ``start`` (see :func:`_blocked`), so the index reported is the caller's.
    """
    if np.any(bad):
        first = np.argwhere(bad)[0] if np.ndim(bad) else ()
        if at is not None and np.ndim(bad):
            start, batch = at
            first = np.unravel_index(start + int(first[0]), batch) if batch else ()
        index = tuple(int(i) for i in first)
        where = f" at index {index}" if index else ""
        raise InputError(f"{name}: {message}{where}")


#: Rows per block of the blocked kernels. A kernel makes some 20-40 passes over its inputs;
#: blocks of this many rows keep every temporary in a core's L2 cache instead of streaming
#: each pass through main memory (to_matrix of 1e6 quaternions: 0.26 s in one piece, 0.08 s
#: in blocks, on the 2-core development machine).
BLOCK = 8192


def _blocked(kernel, batch, tail, dtype, *operands):
    """``kernel(out, *blocks, at=(start, batch))`` over the flattened ``batch``, BLOCK rows at a time.

    ``operands`` are ``(array, core_ndim)`` pairs: arrays whose batch shape is ``batch`` are
    flattened, batch-less ones (a scalar ``t``) are passed whole and broadcast in the kernel,
    others are broadcast to ``batch`` first. The kernel writes its ``(rows, *tail)`` result
    into ``out`` (a view of the final array, so no block is allocated or copied twice).
    """
    n = int(np.prod(batch, dtype=np.int64))
    if n <= BLOCK:
        # One block: the kernels broadcast by themselves, so skip flattening (small inputs are
        # dominated by per-call overhead, e.g. the joint-by-joint loops of a skeleton).
        # A single element gets a batch axis of 1 so that kernels may write with out=.
        lead = () if batch else (1,)
        out = np.empty(lead + batch + tail, dtype)
        kernel(out, *(a.reshape(lead + a.shape) for a, _ in operands), at=None)
        return out.reshape(batch + tail)
    flat = []
    for a, core in operands:
        own = a.shape[: a.ndim - core]
        if own == ():
            flat.append((a, False))
            continue
        if own != batch:
            a = np.broadcast_to(a, batch + a.shape[a.ndim - core:])
        flat.append((a.reshape((n,) + a.shape[a.ndim - core:]), True))
    out = np.empty((n,) + tail, dtype)
    for start in range(0, n, BLOCK):
        rows = slice(start, start + BLOCK)
        kernel(out[rows], *[a[rows] if split else a for a, split in flat], at=(start, batch))
    return out.reshape(batch + tail)


def _quat(q, name, dtype):
    return as_float_array(q, name, 4, dtype, "quaternions (x, y, z, w)")


def _vec3(v, name, dtype):
    return as_float_array(v, name, 3, dtype, "3-vectors")


def dot4(a, b):
    """Dot product over the last axis of 4-vectors, written out (faster than einsum for 4)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2] + a[..., 3] * b[..., 3]


def dot3(a, b):
    """Dot product over the last axis of 3-vectors."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross(a, b):
    """Cross product over the last axis of 3-vectors (no np.cross overhead)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _norm_checked(a, name, what, dot, at=None):
    """Euclidean norm over the last axis; a zero norm raises naming ``name``."""
    n = np.sqrt(dot(a, a))
    raise_where(n == 0, name, f"zero {what}", at)
    return n


def unit_vectors(v, name, dtype=None):
    """``v`` (..., 3) scaled to unit length; a zero vector raises InputError naming ``name``."""
    v = _vec3(v, name, result_dtype(v) if dtype is None else dtype)
    return v / _norm_checked(v, name, "vector has no direction", dot3)[..., None]


def any_perpendicular(s):
    """A unit vector perpendicular to each unit vector ``s`` (..., 3).

    Crosses ``s`` with the x or z axis, whichever makes the larger cross product: the result
    always keeps ``s_y`` and the larger of ``|s_x|``, ``|s_z|``, so its norm is ≥ 1/√3.
    """
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    use_z = np.abs(sx) > np.abs(sz)
    zero = np.zeros_like(sx)
    p = np.stack(
        [np.where(use_z, -sy, zero), np.where(use_z, sx, -sz), np.where(use_z, zero, sy)], axis=-1
    )
    return p / np.sqrt(dot3(p, p))[..., None]


def half_way(s, t):
    """Shared core of the rotation from unit ``s`` to unit ``t`` (eqs. 4.56–4.58).

    Returns ``v = s × t``, ``d2 = |s + t|² = 2(1 + s·t)`` and a mask of the (numerically)
    opposite pairs. Both are computed from ``d = s + t`` rather than from ``s·t``: near 180° the
    sum is exact to rounding of its tiny result, whereas ``1 + s·t`` cancels catastrophically
    (at π − 1e-9 it is 5e-19, below float64 resolution). ``s × d`` equals ``s × t`` but has no
    cancellation there because ``d`` is then perpendicular to ``s``.

    Pairs with ``|s + t|`` within 8 ulps of zero are opposite to working precision: any axis
    perpendicular to ``s`` is then exact to that many ulps of angle, and the caller uses one.
    """
    d = s + t
    d2 = dot3(d, d)
    eps = np.finfo(d.dtype).eps
    opposite = d2 <= (8 * eps) ** 2
    return cross(s, d), d2, opposite


# ---------------------------------------------------------------------------------------------
# algebra


def _multiply_kernel(out, p, q, at):
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # q_v' = p_w q_v + q_w p_v + p_v × q_v ;  w' = p_w q_w − p_v · q_v
    out[..., 0] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 1] = pw * qy + py * qw + pz * qx - px * qz
    out[..., 2] = pw * qz + pz * qw + px * qy - py * qx
    out[..., 3] = pw * qw - px * qx - py * qy - pz * qz


def multiply(p, q):
    """Hamilton product ``p q`` (apply ``q`` first, then ``p``), eq. 4.31 of RTR4."""
    dtype = result_dtype(p, q)
    p, q = _quat(p, "p", dtype), _quat(q, "q", dtype)
    batch = np.broadcast_shapes(p.shape[:-1], q.shape[:-1])
    return _blocked(_multiply_kernel, batch, (4,), dtype, (p, 1), (q, 1))


def conjugate(q):
    """``(−q_v, q_w)``: the inverse of a unit quaternion."""
    q = _quat(q, "q", result_dtype(q))
    out = -q
    out[..., 3] = q[..., 3]
    return out


def inverse(q):
    """``q* / n(q)²`` (eq. 4.32); a zero quaternion raises InputError."""
    q = _quat(q, "q", result_dtype(q))
    n2 = dot4(q, q)
    raise_where(n2 == 0, "q", "zero quaternion has no inverse")
    out = q / -n2[..., None]
    out[..., 3] = -out[..., 3]
    return out


def _unit_quat(q, name, dtype):
    q = _quat(q, name, dtype)
    return q / _norm_checked(q, name, "quaternion cannot be normalized", dot4)[..., None]


def normalize(q):
    """``q / n(q)``; a zero quaternion raises InputError."""
    return _unit_quat(q, "q", result_dtype(q))


def from_axis_angle(axis, angle):
    """Rotation by ``angle`` radians about ``axis`` (normalized here; zero raises): eq. 4.34."""
    dtype = result_dtype(axis, angle)
    axis = unit_vectors(axis, "axis", dtype)
    half = 0.5 * as_float_array(angle, "angle", None, dtype, "angles in radians")
    out = np.empty(np.broadcast_shapes(axis.shape[:-1], half.shape) + (4,), dtype)
    out[..., :3] = axis * np.sin(half)[..., None]
    out[..., 3] = np.cos(half)
    return out


def to_axis_angle(q):
    """``(axis (..., 3), angle (...))`` of the rotation ``q`` (any non-zero norm).

    The angle is in [0, π] (``q`` and ``−q`` give the same result); for the identity the axis
    is +x. The angle comes from ``atan2(|q_v|, |q_w|)``, accurate at every angle unlike
    ``acos(q_w)``, which loses half the digits near 0.
    """
    q = _quat(q, "q", result_dtype(q))
    nv = np.sqrt(dot3(q, q))
    raise_where((nv == 0) & (q[..., 3] == 0), "q", "zero quaternion is not a rotation")
    angle = 2 * np.arctan2(nv, np.abs(q[..., 3]))
    sign = np.where(q[..., 3] < 0, -1, 1).astype(q.dtype)
    # Written as "== 0" so that NaN stays NaN instead of becoming the default axis.
    safe = np.where(nv == 0, 1, nv)
    axis = q[..., :3] * (sign / safe)[..., None]
    axis[..., 0] = np.where(nv == 0, 1, axis[..., 0])
    return axis, angle


def exp(q):
    """Quaternion exponential ``e^{q_w} (sin|q_v| q_v/|q_v|, cos|q_v|)`` (eq. 4.35)."""
    q = _quat(q, "q", result_dtype(q))
    theta = np.sqrt(dot3(q, q))
    # sin(θ)/θ is accurate for every θ > 0 (no cancellation); only θ = 0 needs its limit 1.
    sinc = np.sin(theta) / np.where(theta == 0, 1, theta)
    sinc = np.where(theta == 0, 1, sinc)
    scale = np.exp(q[..., 3])
    out = np.empty_like(q)
    out[..., :3] = q[..., :3] * (scale * sinc)[..., None]
    out[..., 3] = scale * np.cos(theta)
    return out


def log(q):
    """Quaternion logarithm ``(u φ, ln n(q))`` with ``φ = atan2(|q_v|, q_w)`` (eq. 4.36).

    For a unit quaternion the real part is 0. A negative real ``q`` (no vector part) has no
    unique axis; +x is used. A zero quaternion raises InputError.
    """
    q = _quat(q, "q", result_dtype(q))
    nv = np.sqrt(dot3(q, q))
    w = q[..., 3]
    n2 = nv * nv + w * w
    raise_where(n2 == 0, "q", "zero quaternion has no logarithm")
    phi = np.arctan2(nv, w)
    # Where |q_v| = 0 the vector part is 0 whatever the ratio; for w < 0 the axis is then
    # arbitrary and +x is used (angle π).
    ratio = phi / np.where(nv == 0, 1, nv)
    out = np.empty_like(q)
    out[..., :3] = q[..., :3] * ratio[..., None]
    out[..., 0] = np.where((nv == 0) & (w < 0), np.pi, out[..., 0])
    out[..., 3] = 0.5 * np.log(n2)
    return out


def power(q, t):
    """``q^t = exp(t log q)`` (eq. 4.37): for unit ``q``, the rotation angle scaled by ``t``."""
    dtype = result_dtype(q)
    lq = log(_quat(q, "q", dtype))
    t = as_float_array(t, "t", None, dtype, "exponents")
    return exp(lq * t[..., None])


def rotate(q, v):
    """Rotate vectors ``v`` (..., 3) by ``q``: ``q v q⁻¹`` (eq. 4.38), without building a matrix.

    Uses ``v' = v + 2/n² (w (q_v × v) + q_v × (q_v × v))``, exact for any non-zero norm ``n``.
    The result takes the dtype of ``v`` (vertex data stays float32 under a float64 rotation);
    the arithmetic is done in the wider of the two.
    """
    q_in, v_in = np.asarray(q), np.asarray(v)
    wide = result_dtype(q_in, v_in)
    q = _quat(q_in, "q", wide)
    v = _vec3(v_in, "v", wide)
    n2 = dot4(q, q)
    raise_where(n2 == 0, "q", "zero quaternion is not a rotation")
    qv = q[..., :3]
    c1 = cross(qv, v)
    c2 = cross(qv, c1)
    out = v + (2 / n2)[..., None] * (q[..., 3:] * c1 + c2)
    return out.astype(result_dtype(v_in), copy=False)


# ---------------------------------------------------------------------------------------------
# matrices


def _to_matrix_kernel(m, q, at):
    # Eq. 4.45 with s = 2/n(q)²; the diagonal 1 − s(q_j² + q_k²) is written in its homogeneous
    # form (q_w² + q_i² − q_j² − q_k²)/n(q)², and each off-diagonal as s(q_i q_j ∓ q_w q_k): the
    # most accurate arrangement measured (max error 4.5e-16 against 8.0e-16 for products of
    # pre-scaled components, and SciPy's 5.9e-16, over 2e5 random rotations). The compiled twin
    # in animkit/native/_quat.c does the same operations in the same order.
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    n2 = xx + yy
    n2 += zz
    n2 += ww
    raise_where(n2 == 0, "q", "zero quaternion is not a rotation", at)
    s = 2 / n2
    h = s * 0.5
    o = m.reshape(m.shape[:-2] + (9,))
    for k, (a, b, c, d) in ((0, (ww, xx, yy, zz)), (4, (ww, yy, xx, zz)), (8, (ww, zz, xx, yy))):
        np.multiply(h, (a + b) - (c + d), out=o[..., k])
    # Off-diagonal pairs (entry of −, entry of +, q_i, q_j, q_k): s(q_i q_j ∓ q_w q_k).
    t = np.empty_like(n2)
    for minus, plus, i, j, k in ((1, 3, x, y, z), (6, 2, x, z, y), (5, 7, y, z, x)):
        a = np.multiply(i, j, out=xx)
        b = np.multiply(w, k, out=yy)
        np.multiply(s, np.subtract(a, b, out=t), out=o[..., minus])
        np.multiply(s, np.add(a, b, out=t), out=o[..., plus])


def to_matrix(q):
    """3×3 rotation matrix of ``q`` (eq. 4.45 with ``s = 2/n(q)²``; eq. 4.46 when unit)."""
    q = _quat(q, "q", result_dtype(q))
    if _native is None or q.size < 4 * NATIVE_MIN:
        return _blocked(_to_matrix_kernel, q.shape[:-1], (3, 3), q.dtype, (q, 1))
    # One compiled pass, the same arithmetic in the same order as _to_matrix_kernel (bit-equal).
    q = np.ascontiguousarray(q)
    out = np.empty(q.shape[:-1] + (3, 3), q.dtype)
    bad = _native.to_matrix(q, out, q.dtype == np.float64)
    if bad >= 0:
        raise_where(np.arange(q.size // 4).reshape(q.shape[:-1]) == bad, "q", "zero quaternion is not a rotation")
    return out


def _from_matrix_kernel(out, m, at):
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    raise_where(det <= 0, "m", "matrix with determinant <= 0 (a reflection or singular) is not a rotation", at)
    one = np.cbrt(det)
    trace = m00 + m11 + m22
    # 4 q_i q_k for the off-diagonal pairs (eq. 4.47 and the symmetric sums).
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
    xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
    # Which component is largest (eq. 4.50); ties and NaN fall through to the q_w case.
    big_x = (m00 > m11) & (m00 > m22) & (m00 > trace)
    big_y = ~big_x & (m11 > m22) & (m11 > trace)
    big_z = ~big_x & ~big_y & (m22 > trace)
    # Row k of the result is 4 q_k q (eq. 4.51 for the diagonal entry): pick the rows per element.
    out[..., 0] = np.where(big_x, one + m00 - m11 - m22, np.where(big_y, xy, np.where(big_z, xz, wx)))
    out[..., 1] = np.where(big_x, xy, np.where(big_y, one - m00 + m11 - m22, np.where(big_z, yz, wy)))
    out[..., 2] = np.where(big_x, xz, np.where(big_y, yz, np.where(big_z, one - m00 - m11 + m22, wz)))
    out[..., 3] = np.where(big_x, wx, np.where(big_y, wy, np.where(big_z, wz, one + trace)))
    out /= np.sqrt(dot4(out, out))[..., None]


def from_matrix(m):
    """Unit quaternion of a rotation matrix ``m`` (..., 3, 3) or (..., 4, 4) (its upper 3×3).

    The largest-component method of eqs. 4.47–4.51: whichever of m00, m11, m22 and the trace is
    largest tells which of |q_x|, |q_y|, |q_z|, |q_w| is largest (eq. 4.50); that component comes
    from its square (eq. 4.51), the others from sums and differences of off-diagonal pairs
    (eq. 4.47 and its symmetric counterparts), so nothing is ever divided by a small number.

    The "1" (``m33``) of eq. 4.51 is taken as ``det(m)^(1/3)``, which makes a uniformly scaled
    rotation give the same quaternion; the result is then normalized, so slightly
    non-orthogonal input (noise, accumulated round-off) still yields a unit quaternion near the
    closest rotation. A matrix with determinant ≤ 0 (a reflection or a singular matrix) is not
    a rotation and raises InputError.
    """
    m = as_float_array(m, "m", None, result_dtype(m), "rotation matrices")
    if m.ndim < 2 or m.shape[-2:] not in ((3, 3), (4, 4)):
        raise InputError(f"m: expected shape (..., 3, 3) or (..., 4, 4) matrices, got {m.shape}")
    return _blocked(_from_matrix_kernel, m.shape[:-2], (4,), m.dtype, (m, 2))


# ---------------------------------------------------------------------------------------------
# interpolation


def _slerp_unit(q, r, t, *, shortest, out=None):
    """Slerp (eq. 4.53) of unit quaternions with broadcast ``t`` (a float array of q's dtype).

    φ = 2 atan2(|q − r|, |q + r|) is accurate at every angle (``acos(q·r)`` is not near 0).
    Below φ = √eps the weights sin(aφ)/sin φ equal ``a`` to within φ²/6 < eps, so the plain
    linear weights are used there: that covers q = r (0/0) without a branch in the formula.
    """
    if shortest:
        # Shortest path: take r's antipode when it lies in the other hemisphere.
        r = np.where((dot4(q, r) < 0)[..., None], -r, r)
    dm, dp = q - r, q + r
    phi = 2 * np.arctan2(np.sqrt(dot4(dm, dm)), np.sqrt(dot4(dp, dp)))
    small = phi < np.sqrt(np.finfo(q.dtype).eps)
    sin_phi = np.sin(np.where(small, 1, phi))
    a = np.where(small, 1 - t, np.sin((1 - t) * phi) / sin_phi)
    b = np.where(small, t, np.sin(t * phi) / sin_phi)
    mixed = a[..., None] * q + b[..., None] * r
    return np.divide(mixed, np.sqrt(dot4(mixed, mixed))[..., None], out=out)


def _slerp_kernel(out, q, r, t, at):
    q = q / _norm_checked(q, "q", "quaternion cannot be normalized", dot4, at)[..., None]
    r = r / _norm_checked(r, "r", "quaternion cannot be normalized", dot4, at)[..., None]
    _slerp_unit(q, r, t, shortest=True, out=out)


def slerp(q, r, t):
    """Spherical linear interpolation from ``q`` (t = 0) to ``r`` (t = 1), eq. 4.53.

    Takes the shortest path (``r`` is replaced by ``−r`` when ``q·r < 0``), so it is well defined
    for q ≈ r and q ≈ −r alike; ``t`` outside [0, 1] extrapolates along the same great arc.
    Inputs are normalized first (zero raises); the output is unit. ``t`` broadcasts against the
    batch axes of ``q`` and ``r`` and takes their dtype.
    """
    dtype = result_dtype(q, r)
    q, r = _quat(q, "q", dtype), _quat(r, "r", dtype)
    t = as_float_array(t, "t", None, dtype, "interpolation parameters")
    batch = np.broadcast_shapes(q.shape[:-1], r.shape[:-1], t.shape)
    return _blocked(_slerp_kernel, batch, (4,), dtype, (q, 1), (r, 1), (t, 0))


def _align(q, ref):
    """``q`` or ``−q``, whichever is in the same hemisphere as ``ref``."""
    return np.where((dot4(q, ref) < 0)[..., None], -q, q)


def squad_tangent(q_prev, q, q_next):
    """Inner control quaternion ``a_i`` of squad at key ``q`` (eq. 4.54).

    The neighbours are first moved into ``q``'s hemisphere, so keys that flip sign between
    samples give the same tangent as their aligned versions. Inputs are normalized.
    """
    dtype = result_dtype(q_prev, q, q_next)
    q = _unit_quat(q, "q", dtype)
    q_prev = _align(_unit_quat(q_prev, "q_prev", dtype), q)
    q_next = _align(_unit_quat(q_next, "q_next", dtype), q)
    q_inv = conjugate(q)
    tangent = log(multiply(q_inv, q_prev)) + log(multiply(q_inv, q_next))
    return normalize(multiply(q, exp(tangent * -0.25)))


def squad(q_i, q_next, a_i, a_next, t):
    """Spherical cubic interpolation between keys ``q_i`` and ``q_next`` (eq. 4.55).

    ``a_i``, ``a_next`` are their tangents from :func:`squad_tangent`. When the keys lie in
    opposite hemispheres, ``q_next`` and ``a_next`` are negated together (same rotations), so
    the three inner slerps can follow the book literally, without per-slerp path flips that
    would break the curve's continuity. Inputs are normalized; the output is unit.
    """
    dtype = result_dtype(q_i, q_next, a_i, a_next)
    q_i, a_i = _unit_quat(q_i, "q_i", dtype), _unit_quat(a_i, "a_i", dtype)
    q_next, a_next = _unit_quat(q_next, "q_next", dtype), _unit_quat(a_next, "a_next", dtype)
    flip = (dot4(q_i, q_next) < 0)[..., None]
    q_next, a_next = np.where(flip, -q_next, q_next), np.where(flip, -a_next, a_next)
    t = as_float_array(t, "t", None, dtype, "interpolation parameters")
    outer = _slerp_unit(q_i, q_next, t, shortest=False)
    inner = _slerp_unit(a_i, a_next, t, shortest=False)
    return _slerp_unit(outer, inner, 2 * t * (1 - t), shortest=False)


# ---------------------------------------------------------------------------------------------
# vectors


def rotation_between(s, t):
    """Shortest-arc unit quaternion that rotates direction ``s`` onto direction ``t`` (eq. 4.56).

    ``q = (s × t / √(2(1+e)), √(2(1+e)) / 2)`` with ``2(1+e) = |ŝ + t̂|²`` computed from the sum
    of the unit vectors (see :func:`half_way`), accurate up to π − 1e-15 (float64). For s = t
    the result is the identity; for s = −t a rotation by π about an axis perpendicular to
    ``s``. Zero vectors raise InputError naming ``s`` or ``t``.
    """
    dtype = result_dtype(s, t)
    s, t = unit_vectors(s, "s", dtype), unit_vectors(t, "t", dtype)
    v, d2, opposite = half_way(s, t)
    d = np.sqrt(d2)
    out = np.empty(np.broadcast_shapes(v.shape[:-1], d.shape) + (4,), dtype)
    out[..., :3] = v / np.where(opposite, 1, d)[..., None]
    out[..., 3] = 0.5 * d
    if np.any(opposite):
        perp = np.broadcast_to(any_perpendicular(s), out[..., :3].shape)
        out[..., :3] = np.where(opposite[..., None], perp, out[..., :3])
        out[..., 3] = np.where(opposite, 0, out[..., 3])
    out /= np.sqrt(dot4(out, out))[..., None]
    return out

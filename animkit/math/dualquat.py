"""Unit dual quaternions ``(..., 8)`` for rigid transforms: real part ``(x, y, z, w)`` (the
rotation) then dual part ``(x, y, z, w)`` = ½ t q, RTR4 §4.4 and Kavan et al. 2008.

Vectorized over leading axes, float32 in → float32 out, otherwise float64; point transforms
return the points' dtype. :func:`blend` is dual-quaternion linear blending (DLB) over an
influence axis and is meant for whole meshes at once: ``(V, k, 8)`` with weights ``(V, k)``.
"""

import numpy as np

from animkit.errors import InputError

from . import quat
from .quat import as_float_array, cross, dot4, raise_where, result_dtype

__all__ = ["from_rigid", "to_rigid", "multiply", "normalize", "blend", "transform_points", "to_matrix"]


def _dq(dq, name, dtype):
    return as_float_array(dq, name, 8, dtype, "dual quaternions (real xyzw, dual xyzw)")


def _normalized(b, name, message):
    """Unit dual quaternion nearest ``b``: ``b / ‖b‖`` with the dual norm ``|r| + ε (r·d)/|r|``.

    Dividing by ``|r|`` alone leaves ``r·d ≠ 0`` after a blend; subtracting ``r (r·d)/|r|²``
    from the dual part makes it a true unit dual quaternion (a rigid motion) with the same
    rotation and the same translation ``2 d r*``.
    """
    r, d = b[..., :4], b[..., 4:]
    n2 = dot4(r, r)
    raise_where(n2 == 0, name, message)
    inv = 1 / np.sqrt(n2)
    out = np.empty_like(b)
    out[..., :4] = r * inv[..., None]
    out[..., 4:] = (d - r * (dot4(r, d) / n2)[..., None]) * inv[..., None]
    return out


def from_rigid(q, t):
    """Unit dual quaternion of "rotate by ``q`` (normalized; zero raises), then translate by
    ``t`` (..., 3)": ``(q, ½ (t, 0) q)``."""
    dtype = result_dtype(q, t)
    q = quat.normalize(as_float_array(q, "q", 4, dtype, "quaternions (x, y, z, w)"))
    t = as_float_array(t, "t", 3, dtype, "translations")
    out = np.empty(np.broadcast_shapes(q.shape[:-1], t.shape[:-1]) + (8,), dtype)
    out[..., :4] = q
    # ½ (t, 0) q written out (t has no scalar part; skinning calls this on every call):
    # vector part ½ (w t + t × q_v), scalar part −½ t · q_v.
    x, y, z, w = (q[..., i] for i in range(4))
    tx, ty, tz = (t[..., i] for i in range(3))
    out[..., 4] = w * tx + (ty * z - tz * y)
    out[..., 5] = w * ty + (tz * x - tx * z)
    out[..., 6] = w * tz + (tx * y - ty * x)
    out[..., 7] = -(tx * x + ty * y + tz * z)
    out[..., 4:] *= 0.5
    return out


def _translation(dq):
    """``t`` = vector part of ``2 d r*`` = ``2 (r_w d_v − d_w r_v + r_v × d_v)`` (unit dq)."""
    r, d = dq[..., :4], dq[..., 4:]
    rv, dv = r[..., :3], d[..., :3]
    return 2 * (r[..., 3:] * dv - d[..., 3:] * rv + cross(rv, dv))


def to_rigid(dq):
    """``(q (..., 4), t (..., 3))`` of a dual quaternion (normalized first; zero real part raises)."""
    dq = _normalized(_dq(dq, "dq", result_dtype(dq)), "dq", "zero real part is not a rigid transform")
    return dq[..., :4].copy(), _translation(dq)


def multiply(a, b):
    """Product ``a b`` (apply ``b`` first): ``(a_r b_r, a_r b_d + a_d b_r)``."""
    dtype = result_dtype(a, b)
    a, b = _dq(a, "a", dtype), _dq(b, "b", dtype)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype)
    out[..., :4] = quat.multiply(a[..., :4], b[..., :4])
    out[..., 4:] = quat.multiply(a[..., :4], b[..., 4:]) + quat.multiply(a[..., 4:], b[..., :4])
    return out


def normalize(dq):
    """Nearest unit dual quaternion: ``b / ‖b‖`` with the dual norm (see ``_normalized``).

    A zero real part raises InputError."""
    return _normalized(_dq(dq, "dq", result_dtype(dq)), "dq", "zero real part cannot be normalized")


def blend(dq, weights):
    """Dual-quaternion linear blending (Kavan et al. 2008) over the influence axis.

    ``dq`` (..., k, 8) unit dual quaternions and ``weights`` (..., k) → (..., 8) unit dual
    quaternions. Antipodality is resolved per element against the influence of largest weight:
    every influence whose real part lies in the other hemisphere enters with its sign flipped,
    so ``dq`` and ``−dq`` (the same motion) blend alike. With non-negative weights the blended
    real part cannot vanish; an element whose weights are all zero raises InputError.
    """
    dtype = result_dtype(dq, weights)
    dq = as_float_array(dq, "dq", 8, dtype, "dual quaternions (real xyzw, dual xyzw)")
    w = as_float_array(weights, "weights", None, dtype, "influence weights")
    if dq.ndim < 2 or w.ndim < 1 or w.shape[-1] != dq.shape[-2]:
        raise InputError(
            f"weights: expected shape (..., k) matching dq (..., k, 8), got {w.shape} for dq {dq.shape}"
        )
    k = dq.shape[-2]
    batch = np.broadcast_shapes(dq.shape[:-2], w.shape[:-1])
    dq = np.broadcast_to(dq, batch + (k, 8))
    w = np.broadcast_to(w, batch + (k,))
    pivot_index = np.argmax(w, axis=-1)
    pivot = np.take_along_axis(dq[..., :4], pivot_index[..., None, None], axis=-2)[..., 0, :]
    # Two contractions over the influence axis (one einsum each, no per-influence temporaries):
    # the hemisphere of every real part against the pivot's, then the signed weighted sum.
    side = np.einsum("...kc,...c->...k", dq[..., :4], pivot)
    out = np.einsum("...k,...kc->...c", np.where(side < 0, -w, w), dq)
    return _normalized(out, "weights", "weights are all zero (or cancel), nothing to blend")


def transform_points(dq, p):
    """Apply dual quaternions ``dq`` (..., 8) to points ``p`` (..., 3): ``R(q) p + t``.

    ``dq`` is normalized first (as :func:`normalize`). The result has the dtype of ``p``; the
    arithmetic is done in the wider of the two dtypes.
    """
    p_in = np.asarray(p)
    wide = result_dtype(dq, p_in)
    dq = _normalized(_dq(dq, "dq", wide), "dq", "zero real part is not a rigid transform")
    p = as_float_array(p_in, "p", 3, wide, "points")
    out = quat.rotate(dq[..., :4], p) + _translation(dq)
    return out.astype(result_dtype(p_in), copy=False)


def to_matrix(dq):
    """(..., 4, 4) rigid matrix ``[R t; 0 1]`` of ``dq`` (normalized first)."""
    q, t = to_rigid(dq)
    m = np.zeros(q.shape[:-1] + (4, 4), q.dtype)
    m[..., :3, :3] = quat.to_matrix(q)
    m[..., :3, 3] = t
    m[..., 3, 3] = 1
    return m

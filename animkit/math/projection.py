"""Projection, view and viewport matrices (RTR4 §4.7), column-vector convention.

Every projection takes near and far as positive distances along the view direction (§4.7.1's
advice) and four keywords:

- ``handedness``: "right" — the camera looks down −z (OpenGL); "left" — down +z (DirectX).
- ``zero_to_one``: NDC depth in [0, 1] instead of [−1, 1].
- ``reversed_z``: near maps to 1 and far to the low end of the range (0, or −1 without
  ``zero_to_one``), which spreads float depth precision evenly (Fig. 4.22).
- ``dtype``: of the returned matrix (built in float64 either way, then cast).

``convention="gl"`` is shorthand for right-handed, [−1, 1] (eq. 4.74) and ``convention="dx"``
for left-handed, [0, 1] (eq. 4.76). The depth row is written as z_clip = A·d + B with d the
distance along the view direction (d = −z_view right-handed, +z_view left-handed), and A, B
solved directly for the requested end values rather than by multiplying a flip matrix onto the
standard form: that keeps the infinite reversed form exact ([0, 0, 0, n]) and loses no bits.

Parameters broadcast: array arguments give a ``(..., 4, 4)`` stack.
"""

import numpy as np

from animkit.errors import InputError

_CONVENTIONS = {"gl": ("right", False), "dx": ("left", True)}


def _options(handedness, zero_to_one, convention):
    """Resolve (sign of the view direction along z, zero_to_one) from the keywords."""
    if convention is not None:
        if convention not in _CONVENTIONS:
            raise InputError(f"convention: expected 'gl' or 'dx', got {convention!r}")
        conv_hand, conv_z01 = _CONVENTIONS[convention]
        if handedness is not None and handedness != conv_hand:
            raise InputError(
                f"handedness: {handedness!r} contradicts convention={convention!r} ({conv_hand!r})"
            )
        if zero_to_one is not None and bool(zero_to_one) != conv_z01:
            raise InputError(
                f"zero_to_one: {zero_to_one!r} contradicts convention={convention!r} ({conv_z01})"
            )
        handedness, zero_to_one = conv_hand, conv_z01
    handedness = "right" if handedness is None else handedness
    if handedness not in ("right", "left"):
        raise InputError(f"handedness: expected 'right' or 'left', got {handedness!r}")
    return (-1.0 if handedness == "right" else 1.0), bool(zero_to_one)


def _depth_ends(zero_to_one, reversed_z):
    """NDC depth of the near and of the far plane."""
    low = 0.0 if zero_to_one else -1.0
    return (1.0, low) if reversed_z else (low, 1.0)


def _params(names, values):
    """Broadcast scalar-or-array parameters to float64; raise naming a non-finite one."""
    arrays = np.broadcast_arrays(*[np.asarray(v, dtype=np.float64) for v in values])
    for name, a in zip(names, arrays):
        if np.isnan(a).any():
            raise InputError(f"{name}: expected a number, got NaN")
    return arrays


def _distinct(name_a, a, name_b, b):
    if np.any(a == b):
        raise InputError(f"{name_a}, {name_b}: must differ (got {name_a} = {name_b}), "
                         "the projection would divide by zero")


def _finite(name, a):
    if not np.isfinite(a).all():
        raise InputError(f"{name}: expected a finite number, got {a}")


def _out(m, dtype):
    dtype = np.dtype(dtype)
    if dtype.kind != "f":
        raise InputError(f"dtype: expected a float dtype, got {dtype}")
    return m.astype(dtype)


def orthographic(left, right, bottom, top, near, far, *, handedness=None, zero_to_one=None,
                 reversed_z=False, convention=None, dtype=np.float64):
    """Orthographic projection of the box [l, r] × [b, t] × [near, far] (eqs. 4.63–4.66)."""
    s, z01 = _options(handedness, zero_to_one, convention)
    l, r, b, t, n, f = _params(("left", "right", "bottom", "top", "near", "far"),
                               (left, right, bottom, top, near, far))
    for name, v in zip(("left", "right", "bottom", "top", "near", "far"), (l, r, b, t, n, f)):
        _finite(name, v)
    _distinct("left", l, "right", r)
    _distinct("bottom", b, "top", t)
    _distinct("near", n, "far", f)
    zn, zf = _depth_ends(z01, reversed_z)
    m = np.zeros(l.shape + (4, 4))
    m[..., 0, 0] = 2.0 / (r - l)
    m[..., 0, 3] = -(r + l) / (r - l)
    m[..., 1, 1] = 2.0 / (t - b)
    m[..., 1, 3] = -(t + b) / (t - b)
    # z_ndc = A + B·d, linear in the distance d = s·z_view, hitting zn at near and zf at far.
    m[..., 2, 2] = s * (zf - zn) / (f - n)
    m[..., 2, 3] = (zn * f - zf * n) / (f - n)
    m[..., 3, 3] = 1.0
    return _out(m, dtype)


def frustum(left, right, bottom, top, near, far=None, *, handedness=None, zero_to_one=None,
            reversed_z=False, convention=None, dtype=np.float64):
    """Perspective projection of the frustum whose near rectangle is [l, r] × [b, t] at
    distance ``near`` (eqs. 4.71–4.76, as glFrustum for the GL form).

    ``far=None`` or ``inf`` gives the infinite far plane (eq. 4.73).
    """
    s, z01 = _options(handedness, zero_to_one, convention)
    far = np.inf if far is None else far
    l, r, b, t, n, f = _params(("left", "right", "bottom", "top", "near", "far"),
                               (left, right, bottom, top, near, far))
    for name, v in zip(("left", "right", "bottom", "top", "near"), (l, r, b, t, n)):
        _finite(name, v)
    _distinct("left", l, "right", r)
    _distinct("bottom", b, "top", t)
    if np.any(n <= 0):
        raise InputError(f"near: expected a positive distance for a perspective projection, got {n}")
    _distinct("near", n, "far", f)
    if np.any(f < n):
        raise InputError(f"far: expected a distance beyond near = {n}, got {f}")
    zn, zf = _depth_ends(z01, reversed_z)
    infinite = np.isinf(f)
    f_safe = np.where(infinite, 1.0, f)  # keeps the finite formula free of inf/inf
    m = np.zeros(l.shape + (4, 4))
    m[..., 0, 0] = 2.0 * n / (r - l)
    m[..., 0, 2] = -s * (r + l) / (r - l)
    m[..., 1, 1] = 2.0 * n / (t - b)
    m[..., 1, 2] = -s * (t + b) / (t - b)
    # z_clip = A·d + B with w = d, so z_ndc = A + B/d: zn at d = near, zf at d = far.
    a_fin = (zf * f_safe - zn * n) / (f_safe - n)
    b_fin = (zn - zf) * n * f_safe / (f_safe - n)
    m[..., 2, 2] = s * np.where(infinite, zf, a_fin)
    m[..., 2, 3] = np.where(infinite, (zn - zf) * n, b_fin)
    m[..., 3, 2] = s
    return _out(m, dtype)


def perspective(fovy, aspect, near, far=None, *, handedness=None, zero_to_one=None,
                reversed_z=False, convention=None, dtype=np.float64):
    """Symmetric perspective projection from the vertical field of view ``fovy`` (radians) and
    aspect = width / height (eq. 4.75, as gluPerspective for the GL form)."""
    fovy, aspect = _params(("fovy", "aspect"), (fovy, aspect))
    if np.any(~(np.asarray(near, dtype=np.float64) > 0)):
        raise InputError(f"near: expected a positive distance for a perspective projection, got {near}")
    _finite("fovy", fovy)
    _finite("aspect", aspect)
    if np.any((fovy <= 0) | (fovy >= np.pi)):
        raise InputError(f"fovy: expected an angle in radians in (0, pi), got {fovy}")
    if np.any(aspect <= 0):
        raise InputError(f"aspect: expected width / height > 0, got {aspect}")
    near_arr = np.asarray(near, dtype=np.float64)
    top = near_arr * np.tan(fovy / 2.0)
    right = top * aspect
    m = frustum(-right, right, -top, top, near, far, handedness=handedness,
                zero_to_one=zero_to_one, reversed_z=reversed_z, convention=convention)
    # c = 1 / tan(fovy / 2) exactly as eq. 4.75 writes it (the frustum route rounds twice).
    c = 1.0 / np.tan(fovy / 2.0)
    m[..., 0, 0] = c / aspect
    m[..., 1, 1] = c
    return _out(m, dtype)


def ndc_depth(projection, z_view):
    """NDC depth of view-space z (eq. 4.78): (P₂₂ z + P₂₃) / (P₃₂ z + P₃₃).

    Computed in the promoted dtype of the inputs, so a float32 matrix and float32 depths show
    what a float32 pipeline resolves.
    """
    p = np.asarray(projection)
    z = np.asarray(z_view)
    if p.shape[-2:] != (4, 4):
        raise InputError(f"projection: expected shape (..., 4, 4), got {p.shape}")
    dtype = np.result_type(p.dtype, z.dtype, np.float32)
    p = p.astype(dtype, copy=False)
    z = z.astype(dtype, copy=False)
    a, b, c, d = p[..., 2, 2], p[..., 2, 3], p[..., 3, 2], p[..., 3, 3]
    perspective = (d == 0) & (c != 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        # Perspective rows as A + B / (c z): every operation is one correctly rounded step of a
        # monotonic function, so the computed depth is monotonic in z in any precision (the
        # textbook (a z + b) / (c z) rounds twice on each side and can step backwards).
        persp = a / np.where(c != 0, c, 1) + b / (c * z)
        general = (a * z + b) / (c * z + d)
    return np.where(perspective, persp, general)


def log_depth(w, far, *, zero_to_one=False):
    """Kemen's logarithmic depth (eq. 4.79): the clip-space z to output for clip w.

    OpenGL form z = w (log₂(max(1e-6, 1 + w)) f_c − 1); DirectX form (``zero_to_one``)
    z = w log₂(max(1e-6, 1 + w)) f_c / 2, with f_c = 2 / log₂(far + 1). Either way z / w maps
    to window depth log₂(1 + w) f_c / 2, 0 at the eye and 1 at the far plane. float32 in gives
    float32 out.
    """
    w = np.asarray(w)
    dtype = np.dtype(np.float32 if w.dtype == np.float32 else np.float64)
    w = w.astype(dtype, copy=False)
    far = float(far)
    if not np.isfinite(far) or far <= 0:
        raise InputError(f"far: expected a finite positive distance for log depth, got {far}")
    fc = dtype.type(2.0 / np.log2(far + 1.0))
    lg = np.log2(np.maximum(dtype.type(1e-6), 1 + w))
    if zero_to_one:
        return w * lg * fc / 2
    return w * (lg * fc - 1)


def look_at(eye, target, up, *, handedness="right", dtype=np.float64):
    """World → view matrix of a camera at ``eye`` looking at ``target``, y of the image along
    ``up``. Broadcasts over leading axes.

    The world is right-handed (data_formats/README.md). "right" is gluLookAt: x right, y up, the
    camera looks down −z. "left" is DirectX's left-handed view space: x right, y up, the camera
    looks down +z — the right-handed view mirrored in z (a reflection, determinant −1), so that
    with a left-handed projection it renders the same image, winding included.
    """
    if handedness not in ("right", "left"):
        raise InputError(f"handedness: expected 'right' or 'left', got {handedness!r}")
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    for name, v in (("eye", eye), ("target", target), ("up", up)):
        if v.shape[-1:] != (3,):
            raise InputError(f"{name}: expected shape (..., 3), got {v.shape}")
        if not np.isfinite(v).all():
            raise InputError(f"{name}: expected finite coordinates")
    eye, target, up = np.broadcast_arrays(eye, target, up)
    forward = target - eye
    fl = np.linalg.norm(forward, axis=-1, keepdims=True)
    if np.any(fl == 0):
        raise InputError("target: equals eye, so the view direction is undefined")
    forward = forward / fl
    side = np.cross(forward, up)
    sl = np.linalg.norm(side, axis=-1, keepdims=True)
    if np.any(sl <= 1e-12 * np.linalg.norm(up, axis=-1, keepdims=True)):
        raise InputError("up: parallel to the view direction (or zero), the camera roll is undefined")
    side = side / sl
    true_up = np.cross(side, forward)
    depth_axis = -forward if handedness == "right" else forward
    rot = np.stack([side, true_up, depth_axis], axis=-2)
    m = np.zeros(eye.shape[:-1] + (4, 4))
    m[..., :3, :3] = rot
    m[..., :3, 3] = -np.einsum("...ij,...j->...i", rot, eye)
    m[..., 3, 3] = 1.0
    return _out(m, dtype)


def viewport(width, height, *, zero_to_one=False, x=0.0, y=0.0, dtype=np.float64):
    """NDC → window matrix as glViewport(x, y, width, height) with glDepthRange(0, 1):
    x_w = x + (x_ndc + 1) W / 2, y_w = y + (y_ndc + 1) H / 2 (y up, pixel centres at +0.5),
    z_w = (z_ndc + 1) / 2, or z_ndc itself for a [0, 1] (``zero_to_one``) projection."""
    width, height = float(width), float(height)
    if not (width > 0 and height > 0 and np.isfinite(width) and np.isfinite(height)):
        raise InputError(f"width, height: expected positive sizes, got {width} x {height}")
    m = np.eye(4)
    m[0, 0], m[0, 3] = width / 2, x + width / 2
    m[1, 1], m[1, 3] = height / 2, y + height / 2
    if not zero_to_one:
        m[2, 2], m[2, 3] = 0.5, 0.5
    return _out(m, dtype)

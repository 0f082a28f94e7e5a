"""Triangle-mesh geometry shared by skinning, the codec and the renderer.

Positions are ``(..., V, 3)`` (any leading batch axes, e.g. frames); faces ``(T, 3)`` integer
indices shared by every batch element. Results keep the positions' float dtype.
"""

import numpy as np

from animkit.errors import InputError


def _check(positions, faces):
    positions = np.asarray(positions)
    if positions.dtype.kind != "f":
        positions = positions.astype(np.float64)
    faces = np.asarray(faces)
    if positions.ndim < 2 or positions.shape[-1] != 3:
        raise InputError(f"positions: expected shape (..., V, 3), got {positions.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
        raise InputError(f"faces: expected integer array of shape (T, 3), got {faces.dtype} {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= positions.shape[-2]):
        bad = int(np.flatnonzero((faces < 0).any(1) | (faces >= positions.shape[-2]).any(1))[0])
        raise InputError(
            f"faces: triangle {bad} = {faces[bad].tolist()} indexes outside the "
            f"{positions.shape[-2]} vertices"
        )
    return positions, faces


def face_normals(positions, faces, *, normalize=True):
    """Per-triangle normals (p1 - p0) x (p2 - p0), counter-clockwise front faces.

    Unnormalized, their length is twice the triangle's area, which is what area weighting wants.
    Zero-area triangles give a zero vector (never NaN) when normalized.
    """
    positions, faces = _check(positions, faces)
    p0 = positions[..., faces[:, 0], :]
    n = np.cross(positions[..., faces[:, 1], :] - p0, positions[..., faces[:, 2], :] - p0)
    if normalize:
        length = np.linalg.norm(n, axis=-1, keepdims=True)
        # Guard against division by zero for degenerate triangles.
        n = n / np.where(length > 0, length, 1)
    return n


def vertex_normals(positions, faces):
    """Area-weighted average of the incident face normals, unit length.

    A vertex that no triangle (of non-zero area) touches gets a zero normal.
    """
    positions, faces = _check(positions, faces)
    fn = face_normals(positions, faces, normalize=False)
    v = positions.shape[-2]
    batch = positions.shape[:-2]
    flat = fn.reshape(-1, faces.shape[0], 3)
    nb = flat.shape[0]
    # Each triangle adds its (area-scaled) normal to its three corners: three weighted bincounts
    # over all batch elements at once, offsetting each element's vertex ids by b * V.
    corner = (np.arange(nb)[:, None] * v + faces.reshape(1, -1)).reshape(-1)
    weights = np.repeat(flat, 3, axis=1).reshape(-1, 3)
    out = np.stack(
        [np.bincount(corner, weights=weights[:, axis], minlength=nb * v) for axis in range(3)],
        axis=-1,
    ).reshape(nb, v, 3)
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    out = out / np.where(length > 0, length, 1)
    return out.reshape(*batch, v, 3).astype(positions.dtype, copy=False)


def triangle_areas(positions, faces):
    """Area of each triangle, ``(..., T)``."""
    return 0.5 * np.linalg.norm(face_normals(positions, faces, normalize=False), axis=-1)


def bounding_box(positions):
    """(lo, hi) corners over every frame and vertex, float64 ``(3,)`` each.

    Non-finite coordinates raise InputError naming the first offending entry.
    """
    positions = np.asarray(positions)
    if positions.ndim == 0 or positions.shape[-1] != 3:
        raise InputError(f"positions: expected (..., 3) coordinates, got shape {positions.shape}")
    if positions.size == 0:
        raise InputError("positions: no vertices")
    # Reducing an (N, 3) array over axis 0 walks it three values at a time (~10x slower than a
    # wide reduction): fold it into rows of 192 values (64 points) first, then the leftover.
    flat = np.ascontiguousarray(positions).reshape(-1)
    wide = (flat.size // 192) * 192
    parts = [flat[:wide].reshape(-1, 192), flat[wide:].reshape(1, -1)] if wide else [flat.reshape(1, -1)]
    lo = np.min([p.min(0).reshape(-1, 3).min(0) for p in parts if p.size], axis=0).astype(np.float64)
    hi = np.max([p.max(0).reshape(-1, 3).max(0) for p in parts if p.size], axis=0).astype(np.float64)
    # min/max propagate NaN and keep infinities, so finite corners mean finite input.
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        where = np.argwhere(~np.isfinite(positions))[0]
        raise InputError(f"positions: non-finite value at index {tuple(int(i) for i in where)}")
    return lo, hi

"""Morphing (RTR4 §4.5): the linear morph of eq. 4.60 and blend shapes M = N + Σ wᵢ Dᵢ (eq. 4.61).

Blend shapes follow UsdSkel: offsets are dense (one per point) or sparse (``point_indices``);
weights may be negative or above 1; a shape may carry in-betweens — extra shapes at given
weights (USD: ``inbetweens:NAME`` with its ``weight``). Together with the rest shape (weight 0)
and the primary shape (weight 1) they form a sorted list of sub-shapes, and a weight w blends
the two neighbours that bracket it linearly (below the first or above the last sub-shape it
extrapolates from the nearest pair, so with no in-betweens the contribution is w · offsets).
Normal offsets, when present, are blended the same way and the normals renormalized.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from animkit.anim.skinning import frames_result
from animkit.errors import InputError


def _offsets(name, value, count=None):
    a = np.asarray(value, dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != 3 or (count is not None and a.shape[0] != count):
        expected = f"({count}, 3)" if count is not None else "(N, 3)"
        raise InputError(f"{name}: expected shape {expected}, got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name}: point {int(np.argwhere(~np.isfinite(a))[0, 0])} has a non-finite offset")
    a.flags.writeable = False
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Inbetween:
    """An in-between shape of a BlendShape: ``offsets`` (N, 3) float32 reached at ``weight``
    (any value other than 0 and 1), optional ``normal_offsets`` (N, 3)."""

    weight: float
    offsets: np.ndarray
    normal_offsets: np.ndarray | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class BlendShape:
    """One morph target.

    Fields:
      name            channel name (matched to a Clip's ``blend_shape_names``)
      offsets         (N, 3) float32 point offsets D (N = V when dense); None (a shape that
                      only moves normals, as USD allows) means zeros of the length of
                      ``point_indices`` or ``normal_offsets``
      point_indices   (N,) int32 points the offsets apply to, or None for dense offsets
      normal_offsets  (N, 3) float32 or None
      inbetweens      tuple of Inbetween (sorted by weight on construction); they share
                      ``point_indices``
    """

    name: str
    offsets: np.ndarray
    point_indices: np.ndarray | None = None
    normal_offsets: np.ndarray | None = None
    inbetweens: tuple = ()

    def __post_init__(self):
        offsets = self.offsets
        if offsets is None:
            like = self.point_indices if self.point_indices is not None else self.normal_offsets
            if like is None:
                raise InputError(f"{self.name}.offsets: missing, and no point_indices or normal_offsets give the count")
            offsets = np.zeros((len(like), 3), np.float32)
        offsets = _offsets(f"{self.name}.offsets", offsets)
        n = offsets.shape[0]
        idx = self.point_indices
        if idx is not None:
            idx = np.asarray(idx)
            if idx.shape != (n,) or (idx.size and idx.dtype.kind not in "iu"):
                raise InputError(f"{self.name}.point_indices: expected ({n},) integers (one per offset), got {idx.dtype} {idx.shape}")
            if idx.size and idx.min() < 0:
                raise InputError(f"{self.name}.point_indices: offset {int(np.argmin(idx))} has negative point index")
            idx = idx.astype(np.int32)
            idx.flags.writeable = False
        normals = None if self.normal_offsets is None else _offsets(f"{self.name}.normal_offsets", self.normal_offsets, n)
        between = []
        for b in self.inbetweens:
            w = float(b.weight)
            if not np.isfinite(w) or w in (0.0, 1.0):
                raise InputError(f"{self.name}.inbetweens: weight {w} is not allowed (0 and 1 are the rest and primary shapes)")
            between.append(Inbetween(
                w, _offsets(f"{self.name}.inbetweens[{w}].offsets", b.offsets, n),
                None if b.normal_offsets is None else _offsets(f"{self.name}.inbetweens[{w}].normal_offsets", b.normal_offsets, n),
            ))
        between.sort(key=lambda b: b.weight)
        if len({b.weight for b in between}) != len(between):
            raise InputError(f"{self.name}.inbetweens: two in-betweens share one weight")
        set_ = object.__setattr__
        set_(self, "name", str(self.name))
        set_(self, "offsets", offsets)
        set_(self, "point_indices", idx)
        set_(self, "normal_offsets", normals)
        set_(self, "inbetweens", tuple(between))

    @functools.cached_property
    def _point_range(self):
        """``(largest point index, whether the indices are distinct)`` of a sparse shape, found
        once (the shape is immutable; every evaluation asks). Strictly increasing indices,
        USD's usual order, are distinct without np.unique's sort."""
        idx = self.point_indices
        if not idx.size:
            return -1, True
        distinct = bool((idx[1:] > idx[:-1]).all()) or np.unique(idx).size == idx.size
        return int(idx.max()), distinct

    def sub_shapes(self):
        """(weights (n,), offsets (n, N, 3), normal offsets (n, N, 3) or None), sorted by weight,
        including the rest shape at 0 (zero offsets) and the primary shape at 1."""
        zero = np.zeros_like(self.offsets)
        items = [(0.0, zero, zero), (1.0, self.offsets, self.normal_offsets)]
        items += [(b.weight, b.offsets, b.normal_offsets) for b in self.inbetweens]
        items.sort(key=lambda item: item[0])
        has_normals = self.normal_offsets is not None or any(b.normal_offsets is not None for b in self.inbetweens)
        normals = np.stack([zero if n is None else n for _, _, n in items]) if has_normals else None
        return np.array([w for w, _, _ in items]), np.stack([o for _, o, _ in items]), normals


def sub_shape_weights(shape_weights, weights):
    """Coefficient of each sub-shape ``(..., n)`` for shape weights ``(...)``: the bracketing
    pair of the sorted sub-shape weights ``shape_weights (n,)`` blended linearly."""
    ws = np.asarray(shape_weights, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    i = np.clip(np.searchsorted(ws, w, side="right") - 1, 0, ws.shape[0] - 2)
    alpha = (w - ws[i]) / (ws[i + 1] - ws[i])
    out = np.zeros(w.shape + ws.shape)
    np.put_along_axis(out, i[..., None], (1 - alpha)[..., None], axis=-1)
    np.put_along_axis(out, (i + 1)[..., None], alpha[..., None], axis=-1)
    return out


def apply_blend_shapes(points, shapes, weights, *, normals=None):
    """Morph ``points`` (V, 3) by ``shapes`` (sequence of BlendShape) with ``weights`` (S,) or
    (F, S): M = N + Σ wᵢ Dᵢ (eq. 4.61), in-betweens as the module says.

    Returns points ``(V, 3)`` or ``(F, V, 3)`` (the weights' leading shape), and when ``normals``
    (V, 3) are given a tuple ``(points, normals)`` with the normal offsets added and the normals
    renormalized. Shapes whose weight is 0 on every frame cost nothing. Keeps float32 points
    float32.
    """
    p = np.asarray(points)
    dtype = p.dtype if p.dtype in (np.float32, np.float64) else np.float64
    p = p.astype(dtype, copy=False)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points: expected shape (V, 3), got {p.shape}")
    shapes = list(shapes)
    w = np.asarray(weights, dtype=np.float64)
    single = w.ndim == 1
    w2 = w[None] if single else w
    if w2.ndim != 2 or w2.shape[1] != len(shapes):
        raise InputError(f"weights: expected shape ({len(shapes)},) or (F, {len(shapes)}) (one per blend shape), got {w.shape}")
    if not np.isfinite(w2).all():
        f, s = (int(i) for i in np.argwhere(~np.isfinite(w2))[0])
        raise InputError(f"weights: frame {f}, shape {s} is not finite")
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=dtype)
        if n.shape != p.shape:
            raise InputError(f"normals: expected the shape of points {p.shape}, got {n.shape}")
    frames, count = w2.shape[0], p.shape[0]
    out = np.broadcast_to(p, (frames, count, 3)).copy()
    out_n = None if n is None else np.broadcast_to(n, (frames, count, 3)).copy()
    for s, shape in enumerate(shapes):
        active = w2[:, s] != 0
        if not active.any():
            continue  # weight 0 everywhere: skipped
        sub_w, sub_offsets, sub_normals = shape.sub_shapes()
        coeff = sub_shape_weights(sub_w, w2[:, s]).astype(dtype)  # (F, n)
        delta = np.tensordot(coeff, sub_offsets.astype(dtype, copy=False), axes=1)  # (F, N, 3)
        _add(out, delta, shape, count)
        if out_n is not None and sub_normals is not None:
            _add(out_n, np.tensordot(coeff, sub_normals.astype(dtype, copy=False), axes=1), shape, count)
    return frames_result(out, out_n, single)


def _add(target, delta, shape, count):
    if shape.point_indices is None:
        if delta.shape[1] != count:
            raise InputError(f"{shape.name}.offsets: {delta.shape[1]} dense offsets for {count} points")
        target += delta
        return
    idx = shape.point_indices
    largest, distinct = shape._point_range
    if largest >= count:
        k = int(np.argmax(idx))
        raise InputError(f"{shape.name}.point_indices: offset {k} names point {int(idx[k])}, the mesh has {count}")
    if distinct:
        target[:, idx] += delta
    else:  # repeated point indices accumulate, as UsdSkel does (np.add.at is slower: only here)
        np.add.at(target, (slice(None), idx), delta)


def linear_morph(p0, p1, t, t0, t1):
    """Eq. 4.60: m = (1 − s) p0 + s p1 with s = (t − t0)/(t1 − t0), held at p0 before t0 and at
    p1 after t1. ``t`` scalar → (V, 3); ``t`` (F,) → (F, V, 3)."""
    a = np.asarray(p0)
    b = np.asarray(p1)
    if a.shape != b.shape or a.ndim < 1 or a.shape[-1] != 3:
        raise InputError(f"p1: expected the shape of p0 {a.shape} ending in 3, got {b.shape}")
    if not t1 > t0:
        raise InputError(f"t1: expected t1 > t0, got t0={t0}, t1={t1}")
    dtype = np.result_type(a, b) if np.result_type(a, b) in (np.float32, np.float64) else np.float64
    s = np.clip((np.asarray(t, dtype=np.float64) - t0) / (t1 - t0), 0.0, 1.0)
    s = s.reshape(s.shape + (1,) * a.ndim).astype(dtype)
    return ((1 - s) * a.astype(dtype) + s * b.astype(dtype)).astype(dtype, copy=False)

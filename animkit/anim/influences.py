"""Joint influences of skinned vertices: sparse ``indices (V, k)`` and ``weights (V, k)``.

USD convention (and animkit's default): weights are used as given, not renormalized; negative
weights and sums other than 1 are allowed. Unused slots have weight 0 (their index must still
name a joint). ``normalized()`` rescales every vertex's weights to sum to 1.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from animkit.errors import InputError


def check_influences(indices, weights, *, joint_count=None, vertex_count=None):
    """Validated ``(indices int32 (V, k), weights float (V, k))``.

    Raises InputError naming the first offending vertex for: shape mismatches, non-integer
    indices, indices outside ``[0, joint_count)``, non-finite weights. Weights keep float32/64
    (anything else becomes float32).
    """
    idx = np.asarray(indices)
    w = np.asarray(weights)
    if idx.ndim == 1:
        idx = idx[:, None]
    if w.ndim == 1:
        w = w[:, None]
    if idx.ndim != 2:
        raise InputError(f"indices: expected shape (V, k) joint indices, got {idx.shape}")
    if idx.size and idx.dtype.kind not in "iu":
        raise InputError(f"indices: expected integer joint indices, got dtype {idx.dtype}")
    if w.shape != idx.shape:
        raise InputError(f"weights: expected the shape of indices {idx.shape}, got {w.shape}")
    if vertex_count is not None and idx.shape[0] != vertex_count:
        raise InputError(f"indices: {idx.shape[0]} rows of influences for {vertex_count} points")
    if w.dtype not in (np.float32, np.float64):
        if w.size and w.dtype.kind not in "fiu":
            raise InputError(f"weights: expected float weights, got dtype {w.dtype}")
        w = w.astype(np.float32)
    # One test each proves the common case (every weight finite, every index in range); only
    # a failure builds the masks that name the vertex.
    if not np.isfinite(w).all():
        v = int(np.argwhere(~np.isfinite(w))[0, 0])
        raise InputError(f"weights: vertex {v} has a non-finite weight {w[v].tolist()}")
    if idx.size and (idx.min() < 0 or (joint_count is not None and idx.max() >= joint_count)):
        lo = idx < 0
        hi = idx >= joint_count if joint_count is not None else np.zeros_like(lo)
        v = int(np.argwhere(lo | hi)[0, 0])
        expected = f"[0, {joint_count})" if joint_count is not None else "≥ 0"
        raise InputError(f"indices: vertex {v} has joint indices {idx[v].tolist()}, expected values in {expected}")
    return idx.astype(np.int32, copy=False), w


def normalize_weights(weights):
    """Each row divided by its sum; rows that sum to 0 stay 0 (no NaN)."""
    w = np.asarray(weights)
    total = w.sum(axis=-1, keepdims=True)
    return w / np.where(total != 0, total, 1).astype(w.dtype)


@dataclasses.dataclass(frozen=True, eq=False)
class Influences:
    """Validated skin influences of V vertices, k per vertex.

    Fields:
      indices  (V, k) int32 joint indices (into the Skeleton's stored order)
      weights  (V, k) float32 weights, used as given (no renormalization)
    """

    indices: np.ndarray
    weights: np.ndarray

    def __post_init__(self):
        idx, w = check_influences(self.indices, self.weights)
        w = w.astype(np.float32, copy=False)
        idx.flags.writeable = False
        w.flags.writeable = False
        object.__setattr__(self, "indices", idx)
        object.__setattr__(self, "weights", w)

    @property
    def vertex_count(self) -> int:
        return self.indices.shape[0]

    def validate(self, joint_count):
        """Raise InputError unless every index names one of ``joint_count`` joints."""
        check_influences(self.indices, self.weights, joint_count=joint_count)
        return self

    def normalized(self) -> "Influences":
        return Influences(self.indices, normalize_weights(self.weights))

    def remapped(self, mapping) -> "Influences":
        """Indices passed through ``mapping`` (e.g. ``Skeleton.input_to_sorted`` or a mesh's own
        joint order → skeleton order)."""
        mapping = np.asarray(mapping)
        check_influences(self.indices, self.weights, joint_count=mapping.shape[0])
        return Influences(mapping[self.indices], self.weights)

"""Skinning (RTR4 §4.4): linear blend (eq. 4.59), dual quaternion (Kavan et al. 2008) and
center-of-rotation (Le & Hodgins 2016) skinning, as pure functions of arrays.

Shared contract of ``lbs``, ``dqs`` and ``cor``:

- ``points`` (V, 3) in the bind pose (world space of the bind transforms; for USD: the mesh
  points after geomBindTransform), or (F, V, 3) points that differ per frame (blend shapes,
  point samples): frame f's points are skinned by frame f's transforms. ``indices``/``weights``
  (V, k), ``skin_xforms`` (J, 4, 4) or (F, J, 4, 4) column-vector skinning transforms
  B_i(t) M_i⁻¹ (one (J, 4, 4) set serves every frame of (F, V, 3) points).
- Result (V, 3) when both points and transforms are one frame, else (F, V, 3), in the points'
  dtype (float32 stays float32). With ``normals`` (V, 3) or (F, V, 3) the result is a tuple
  ``(points, normals)``, the normals unit length.
- Weights are used as given, like UsdSkel (no renormalization, negative weights allowed);
  ``normalize_weights=True`` rescales each vertex's weights to sum to 1 first.
- Bad input raises InputError naming the offending vertex (indices out of range, NaN weights,
  shape mismatches) or argument (frame counts of points, normals and transforms that differ).
- ``threads=1``: the compiled kernels may split one call's vertex tiles between that many
  threads (each writes its own vertices' rows of the result: bit-identical results for any
  count); calls too small to pay for starting a thread stay on one. The NumPy path ignores it.

How the work is organised: with the compiled kernels (``animkit/native/_skin.c``, the default
when built) each call is one fused pass per vertex over its non-zero influences (the plan's CSR
``csr``), all frames at once, in the points' dtype. The CoR kernel, and the DQS kernel when every
joint is a rotation, take the transforms as given and make their own joint data (quaternions or
dual quaternions aligned per (joint, pivot) pair: ``_compiled_cor``, ``_compiled_dqs``); LBS's
3×4 rows, and DQS's stretches and dual quaternions when a joint scales, are prepared here. The
kernels run AVX-512 or AVX2 copies of their loops where the CPU has them (same bits as the baseline copies). The NumPy path below is the reference and the fallback
(``ANIMKIT_NO_NATIVE=1`` or no compiler); tests compare the two.

The NumPy path: a *plan* of the influences is built once and memoized (keyed by a
cheap checksum of indices, weights and joint count, confirmed by comparing the arrays). Joints
that no vertex uses are dropped (their transforms are never read), zero-weight slots vanish, and the vertices are ordered into
contiguous blocks: single-influence vertices by joint (they take a rigid path: one small
product per joint, no blending), then the others grouped by their largest-weight ("pivot")
joint, each group with the few joints its vertices use. Every frame's blend is then matrix
products over all frames at once:

- LBS multiplies the points' weighted homogeneous features ``[w·p, w]`` with the joints' 3×4
  matrices, so blended matrices are never formed. With few joints (``DENSE_JOINTS``) that is one
  dense product ``(V, 4·J) @ (4·J, 3·F)`` over all vertices (a single-influence vertex is then
  one sparse row; a separate path would cost more than the row); with many, one product per
  block, which skips the zeros.
- Per-frame points (F, V, 3) have no features to reuse, so LBS blends the joints' 3×4
  matrices per vertex instead (``_linear_per_frame``: the dense weights times the joints'
  (Ju, 12·F) matrices, or one product per block with many joints) and applies them with one
  elementwise pass per frame chunk.
- DQS and CoR multiply each pivot group's weights with its joints' (dual) quaternions (made by
  ``animkit.math.quat`` / ``animkit.math.dualquat``), flipped into the pivot joint's hemisphere,
  into structure-of-arrays buffers; the per-vertex rotation then runs on those component arrays
  (``_rotate_components``, ``_dual_quaternion_components``: the math module's formulas in that
  layout, tested equal to it, several times faster than its interleaved (..., 4) API here).
  Single-influence vertices move rigidly by their joint (one product, no blend, no
  normalization). Results are assembled in plan order and put in vertex order by one gather.

The NumPy path runs NumPy's OpenBLAS on one thread (``serial_blas``: these products are
small, and threads that wait for each other on a busy machine cost 10x), keep their big
temporaries in per-thread work arrays (``_scratch``: fresh multi-MB arrays page-fault on every
call) and run the per-vertex rotations by cache-sized blocks of frames (``_in_frame_blocks``).

``animkit bench skin`` times these strategies against gathering the k influences per vertex
(its "blend strategy" and "DQS per-vertex kernel" tables).
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import dataclasses
import functools
import glob
import hashlib
import math
import os
import threading
import zlib

import numpy as np

from animkit import native
from animkit.anim.influences import check_influences, normalize_weights as _normalize
from animkit.errors import InputError
from animkit.math import dualquat, quat, xform

#: The fused compiled kernels (``animkit/native/_skin.c``), or None: then the NumPy path runs.
_native = native.load("_skin")

#: Rigid-joint test of DQS: a joint whose 3×3 is a rotation to within this (relative) bound
#: skips the scale/shear blend; float32 round-off of composed TRS matrices is ~1e-7.
RIGID_TOLERANCE = 1e-6

#: LBS uses one dense product over all vertices up to this many used joints, blocks beyond
#: (``animkit bench skin``, "blend strategy": dense wins at 20 joints, blocks at 120).
DENSE_JOINTS = 48

#: Temporary arrays of one frame chunk hold about this many floats (bounds memory for long F).
_CHUNK_FLOATS = 1 << 23
#: The linear blends stream their product through a transpose: smaller chunks keep it in cache
#: (35k-vertex chain, 48 frames: 85 ms at 2^20-2^21 floats against 108-133 ms at 2^23).
_LINEAR_CHUNK_FLOATS = 1 << 21
#: The per-vertex rotation kernels run on about this many vertex-frames at a time, so that
#: their ~40 elementwise passes stay in cache (CesiumMan DQS kernel, 48 frames x 2815
#: vertices: 9.8-16.6 ms in one go, 6.9-9.9 ms by 16 frames, 7.5-9.2 ms by 8).
_KERNEL_ELEMENTS = 1 << 15


# ---------------------------------------------------------------------------------------------
# BLAS threads


@functools.lru_cache(maxsize=1)
def _openblas_threads():
    """(get, set) of the thread count of NumPy's bundled OpenBLAS (found by its exported
    ``*openblas*_{get,set}_num_threads*`` symbols), or None when NumPy uses another BLAS."""
    here = os.path.dirname(np.__file__)
    libs = glob.glob(os.path.join(here + ".libs", "*openblas*")) + glob.glob(os.path.join(here, ".dylibs", "*openblas*"))
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix, suffix in (("scipy_openblas", "64_"), ("scipy_openblas", ""), ("openblas", "64_"), ("openblas", "")):
            get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
            put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
            if get is not None and put is not None:
                get.restype, get.argtypes, put.argtypes = ctypes.c_int, [], [ctypes.c_int]
                return get, put
    return None


_serial_lock = threading.Lock()
_serial_depth = [0, 0]  # nesting depth, thread count to restore


@contextlib.contextmanager
def serial_blas():
    """Run NumPy's BLAS on one thread inside the block (restored after; nests, thread-safe).

    Skinning's products are small (CesiumMan: (3273, 76) @ (76, 144), ~1 ms on one core): on a
    busy machine OpenBLAS's threads wait for each other and the same product takes 10-20 ms
    (measured on the shared 2-core machine), while a second thread can save at most half of
    the 1 ms. Like ``OPENBLAS_NUM_THREADS=1``, but for these calls only. A no-op without
    OpenBLAS."""
    control = _openblas_threads()
    if control is None:
        yield
        return
    get, put = control
    with _serial_lock:
        if _serial_depth[0] == 0:
            _serial_depth[1] = get()
            if _serial_depth[1] > 1:
                put(1)
        _serial_depth[0] += 1
    try:
        yield
    finally:
        with _serial_lock:
            _serial_depth[0] -= 1
            if _serial_depth[0] == 0 and _serial_depth[1] > 1:
                put(_serial_depth[1])


def _serial(fn):
    """``fn`` run under ``serial_blas``."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with serial_blas():
            return fn(*args, **kwargs)
    return wrapper


# ---------------------------------------------------------------------------------------------
# input checks


def _points(points, name="points"):
    p = np.asarray(points)
    if p.ndim not in (2, 3) or p.shape[-1] != 3:
        raise InputError(f"{name}: expected shape (V, 3) or (F, V, 3), got {p.shape}")
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    if not np.isfinite(p).all():
        bad = np.argwhere(~np.isfinite(p))[0]
        where = f"vertex {int(bad[0])}" if p.ndim == 2 else f"frame {int(bad[0])}, vertex {int(bad[1])}"
        raise InputError(f"{name}: {where} is not finite")
    return p


def _xforms(skin_xforms):
    m = np.asarray(skin_xforms, dtype=np.float64)
    if m.ndim not in (3, 4) or m.shape[-2:] != (4, 4):
        raise InputError(f"skin_xforms: expected shape (J, 4, 4) or (F, J, 4, 4), got {m.shape}")
    return m


def _normals(normals, count, dtype):
    if normals is None:
        return None
    n = np.asarray(normals, dtype=dtype)
    if n.ndim not in (2, 3) or n.shape[-2:] != (count, 3):
        raise InputError(f"normals: expected shape ({count}, 3) or (F, {count}, 3) (one per point), got {n.shape}")
    return n


def _frame_count(m, p, n):
    """The frame count F of the call, checking that per-frame points, normals and transforms
    agree on it; None when all three are one frame."""
    counts = [(name, a.shape[0]) for name, a, ndim in (("skin_xforms", m, 4), ("points", p, 3), ("normals", n, 3))
              if a is not None and a.ndim == ndim]
    if not counts:
        return None
    name, frames = counts[0]
    for other, count in counts[1:]:
        if count != frames:
            raise InputError(f"{other}: {count} frames, expected {frames} (the frame count of {name})")
    return frames


# ---------------------------------------------------------------------------------------------
# the influence plan


@dataclasses.dataclass(frozen=True, eq=False)
class SkinPlan:
    """Sparse structure of a set of influences (see the module docstring). Positions are in
    the permuted order ``perm`` (position i holds vertex ``perm[i]``)."""

    key: bytes
    vertex_count: int
    joints: np.ndarray          # (Ju,) joints used by some vertex with a non-zero weight
    dense: np.ndarray           # (V, Ju) float64 weights, original vertex order
    perm: np.ndarray            # (V,) singles by joint, then multi by pivot, then weightless
    single_bounds: np.ndarray   # (Ju + 1,) positions of joint j's single-influence vertices
    single_weight: np.ndarray   # (Vs,) their weight
    multi: slice                # positions of the multi-influence vertices
    groups: tuple               # (start, stop, pivot, cols) relative to ``multi``, compact joints
    group_weights: tuple        # (Vg, Jg) float64 weights of each group on its cols
    weightless: np.ndarray      # vertices without any non-zero weight (original indices)
    inverse: np.ndarray         # (V,) position of each vertex in plan order
    multi_weights_t: np.ndarray  # (Ju, Vm) float64 weights of the multi block, transposed
    align: tuple                # (joint, reference joint) pairs: hemisphere alignment order
    csr: tuple                  # the compiled kernels' influences: row starts (V + 1,) int64,
                                # compact joints (nnz,) int32, pivot (V,) int32, weights (nnz,)
                                # float64 and float32 (a kernel computes in the points' type)
    pairs: tuple                # (joint, pivot) pairs of the multi-influence vertices' influences:
                                # the pair of each CSR influence (nnz,) int32 (-1 for single-
                                # influence vertices) and the pairs (P, 2) int32

    @property
    def multi_vertices(self) -> np.ndarray:
        return self.perm[self.multi]

    @functools.cached_property
    def row_slots(self) -> tuple:
        """The CoR kernel's shared weight rows: slot (V,) int32 (-1: none) and the slot count
        (``_row_slots``), made on CoR's first call (LBS and DQS never pay for it: a tenth of a
        second on the 35k chain)."""
        slot, count = _row_slots(self.dense, self.multi_vertices)
        slot.flags.writeable = False
        return slot, count

    def single_vertices(self, j) -> np.ndarray:
        return self.perm[self.single_bounds[j]:self.single_bounds[j + 1]]


# key → (copies of the arrays it was made from, value); see _recall / _remember.
_PLANS: "collections.OrderedDict[bytes, tuple]" = collections.OrderedDict()
_FEATURES: "collections.OrderedDict[tuple, tuple]" = collections.OrderedDict()
_CACHE_SIZE = 16


def _fingerprint(*arrays) -> bytes:
    """A cheap memoization key of arrays: dtypes, shapes and an Adler-32 of their bytes (~10x
    faster than ``digest``'s BLAKE2; a hit is confirmed by comparing the arrays themselves, so a
    collision costs a rebuild, never a wrong result)."""
    parts = []
    for a in arrays:
        a = np.ascontiguousarray(a)
        parts.append(f"{a.dtype.str}{a.shape}{zlib.adler32(a.view(np.uint8).reshape(-1)) if a.size else 0}")
    return "|".join(parts).encode()


def _recall(cache, key, arrays):
    """The value memoized under ``key`` for exactly these arrays, or None."""
    entry = cache.get(key)
    if entry is None:
        return None
    kept, value = entry
    if len(kept) != len(arrays) or not all(np.array_equal(k, a) for k, a in zip(kept, arrays)):
        return None
    cache.move_to_end(key)
    return value


def _remember(cache, key, value, arrays):
    """Memoize ``value`` under ``key`` with copies of the arrays it was made from."""
    cache[key] = (tuple(np.array(a) for a in arrays), value)
    if len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return value


def digest(*arrays) -> bytes:
    """A collision-resistant digest of arrays' dtypes, shapes and bytes (a memoization key
    where the inputs are not kept to compare, e.g. animkit.anim.cor's on-disk cache)."""
    h = hashlib.blake2b(digest_size=20)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.view(np.uint8).reshape(-1) if a.size else b"")
    return h.digest()


#: The key of the latest plan per (shapes, dtypes, joint count, normalization) of its inputs.
_LATEST: "collections.OrderedDict[tuple, bytes]" = collections.OrderedDict()


def _latest_plan(indices, weights, joint_count, normalize_weights, vertex_count):
    """The latest plan made from arrays equal to these, or None: equal arrays passed the checks
    already, so the repeated call (one rig, many clips) skips validation and fingerprint (on
    the 35k-vertex chain 1 ms of a 40 ms LBS call, on small rigs most of the fixed cost)."""
    if not (isinstance(indices, np.ndarray) and isinstance(weights, np.ndarray)):
        return None, None
    slot = (indices.shape, indices.dtype.str, weights.shape, weights.dtype.str, joint_count, bool(normalize_weights))
    key = _LATEST.get(slot)
    plan = None if key is None else _recall(_PLANS, key, (indices, weights))
    if plan is not None and vertex_count is not None and plan.vertex_count != vertex_count:
        plan = None  # the checked path names the mismatch
    return slot, plan


def skin_plan(indices, weights, joint_count, *, normalize_weights=False, vertex_count=None) -> SkinPlan:
    """The (memoized) SkinPlan of validated influences; raises InputError on bad input."""
    slot, plan = _latest_plan(indices, weights, joint_count, normalize_weights, vertex_count)
    if plan is not None:
        return plan
    idx, w = check_influences(indices, weights, joint_count=joint_count, vertex_count=vertex_count)
    key = _fingerprint(idx, w) + f"|{joint_count}|{bool(normalize_weights)}".encode()
    plan = _recall(_PLANS, key, (idx, w))
    if plan is None:
        plan = _new_plan(key, idx, w, joint_count, normalize_weights)
    if slot is not None:
        _LATEST[slot] = key
        _LATEST.move_to_end(slot)
        if len(_LATEST) > _CACHE_SIZE:
            _LATEST.popitem(last=False)
    return plan


def _new_plan(key, idx, given, joint_count, normalize_weights):
    """A new SkinPlan of validated influences, memoized under ``key`` with the given arrays."""
    w = given.astype(np.float64)
    if normalize_weights:
        w = _normalize(w)
    v, k = idx.shape
    nonzero = w != 0
    joints = np.unique(idx[nonzero])
    compact = np.zeros(max(joint_count, 1), dtype=np.int64)
    compact[joints] = np.arange(joints.size)
    dense = np.zeros((v, joints.size))
    np.add.at(dense, (np.nonzero(nonzero)[0], compact[idx[nonzero]]), w[nonzero])
    used = dense != 0  # repeated slots of one joint are summed (and may cancel)
    count = used.sum(axis=1)
    pivot = np.argmax(np.abs(dense), axis=1) if joints.size else np.zeros(v, np.int64)  # no weight at all
    single = np.flatnonzero(count == 1)
    multi = np.flatnonzero(count >= 2)
    single = single[np.argsort(pivot[single], kind="stable")]
    multi = multi[np.argsort(pivot[multi], kind="stable")]
    weightless = np.flatnonzero(count == 0)
    perm = np.concatenate([single, multi, weightless])
    bounds = np.searchsorted(pivot[single], np.arange(joints.size + 1))
    groups, group_weights = [], []
    multi_pivot = pivot[multi]
    for j in np.unique(multi_pivot):
        start, stop = np.searchsorted(multi_pivot, [j, j + 1])
        rows = multi[start:stop]
        cols = np.flatnonzero(used[rows].any(axis=0))
        groups.append((int(start), int(stop), int(np.searchsorted(cols, j)), cols))
        group_weights.append(dense[rows][:, cols])
    inverse = np.empty(v, dtype=np.int64)
    inverse[perm] = np.arange(v)
    multi_t = np.ascontiguousarray(dense[multi].T)
    rows, cols = np.nonzero(used)  # row-major: each vertex's non-zero influences, joints ascending
    csr = (np.concatenate([[0], np.cumsum(count)]).astype(np.int64), cols.astype(np.int32), pivot.astype(np.int32),
           np.ascontiguousarray(dense[rows, cols]), dense[rows, cols].astype(np.float32))
    plan = SkinPlan(key, v, joints, dense, perm, bounds, dense[single, pivot[single]],
                    slice(single.size, single.size + multi.size), tuple(groups), tuple(group_weights), weightless,
                    inverse, multi_t, _alignment_tree(np.abs(dense[multi])), csr, _pairs(rows, cols, pivot, count))
    for a in (joints, dense, perm, bounds, plan.single_weight, weightless, inverse, *group_weights, *csr, *plan.pairs):
        a.flags.writeable = False
    return _remember(_PLANS, key, plan, (idx, given))


def _pairs(rows, cols, pivot, count):
    """SkinPlan.pairs of the influences (row, joint) in CSR order: a compiled kernel aligns each
    pair's quaternion to its pivot's hemisphere once per frame, not once per vertex and frame."""
    blended = count[rows] >= 2
    keys = np.stack([cols[blended], pivot[rows[blended]]], axis=1)
    pairs, which = np.unique(keys, axis=0, return_inverse=True)
    pair = np.full(rows.size, -1, np.int32)
    pair[blended] = which.reshape(-1)
    return pair, np.ascontiguousarray(pairs, dtype=np.int32).reshape(-1, 2)


#: Weight rows the CoR kernel shares at most (its cache holds 8 values per frame of a block per
#: row and share: 4.2 MB of float32); the kernel caps it the same way (MAX_SLOTS in _skin.c).
_COR_SLOTS = 1 << 13


def _row_slots(dense, multi):
    """(slot (V,) int32, count) for SkinPlan.row_slots: multi-influence vertices whose weight row
    (joints and weights) another one repeats get the slot of their row, numbered by first vertex;
    every other vertex -1. The CoR kernel computes LBS(p*) and the rotation once per row and frame
    for all of them (center of rotation and blended quaternion depend on the row alone, given
    equal centers, which the kernel checks). CesiumMan: 792 of 2,815 vertices repeat a row (its
    UV seams), the 35k chain 33,136 of 33,841."""
    slot = np.full(dense.shape[0], -1, np.int32)
    if multi.size < 2:
        return slot, 0
    _, first, which, counts = np.unique(dense[multi], axis=0, return_index=True, return_inverse=True,
                                        return_counts=True)
    repeated = np.flatnonzero(counts >= 2)
    repeated = repeated[np.argsort(first[repeated])][:_COR_SLOTS]
    ids = np.full(counts.size, -1, np.int32)
    ids[repeated] = np.arange(repeated.size, dtype=np.int32)
    slot[multi] = ids[which.reshape(-1)]
    return slot, int(repeated.size)


def _alignment_tree(w):
    """(joint, reference) pairs of a maximum spanning tree of the joints' co-weighting
    (Σ_v |w_vj| |w_vk|), in the order a greedy (Prim) walk adds them: aligning each joint's
    quaternion to its reference's hemisphere puts joints that share vertices side by side."""
    count = w.shape[1]
    if count == 0:
        return ()
    co = w.T @ w
    np.fill_diagonal(co, -1)
    done = np.zeros(count, dtype=bool)
    pairs = []
    while not done.all():
        start = int(np.flatnonzero(~done)[np.argmax(w.sum(0)[~done])])  # a new component
        done[start] = True
        while True:
            link = np.where(done[:, None] & ~done[None, :] & (co > 0), co, -1)
            ref, j = np.unravel_index(np.argmax(link), link.shape)
            if link[ref, j] <= 0:
                break
            done[j] = True
            pairs.append((int(j), int(ref)))
    return tuple(pairs)


def _prepare(points, indices, weights, skin_xforms, normals, normalize_weights):
    """Validated (points, transforms (F, Ju, 4, 4) of the used joints, plan, normals,
    single_frame); points and normals stay (V, 3) when the same for every frame."""
    p = _points(points)
    m = _xforms(skin_xforms)
    plan = skin_plan(indices, weights, m.shape[-3], normalize_weights=normalize_weights, vertex_count=p.shape[-2])
    n = _normals(normals, p.shape[-2], p.dtype)
    frames = _frame_count(m, p, n)
    single_frame = frames is None
    m = m[:, plan.joints] if m.ndim == 4 else np.broadcast_to(m[plan.joints], (frames or 1,) + m[plan.joints].shape)
    return p, m, plan, n, single_frame


def _chunks(frames, per_frame, budget=None):
    step = max(1, (_CHUNK_FLOATS if budget is None else budget) // max(per_frame, 1))
    return [slice(s, min(s + step, frames)) for s in range(0, frames, step)]


def frames_result(out, out_n, single_frame, *, unit_normals=False):
    """Shared ending of the per-frame functions of animkit.anim: renormalize normals (zero stays
    zero; skipped when ``unit_normals`` says they already are), drop the frame axis for
    single-frame input, return points or (points, normals)."""
    if out_n is not None and not unit_normals:
        length = np.linalg.norm(out_n, axis=-1, keepdims=True)
        out_n /= np.where(length > 0, length, 1)
    if single_frame:
        out = out[0]
        out_n = None if out_n is None else out_n[0]
    return out if out_n is None else (out, out_n)


# ---------------------------------------------------------------------------------------------
# linear blends of per-joint matrices (LBS, its normals, DQS's stretch)


def _features(plan, p, homogeneous, dense, plan_order=False):
    """Weighted point features: dense ``(V, Ju·c)`` in vertex order, or per single-joint block
    ``(Vs_j, c)`` and per group ``(Vg, Jg·c)`` in plan order (c = 4 homogeneous, else 3).
    Memoized per plan and points."""
    key = (plan.key, _fingerprint(p), homogeneous, dense, plan_order)
    cached = _recall(_FEATURES, key, (p,))
    if cached is not None:
        return cached
    hp = np.concatenate([p, np.ones((p.shape[0], 1), p.dtype)], 1) if homogeneous else p
    if dense:
        feats = (plan.dense[:, :, None] * hp[:, None, :]).reshape(p.shape[0], -1).astype(p.dtype)
        if plan_order:
            feats = np.ascontiguousarray(feats[plan.perm])
    else:
        singles = [(hp[plan.single_vertices(j)] * plan.single_weight[plan.single_bounds[j]:plan.single_bounds[j + 1], None])
                   .astype(p.dtype) for j in range(plan.joints.size)]
        rows = plan.multi_vertices
        blocks = [(w[:, :, None] * hp[rows[a:b]][:, None, :]).reshape(b - a, -1).astype(p.dtype)
                  for (a, b, _, _), w in zip(plan.groups, plan.group_weights)]
        feats = (singles, blocks)
    return _remember(_FEATURES, key, feats, (p,))


#: Work arrays up to this many bytes are kept per thread and reused (see ``_scratch``).
_SCRATCH_BYTES = 64 << 20
_scratch_arrays = threading.local()


def _scratch(name, shape, dtype):
    """A reusable (per thread, per ``name``) uninitialized work array; never returned to a
    caller. Big temporaries allocated afresh on every call cost page faults (glibc gives freed
    blocks of a few MB back to the OS, and the kernel zeroes them again on the next call):
    CesiumMan LBS, 48 frames, 7.5 ms of CPU time against 3.3 ms with them kept."""
    dtype = np.dtype(dtype)
    size = math.prod(shape)  # not np.prod: this runs on every call, and small calls count
    if size * dtype.itemsize > _SCRATCH_BYTES:
        return np.empty(shape, dtype)
    buf = getattr(_scratch_arrays, name, None)
    if buf is None or buf.dtype != dtype or buf.size < size:
        buf = np.empty(size, dtype)
        setattr(_scratch_arrays, name, buf)
    return buf[:size].reshape(shape)


def _records(a, shape):
    """Contiguous ``a`` (..., 3) viewed as 3-float records of ``shape`` (NumPy moves one opaque
    item about twice as fast as three strided floats)."""
    return a.view(np.dtype((np.void, 3 * a.dtype.itemsize))).reshape(shape)


def _frames_first(u, out):
    """Contiguous (V, F·3) → ``out`` (F, V, 3) contiguous: a 2-D transpose of records."""
    frames, vertices = out.shape[:2]
    _records(out, (frames, vertices))[...] = _records(u, (vertices, frames)).T


def _to_vertex_order(plan, out):
    """(F, V, 3) in plan order → a new array in vertex order: one gather of records per frame."""
    return np.take(_records(out, out.shape[:2]), plan.inverse, axis=1).view(out.dtype).reshape(out.shape)


def _linear(plan, p, mats, *, plan_order=False, out=None):
    """Σ_j w_vj (A_j p_v [+ t_j]) for every vertex and frame, ``(F, V, 3)`` in p's dtype (into
    ``out`` if given), in vertex order or (``plan_order``) in plan order; ``mats`` (F, Ju, 3, 4)
    with translations or (F, Ju, 3, 3) without; ``p`` (V, 3), or (F, V, 3) per frame."""
    if p.ndim == 3:
        return _linear_per_frame(plan, p, mats, plan_order=plan_order, out=out)
    frames, joints, _, width = mats.shape
    dtype = p.dtype
    dense = joints <= DENSE_JOINTS
    feats = _features(plan, p, width == 4, dense, plan_order)
    if out is None:
        out = np.empty((frames, plan.vertex_count, 3), dtype)
    for chunk in _chunks(frames, plan.vertex_count * 6, _LINEAR_CHUNK_FLOATS):
        x = mats[chunk].transpose(1, 3, 0, 2).reshape(joints, width, -1).astype(dtype)  # (Ju, c, 3F)
        u = _scratch("linear", (plan.vertex_count, x.shape[-1]), dtype)
        if dense:
            np.matmul(feats, x.reshape(joints * width, -1), out=u)
            _frames_first(u, out[chunk])
            continue
        singles, blocks = feats
        u[plan.multi.stop:] = 0  # weightless vertices
        for j, f in enumerate(singles):
            if f.shape[0]:
                u[plan.single_bounds[j]:plan.single_bounds[j + 1]] = f @ x[j]
        base = plan.multi.start
        for (a, b, _, cols), f in zip(plan.groups, blocks):
            u[base + a:base + b] = f @ x[cols].reshape(cols.size * width, -1)
        if plan_order:
            _frames_first(u, out[chunk])
        else:
            ordered = _scratch("linear_plan_order", out[chunk].shape, dtype)
            _frames_first(u, ordered)
            out[chunk][:, plan.perm] = ordered
    return out


def _blended_matrices(plan, x, dense):
    """Per vertex Σ_j w_vj X_j for ``x`` (Ju, C) (C = the F·c·3 entries of the joints'
    matrices): ``(V, C)`` in vertex order from one dense product, or (many joints) in plan
    order from one product per pivot group (single-influence vertices scale their joint's)."""
    if dense:
        return plan.dense.astype(x.dtype) @ x
    out = _scratch("blended", (plan.vertex_count, x.shape[1]), x.dtype)
    out[plan.multi.stop:] = 0  # weightless vertices
    for j in range(plan.joints.size):
        a, b = plan.single_bounds[j], plan.single_bounds[j + 1]
        if b > a:
            np.multiply(plan.single_weight[a:b, None].astype(x.dtype), x[j], out=out[a:b])
    base = plan.multi.start
    for (a, b, _, cols), w in zip(plan.groups, plan.group_weights):
        np.matmul(w.astype(x.dtype), x[cols], out=out[base + a:base + b])
    return out


def _linear_per_frame(plan, p, mats, *, plan_order=False, out=None):
    """``_linear`` of per-frame points ``p`` (F, V, 3): the joints' matrices are blended per
    vertex and frame (``_blended_matrices``), then applied to each frame's points in one
    elementwise pass per frame chunk (a 3×4 product per vertex-frame; NumPy's matmul on tiny
    matrices is slower than four multiply-adds over whole arrays)."""
    frames, joints, _, width = mats.shape
    dtype = p.dtype
    dense = joints <= DENSE_JOINTS
    if out is None:
        out = np.empty((frames, plan.vertex_count, 3), dtype)
    # The blocked product leaves its result in plan order: read the points in that order too.
    order = plan.perm if not dense else None
    for chunk in _chunks(frames, plan.vertex_count * 3 * (width + 2)):
        f = chunk.stop - chunk.start
        # (Ju, F, c, 3): entry [j, f, k, i] is A_j(f)[i, k], so the blend's columns group by frame.
        x = np.ascontiguousarray(mats[chunk].transpose(1, 0, 3, 2), dtype=dtype).reshape(joints, -1)
        blended = _blended_matrices(plan, x, dense).reshape(plan.vertex_count, f, width, 3)
        pts = p[chunk] if order is None else p[chunk][:, order]
        pts = pts.transpose(1, 0, 2)  # (V, F, 3), as the blend
        u = _scratch("linear_per_frame", (plan.vertex_count, f, 3), dtype)
        np.multiply(blended[:, :, 0], pts[:, :, 0, None], out=u)
        for k in (1, 2):
            u += blended[:, :, k] * pts[:, :, k, None]
        if width == 4:
            u += blended[:, :, 3]
        in_plan_order = order is not None
        if in_plan_order == plan_order:
            out[chunk] = u.transpose(1, 0, 2)
        elif plan_order:  # vertex order → plan order
            out[chunk] = u[plan.perm].transpose(1, 0, 2)
        else:  # plan order → vertex order
            out[chunk] = u[plan.inverse].transpose(1, 0, 2)
    return out


def _thread_count(threads):
    """``threads`` as an int >= 1 (capped to a C int: the kernels use at most 16 anyway);
    InputError otherwise."""
    if threads is None:
        raise InputError("threads: expected an integer >= 1, got None")
    return min(native.check_threads(threads), 1 << 16)


def lbs(points, indices, weights, skin_xforms, *, normals=None, normalize_weights=False, threads=1):
    """Linear blend skinning, eq. 4.59: u = Σ wᵢ Bᵢ(t) Mᵢ⁻¹ p (see the module docstring for the
    shared contract). Normals are blended with each joint's inverse-transpose 3×3 (equal to the
    rotation for rigid joints, correct for scaled or sheared ones, §4.1.7) and renormalized.
    ``points`` and ``normals`` are (V, 3), or (F, V, 3) when they differ per frame (then with
    ``skin_xforms`` (F, J, 4, 4) of the same F, or one (J, 4, 4) set for every frame)."""
    threads = _thread_count(threads)
    p, m, plan, n, single_frame = _prepare(points, indices, weights, skin_xforms, normals, normalize_weights)
    if _native is not None:
        out = _compiled_linear(plan, p, m, translate=True, threads=threads)
        out_n = None if n is None else _compiled_linear(plan, n, xform.normal_matrix(m), translate=False,
                                                        threads=threads)
        return frames_result(out, out_n, single_frame, unit_normals=True)
    with serial_blas():
        out = _linear(plan, p, m[..., :3, :])
        out_n = None if n is None else _linear(plan, n, xform.normal_matrix(m))
    return frames_result(out, out_n, single_frame)


# ---------------------------------------------------------------------------------------------
# the compiled kernels (animkit/native/_skin.c): one fused pass per vertex and frame


def _kernel_args(plan, m, dtype):
    """The influence arguments every compiled kernel starts with: CSR influences (weights in
    the kernel's ``dtype``), V, Ju, F."""
    start, joint, pivot, w64, w32 = plan.csr
    return (start, joint, w64 if dtype == np.float64 else w32, pivot, plan.vertex_count, m.shape[1], m.shape[0])


def _vertex_arrays(a, dtype):
    """``a`` (V, 3) or (F, V, 3) as the kernels read it (contiguous, ``dtype``), and whether it
    has a frame axis; None stays None."""
    if a is None:
        return None, False
    return np.ascontiguousarray(a, dtype=dtype), a.ndim == 3


def _frame_minor(a, dtype):
    """Per-frame joint data (F, Ju, ...) as the kernels read it: (Ju, ..., F) contiguous in the
    kernel's ``dtype`` (a vertex's joints are the same in every frame, so its work runs along
    the frames, in SIMD lanes: 4 float32 or 2 float64 at a time)."""
    return np.ascontiguousarray(a.transpose(tuple(range(1, a.ndim)) + (0,)), dtype=dtype)  # moveaxis costs more


def _compiled_linear(plan, v, mats, *, translate, threads):
    """Σ_j w_vj (A_j v [+ t_j]) (F, V, 3) in v's dtype, by the compiled kernel: ``mats``
    (F, Ju, 4, 4) for points (``translate``) or (F, Ju, 3, 3) for normals (then renormalized)."""
    src, per_frame = _vertex_arrays(v, v.dtype)
    out = np.empty((mats.shape[0], plan.vertex_count, 3), v.dtype)
    _native.linear(*_kernel_args(plan, mats, v.dtype), _frame_minor(mats[..., :3, :], v.dtype), translate, src,
                   per_frame, out, v.dtype == np.float64, not translate, threads)
    return out


# ---------------------------------------------------------------------------------------------
# rotations of the joints and their per-vertex blend


def _joint_rotations(m):
    """Each joint's rotation R (F, Ju, 3, 3) and, when any joint scales or shears, the
    symmetric stretch S with A = R S (USD's DQS factorization, by polar decomposition), else
    None."""
    a = m[..., :3, :3]
    gram = np.swapaxes(a, -1, -2) @ a
    if np.abs(gram - np.eye(3)).max() <= RIGID_TOLERANCE:
        return a, None
    u, sigma, vt = np.linalg.svd(a)
    return u @ vt, np.swapaxes(vt, -1, -2) @ (sigma[..., None] * vt)


def _blend_by_pivot(plan, values):
    """Per multi-influence vertex Σ_j w_vj s_j values_j (values (F, Ju, C), C = 4 or 8, the
    first 4 a quaternion), with s_j = ±1 putting each joint's quaternion in the hemisphere of
    the vertex's pivot joint (the antipodality rule of Kavan et al.): one (C·F, Ju) @ (Ju, Vm)
    product after aligning the joints, redone per pivot group only where a flip against its
    pivot remains; returns the structure-of-arrays buffer (C, F, Vm) in plan order
    (each component contiguous, which the elementwise math downstream wants)."""
    frames, _, comps = values.shape
    values = values.copy()
    # Flip whole joints (q and -q are one motion) so joints sharing vertices sit in one
    # hemisphere: then one product blends every vertex, and only the pivot groups where a flip
    # against the pivot remains are redone.
    # All pairs' dot products in one call; the signs then follow the tree order (a joint's
    # reference is aligned before it), on (F,) arrays only.
    if plan.align:
        joint, ref = np.array(plan.align).T
        dots = np.einsum("fpc,fpc->fp", values[:, joint, :4], values[:, ref, :4])
        sign = np.ones((frames, values.shape[1]), values.dtype)
        for k, (j, r) in enumerate(plan.align):
            sign[:, j] = np.where(sign[:, r] * dots[:, k] < 0, -1, 1)
        values *= sign[..., None]
    by_component = np.ascontiguousarray(values.transpose(2, 0, 1))  # (C, F, Ju)
    vm = plan.multi.stop - plan.multi.start
    buf = (by_component.reshape(comps * frames, -1) @ plan.multi_weights_t.astype(values.dtype)).reshape(comps, frames, vm)
    quats = values[..., :4]
    negative = (quats @ np.swapaxes(quats, -1, -2)) < 0  # (F, Ju, Ju): pairs in opposite hemispheres
    for (a, b, pivot, cols), w in zip(plan.groups, plan.group_weights):
        flip = negative[:, cols, cols[pivot]]
        if not flip.any():
            continue
        lhs = np.where(flip, -by_component[:, :, cols], by_component[:, :, cols])
        # einsum, not BLAS, for these small products: a threaded BLAS pays a thread hand-off per
        # call that can cost 10-80x the product on a busy machine.
        buf[:, :, a:b] = np.einsum("cfj,jv->cfv", lhs, np.ascontiguousarray(w.T, dtype=values.dtype))
    return buf


def _cross_components(x, y, z, vx, vy, vz):
    return y * vz - z * vy, z * vx - x * vz, x * vy - y * vx


def _inverse_norm2(x, y, z, w):
    """2 / |q|² (0 where |q|² is below the smallest normal number — a zero blend, or weights
    that cancel, where 2/|q|² would overflow — so such a blend leaves vectors unchanged)."""
    n2 = x * x
    n2 += y * y
    n2 += z * z
    n2 += w * w
    n2[n2 < np.finfo(n2.dtype).tiny] = np.inf
    return np.divide(2, n2, out=n2)


def _rotate_components(q, v, into=None, add=False):
    """Rotate component arrays ``v`` (3, ...) by quaternion components ``q`` (4, ...): the
    formula of ``animkit.math.quat.rotate`` (v + 2/n² (w c + q_v × c), c = q_v × v, exact for
    any non-zero norm n) on a structure-of-arrays layout, written into ``(..., 3)``. Private on
    purpose: on (F, V) batches it runs several times faster than the interleaved (..., 4) API
    (``animkit bench skin``, "DQS per-vertex kernel"), which DQS/CoR throughput needs.
    ``into``/``add``: see ``_finish_rotation``."""
    x, y, z, w = q
    s = _inverse_norm2(x, y, z, w)
    c = _cross_components(x, y, z, *v)
    return _finish_rotation(x, y, z, w, s, c, v, None, into, add)


def _finish_rotation(x, y, z, w, s, c, v, dw, into=None, add=False):
    """v + s (w c + q_v × c [− dw q_v]) written into ``into`` (..., 3) (added to it with
    ``add``; no intermediate result array and copy), or into a new array."""
    e = _cross_components(x, y, z, *c)
    out = np.empty(s.shape + (3,), s.dtype) if into is None else into
    for i, (ci, ei, qi) in enumerate(zip(c, e, (x, y, z))):
        t = w * ci
        t += ei
        if dw is not None:
            t -= dw * qi
        t *= s
        t += v[i]
        if add:
            out[..., i] += t
        else:
            out[..., i] = t
    return out


def _dual_quaternion_components(b, p, into=None, add=False):
    """Rigid motion of blended dual quaternion components ``b`` (8, ...) applied to points
    ``p`` (3, ...), written into ``(..., 3)``: R(q) p + t with t the vector part of
    2 d q* / |q|² — the formula of ``animkit.math.dualquat.transform_points`` (whose
    normalization's correction of d along q drops out of t). With e = q_v × p + d_v the two
    parts share their cross products: p' = p + s (w e + q_v × e − d_w q_v), s = 2/|q|².
    ``into``/``add``: see ``_finish_rotation``."""
    x, y, z, w, dx, dy, dz, dw = b
    s = _inverse_norm2(x, y, z, w)
    e = _cross_components(x, y, z, *p)
    for ei, di in zip(e, (dx, dy, dz)):
        ei += di  # e is fresh: in place
    return _finish_rotation(x, y, z, w, s, e, p, dw, into, add)


def _in_frame_blocks(kernel, comps, v, out, *, add=False):
    """``out[f] = kernel(comps[:, f], v[:, f])`` (``+=`` with ``add``) over blocks of frames
    (see ``_KERNEL_ELEMENTS``): ``comps`` (C, F, Vm), ``v`` (3, F or 1, Vm), ``out`` (F, Vm, 3)."""
    frames, count = comps.shape[1], comps.shape[2]
    step = max(1, _KERNEL_ELEMENTS // max(count, 1))
    for start in range(0, frames, step):
        f = slice(start, start + step)
        kernel(comps[:, f], v if v.shape[1] == 1 else v[:, f], into=out[f], add=add)


def _stretched(plan, p, stretch):
    """Σ_j w_vj S_j p_v (F, V, 3): USD blends scale/shear linearly and applies it first."""
    return _linear(plan, p, stretch)


def _stretch_normals(plan, n, stretch):
    """Normals ``n`` ((V, 3) or (F, V, 3)) through the blended stretch: S_v⁻¹ n (S symmetric:
    its own inverse transpose)."""
    s = np.einsum("vj,fjc->fvc", plan.dense, stretch.reshape(stretch.shape[:2] + (9,)))
    s[:, plan.weightless] = np.eye(3).reshape(9)  # their zero blend has no inverse; they stay put
    subscripts = "fvik,vk->fvi" if n.ndim == 2 else "fvik,fvk->fvi"
    return np.einsum(subscripts, xform.normal_matrix(s.reshape(s.shape[:2] + (3, 3))), n).astype(n.dtype)


def _components(a, rows):
    """Rows of ``a`` ((V, 3) or (F, V, 3)) as component arrays (3, 1 or F, len(rows))."""
    sub = a[rows] if a.ndim == 2 else a[:, rows]
    return np.moveaxis(sub[None] if a.ndim == 2 else sub, -1, 0)


def _single_plan(plan):
    """The plan of the single-influence vertices alone, each with weight 1 on its joint (in
    the parent plan's compact joint numbering): their rigid motion is then one linear product."""
    pivots = np.repeat(np.arange(plan.joints.size), np.diff(plan.single_bounds))
    return skin_plan(pivots[:, None], np.ones((pivots.size, 1), np.float32), max(plan.joints.size, 1))


def _rigid_singles(plan, mats, src):
    """Single-influence vertices moved rigidly by their joint, (F, Vs, 3) in plan order:
    ``mats`` (F, Ju, 3, 4) or (F, Ju, 3, 3) (compact joints), ``src`` (V, 3) points or
    (F, V, 3) stretched points."""
    rows = plan.perm[:plan.single_bounds[-1]]
    if rows.size == 0:
        return np.zeros((mats.shape[0], 0, 3), src.dtype)
    sub = _single_plan(plan)  # its vertices are already sorted by joint: same order as rows
    mats = mats[:, sub.joints]
    if src.ndim == 2:
        return _linear(sub, src[rows], mats, plan_order=True)
    joint_of = np.repeat(np.arange(sub.joints.size), np.diff(sub.single_bounds))
    r = np.einsum("fvik,fvk->fvi", mats[:, joint_of, :, :3], src[:, rows])
    if mats.shape[-1] == 4:
        r += mats[..., 3][:, joint_of]
    return r


# ---------------------------------------------------------------------------------------------
# dual quaternion skinning


def dqs(points, indices, weights, skin_xforms, *, normals=None, normalize_weights=False, threads=1):
    """Dual quaternion skinning (Kavan et al. 2008, DLB) the way UsdSkel does it: each joint's
    3×3 is factored A = R S; the stretches S are blended linearly and applied first, then the
    normalized blend of the joints' rigid dual quaternions (R, t), each flipped into the
    hemisphere of the vertex's largest-weight joint. Normals: S⁻¹ first, then the rotation.
    A vertex without any non-zero weight stays where it is (as in UsdSkel). See the module
    docstring for the shared contract.
    ``points`` and ``normals`` are (V, 3), or (F, V, 3) when they differ per frame (then with
    ``skin_xforms`` (F, J, 4, 4) of the same F, or one (J, 4, 4) set for every frame)."""
    threads = _thread_count(threads)
    p, m, plan, n, single_frame = _prepare(points, indices, weights, skin_xforms, normals, normalize_weights)
    if _native is not None:
        result = _compiled_dqs(plan, p, m, n, threads)
        if result is not None:
            return frames_result(*result, single_frame, unit_normals=True)
        # a blended stretch without inverse for the normals: the NumPy path names it
    return frames_result(*_numpy_dqs(plan, p, m, n), single_frame)


def _joint_quaternions(plan, rot, translation=None):
    """The joints' rotation quaternions (F, Ju, 4), or with ``translation`` their rigid dual
    quaternions (F, Ju, 8), float64; zeros when no vertex blends (single-influence vertices
    use the matrices)."""
    if plan.multi.stop == plan.multi.start:
        return np.zeros(rot.shape[:2] + (4 if translation is None else 8,))
    q = quat.from_matrix(rot)
    return q if translation is None else dualquat.from_rigid(q, translation)


def _compiled_dqs(plan, p, m, n, threads):
    """DQS by the compiled kernel: (points, normals or None), or None when a vertex's blended
    stretch is singular (its normal has no inverse transpose). When every joint is a rotation
    (within RIGID_TOLERANCE) the kernel prepares the joints' dual quaternions itself, aligned per
    (joint, pivot) pair (``rigid_dual_quaternion``: no per-call NumPy work, which was most of a
    small rig's call); otherwise the stretches are split off here (``_joint_rotations``)."""
    src, points_per_frame = _vertex_arrays(p, p.dtype)
    nsrc, normals_per_frame = _vertex_arrays(n, p.dtype)
    shape = (m.shape[0], plan.vertex_count, 3)
    out = np.empty(shape, p.dtype)
    out_n = None if n is None else np.empty(shape, p.dtype)
    head = (*_kernel_args(plan, m, p.dtype), src, points_per_frame, nsrc, normals_per_frame, out, out_n,
            p.dtype == np.float64)
    if _native.rigid_dual_quaternion(*head, np.ascontiguousarray(m), None, *plan.pairs, RIGID_TOLERANCE,
                                     threads) == -1:
        return out, out_n
    # a joint scales or shears (or reflects: quat.from_matrix names it)
    rot, stretch = _joint_rotations(m)
    dq = _joint_quaternions(plan, rot, m[..., :3, 3])
    rigid = m
    if stretch is not None:  # the single-influence vertices move by [R t], the stretch applied first
        rigid = m.copy()
        rigid[..., :3, :3] = rot
        stretch = _frame_minor(stretch, p.dtype)
    regular = _native.dual_quaternion(*head, _frame_minor(dq, p.dtype), _frame_minor(rigid[..., :3, :], p.dtype),
                                      stretch, threads)
    return (out, out_n) if regular else None


@_serial
def _numpy_dqs(plan, p, m, n):
    """DQS by the NumPy path (the compiled kernel's reference): (points, normals or None)."""
    dtype = p.dtype
    frames = m.shape[0]
    # Everything is computed in plan order (contiguous blocks) and put in vertex order once.
    out = _scratch("plan_order", (frames, plan.vertex_count, 3), dtype)
    out_n = None if n is None else _scratch("plan_order_normals", (frames, plan.vertex_count, 3), dtype)
    singles = slice(0, plan.multi.start)
    rest = slice(plan.multi.stop, plan.vertex_count)
    rows = plan.multi_vertices
    for chunk in _chunks(frames, plan.vertex_count * 40):
        mc = m[chunk]
        pc = p if p.ndim == 2 else p[chunk]  # per-frame points: this chunk's frames
        rot, stretch = _joint_rotations(mc)
        src = pc if stretch is None else _stretched(plan, pc, stretch)
        translation = mc[..., :3, 3]
        out[chunk, singles] = _rigid_singles(plan, np.concatenate([rot, translation[..., None]], -1), src)
        out[chunk, rest] = pc[..., plan.weightless, :]  # no influence: stays put, as in UsdSkel
        blended = None
        if rows.size:
            dq = _joint_quaternions(plan, rot, translation).astype(dtype)  # (F, Ju, 8)
            blended = _blend_by_pivot(plan, dq)  # (8, F, Vm)
            _in_frame_blocks(_dual_quaternion_components, blended, _components(src, rows), out[chunk, plan.multi])
        if n is not None:
            nc = n if n.ndim == 2 else n[chunk]
            nsrc = nc if stretch is None else _stretch_normals(plan, nc, stretch)
            out_n[chunk, singles] = _rigid_singles(plan, rot, nsrc)
            out_n[chunk, rest] = nc[..., plan.weightless, :]
            if blended is not None:
                _in_frame_blocks(_rotate_components, blended[:4], _components(nsrc, rows), out_n[chunk, plan.multi])
    out = _to_vertex_order(plan, out)
    out_n = None if out_n is None else _to_vertex_order(plan, out_n)
    return out, out_n


# ---------------------------------------------------------------------------------------------
# center-of-rotation skinning


def _center_array(centers, count):
    """``centers`` (V, 3) as contiguous float64, its shape checked (its values: see below)."""
    c = np.ascontiguousarray(centers, dtype=np.float64)
    if c.shape != (count, 3):
        raise InputError(f"centers: expected shape ({count}, 3) (one per point, NaN for none), got {c.shape}")
    return c


def _bad_center(c, v):
    return InputError(f"centers: vertex {v} is {c[v].tolist()}; expected a finite point or all NaN")


def _check_centers(c):
    """Raises unless every row of ``c`` is finite or all NaN (the compiled kernel checks the
    same itself, see ``_compiled_cor``)."""
    partial = np.isnan(c).any(axis=1) & ~np.isnan(c).all(axis=1)
    if partial.any() or np.isinf(c).any():
        raise _bad_center(c, int(np.flatnonzero(partial | np.isinf(c).any(axis=1))[0]))


def cor(points, indices, weights, skin_xforms, centers, *, normals=None, normalize_weights=False, threads=1):
    """Center-of-rotation skinning (Le & Hodgins 2016): v' = R(q)(v − p*) + LBS(p*), q the blend
    of the joints' rotation quaternions, each flipped into the hemisphere of the vertex's
    largest-weight joint (its norm does not matter: the rotation is exact for any non-zero q).
    ``centers`` (V, 3) from ``animkit.anim.cor.centers_of_rotation``; a NaN row (single-joint
    vertices, vertices whose weights match no triangle) is skinned by LBS. Normals rotate by
    R(q) (LBS normals where LBS is used). See the module docstring for the shared contract.
    ``points`` and ``normals`` are (V, 3), or (F, V, 3) when they differ per frame (then with
    ``skin_xforms`` (F, J, 4, 4) of the same F, or one (J, 4, 4) set for every frame)."""
    threads = _thread_count(threads)
    p, m, plan, n, single_frame = _prepare(points, indices, weights, skin_xforms, normals, normalize_weights)
    c = _center_array(centers, p.shape[-2])
    if _native is not None:
        return frames_result(*_compiled_cor(plan, p, m, n, c, threads), single_frame, unit_normals=True)
    _check_centers(c)
    return frames_result(*_numpy_cor(plan, p, m, n, c), single_frame)


def _compiled_cor(plan, p, m, n, c, threads):
    """CoR by the compiled kernel: (points, normals or None). The kernel takes the transforms
    as they are and prepares its joint data itself (the [A t] rows, the rotation quaternions by
    quat.from_matrix's arithmetic, aligned per pivot pair) and checks the centers (``_check_centers``'s
    rule); only when a joint scales or shears are the quaternions made here, from its polar
    decomposition's rotation (``_joint_rotations``), and the kernel called again."""
    normal_mats = None if n is None else _frame_minor(xform.normal_matrix(m), p.dtype)
    src, points_per_frame = _vertex_arrays(p, p.dtype)
    nsrc, normals_per_frame = _vertex_arrays(n, p.dtype)
    shape = (m.shape[0], plan.vertex_count, 3)
    out = np.empty(shape, p.dtype)
    out_n = None if n is None else np.empty(shape, p.dtype)
    m = np.ascontiguousarray(m)
    head = (*_kernel_args(plan, m, p.dtype), src, points_per_frame, nsrc, normals_per_frame, out, out_n,
            p.dtype == np.float64, m)
    tail = (*plan.pairs, normal_mats, c, *plan.row_slots, RIGID_TOLERANCE, threads)
    status = _native.center_of_rotation(*head, None, *tail)
    if status == -2:  # a joint that is not a rotation (or a reflection: from_matrix names it)
        rot, _ = _joint_rotations(m)
        status = _native.center_of_rotation(*head, np.ascontiguousarray(_joint_quaternions(plan, rot)), *tail)
    if status >= 0:
        raise _bad_center(c, status)
    return out, out_n


@_serial
def _numpy_cor(plan, p, m, n, c):
    """CoR by the NumPy path (the compiled kernel's reference): (points, normals or None)."""
    dtype = p.dtype
    rows = plan.multi_vertices
    has_center = np.isfinite(c[rows]).all(axis=1)
    # LBS(p*) for CoR vertices and LBS(v) for the others is one LBS of the substituted points;
    # vertices without a center get a zero offset, so rotating it adds nothing.
    q_points = p.copy()
    q_points[..., rows[has_center], :] = c[rows[has_center]]
    offsets = (_components(p, rows) - _components(q_points, rows)).astype(dtype)  # (3, 1 or F, Vm)
    shape = (m.shape[0], plan.vertex_count, 3)
    out = _linear(plan, q_points, m[..., :3, :], plan_order=True, out=_scratch("plan_order", shape, dtype))
    out_n = None if n is None else _linear(plan, n, xform.normal_matrix(m), plan_order=True,
                                           out=_scratch("plan_order_normals", shape, dtype))
    if rows.size:
        block = out[:, plan.multi]
        normal_rows = None if n is None else _components(n, rows)  # (3, 1 or F, Vm)

        def frames_of(v, chunk):  # per-frame components: this chunk's frames
            return v if v.shape[1] == 1 else v[:, chunk]

        for chunk in _chunks(m.shape[0], plan.vertex_count * 16):
            rot, _ = _joint_rotations(m[chunk])
            q = _blend_by_pivot(plan, _joint_quaternions(plan, rot).astype(dtype))  # (4, F, Vm)
            # A zero blend (weights that cancel) leaves the offset unrotated: _rotate_components.
            _in_frame_blocks(_rotate_components, q, frames_of(offsets, chunk), block[chunk], add=True)
            if n is not None:
                rotated = np.empty(block[chunk].shape, dtype)
                _in_frame_blocks(_rotate_components, q, frames_of(normal_rows, chunk), rotated)
                out_n[chunk, plan.multi] = np.where(has_center[:, None], rotated, out_n[chunk, plan.multi])
    out = _to_vertex_order(plan, out)
    out_n = None if out_n is None else _to_vertex_order(plan, out_n)
    return out, out_n

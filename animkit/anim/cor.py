"""Centers of rotation (Le & Hodgins 2016, "Real-time skeletal skinning with optimized centers of
rotation"): the precomputation behind ``animkit.anim.skinning.cor``.

For vertex i with weights wᵢ:

    p*ᵢ = Σₜ s(wᵢ, w̄ₜ) aₜ cₜ / Σₜ s(wᵢ, w̄ₜ) aₜ

over the triangles t of the mesh subdivided until the weight vectors at the two ends of every
edge differ by less than ε (Euclidean norm); w̄ₜ is the mean of a triangle's corner weights, aₜ
its area, cₜ its centroid, and

    s(w_p, w_v) = Σ_{j<k} w_pj w_pk w_vj w_vk exp(−(w_pj w_vk − w_pk w_vj)² / σ²).

How it avoids O(V·T): a term of s is non-zero only for a joint pair (j, k) that both the vertex
and the triangle weight, so vertices are grouped by their *influence set* (the joints they
weight), each group meets only the triangles that share at least two of its joints (found in
an index of triangles by joint pair), and vertices with identical weights are evaluated once.
Vertices with fewer than two joints get no center (NaN) and cost nothing. Subdivision splits a
triangle 1-to-4 at its edge midpoints (positions and weights interpolated linearly), only where
an edge is still too long in weight space; only per-triangle sums matter, so the subdivided mesh
need not be conforming.

Results are memoized in memory, keyed by a digest of every input, and with ``cache_dir`` also
stored on disk as ``cor-<digest>.npy`` (written atomically), so a rig pays for them once.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np

from animkit.anim.influences import check_influences
from animkit.anim.skinning import digest
from animkit.atomic import atomic_write
from animkit.errors import InputError

_MEMORY: "collections.OrderedDict[bytes, np.ndarray]" = collections.OrderedDict()
_MEMORY_SIZE = 8

#: Kernel blocks (vertices × triangles) hold at most this many entries at a time.
_BLOCK = 1 << 21

#: Safety bound on subdivision rounds (each halves every weight difference of a split triangle).
_MAX_ROUNDS = 24


def centers_of_rotation(points, faces, indices, weights, *, sigma=0.1, epsilon=0.1, cache_dir=None,
                        progress=None):
    """Optimized centers of rotation ``(V, 3)`` float64, NaN for vertices without one.

    ``points`` (V, 3) bind pose, ``faces`` (T, 3), ``indices``/``weights`` (V, k) as for
    skinning (weights used as given). ``sigma`` is the kernel width of the similarity,
    ``epsilon`` the subdivision threshold on edge weight differences. ``cache_dir`` (optional)
    keeps results on disk; ``progress`` is called with the number of vertex groups done.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise InputError(f"points: expected finite values of shape (V, 3), got shape {p.shape}")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and f.dtype.kind not in "iu"):
        raise InputError(f"faces: expected integer array of shape (T, 3), got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= p.shape[0]):
        t = int(np.flatnonzero((f < 0).any(1) | (f >= p.shape[0]).any(1))[0])
        raise InputError(f"faces: triangle {t} = {f[t].tolist()} indexes outside the {p.shape[0]} points")
    idx, w = check_influences(indices, weights, vertex_count=p.shape[0])
    if not (sigma > 0 and epsilon > 0):
        raise InputError(f"sigma, epsilon: expected positive values, got sigma={sigma}, epsilon={epsilon}")
    key = digest(p, f.astype(np.int64), idx, w, np.array([sigma, epsilon], dtype=np.float64))
    cached = _lookup(key, cache_dir)
    if cached is not None:
        return cached.copy()
    centers = _compute(p, f.astype(np.int64), idx, w.astype(np.float64), sigma, epsilon, progress)
    _store(key, centers, cache_dir)
    return centers


def clear_memory_cache():
    """Forget the in-memory results (the disk cache, if any, is left alone)."""
    _MEMORY.clear()


def _lookup(key, cache_dir):
    if key in _MEMORY:
        _MEMORY.move_to_end(key)
        return _MEMORY[key]
    if cache_dir is not None:
        path = Path(cache_dir) / f"cor-{key.hex()}.npy"
        if path.exists():
            centers = np.load(path)
            _remember(key, centers)
            return centers
    return None


def _store(key, centers, cache_dir):
    _remember(key, centers)
    if cache_dir is not None:
        folder = Path(cache_dir)
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_write(folder / f"cor-{key.hex()}.npy") as fh:
            np.save(fh, centers)


def _remember(key, centers):
    centers = centers.copy()
    centers.flags.writeable = False
    _MEMORY[key] = centers
    if len(_MEMORY) > _MEMORY_SIZE:
        _MEMORY.popitem(last=False)


# ---------------------------------------------------------------------------------------------
# local (per-triangle) joint supports


def _supports(idx, w, faces):
    """Per triangle: the sorted joints any corner weights (T, m), -1 padded, and the corner
    weights on those slots (T, 3, m)."""
    t = faces.shape[0]
    k = idx.shape[1]
    corner_idx = idx[faces].reshape(t, 3 * k)
    corner_w = w[faces].reshape(t, 3 * k)
    ids = np.where(corner_w != 0, corner_idx, np.iinfo(np.int64).max).astype(np.int64)
    ids.sort(axis=1)
    ids[:, 1:][ids[:, 1:] == ids[:, :-1]] = np.iinfo(np.int64).max  # drop repeats
    ids.sort(axis=1)
    width = max(1, int((ids != np.iinfo(np.int64).max).sum(axis=1).max(initial=0)))
    ids = ids[:, :width]
    ids[ids == np.iinfo(np.int64).max] = -1
    # Scatter each corner slot's weight onto the triangle slot holding its joint.
    slot = np.argmax(ids[:, None, :] == corner_idx[:, :, None], axis=2)  # (T, 3k)
    weights = np.zeros((t, 3, width))
    rows = np.repeat(np.arange(t), 3 * k)
    corners = np.tile(np.repeat(np.arange(3), k), t)
    np.add.at(weights, (rows, corners, slot.reshape(-1)), corner_w.reshape(-1))
    return ids, weights


def _subdivide(pos, tw, epsilon):
    """Split triangles 1-to-4 until every edge's weight difference is < epsilon.

    pos (T, 3, 3) corner positions, tw (T, 3, m) corner weights. Returns the final triangles'
    origin (index of the input triangle), area, centroid and mean weights."""
    origin = np.arange(pos.shape[0])
    done = []
    for _ in range(_MAX_ROUNDS):
        diff = np.stack([tw[:, 1] - tw[:, 0], tw[:, 2] - tw[:, 1], tw[:, 0] - tw[:, 2]], 1)
        split = (np.sqrt((diff * diff).sum(-1)) >= epsilon).any(1)
        if (~split).any():
            done.append((origin[~split], pos[~split], tw[~split]))
        if not split.any():
            break
        origin, pos, tw = origin[split], pos[split], tw[split]
        mp = 0.5 * (pos + np.roll(pos, -1, axis=1))  # midpoints of edges 01, 12, 20
        mw = 0.5 * (tw + np.roll(tw, -1, axis=1))
        p0, p1, p2 = pos[:, 0], pos[:, 1], pos[:, 2]
        m01, m12, m20 = mp[:, 0], mp[:, 1], mp[:, 2]
        w0, w1, w2 = tw[:, 0], tw[:, 1], tw[:, 2]
        n01, n12, n20 = mw[:, 0], mw[:, 1], mw[:, 2]
        pos = np.concatenate([np.stack(c, 1) for c in ((p0, m01, m20), (m01, p1, m12), (m20, m12, p2), (m01, m12, m20))])
        tw = np.concatenate([np.stack(c, 1) for c in ((w0, n01, n20), (n01, w1, n12), (n20, n12, w2), (n01, n12, n20))])
        origin = np.tile(origin, 4)
    else:
        done.append((origin, pos, tw))
    origin = np.concatenate([d[0] for d in done])
    pos = np.concatenate([d[1] for d in done])
    tw = np.concatenate([d[2] for d in done])
    area = 0.5 * np.linalg.norm(np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0]), axis=1)
    return origin, area, pos.mean(axis=1), tw.mean(axis=1)


# ---------------------------------------------------------------------------------------------
# the grouped evaluation


def _pair_index(ids, mean_w):
    """Sorted (pair key, triangle) lists: every joint pair (j, k) a subdivided triangle weights."""
    joints = ids.max(initial=0) + 1
    m = ids.shape[1]
    keys, tris = [], []
    for a in range(m):
        for b in range(a + 1, m):
            ok = (ids[:, a] >= 0) & (ids[:, b] >= 0) & (mean_w[:, a] != 0) & (mean_w[:, b] != 0)
            t = np.flatnonzero(ok)
            keys.append(ids[t, a] * joints + ids[t, b])
            tris.append(t)
    keys = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    tris = np.concatenate(tris) if tris else np.zeros(0, np.int64)
    order = np.argsort(keys, kind="stable")
    return keys[order], tris[order], joints


def _compute(p, faces, idx, w, sigma, epsilon, progress):
    v = p.shape[0]
    centers = np.full((v, 3), np.nan)
    if faces.shape[0] == 0:
        return centers
    ids, corner_w = _supports(idx, w, faces)
    origin, area, centroid, mean_tri = _subdivide(p[faces], corner_w, epsilon)
    tri_ids = ids[origin]
    keys, key_tris, joints = _pair_index(tri_ids, mean_tri)

    # Vertex influence sets: sorted joints with non-zero weight, dense weights on them.
    nz = w != 0
    vid = np.where(nz, idx, np.iinfo(np.int64).max).astype(np.int64)
    order = np.argsort(vid, axis=1)
    vid = np.take_along_axis(vid, order, 1)
    vw = np.take_along_axis(np.where(nz, w, 0.0), order, 1)
    # Merge repeated joints of one vertex (summing their weights).
    for s in range(1, vid.shape[1]):
        rep = vid[:, s] == vid[:, s - 1]
        vw[rep, s - 1] += vw[rep, s]
        vw[rep, s] = 0
        vid[rep, s] = np.iinfo(np.int64).max
    order = np.argsort(vid, axis=1)
    vid = np.take_along_axis(vid, order, 1)
    vw = np.take_along_axis(vw, order, 1)
    count = (vid != np.iinfo(np.int64).max).sum(1)
    multi = np.flatnonzero(count >= 2)
    if multi.size == 0:
        return centers
    sets, group_of = np.unique(vid[multi], axis=0, return_inverse=True)
    group_of = group_of.reshape(-1)
    inv_s2 = 1.0 / (sigma * sigma)
    order = np.argsort(group_of, kind="stable")
    bounds = np.searchsorted(group_of[order], np.arange(len(sets) + 1))
    mark = np.zeros(mean_tri.shape[0], dtype=bool)
    for g, joint_set in enumerate(sets):
        members = multi[order[bounds[g]:bounds[g + 1]]]
        js = joint_set[joint_set != np.iinfo(np.int64).max]
        # Triangles that weight at least one pair of this set's joints (marked, not sorted).
        mark[:] = False
        for a in range(js.size):
            for b in range(a + 1, js.size):
                q = js[a] * joints + js[b]
                mark[key_tris[np.searchsorted(keys, q):np.searchsorted(keys, q, side="right")]] = True
        tris = np.flatnonzero(mark)
        if tris.size:
            # Triangle weights on the set's joints (T_g, |S|).
            ids_g, w_g = tri_ids[tris], mean_tri[tris]
            tw = np.stack([np.where(ids_g == j, w_g, 0.0).sum(axis=1) for j in js], axis=1)
            uniq, back = np.unique(vw[members][:, :js.size], axis=0, return_inverse=True)
            centers[members] = _kernel(uniq, tw, area[tris], centroid[tris], inv_s2)[back.reshape(-1)]
        if progress is not None:
            progress(1)
    return centers


def _kernel(vw, tw, area, centroid, inv_s2):
    """p* of vertices with weights ``vw`` (U, S) against triangles ``tw`` (T, S).

    Per joint pair (j, k) only the triangles weighting both enter, and the similarity's
    separable factors are folded into the products: with u = w_pj w_pk per vertex and
    v = w̄_tj w̄_tk per triangle, Σ_t s a_t [c_t, 1] = Σ_pairs u ⊙ (E @ (v ⊙ a [c, 1])), where
    E = exp(−(w_pj w̄_tk − w_pk w̄_tj)²/σ²) is the only (U × T) array formed (the difference
    itself is one rank-2 product). E is evaluated in float32 (relative error ~1e-7, far below
    what skinning can show); sums are float64.
    """
    u_count, s = vw.shape
    rhs = np.concatenate([area[:, None] * centroid, area[:, None]], 1)  # (T, 4)
    acc = np.zeros((u_count, 4))
    for j in range(s):
        for k in range(j + 1, s):
            sub = np.flatnonzero((tw[:, j] != 0) & (tw[:, k] != 0))
            if sub.size == 0:
                continue
            pair_rhs = ((tw[sub, j] * tw[sub, k])[:, None] * rhs[sub]).astype(np.float32)
            left = np.stack([vw[:, j], -vw[:, k]], 1).astype(np.float32)
            right = np.stack([tw[sub, k], tw[sub, j]]).astype(np.float32)
            scale = (vw[:, j] * vw[:, k])[:, None]
            step = max(1, _BLOCK // sub.size)
            for start in range(0, u_count, step):
                rows = slice(start, start + step)
                e = left[rows] @ right  # w_pj w̄_tk − w_pk w̄_tj
                np.square(e, out=e)
                e *= np.float32(-inv_s2)
                np.exp(e, out=e)
                acc[rows] += scale[rows] * (e @ pair_rhs)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(acc[:, 3:] > 0, acc[:, :3] / acc[:, 3:], np.nan)

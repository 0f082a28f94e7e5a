"""The decoding order of a mesh's vertices: "levels" of a parallelogram wavefront.

Spatial prediction of vertex v may only read vertices of *earlier* levels, so a decoder
reconstructs a whole level (of every frame of a group) with a few NumPy operations, and the
number of Python-level steps is the number of levels, not of vertices. The rule (normative, see
data_formats/akc.md §Traversal): level 0 holds the smallest vertex index of every connected
component; each next level holds every unvisited vertex that completes a parallelogram (v, a, b, c)
whose a, b, c are visited, or, when there is none, every unvisited neighbour of a visited vertex.
Growing by parallelograms first leaves almost every vertex with a parallelogram predictor, which
a breadth-first order would give to only about two thirds of them.
"""

import dataclasses

import numpy as np

from animkit import native
from animkit.errors import InputError

#: The compiled traversal (animkit/native/_traversal.c), or None: build() then runs the NumPy path.
_native = native.load("_traversal")
#: The kernel's work arrays are int32: beyond these sizes build() runs the NumPy path.
_NATIVE_MAX_VERTICES, _NATIVE_MAX_TRIANGLES = 2**31 - 3, (2**31 - 1) // 6


@dataclasses.dataclass(frozen=True)
class Traversal:
    """Decoding order and predictor lists, all indices in *rank* space (position in ``order``).

    ``order[r]`` is the vertex decoded r-th; level L occupies ranks
    ``level_starts[L]:level_starts[L+1]``. Neighbour pairs ``(nbr_rank, nbr_other)`` and
    parallelograms ``(par_rank, par_a, par_b, par_c)`` are sorted by their first column, and
    their other columns always have an earlier level than the first; rank r's entries are
    ``nbr_ptr[r]:nbr_ptr[r+1]`` and ``par_ptr[r]:par_ptr[r+1]`` (CSR offsets, V + 1 each).
    """

    order: np.ndarray
    level_starts: np.ndarray
    nbr_rank: np.ndarray
    nbr_other: np.ndarray
    par_rank: np.ndarray
    par_a: np.ndarray
    par_b: np.ndarray
    par_c: np.ndarray
    nbr_ptr: np.ndarray
    par_ptr: np.ndarray

    @property
    def vertex_count(self):
        return int(self.order.size)

    @property
    def level_count(self):
        return int(self.level_starts.size - 1)


def check_faces(faces, vertex_count):
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or (faces.size and faces.dtype.kind not in "iu"):
        raise InputError(f"faces: expected an integer array of shape (T, 3), got {faces.dtype} {faces.shape}")
    faces = faces.astype(np.int64, copy=False).reshape(-1, 3)
    if faces.size and (faces.min() < 0 or faces.max() >= vertex_count):
        bad = int(np.flatnonzero(((faces < 0) | (faces >= vertex_count)).any(1))[0])
        raise InputError(f"faces: triangle {bad} = {faces[bad].tolist()} indexes outside the {vertex_count} vertices")
    return faces


def edges(faces, vertex_count):
    """Directed neighbour pairs (src, dst), both directions, unique, sorted by (src, dst)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = e[e[:, 0] != e[:, 1]]
    e = np.concatenate([e, e[:, ::-1]])
    key = np.unique(e[:, 0] * vertex_count + e[:, 1])
    return key // vertex_count, key % vertex_count


def component_seeds(src, dst, vertex_count):
    """The smallest vertex index of each connected component (isolated vertices included)."""
    label = np.arange(vertex_count)
    while True:
        # Min-label propagation with pointer jumping: converges in about log(diameter) rounds.
        smallest = np.minimum(label[src], label[dst])
        new = label.copy()
        np.minimum.at(new, src, smallest)
        new = new[new]
        if np.array_equal(new, label):
            return np.flatnonzero(label == np.arange(vertex_count))
        label = new


def parallelograms(faces):
    """Every (v, a, b, c): triangle (v, a, b) and another triangle (a, b, c) sharing edge ab.

    Corners are enumerated triangle by triangle, corner k of triangle (i0, i1, i2) being
    (v, a, b) = (i_k, i_k+1, i_k+2); triangles with a repeated vertex take no part, and c = v
    (two triangles on the same three vertices) is skipped.
    """
    good = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    corners = np.concatenate([good[:, [k, (k + 1) % 3, (k + 2) % 3]] for k in range(3)])
    if corners.size == 0:
        return np.zeros((0, 4), dtype=np.int64)
    big = int(corners.max()) + 1
    key = np.minimum(corners[:, 1], corners[:, 2]) * big + np.maximum(corners[:, 1], corners[:, 2])
    by_edge = np.argsort(key, kind="stable")
    sorted_key = key[by_edge]
    starts = np.flatnonzero(np.r_[True, sorted_key[1:] != sorted_key[:-1]])
    sizes = np.diff(np.r_[starts, sorted_key.size])
    first, second = [], []
    # One pass per distinct edge multiplicity (2 on a manifold, more on non-manifold fans).
    for size in np.unique(sizes[sizes >= 2]):
        group = starts[sizes == size]
        i, j = np.nonzero(~np.eye(size, dtype=bool))
        first.append(by_edge[(group[:, None] + i[None, :]).reshape(-1)])
        second.append(by_edge[(group[:, None] + j[None, :]).reshape(-1)])
    if not first:
        return np.zeros((0, 4), dtype=np.int64)
    first, second = np.concatenate(first), np.concatenate(second)
    quads = np.concatenate([corners[first], corners[second][:, :1]], axis=1)
    return quads[quads[:, 0] != quads[:, 3]]


def _csr(owner, items, vertex_count):
    """(indptr, items sorted by owner): the items of each vertex, for gathering by vertex."""
    order = np.argsort(owner, kind="stable")
    indptr = np.searchsorted(owner[order], np.arange(vertex_count + 1))
    return indptr, items[order]


def _gather(indptr, items, nodes):
    counts = indptr[nodes + 1] - indptr[nodes]
    if not counts.sum():
        return items[:0]
    starts = np.repeat(indptr[nodes] - np.cumsum(counts) + counts, counts)
    return items[starts + np.arange(int(counts.sum()))]


def levels(vertex_count, src, dst, quads):
    """Level of every vertex by the wavefront rule of the module docstring.

    Work is proportional to the mesh, not to levels × mesh: a parallelogram can only become
    complete when one of a, b, c is visited, so each level checks the parallelograms of the
    vertices the previous level added; the fallback set (unvisited neighbours of visited
    vertices) is kept up to date the same way.
    """
    level = np.full(vertex_count, -1, dtype=np.int64)
    seeds = component_seeds(src, dst, vertex_count)
    level[seeds] = 0
    visited = level >= 0
    nbr_ptr, nbr = _csr(src, dst, vertex_count)
    corner_ptr, corner_quads = _csr(quads[:, 1:].T.reshape(-1), np.tile(np.arange(len(quads)), 3), vertex_count)
    new, current = seeds, 0
    boundary = np.unique(_gather(nbr_ptr, nbr, seeds))
    boundary = boundary[~visited[boundary]]
    remaining = int(vertex_count - seeds.size)
    while remaining:
        q = quads[_gather(corner_ptr, corner_quads, new)]
        ready = visited[q[:, 1]] & visited[q[:, 2]] & visited[q[:, 3]] & ~visited[q[:, 0]]
        new = np.unique(q[ready, 0])
        if new.size == 0:
            new = boundary
        current += 1
        level[new] = current
        visited[new] = True
        remaining -= new.size
        boundary = np.unique(np.concatenate([boundary, _gather(nbr_ptr, nbr, new)]))
        boundary = boundary[~visited[boundary]]
    return level


def _levels_by_definition(vertex_count, src, dst, quads):
    """The rule as the spec words it, scanning everything each level (kept for tests)."""
    level = np.full(vertex_count, -1, dtype=np.int64)
    level[component_seeds(src, dst, vertex_count)] = 0
    visited = level >= 0
    current = 0
    while not visited.all():
        ready = visited[quads[:, 1]] & visited[quads[:, 2]] & visited[quads[:, 3]] & ~visited[quads[:, 0]]
        new = np.unique(quads[ready, 0])
        if new.size == 0:
            new = np.unique(dst[visited[src] & ~visited[dst]])
        current += 1
        level[new] = current
        visited[new] = True
    return level


def build(faces, vertex_count):
    """The Traversal of a mesh (see data_formats/akc.md §Traversal); deterministic.

    The compiled kernel and the NumPy path return equal arrays (predictor lists in the same
    canonical order), so everything downstream is the same whichever ran.
    """
    faces = check_faces(faces, vertex_count)
    if _native is not None and vertex_count <= _NATIVE_MAX_VERTICES and len(faces) <= _NATIVE_MAX_TRIANGLES:
        return _build_compiled(faces, vertex_count)
    return _build_numpy(faces, vertex_count)


def _build_compiled(faces, vertex_count):
    parts = _native.traversal(np.ascontiguousarray(faces, dtype=np.int64), int(vertex_count))
    order, level_starts, nbr_ptr, nbr_rank, nbr_other, par_ptr, par_rank, par_a, par_b, par_c = (
        np.frombuffer(b, dtype=np.int64) for b in parts)
    return Traversal(order=order, level_starts=level_starts, nbr_rank=nbr_rank, nbr_other=nbr_other,
                     par_rank=par_rank, par_a=par_a, par_b=par_b, par_c=par_c, nbr_ptr=nbr_ptr, par_ptr=par_ptr)


def _build_numpy(faces, vertex_count):
    src, dst = edges(faces, vertex_count)
    quads = parallelograms(faces)
    level = levels(vertex_count, src, dst, quads)
    # Within a level, vertices are decoded in increasing index.
    order = np.lexsort((np.arange(vertex_count), level))
    rank = np.empty(vertex_count, dtype=np.int64)
    rank[order] = np.arange(vertex_count)
    level_starts = np.searchsorted(level[order], np.arange(int(level.max()) + 2))

    lower = level[dst] < level[src]
    nbr = np.stack([rank[src[lower]], rank[dst[lower]]], axis=1)
    nbr = nbr[np.lexsort((nbr[:, 1], nbr[:, 0]))]
    ok = (level[quads[:, 1]] < level[quads[:, 0]]) & (level[quads[:, 2]] < level[quads[:, 0]]) & (
        level[quads[:, 3]] < level[quads[:, 0]])
    par = rank[quads[ok]]
    # Canonical order (rank, a, b, c): prediction only sums over a vertex's entries, so any order
    # decodes the same; a fixed one makes the two builds comparable array for array.
    par = par[np.lexsort((par[:, 3], par[:, 2], par[:, 1], par[:, 0]))]
    ranks = np.arange(vertex_count + 1)
    return Traversal(order=order, level_starts=level_starts, nbr_rank=nbr[:, 0], nbr_other=nbr[:, 1],
                     par_rank=par[:, 0], par_a=par[:, 1], par_b=par[:, 2], par_c=par[:, 3],
                     nbr_ptr=np.searchsorted(nbr[:, 0], ranks), par_ptr=np.searchsorted(par[:, 0], ranks))

"""The compiled traversal (animkit/native/_traversal.c) against the NumPy build, which is the
reference (data_formats/akc.md §Traversal): every output array equal, element for element, on
the shared meshes and on generated ones with every irregularity the rule has to handle, and
arguments the kernel must refuse."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.cache import traversal

from ..conftest import shared_file
from .helpers import grid_mesh

pytestmark = pytest.mark.skipif(traversal._native is None,
                                reason="animkit.native._traversal not built (no compiler) or ANIMKIT_NO_NATIVE=1")

FIELDS = ("order", "level_starts", "nbr_rank", "nbr_other", "par_rank", "par_a", "par_b", "par_c", "nbr_ptr", "par_ptr")


def assert_builds_equal(faces, vertex_count):
    faces = traversal.check_faces(faces, vertex_count)
    compiled = traversal._build_compiled(faces, vertex_count)
    reference = traversal._build_numpy(faces, vertex_count)
    for field in FIELDS:
        ours, theirs = getattr(compiled, field), getattr(reference, field)
        assert ours.dtype == theirs.dtype == np.int64, field
        np.testing.assert_array_equal(ours, theirs, err_msg=field)
    return compiled


@pytest.mark.parametrize("name", ["horse_gallop.npz", "samba.npz"])
def test_equals_the_numpy_build_on_the_shared_meshes(name):
    data = np.load(shared_file("caches", name))
    built = assert_builds_equal(data["faces"], data["positions"].shape[1])
    assert built.level_count > 50 and built.par_rank.size > built.vertex_count  # a real wavefront


def test_equals_the_numpy_build_on_welded_faces():
    # A welded file builds the traversal on coded faces, where a triangle may repeat a corner:
    # a grid whose every second column is merged into its left neighbour.
    _, faces = grid_mesh(7)
    code_of = np.arange(49) - (np.arange(49) % 7 % 2 == 1)
    coded = np.unique(code_of, return_inverse=True)[1]
    assert_builds_equal(coded[faces], int(coded.max()) + 1)


def meshes():
    """Soups, fans over one edge (non-manifold), grids (manifold patches with boundaries),
    degenerate triangles and isolated vertices, as several components in one index space."""
    soup = st.lists(st.tuples(st.integers(0, 11), st.integers(0, 11), st.integers(0, 11)), max_size=25)
    fan = st.integers(0, 6)                          # apexes around the edge (0, 1) of its block
    grid = st.integers(0, 4)                         # a (n + 2)^2 grid, or none when 0
    degenerate = st.lists(st.tuples(st.integers(0, 11), st.integers(0, 11)), max_size=6)
    return st.tuples(soup, fan, grid, degenerate, st.integers(0, 5), st.randoms(use_true_random=False))


@given(meshes())
def test_equals_the_numpy_build_on_irregular_meshes(case):
    soup, apexes, grid, degenerate, isolated, rnd = case
    blocks, offset = [], 0
    blocks.append(np.array(soup, np.int64).reshape(-1, 3))
    offset = 12
    fan = np.array([[offset, offset + 1, offset + 2 + i] if i % 2 else [offset + 1, offset, offset + 2 + i]
                    for i in range(apexes)], np.int64).reshape(-1, 3)
    blocks.append(fan)
    offset += 2 + apexes
    if grid:
        _, g = grid_mesh(grid + 2)
        blocks.append(np.asarray(g, np.int64) + offset)
        offset += (grid + 2) ** 2
    blocks.append(np.array([(a, a, b) for a, b in degenerate], np.int64).reshape(-1, 3))
    faces = np.concatenate(blocks)
    # Vertices renamed at random (seeds and ties depend on indices) and triangles shuffled.
    names = list(range(offset + isolated))
    rnd.shuffle(names)
    faces = np.array(names, np.int64)[faces]
    order = list(range(len(faces)))
    rnd.shuffle(order)
    assert_builds_equal(faces[order].reshape(-1, 3), offset + isolated)


@given(st.integers(1, 40), st.integers(0, 2**32 - 1))
def test_equals_the_numpy_build_on_random_triangles(vertices, seed):
    rng = np.random.default_rng(seed)
    assert_builds_equal(rng.integers(0, vertices, size=(rng.integers(0, 3 * vertices + 1), 3)), vertices)


@pytest.mark.parametrize("faces, v", [
    (np.zeros((0, 3)), 1),                              # one vertex, no triangle
    (np.zeros((0, 3)), 5),                              # only isolated vertices: all seeds
    ([[0, 1, 2]], 3),                                   # one triangle: a seed and a fallback level
    ([[0, 1, 2], [2, 1, 0]], 3),                        # the same three vertices twice (c == v)
    ([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 0, 5]], 6),  # a non-manifold fan
    ([[0, 0, 0], [1, 1, 2]], 4),                        # degenerate triangles only, 3 isolated
    ([[0, 1, 2], [2, 1, 3], [0, 1, 2], [2, 1, 3]], 4),  # duplicated triangles: parallelograms twice
])
def test_equals_the_numpy_build_on_edge_cases(faces, v):
    assert_builds_equal(np.asarray(faces, np.int64).reshape(-1, 3), v)


def double_cone(ring):
    """Apex 0 and apex ring + 1 over a cycle 1..ring: the second apex comes last, with `ring`
    earlier neighbours and `ring` parallelograms (lists long enough for the kernel's qsort)."""
    r = np.arange(ring) + 1
    nxt = np.roll(r, -1)
    return np.concatenate([np.stack([r, nxt, np.zeros(ring, np.int64)], 1),
                           np.stack([nxt, r, np.full(ring, ring + 1)], 1)]), ring + 2


@pytest.mark.parametrize("ring", [3, 16, 17, 33, 40])
def test_equals_the_numpy_build_on_long_predictor_lists(ring):
    faces, v = double_cone(ring)
    built = assert_builds_equal(faces, v)
    last = built.order[-1]
    assert last == ring + 1 and np.diff(built.par_ptr)[-1] == ring == np.diff(built.nbr_ptr)[-1]
    # Renamed at random, so the long lists are sorted from a scrambled order.
    names = np.random.default_rng(ring).permutation(v)
    assert_builds_equal(names[faces], v)


def test_kernel_refuses_bad_arguments():
    good = np.array([[0, 1, 2]], np.int64)
    with pytest.raises(ValueError):
        traversal._native.traversal(np.array([[0, 1, 3]], np.int64), 3)    # index past V - 1
    with pytest.raises(ValueError):
        traversal._native.traversal(np.array([[0, -1, 2]], np.int64), 3)   # negative index
    with pytest.raises(ValueError):
        traversal._native.traversal(good.reshape(-1)[:2], 3)               # not (T, 3) int64
    with pytest.raises(ValueError):
        traversal._native.traversal(good, 0)                               # no vertex

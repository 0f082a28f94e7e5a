"""Centers of rotation (Le & Hodgins 2016): the formula against a brute-force O(V·T)
reference, symmetry, convergence as ε shrinks, single-joint vertices, and the caches."""

import numpy as np
import pytest

from animkit.anim import cor as cor_module
from animkit.anim.cor import centers_of_rotation
from animkit.anim.synthetic import two_bone_cylinder
from animkit.errors import InputError


def _similarity(wp, wv, sigma):
    total = 0.0
    for j in range(len(wp)):
        for k in range(j + 1, len(wp)):
            total += wp[j] * wp[k] * wv[j] * wv[k] * np.exp(-((wp[j] * wv[k] - wp[k] * wv[j]) ** 2) / sigma**2)
    return total


def _subdivided(p, w, epsilon):
    """Triangles (area, centroid, mean weights) after recursive 1-to-4 splitting (slow)."""
    out = []
    stack = [(p, w)]
    while stack:
        tp, tw = stack.pop()
        if max(np.linalg.norm(tw[a] - tw[(a + 1) % 3]) for a in range(3)) < epsilon:
            area = 0.5 * np.linalg.norm(np.cross(tp[1] - tp[0], tp[2] - tp[0]))
            out.append((area, tp.mean(0), tw.mean(0)))
            continue
        mp = [(tp[a] + tp[(a + 1) % 3]) / 2 for a in range(3)]
        mw = [(tw[a] + tw[(a + 1) % 3]) / 2 for a in range(3)]
        stack += [
            (np.array([tp[0], mp[0], mp[2]]), np.array([tw[0], mw[0], mw[2]])),
            (np.array([mp[0], tp[1], mp[1]]), np.array([mw[0], tw[1], mw[1]])),
            (np.array([mp[2], mp[1], tp[2]]), np.array([mw[2], mw[1], tw[2]])),
            (np.array(mp), np.array(mw)),
        ]
    return out


def _brute_force(points, faces, dense_weights, sigma, epsilon):
    """p*_i = Σ_t s(w_i, w̄_t) a_t c_t / Σ_t s a_t over every subdivided triangle (O(V·T))."""
    tris = [t for f in faces for t in _subdivided(points[f], dense_weights[f], epsilon)]
    out = np.full(points.shape, np.nan)
    for i, wi in enumerate(dense_weights):
        if (wi != 0).sum() < 2:
            continue
        s = np.array([_similarity(wi, wt, sigma) * a for a, _, wt in tris])
        if s.sum() > 0:
            out[i] = (s[:, None] * np.array([c for _, c, _ in tris])).sum(0) / s.sum()
    return out


def _random_mesh(seed, v=30, j=4):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(v, 3))
    faces = np.array([rng.choice(v, 3, replace=False) for _ in range(40)], dtype=np.int32)
    indices = np.stack([rng.choice(j, 3, replace=False) for _ in range(v)]).astype(np.int32)
    weights = rng.random((v, 3))
    weights[:5, 1:] = 0  # single-joint vertices
    weights[5:10, 2] = 0  # two-joint vertices
    weights /= weights.sum(1, keepdims=True)
    dense = np.zeros((v, j))
    np.add.at(dense, (np.repeat(np.arange(v), 3), indices.ravel()), weights.ravel())
    return points, faces, indices, weights, dense


@pytest.mark.parametrize("epsilon", [10.0, 0.3])
def test_centers_match_the_brute_force_formula(epsilon):
    points, faces, indices, weights, dense = _random_mesh(1)
    ours = centers_of_rotation(points, faces, indices, weights, sigma=0.1, epsilon=epsilon)
    expected = _brute_force(points, faces, dense, 0.1, epsilon)
    np.testing.assert_array_equal(np.isnan(ours), np.isnan(expected))
    # The kernel's exponential is evaluated in float32 (see cor._kernel): relative error ~1e-7
    # per term, so centers (coordinates of size ~1) agree to ~1e-6 of the mesh size.
    np.testing.assert_allclose(ours, expected, atol=1e-6 * np.ptp(points))


def test_single_joint_vertices_have_no_center():
    points, faces, indices, weights, _ = _random_mesh(2)
    centers = centers_of_rotation(points, faces, indices, weights)
    assert np.isnan(centers[:5]).all()
    assert np.isfinite(centers[5:]).any()


def test_cylinder_centers_lie_on_its_axis_inside_the_blend_region():
    # The tube and its weights are symmetric about the x-axis: every center is on it (up to
    # float32 round-off of the kernel's symmetric sums, ~1e-7 of the radius 0.25), between the
    # ends of the blend region.
    rig = two_bone_cylinder(rings=41, segments=24, blend=0.5)
    centers = centers_of_rotation(rig.points, rig.faces, rig.indices, rig.weights)
    has = np.isfinite(centers).all(1)
    assert has.any()
    np.testing.assert_allclose(centers[has, 1:], 0, atol=1e-6)
    assert (centers[has, 0] > 0.75 - 1e-9).all() and (centers[has, 0] < 1.25 + 1e-9).all()


def test_centers_converge_as_epsilon_shrinks():
    # Subdivision turns the sum over triangles into a midpoint-rule integral over the surface
    # with triangles of size ∝ ε, whose error is O(ε²): once ε is fine enough to resolve the blend
    # region (ε ≤ 0.2 here), each halving must cut the change between successive results by
    # about 4 (asserted: > 2.5).
    rig = two_bone_cylinder(rings=21, segments=16, blend=0.3)
    eps = [0.2, 0.1, 0.05, 0.025]
    results = [centers_of_rotation(rig.points, rig.faces, rig.indices, rig.weights, epsilon=e) for e in eps]
    has = np.isfinite(results[-1]).all(1)
    steps = [np.abs(a[has] - b[has]).max() for a, b in zip(results, results[1:])]
    assert all(later < earlier / 2.5 for earlier, later in zip(steps, steps[1:])), steps
    assert steps[-1] < 1e-3


def test_results_are_cached_in_memory_and_on_disk(tmp_path, monkeypatch):
    points, faces, indices, weights, _ = _random_mesh(3)
    first = centers_of_rotation(points, faces, indices, weights, cache_dir=tmp_path)
    files = list(tmp_path.glob("cor-*.npy"))
    assert len(files) == 1
    np.testing.assert_array_equal(np.load(files[0]), first)
    # A new process has an empty memory cache: the disk copy is used, nothing is recomputed.
    monkeypatch.setattr(cor_module, "_MEMORY", type(cor_module._MEMORY)())
    monkeypatch.setattr(cor_module, "_compute", lambda *a: pytest.fail("recomputed despite the disk cache"))
    np.testing.assert_array_equal(centers_of_rotation(points, faces, indices, weights, cache_dir=tmp_path), first)
    # Different inputs are a different key.
    monkeypatch.undo()
    other = centers_of_rotation(points + 1, faces, indices, weights, cache_dir=tmp_path)
    # Translating the mesh translates the centers (float32 kernel: ~1e-6).
    np.testing.assert_allclose(other[np.isfinite(other)], (first + 1)[np.isfinite(first)], atol=1e-5)
    assert len(list(tmp_path.glob("cor-*.npy"))) == 2


def test_bad_input_names_it():
    points, faces, indices, weights, _ = _random_mesh(4)
    with pytest.raises(InputError, match="faces"):
        centers_of_rotation(points, faces + 100, indices, weights)
    with pytest.raises(InputError, match="vertex 3"):
        bad = weights.copy()
        bad[3, 0] = np.nan
        centers_of_rotation(points, faces, indices, bad)
    with pytest.raises(InputError, match="sigma"):
        centers_of_rotation(points, faces, indices, weights, sigma=0)

"""The fast paths of animkit.anim.skinning: serial BLAS around the products, and the results
they must not change."""

import threading

import numpy as np
import pytest

from animkit.anim import skinning


def _threads():
    control = skinning._openblas_threads()
    if control is None:
        pytest.skip("NumPy does not use a bundled OpenBLAS here: serial_blas is a no-op")
    return control


def test_serial_blas_runs_one_thread_and_restores_the_count():
    get, put = _threads()
    before = get()
    with skinning.serial_blas():
        assert get() == 1
        with skinning.serial_blas():  # nested: still one thread, and the outer block restores
            assert get() == 1
        assert get() == 1
    assert get() == before


def test_serial_blas_restores_the_count_after_an_exception():
    get, _ = _threads()
    before = get()
    with pytest.raises(RuntimeError):
        with skinning.serial_blas():
            raise RuntimeError("inside")
    assert get() == before


def test_serial_blas_from_two_threads_restores_the_count():
    get, _ = _threads()
    before = get()
    start = threading.Barrier(2)

    def work():
        start.wait()
        for _ in range(200):
            with skinning.serial_blas():
                np.ones((8, 8)) @ np.ones((8, 8))

    threads = [threading.Thread(target=work) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert get() == before


def _rig(rng, vertices=7, joints=3, k=2):
    points = rng.normal(size=(vertices, 3))
    indices = rng.integers(0, joints, size=(vertices, k))
    weights = rng.uniform(0.1, 1.0, size=(vertices, k)).astype(np.float32)
    xforms = np.tile(np.eye(4), (joints, 1, 1))
    xforms[:, :3, :] += rng.normal(scale=0.3, size=(joints, 3, 4))
    return points, indices, weights, xforms


def _gathered_lbs(points, indices, weights, xforms):
    """Eq. 4.59 term by term: Σ_k w_vk (M_{i_vk} [p_v, 1])."""
    hp = np.concatenate([points, np.ones((points.shape[0], 1))], 1)
    per_slot = np.einsum("vkij,vj->vki", xforms[indices][..., :3, :], hp)
    return np.einsum("vk,vki->vi", weights.astype(np.float64), per_slot)


def test_plan_is_reused_for_equal_influences_in_new_arrays():
    rng = np.random.default_rng(1)
    _, indices, weights, _ = _rig(rng)
    first = skinning.skin_plan(indices, weights, 3)
    assert skinning.skin_plan(indices.copy(), weights.copy(), 3) is first
    assert skinning.skin_plan(indices, weights, 4) is not first  # the joint count is part of the key


def test_in_place_changes_of_influences_and_points_are_seen():
    rng = np.random.default_rng(2)
    points, indices, weights, xforms = _rig(rng)
    skinning.lbs(points, indices, weights, xforms)  # memoizes the plan and the point features
    weights[0] = [0.25, 0.75]
    indices[1] = [2, 0]
    points[2] += 1.0
    # float64 throughout: only round-off of a few products separates the two (1e-12 is ~1e4 ulp).
    np.testing.assert_allclose(skinning.lbs(points, indices, weights, xforms),
                               _gathered_lbs(points, indices, weights, xforms), atol=1e-12)


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_results_do_not_share_memory_with_later_calls(method):
    """Work arrays are reused between calls; a returned result must never be one of them."""
    rng = np.random.default_rng(3)
    points, indices, weights, xforms = _rig(rng, vertices=40, joints=4, k=3)
    rigid = np.tile(np.eye(4), (2, 4, 1, 1))
    rigid[1, :, :3, 3] = rng.normal(size=(4, 3))
    centers = points + 0.1  # any finite centers: only the aliasing is under test

    def run(m):
        if method == "cor":
            return skinning.cor(points, indices, weights, m, centers)
        return getattr(skinning, method)(points, indices, weights, m)

    first = run(rigid)
    kept = first.copy()
    run(rigid[::-1].copy())
    np.testing.assert_array_equal(first, kept)

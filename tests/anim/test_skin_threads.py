"""``threads=`` of lbs/dqs/cor: the compiled kernels split one call's vertex tiles between
threads, each writing its own vertices' rows, so every output element is computed by the same
arithmetic whatever the thread count: results must be bit-identical (``np.array_equal``, no
tolerance) to one thread, on real rigs and on frame counts that are not a multiple of the
kernels' 16-frame block."""

import numpy as np
import pytest

pytest.importorskip("pxr")

from animkit.anim import skinning  # noqa: E402
from animkit.anim.cor import centers_of_rotation  # noqa: E402
from animkit.errors import InputError  # noqa: E402
from animkit.math import xform  # noqa: E402
from tests.anim.test_skin_native import _rig  # noqa: E402
from tests.anim.usd_rig import load_rigs  # noqa: E402
from tests.conftest import shared_file  # noqa: E402

pytestmark = pytest.mark.skipif(skinning._native is None,
                                reason="compiled kernels not built (or ANIMKIT_NO_NATIVE=1)")

# 37 frames: two full 16-frame blocks and a partial one of 5; with CesiumMan's 3273 points that
# is ~121k vertex-frames, enough for the kernels to use 3 threads (they stay serial below ~16k
# vertex-frames per thread).
FRAMES = 37


def _skin(method, points, influences, xforms, centers, normals, threads):
    indices, weights = influences
    if method == "cor":
        return skinning.cor(points, indices, weights, xforms, centers, normals=normals, threads=threads)
    return getattr(skinning, method)(points, indices, weights, xforms, normals=normals, threads=threads)


_CESIUM = {}


def _cesium():
    if not _CESIUM:
        rig = load_rigs(shared_file("usd", "CesiumMan.usdz"))[0]
        bind = xform.transform_points(rig.geom_bind, rig.points).astype(np.float32)
        xforms = np.concatenate([rig.usd_skinning] * (FRAMES // len(rig.seconds) + 1))[:FRAMES]
        centers = centers_of_rotation(bind, rig.faces, rig.indices, rig.weights)
        _CESIUM.update(rig=rig, bind=bind, xforms=xforms, centers=centers)
    return _CESIUM


def _assert_same_for_every_thread_count(method, points, influences, xforms, centers, normals=None):
    one = _skin(method, points, influences, xforms, centers, normals, 1)
    for threads in (2, 3, 64):  # 64: as many as the work allows (7 on CesiumMan), at most 16
        many = _skin(method, points, influences, xforms, centers, normals, threads)
        for a, b in zip(one if normals is not None else (one,), many if normals is not None else (many,)):
            assert a.dtype == b.dtype and np.array_equal(a, b), f"{method}: {threads} threads differ from 1"


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_threads_give_bit_identical_skinning_on_cesium_man(method):
    c = _cesium()
    rig = c["rig"]
    _assert_same_for_every_thread_count(method, c["bind"], (rig.indices, rig.weights), c["xforms"], c["centers"])


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_threads_give_bit_identical_per_frame_points_and_normals_on_cesium_man(method):
    c = _cesium()
    rig = c["rig"]
    rng = np.random.default_rng(5)
    # Per-frame points (as after blend shapes) and normals take the kernels' loading paths.
    points = (c["bind"] + rng.normal(scale=1e-3, size=(FRAMES,) + c["bind"].shape)).astype(np.float32)
    normals = rng.normal(size=points.shape).astype(np.float32)
    _assert_same_for_every_thread_count(method, points, (rig.indices, rig.weights), c["xforms"], c["centers"],
                                        normals)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
def test_threads_give_bit_identical_results_with_every_special_vertex(method, dtype):
    # Single-influence, weightless, repeated-joint and negative-weight vertices, stretching
    # joints, 21 frames (one partial block), 4001 vertices (a partial vertex tile).
    points, normals, indices, weights, xforms, centers = _rig(7, v=4001, frames=21, scale=True)
    _assert_same_for_every_thread_count(method, points.astype(dtype), (indices, weights), xforms, centers,
                                        normals.astype(dtype))


def test_threads_on_a_call_too_small_to_split_match_one_thread():
    points, _, indices, weights, xforms, _ = _rig(2, v=40, frames=3)
    for threads in (8, 10**12):  # more threads than vertex tiles, or than a C int holds
        assert np.array_equal(skinning.lbs(points, indices, weights, xforms, threads=threads),
                              skinning.lbs(points, indices, weights, xforms))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_threads_must_be_a_positive_integer(bad):
    points, _, indices, weights, xforms, centers = _rig(1, v=10, frames=2)
    for call in (lambda: skinning.lbs(points, indices, weights, xforms, threads=bad),
                 lambda: skinning.dqs(points, indices, weights, xforms, threads=bad),
                 lambda: skinning.cor(points, indices, weights, xforms, centers, threads=bad)):
        with pytest.raises(InputError, match="threads: expected an integer >= 1"):
            call()

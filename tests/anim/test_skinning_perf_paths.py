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

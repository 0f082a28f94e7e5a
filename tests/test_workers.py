"""The shared worker threads (animkit.workers) survive a fork: a forked child that renders or
decodes on threads starts its own workers instead of queueing work on its parent's, which do
not exist in the child (that hung the child before)."""

import os
import time

import numpy as np
import pytest

from animkit import cache, workers
from animkit.math import projection as pr
from animkit.render import InverseSquare, Material, PointLight, pipeline, render

from .cache.helpers import grid_mesh, wave

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork (POSIX)")


def _in_forked_child(job, timeout=30.0):
    """Run ``job`` in a forked child; its exit status (0: returned, 1: raised), or None if it
    had not finished after ``timeout`` seconds (then it is killed)."""
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        try:
            job()
        except BaseException:
            os._exit(1)
        os._exit(0)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        time.sleep(0.02)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    return None


def test_a_forked_child_renders_on_threads_after_its_parent_did(monkeypatch):
    monkeypatch.setattr(pipeline, "_MIN_PARALLEL_WORK", 0)  # bands on the pool however small
    rest, faces = grid_mesh(6)
    kw = dict(view=pr.look_at((0.5, 0.5, 3.0), (0.5, 0.5, 0.0), (0, 1, 0)),
              projection=pr.perspective(np.radians(45), 1.0, 0.1, 100.0),
              lights=[PointLight((1, 2, 3), (5, 5, 5), InverseSquare(epsilon=1.0))], material=Material("gooch"),
              width=32, height=32, threads=2)
    expected = render(rest, faces, **kw).color  # the parent's pool threads now exist

    def job():
        assert np.array_equal(render(rest, faces, **kw).color, expected)

    assert _in_forked_child(job) == 0


def test_a_forked_child_decodes_on_threads_after_its_parent_did(tmp_path):
    rest, faces = grid_mesh(6)
    path = tmp_path / "wave.akc"
    cache.encode(path, wave(rest, 12), faces, keyframe_interval=4)  # three groups: decoded in pairs
    expected = cache.decode(path, threads=2)

    def job():
        assert np.array_equal(cache.decode(path, threads=2), expected)

    assert _in_forked_child(job) == 0


def test_a_pool_grows_and_the_outgrown_one_finishes_its_work():
    small = workers.pool("test-grow")
    started = small.submit(time.sleep, 0.05)
    grown = workers.pool("test-grow", 3)
    assert grown is not small and workers.pool("test-grow", 2) is grown
    assert started.result(timeout=10) is None

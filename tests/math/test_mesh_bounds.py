"""animkit.math.mesh.bounding_box: exact corners for any shape, non-finite input named."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from animkit.errors import InputError
from animkit.math.mesh import bounding_box


@given(frames=st.integers(1, 5), vertices=st.integers(1, 150), seed=st.integers(0, 2**32 - 1),
       dtype=st.sampled_from([np.float32, np.float64]))
def test_bounding_box_equals_per_axis_min_max(frames, vertices, seed, dtype):
    # Sizes straddle the 64-point folding (3 * 64 values) so both the folded rows and the
    # leftover are exercised; min and max are exact, so the corners must equal Python's.
    points = np.random.default_rng(seed).normal(0, 100, (frames, vertices, 3)).astype(dtype)
    lo, hi = bounding_box(points)
    values = points.reshape(-1, 3).tolist()
    assert lo.dtype == hi.dtype == np.float64
    assert lo.tolist() == [min(v[a] for v in values) for a in range(3)]
    assert hi.tolist() == [max(v[a] for v in values) for a in range(3)]


def test_bounding_box_of_a_strided_view_is_that_of_its_copy():
    points = np.random.default_rng(1).normal(size=(7, 300, 3)).astype(np.float32)
    view = points[::2, ::3]
    assert all((a == b).all() for a, b in zip(bounding_box(view), bounding_box(view.copy())))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [(0, 0, 0), (2, 63, 2), (3, 99, 1)])
def test_bounding_box_names_the_first_non_finite_entry(bad, where):
    points = np.zeros((4, 100, 3), np.float32)
    points[where] = bad
    points[3, 99, 2] = np.nan  # a later one: the message must name the first
    with pytest.raises(InputError, match=rf"index \({where[0]}, {where[1]}, {where[2]}\)"):
        bounding_box(points)


@pytest.mark.parametrize("shape", [(), (5,), (4, 2), (0, 3)])
def test_bounding_box_rejects_what_is_not_points(shape):
    with pytest.raises(InputError, match="positions"):
        bounding_box(np.zeros(shape, np.float32))

"""Shared fixtures: where the real data lives, and hypothesis profiles.

Real data is read from ``../shared/data`` relative to the project root; a test that needs it
asks for the ``shared_data`` fixture (or calls ``shared_file``) and is skipped, saying why, when
it is absent.
"""

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (ROOT / ".." / "shared" / "data").resolve()

# Deadlines are off: the machine is noisy and speed is measured in benchmarks, not in tests.
settings.register_profile(
    "default", deadline=None, max_examples=100, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "ci", deadline=None, max_examples=100, derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("ci" if os.environ.get("CI") else os.environ.get("HYPOTHESIS_PROFILE", "default"))


def shared_file(*parts):
    """Path of a file under ../shared/data, or skip the test naming what is missing."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data {path} is absent (see ../shared/data/README.md)")
    return path


@pytest.fixture(scope="session")
def shared_data():
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (see ../shared/data/README.md)")
    return SHARED_DATA


@pytest.fixture(params=[np_dtype for np_dtype in ("float32", "float64")])
def float_dtype(request):
    """Parametrises a test over both precisions the library supports."""
    import numpy as np

    return np.dtype(request.param)

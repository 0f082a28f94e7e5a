"""The compiled kernels were built by the install, and ANIMKIT_NO_NATIVE switches them off."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from animkit import native

SOURCES = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "animkit" / "native").glob("_*.c"))


@pytest.mark.skipif(native.DISABLED, reason="ANIMKIT_NO_NATIVE is set: the NumPy paths are under test")
@pytest.mark.parametrize("name", SOURCES)
def test_every_kernel_source_was_compiled_by_the_install(name):
    # pip builds them optionally (no compiler → NumPy fallbacks); a test environment must have them,
    # or every speed figure measured in it is of the fallback.
    assert native.load(name) is not None, f"animkit.native.{name} was not built: reinstall with a C compiler"
    assert native.status()[name]


def test_no_native_environment_variable_selects_the_numpy_paths():
    code = "from animkit import native; print(native.DISABLED, [native.load(n) for n in %r])" % (SOURCES,)
    env = dict(os.environ, ANIMKIT_NO_NATIVE="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[0] == "True"
    assert out.stdout.count("None") == len(SOURCES)

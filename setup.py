"""Builds animkit's compiled kernels; all other metadata lives in pyproject.toml.

Every ``animkit/native/_<name>.c`` becomes the extension module ``animkit.native._<name>``. The
kernels are optional: when a module cannot be compiled (no C compiler), pip still installs
animkit and ``animkit.native.load`` returns None, so callers run their NumPy path.
"""

import glob
import os

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

# -ffp-contract=off: no fused multiply-adds, so a kernel rounds exactly like the NumPy expression
# it replaces (the codec's decoder must be bit-exact with the encoder on every machine).
UNIX_FLAGS = ["-O3", "-std=c11", "-ffp-contract=off", "-fno-strict-aliasing"]
MSVC_FLAGS = ["/O2", "/fp:precise"]


class BuildNative(build_ext):
    def build_extensions(self):
        flags = MSVC_FLAGS if self.compiler.compiler_type == "msvc" else UNIX_FLAGS
        for ext in self.extensions:
            ext.extra_compile_args = flags
        super().build_extensions()


def native_extensions():
    sources = sorted(glob.glob(os.path.join("animkit", "native", "_*.c")))
    # Shared headers (e.g. parallel.h): a change rebuilds every kernel, and sdists carry them.
    headers = sorted(glob.glob(os.path.join("animkit", "native", "*.h")))
    return [Extension("animkit.native." + os.path.basename(s)[:-2], [s], depends=headers, optional=True)
            for s in sources]


setup(ext_modules=native_extensions(), cmdclass={"build_ext": BuildNative})

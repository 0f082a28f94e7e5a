"""Compiled kernels for the hot loops NumPy cannot fuse (one C file per concept, built by pip).

Each kernel has a NumPy twin that is the reference: tests run both and require equal results
(bit-equal where the codec needs it). ``load(name)`` returns the compiled module, or None when it
was not built (no C compiler at install time) or when ANIMKIT_NO_NATIVE=1 asks for the NumPy
path, so a caller does ``_native = native.load("_quat")`` once and branches on it.
"""

import importlib
import numbers
import os

from animkit.errors import InputError

#: Set ANIMKIT_NO_NATIVE=1 to run every kernel's NumPy path (for comparison or debugging).
DISABLED = os.environ.get("ANIMKIT_NO_NATIVE", "") not in ("", "0")


def load(name):
    """The compiled module ``animkit.native.<name>``, or None (not built, or disabled)."""
    if DISABLED:
        return None
    try:
        return importlib.import_module(f"{__name__}.{name}")
    except ImportError:
        return None


def status():
    """{module name: True if compiled and loadable} for every kernel module this package ships."""
    here = os.path.dirname(__file__)
    names = sorted({f.split(".")[0] for f in os.listdir(here) if f.startswith("_") and f != "__init__.py"
                    and (f.endswith(".c") or f.endswith(".so") or f.endswith(".pyd"))})
    return {n: load(n) is not None for n in names}


def default_threads():
    """Threads a kernel call (a decode, an encode, a bake's skinning) uses unless told: one per
    core, at most 2 (the work is split between them; on the shared 2-core machine more only adds
    contention)."""
    return min(2, os.cpu_count() or 1)


def check_threads(threads):
    """``threads`` as an int >= 1 (None: default_threads()); InputError otherwise."""
    if threads is None:
        return default_threads()
    if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or threads < 1:
        raise InputError(f"threads: expected an integer >= 1 or None, got {threads!r}")
    return int(threads)

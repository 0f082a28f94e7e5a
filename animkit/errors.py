"""The one exception hierarchy of animkit.

Every error a user can cause is an ``AnimkitError``; its message names the input, the field and
what was expected. ``InputError`` and ``FormatError`` also derive from ``ValueError`` so that
callers that already catch ``ValueError`` keep working.
"""


class AnimkitError(Exception):
    """Root of every error animkit raises on purpose."""


class InputError(AnimkitError, ValueError):
    """An argument or input file holds values animkit cannot use (shape, dtype, range, NaN)."""


class FormatError(AnimkitError, ValueError):
    """A file is not in the format it claims to be, or is truncated or corrupt."""


class ChecksumError(FormatError):
    """A chunk's stored checksum does not match its bytes: the file is corrupt."""


class MissingDependencyError(AnimkitError, ImportError):
    """An optional dependency a feature needs is not installed; the message says how to get it."""


def require(module: str, *, feature: str, extra: str):
    """Import an optional dependency or raise MissingDependencyError saying how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{feature} needs the Python package '{module}', which is not installed; "
            f"install it with: pip install 'animkit[{extra}]'"
        ) from exc

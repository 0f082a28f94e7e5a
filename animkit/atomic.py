"""Write a file so that readers never see a half-written one.

The bytes go to a temporary file in the target's folder (same file system), are flushed to disk,
and only then renamed over the target. On any exception the temporary file is removed and the
target is left as it was.
"""

import contextlib
import os
import tempfile
from pathlib import Path

from animkit.errors import InputError


def _publish(tmp, path):
    """Give the temporary file the permissions a plain open() would have, then rename it."""
    # mkstemp creates files owner-only (0600); outputs should honour the umask like any file.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_write(path, mode="wb"):
    """Context manager yielding a file object; ``path`` appears only if the block succeeds."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"output {str(path)!r}: folder {str(folder)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=folder)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        _publish(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_path(path):
    """Like atomic_write, for libraries that insist on writing to a path themselves.

    Yields a temporary path (same suffix as ``path``, in the same folder) to write to; it is
    renamed to ``path`` when the block succeeds and removed when it fails.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InputError(f"output {str(path)!r}: folder {str(folder)!r} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".part{path.suffix}", dir=folder)
    os.close(fd)
    try:
        yield Path(tmp)
        _publish(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise

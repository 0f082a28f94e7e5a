"""Worker threads shared by the whole process: the codec reader's read-ahead and second-group
decode, the renderer's bands. A thread is started once and kept (a new one costs 0.1-4 ms
before it runs on a busy machine, as much as a small file's whole decode); a forked child has
none of its parent's threads, so it starts its own (a pool inherited across fork() would take
tasks and never run them).
"""

import os
import threading
from concurrent.futures import ThreadPoolExecutor

_POOLS = {}  # name -> (workers, executor)
_LOCK = threading.Lock()


def pool(name, workers=1):
    """The shared executor ``name`` with at least ``workers`` threads (grown on demand; an
    outgrown one finishes what it was given)."""
    with _LOCK:
        held = _POOLS.get(name)
        if held is None or held[0] < workers:
            if held is not None:
                held[1].shutdown(wait=False)
            held = _POOLS[name] = (workers, ThreadPoolExecutor(workers, thread_name_prefix=f"animkit-{name}"))
        return held[1]


def _forget():
    global _LOCK
    _POOLS.clear()
    _LOCK = threading.Lock()


os.register_at_fork(after_in_child=_forget)

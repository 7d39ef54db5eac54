"""Keep freed memory in the process while many same-sized tensors come and go (glibc only).

glibc serves allocations above its mmap threshold with fresh ``mmap`` pages and hands them back on ``free``, so
a loop that allocates the same large activations at every step page-faults them in again each time. The batched
probes of the evaluation do exactly that (hundreds of stacked heads and attackers, thousands of steps): serving
every allocation from the heap and never trimming it made the evaluation about 1.1x faster on this project's
machines with bit-for-bit the same results (README, "Evaluation speed"). Other C libraries, and processes whose
user tuned glibc's allocator (``MALLOC_*_`` or ``GLIBC_TUNABLES``), are left alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import threading
from collections.abc import Iterator

# mallopt parameters (malloc.h) and glibc's defaults
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_DEFAULT_TRIM_THRESHOLD, _DEFAULT_MMAP_MAX = 128 * 1024, 65536
_TUNING_ENV = (
    "MALLOC_TRIM_THRESHOLD_",
    "MALLOC_MMAP_MAX_",
    "MALLOC_MMAP_THRESHOLD_",
    "MALLOC_TOP_PAD_",
    "GLIBC_TUNABLES",
)
_lock = threading.Lock()
_depth = 0


@functools.cache
def _glibc():
    """The process's own C library if it is glibc with ``mallopt``, else None."""
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return None
    if not all(hasattr(libc, f) for f in ("gnu_get_libc_version", "mallopt")):
        return None
    return libc


@contextlib.contextmanager
def retained_heap(enabled: bool = True) -> Iterator[bool]:
    """Within the block, glibc serves every allocation from its heap and keeps what is freed (no ``mmap`` per
    large tensor, no trimming); when the outermost block exits it returns the unused heap to the system
    (``malloc_trim``) and sets glibc's default limits again. Yields whether it took effect (False where the C
    library is not glibc, where the user tuned the allocator through the environment, or when ``enabled`` is
    False). Nested or concurrent blocks share one setting.

    One-way part: any ``mallopt`` call switches off glibc's dynamic mmap threshold for the rest of the process
    (it stays at the value it had reached), which changes later speed at most, never results."""
    global _depth
    libc = _glibc() if enabled and not any(k in os.environ for k in _TUNING_ENV) else None
    if libc is None:
        yield False
        return
    with _lock:
        if _depth == 0:
            ok = libc.mallopt(_M_MMAP_MAX, 0) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
        else:
            ok = True
        _depth += 1
    try:
        yield ok
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                libc.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
                libc.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
                if hasattr(libc, "malloc_trim"):
                    libc.malloc_trim(0)

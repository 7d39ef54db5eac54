"""Keep freed memory in the process while many same-sized tensors come and go (glibc only).

glibc serves allocations above its mmap threshold with fresh ``mmap`` pages and hands them back on ``free``, so
a loop that allocates the same large activations at every step page-faults them in again each time. The batched
probes of the evaluation do exactly that (hundreds of stacked heads and attackers, thousands of steps): serving
every allocation from the heap and never trimming it made the evaluation about 1.1x faster on this project's
machines with bit-for-bit the same results (README, "Evaluation speed"). Other allocators and platforms are
left alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
from collections.abc import Iterator

log = logging.getLogger(__name__)

# mallopt parameters (malloc.h) and glibc's defaults, restored on exit
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4
_DEFAULT_TRIM_THRESHOLD, _DEFAULT_MMAP_MAX = 128 * 1024, 65536


def _glibc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    if libc is None or not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return None
    return libc


@contextlib.contextmanager
def retained_heap(enabled: bool = True) -> Iterator[bool]:
    """Within the block, glibc serves every allocation from its heap and keeps what is freed (no ``mmap`` per
    large tensor, no trimming); on exit it returns the unused heap to the system and restores glibc's default
    thresholds. Yields whether it took effect (False where the C library is not glibc, or ``enabled`` is False)."""
    libc = _glibc() if enabled else None
    if libc is None:
        yield False
        return
    ok = libc.mallopt(_M_MMAP_MAX, 0) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
    try:
        yield ok
    finally:
        libc.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
        libc.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
        if hasattr(libc, "malloc_trim"):
            libc.malloc_trim(0)

"""retained_heap: large tensors come from glibc's heap inside the block and from fresh mmap pages outside it."""

import ctypes

import pytest
import torch

from advae_hub.utils import memory


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]


def _mmapped_bytes_of_a_new_tensor(libc, nbytes: int = 64 << 20) -> int:
    libc.mallinfo2.restype = _MallInfo2
    before = libc.mallinfo2().hblkhd
    t = torch.empty(nbytes, dtype=torch.uint8).fill_(1)
    grown = libc.mallinfo2().hblkhd - before
    del t
    return grown


def test_retained_heap_keeps_large_tensors_off_mmap_and_restores_the_defaults():
    libc = memory._glibc()
    if libc is None or not hasattr(libc, "mallinfo2"):
        pytest.skip("needs glibc >= 2.33")
    with memory.retained_heap() as active:
        assert active
        inside = _mmapped_bytes_of_a_new_tensor(libc)
    outside = _mmapped_bytes_of_a_new_tensor(libc)
    assert inside == 0  # served from the heap: no page-faulting of fresh pages per step
    assert outside >= 64 << 20  # glibc's default again: a 64 MiB block is its own mapping
    with memory.retained_heap(enabled=False) as active:
        assert not active and _mmapped_bytes_of_a_new_tensor(libc) >= 64 << 20
    with memory.retained_heap():
        with memory.retained_heap():
            pass
        assert _mmapped_bytes_of_a_new_tensor(libc) == 0  # an inner block's exit leaves the outer one's setting


def test_retained_heap_leaves_a_tuned_allocator_alone(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000000")
    with memory.retained_heap() as active:
        assert not active

"""retained_heap: large tensors come from glibc's heap inside the block and from fresh mmap pages outside it."""

import json
import os
import subprocess
import sys

import pytest

from advae_hub.utils import memory

# Run in a fresh process: earlier tests of the same process leave large free chunks in glibc's heap, which
# can serve a 64 MiB request without a new mapping whatever the allocator's settings.
_MEASURE = """
import ctypes, json
import torch
from advae_hub.utils import memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = memory._glibc()
if libc is None or not hasattr(libc, "mallinfo2"):
    print(json.dumps(None)); raise SystemExit
libc.mallinfo2.restype = MallInfo2

def mmapped_bytes_of_a_new_tensor(nbytes=64 << 20):
    before = libc.mallinfo2().hblkhd
    t = torch.empty(nbytes, dtype=torch.uint8).fill_(1)
    grown = libc.mallinfo2().hblkhd - before
    del t
    return grown

out = {}
with memory.retained_heap() as active:
    out["active"] = active
    out["inside"] = mmapped_bytes_of_a_new_tensor()
out["outside"] = mmapped_bytes_of_a_new_tensor()
with memory.retained_heap(enabled=False) as active:
    out["disabled_active"], out["disabled"] = active, mmapped_bytes_of_a_new_tensor()
with memory.retained_heap():
    with memory.retained_heap():
        pass
    out["after_inner_exit"] = mmapped_bytes_of_a_new_tensor()
print(json.dumps(out))
"""


@pytest.mark.slow  # large allocations
def test_retained_heap_keeps_large_tensors_off_mmap_and_restores_the_defaults():
    env = {k: v for k, v in os.environ.items() if k not in memory._TUNING_ENV}
    r = subprocess.run([sys.executable, "-c", _MEASURE], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if out is None:
        pytest.skip("needs glibc >= 2.33")
    assert out["active"]
    assert out["inside"] == 0  # served from the heap: no page-faulting of fresh pages per step
    assert out["outside"] >= 64 << 20  # glibc's default again: a 64 MiB block is its own mapping
    assert not out["disabled_active"] and out["disabled"] >= 64 << 20
    assert out["after_inner_exit"] == 0  # an inner block's exit leaves the outer one's setting


def test_retained_heap_leaves_a_tuned_allocator_alone(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1000000")
    with memory.retained_heap() as active:
        assert not active

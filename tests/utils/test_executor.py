"""advae_hub.utils.executor: inline, local processes and Ray run the same jobs to the same results."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from advae_hub.errors import ConfigError
from advae_hub.utils.executor import (
    ExecutorConfig,
    InlineExecutor,
    LocalExecutor,
    RayExecutor,
    make_executor,
    per_process,
)


def _job(x):
    """A job defined in a test module: it travels to workers by value."""
    import torch

    if x < 0:
        raise ValueError(f"negative job {x}")
    g = torch.Generator().manual_seed(x)
    return {
        "x": x,
        "draw": torch.randn(64, generator=g).sum().item(),
        "threads": torch.get_num_threads(),
        "cache": os.environ.get("ADVAE_HUB_CACHE"),
        "pid": os.getpid(),
        "same_object": per_process("test-counter", object) is per_process("test-counter", object),
    }


def test_make_executor_picks_the_engine():
    assert isinstance(make_executor("local", workers=1), InlineExecutor)
    assert isinstance(make_executor("local", workers=2), LocalExecutor)
    with pytest.raises(ConfigError, match="executor must be one of"):
        make_executor("dask")
    with pytest.raises(ConfigError, match="--executor ray"):
        make_executor("local", address="auto")
    with pytest.raises(ConfigError, match="workers must be >= 1"):
        ExecutorConfig(workers=0)


def test_a_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets where the package is not installed
    with pytest.raises(ConfigError, match=r"pip install 'advae-hub\[ray\]'"):
        make_executor("ray")


@pytest.mark.slow
def test_local_processes_and_ray_match_inline(ray_cluster, tmp_path, monkeypatch):
    monkeypatch.setenv("ADVAE_HUB_CACHE", str(tmp_path))  # set after Ray started: forwarded to its workers
    jobs = [3, 1, 2]
    inline = InlineExecutor().run(_job, jobs, progress=False)
    with make_executor("local", workers=2) as ex:
        local = ex.run(_job, jobs, progress=False)
    with make_executor("ray") as ex:
        assert isinstance(ex, RayExecutor) and not ex._owns  # joined the session's instance
        seen = []
        remote = ex.run(_job, jobs, progress=False, on_result=lambda i, r: seen.append(i))
    assert sorted(seen) == [0, 1, 2]
    for a, b, c in zip(inline, local, remote):
        assert a["x"] == b["x"] == c["x"] and a["draw"] == b["draw"] == c["draw"]
        assert a["cache"] == b["cache"] == c["cache"] == str(tmp_path)
        assert a["same_object"] and b["same_object"] and c["same_object"]
    assert {r["threads"] for r in local + remote} == {1}  # one torch thread per worker
    assert {r["pid"] for r in inline} == {os.getpid()} and os.getpid() not in {r["pid"] for r in local + remote}
    with make_executor("ray") as ex, pytest.raises(ValueError, match="negative job -1"):
        ex.run(_job, [1, -1], progress=False)
    with pytest.raises(ValueError, match="negative job -1"):
        InlineExecutor().run(_job, [1, -1], progress=False)


_CALLER = """
import os, sys, time
from pathlib import Path
from advae_hub.utils.executor import LocalExecutor

def job(k):
    Path(sys.argv[1], f"worker-{k}").write_text(str(os.getpid()))
    time.sleep(300)

with LocalExecutor(2) as ex:
    ex.run(job, [0, 1, 2, 3], progress=False)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")  # a zombie has ended; only its parent's wait is missing


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the worker's parent-death signal is Linux's")
def test_local_workers_end_when_their_caller_is_killed(tmp_path):
    caller = subprocess.Popen([sys.executable, "-c", _CALLER, str(tmp_path)])
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("worker-*"))) < 2:
            assert caller.poll() is None and time.monotonic() < deadline, "the workers never started their jobs"
            time.sleep(0.2)
        time.sleep(0.5)  # the pid files are written; let both workers reach their sleep
        workers = [int(p.read_text()) for p in tmp_path.glob("worker-*")]
        assert all(_alive(pid) for pid in workers)
    finally:
        caller.send_signal(signal.SIGKILL)  # no clean-up runs in the caller: only the workers' own signal helps
        caller.wait()
    deadline = time.monotonic() + 30
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [pid for pid in workers if _alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)  # the failing case must not leave them running either
    assert not left, "a killed caller left its workers running"
    assert sorted(p.name for p in tmp_path.glob("worker-*")) == ["worker-0", "worker-1"]  # no queued job started


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_that_cannot_tie_itself_to_its_caller_says_so(monkeypatch):
    """Where prctl refuses (a seccomp filter, an emulator), the worker warns, naming the call and what to do,
    and keeps running: its caller is alive."""
    import ctypes

    from advae_hub.utils.executor import _die_with_caller

    class RefusingLibc:
        def __init__(self, *args, **kwargs):
            pass

        def prctl(self, *args):
            return -1

    monkeypatch.setattr(ctypes, "CDLL", RefusingLibc)
    with pytest.warns(RuntimeWarning, match=r"prctl\(PR_SET_PDEATHSIG\) failed .*kill it by process group"):
        _die_with_caller(os.getppid())

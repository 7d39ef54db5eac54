"""advae_hub.utils.executor: inline, local processes and Ray run the same jobs to the same results."""

import os
import sys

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

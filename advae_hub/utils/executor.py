"""One interface for everything that fans out: encoder trainings, render shards, policy-study jobs.

``make_executor("local" | "ray", workers=..., address=...)`` returns an executor whose ``map(fn, jobs)`` runs
``fn(job)`` for every job and yields ``(index, result)`` as each finishes, with a progress bar. Three engines:

- ``InlineExecutor``: in this process, one job after another (``local`` with ``workers=1``; the calling
  process's torch threads apply, and per-process state such as a renderer is shared between jobs);
- ``LocalExecutor``: ``workers`` fresh interpreters (spawn: no forked OpenMP, CUDA or SAPIEN state) of
  ``threads`` torch threads each, because two torch processes of two threads each collapse on two cores; on
  Linux each ends when its caller ends, however it was killed;
- ``RayExecutor``: Ray tasks of ``threads`` CPUs (and ``gpus`` GPUs) each, on a local Ray instance or the
  cluster at ``address`` (``pip install 'advae-hub[ray]'``).

A job is a pure function of its arguments plus the files it reads, so the engine decides where and when it
runs, never what it computes: at the same threads per job, the three give the same results bit for bit. Every
caller's job skips outputs that are already finished, so a rerun after an interruption (or after one job
failed) resumes with the jobs that are left. On a cluster every node must see the same output and cache
folders (a shared filesystem), as SLURM shards do.

``fn`` and the jobs travel by value with cloudpickle, so a function defined in a script (or a module loaded
from a file path) runs in workers too.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError

EXECUTORS = ("local", "ray")
RAY_INSTALL_HINT = "pip install 'advae-hub[ray]'"
# The settings advae_hub and the libraries under it read from the environment (cache folders, offline mode,
# the Vulkan driver, oneDNN's instruction-set cap): a job sees the caller's, also in workers that a Ray
# cluster started before the caller set them.
FORWARDED_ENV_PREFIXES = ("ADVAE_", "HF_", "VK_", "ONEDNN_", "XDG_CACHE_HOME")


@dataclass
class ExecutorConfig:
    """Where the jobs of a command that fans out run.

    executor: ``local`` (processes on this machine; ``workers=1`` runs them in this process) or ``ray``
        (Ray tasks; ``pip install 'advae-hub[ray]'``).
    address: the Ray cluster to join (``auto``: the one ``ray start --head`` started on this machine;
        ``ray://HOST:10001``: a remote one); None starts a private Ray instance on this machine. Ray only.
    workers: jobs at a time (local: processes; ray: None lets the cluster's free CPUs decide).
    threads: torch threads (and, on Ray, CPUs reserved) per job.
    gpus: GPUs reserved per job on Ray (a fraction shares one GPU between jobs).
    """

    executor: str = "local"
    address: str | None = None
    workers: int | None = None
    threads: int = 1
    gpus: float = 0.0

    def __post_init__(self):
        check_executor_args(self.executor, self.workers, self.address, self.threads, self.gpus)

    def make(self, default_workers: int | None = None) -> Executor:
        """The executor these settings describe; ``default_workers`` when ``workers`` is None (local only)."""
        return make_executor(
            self.executor,
            workers=self.workers if self.workers is not None else default_workers,
            address=self.address,
            threads=self.threads,
            gpus=self.gpus,
        )


def check_executor_args(
    kind: str, workers: int | None = None, address: str | None = None, threads: int = 1, gpus: float = 0.0
) -> None:
    """Refuse settings no executor can honour, naming the fix."""
    if kind not in EXECUTORS:
        raise ConfigError(f"executor must be one of {EXECUTORS}, got {kind!r}")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if threads < 1:
        raise ConfigError(f"threads must be >= 1, got {threads}")
    if gpus < 0:
        raise ConfigError(f"gpus must be >= 0, got {gpus}")
    if kind != "ray" and address is not None:
        raise ConfigError(f"--address {address!r} names a Ray cluster: pass --executor ray with it")
    if kind != "ray" and gpus:
        raise ConfigError("gpus per job is a Ray setting: pass --executor ray, or leave gpus at 0")


def make_executor(
    kind: str = "local", workers: int | None = None, address: str | None = None, threads: int = 1, gpus: float = 0.0
) -> Executor:
    """An executor: ``local`` (``workers`` processes, default one per CPU core over ``threads``; ``workers=1``
    runs jobs in this process) or ``ray`` (tasks of ``threads`` CPUs and ``gpus`` GPUs on the cluster at
    ``address``, or on a private local instance; ``workers`` caps the tasks in flight)."""
    check_executor_args(kind, workers, address, threads, gpus)
    if kind == "ray":
        return RayExecutor(workers=workers, address=address, threads=threads, gpus=gpus)
    n = workers if workers is not None else max(1, (os.cpu_count() or 1) // threads)
    return InlineExecutor() if n == 1 else LocalExecutor(n, threads=threads)


class Executor:
    """Runs ``fn(job)`` for each job; ``map`` yields ``(job index, result)`` as jobs finish.

    A failing job re-raises its error in the caller (with the worker's traceback) once the jobs in flight are
    cancelled or done; finished jobs' outputs stay, so rerunning resumes. Use as a context manager (or call
    ``close``) to release workers.
    """

    kind = "inline"
    workers = 1

    def map(
        self,
        fn: Callable[[Any], Any],
        jobs: Sequence,
        *,
        desc: str = "jobs",
        unit: str = "job",
        progress: bool = True,
        weights: Sequence[int] | None = None,
        label: Callable[[Any], str] | None = None,
        on_result: Callable[[int, Any], None] | None = None,
    ) -> Iterator[tuple[int, Any]]:
        """Run every job; yield ``(index, result)`` in the order jobs finish. ``weights``: the bar's units per
        job (e.g. encoders in a seed group); ``label(job)``: shown beside the bar when the job finishes;
        ``on_result(index, result)``: called as each finishes, before it is yielded."""
        from .progress import progress_bar

        jobs = list(jobs)
        w = list(weights) if weights is not None else [1] * len(jobs)
        with progress_bar(total=sum(w), desc=desc, unit=unit, disable=not progress or not jobs) as bar:
            for i, result in self._run(fn, jobs):
                if label is not None:
                    bar.set_postfix(last=label(jobs[i]))
                bar.update(w[i])
                if on_result is not None:
                    on_result(i, result)
                yield i, result

    def run(self, fn: Callable[[Any], Any], jobs: Sequence, **kwargs) -> list:
        """``map``'s results in job order (everything is done when it returns)."""
        jobs = list(jobs)
        out: list = [None] * len(jobs)
        for i, r in self.map(fn, jobs, **kwargs):
            out[i] = r
        return out

    def describe(self) -> str:
        """One line for a log: what runs the jobs."""
        return "this process"

    def _run(self, fn, jobs: list) -> Iterable[tuple[int, Any]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers (a no-op for engines that hold none)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InlineExecutor(Executor):
    """Every job in this process, in order: no start-up cost, per-process caches shared across jobs."""

    def _run(self, fn, jobs):
        for i, job in enumerate(jobs):
            yield i, fn(job)


# ---------------------------------------------------------------------------------------------------------
# What runs inside a worker (local process or Ray task)

_PROCESS_CACHE: dict = {}


def per_process(key, factory: Callable[[], Any]):
    """``factory()``, made once per process and key: a renderer or simulator (whose first frame compiles for
    10-25 s) is shared by every job a worker runs, and by every job of the inline executor."""
    if key not in _PROCESS_CACHE:
        _PROCESS_CACHE[key] = factory()
    return _PROCESS_CACHE[key]


def _forwarded_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k.startswith(FORWARDED_ENV_PREFIXES)}


def _apply_env(env: dict[str, str]) -> None:
    # A reused worker may hold an earlier caller's values: drop forwarded keys the caller does not set.
    for k in [k for k in os.environ if k.startswith(FORWARDED_ENV_PREFIXES) and k not in env]:
        del os.environ[k]
    os.environ.update(env)


def _set_threads(threads: int) -> None:
    os.environ["OMP_NUM_THREADS"] = str(threads)  # for libraries imported later in the worker
    import torch

    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def _call(payload: bytes, env: dict[str, str], threads: int):
    """A worker's side of one job: the caller's environment and thread count first, then ``fn(job)``.
    Unpickling ``fn`` and the job comes after, so modules they import read the caller's environment."""
    import cloudpickle

    _apply_env(env)
    _set_threads(threads)
    fn, job = cloudpickle.loads(payload)
    return fn(job)


def _die_with_caller(caller_pid: int) -> None:
    """A local worker's initializer: end the worker when the process that started it ends. Without it, a caller
    killed by a signal (``kill``, ``pkill``, a scheduler's time limit) leaves its workers running their job and
    the ones queued behind it, writing into outputs nobody reads."""
    import signal

    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1  # prctl(2): the signal this process gets when its parent exits
        if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM) != 0:
            import warnings

            warnings.warn(
                f"local worker {os.getpid()}: prctl(PR_SET_PDEATHSIG) failed ({os.strerror(ctypes.get_errno())}); "
                "if its caller is killed, end this worker yourself (kill it by process group)",
                RuntimeWarning,
                stacklevel=1,
            )
    # the caller may have ended before prctl took effect: then this worker was handed to another parent already
    if os.getppid() != caller_pid:
        os._exit(1)


def _pack(fn, job) -> bytes:
    import cloudpickle

    return cloudpickle.dumps((fn, job))


class LocalExecutor(Executor):
    """``workers`` spawned processes of ``threads`` torch threads each on this machine."""

    kind = "local"

    def __init__(self, workers: int, threads: int = 1):
        self.workers, self.threads = workers, threads

    def describe(self) -> str:
        return f"{self.workers} local processes of {self.threads} thread{'s' if self.threads > 1 else ''}"

    def _run(self, fn, jobs):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        env = _forwarded_env()
        ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no forked OpenMP or SAPIEN state
        pool = ProcessPoolExecutor(
            min(self.workers, max(1, len(jobs))),
            mp_context=ctx,
            initializer=_die_with_caller,
            initargs=(os.getpid(),),
        )
        try:
            futures = {pool.submit(_call, _pack(fn, job), env, self.threads): i for i, job in enumerate(jobs)}
            for f in as_completed(futures):
                yield futures[f], f.result()  # re-raises a worker's error here, with its traceback
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)  # finished jobs are saved; a rerun resumes the rest
            raise
        pool.shutdown(wait=True)


def import_ray():
    """The ``ray`` module, or an error naming the extra that installs it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray, which is not installed: {RAY_INSTALL_HINT}") from None
    return ray


class RayExecutor(Executor):
    """Ray tasks of ``threads`` CPUs and ``gpus`` GPUs each. Joins the Ray instance this process already
    started, else the cluster at ``address``, else starts a private one on this machine (shut down by
    ``close``). ``workers`` caps the tasks in flight (None: the cluster schedules by free CPUs)."""

    kind = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None, threads: int = 1, gpus: float = 0.0):
        ray = import_ray()
        self.workers, self.address, self.threads, self.gpus = workers, address, threads, gpus
        self._owns = False
        if not ray.is_initialized():
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=True)
            except ConnectionError as e:
                raise ConfigError(
                    f"cannot reach the Ray cluster at {address!r} ({e}); start one with "
                    "`ray start --head` or pass the head's address (--address HOST:6379)"
                ) from None
            self._owns = True

    def describe(self) -> str:
        import ray

        cpus = int(ray.cluster_resources().get("CPU", 0))
        cap = f", at most {self.workers} at a time" if self.workers else ""
        return f"Ray tasks of {self.threads} CPU{'s' if self.threads > 1 else ''}{cap} on a cluster of {cpus} CPUs"

    def _run(self, fn, jobs):
        import ray

        env = _forwarded_env()
        task = ray.remote(_call).options(num_cpus=self.threads, num_gpus=self.gpus, max_retries=0)
        window = self.workers or len(jobs)
        todo = list(enumerate(jobs))[::-1]
        running: dict = {}
        try:
            while todo or running:
                while todo and len(running) < window:
                    i, job = todo.pop()
                    running[task.remote(_pack(fn, job), env, self.threads)] = i
                done, _ = ray.wait(list(running), num_returns=1)
                for ref in done:
                    i = running.pop(ref)
                    yield i, ray.get(ref)  # a task's error re-raises here, as its own type, with its traceback
        except BaseException:
            for ref in running:
                ray.cancel(ref)  # finished jobs are saved; a rerun resumes the rest
            raise

    def close(self) -> None:
        if self._owns:
            import ray

            ray.shutdown()
            self._owns = False

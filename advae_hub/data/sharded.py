"""A render fanned out as shards on an executor (local processes or Ray tasks), then merged.

``render_shards(name, shards=N, executor="ray")`` is what N ``advae-hub render NAME --shard I/N`` jobs and one
``advae-hub merge NAME`` do by hand: each shard renders its chunks (c % N == I) in a worker, and once all have
finished the chunks are merged and verified against the pinned geometry checksum. The chunks, and so the merged
dataset, do not depend on N or on where each shard ran; an interrupted render resumes from its finished chunks.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import ConfigError
from ..utils.executor import Executor, make_executor, per_process
from .registry import DatasetRecipe


def _scene_of(spec) -> object | None:
    """The scene config a shard renders (to share one renderer per worker process); None for a dataset file."""
    from .writer import _names_a_file

    if isinstance(spec, DatasetRecipe):
        return spec.scene
    if _names_a_file(spec):
        return None
    return spec[1].recipe.scene  # (name, entry)


def _render_shard(job: dict) -> str | None:
    """One shard in a worker: render its chunks with the worker's renderer (made once per process: its first
    frame compiles for 10-25 s)."""
    from ..sim.renderer import SceneRenderer
    from .registry import get_dataset_entry, register_dataset
    from .writer import render_dataset

    spec = job["spec"]
    if isinstance(spec, tuple):  # a registered name: register it here too if the caller registered it at run time
        name, entry = spec
        try:
            get_dataset_entry(entry.recipe.name, entry.recipe.version)
        except KeyError:
            register_dataset(entry)
        spec = name
    scene = _scene_of(job["spec"])
    renderer = None if scene is None else per_process(("scene-renderer", repr(scene)), lambda: SceneRenderer(scene))
    out = render_dataset(
        spec,
        job["version"],
        root=job["root"],
        shard=job["shard"],
        progress=job["progress"],
        renderer=renderer,
        verbose=job["verbose"],
    )
    return None if out is None else str(out)


def render_shards(
    name: str | os.PathLike | DatasetRecipe,
    version: str | None = None,
    root: str | Path | None = None,
    shards: int = 2,
    executor: str | Executor = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    verbose: bool | None = None,
) -> Path:
    """Render ``name`` (a registered dataset, a dataset file or a ``DatasetRecipe``) as ``shards`` shards on
    ``executor`` (``local``: ``workers`` processes, default one per shard up to the CPU count; ``ray``: tasks on
    the cluster at ``address``; or an ``advae_hub.utils.executor.Executor``), then merge and verify it; returns
    the finished dataset's path. Every worker must see ``root`` (default: the advae_hub cache) on a shared
    filesystem. Safe to interrupt and rerun: finished chunks are kept."""
    from .registry import get_dataset_entry
    from .writer import _names_a_file, is_complete, merge_dataset

    if shards < 1:
        raise ConfigError(f"shards must be >= 1, got {shards}")
    if isinstance(name, DatasetRecipe) or _names_a_file(name):
        spec = name
    else:
        entry = get_dataset_entry(name, version)
        spec, version = (name, entry), entry.recipe.version
        final = Path(root) if root is not None else None
        if final is None:
            from .writer import default_root

            final = default_root(entry.recipe.name, entry.recipe.version)
        if is_complete(final):
            return final
    pool = (
        executor
        if isinstance(executor, Executor)
        else make_executor(
            executor,
            workers=workers if workers is not None or executor != "local" else min(shards, os.cpu_count() or 1),
            address=address,
        )
    )
    try:
        # Per-scene bars only where they do not interleave: one shard after another in this process.
        jobs = [
            {
                "spec": spec,
                "version": version,
                "root": None if root is None else str(root),
                "shard": (i, shards),
                "progress": progress and pool.kind == "inline",
                "verbose": verbose,
            }
            for i in range(shards)
        ]
        done = pool.run(
            _render_shard,
            jobs,
            desc=f"render {shards} shards",
            unit="shard",
            progress=progress and pool.kind != "inline",
            label=lambda job: f"shard {job['shard'][0]}/{shards}",
        )
    finally:
        if pool is not executor:
            pool.close()
    if shards == 1:  # the one shard merged itself
        return Path(done[0])
    merge_name = spec[0] if isinstance(spec, tuple) else spec
    return merge_dataset(merge_name, version, root=root, verbose=verbose)

"""Chunked, resumable, atomic builds of LeRobot datasets (shared by scene rendering and episode recording).

Layout on disk, for a final directory ``D``:

    D.build/recipe.json                              fingerprint of the recipe (a different one is an error)
    D.build/shards/shard-002-of-004/chunk-00006/     a finished chunk: a complete LeRobot dataset
    D.build/shards/shard-002-of-004/.chunk-00010.tmp-*  a chunk in progress (deleted and redone on rerun)
    D/                                               the merged dataset, renamed into place only when complete

A kill -9 loses at most the chunk in progress; a rerun skips finished chunks. Shard I of N builds the chunks
c with c % N == I into a folder of its own, so shards are independent jobs (processes, SLURM array tasks,
Ray tasks on other hosts) that share nothing but the output filesystem: no locks, no PID checks. ``merge``
joins the finished chunks of every shard with LeRobot's own ``aggregate_datasets``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import shutil

from .io import atomic_dir_write, atomic_write, remove_stale
from .progress import quiet_libraries


class ChunkedBuild:
    """The build directory of one dataset. ``error`` is the exception type raised on a mismatched build."""

    def __init__(self, final: Path, fingerprint: str, label: str, error: type[Exception] = RuntimeError):
        self.final, self.label = Path(final), label
        self.dir = self.final.with_name(self.final.name + ".build")
        self.fingerprint, self.error = fingerprint, error

    def claim(self) -> None:
        """Create the build directory for this recipe, or check that an existing one is for the same recipe."""
        stamp = self.dir / "recipe.json"
        if stamp.exists():
            if stamp.read_text() != self.fingerprint:
                raise self.error(f"{self.dir} holds a partial build of a different recipe for {self.label}; "
                                 f"delete {self.dir} to start over")
            return
        (self.dir / "shards").mkdir(parents=True, exist_ok=True)
        atomic_write(stamp, self.fingerprint)

    def shard_dir(self, shard: tuple[int, int]) -> Path:
        i, n = shard
        return self.dir / "shards" / f"shard-{i:03d}-of-{n:03d}"

    def finished(self) -> dict[int, Path]:
        """Finished chunks by index, whichever shard built them (chunk c is the same data under any sharding)."""
        found: dict[int, Path] = {}
        for p in sorted((self.dir / "shards").glob("shard-*/chunk-*")):
            if p.is_dir():
                found.setdefault(int(p.name.split("-")[1]), p)
        return found

    def write_chunk(self, chunk: int, write: Callable[[Path], None], shard: tuple[int, int] = (0, 1)) -> Path:
        """Run ``write(tmp_dir)`` (which creates a LeRobot dataset there) and rename the result into place.
        Only shard ``shard`` writes into its folder, so a leftover temporary chunk there is always its own."""
        folder = self.shard_dir(shard)
        remove_stale(folder, f".chunk-{chunk:05d}.tmp-*")
        return atomic_dir_write(folder / f"chunk-{chunk:05d}", write, create=False)

    def merge(self, repo_id: str, n_chunks: int, finish: Callable[[Path], None], verbose: bool | None = None) -> Path:
        """Aggregate chunks 0..n_chunks-1, let ``finish(merged_dir)`` verify it and write the manifest, then
        rename it to the final directory (atomic: the final directory never exists half-written). LeRobot's
        and ``datasets``' progress bars show only when ``verbose`` (``utils.progress``)."""
        from lerobot.datasets.aggregate import aggregate_datasets

        chunks = self.finished()
        missing = [c for c in range(n_chunks) if c not in chunks]
        if missing:
            raise self.error(f"cannot merge {self.final}: chunks {missing[:5]} are not built")

        def write(merged: Path) -> None:
            with quiet_libraries(verbose):
                aggregate_datasets(repo_ids=[repo_id] * n_chunks, aggr_repo_id=repo_id,
                                   roots=[chunks[c] for c in range(n_chunks)], aggr_root=merged)
                finish(merged)

        # replace=False: another merge of the same chunks that finished first wrote the same dataset
        atomic_dir_write(self.final, write, replace=False, create=False)
        shutil.rmtree(self.dir, ignore_errors=True)
        return self.final


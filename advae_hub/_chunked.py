"""Chunked, resumable, atomic builds of LeRobot datasets (shared by scene rendering and episode recording).

Layout on disk, for a final directory ``D``:

    D.build/recipe.json               fingerprint of the recipe being built (a different one there is an error)
    D.build/chunks/chunk-00007/       a finished chunk: a complete LeRobot dataset
    D.build/chunks/chunk-00008.tmp-*  a chunk in progress (deleted and redone after a crash)
    D/                                the merged dataset, renamed into place only when complete

A kill -9 loses at most the chunk in progress; a rerun skips finished chunks. Chunks are merged with
LeRobot's own ``aggregate_datasets`` under a file lock, so several processes may build one dataset's chunks.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path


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
        (self.dir / "chunks").mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(self.fingerprint)
        os.replace(tmp, stamp)

    def finished(self) -> dict[int, Path]:
        """Finished chunks by index."""
        return {int(p.name.split("-")[1]): p for p in (self.dir / "chunks").glob("chunk-*") if p.is_dir() and ".tmp" not in p.name}

    def write_chunk(self, chunk: int, write: Callable[[Path], None]) -> Path:
        """Run ``write(tmp_dir)`` (which creates a LeRobot dataset there) and rename the result into place."""
        for p in (self.dir / "chunks").glob(f"chunk-{chunk:05d}.tmp-*"):
            pid = int(p.name.rsplit("-", 1)[1])
            if pid == os.getpid() or not _pid_alive(pid):  # another live process may be writing its own
                shutil.rmtree(p, ignore_errors=True)
        tmp = self.dir / "chunks" / f"chunk-{chunk:05d}.tmp-{os.getpid()}"
        write(tmp)
        done = self.dir / "chunks" / f"chunk-{chunk:05d}"
        os.rename(tmp, done)
        return done

    @contextmanager
    def lock(self):
        path = self.final.with_name(f".{self.final.name}.lock")
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)

    def merge(self, repo_id: str, n_chunks: int, finish: Callable[[Path], None]) -> Path:
        """Aggregate chunks 0..n_chunks-1, let ``finish(merged_dir)`` verify it and write the manifest, then
        rename it to the final directory (atomic: the final directory never exists half-written)."""
        from lerobot.datasets.aggregate import aggregate_datasets

        chunks = self.finished()
        missing = [c for c in range(n_chunks) if c not in chunks]
        if missing:
            raise self.error(f"cannot merge {self.final}: chunks {missing[:5]} are not built")
        merged = self.dir / f"merged.tmp-{os.getpid()}"
        shutil.rmtree(merged, ignore_errors=True)
        aggregate_datasets(repo_ids=[repo_id] * n_chunks, aggr_repo_id=repo_id,
                           roots=[chunks[c] for c in range(n_chunks)], aggr_root=merged)
        finish(merged)
        self.final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(merged, self.final)
        shutil.rmtree(self.dir, ignore_errors=True)
        return self.final


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True

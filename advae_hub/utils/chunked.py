"""Chunked, resumable, atomic builds of LeRobot datasets (shared by scene rendering and episode recording).

Layout on disk, for a final directory ``D``:

    D.build/recipe.json                              fingerprint of the recipe (a different one is an error)
    D.build/shards/shard-002-of-004/chunk-00006/     a finished chunk: a complete LeRobot dataset
    D.build/shards/shard-002-of-004/.chunk-00010.tmp-PID@HOST-*  a chunk in progress
    D/                                               the merged dataset, renamed into place only when complete

A kill -9 loses at most the chunk in progress; a rerun skips finished chunks. Shard I of N builds the chunks
c with c % N == I into a folder of its own, so shards are independent jobs (processes, SLURM array tasks,
Ray tasks on other hosts) that share nothing but the output filesystem. ``merge`` joins the finished chunks
of every shard with LeRobot's own ``aggregate_datasets``.

Any number of processes, on any hosts sharing the filesystem, may build the same dataset at once, with no
locks: every write goes to a temp named after its writer (``utils.io``) and is renamed into place, and a
chunk's content depends only on the recipe, so whichever copy of a chunk (or of the merged dataset) is
renamed first is kept and a later identical one is dropped. A writer skips chunks another has finished, lets
a live writer finish the chunk it is on (waiting for it only once nothing else is left, and taking over if
that writer dies or stalls), deletes only temps whose writer is provably dead, and, when it finds the merged
dataset already in place (whoever merges removes ``D.build``, even under writers still busy in it), stops
and returns it. A full disk raises ``DiskFullError`` naming the root and about how much more space the build
needs; finished chunks stay, so a rerun after freeing space resumes.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from tqdm.auto import tqdm

from ..errors import DiskFullError
from .io import atomic_dir_write, atomic_write, free_bytes, is_disk_full, is_stale, remove_stale, tree_bytes
from .lerobot_io import fast_lerobot_writes, stats_in_feature_order
from .progress import quiet_libraries

log = logging.getLogger(__name__)

# How long a chunk another writer is building may go without a change to any of its files before this one
# builds it too (a duplicate costs only time; its temp is not deleted unless its writer is provably dead).
# Writers change files every frame; the longest quiet spells are the renderer's first frame (~25 s) and
# video encoding at the end of a chunk.
WAIT_PATIENCE_S = 300.0


def _size(n: float) -> str:
    return tqdm.format_sizeof(n, "B", divisor=1000)


class ChunkedBuild:
    """The build directory of one dataset. ``error`` is the exception type raised on a mismatched build.

    ``n_chunks`` and ``chunk_bytes`` (an estimate of one finished chunk's size, used until a chunk is
    finished) size the "space needed" of a full-disk error. ``patience_s``: how long to wait for a chunk a
    silent writer elsewhere is building before building it here too; ``poll_s``: how often to look."""

    def __init__(
        self,
        final: Path,
        fingerprint: str,
        label: str,
        error: type[Exception] = RuntimeError,
        n_chunks: int | None = None,
        chunk_bytes: int | None = None,
        patience_s: float = WAIT_PATIENCE_S,
        poll_s: float = 1.0,
    ):
        self.final, self.label = Path(final), label
        self.dir = self.final.with_name(self.final.name + ".build")
        self.fingerprint, self.error = fingerprint, error
        self.n_chunks, self.chunk_bytes = n_chunks, chunk_bytes
        self.patience_s, self.poll_s = patience_s, poll_s
        self._failed = (None, 0)  # (free bytes, bytes written) when the last write raised, before its cleanup

    def complete(self) -> bool:
        """Whether the merged dataset is in place. It appears by one atomic rename, so present means whole."""
        try:
            return self.final.is_dir() and any(self.final.iterdir())
        except OSError:
            return False

    def cleanup(self) -> None:
        """Remove the build directory once the merged dataset exists. Every writer that finds the dataset
        done does so, so whichever ends last leaves nothing behind, even if others recreated parts of it."""
        shutil.rmtree(self.dir, ignore_errors=True)

    def claim(self) -> None:
        """Create the build directory for this recipe, or check that an existing one is for the same recipe."""
        stamp = self.dir / "recipe.json"
        for attempt in range(3):
            try:
                if stamp.exists():
                    if stamp.read_text() != self.fingerprint:
                        raise self.error(
                            f"{self.dir} holds a partial build of a different recipe for {self.label}; "
                            f"delete {self.dir} to start over"
                        )
                    return
                (self.dir / "shards").mkdir(parents=True, exist_ok=True)
                atomic_write(stamp, self.fingerprint)
                return
            except FileNotFoundError:
                # another process merged and removed the build directory between two of these steps
                if self.complete():
                    return
                if attempt == 2:
                    raise
            except OSError as e:
                self._raise_if_full(e, 0)
                raise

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

    def building(self, chunk: int) -> list[Path]:
        """Temps of ``chunk`` that a live writer (this host's or another's) is filling, in any shard's folder."""
        return [
            t
            for t in (self.dir / "shards").glob(f"shard-*/.chunk-{chunk:05d}.tmp-*")
            if not is_stale(t, self.patience_s)
        ]

    def write_chunk(self, chunk: int, write: Callable[[Path], None], shard: tuple[int, int] = (0, 1)) -> Path | None:
        """Run ``write(tmp_dir)`` (which creates a LeRobot dataset there) and rename the result into place.

        Another writer may build the same chunk at once (same data): the first rename wins and keeps its
        folder, so a merge reading it never sees it swapped. Returns the chunk's folder, or None when the
        merged dataset was finished by another process meanwhile (which may have removed this temp)."""
        folder = self.shard_dir(shard)
        remove_stale(folder, f".chunk-{chunk:05d}.tmp-*")  # killed writers' leftovers only
        try:
            return atomic_dir_write(folder / f"chunk-{chunk:05d}", self._noting(write), replace=False, create=False)
        except Exception as e:
            if self.complete():
                log.debug(
                    "%s was finished by another process while chunk %d was written here (%s)", self.final, chunk, e
                )
                self.cleanup()
                return None
            self._raise_if_full(e, 1)
            raise

    def write_chunks(
        self,
        chunks: Iterable[int],
        write: Callable[[int, Path], None],
        shard: tuple[int, int] = (0, 1),
        skipped: Callable[[int], None] | None = None,
    ) -> None:
        """Build ``chunks`` with ``write(chunk, tmp_dir)``, sharing the work with any other writers of this
        dataset: a chunk another writer finished is taken as is (``skipped(chunk)`` is called), a chunk a live
        writer is building is left to it while other chunks remain, then waited for, and built here only if
        that writer dies or stays silent for ``patience_s``. Returns early once the merged dataset exists."""
        pending = list(dict.fromkeys(chunks))
        while pending:
            if self.complete():
                self.cleanup()
                return
            done = self.finished()
            for c in [c for c in pending if c in done]:
                pending.remove(c)
                if skipped is not None:
                    skipped(c)
            free = next((c for c in pending if not self.building(c)), None)
            if free is None:
                if pending:
                    time.sleep(self.poll_s)
                continue
            if self.write_chunk(free, lambda tmp, chunk=free: write(chunk, tmp), shard) is None:
                return
            pending.remove(free)

    def merge(self, repo_id: str, n_chunks: int, finish: Callable[[Path], None], verbose: bool | None = None) -> Path:
        """Aggregate chunks 0..n_chunks-1, let ``finish(merged_dir)`` verify it and write the manifest, then
        rename it to the final directory (atomic: the final directory never exists half-written) and remove the
        build directory. If another process merged first, its dataset (the same data) is returned. LeRobot's
        and ``datasets``' progress bars show only when ``verbose`` (``utils.progress``)."""
        from lerobot.datasets.aggregate import aggregate_datasets

        chunks = self.finished()
        missing = [c for c in range(n_chunks) if c not in chunks]
        if self.complete():  # merged by another process, which may have removed the chunks meanwhile
            pass
        elif missing:
            raise self.error(f"cannot merge {self.final}: chunks {missing[:5]} are not built")
        else:

            def write(merged: Path) -> None:
                with quiet_libraries(verbose), fast_lerobot_writes():
                    aggregate_datasets(
                        repo_ids=[repo_id] * n_chunks,
                        aggr_repo_id=repo_id,
                        roots=[chunks[c] for c in range(n_chunks)],
                        aggr_root=merged,
                    )
                    stats_in_feature_order(merged)
                    finish(merged)

            try:
                # replace=False: another merge of the same chunks that finished first wrote the same dataset
                atomic_dir_write(self.final, self._noting(write), replace=False, create=False)
            except Exception as e:
                if not self.complete():  # else another merge finished first, and removed the chunks read here
                    self._raise_if_full(e, 0)
                    raise
        self.cleanup()
        return self.final

    # -- full disks -----------------------------------------------------------------------------------

    def _noting(self, write: Callable[[Path], None]) -> Callable[[Path], None]:
        """``write``, noting the free space and the bytes it wrote when it fails, before its temp is removed:
        LeRobot logs a failed image write and fails later on the missing file, so the errno can be lost."""

        def run(tmp: Path) -> None:
            try:
                write(tmp)
            except BaseException:
                try:
                    self._failed = (free_bytes(tmp), tree_bytes(tmp))
                except OSError:
                    pass
                raise

        return run

    def _raise_if_full(self, exc: BaseException, building: int) -> None:
        """Raise ``DiskFullError`` from ``exc`` if the filesystem ran out of space or quota. ``building``: the
        chunks in progress when it did (1 for a chunk, 0 for the claim or the merge)."""
        free_at_failure, partial = self._failed
        self._failed = (None, 0)
        done = self.finished()
        sizes = [tree_bytes(p) for p in done.values()]
        per_chunk = sum(sizes) / len(sizes) if sizes else (self.chunk_bytes or partial)
        # A write that failed while less than a chunk's worth was free failed for want of space, whatever
        # error the library turned it into.
        starved = free_at_failure is not None and free_at_failure < max(per_chunk, 64 * 1024)
        if not (is_disk_full(exc) or starved):
            return
        n = self.n_chunks or len(done) + building
        left = max(n - len(done), 0)
        free = free_bytes(self.dir)
        need = (left + n) * per_chunk  # the chunks still to build, then the merged copy of them all
        if per_chunk:
            amount = f"about {_size(max(need - free, per_chunk))} more free space"
            detail = (
                f" ({left} of {n} chunks left to build at ~{_size(per_chunk)} each, then ~{_size(n * per_chunk)} "
                f"for the merged dataset; {_size(free)} free now)"
            )
        else:
            amount, detail = "more free space", f" ({_size(free)} free now)"
        raise DiskFullError(
            f"no space left on the filesystem of {self.final} (or its quota is used up): building {self.label} "
            f"there needs {amount}{detail}. Free some space, or build into another root, then rerun: the "
            f"{len(done)} finished chunks in {self.dir} are kept and the rerun resumes from them"
        ) from exc

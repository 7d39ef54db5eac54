"""ChunkedBuild under concurrent writers (real OS processes sharing one root) and on a filesystem that fills up.

The dataset is ``tests.utils.chunked_worker``'s cheap one (real LeRobot chunks of 3 frames, merged by
LeRobot), so a test costs a building worker's start-up (~10 s of imports on these CPUs), not rendering.
Writers that only hold a chunk's temp are forked from this process, which costs nothing.
"""

import json
import multiprocessing
import os
import signal
import time
from pathlib import Path

import pytest

from advae_hub.errors import DiskFullError

from .chunked_worker import (
    build_all,
    cheap_build,
    hold,
    resize_tmpfs,
    small_tmpfs,
    tree_digest,
    worker,
    write_cheap_chunk,
)

N_CHUNKS = 4
# The forked writers run only file operations in Python (no library thread pools), which fork leaves usable.
FORKS = pytest.mark.filterwarnings("ignore:This process .* is multi-threaded, use of fork:DeprecationWarning")


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """The single-writer build: the bytes every concurrent or resumed build must end with."""
    root, built = build_all(tmp_path_factory.mktemp("single") / "cheap", N_CHUNKS)
    assert built == list(range(N_CHUNKS))
    return tree_digest(root)


def _wait_for(path: Path, procs, timeout: float = 180.0) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        for p in procs:
            if hasattr(p, "poll"):  # a subprocess.Popen
                assert p.poll() is None, f"a worker exited early:\n{p.communicate()[1][-3000:]}"
            else:  # a forked multiprocessing writer
                assert p.is_alive(), f"a writer exited early (exit code {p.exitcode})"
        assert time.time() < deadline, f"{path} never appeared"
        time.sleep(0.02)


def _holding(root: Path, chunk: int, ready: Path, release: Path):
    """Another OS process writing ``chunk`` (``chunked_worker.hold``), paused until ``release`` exists."""
    p = multiprocessing.get_context("fork").Process(target=hold, args=(root, chunk, ready, release), daemon=True)
    p.start()
    return p


def _temps(folder: Path, chunk: int) -> list[Path]:
    return sorted(folder.glob(f".chunk-{chunk:05d}.tmp-*"))


@pytest.mark.slow  # two worker processes: ~20 s of imports
def test_processes_racing_for_one_root_end_with_the_single_writer_bytes(tmp_path, single):
    """Two processes start building the same dataset at one moment, neither waiting for the other (patience
    0: each writes every chunk, at the same time as the other), and whichever merges first removes the build
    folder under the other: both succeed, with the single writer's bytes, and nothing is left behind."""
    root = tmp_path / "cheap"
    go = tmp_path / "go"
    procs = [
        worker(
            "build", root, "--chunks", N_CHUNKS, "--patience", 0, "--delay", 0.05, "--go", tmp_path / f"ready-{i}", go
        )
        for i in range(2)
    ]
    try:
        for i in range(2):
            _wait_for(tmp_path / f"ready-{i}", procs)
        go.touch()
        results = [p.communicate(timeout=240) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, results):
        assert p.returncode == 0 and "Traceback" not in err, err[-3000:]
    built = [json.loads(out.strip().splitlines()[-1]) for out, _ in results]
    assert sum(len(b) for b in built) > N_CHUNKS  # the writers did overlap on some chunks
    assert tree_digest(root) == single
    assert not root.with_name("cheap.build").exists()


@FORKS
def test_a_live_writers_temp_is_kept_a_dead_ones_removed_and_a_finished_chunk_never_swapped(tmp_path):
    """A second writer of a chunk (here: this process) must not delete a live writer's temp (that writer
    would die on its next write, as in issue 25), must delete a killed writer's, and must keep the first
    finished copy of a chunk in place when another writer finishes the same chunk later."""
    root = tmp_path / "d"
    folder = cheap_build(root, 2).shard_dir((0, 1))
    live = _holding(root, 0, tmp_path / "ready-live", tmp_path / "release")
    dead = _holding(root, 1, tmp_path / "ready-dead", tmp_path / "never")
    try:
        _wait_for(tmp_path / "ready-live", [live, dead])
        _wait_for(tmp_path / "ready-dead", [live, dead])
        os.kill(dead.pid, signal.SIGKILL)
        dead.join()
        (live_tmp,), (dead_tmp,) = _temps(folder, 0), _temps(folder, 1)

        def write(tmp: Path) -> None:
            tmp.mkdir()
            (tmp / "part-1").write_text("this process")

        build = cheap_build(root, 2)
        chunk0 = build.write_chunk(0, write)
        build.write_chunk(1, write)
        assert live_tmp.exists(), "the live writer's temp was deleted"
        assert not dead_tmp.exists(), "the killed writer's temp was kept"
        first = chunk0.stat().st_ino
        (tmp_path / "release").touch()
        live.join(120)
    finally:
        live.kill()
    assert live.exitcode == 0, "the live writer failed (its traceback is above)"
    assert chunk0.stat().st_ino == first and (chunk0 / "part-1").read_text() == "this process"
    assert sorted(p.name for p in folder.iterdir()) == ["chunk-00000", "chunk-00001"]


@FORKS
def test_a_chunk_another_writer_is_building_is_waited_for_not_rebuilt(tmp_path):
    root = tmp_path / "w"
    live = _holding(root, 1, tmp_path / "ready", tmp_path / "release")
    try:
        _wait_for(tmp_path / "ready", [live])
        built = []

        def write(c: int, tmp: Path) -> None:
            tmp.mkdir()
            (tmp / "part-1").write_text("this process")
            built.append(c)
            if c == 2:  # the last chunk free to build here: let the other writer finish chunk 1 now
                (tmp_path / "release").touch()

        build = cheap_build(root, 3, poll_s=0.05)
        build.write_chunks(range(3), write)
        live.join(120)
    finally:
        live.kill()
    assert live.exitcode == 0
    assert built == [0, 2]
    assert (build.finished()[1] / "part-2").read_text() == "finished"  # the other writer's chunk, reused


@pytest.mark.slow  # a worker process: ~10 s of imports
def test_a_writer_whose_dataset_another_process_merged_returns_that_dataset(tmp_path, single):
    """While this process writes chunk 1, another process builds the whole dataset, merges it and removes the
    build folder, this chunk's temp included: this writer's LeRobot save then fails, and it must return the
    finished dataset instead of a traceback."""
    root = tmp_path / "cheap"
    state = {}

    def other_process_finishes(k: int) -> None:
        if k == 0 and "other" not in state:
            state["other"] = worker("build", root, "--chunks", N_CHUNKS, "--patience", 0).communicate(timeout=240)

    def write(c: int, tmp: Path) -> None:
        write_cheap_chunk(c, tmp, after_frame=other_process_finishes if c == 1 else None)

    build = cheap_build(root, N_CHUNKS)
    build.claim()
    build.write_chunks(range(N_CHUNKS), write)
    assert "Traceback" not in state["other"][1], state["other"][1][-3000:]
    assert build.merge("advae-hub/test-cheap", N_CHUNKS, lambda merged: None) == root
    assert tree_digest(root) == single
    assert not build.dir.exists()


def test_a_full_disk_names_the_root_and_the_space_keeps_chunks_and_resumes(tmp_path, single):
    """A build into a 160 kB tmpfs runs out of space after a chunk or more: one line naming the root and the
    space still needed; once the filesystem is grown, the rerun builds only the missing chunks."""
    with small_tmpfs(tmp_path / "small", "160k") as mnt:
        root = mnt / "cheap"
        with pytest.raises(DiskFullError) as err:
            build_all(root, N_CHUNKS)
        msg = str(err.value)
        assert "\n" not in msg and str(root) in msg and "no space left" in msg
        assert "more free space" in msg and "rerun resumes" in msg
        build = cheap_build(root, N_CHUNKS)
        kept = build.finished()
        assert 1 <= len(kept) < N_CHUNKS, msg
        resize_tmpfs(mnt, "4m")
        done, built = build_all(root, N_CHUNKS)
        assert sorted(built) == [c for c in range(N_CHUNKS) if c not in kept]  # finished chunks were reused
        assert tree_digest(done) == single
        assert not build.dir.exists()

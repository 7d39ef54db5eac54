"""A cheap chunked dataset for the concurrency and full-disk tests, and the process that builds it beside them.

Each chunk is a real LeRobot dataset of a few frames (a 4-float state and an 8x8 PNG image, so a writer
whose temp folder is deleted under it fails at ``save_episode`` as a rendering writer does), merged by
``ChunkedBuild.merge`` with LeRobot's ``aggregate_datasets``; LeRobot writes these bytes deterministically, so
any two builds of it compare byte for byte (``tree_digest``).

    python -m tests.utils.chunked_worker build ROOT [--chunks N] [--patience S] [--delay S] [--go READY GO]
        build and merge the whole dataset (with --go: after creating READY, start once GO exists, so that
        several workers start at one moment); prints the chunks this process built, as JSON, on its last line
    python -m tests.utils.chunked_worker hold ROOT CHUNK READY RELEASE
        write chunk CHUNK as plain files: start, create READY, wait for RELEASE to exist, finish
"""

from __future__ import annotations

import argparse
import errno
import hashlib
import json
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from advae_hub.data.writer import DatasetIntegrityError
from advae_hub.utils.chunked import ChunkedBuild

REPO_ID = "advae-hub/test-cheap"
FINGERPRINT = '{"recipe": "cheap", "frames": 3}'
FRAMES = 3
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
    "observation.image": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]},
}


def cheap_build(root: Path, n_chunks: int, **kw) -> ChunkedBuild:
    return ChunkedBuild(Path(root), FINGERPRINT, "test-cheap@v1", DatasetIntegrityError, n_chunks=n_chunks, **kw)


def write_cheap_chunk(chunk: int, out: Path, delay: float = 0.0, after_frame=None) -> None:
    """Chunk ``chunk`` of the cheap dataset, a LeRobot dataset created at ``out``; ``delay`` s per frame, and
    ``after_frame(k)`` called after frame k."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(REPO_ID, 10, FEATURES, root=out, use_videos=False)
    for k in range(FRAMES):
        v = chunk * FRAMES + k
        ds.add_frame(
            {
                "observation.state": np.full(4, v, np.float32),
                "observation.image": np.full((8, 8, 3), v % 256, np.uint8),
                "task": "cheap",
            }
        )
        time.sleep(delay)
        if after_frame is not None:
            after_frame(k)
    ds.save_episode()
    ds.finalize()


def finish(merged: Path) -> None:
    (merged / "meta" / "cheap_manifest.json").write_text(json.dumps({"name": REPO_ID}))


def build_all(root: Path, n_chunks: int, delay: float = 0.0, **kw) -> tuple[Path, list[int]]:
    """Build and merge the cheap dataset into ``root``; returns it and the chunks this call wrote."""
    build = cheap_build(root, n_chunks, **kw)
    built: list[int] = []

    def write(c: int, tmp: Path) -> None:
        write_cheap_chunk(c, tmp, delay)
        built.append(c)

    if not build.complete():
        build.claim()
        build.write_chunks(range(n_chunks), write)
    return build.merge(REPO_ID, n_chunks, finish), built


def tree_digest(root: Path) -> str:
    """sha256 over every file's relative path and bytes under ``root``; JSON files with their keys sorted,
    since LeRobot's merge writes ``meta/stats.json`` in the order of a set (which differs between processes)."""
    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            if p.suffix == ".json":
                data = json.dumps(json.loads(data), sort_keys=True).encode()
            h.update(str(p.relative_to(root)).encode() + b"\0" + data)
    return h.hexdigest()


def _wait_for(path: Path, timeout: float = 120.0) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        if time.time() > deadline:
            raise TimeoutError(f"{path} never appeared")
        time.sleep(0.02)


def hold(root: Path, chunk: int, ready: Path, release: Path) -> None:
    """Write chunk ``chunk`` of a build at ``root`` as plain files, pausing between two writes until ``release``
    exists (``ready`` says the pause has begun)."""

    def write(tmp: Path) -> None:
        tmp.mkdir()
        (tmp / "part-1").write_text("started")
        ready.touch()
        _wait_for(release)
        (tmp / "part-2").write_text("finished")  # FileNotFoundError if another writer deleted this temp

    cheap_build(root, chunk + 1).write_chunk(chunk, write)


@contextmanager
def small_tmpfs(path: Path, size: str):
    """A tmpfs of ``size`` (``mount -o size=``) mounted at ``path`` for the block: a filesystem that fills up for
    real. Skips the test where it cannot be mounted (mounting needs root)."""
    import pytest

    if os.geteuid() != 0:
        pytest.skip("a filesystem that fills up needs a small tmpfs, and mounting one needs root")
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True, text=True
    )
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs at {path}: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill_up(folder: Path) -> None:
    """Write a file until the filesystem holding ``folder`` has no space left."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError as e:
        assert e.errno == errno.ENOSPC
    finally:
        os.close(fd)


def resize_tmpfs(path: Path, size: str) -> None:
    subprocess.run(["mount", "-o", f"remount,size={size}", str(path)], check=True, capture_output=True)


def worker(*args: str, **popen) -> subprocess.Popen:
    """This module as a process (one torch thread, the Hub offline), started in the repository root."""
    import sys as _sys

    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    return subprocess.Popen(
        [_sys.executable, "-m", "tests.utils.chunked_worker", *map(str, args)],
        env=env,
        cwd=Path(__file__).resolve().parents[2],
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        **popen,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="mode", required=True)
    b = sub.add_parser("build")
    b.add_argument("root", type=Path)
    b.add_argument("--chunks", type=int, default=4)
    b.add_argument("--patience", type=float, default=300.0)
    b.add_argument("--delay", type=float, default=0.0)
    b.add_argument("--go", type=Path, nargs=2)
    h = sub.add_parser("hold")
    h.add_argument("root", type=Path)
    h.add_argument("chunk", type=int)
    h.add_argument("ready", type=Path)
    h.add_argument("release", type=Path)
    a = p.parse_args(argv)
    if a.mode == "build":
        from advae_hub.utils.progress import quiet_libraries

        if a.go:
            a.go[0].touch()
            _wait_for(a.go[1])
        with quiet_libraries(False):
            _, built = build_all(a.root, a.chunks, a.delay, patience_s=a.patience, poll_s=0.1)
        print(json.dumps(built))
    else:
        hold(a.root, a.chunk, a.ready, a.release)
    return 0


if __name__ == "__main__":
    sys.exit(main())

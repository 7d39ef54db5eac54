"""Atomic writes: a reader (or a resumed run) never sees half a file or half a directory.

Every stage that writes something another process may read (checkpoints, saved models, dataset chunks, the
crop cache, generated meshes) goes through these two helpers: write beside the target, then rename.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` through a sibling temp file and ``os.replace`` (atomic on POSIX)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_dir_write(target: str | Path, write: Callable[[Path], None], *, replace: bool = True,
                     create: bool = True) -> Path:
    """Run ``write(tmp_dir)`` in a sibling temp dir, then rename it to ``target``.

    ``replace=True`` swaps out an existing ``target`` (a newer checkpoint); ``replace=False`` keeps the
    existing one when another writer got there first (content-addressed caches and datasets: both wrote the
    same thing). ``create=False`` hands ``write`` a path that does not exist yet (LeRobot creates its own
    dataset roots).
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        if not create:
            tmp.rmdir()
        write(tmp)
        if target.exists() and replace:
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.rename(target, old)
            os.rename(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            try:
                os.rename(tmp, target)
            except OSError:
                if replace or not target.exists():
                    raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def remove_stale(folder: Path, pattern: str) -> None:
    """Delete leftovers of killed writers (``pattern`` globbed in ``folder``); a live writer only redoes its work."""
    if folder.exists():
        for stale in folder.glob(pattern):
            shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)

"""Atomic, durable writes: a reader (or a run resumed after ``kill -9`` or a power cut) sees the old content or
the new, never half of the new.

Every stage that writes something another process may read (checkpoints, saved models, dataset chunks and
merges, the crop cache, generated meshes, lock files) goes through these helpers:

- ``atomic_write`` (``atomic_write_bytes`` / ``atomic_write_text``): a file written next to its target,
  fsynced, renamed over it (``os.replace``), then the directory fsynced so the rename itself survives a crash.
- ``atomic_dir_write``: a directory filled by a callback in a sibling temp directory, every file and folder in
  it fsynced, then renamed into place. Renaming onto a *new* name is one atomic step. Replacing an existing
  directory takes two renames (old aside, new in); between them only ``.NAME.old-PID`` holds the old content,
  so callers that must always have a complete copy (training checkpoints) write to a new name each time and
  delete older ones afterwards.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a directory's entries (new, renamed or removed names) to disk."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(root: str | os.PathLike) -> None:
    """fsync every file and directory under ``root`` (and ``root`` itself)."""
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(dirpath)


def atomic_write(path: str | os.PathLike, data: str | bytes) -> Path:
    """Replace ``path`` with ``data`` (text is UTF-8 encoded) atomically and durably; returns the path."""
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
    fsync_dir(path.parent)
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    return atomic_write(path, text.encode(encoding))


def atomic_dir_write(target: str | os.PathLike, write: Callable[[Path], object], *, replace: bool = True,
                     create: bool = True) -> Path:
    """Call ``write(tmp)`` to fill a sibling temp directory, fsync it, and rename it to ``target``.

    ``replace=True`` swaps out an existing ``target`` (a newer save); ``replace=False`` keeps the existing one
    when another writer got there first (content-addressed caches and datasets: both wrote the same thing).
    ``create=False`` hands ``write`` a path that does not exist yet (LeRobot creates its own dataset roots).
    If ``write`` raises, ``target`` is untouched and the temp directory is removed; a killed process leaves a
    ``.NAME.tmp-*`` sibling for the caller to clean up (``remove_stale``).
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        if not create:
            tmp.rmdir()
        write(tmp)
        fsync_tree(tmp)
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
        fsync_dir(target.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def remove_stale(folder: Path, pattern: str) -> None:
    """Delete leftovers of killed writers (``pattern`` globbed in ``folder``); a live writer only redoes its work."""
    if folder.exists():
        for stale in folder.glob(pattern):
            shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)

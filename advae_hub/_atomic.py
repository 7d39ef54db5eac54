"""Atomic, durable writes: a reader (or a run resumed after ``kill -9`` or a power cut) sees the old content or
the new, never half of the new.

- ``atomic_write_bytes`` / ``atomic_write_text``: a file written next to its target, fsynced, renamed over it
  (``os.replace``), then the directory fsynced so the rename itself survives a crash.
- ``atomic_dir_write``: a directory filled by a callback in a sibling temp directory, every file and folder in
  it fsynced, then renamed into place. Renaming onto a *new* name is one atomic step. Replacing an existing
  directory takes two renames (old aside, new in); between them only ``.NAME.old-PID`` holds the old
  content, so callers that must always have a complete copy (training checkpoints) write to a new name each
  time and delete older ones afterwards.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable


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


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Replace ``path`` with ``data`` atomically and durably; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Replace ``path`` with ``text`` atomically and durably; returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_dir_write(target: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` to fill a sibling temp directory, fsync it, and rename it to ``target``.

    If ``write`` raises (or the process dies), ``target`` is untouched and only a ``.NAME.tmp-*`` sibling is
    left behind (removed here on an exception; a killed process leaves it for the caller to clean up).
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    try:
        write(tmp)
        fsync_tree(tmp)
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.rename(target, old)
            os.rename(tmp, target)
            fsync_dir(target.parent)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
            fsync_dir(target.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target

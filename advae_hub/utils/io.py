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

Temporary names carry their writer's identity, ``.NAME.tmp-PID@HOST-XXXXXXXX``, so any process sharing the
folder (another process, or a job on another host over a shared filesystem) can tell a dead writer's leftover
from a live writer's work without a lock: ``is_stale`` calls a temp dead when its process on this host is gone,
or when nothing under it has changed for ``STALE_AFTER_S`` (a writer on another host, an untagged name, or a
PID reused since). ``remove_stale`` deletes only those.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

# A writer that has changed nothing in its temp for this long is taken for dead even when its PID (on another
# host, or reused here) cannot prove it: generous, since deleting a live writer's temp breaks that writer.
STALE_AFTER_S = 24 * 3600.0
_HOST = re.sub(r"[^A-Za-z0-9._-]", "_", socket.gethostname()) or "localhost"
_TAG = re.compile(r"\.tmp-(\d+)@(.+)-[^-]*$")  # PID@HOST, then mkstemp/mkdtemp's random suffix (no dashes)
DISK_FULL_ERRNOS = frozenset(e for e in (errno.ENOSPC, getattr(errno, "EDQUOT", None)) if e is not None)


def temp_prefix(name: str) -> str:
    """The prefix of a temporary sibling of ``name``: hidden, and tagged with this process's PID and host."""
    return f".{name}.tmp-{os.getpid()}@{_HOST}-"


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
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), dir=path.parent)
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


def atomic_dir_write(
    target: str | os.PathLike, write: Callable[[Path], object], *, replace: bool = True, create: bool = True
) -> Path:
    """Call ``write(tmp)`` to fill a sibling temp directory, fsync it, and rename it to ``target``.

    ``replace=True`` swaps out an existing ``target`` (a newer save); ``replace=False`` keeps the existing one
    when another writer got there first (content-addressed caches and datasets: both wrote the same thing).
    ``create=False`` hands ``write`` a path that does not exist yet (LeRobot creates its own dataset roots).
    If ``write`` raises, ``target`` is untouched and the temp directory is removed; a killed process leaves a
    ``.NAME.tmp-PID@HOST-*`` sibling for the caller to clean up (``remove_stale``).
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(target.name), dir=target.parent))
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


def writer_alive(path: str | os.PathLike) -> bool | None:
    """Whether the process that made temp ``path`` still runs: True or False for one on this host, None when
    that cannot be told (another host, or a name without the ``PID@HOST`` tag)."""
    m = _TAG.search(Path(path).name)
    if m is None or m.group(2) != _HOST:
        return None
    try:
        os.kill(int(m.group(1)), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    except (OverflowError, ValueError):
        return None
    return True


def idle_seconds(path: str | os.PathLike) -> float:
    """Seconds since anything under ``path`` (itself included) was last modified; 0 once it has vanished."""
    newest = 0.0
    try:
        newest = os.stat(path).st_mtime
        for dirpath, dirnames, filenames in os.walk(path):
            for name in dirnames + filenames:
                try:
                    newest = max(newest, os.stat(os.path.join(dirpath, name)).st_mtime)
                except FileNotFoundError:  # its writer renamed or removed it meanwhile
                    pass
    except FileNotFoundError:
        return 0.0
    return max(0.0, time.time() - newest)


def is_stale(path: str | os.PathLike, max_age: float = STALE_AFTER_S) -> bool:
    """A temp left by a dead writer: its local process is gone, or nothing under it changed for ``max_age`` s."""
    return writer_alive(path) is False or idle_seconds(path) > max_age


def remove_stale(folder: Path, pattern: str, max_age: float = STALE_AFTER_S) -> list[Path]:
    """Delete the leftovers of dead writers (``pattern`` globbed in ``folder``, see ``is_stale``); a live
    writer's temp, on this host or another, is left alone. Returns what was removed."""
    removed = []
    if Path(folder).exists():
        for stale in Path(folder).glob(pattern):
            if is_stale(stale, max_age):
                shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)
                removed.append(stale)
    return removed


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` (or an exception it was raised from) reports a full filesystem or quota (ENOSPC,
    EDQUOT). Libraries that re-raise without the errno (pyarrow's ``OSError``) keep its text in the message."""
    texts = [os.strerror(e).lower() for e in DISK_FULL_ERRNOS] + [f"errno {e}]" for e in DISK_FULL_ERRNOS]
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if getattr(exc, "errno", None) in DISK_FULL_ERRNOS or any(t in str(exc).lower() for t in texts):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def free_bytes(path: str | os.PathLike) -> int:
    """Free bytes (for this user) on the filesystem holding ``path``, or its nearest existing parent."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def tree_bytes(path: str | os.PathLike) -> int:
    """Total size of the files under ``path`` (0 when it is missing)."""
    total = 0
    for dirpath, _, filenames in os.walk(path):
        for name in filenames:
            try:
                total += os.stat(os.path.join(dirpath, name)).st_size
            except FileNotFoundError:
                pass
    return total

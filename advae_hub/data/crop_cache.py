"""Decode once: the uint8 object and pair crops of a dataset version, cached in memory and on disk.

Decoding the frames and cutting crops costs seconds per run (minutes over a reproduction that trains dozens of
encoders). The crops depend only on the stored geometry and images, both pinned by the geometry checksum, and
on the crop settings, so ``<cache>/crops/<checksum>-<settings>/`` holds them as ``.npy`` files, written to a
temporary folder and renamed into place (a half-written cache is never read). Within a process, one copy is
shared by every consumer.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..paths import crops_dir
from ..utils.io import atomic_dir_write, remove_stale
from .writer import MANIFEST

_MEMORY: dict[str, tuple[torch.Tensor, torch.Tensor, np.ndarray]] = {}
_FILES = ("objects.npy", "pairs.npy", "scenes.npy")


def image_fingerprint(root: Path) -> str:
    """Names and sizes of a dataset's stored frames (parquet and video files) and its manifest's bytes: a re-render,
    a download or a counterfactual render (``SceneConfig.recolor_seed``) with other pixels but the same pinned
    geometry gets other crops."""
    files = sorted(p for sub in ("data", "videos") for p in (Path(root) / sub).rglob("*") if p.is_file())
    h = hashlib.sha256("".join(f"{p.relative_to(root)}:{p.stat().st_size};" for p in files).encode())
    manifest = Path(root) / MANIFEST
    if manifest.is_file():
        h.update(manifest.read_bytes())
    return h.hexdigest()[:12]


def cache_key(checksum: str, crop, images: str = "") -> str:
    settings = json.dumps(dataclasses.asdict(crop), sort_keys=True) + images
    return f"{checksum[:24]}-{hashlib.sha256(settings.encode()).hexdigest()[:12]}"


def cached_crops(
    checksum: str | None, crop, compute: Callable[[], tuple[torch.Tensor, torch.Tensor, np.ndarray]], images: str = ""
):
    """(objects, pairs, scenes) of every scene, from memory, else disk, else ``compute()`` (then stored).
    ``images``: a fingerprint of the stored frames. Without a checksum nothing is cached."""
    if not checksum:
        return compute()
    key = cache_key(checksum, crop, images)
    if key in _MEMORY:
        return _MEMORY[key]
    folder = crops_dir() / key
    if all((folder / f).exists() for f in _FILES):
        objs, pairs, scenes = (np.load(folder / f) for f in _FILES)
        value = torch.from_numpy(objs), torch.from_numpy(pairs), scenes
    else:
        value = compute()
        _store(folder, value)
    _MEMORY[key] = value
    return value


def _store(folder: Path, value) -> None:
    remove_stale(folder.parent, f".{folder.name}.tmp-*")  # left by a killed writer (a live one only costs a redo)

    def write(tmp: Path) -> None:
        for name, arr in zip(_FILES, value):
            np.save(tmp / name, arr.numpy() if torch.is_tensor(arr) else np.asarray(arr))

    try:
        atomic_dir_write(folder, write, replace=False)  # another process may have stored the same crops first
    except OSError:
        pass  # a full disk costs the cache, never the run


def clear_memory() -> None:
    _MEMORY.clear()

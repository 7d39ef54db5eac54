"""Where advae_hub keeps its files. Override with ADVAE_HUB_CACHE."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    env = os.environ.get("ADVAE_HUB_CACHE")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "advae_hub"


def datasets_dir() -> Path:
    return cache_dir() / "datasets"


def models_dir() -> Path:
    return cache_dir() / "models"


def crops_dir() -> Path:
    """Decoded crops of dataset versions, keyed by geometry checksum and crop settings."""
    return cache_dir() / "crops"


def frames_dir() -> Path:
    """Decoded training frames of demonstration sets, keyed by their stored files and the policy's windows."""
    return cache_dir() / "frames"

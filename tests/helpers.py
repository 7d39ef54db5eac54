"""Small recipes shared by tests and the subprocess they kill."""

import dataclasses

from advae_hub.data.registry import DatasetRecipe, get_dataset_entry

MINI = "advae-hub/tabletop-relations-mini"


def tiny_recipe(n_scenes: int = 12, chunk_size: int = 4, seed: int = 5) -> DatasetRecipe:
    base = get_dataset_entry(MINI).recipe
    return dataclasses.replace(base, name="advae-hub/test-tiny", n_scenes=n_scenes, chunk_size=chunk_size, seed=seed)


def free_port() -> int:
    """A TCP port nobody listens on now (the OS picks it), for multi-process tests that run side by side."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

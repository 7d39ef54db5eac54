"""Small recipes shared by tests and the subprocess they kill."""

import dataclasses

from advae_hub.data.registry import DatasetRecipe, get_dataset_entry

MINI = "advae-hub/tabletop-relations-mini"


def tiny_recipe(n_scenes: int = 12, chunk_size: int = 4, seed: int = 5) -> DatasetRecipe:
    base = get_dataset_entry(MINI).recipe
    return dataclasses.replace(base, name="advae-hub/test-tiny", n_scenes=n_scenes, chunk_size=chunk_size, seed=seed)

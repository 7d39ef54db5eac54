"""advae_hub: relation-aware unsupervised scene representations (VAE, DVAE, ADVAE) for robot learning."""

from .data.crops import CropConfig
from .data.loading import TabletopRelations, load_dataset
from .data.registry import DatasetEntry, DatasetRecipe, get_dataset_entry, list_datasets, register_dataset
from .data.writer import DatasetIntegrityError, render_dataset
from .sim.catalog import Catalog, ObjectSpec, get_catalog
from .sim.layout import SceneConfig

__version__ = "0.1.0"

__all__ = [
    "Catalog",
    "CropConfig",
    "DatasetEntry",
    "DatasetIntegrityError",
    "DatasetRecipe",
    "ObjectSpec",
    "SceneConfig",
    "TabletopRelations",
    "get_catalog",
    "get_dataset_entry",
    "list_datasets",
    "load_dataset",
    "register_dataset",
    "render_dataset",
]

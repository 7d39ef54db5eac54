"""advae_hub: relation-aware unsupervised scene representations (VAE, DVAE, ADVAE) for robot learning."""

from .data.crops import CropConfig
from .data.loading import TabletopRelations, load_dataset
from .data.registry import DatasetEntry, DatasetRecipe, get_dataset_entry, list_datasets, register_dataset
from .data.writer import DatasetIntegrityError, render_dataset
from .models import ADVAE, DVAE, VAE, ADVAEConfig, PretrainedLoadError, list_models
from .sim.catalog import Catalog, ObjectSpec, get_catalog
from .sim.layout import SceneConfig
from .train.zoo import build_zoo_model  # also lets from_pretrained(NAME) build a zoo model on a miss


def _version() -> str:
    import importlib.metadata

    try:  # the one place the version is written is pyproject.toml
        return importlib.metadata.version("advae-hub")
    except importlib.metadata.PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


__version__ = _version()

__all__ = [
    "ADVAE",
    "ADVAEConfig",
    "DVAE",
    "PretrainedLoadError",
    "VAE",
    "build_zoo_model",
    "list_models",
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


def load_model(name_or_path, revision=None):
    """Load any VAE / DVAE / ADVAE checkpoint; the class comes from its config.json."""
    from .models.modeling_advae import RelationAutoencoder

    return RelationAutoencoder.from_pretrained(name_or_path, revision=revision)

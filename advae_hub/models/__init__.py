from ._hub import PretrainedLoadError
from .configuration_advae import ADVAEConfig
from .modeling_advae import ADVAE, DVAE, VAE, RelationAutoencoder
from .zoo import ZooEntry, build_zoo_model, get_zoo_entry, list_models

__all__ = ["ADVAE", "ADVAEConfig", "DVAE", "PretrainedLoadError", "RelationAutoencoder", "VAE", "ZooEntry", "build_zoo_model", "get_zoo_entry", "list_models"]

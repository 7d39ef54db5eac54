from ._hub import PretrainedLoadError
from .configuration_advae import ADVAEConfig
from .heads import RelationSelectionHead
from .modeling_advae import ADVAE, DVAE, VAE, RelationAutoencoder, calibrate_batchnorm
from .zoo import ZooEntry, get_zoo_entry, list_models, register_zoo_model

__all__ = [
    "ADVAE",
    "ADVAEConfig",
    "DVAE",
    "PretrainedLoadError",
    "RelationAutoencoder",
    "RelationSelectionHead",
    "VAE",
    "ZooEntry",
    "calibrate_batchnorm",
    "get_zoo_entry",
    "list_models",
    "register_zoo_model",
]

"""Typed configuration of the paper's encoders (section 3.5, Table 1)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

MODEL_TYPES = ("vae", "dvae", "advae")


@dataclass
class ADVAEConfig:
    """Architecture and loss settings shared by VAE, DVAE and ADVAE.

    Architecture:
        model_type: ``vae`` (two independent autoencoders), ``dvae`` (pair generator conditioned on the
            object embeddings), ``advae`` (DVAE plus the adversary d_psi that generates (o_i, o_j) from e_ij).
        image_size: square crop side; the five stride-2 convs need a multiple of 32.
        in_channels: 3 (RGB).
        latent_dim: size of e_i and e_ij (128 in the paper).
        hidden_dims: conv channels (32, 64, 128, 256, 512 in the paper).
    Loss:
        kld_weight: weight of the KL term (0.00025 in the paper, as PyTorch-VAE's M_N).
        adv_weight: lambda of L_GEN = L_VAE - lambda * L_ADV (ADVAE only; 0 gives DVAE with an idle adversary).
        adv_bound: bound the adversarial term at the blind baseline (the error of predicting each object image by
            the mean of the rest of the batch): past it the adversary learns nothing from e_ij, so pushing further only
            destabilises training.
    Provenance (filled by training, written into the model card):
        dataset, dataset_version, recipe, metrics.
    """

    model_type: str = "advae"
    image_size: int = 64
    in_channels: int = 3
    latent_dim: int = 128
    hidden_dims: tuple[int, ...] = (32, 64, 128, 256, 512)
    kld_weight: float = 0.00025
    adv_weight: float = 1.0
    adv_bound: bool = True
    dataset: str | None = None
    dataset_version: str | None = None
    recipe: str | None = None
    metrics: dict = field(default_factory=dict)

    def __post_init__(self):
        self.hidden_dims = tuple(self.hidden_dims)
        if self.model_type not in MODEL_TYPES:
            raise ValueError(f"model_type must be one of {MODEL_TYPES}, got {self.model_type!r}")
        down = 2 ** len(self.hidden_dims)
        if self.image_size % down:
            raise ValueError(f"image_size {self.image_size} must be a multiple of {down} for {len(self.hidden_dims)} convs")
        if self.latent_dim < 1:
            raise ValueError("latent_dim must be >= 1")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden_dims"] = list(self.hidden_dims)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ADVAEConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"config.json has unknown fields {sorted(unknown)}: written by a newer advae_hub?")
        return cls(**d)

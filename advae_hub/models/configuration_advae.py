"""Typed configuration of the paper's encoders (section 3.5, Table 1)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from ..data.crops import CropConfig
from ..errors import ConfigError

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
    Preprocessing (saved in config.json, returned by ``transforms()``, used by the trainer and the policy):
        crop: how boxes become crops (``CropConfig``: size, margin_px, keep_aspect); its size is ``image_size``.
    Loss:
        kld_weight: weight of the KL term (0.00025 in the paper, as PyTorch-VAE's M_N).
        pair_kld_weight: weight of the pair latent's KL term (None: ``kld_weight``). With the pair generator
            conditioned on e_i and e_j (DVAE, ADVAE), object identity in e_ij is redundant for reconstruction, so
            a stronger KL squeezes it out: an information bottleneck instead of an adversary (Moyer et al., 2018).
        adv_weight: lambda of L_GEN = L_VAE - lambda * L_ADV (ADVAE only; 0 gives DVAE with an idle adversary).
        adv_bound: bound the adversarial term at the blind baseline, the error of an information-free guess (a
            running mean of the object images seen before the batch, so out of sample): past it the adversary
            learns nothing from e_ij, and rewarding the encoder further would reward fooling it.
    Adversary (ADVAE only):
        adv_input: what d_psi regenerates (o_i, o_j) from: ``mean`` (the posterior mean mu_p, which every
            downstream use takes; the default) or ``sample`` (the sampled z_p: the
            encoder then beats d_psi by inflating the variance and keeps identity in the mean).
        adv_steps: adversary updates per generator update (on the same batch's detached mu_p).
        adv_warmup_steps: steps during which only the adversaries learn (lambda = 0 for the generator).
        adv_ramp_steps: after the warm-up, lambda (and identity_weight, independence_weight) rise linearly to
            their values over this many steps.
        blind_momentum: momentum of the running mean image behind the blind bound.
    Beyond the paper (ADVAE only; 0 disables each):
        identity_weight: weight of an identity adversary on mu_p: a classifier of unsupervised pseudo-labels
            (clusters of the object embeddings e_j, kept by online k-means; no labels) whose prediction the
            encoder is trained to confuse.
        identity_loss: ``confusion`` (the encoder pushes the classifier towards the label prior: no information) or
            ``reversal`` (gradient reversal: the encoder maximises the classifier's cross-entropy, capped at
            log(identity_clusters)).
        identity_clusters: number of pseudo-label clusters.
        independence_weight: weight of a non-adversarial penalty on the dependence of mu_p on e_j.
        independence: ``hsic`` (normalised HSIC with Gaussian kernels, median bandwidth) or ``xcov`` (squared
            cross-correlation of the standardised features).
    Augmentation (any model type):
        color_permutation: train on crops whose RGB channels are permuted, one random permutation per sample
            applied alike to o_i, o_j and p_ij, so that an object's colour varies between scenes while every
            scene stays consistent: nothing rewards keeping a fixed colour in e_ij.
    Counterfactual invariance (any model type; the trainer then needs ``TrainConfig.counterfactual``):
        invariance_weight: weight of an invariance term between the pair embedding mu_p of each training pair and
            that of the same pair in a counterfactual render (the same arrangement with the other objects in
            other colours): their mean squared distance over the batch variance of mu_p, scale-free so that
            shrinking the codes does not pay. Two pairs with one relation and two looks; no label is used.
    Provenance (filled by training, written into the model card):
        dataset, dataset_version, recipe, metrics; counterfactual_dataset (``name@version``, with
        ``invariance_weight``).
    """

    model_type: str = "advae"
    image_size: int = 64
    in_channels: int = 3
    latent_dim: int = 128
    hidden_dims: tuple[int, ...] = (32, 64, 128, 256, 512)
    crop: CropConfig | None = None  # None: CropConfig(size=image_size)
    kld_weight: float = 0.00025
    pair_kld_weight: float | None = None
    adv_weight: float = 1.0
    adv_bound: bool = True
    adv_input: str = "mean"
    adv_steps: int = 1
    adv_warmup_steps: int = 0
    adv_ramp_steps: int = 0
    blind_momentum: float = 0.99
    identity_weight: float = 0.0
    identity_loss: str = "confusion"
    identity_clusters: int = 8
    independence_weight: float = 0.0
    independence: str = "hsic"
    color_permutation: bool = False
    invariance_weight: float = 0.0
    dataset: str | None = None
    dataset_version: str | None = None
    recipe: str | None = None
    counterfactual_dataset: str | None = None
    metrics: dict = field(default_factory=dict)

    def __post_init__(self):
        self.hidden_dims = tuple(self.hidden_dims)
        if self.crop is None:
            self.crop = CropConfig(size=self.image_size)
        elif isinstance(self.crop, dict):
            self.crop = CropConfig(**self.crop)
        self.crop.validate()
        if self.crop.size != self.image_size:
            raise ValueError(
                f"crop.size {self.crop.size} must equal image_size {self.image_size}: the encoder sees crops of that side"
            )
        if self.model_type not in MODEL_TYPES:
            raise ConfigError(f"model_type must be one of {MODEL_TYPES}, got {self.model_type!r}")
        down = 2 ** len(self.hidden_dims)
        if self.image_size % down:
            raise ConfigError(
                f"image_size {self.image_size} must be a multiple of {down} for {len(self.hidden_dims)} convs"
            )
        if self.latent_dim < 1:
            raise ConfigError("latent_dim must be >= 1")
        choices = {
            "adv_input": ("mean", "sample"),
            "identity_loss": ("confusion", "reversal"),
            "independence": ("hsic", "xcov"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.adv_steps < 1 or self.adv_warmup_steps < 0 or self.adv_ramp_steps < 0:
            raise ConfigError("adv_steps must be >= 1 and adv_warmup_steps, adv_ramp_steps >= 0")
        if self.invariance_weight < 0:
            raise ConfigError(f"invariance_weight must be >= 0, got {self.invariance_weight}")
        if self.identity_clusters < 2:
            raise ConfigError("identity_clusters must be >= 2")
        if not 0.0 <= self.blind_momentum < 1.0:
            raise ConfigError("blind_momentum must lie in [0, 1)")
        if self.model_type != "advae" and (self.identity_weight or self.independence_weight):
            raise ConfigError("identity_weight and independence_weight are ADVAE options: use model_type='advae'")

    def adversarial_scale(self, step: int) -> float:
        """Share of the adversarial weights in force at generator step ``step`` (warm-up, then a linear ramp)."""
        if step < self.adv_warmup_steps:
            return 0.0
        if self.adv_ramp_steps == 0:
            return 1.0
        return min(1.0, (step - self.adv_warmup_steps + 1) / self.adv_ramp_steps)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden_dims"] = list(self.hidden_dims)
        d["crop"] = self.crop.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ADVAEConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"config.json has unknown fields {sorted(unknown)}: written by a newer advae_hub?")
        return cls(**d)

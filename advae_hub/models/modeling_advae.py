"""VAE, DVAE and ADVAE (sections 3.3-3.5): an object autoencoder (f_o, g_o) and a pair autoencoder
(f_p, g_p), optionally a pair generator conditioned on the object embeddings, and the adversary d_psi.

Every module takes ``seeds`` (K, default 1): K training seeds as one batched computation, side by side along the
channels (``advae_hub.models._seeds``); a model with K = 1 is the ordinary one. ``RelationAutoencoder.stack`` /
``split`` convert between K models and their group."""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from ..utils.amp import full_precision
from ._hub import HubMixin
from ._identity import BlindBound, IdentityAdversary, PseudoLabels, cross_correlation, hsic, identity_generator_loss
from ._inputs import check_images
from ._seeds import (
    NoiseStreams,
    SeedLinear,
    group_batches,
    per_seed,
    seed_cat,
    seed_mse,
    seed_slice,
    seed_view,
    split_state,
    stack_state,
)

__all__ = [
    "ADVAE",
    "DVAE",
    "VAE",
    "MODEL_CLASSES",
    "NoiseStreams",
    "RelationAutoencoder",
    "calibrate_batchnorm",
    "group_batches",
    "seed_cat",
]
from .configuration_advae import ADVAEConfig


class Encoder(nn.Module):
    """Five Conv2D(k=3, s=2, p=1) + BatchNorm + ReLU blocks, then linear layers to mean and log-variance."""

    def __init__(self, cfg: ADVAEConfig, seeds: int = 1):
        super().__init__()
        layers, c, k = [], cfg.in_channels, seeds
        for h in cfg.hidden_dims:
            layers += [nn.Conv2d(k * c, k * h, 3, 2, 1, groups=k), nn.BatchNorm2d(k * h), nn.ReLU(inplace=True)]
            c = h
        self.features = nn.Sequential(*layers)
        side = cfg.image_size // 2 ** len(cfg.hidden_dims)
        self.flat = c * side * side
        self.fc_mu = SeedLinear(self.flat, cfg.latent_dim, seeds)
        self.fc_logvar = SeedLinear(self.flat, cfg.latent_dim, seeds)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.features(x).flatten(1)  # seed-major channels: already the (B, K * flat) layout
        return self.fc_mu(h), self.fc_logvar(h)


class Decoder(nn.Module):
    """The encoder's mirror with transposed convolutions; ``in_dim`` latents in, ``out_channels`` image out."""

    def __init__(self, cfg: ADVAEConfig, in_dim: int, out_channels: int, seeds: int = 1):
        super().__init__()
        dims, k = list(reversed(cfg.hidden_dims)), seeds
        self.side = cfg.image_size // 2 ** len(dims)
        self.first = k * dims[0]
        self.fc = SeedLinear(in_dim, dims[0] * self.side * self.side, seeds)
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [
                nn.ConvTranspose2d(k * a, k * b, 3, 2, 1, output_padding=1, groups=k),
                nn.BatchNorm2d(k * b),
                nn.ReLU(inplace=True),
            ]
        layers += [
            nn.ConvTranspose2d(k * dims[-1], k * dims[-1], 3, 2, 1, output_padding=1, groups=k),
            nn.BatchNorm2d(k * dims[-1]),
            nn.ReLU(inplace=True),
            nn.Conv2d(k * dims[-1], k * out_channels, 3, padding=1, groups=k),
            nn.Sigmoid(),  # images live in [0, 1]
        ]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(self.fc(z).view(-1, self.first, self.side, self.side))


def reparameterize(mu: torch.Tensor, logvar: torch.Tensor, noise: NoiseStreams | None = None) -> torch.Tensor:
    """z = mu + eps * sigma; eps from the global generator, or from each seed's own stream (``noise``)."""
    eps = torch.randn_like(mu) if noise is None else noise.randn(mu.shape[0], mu.shape[1] // len(noise.generators), mu)
    return mu + eps * torch.exp(0.5 * logvar)


def kld(mu: torch.Tensor, logvar: torch.Tensor, seeds: int = 1) -> torch.Tensor:
    """KL to N(0, I), averaged over the batch: a scalar, or one per seed of a group (K,)."""
    mu, logvar = full_precision(mu), full_precision(logvar)  # sums of 128 terms lose too much in bf16 under autocast
    if seeds == 1:
        return torch.mean(-0.5 * torch.sum(1 + logvar - mu**2 - logvar.exp(), dim=1))
    return torch.mean(-0.5 * torch.sum(seed_view(1 + logvar - mu**2 - logvar.exp(), seeds), dim=2), dim=0)


class RelationAutoencoder(nn.Module, HubMixin):
    """Base of VAE, DVAE and ADVAE. Inputs are float32 (B, 3, 64, 64) crops in [0, 1].

    ``seeds`` > 1 builds a seed group for training (see the module docstring): inputs (B, K*3, H, W), every
    loss one value per seed; ``stack`` builds one from K models, ``split`` gives them back."""

    model_type: str = ""

    def __init__(self, config: ADVAEConfig | None = None, seeds: int = 1, **overrides):
        super().__init__()
        if seeds < 1:
            raise ConfigError(f"seeds must be >= 1, got {seeds}")
        self.seeds = k = seeds
        config = config or ADVAEConfig(model_type=self.model_type, **overrides)
        if self.model_type and config.model_type != self.model_type:
            raise ConfigError(
                f"{type(self).__name__} needs model_type={self.model_type!r}, the config says {config.model_type!r}; "
                f"load it with {config.model_type.upper()}.from_pretrained or advae_hub.load_model"
            )
        self.config = config
        d = config.latent_dim
        self.object_encoder = Encoder(config, k)  # f_o
        self.object_decoder = Decoder(config, d, config.in_channels, k)  # g_o
        self.pair_encoder = Encoder(config, k)  # f_p
        conditioned = config.model_type in ("dvae", "advae")
        self.pair_decoder = Decoder(config, 3 * d if conditioned else d, config.in_channels, k)  # g_p
        if config.model_type == "advae":
            self.adversary = Decoder(config, d, 2 * config.in_channels, k)  # d_psi: e_ij -> (o_i, o_j)
            self.blind = BlindBound(2 * config.in_channels, config.image_size, config.blind_momentum, k)
            if config.identity_weight > 0:
                self.identity_adversary = IdentityAdversary(d, config.identity_clusters, seeds=k)
                self.pseudo_labels = PseudoLabels(d, config.identity_clusters, seeds=k)

    # ---- seed groups ------------------------------------------------------------------------------------
    @classmethod
    def stack(cls, models: list["RelationAutoencoder"]) -> "RelationAutoencoder":
        """The seed group of K single models of one config (their weights, buffers and state side by side)."""
        first = models[0]
        if any(m.seeds != 1 for m in models):
            raise ConfigError("stack takes single models (seeds=1)")
        ref = {k: v for k, v in first.config.to_dict().items() if k != "metrics"}
        for m in models[1:]:
            other = {k: v for k, v in m.config.to_dict().items() if k != "metrics"}
            if other != ref:
                diff = sorted(k for k in ref if ref[k] != other.get(k))
                raise ConfigError(f"a seed group needs one config; the models differ in {diff}")
        group = type(first)(copy.deepcopy(first.config), seeds=len(models))
        group.load_state_dict(stack_state([m.state_dict() for m in models]))
        return group.to(next(first.parameters()).device).train(first.training)

    def split(self) -> list["RelationAutoencoder"]:
        """The K single models of a seed group (CPU copies), in the group's order."""
        models = []
        for state in split_state({k: v.detach().cpu() for k, v in self.state_dict().items()}, self.seeds):
            m = type(self)(copy.deepcopy(self.config))
            m.load_state_dict(state)
            models.append(m.train(self.training))
        return models

    # ---- public inference API -------------------------------------------------------------------------
    @torch.no_grad()
    def embed_objects(self, images: torch.Tensor, sample: bool = False) -> torch.Tensor:
        """e_i for object crops (B, 3, H, W) in [0, 1]; the posterior mean unless ``sample``."""
        mu, logvar = self.object_encoder(check_images(images, self.config, "images"))
        return reparameterize(mu, logvar) if sample else mu

    @torch.no_grad()
    def embed_pairs(self, pair_images: torch.Tensor, sample: bool = False) -> torch.Tensor:
        """e_ij for pair crops (B, 3, H, W) in [0, 1]; the posterior mean unless ``sample``."""
        mu, logvar = self.pair_encoder(check_images(pair_images, self.config, "pair_images"))
        return reparameterize(mu, logvar) if sample else mu

    @torch.no_grad()
    def reconstruct(self, o_i: torch.Tensor, o_j: torch.Tensor, p_ij: torch.Tensor) -> dict[str, torch.Tensor]:
        """Mean reconstructions of the three crops (and the adversary's guess of (o_i, o_j) for ADVAE)."""
        out = self.forward(o_i, o_j, p_ij, sample=False)
        return {k: v for k, v in out.items() if k.startswith("recon") or k == "adv_recon"}

    def transforms(self):
        """Preprocessing the weights expect (saved in config.json): pass it to ``TabletopRelations.pairs`` or
        ``scene_crops``."""
        return self.config.crop

    # ---- training -------------------------------------------------------------------------------------
    def forward(
        self, o_i, o_j, p_ij, sample: bool = True, noise: NoiseStreams | None = None
    ) -> dict[str, torch.Tensor]:
        """``noise``: each seed's own noise stream (a group's trainer); None draws from the global generator."""
        b = o_i.shape[0]
        objs = torch.cat([o_i, o_j])  # one encoder call for both objects keeps BatchNorm statistics shared
        mu_o, lv_o = self.object_encoder(objs)
        z_o = reparameterize(mu_o, lv_o, noise) if sample else mu_o
        mu_p, lv_p = self.pair_encoder(p_ij)
        z_p = reparameterize(mu_p, lv_p, noise) if sample else mu_p
        out = {"mu_o": mu_o, "logvar_o": lv_o, "mu_p": mu_p, "logvar_p": lv_p, "z_p": z_p, "o_i": o_i, "o_j": o_j}
        out["recon_objects"] = self.object_decoder(z_o)
        if self.config.model_type == "vae":
            out["recon_pair"] = self.pair_decoder(z_p)
        else:
            out["recon_pair"] = self.pair_decoder(seed_cat([z_p, z_o[:b], z_o[b:]], self.seeds))
        if self.config.model_type == "advae":
            out["adv_recon"] = self.adversary(mu_p if self.config.adv_input == "mean" else z_p)
            if hasattr(self, "identity_adversary"):
                out["identity_logits"] = self.identity_adversary(mu_p)
        return out

    def vae_loss(self, out, o_i, o_j, p_ij) -> dict[str, torch.Tensor]:
        """L_VAE: reconstruction (MSE, as PyTorch-VAE) plus kld_weight * KL, for objects and pairs (each term one
        value per seed in a group)."""
        objs, k = torch.cat([o_i, o_j]), self.seeds
        rec_o = seed_mse(full_precision(out["recon_objects"]), objs, k)
        rec_p = seed_mse(full_precision(out["recon_pair"]), p_ij, k)
        kl_o, kl_p = kld(out["mu_o"], out["logvar_o"], k), kld(out["mu_p"], out["logvar_p"], k)
        w = self.config.kld_weight
        w_p = w if self.config.pair_kld_weight is None else self.config.pair_kld_weight
        return {
            "rec_objects": rec_o,
            "rec_pair": rec_p,
            "kld": kl_o + kl_p,
            "kld_pair": kl_p,
            "vae": rec_o + rec_p + w * kl_o + w_p * kl_p,
        }

    def invariance_loss(self, out: dict, counterfactual_pairs: torch.Tensor) -> torch.Tensor:
        """The counterfactual invariance term (``ADVAEConfig.invariance_weight``) of a forward pass ``out``: the
        mean squared distance between mu_p and the pair encoder's mean on ``counterfactual_pairs`` (the same pairs
        rendered in other colours), over the variance of mu_p across the batch (one value per seed in a group).
        0 when the codes ignore the colours; about 2 for codes unrelated between the two renders."""
        k = self.seeds
        mu, mu_cf = full_precision(out["mu_p"]), full_precision(self.pair_encoder(counterfactual_pairs)[0])
        spread = seed_view(mu, k).var(dim=0).mean(dim=-1)  # (K,): each seed's code variance over the batch
        dist = seed_view((mu - mu_cf).pow(2), k).mean(dim=(0, 2))
        ratio = dist / spread.clamp_min(1e-8)
        return ratio[0] if k == 1 else ratio

    def adversary_input(self, out: dict) -> torch.Tensor:
        """The pair embedding the adversaries see (mu_p unless ``adv_input='sample'``)."""
        return out["mu_p"] if self.config.adv_input == "mean" else out["z_p"]

    def adversary_loss(self, e_ij: torch.Tensor, o_i, o_j, recon: torch.Tensor | None = None) -> torch.Tensor:
        """L_ADV: how well d_psi regenerates both object crops from e_ij (``recon``: d_psi(e_ij) if computed)."""
        recon = self.adversary(e_ij) if recon is None else recon
        return seed_mse(full_precision(recon), seed_cat([o_i, o_j], self.seeds), self.seeds)

    def identity_terms(self, out: dict, step: int) -> dict[str, torch.Tensor]:
        """The generator's adversarial terms of an ADVAE forward pass ``out`` at generator step ``step``:
        ``penalty`` (added to L_VAE) and the logged parts. The paper's term is -lambda * min(L_ADV, blind)."""
        cfg, b, k = self.config, out["mu_p"].shape[0], self.seeds
        scale = cfg.adversarial_scale(step)
        target = seed_cat([out["o_i"], out["o_j"]], k)
        adv = seed_mse(full_precision(out["adv_recon"]), target, k)
        blind = self.blind.error(target)
        bounded = torch.minimum(adv, blind) if cfg.adv_bound else adv
        terms = {"adv_gen": adv, "blind": blind, "adv_scale": torch.tensor(scale)}
        penalty = -cfg.adv_weight * scale * bounded
        e_j = out["mu_o"][b:].detach()  # e_j: the other object's embedding, a target only
        if cfg.identity_weight > 0:
            labels = self.pseudo_labels.assign(e_j)
            ident = self._per_seed_labelled(
                lambda lg, lb, prior: identity_generator_loss(lg, lb, cfg.identity_loss, prior),
                out["identity_logits"],
                labels,
            )
            penalty = penalty + cfg.identity_weight * scale * ident
            terms.update(identity_gen=ident, pseudo_labels=labels)
        if cfg.independence_weight > 0:
            dep = per_seed(hsic if cfg.independence == "hsic" else cross_correlation, k, out["mu_p"], e_j)
            penalty = penalty + cfg.independence_weight * scale * dep
            terms["dependence"] = dep
        terms["penalty"] = penalty
        return terms

    def adversary_step_loss(
        self, e_ij: torch.Tensor, o_i, o_j, labels: torch.Tensor | None, mu_p: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """What the adversaries minimise on a detached pair embedding: L_ADV, plus the identity classifier's
        cross-entropy against the pseudo-labels when that option is on."""
        losses = {"adv": self.adversary_loss(e_ij, o_i, o_j)}
        if labels is not None and hasattr(self, "identity_adversary"):
            # the identity classifier always reads mu_p, as in the generator step (``e_ij`` may be z_p)
            mu_p = mu_p if mu_p is not None else e_ij
            losses["identity_ce"] = self._per_seed_labelled(
                lambda lg, lb, _: F.cross_entropy(lg, lb), self.identity_adversary(mu_p), labels
            )
        return losses

    def _per_seed_labelled(self, fn, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """``fn(logits, pseudo-labels, their frequencies)`` for each seed: a scalar for one model, (K,) for a group
        (whose logits are (B, K * clusters) and labels (B, K))."""
        k, freqs = self.seeds, self.pseudo_labels.frequencies
        if k == 1:
            return fn(logits, labels, freqs)
        return torch.stack([fn(seed_slice(logits, k, s), labels[:, s], freqs.view(k, -1)[s]) for s in range(k)])

    _ADVERSARY_PREFIXES = ("adversary.", "identity_adversary.")

    def generator_parameters(self):
        return [p for n, p in self.named_parameters() if not n.startswith(self._ADVERSARY_PREFIXES)]

    def adversary_parameters(self):
        return [p for n, p in self.named_parameters() if n.startswith(self._ADVERSARY_PREFIXES)]


class VAE(RelationAutoencoder):
    model_type = "vae"


class DVAE(RelationAutoencoder):
    model_type = "dvae"


class ADVAE(RelationAutoencoder):
    model_type = "advae"


MODEL_CLASSES = {"vae": VAE, "dvae": DVAE, "advae": ADVAE}


@torch.no_grad()
def calibrate_batchnorm(model: RelationAutoencoder, pairs, batches: int = 20, batch_size: int = 64) -> None:
    """A randomly initialised encoder's batch-norm statistics are meaningless: recompute them as cumulative
    averages over training crops (objects and pairs, a ``RelationPairs``), without touching any weight."""
    bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    g = torch.Generator().manual_seed(0)
    perm = torch.randperm(len(pairs), generator=g)
    for b in range(min(batches, len(pairs) // batch_size or 1)):
        model(*pairs.batch(perm[b * batch_size : (b + 1) * batch_size]), sample=False)
    for m in bns:
        m.momentum = 0.1
    model.eval()

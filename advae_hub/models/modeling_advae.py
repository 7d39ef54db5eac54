"""VAE, DVAE and ADVAE (sections 3.3-3.5): an object autoencoder (f_o, g_o) and a pair autoencoder
(f_p, g_p), optionally a pair generator conditioned on the object embeddings, and the adversary d_psi."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import ConfigError
from ._hub import HubMixin
from ._identity import BlindBound, IdentityAdversary, PseudoLabels, cross_correlation, hsic, identity_generator_loss
from ._inputs import check_images
from .configuration_advae import ADVAEConfig


class Encoder(nn.Module):
    """Five Conv2D(k=3, s=2, p=1) + BatchNorm + ReLU blocks, then linear layers to mean and log-variance."""

    def __init__(self, cfg: ADVAEConfig):
        super().__init__()
        layers, c = [], cfg.in_channels
        for h in cfg.hidden_dims:
            layers += [nn.Conv2d(c, h, 3, 2, 1), nn.BatchNorm2d(h), nn.ReLU(inplace=True)]
            c = h
        self.features = nn.Sequential(*layers)
        side = cfg.image_size // 2 ** len(cfg.hidden_dims)
        self.flat = c * side * side
        self.fc_mu = nn.Linear(self.flat, cfg.latent_dim)
        self.fc_logvar = nn.Linear(self.flat, cfg.latent_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.features(x).flatten(1)
        return self.fc_mu(h), self.fc_logvar(h)


class Decoder(nn.Module):
    """The encoder's mirror with transposed convolutions; ``in_dim`` latents in, ``out_channels`` image out."""

    def __init__(self, cfg: ADVAEConfig, in_dim: int, out_channels: int):
        super().__init__()
        dims = list(reversed(cfg.hidden_dims))
        self.side = cfg.image_size // 2 ** len(dims)
        self.first = dims[0]
        self.fc = nn.Linear(in_dim, dims[0] * self.side * self.side)
        layers = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.ConvTranspose2d(a, b, 3, 2, 1, output_padding=1), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
        layers += [
            nn.ConvTranspose2d(dims[-1], dims[-1], 3, 2, 1, output_padding=1),
            nn.BatchNorm2d(dims[-1]),
            nn.ReLU(inplace=True),
            nn.Conv2d(dims[-1], out_channels, 3, padding=1),
            nn.Sigmoid(),  # images live in [0, 1]
        ]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(self.fc(z).view(-1, self.first, self.side, self.side))


def reparameterize(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    return mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)


def kld(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    mu, logvar = mu.float(), logvar.float()  # sums of 128 terms lose too much in bf16 under autocast
    return torch.mean(-0.5 * torch.sum(1 + logvar - mu**2 - logvar.exp(), dim=1))


class RelationAutoencoder(nn.Module, HubMixin):
    """Base of VAE, DVAE and ADVAE. Inputs are float32 (B, 3, 64, 64) crops in [0, 1]."""

    model_type: str = ""

    def __init__(self, config: ADVAEConfig | None = None, **overrides):
        super().__init__()
        config = config or ADVAEConfig(model_type=self.model_type, **overrides)
        if self.model_type and config.model_type != self.model_type:
            raise ConfigError(
                f"{type(self).__name__} needs model_type={self.model_type!r}, the config says {config.model_type!r}; "
                f"load it with {config.model_type.upper()}.from_pretrained or advae_hub.load_model"
            )
        self.config = config
        d = config.latent_dim
        self.object_encoder = Encoder(config)  # f_o
        self.object_decoder = Decoder(config, d, config.in_channels)  # g_o
        self.pair_encoder = Encoder(config)  # f_p
        conditioned = config.model_type in ("dvae", "advae")
        self.pair_decoder = Decoder(config, 3 * d if conditioned else d, config.in_channels)  # g_p
        if config.model_type == "advae":
            self.adversary = Decoder(config, d, 2 * config.in_channels)  # d_psi: e_ij -> (o_i, o_j)
            self.blind = BlindBound(2 * config.in_channels, config.image_size, config.blind_momentum)
            if config.identity_weight > 0:
                self.identity_adversary = IdentityAdversary(d, config.identity_clusters)
                self.pseudo_labels = PseudoLabels(d, config.identity_clusters)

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
    def forward(self, o_i, o_j, p_ij, sample: bool = True) -> dict[str, torch.Tensor]:
        b = o_i.shape[0]
        objs = torch.cat([o_i, o_j])  # one encoder call for both objects keeps BatchNorm statistics shared
        mu_o, lv_o = self.object_encoder(objs)
        z_o = reparameterize(mu_o, lv_o) if sample else mu_o
        mu_p, lv_p = self.pair_encoder(p_ij)
        z_p = reparameterize(mu_p, lv_p) if sample else mu_p
        out = {"mu_o": mu_o, "logvar_o": lv_o, "mu_p": mu_p, "logvar_p": lv_p, "z_p": z_p, "o_i": o_i, "o_j": o_j}
        out["recon_objects"] = self.object_decoder(z_o)
        if self.config.model_type == "vae":
            out["recon_pair"] = self.pair_decoder(z_p)
        else:
            out["recon_pair"] = self.pair_decoder(torch.cat([z_p, z_o[:b], z_o[b:]], dim=1))
        if self.config.model_type == "advae":
            out["adv_recon"] = self.adversary(mu_p if self.config.adv_input == "mean" else z_p)
            if hasattr(self, "identity_adversary"):
                out["identity_logits"] = self.identity_adversary(mu_p)
        return out

    def vae_loss(self, out, o_i, o_j, p_ij) -> dict[str, torch.Tensor]:
        """L_VAE: reconstruction (MSE, as PyTorch-VAE) plus kld_weight * KL, for objects and pairs."""
        objs = torch.cat([o_i, o_j])
        rec_o = F.mse_loss(out["recon_objects"].float(), objs)
        rec_p = F.mse_loss(out["recon_pair"].float(), p_ij)
        kl_o, kl_p = kld(out["mu_o"], out["logvar_o"]), kld(out["mu_p"], out["logvar_p"])
        w = self.config.kld_weight
        w_p = w if self.config.pair_kld_weight is None else self.config.pair_kld_weight
        return {"rec_objects": rec_o, "rec_pair": rec_p, "kld": kl_o + kl_p, "kld_pair": kl_p,
                "vae": rec_o + rec_p + w * kl_o + w_p * kl_p}

    def adversary_input(self, out: dict) -> torch.Tensor:
        """The pair embedding the adversaries see (mu_p unless ``adv_input='sample'``)."""
        return out["mu_p"] if self.config.adv_input == "mean" else out["z_p"]

    def adversary_loss(self, e_ij: torch.Tensor, o_i, o_j, recon: torch.Tensor | None = None) -> torch.Tensor:
        """L_ADV: how well d_psi regenerates both object crops from e_ij (``recon``: d_psi(e_ij) if computed)."""
        recon = self.adversary(e_ij) if recon is None else recon
        return F.mse_loss(recon.float(), torch.cat([o_i, o_j], dim=1))

    def identity_terms(self, out: dict, step: int) -> dict[str, torch.Tensor]:
        """The generator's adversarial terms of an ADVAE forward pass ``out`` at generator step ``step``:
        ``penalty`` (added to L_VAE) and the logged parts. The paper's term is -lambda * min(L_ADV, blind)."""
        cfg, b = self.config, out["mu_p"].shape[0]
        scale = cfg.adversarial_scale(step)
        target = torch.cat([out["o_i"], out["o_j"]], dim=1)
        adv = F.mse_loss(out["adv_recon"].float(), target)
        blind = self.blind.error(target)
        bounded = torch.minimum(adv, blind) if cfg.adv_bound else adv
        terms = {"adv_gen": adv, "blind": blind, "adv_scale": torch.tensor(scale)}
        penalty = -cfg.adv_weight * scale * bounded
        e_j = out["mu_o"][b:].detach()  # e_j: the other object's embedding, a target only
        if cfg.identity_weight > 0:
            labels = self.pseudo_labels.assign(e_j)
            ident = identity_generator_loss(out["identity_logits"], labels, cfg.identity_loss, self.pseudo_labels.frequencies)
            penalty = penalty + cfg.identity_weight * scale * ident
            terms.update(identity_gen=ident, pseudo_labels=labels)
        if cfg.independence_weight > 0:
            dep = (hsic if cfg.independence == "hsic" else cross_correlation)(out["mu_p"], e_j)
            penalty = penalty + cfg.independence_weight * scale * dep
            terms["dependence"] = dep
        terms["penalty"] = penalty
        return terms

    def adversary_step_loss(self, e_ij: torch.Tensor, o_i, o_j, labels: torch.Tensor | None,
                            mu_p: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """What the adversaries minimise on a detached pair embedding: L_ADV, plus the identity classifier's
        cross-entropy against the pseudo-labels when that option is on."""
        losses = {"adv": self.adversary_loss(e_ij, o_i, o_j)}
        if labels is not None and hasattr(self, "identity_adversary"):
            # the identity classifier always reads mu_p, as in the generator step (``e_ij`` may be z_p)
            mu_p = mu_p if mu_p is not None else e_ij
            losses["identity_ce"] = F.cross_entropy(self.identity_adversary(mu_p), labels)
        return losses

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

"""Mechanisms that push object identity out of the pair embedding mu_p (ADVAE's options beyond the paper).

- ``BlindBound``: the information-free error that bounds the adversarial term: the MSE of a running mean of
  the object images seen *before* the batch (out of sample; an in-sample or leave-one-out batch mean is not an
  information-free error, see the identity issue).
- ``PseudoLabels``: online k-means over the object embeddings e_j; the cluster of e_j is an unsupervised
  stand-in for the object's identity (no labels are used anywhere).
- ``IdentityAdversary``: an MLP on the standardised mu_p that predicts those pseudo-labels.
- ``hsic`` / ``cross_correlation``: non-adversarial dependence penalties between mu_p and e_j.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..utils.amp import full_precision
from ._seeds import SeedLinear, seed_mse, seed_slice


class BlindBound(nn.Module):
    """Running mean of the adversary's target images; its MSE on a new batch is the blind error (one per seed of
    a group: ``seeds`` x ``channels`` target channels)."""

    def __init__(self, channels: int, size: int, momentum: float, seeds: int = 1):
        super().__init__()
        self.momentum, self.seeds = momentum, seeds
        self.register_buffer("mean_image", torch.zeros(seeds * channels, size, size))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Models saved before the bound existed have no such buffers: start it empty, as a new run would.
        for name in ("mean_image", "count"):
            state_dict.setdefault(prefix + name, getattr(self, name).detach().clone())
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def error(self, target: torch.Tensor) -> torch.Tensor:
        """Blind MSE on ``target`` (B, C, H, W) using only earlier batches; the batch's own mean on the first."""
        guess = self.mean_image if self.count > 0 else full_precision(target).mean(0)
        return seed_mse(guess.expand_as(target), full_precision(target), self.seeds)

    @torch.no_grad()
    def update(self, target: torch.Tensor) -> None:
        m = 0.0 if self.count == 0 else min(self.momentum, 1.0 - 1.0 / float(self.count + 1))
        self.mean_image.mul_(m).add_(full_precision(target).mean(0), alpha=1.0 - m)
        self.count += 1


class PseudoLabels(nn.Module):
    """K prototypes of the object embeddings, updated by exponential-moving-average k-means (``seeds`` sets of
    them, one per seed of a group: rows ``s * k .. (s + 1) * k - 1`` are seed s's)."""

    def __init__(self, dim: int, k: int, momentum: float = 0.95, seeds: int = 1):
        super().__init__()
        self.k, self.momentum, self.seeds = k, momentum, seeds
        self.register_buffer("prototypes", torch.zeros(seeds * k, dim))
        self.register_buffer("frequencies", torch.full((seeds * k,), 1.0 / k))
        self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        state_dict.setdefault(
            prefix + "frequencies", self.frequencies.detach().clone()
        )  # added after the first release
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @staticmethod
    def _standardise(e: torch.Tensor) -> torch.Tensor:
        return (e - e.mean(0)) / e.std(0).clamp_min(1e-6)

    def _per_seed(self, e: torch.Tensor):
        """(seed's standardised embeddings, its prototypes, its frequencies) for each seed; views of the buffers."""
        for s in range(self.seeds):
            rows = slice(s * self.k, (s + 1) * self.k)
            yield (
                self._standardise(full_precision(seed_slice(e, self.seeds, s))),
                self.prototypes[rows],
                self.frequencies[rows],
            )

    @torch.no_grad()
    def assign(self, e: torch.Tensor) -> torch.Tensor:
        """Cluster index of each row of ``e`` (B, d), or (B, seeds) for a group's (B, seeds * d); the first call
        seeds the prototypes (k-means++ style)."""
        if not bool(self.initialised):
            for x, protos, _ in self._per_seed(e):
                self._seed(x, protos)
            self.initialised.fill_(True)
        labels = [torch.cdist(x, protos).argmin(1) for x, protos, _ in self._per_seed(e)]
        return labels[0] if self.seeds == 1 else torch.stack(labels, dim=1)

    @torch.no_grad()
    def update(self, e: torch.Tensor, labels: torch.Tensor) -> None:
        for s, (x, protos, freqs) in enumerate(self._per_seed(e)):
            lab = labels if self.seeds == 1 else labels[:, s]
            for c in lab.unique():
                protos[c].mul_(self.momentum).add_(x[lab == c].mean(0), alpha=1 - self.momentum)
            counts = torch.bincount(lab, minlength=self.k).float()
            freqs.mul_(self.momentum).add_(counts / counts.sum(), alpha=1 - self.momentum)

    def _seed(self, x: torch.Tensor, protos: torch.Tensor) -> None:
        # Farthest-point seeding: deterministic given the batch, spreads prototypes over distinct objects.
        chosen = [0]
        d = torch.cdist(x, x[:1]).squeeze(1)
        for _ in range(1, self.k):
            nxt = int(d.argmax())
            chosen.append(nxt)
            d = torch.minimum(d, torch.cdist(x, x[nxt : nxt + 1]).squeeze(1))
        protos.copy_(x[chosen])


class IdentityAdversary(nn.Module):
    """Standardised mu_p (batch statistics, no affine) -> logits over the pseudo-label clusters. Standardising
    keeps the encoder from hiding identity in a small-scale direction that the probes would rescale anyway."""

    def __init__(self, dim: int, k: int, hidden: int = 256, seeds: int = 1):
        super().__init__()
        self.norm = nn.BatchNorm1d(seeds * dim, affine=False)
        self.net = nn.Sequential(
            SeedLinear(dim, hidden, seeds),
            nn.ReLU(),
            SeedLinear(hidden, hidden, seeds),
            nn.ReLU(),
            SeedLinear(hidden, k, seeds),
        )

    def forward(self, mu_p: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(full_precision(mu_p)))


def identity_generator_loss(logits: torch.Tensor, labels: torch.Tensor, kind: str, prior: torch.Tensor) -> torch.Tensor:
    """What the encoder minimises against the identity adversary. ``prior``: the pseudo-labels' frequencies."""
    logp = F.log_softmax(full_precision(logits), dim=1)
    if kind == "confusion":
        # Cross-entropy to the label prior: minimal when the classifier can do no better than the prior, i.e.
        # when mu_p says nothing about the cluster. (A uniform target would be dominated by rare clusters that
        # the classifier rightly gives near-zero probability whatever mu_p is.)
        return -(prior.to(logp) * logp).sum(1).mean()
    ce = F.nll_loss(logp, labels)
    return -torch.clamp(ce, max=math.log(logits.shape[1]))  # reversal: ascend the classifier's loss, up to chance


def _gaussian_gram(x: torch.Tensor) -> torch.Tensor:
    d2 = torch.cdist(x, x).pow(2)
    off = d2[~torch.eye(len(x), dtype=torch.bool, device=x.device)]
    bandwidth = off.median().detach().clamp_min(1e-6)  # median heuristic: invariant to the features' scale
    return torch.exp(-d2 / bandwidth)


def hsic(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Normalised HSIC (kernel CKA) between rows of ``x`` and ``y``, in [0, 1]; 0 when independent."""
    n = x.shape[0]
    h = torch.eye(n, device=x.device) - 1.0 / n
    k, l_ = h @ _gaussian_gram(full_precision(x)) @ h, h @ _gaussian_gram(full_precision(y)) @ h
    return (k * l_).sum() / ((k * k).sum().sqrt() * (l_ * l_).sum().sqrt()).clamp_min(1e-12)


def cross_correlation(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean squared cross-correlation between the standardised columns of ``x`` and ``y``."""
    x, y = full_precision(x), full_precision(y)
    xs = (x - x.mean(0)) / x.std(0).clamp_min(1e-6)
    ys = (y - y.mean(0)) / y.std(0).clamp_min(1e-6)
    return ((xs.T @ ys) / (x.shape[0] - 1)).pow(2).mean()

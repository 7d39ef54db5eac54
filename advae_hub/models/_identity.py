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


class BlindBound(nn.Module):
    """Running mean of the adversary's target images; its MSE on a new batch is the blind error."""

    def __init__(self, channels: int, size: int, momentum: float):
        super().__init__()
        self.momentum = momentum
        self.register_buffer("mean_image", torch.zeros(channels, size, size))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Models saved before the bound existed have no such buffers: start it empty, as a new run would.
        for name in ("mean_image", "count"):
            state_dict.setdefault(prefix + name, getattr(self, name).detach().clone())
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def error(self, target: torch.Tensor) -> torch.Tensor:
        """Blind MSE on ``target`` (B, C, H, W) using only earlier batches; the batch's own mean on the first."""
        guess = self.mean_image if self.count > 0 else target.float().mean(0)
        return F.mse_loss(guess.expand_as(target), target.float())

    @torch.no_grad()
    def update(self, target: torch.Tensor) -> None:
        m = 0.0 if self.count == 0 else min(self.momentum, 1.0 - 1.0 / float(self.count + 1))
        self.mean_image.mul_(m).add_(target.float().mean(0), alpha=1.0 - m)
        self.count += 1


class PseudoLabels(nn.Module):
    """K prototypes of the object embeddings, updated by exponential-moving-average k-means."""

    def __init__(self, dim: int, k: int, momentum: float = 0.95):
        super().__init__()
        self.k, self.momentum = k, momentum
        self.register_buffer("prototypes", torch.zeros(k, dim))
        self.register_buffer("frequencies", torch.full((k,), 1.0 / k))
        self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        state_dict.setdefault(prefix + "frequencies", self.frequencies.detach().clone())  # added after the first release
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @staticmethod
    def _standardise(e: torch.Tensor) -> torch.Tensor:
        return (e - e.mean(0)) / e.std(0).clamp_min(1e-6)

    @torch.no_grad()
    def assign(self, e: torch.Tensor) -> torch.Tensor:
        """Cluster index of each row of ``e`` (B, d); the first call seeds the prototypes (k-means++ style)."""
        x = self._standardise(e.float())
        if not bool(self.initialised):
            self._seed(x)
        return torch.cdist(x, self.prototypes).argmin(1)

    @torch.no_grad()
    def update(self, e: torch.Tensor, labels: torch.Tensor) -> None:
        x = self._standardise(e.float())
        for c in labels.unique():
            self.prototypes[c].mul_(self.momentum).add_(x[labels == c].mean(0), alpha=1 - self.momentum)
        counts = torch.bincount(labels, minlength=self.k).float()
        self.frequencies.mul_(self.momentum).add_(counts / counts.sum(), alpha=1 - self.momentum)

    def _seed(self, x: torch.Tensor) -> None:
        # Farthest-point seeding: deterministic given the batch, spreads prototypes over distinct objects.
        chosen = [0]
        d = torch.cdist(x, x[:1]).squeeze(1)
        for _ in range(1, self.k):
            nxt = int(d.argmax())
            chosen.append(nxt)
            d = torch.minimum(d, torch.cdist(x, x[nxt : nxt + 1]).squeeze(1))
        self.prototypes.copy_(x[chosen])
        self.initialised.fill_(True)


class IdentityAdversary(nn.Module):
    """Standardised mu_p (batch statistics, no affine) -> logits over the pseudo-label clusters. Standardising
    keeps the encoder from hiding identity in a small-scale direction that the probes would rescale anyway."""

    def __init__(self, dim: int, k: int, hidden: int = 256):
        super().__init__()
        self.norm = nn.BatchNorm1d(dim, affine=False)
        self.net = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, k))

    def forward(self, mu_p: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(mu_p.float()))


def identity_generator_loss(logits: torch.Tensor, labels: torch.Tensor, kind: str, prior: torch.Tensor) -> torch.Tensor:
    """What the encoder minimises against the identity adversary. ``prior``: the pseudo-labels' frequencies."""
    logp = F.log_softmax(logits.float(), dim=1)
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
    k, l_ = h @ _gaussian_gram(x.float()) @ h, h @ _gaussian_gram(y.float()) @ h
    return (k * l_).sum() / ((k * k).sum().sqrt() * (l_ * l_).sum().sqrt()).clamp_min(1e-12)


def cross_correlation(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Mean squared cross-correlation between the standardised columns of ``x`` and ``y``."""
    xs = (x.float() - x.float().mean(0)) / x.float().std(0).clamp_min(1e-6)
    ys = (y.float() - y.float().mean(0)) / y.float().std(0).clamp_min(1e-6)
    return ((xs.T @ ys) / (x.shape[0] - 1)).pow(2).mean()

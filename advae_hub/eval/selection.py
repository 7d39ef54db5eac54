"""Relation selection (section 4.3): a head maps each object's feature to an energy; a scene's energies are the
logits of a cross-entropy against the object that satisfies the target relation. The head sees objects one at
a time, so it works for any number of objects per scene.

``FrozenSelector`` scores precomputed features; ``FineTunedSelector`` runs a copy of a pair encoder on the pair
crops and trains both. ``fit_selector`` trains either with Adam and keeps the state of the best validation
epoch.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class RelationSelectionHead(nn.Module):
    """feature (..., d) -> energy (...). Inputs are standardized with statistics of the training features."""

    def __init__(self, in_dim: int, hidden: int = 128, mean: torch.Tensor | None = None, std: torch.Tensor | None = None):
        super().__init__()
        self.register_buffer("mean", mean if mean is not None else torch.zeros(in_dim))
        self.register_buffer("std", std if std is not None else torch.ones(in_dim))
        self.mlp = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.mlp((feats - self.mean) / self.std).squeeze(-1)


class FrozenSelector(nn.Module):
    def __init__(self, head: RelationSelectionHead):
        super().__init__()
        self.head = head

    def forward(self, feats: torch.Tensor) -> torch.Tensor:  # (scenes, objects, d) -> (scenes, objects)
        return self.head(feats)


class FineTunedSelector(nn.Module):
    """A pair encoder (its posterior mean is the feature) followed by the head; both are trained."""

    def __init__(self, encoder: nn.Module, head: RelationSelectionHead):
        super().__init__()
        self.encoder, self.head = encoder, head

    def forward(self, pair_images: torch.Tensor) -> torch.Tensor:  # (scenes, objects, 3, H, W)
        s, n = pair_images.shape[:2]
        mu, _ = self.encoder(pair_images.flatten(0, 1))
        return self.head(mu.view(s, n, -1))


@dataclass(frozen=True)
class FitConfig:
    """Attributes:
    epochs: passes over the training scenes.
    batch_scenes: scenes per step.
    lr: head learning rate.
    encoder_lr: learning rate of a fine-tuned encoder.
    weight_decay: Adam weight decay of the head.
    """

    epochs: int = 60
    batch_scenes: int = 32
    lr: float = 1e-3
    encoder_lr: float = 1e-4
    weight_decay: float = 1e-4


def selection_accuracy(model: nn.Module, inputs: Callable[[np.ndarray], torch.Tensor], targets: np.ndarray, scenes: np.ndarray, batch: int = 64) -> float:
    model.eval()
    hits = 0
    with torch.no_grad():
        for s in range(0, len(scenes), batch):
            rows = scenes[s : s + batch]
            hits += int((model(inputs(rows)).argmax(1).numpy() == targets[rows]).sum())
    return hits / max(len(scenes), 1)


def fit_selector(
    model: nn.Module,
    inputs: Callable[[np.ndarray], torch.Tensor],
    targets: np.ndarray,
    train: np.ndarray,
    val: np.ndarray,
    cfg: FitConfig,
    seed: int,
) -> tuple[nn.Module, dict]:
    """Train ``model`` to pick ``targets[scene]`` among each scene's objects; return the best-validation copy."""
    from .._amp import autocast, autocast_dtype

    g = torch.Generator().manual_seed(seed)
    # Fine-tuning runs the encoder: bf16 autocast where the CPU has bf16 kernels (about 1.7x faster).
    amp = autocast_dtype("bf16", torch.device("cpu")) if isinstance(model, FineTunedSelector) else None
    groups = [{"params": model.head.parameters(), "lr": cfg.lr, "weight_decay": cfg.weight_decay}]
    if isinstance(model, FineTunedSelector):
        groups.append({"params": model.encoder.parameters(), "lr": cfg.encoder_lr})
    opt = torch.optim.Adam(groups)
    tgt = torch.as_tensor(targets)
    best, best_state, curve = -1.0, None, []
    for _ in range(cfg.epochs):
        model.train()
        perm = train[torch.randperm(len(train), generator=g).numpy()]
        for s in range(0, len(perm), cfg.batch_scenes):
            rows = perm[s : s + cfg.batch_scenes]
            with autocast("cpu", amp):
                energies = model(inputs(rows))
            loss = F.cross_entropy(energies.float(), tgt[rows])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        acc = selection_accuracy(model, inputs, targets, val)
        curve.append(acc)
        if acc > best:
            best, best_state = acc, copy.deepcopy(model.state_dict())
    model.load_state_dict(best_state)
    return model.eval(), {"val_accuracy": best, "val_curve": curve}


def frozen_selector(feats: np.ndarray, train: np.ndarray, seed: int, hidden: int = 128) -> FrozenSelector:
    """A head standardized on the training scenes' features (``feats``: scenes x objects x d)."""
    torch.manual_seed(seed)
    x = torch.as_tensor(feats[train]).flatten(0, 1)
    return FrozenSelector(RelationSelectionHead(x.shape[1], hidden, x.mean(0), x.std(0).clamp_min(1e-6)))


def finetuned_selector(encoder: nn.Module, latent_dim: int, seed: int, hidden: int = 128) -> FineTunedSelector:
    """A trainable copy of ``encoder``; the head starts unstandardized (the encoder's features move)."""
    torch.manual_seed(seed)
    return FineTunedSelector(copy.deepcopy(encoder).float(), RelationSelectionHead(latent_dim, hidden))

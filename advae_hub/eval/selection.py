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

from ..errors import ConfigError
from ..models.heads import RelationSelectionHead
from ..utils.amp import autocast, autocast_dtype, check_precision
from ._stacked import StackedMLP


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
    precision: matrix products of the frozen heads (``fit_frozen_heads``) and of a fine-tuned encoder with its
        head (``fit_selector``): ``auto`` (bf16 where the CPU computes it natively, else fp32), ``bf16``
        (autocast; fp32 weights, loss and optimiser) or ``fp32``. On validation scenes bf16 heads scored within the head seeds' own noise of fp32
        ones (README, "Evaluation speed").
    """

    epochs: int = 60
    batch_scenes: int = 32
    lr: float = 1e-3
    encoder_lr: float = 1e-4
    weight_decay: float = 1e-4
    precision: str = "auto"

    def __post_init__(self):
        if self.epochs < 1 or self.batch_scenes < 1:
            raise ConfigError(f"epochs and batch_scenes must be >= 1, got {self.epochs} and {self.batch_scenes}")
        if not (self.lr > 0 and self.encoder_lr > 0 and self.weight_decay >= 0):
            raise ConfigError("lr and encoder_lr must be > 0 and weight_decay >= 0")
        check_precision(self.precision)


@dataclass(frozen=True)
class FinetuneFitConfig(FitConfig):
    """FitConfig with the defaults for fine-tuning an encoder with its head. A class of its own, not a
    ``default_factory`` with other values: draccus builds a nested config that is given on the command line
    (``--finetune_fit.lr=...``) from its class's defaults, not from the factory's."""

    epochs: int = 3
    batch_scenes: int = 16


def selection_accuracy(
    model: nn.Module,
    inputs: Callable[[np.ndarray], torch.Tensor],
    targets: np.ndarray,
    scenes: np.ndarray,
    batch: int = 64,
) -> float:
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
    g = torch.Generator().manual_seed(seed)
    # Fine-tuning runs the encoder: bf16 autocast (``cfg.precision``) where the CPU computes bf16 natively (about
    # 1.7x faster); a frozen head alone stays in fp32 here (``fit_frozen_heads`` is the batched path).
    amp = autocast_dtype(cfg.precision, torch.device("cpu")) if isinstance(model, FineTunedSelector) else None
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


class BatchedHeads(nn.Module):
    """``H`` independent ``RelationSelectionHead`` MLPs evaluated as one batched computation (stacked weights,
    ``torch.baddbmm``): the frozen heads of every condition and head seed of an encoder train together.
    Adam is element-wise, so each head follows the same trajectory it would follow alone."""

    def __init__(self, heads: list[RelationSelectionHead]):
        super().__init__()
        self.mlp = StackedMLP([[m for m in h.mlp if isinstance(m, nn.Linear)] for h in heads])
        self.register_buffer("mean", torch.stack([h.mean for h in heads])[:, None])
        self.register_buffer("std", torch.stack([h.std for h in heads])[:, None])

    def forward(self, feats: torch.Tensor) -> torch.Tensor:  # (H, scenes, objects, d) -> (H, scenes, objects)
        h_, s, n, d = feats.shape
        return self.mlp((feats.reshape(h_, s * n, d) - self.mean) / self.std).view(h_, s, n)


def fit_frozen_heads(
    feats: np.ndarray,
    targets: np.ndarray,
    splits: list,
    seeds: list[int],
    cfg: FitConfig = FitConfig(),
    hidden: int = 128,
    feature_index: list[int] | None = None,
) -> dict[str, np.ndarray]:
    """Train one frozen relation-selection head per (split, seed) pair, all at once, on per-scene features
    ``feats`` (scenes x objects x d), each head standardised on its own training scenes, shuffled by its own
    seed and kept at its best validation epoch. Returns ``val`` and ``test`` accuracies, shape (H,).

    With ``feature_index``, ``feats`` holds several feature sets (F x scenes x objects x d, e.g. one per
    encoder) and head h reads ``feats[feature_index[h]]``: the heads of many encoders train as one batched
    computation, each as it would alone (Adam is element-wise and every head has its own permutation)."""
    if len(splits) != len(seeds):
        raise ValueError("fit_frozen_heads needs one seed per split")
    amp = autocast_dtype(cfg.precision, torch.device("cpu"))
    x = torch.as_tensor(feats, dtype=torch.float32)
    if feature_index is None:
        x, feature_index = x[None], [0] * len(splits)
    if len(feature_index) != len(splits):
        raise ValueError("fit_frozen_heads needs one feature_index entry per split")
    fi = torch.as_tensor(feature_index)[:, None]  # (H, 1): each head's feature set
    tgt = torch.as_tensor(targets)
    heads = [
        frozen_selector(x[f].numpy(), sp.train, seed, hidden).head for sp, seed, f in zip(splits, seeds, feature_index)
    ]
    model = BatchedHeads(heads)
    opt = torch.optim.Adam(
        model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True
    )  # same steps, fewer passes
    gens = [torch.Generator().manual_seed(seed) for seed in seeds]
    n_heads, bs = len(splits), cfg.batch_scenes
    steps = max(-(-len(sp.train) // bs) for sp in splits)

    def accuracy(rows: list[np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            out = np.zeros(n_heads)
            width = max(len(r) for r in rows)
            idx = torch.stack([torch.as_tensor(np.resize(r, width)) for r in rows])  # pad by repetition
            with autocast("cpu", amp):
                pred = model(x[fi, idx]).argmax(-1)
            for h, r in enumerate(rows):
                out[h] = float((pred[h, : len(r)] == tgt[torch.as_tensor(r)]).float().mean())
            return out

    best = np.full(n_heads, -1.0)
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    for _ in range(cfg.epochs):
        # Each head walks its own permutation; heads with fewer training scenes wrap around within an epoch.
        perms = [
            sp.train[np.resize(torch.randperm(len(sp.train), generator=g).numpy(), steps * bs)]
            for sp, g in zip(splits, gens)
        ]
        for s in range(steps):
            idx = torch.stack([torch.as_tensor(p[s * bs : (s + 1) * bs]) for p in perms])  # (H, bs)
            with autocast("cpu", amp):
                energies = model(x[fi, idx])
            loss = F.cross_entropy(energies.float().flatten(0, 1), tgt[idx].flatten(), reduction="sum") / bs
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        val = accuracy([sp.val for sp in splits])
        better = val > best
        if better.any():
            best[better] = val[better]
            for k, v in model.state_dict().items():
                best_state[k][torch.as_tensor(better)] = v.detach()[torch.as_tensor(better)]
    model.load_state_dict(best_state)
    return {"val": best, "test": accuracy([sp.test for sp in splits])}

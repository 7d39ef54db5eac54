"""The relation-selection head: scores each (pair embedding, instruction) feature; the softmax over a
scene's objects picks the instructed one. Used by the evaluation (Table 2) and by the ``advae_act`` policy."""

from __future__ import annotations

import torch
from torch import nn


class RelationSelectionHead(nn.Module):
    """feature (..., d) -> energy (...). Inputs are standardized with statistics of the training features."""

    def __init__(
        self, in_dim: int, hidden: int = 128, mean: torch.Tensor | None = None, std: torch.Tensor | None = None
    ):
        super().__init__()
        self.register_buffer("mean", mean if mean is not None else torch.zeros(in_dim))
        self.register_buffer("std", std if std is not None else torch.ones(in_dim))
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1)
        )

    @torch.no_grad()
    def standardize_on(self, features: torch.Tensor) -> None:
        """Standardise the first ``features.shape[1]`` inputs with the mean and standard deviation of ``features``
        (rows, d); inputs after them (an instruction's one-hot) stay as they are."""
        d = features.shape[1]
        self.mean[:d], self.std[:d] = features.mean(0), features.std(0).clamp_min(1e-6)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.mlp((feats - self.mean) / self.std).squeeze(-1)

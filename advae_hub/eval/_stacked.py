"""E independent MLPs as one batched computation: the frozen selection heads, the MLP identity attacker and the
fresh adversary of many encoders train together this way."""

from __future__ import annotations

import torch
from torch import nn


class StackedMLP(nn.Module):
    """E independent MLPs (ReLU between layers, none after the last) with stacked weights, evaluated with
    ``torch.baddbmm``. Built from E lists of ``nn.Linear`` layers, each problem starts where its own MLP starts;
    Adam is element-wise, so each also follows the trajectory it would follow alone."""

    def __init__(self, layers: list[list[nn.Linear]]):
        super().__init__()
        depth = len(layers[0])
        self.weights = nn.ParameterList(
            [nn.Parameter(torch.stack([n[i].weight.detach().T for n in layers])) for i in range(depth)]
        )
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.stack([n[i].bias.detach()[None] for n in layers])) for i in range(depth)]
        )

    @classmethod
    def seeded(cls, sizes: list[int], seeds: list[int]) -> "StackedMLP":
        """Problem e initialised as ``nn.Linear`` layers built right after ``torch.manual_seed(seeds[e])``."""
        layers = []
        with torch.random.fork_rng():
            for s in seeds:
                torch.manual_seed(s)
                layers.append([nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:])])
        return cls(layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (E, B, D) -> (E, B, out)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

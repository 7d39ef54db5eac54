"""K training seeds of one model as one batched computation (a *seed group*).

Layout: the K seeds sit side by side along the channel / feature dimension, batch first. Seed k of an image
batch (B, K*C, H, W) is channels ``k*C .. (k+1)*C - 1``, of a feature batch (B, K*D) columns ``k*D ..``. So
convolutions are grouped (groups = K), ``BatchNorm`` over K*C channels keeps per-seed statistics, and every
parameter and buffer of a group is its K seeds' tensors concatenated along dim 0: splitting a group's state
dict into its seeds is a ``chunk`` of each tensor (``split_state``), building one is a ``cat`` (``stack_state``).
K = 1 is the ordinary model, with the same tensors, names and arithmetic.

Adam is element-wise and the seeds' losses are summed, so each seed's parameters follow the trajectory they
follow alone (up to float summation order); ``advae_hub.train.trainer.train_group`` trains groups.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class SeedLinear(nn.Linear):
    """K independent ``nn.Linear(in_features, out_features)`` on a (..., K*in) input, weight (K*out, in)."""

    def __init__(self, in_features: int, out_features: int, seeds: int = 1):
        super().__init__(in_features, out_features * seeds)
        self.seeds, self.per_seed = seeds, out_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = self.seeds
        if k == 1:
            return F.linear(x, self.weight, self.bias)
        lead = x.shape[:-1]
        xs = x.reshape(-1, k, self.in_features).transpose(0, 1)  # (K, N, in)
        w = self.weight.view(k, self.per_seed, self.in_features).transpose(1, 2)
        y = torch.baddbmm(self.bias.view(k, 1, self.per_seed), xs, w)  # autocast casts baddbmm as it does linear
        return y.transpose(0, 1).reshape(*lead, k * self.per_seed)


def seed_cat(tensors: list[torch.Tensor], seeds: int) -> torch.Tensor:
    """Concatenate along dim 1 within each seed: for seed k, its part of every tensor in turn (K = 1: ``torch.cat``)."""
    if seeds == 1:
        return torch.cat(tensors, dim=1)
    b = tensors[0].shape[0]
    parts = [t.reshape(b, seeds, t.shape[1] // seeds, *t.shape[2:]) for t in tensors]
    out = torch.cat(parts, dim=2)
    return out.reshape(b, -1, *out.shape[3:])


def seed_view(t: torch.Tensor, seeds: int) -> torch.Tensor:
    """(B, K*D, ...) -> (B, K, D*...): one row per sample and seed."""
    return t.reshape(t.shape[0], seeds, -1)


def seed_slice(t: torch.Tensor, seeds: int, k: int) -> torch.Tensor:
    """Seed k's part (B, D, ...) of a grouped tensor (B, K*D, ...)."""
    d = t.shape[1] // seeds
    return t[:, k * d : (k + 1) * d]


def seed_mse(a: torch.Tensor, b: torch.Tensor, seeds: int) -> torch.Tensor:
    """Each seed's mean squared error of grouped tensors: a scalar for K = 1, else (K,)."""
    if seeds == 1:
        return F.mse_loss(a, b)
    return seed_view((a - b).pow(2), seeds).mean(dim=(0, 2))


def per_seed(fn, seeds: int, *grouped: torch.Tensor, **kwargs) -> torch.Tensor:
    """``fn`` applied to each seed's slice of the grouped tensors; a scalar for K = 1, else the (K,) stack."""
    if seeds == 1:
        return fn(*grouped, **kwargs)
    return torch.stack([fn(*(seed_slice(t, seeds, k) for t in grouped), **kwargs) for k in range(seeds)])


def group_batches(batches: list[tuple[torch.Tensor, ...]]) -> list[torch.Tensor]:
    """K per-seed batches (each a tuple of (B, C, ...) tensors) -> the group's tensors (B, K*C, ...)."""
    return [torch.cat(parts, dim=1) for parts in zip(*batches)]


def split_state(state: dict[str, torch.Tensor], seeds: int) -> list[dict[str, torch.Tensor]]:
    """A group's state dict -> its K seeds' state dicts (scalars, e.g. step counters, are shared)."""
    out = [{} for _ in range(seeds)]
    for name, t in state.items():
        parts = t.chunk(seeds, dim=0) if t.dim() else [t] * seeds
        if len(parts) != seeds or any(p.shape[0] * seeds != t.shape[0] for p in parts if t.dim()):
            raise ValueError(f"{name} of shape {tuple(t.shape)} does not split into {seeds} seeds")
        for k, p in enumerate(parts):
            out[k][name] = p.clone()
    return out


def stack_state(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """K seeds' state dicts (same names and shapes) -> the group's (scalars must agree, e.g. a fresh step count)."""
    group = {}
    for name in states[0]:
        ts = [s[name] for s in states]
        if ts[0].dim():
            group[name] = torch.cat(ts, dim=0)
        else:
            if any(not torch.equal(t, ts[0]) for t in ts):
                raise ValueError(f"{name} differs between the seeds ({[t.item() for t in ts]}): it must be shared")
            group[name] = ts[0].clone()
    return group


class NoiseStreams:
    """One ``torch.Generator`` per seed for the sampling noise (a checkpointable ``stateful`` object). A seed
    trained alone draws its noise from the global generator seeded with its noise seed; these give each seed of
    a group the same stream."""

    def __init__(self, noise_seeds: list[int], device: torch.device | str = "cpu"):
        self.generators = [torch.Generator(device=device).manual_seed(s) for s in noise_seeds]

    def randn(self, rows: int, dim: int, like: torch.Tensor) -> torch.Tensor:
        """(rows, K*dim) standard normal noise: seed k's columns from its own generator."""
        return torch.cat(
            [torch.randn(rows, dim, generator=g, device=like.device, dtype=like.dtype) for g in self.generators], dim=1
        )

    def state_dict(self) -> dict:
        return {"states": [g.get_state() for g in self.generators]}

    def load_state_dict(self, state: dict) -> None:
        if len(state["states"]) != len(self.generators):
            raise ValueError(f"{len(state['states'])} noise streams saved, {len(self.generators)} seeds being restored")
        for g, s in zip(self.generators, state["states"]):
            try:
                g.set_state(s)
            except RuntimeError as e:
                raise ValueError(
                    f"a noise stream saved on another device type cannot be restored on {g.device}: resume "
                    f"on the device the run started on ({e})"
                ) from None

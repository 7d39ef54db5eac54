"""Training-time augmentation of pair samples (o_i, o_j, p_ij), drawn from a stream keyed by (seed, step) so
that a resumed run, a seed group and a lone run see the same augmented batches."""

from __future__ import annotations

import torch


def augmentation_generator(seed: int, step: int) -> torch.Generator:
    # Apart from the data-order and noise streams: switching augmentation on changes nothing else in the run.
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 7 + 5)


def permute_colors(tensors: tuple[torch.Tensor, ...], generator: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Permute the RGB channels of every sample by its own random permutation, the same one in each of
    ``tensors`` (o_i, o_j, p_ij: (B, 3, H, W) each), so the three crops of a sample still show one scene."""
    b, c = tensors[0].shape[:2]
    perms = torch.argsort(torch.rand(b, c, generator=generator), dim=1)  # (B, 3): a uniform permutation per row
    out = []
    for t in tensors:
        if t.shape[:2] != (b, c):
            raise ValueError(f"permute_colors needs (B, {c}, H, W) tensors of one batch, got {tuple(t.shape)}")
        out.append(torch.gather(t, 1, perms.to(t.device)[:, :, None, None].expand_as(t)))
    return tuple(out)

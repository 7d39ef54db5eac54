"""Input checks for the public embedding API: wrong inputs fail with a message that says what to pass."""

from __future__ import annotations

import torch


def check_images(x, cfg, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise TypeError(
            f"{name} must be a torch.Tensor of shape (B, 3, {cfg.image_size}, {cfg.image_size}), got {type(x).__name__}"
        )
    if x.ndim == 3:
        raise ValueError(f"{name} has shape {tuple(x.shape)}: add the batch dimension, e.g. {name}[None]")
    want = (cfg.in_channels, cfg.image_size, cfg.image_size)
    if x.ndim != 4 or tuple(x.shape[1:]) != want:
        hint = " (channels last? use .permute(0, 3, 1, 2))" if x.ndim == 4 and x.shape[-1] == cfg.in_channels else ""
        raise ValueError(
            f"{name} must be (B, {want[0]}, {want[1]}, {want[2]}), got {tuple(x.shape)}{hint}; crop with model.transforms()"
        )
    if not x.is_floating_point():
        raise TypeError(f"{name} has dtype {x.dtype}: convert with x.float() / 255 to float in [0, 1]")
    if x.dtype == torch.float64:
        raise TypeError(f"{name} are float64 but the encoders' weights are float32: convert with {name}.float()")
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or Inf values")
    lo, hi = float(x.min()), float(x.max())
    if lo < -1e-3 or hi > 1 + 1e-3:
        raise ValueError(
            f"{name} values span [{lo:.3g}, {hi:.3g}]; the encoders expect [0, 1] (divide uint8 images by 255)"
        )
    return x

"""Boxes to crops: object crops o_i and pair crops p_ij (union of the reference's and the object's box),
resized to a fixed size with torchvision's RoIAlign.

``keep_aspect=False`` stretches each box to the square crop, as the paper does; ``keep_aspect=True``
letterboxes it (scaled so its long side fills the crop, zero padding on the short side), which avoids the
distortion the paper names as a limitation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchvision.ops import box_area, roi_align

from ..errors import ConfigError


@dataclass(frozen=True)
class CropConfig:
    """How boxes become crops.

    Attributes:
        size: side of the square crops in pixels (64 in the paper).
        margin_px: context added around every object box before cropping.
        keep_aspect: letterbox instead of stretching.
    """

    size: int = 64
    margin_px: float = 2.0
    keep_aspect: bool = False

    def to_dict(self) -> dict:
        return {"size": self.size, "margin_px": self.margin_px, "keep_aspect": self.keep_aspect}

    def validate(self) -> None:
        if self.size < 8:
            raise ConfigError(f"crop size {self.size} is too small; the paper uses 64")
        if self.margin_px < 0:
            raise ConfigError("margin_px must be >= 0")


def to_continuous(boxes: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Inclusive pixel boxes (x1, y1, x2, y2) to continuous coordinates covering whole pixels, plus a margin."""
    b = boxes.to(torch.float32).clone()
    b[..., 2:] += 1.0
    b[..., :2] -= margin
    b[..., 2:] += margin
    return b


def union_boxes(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.cat([torch.minimum(a[..., :2], b[..., :2]), torch.maximum(a[..., 2:], b[..., 2:])], dim=-1)


def pair_boxes(object_boxes: torch.Tensor) -> torch.Tensor:
    """(..., N, 4) object boxes with the reference first -> (..., N - 1, 4) union boxes reference+object."""
    ref = object_boxes[..., :1, :].expand_as(object_boxes[..., 1:, :])
    return union_boxes(ref, object_boxes[..., 1:, :])


def _square(boxes: torch.Tensor) -> torch.Tensor:
    c = (boxes[:, :2] + boxes[:, 2:]) / 2
    half = (boxes[:, 2:] - boxes[:, :2]).max(dim=1, keepdim=True).values / 2
    return torch.cat([c - half, c + half], dim=1)


def crop_boxes(images: torch.Tensor, boxes: torch.Tensor, batch_index: torch.Tensor, cfg: CropConfig) -> torch.Tensor:
    """Crop continuous ``boxes`` (K, 4) from ``images`` (B, 3, H, W) float; ``batch_index`` (K,) picks the image.

    Returns (K, 3, size, size) in the images' value range.
    """
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
    if boxes.numel() and (box_area(boxes) <= 0).any():
        raise ValueError("a crop box has zero area: an object is not visible in its image")
    s = cfg.size
    src = _square(boxes) if cfg.keep_aspect else boxes
    rois = torch.cat([batch_index.to(images.dtype)[:, None], src.to(images.dtype)], dim=1)
    out = roi_align(images, rois, output_size=(s, s), spatial_scale=1.0, sampling_ratio=2, aligned=True)
    if cfg.keep_aspect:
        # Zero what lies outside the original box inside the squared one: a letterbox, not extra context.
        side = (src[:, 2] - src[:, 0]).clamp(min=1e-6)
        lo = ((boxes[:, :2] - src[:, :2]) / side[:, None] * s).to(out.dtype)
        hi = ((boxes[:, 2:] - src[:, :2]) / side[:, None] * s).to(out.dtype)
        grid = torch.arange(s, dtype=out.dtype, device=out.device) + 0.5
        keep_x = (grid[None, :] >= lo[:, 0:1]) & (grid[None, :] <= hi[:, 0:1])
        keep_y = (grid[None, :] >= lo[:, 1:2]) & (grid[None, :] <= hi[:, 1:2])
        out = out * (keep_y[:, None, :, None] & keep_x[:, None, None, :]).to(out.dtype)
    return out


def scene_crops(
    images: torch.Tensor, boxes: torch.Tensor, cfg: CropConfig = CropConfig()
) -> tuple[torch.Tensor, torch.Tensor]:
    """Object and pair crops for a batch of scenes.

    Args:
        images: (B, 3, H, W) float images.
        boxes: (B, N, 4) inclusive pixel boxes, reference object first.
    Returns:
        objects (B, N, 3, S, S) and pairs (B, N - 1, 3, S, S): pair k is the reference with object k + 1.
    """
    cfg.validate()
    b, n = boxes.shape[:2]
    obj = to_continuous(boxes, cfg.margin_px)
    h, w = images.shape[-2:]
    limit = torch.tensor([0, 0, w, h], dtype=obj.dtype, device=obj.device)
    obj = torch.maximum(torch.minimum(obj, limit[[2, 3, 2, 3]]), limit[[0, 1, 0, 1]])
    pairs = pair_boxes(obj)
    idx = torch.arange(b, device=images.device).repeat_interleave(n)
    o = crop_boxes(images, obj.reshape(-1, 4), idx, cfg).reshape(b, n, 3, cfg.size, cfg.size)
    idx_p = torch.arange(b, device=images.device).repeat_interleave(n - 1)
    p = crop_boxes(images, pairs.reshape(-1, 4), idx_p, cfg).reshape(b, n - 1, 3, cfg.size, cfg.size)
    return o, p

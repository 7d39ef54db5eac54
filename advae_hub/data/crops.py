"""Boxes to crops: object crops o_i and pair crops p_ij (union of the reference's and the object's box),
resized to a fixed size with torchvision's RoIAlign.

``keep_aspect=False`` stretches each box to the square crop, as the paper does; ``keep_aspect=True``
letterboxes it (scaled so its long side fills the crop, zero padding on the short side), which avoids the
distortion the paper names as a limitation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torchvision.ops import roi_align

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


def _check_continuous(boxes: torch.Tensor, h: int, w: int) -> None:
    """Continuous boxes (K, 4) must have positive width and height and lie inside the (h, w) frame."""
    if boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ConfigError(f"crop boxes must be (K, 4) as (x1, y1, x2, y2), got {tuple(boxes.shape)}")
    if not boxes.numel():
        return
    if not torch.isfinite(boxes).all():
        raise ConfigError("crop boxes contain NaN or Inf values")
    empty = (boxes[:, 2] <= boxes[:, 0]) | (boxes[:, 3] <= boxes[:, 1])
    outside = (boxes[:, :2] < 0).any(1) | (boxes[:, 2] > w) | (boxes[:, 3] > h)
    for bad, what in (
        (
            empty,
            "has zero or negative width or height (x2 <= x1 or y2 <= y1): an object is not visible in its image, or x and y are swapped",
        ),
        (outside, f"reaches outside the {w}x{h} image (continuous boxes lie in [0, {w}] x [0, {h}])"),
    ):
        if bad.any():
            k = int(bad.nonzero()[0, 0])
            raise ConfigError(
                f"crop box {k} {[round(float(v), 2) for v in boxes[k]]} {what}; "
                f"{int(bad.sum())} of {len(boxes)} boxes are like it"
            )


def crop_boxes(images: torch.Tensor, boxes: torch.Tensor, batch_index: torch.Tensor, cfg: CropConfig) -> torch.Tensor:
    """Crop continuous ``boxes`` (K, 4) from ``images`` (B, 3, H, W) float; ``batch_index`` (K,) picks the image.

    Every box must have x1 < x2 and y1 < y2 and lie inside the image ([0, W] x [0, H]).
    Returns (K, 3, size, size) in the images' value range.
    """
    if images.ndim != 4 or images.shape[1] != 3:
        raise ConfigError(f"images must be (B, 3, H, W), got {tuple(images.shape)}")
    _check_continuous(boxes, images.shape[-2], images.shape[-1])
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


HIDDEN_BOX = (-1.0, -1.0, -1.0, -1.0)  # the box of an object with no visible pixel (renderer, arm env)


def _check_images(images) -> None:
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"images must be a torch.Tensor (B, 3, H, W) float in [0, 1], got {type(images).__name__}")
    if images.ndim != 4 or images.shape[1] != 3:
        hint = " (channels last? use .permute(0, 3, 1, 2))" if images.ndim == 4 and images.shape[-1] == 3 else ""
        hint = hint or (" (add the batch dimension: images[None])" if images.ndim == 3 else "")
        raise ConfigError(f"images must be (B, 3, H, W), got {tuple(images.shape)}{hint}")
    if not images.is_floating_point():
        raise TypeError(f"images have dtype {images.dtype}: convert with images.float() / 255 to float in [0, 1]")
    if images.dtype == torch.float64:
        raise TypeError("images are float64, the encoders' weights float32: convert with images.float()")


def visible_boxes(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) pixel boxes -> (...) bool: False where the box is the empty-mask marker ``HIDDEN_BOX``."""
    return ~(boxes == boxes.new_tensor(HIDDEN_BOX)).all(-1)


def _check_pixel_boxes(boxes, images: torch.Tensor, allow_hidden: bool, scene_ids) -> torch.Tensor:
    """Inclusive pixel boxes (B, N, 4) inside the image; returns the (B, N) visible mask."""
    if not isinstance(boxes, torch.Tensor):
        raise TypeError(f"boxes must be a torch.Tensor (B, N, 4), got {type(boxes).__name__}")
    b, _, h, w = images.shape
    if boxes.ndim != 3 or boxes.shape[-1] != 4 or boxes.shape[0] != b or boxes.shape[1] < 2:
        raise ConfigError(
            f"boxes must be (B={b}, N >= 2, 4) inclusive pixel boxes (x1, y1, x2, y2), reference first, "
            f"one row of N per image; got {tuple(boxes.shape)}"
        )
    if not torch.isfinite(boxes).all():
        raise ConfigError("boxes contain NaN or Inf values")
    hidden = ~visible_boxes(boxes)
    x1, y1, x2, y2 = boxes.unbind(-1)
    reversed_ = ~hidden & ((x1 > x2) | (y1 > y2))
    outside = ~hidden & ~reversed_ & ((x1 < 0) | (y1 < 0) | (x2 > w - 1) | (y2 > h - 1))
    problems = [(reversed_, "is reversed (x1 > x2 or y1 > y2): boxes are (x1, y1, x2, y2) with x1 <= x2, y1 <= y2")]
    problems.append(
        (outside, f"is not inside the {w}x{h} image: inclusive pixel boxes lie in [0, {w - 1}] x [0, {h - 1}]")
    )
    if not allow_hidden:
        problems.insert(
            0,
            (
                hidden,
                "is the empty-mask marker (-1, -1, -1, -1): the object is not visible in this "
                "image; drop this frame, or pass allow_hidden=True to get zero crops and a visible mask",
            ),
        )
    for bad, what in problems:
        if bad.any():
            i, k = (int(v) for v in bad.nonzero()[0])
            scene = f"scene {int(scene_ids[i])}" if scene_ids is not None else f"image {i} of the batch"
            obj = "the reference object (0)" if k == 0 else f"object {k}"
            raise ConfigError(
                f"{scene}, {obj}: box {[round(float(v), 2) for v in boxes[i, k]]} {what} "
                f"({int(bad.sum())} such box{'es' if int(bad.sum()) > 1 else ''} in this batch)"
            )
    return ~hidden


def pair_visibility(visible: torch.Tensor) -> torch.Tensor:
    """(B, N) visible objects, reference first -> (B, N - 1): pair k (reference with object k + 1) is visible
    when both of its objects are."""
    return visible[:, :1] & visible[:, 1:]


def to_uint8(crops: torch.Tensor) -> torch.Tensor:
    """Float crops in [0, 1] as the uint8 the crop caches and views keep (rounded, not truncated)."""
    return (crops.clamp(0, 1) * 255).round().to(torch.uint8)


def scene_crops(
    images: torch.Tensor,
    boxes: torch.Tensor,
    cfg: CropConfig = CropConfig(),
    allow_hidden: bool = False,
    scene_ids=None,
):
    """Object and pair crops for a batch of scenes.

    Args:
        images: (B, 3, H, W) float32 images in [0, 1].
        boxes: (B, N, 4) inclusive pixel boxes (x1 <= x2, y1 <= y2, inside the image), reference object first.
        allow_hidden: accept the empty-mask marker (-1, -1, -1, -1) of an object that is not visible (an arm in
            front of it): its object crop and every pair crop that involves it are zero, and the visible mask
            is returned too. Without it such a box is an error.
        scene_ids: (B,) names of the scenes, used only in error messages.
    Returns:
        objects (B, N, 3, S, S) and pairs (B, N - 1, 3, S, S): pair k is the reference with object k + 1; with
        ``allow_hidden`` also visible (B, N) bool. Bad boxes raise ValueError naming the scene, object and box.
    """
    cfg.validate()
    _check_images(images)
    visible = _check_pixel_boxes(boxes, images, allow_hidden, scene_ids)
    b, n = boxes.shape[:2]
    h, w = images.shape[-2:]
    boxes = boxes.to(torch.float32)
    if not visible.all():  # any valid box in place of the marker; its crops are zeroed below
        boxes = torch.where(visible[..., None], boxes, boxes.new_tensor([0.0, 0.0, w - 1.0, h - 1.0]))
    obj = to_continuous(boxes, cfg.margin_px)
    limit = torch.tensor([0, 0, w, h], dtype=obj.dtype, device=obj.device)
    obj = torch.maximum(torch.minimum(obj, limit[[2, 3, 2, 3]]), limit[[0, 1, 0, 1]])
    pairs = pair_boxes(obj)
    idx = torch.arange(b, device=images.device).repeat_interleave(n)
    o = crop_boxes(images, obj.reshape(-1, 4), idx, cfg).reshape(b, n, 3, cfg.size, cfg.size)
    idx_p = torch.arange(b, device=images.device).repeat_interleave(n - 1)
    p = crop_boxes(images, pairs.reshape(-1, 4), idx_p, cfg).reshape(b, n - 1, 3, cfg.size, cfg.size)
    if not allow_hidden:
        return o, p
    pair_ok = pair_visibility(visible)
    o = o * visible[..., None, None, None].to(o.dtype)
    p = p * pair_ok[..., None, None, None].to(p.dtype)
    return o, p, visible


def rendered_crops(renderer, layouts, cfg: CropConfig = CropConfig(), batch: int = 32):
    """Render ``layouts`` and cut their crops: yields ``(rendered, objects, pairs)`` per batch of up to
    ``batch`` scenes (``rendered``: the renderer's results; ``objects`` (B, N, 3, S, S) and ``pairs``
    (B, N - 1, 3, S, S) as ``scene_crops`` returns them).

    ``renderer`` is anything with ``render(layout)`` returning an ``image`` (H, W, 3) uint8 and ``boxes``
    (N, 4), such as ``advae_hub.sim.renderer.SceneRenderer``. The crops of one batch are cut in a worker
    thread with one torch thread while the next batch renders: on 2 CPU cores that hides most of RoIAlign's
    cost behind SAPIEN's lavapipe frame (8.9 vs 12.7 ms per 256 px scene measured, ``benchmarks/bench_render.py``).
    """
    from concurrent.futures import ThreadPoolExecutor

    if batch < 1:
        raise ConfigError(f"batch must be >= 1, got {batch}")
    layouts = list(layouts)

    def cut(rendered):
        images = torch.from_numpy(np.stack([r.image for r in rendered])).permute(0, 3, 1, 2).float().div_(255)
        boxes = torch.as_tensor(np.stack([r.boxes for r in rendered]), dtype=torch.float32)
        return (rendered, *scene_crops(images, boxes, cfg))

    # one torch thread in the worker: its pool would otherwise compete with the renderer's threads
    with ThreadPoolExecutor(1, initializer=torch.set_num_threads, initargs=(1,)) as pool:
        pending = None
        for start in range(0, len(layouts), batch):
            rendered = [renderer.render(lay) for lay in layouts[start : start + batch]]
            if pending is not None:
                yield pending.result()
            pending = pool.submit(cut, rendered)
        if pending is not None:
            yield pending.result()

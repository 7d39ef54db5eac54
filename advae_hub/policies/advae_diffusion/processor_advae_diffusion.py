"""Pre/post-processing of `advae_diffusion`: LeRobot's default pipeline (batching, device, normalization).

Boxes and the target index pass through untouched (IDENTITY normalization); crops and embeddings are computed
inside the policy, so the encoder sees exactly the pixels it was trained on.
"""

from __future__ import annotations

from lerobot.processor import make_default_pre_post_processors

from .configuration_advae_diffusion import ADVAEDiffusionConfig


def make_advae_diffusion_pre_post_processors(config: ADVAEDiffusionConfig, dataset_stats=None):
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)

"""LeRobot plugin for the `advae_diffusion` policy: importing it registers the type (the code is in advae_hub)."""

from advae_hub.policies.advae_diffusion import (
    ADVAEDiffusionConfig,
    ADVAEDiffusionPolicy,
    make_advae_diffusion_pre_post_processors,
)

__all__ = ["ADVAEDiffusionConfig", "ADVAEDiffusionPolicy", "make_advae_diffusion_pre_post_processors"]

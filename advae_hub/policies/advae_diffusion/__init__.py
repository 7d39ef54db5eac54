"""`advae_diffusion`: LeRobot's Diffusion Policy conditioned on the relation pathway's selected object.

LeRobot finds it through the ``lerobot_policy_advae_diffusion`` plugin distribution (plugins/, installed by
scripts/setup.sh): ``lerobot-train --policy.type=advae_diffusion``.
"""

from .configuration_advae_diffusion import ADVAEDiffusionConfig
from .modeling_advae_diffusion import ADVAEDiffusionPolicy
from .processor_advae_diffusion import make_advae_diffusion_pre_post_processors

__all__ = ["ADVAEDiffusionConfig", "ADVAEDiffusionPolicy", "make_advae_diffusion_pre_post_processors"]

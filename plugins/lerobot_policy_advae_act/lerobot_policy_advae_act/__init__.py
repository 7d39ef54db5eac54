"""LeRobot plugin for the `advae_act` policy: importing it registers the type (the code is in advae_hub)."""

from advae_hub.policies.advae_act import ADVAEACTConfig, ADVAEACTPolicy, make_advae_act_pre_post_processors

__all__ = ["ADVAEACTConfig", "ADVAEACTPolicy", "make_advae_act_pre_post_processors"]

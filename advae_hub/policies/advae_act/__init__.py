"""`advae_act`: ACT whose observation includes ADVAE pair embeddings and a relation-selection head.

LeRobot finds it through the ``lerobot_policy_advae_act`` plugin distribution (plugins/, installed by
scripts/setup.sh): ``lerobot-train --policy.type=advae_act``. Without the plugin installed,
``--policy.discover_packages_path=advae_hub.policies.advae_act`` imports it.
"""

from .configuration_advae_act import ADVAEACTConfig
from .modeling_advae_act import ADVAEACTPolicy
from .processor_advae_act import make_advae_act_pre_post_processors

__all__ = ["ADVAEACTConfig", "ADVAEACTPolicy", "make_advae_act_pre_post_processors"]

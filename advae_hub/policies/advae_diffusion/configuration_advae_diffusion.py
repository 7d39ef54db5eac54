"""Configuration of the `advae_diffusion` policy: LeRobot's Diffusion Policy with the relation pathway."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

from ..relation_pathway import OBJECT_SELECTIONS, RelationPathwayConfig


@PreTrainedConfig.register_subclass("advae_diffusion")
@dataclass
class ADVAEDiffusionConfig(RelationPathwayConfig, DiffusionConfig):
    """Diffusion Policy with relation embeddings: the selected object's box (with Fourier features) conditions the
    denoiser beside the joint state, over the last ``n_obs_steps`` frames. Defaults are sized to train on CPU and to
    need no download: no image stream of its own (the image reaches the policy through the pair encoder), a small
    U-Net and DDIM sampling in 10 steps.

    Relation pathway: the fields of ``RelationPathwayConfig`` (``advae_hub.policies.relation_pathway``), as
    ``advae_act``'s; ``object_selection`` is ``head`` or ``oracle`` (no pixels-only baseline here). In training the
    demonstrated target's features condition the denoiser (teacher forcing) and the head learns from its
    cross-entropy beside.
    Diffusion Policy's own settings (``DiffusionConfig``) keep their meaning; the defaults here differ in
        n_obs_steps / horizon / n_action_steps (2 / 16 / 8), down_dims (a 3-stage U-Net of 64-256 channels),
        noise_scheduler_type (DDIM) and num_inference_steps (10), and do_mask_loss_for_padding (True: the actions
        past an episode's end, and those of a sample whose object the arm hides, teach nothing).
    """

    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    drop_n_last_frames: int = 7  # horizon - n_action_steps - n_obs_steps + 1
    down_dims: tuple[int, ...] = (64, 128, 256)
    diffusion_step_embed_dim: int = 64
    noise_scheduler_type: str = "DDIM"
    num_inference_steps: int | None = 10
    do_mask_loss_for_padding: bool = True
    pretrained_backbone_weights: str | None = None
    optimizer_lr: float = 1e-3
    scheduler_warmup_steps: int = 100
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    def __post_init__(self):
        super().__post_init__()
        self.check_relation_pathway(OBJECT_SELECTIONS[:2])

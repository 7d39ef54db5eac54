"""Configuration of the `advae_diffusion` policy: LeRobot's Diffusion Policy with the relation pathway."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

from ...errors import ConfigError
from ..advae_act.configuration_advae_act import OBJECT_SELECTIONS, PAIR_FEATURES
from ..relation_pathway import check_action_space


@PreTrainedConfig.register_subclass("advae_diffusion")
@dataclass
class ADVAEDiffusionConfig(DiffusionConfig):
    """Diffusion Policy with relation embeddings: the selected object's box (with Fourier features) conditions the
    denoiser beside the joint state, over the last ``n_obs_steps`` frames. Defaults are sized to train on CPU and to
    need no download: no image stream of its own (the image reaches the policy through the pair encoder), a small
    U-Net and DDIM sampling in 10 steps.

    Relation pathway (as ``advae_act``'s; ``advae_hub.policies.relation_pathway``):
        object_selection: who picks the object whose features condition the denoiser: ``head`` (the relation
            head scores the pair embeddings for the instructed relation; held for the episode with
            ``hold_selection``) or ``oracle`` (the instructed object, from ``target_feature``). In training the
            demonstrated target's features condition it (teacher forcing) and the head learns from its
            cross-entropy beside.
        pair_features: ``encoder_embedding`` (the pair encoder's e_ij) or ``box_displacement`` (box-centre
            displacements, no encoder), what the head scores.
        action_space: ``joint`` (7 joint targets and the gripper) or ``object_ee`` (end-effector targets relative to
            the selected object; see ``advae_act``'s ``action_space``).
        object_frame: the robot chain and camera of ``object_ee``, filled in when the policy is first built.
        encoder: pair encoder to start from (zoo name, directory or Hub id).
        encoder_arch: that encoder's architecture, filled in when the policy is first built.
        freeze_encoder: keep the encoder's weights fixed (True) or fine-tune them with the policy.
        boxes_feature / target_feature: per-frame object boxes (pixels, reference first) and the instructed
            object's index (a training label; the oracle's input).
        n_objects: objects per scene, reference included.
        selection_weight: weight of the selection cross-entropy in the loss.
        hold_selection: keep the episode's first pick for the rest of the episode.
        head_hidden: width of the selection head.
        box_frequencies: octaves of the box's Fourier features.
        image_key: the camera feature the pair crops are cut from; filled in when the policy is first built.
    Diffusion Policy's own settings (``DiffusionConfig``) keep their meaning; the defaults here differ in
        n_obs_steps / horizon / n_action_steps (2 / 16 / 8), down_dims (a 3-stage U-Net of 64-256 channels),
        noise_scheduler_type (DDIM) and num_inference_steps (10), and do_mask_loss_for_padding (True: the actions
        past an episode's end, and those of a sample whose object the arm hides, teach nothing).
    """

    object_selection: str = "head"
    pair_features: str = "encoder_embedding"
    action_space: str = "joint"
    object_frame: dict | None = None
    encoder: str | None = "advae-tabletop"
    encoder_arch: dict | None = None
    freeze_encoder: bool = True
    boxes_feature: str = "observation.boxes"
    target_feature: str = "observation.target_index"
    n_objects: int = 5
    selection_weight: float = 1.0
    hold_selection: bool = True
    head_hidden: int = 128
    box_frequencies: int = 6
    image_key: str | None = None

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
        for name, allowed in (
            ("object_selection", OBJECT_SELECTIONS[:2]),
            ("pair_features", PAIR_FEATURES),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"advae_diffusion's {name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.pair_features == "encoder_embedding" and not (self.encoder or self.encoder_arch):
            raise ConfigError(
                "advae_diffusion with pair_features='encoder_embedding' needs `encoder` (a zoo name, directory or "
                "Hub id); pair_features='box_displacement' needs none"
            )
        check_action_space(self)
        if self.action_space == "object_ee":  # the policy scales its object-frame actions itself
            self.normalization_mapping = {**self.normalization_mapping, "ACTION": NormalizationMode.IDENTITY}

    @property
    def relation_pathway(self) -> bool:
        return True

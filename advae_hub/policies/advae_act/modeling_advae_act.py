"""`advae_act`: the scene's reference-object pairs are embedded by a (frozen) ADVAE pair encoder, the
relation-selection head of advae_hub.eval scores them (standardised) for the instructed relation, and the
selected object's box (with Fourier features; with ``act_reads_pair_features`` its embedding too) becomes ACT's
environment state: in training the demonstrated target's (teacher forcing, ``act_input="target"``) or the head's
softmax mix (``"soft"``), at inference the head's pick (held for the episode, ``hold_selection``) or that mix.
By default ACT has no image stream of its own. Trained with ACT's loss plus the selection cross-entropy on the
demonstrated target. ``object_selection="oracle"`` gives ACT the instructed object instead of the head's pick,
``pair_features="box_displacement"`` puts the head (and, with ``act_reads_pair_features``, ACT) on box
displacements (no encoder). ``object_selection="none"`` is the pixels-only baseline: no relation pathway, ACT on
the image (``pixels_backbone``) and joint state, with the instructed relation as a one-hot environment state.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import OBS_ENV_STATE
from torch import nn
from torchvision.ops.misc import FrozenBatchNorm2d

from ...sim.layout import RELATIONS
from ..relation_pathway import (  # noqa: F401  (the pathway's functions, importable from here as before)
    RelationPathwayMixin,
    box_features,
    displacement_features,
    fourier_features,
    mask_hidden,
    pair_encoder_of,
    relation_of_task,
)
from .configuration_advae_act import ADVAEACTConfig


def _trainable_batchnorm(module: nn.Module) -> None:
    """Replace torchvision's FrozenBatchNorm2d (ACT's choice for ImageNet weights) by trainable BatchNorm2d with
    the same affine parameters and statistics: from random initialisation a frozen one normalises nothing."""
    for name, child in module.named_children():
        if isinstance(child, FrozenBatchNorm2d):
            bn = nn.BatchNorm2d(child.weight.numel())
            with torch.no_grad():
                for k in ("weight", "bias", "running_mean", "running_var"):
                    getattr(bn, k).copy_(getattr(child, k))
            setattr(module, name, bn)
        else:
            _trainable_batchnorm(child)


class EncoderFeatureMap(nn.Module):
    """A zoo encoder's conv stack as ACT's image backbone (ACT reads ``backbone(img)["feature_map"]``); a frozen
    one stays in eval mode, so training the policy does not move its batch-norm statistics."""

    def __init__(self, features: nn.Module, trainable: bool):
        super().__init__()
        self.features, self.trainable = features, trainable
        self.features.requires_grad_(trainable)

    def train(self, mode: bool = True):
        return super().train(mode and self.trainable)

    def forward(self, img: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"feature_map": self.features(img)}


# What a policy saved before each of these fields existed did: the soft mix, ACT reading the pair features, a
# new pick every chunk.
SAVED_BEFORE = {"act_input": "soft", "act_reads_pair_features": True, "hold_selection": False}


class ADVAEACTPolicy(RelationPathwayMixin, ACTPolicy):
    config_class = ADVAEACTConfig
    name = "advae_act"

    def __init__(self, config: ADVAEACTConfig, **kwargs):
        encoder = None
        if config.relation_pathway:
            env_dim, encoder = self._relation_env_dim(config)
            if not config.act_sees_images:  # ACT gets no ResNet stream; the image only feeds the pair encoder
                config.input_features = {
                    k: f for k, f in config.input_features.items() if f.type is not FeatureType.VISUAL
                }
        elif config.instruct_pixels_only:
            env_dim = len(RELATIONS)
        if not config.relation_pathway and config.pixels_backbone == "encoder":
            encoder = pair_encoder_of(config)
        if config.relation_pathway or config.instruct_pixels_only:
            config.input_features[OBS_ENV_STATE] = PolicyFeature(type=FeatureType.ENV, shape=(env_dim,))
        super().__init__(config, **kwargs)
        if config.relation_pathway:
            self._setup_relation_pathway(config, encoder)
        else:
            if config.image_features and config.pixels_backbone == "resnet18-bn":
                _trainable_batchnorm(self.model.backbone)
            elif config.image_features and config.pixels_backbone == "encoder":
                self.model.backbone = EncoderFeatureMap(encoder.features, trainable=not config.freeze_encoder)
                self.model.encoder_img_feat_input_proj = nn.Conv2d(
                    config.encoder_arch["hidden_dims"][-1], config.dim_model, 1
                )
            self._reset_relation_state()
            self.selection_calibrated = False

    @classmethod
    def _saved_config(cls, pretrained_name_or_path, config, kwargs):
        config = super()._saved_config(pretrained_name_or_path, config, kwargs)
        saved = Path(pretrained_name_or_path) / "config.json"
        if saved.is_file():  # saved before a field existed: keep the behaviour the policy was trained with
            fields = json.loads(saved.read_text())
            for name, value in SAVED_BEFORE.items():
                if name not in fields:
                    setattr(config, name, value)
        return config

    def save_pretrained(self, save_directory, *, card_kwargs: dict | None = None, **kwargs):
        """LeRobot's save (config.json, model.safetensors; ``push_to_hub`` as LeRobot's) plus README.md, the
        policy's model card: ``generate_model_card(**card_kwargs)`` (``train_policy`` passes its demonstrations
        and training settings)."""
        save_directory = Path(save_directory)
        save_directory.mkdir(parents=True, exist_ok=True)
        self.generate_model_card(**(card_kwargs or {})).save(save_directory / "README.md")
        return super().save_pretrained(save_directory, card_kwargs=card_kwargs, **kwargs)

    def generate_model_card(
        self,
        dataset_repo_id: str | None = None,
        model_type: str | None = None,
        license: str | None = None,
        tags: list[str] | None = None,
        cfg=None,
        dataset_meta=None,
        **training,
    ):
        """The policy's card (``card.policy_card``). Takes LeRobot's arguments too, so that the card
        ``lerobot-train`` pushes (its ``TrainPipelineConfig`` ``cfg``, the dataset's metadata) is this one."""
        from .card import policy_card

        if cfg is not None:
            training = {"steps": cfg.steps, "batch_size": cfg.batch_size, "seed": cfg.seed, **training}
        if dataset_repo_id:
            training.setdefault("episodes", dataset_repo_id)
        if dataset_meta is not None:
            training.setdefault("demos", dataset_meta.total_episodes)
            training.setdefault("frames", dataset_meta.total_frames)
        return policy_card(self.config, license=license, tags=tags, **training)

    def predict_action_chunk(self, batch):
        batch, _ = self._relations(batch)
        return self._world_actions(super().predict_action_chunk(batch))

    def forward(self, batch):
        if self.training and not self.selection_calibrated and hasattr(self, "selection_head"):
            self.calibrate_selection([batch])
        batch, energies = self._relations(batch)
        loss, info = super().forward(self._object_actions(batch))
        extra, selection_info = self._selection_loss(energies, batch)
        return (loss if extra is None else loss + extra), info | selection_info

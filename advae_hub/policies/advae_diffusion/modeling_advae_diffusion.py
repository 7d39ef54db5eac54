"""`advae_diffusion`: LeRobot's Diffusion Policy whose denoiser is conditioned, beside the joint state, on the
relation pathway's selected object (``advae_hub.policies.relation_pathway``): the scene's reference-object pairs
are embedded by the (frozen) pair encoder, the relation head picks the object for the instructed relation, and
that object's box features are the environment state of each of the ``n_obs_steps`` frames. Trained with
Diffusion Policy's denoising loss plus the head's cross-entropy on the demonstrated target; ``action_space=
"object_ee"`` denoises end-effector actions in the selected object's frame.
"""

from __future__ import annotations

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE

from ..relation_pathway import PAIR_EMBEDDINGS, RelationPathwayMixin
from .configuration_advae_diffusion import ADVAEDiffusionConfig


class ADVAEDiffusionPolicy(RelationPathwayMixin, DiffusionPolicy):
    config_class = ADVAEDiffusionConfig
    name = "advae_diffusion"

    def __init__(self, config: ADVAEDiffusionConfig, **kwargs):
        env_dim, encoder = self._relation_env_dim(config)
        # No image stream of its own: the image reaches the denoiser through the pair encoder.
        config.input_features = {k: f for k, f in config.input_features.items() if f.type is not FeatureType.VISUAL}
        config.input_features[OBS_ENV_STATE] = PolicyFeature(type=FeatureType.ENV, shape=(env_dim,))
        super().__init__(config, **kwargs)
        self._setup_relation_pathway(config, encoder)

    def get_optim_params(self):
        # Diffusion Policy hands the optimiser `self.diffusion`'s parameters only; the relation pathway's selection
        # head (and an unfrozen pair encoder) sits beside it and must train too.
        return [p for p in self.parameters() if p.requires_grad]

    def _windows(self, batch) -> tuple[int, int] | None:
        """(batch, frames) of a batch of observation windows (images (B, T, C, H, W)); None for single frames."""
        images = batch[self.config.image_key]
        return tuple(images.shape[:2]) if images.ndim == 5 else None

    def _frames(self, batch) -> dict:
        """Observation windows flattened into frames (B * T, ...), the sample's frames consecutive."""
        bt = self._windows(batch)
        if bt is None:
            return batch
        cfg, batch = self.config, dict(batch)
        for key in (cfg.image_key, cfg.boxes_feature, cfg.target_feature, PAIR_EMBEDDINGS):
            if key in batch:
                batch[key] = batch[key].flatten(0, 1)
        return batch

    def _window_relations(self, batch) -> tuple[dict, torch.Tensor | None, dict]:
        """The batch with each frame's environment state (B, T, d), the frames' selection energies, and the
        frames themselves; the object-frame anchor is the window's last (the current) frame's."""
        bt = self._windows(batch)
        frames = self._frames(batch)
        out, energies = self._relations(frames)
        batch = dict(batch)
        if bt is None:
            batch[OBS_ENV_STATE] = out[OBS_ENV_STATE]
            return batch, energies, frames
        b, t = bt
        batch[OBS_ENV_STATE] = out[OBS_ENV_STATE].view(b, t, -1)
        if self.config.action_space == "object_ee":
            self.anchor = self.anchor.view(b, t, 2)[:, -1]
            self.anchor_seen = self.anchor_seen.view(b, t)[:, -1]
        return batch, energies, frames

    @torch.no_grad()
    def select_action(self, batch, noise: torch.Tensor | None = None) -> torch.Tensor:
        batch, _, _ = self._window_relations(batch)  # this frame's environment state joins the observation queue
        return super().select_action(batch, noise=noise)

    @torch.no_grad()
    def predict_action_chunk(self, batch, noise: torch.Tensor | None = None) -> torch.Tensor:
        if OBS_ENV_STATE not in batch:  # called directly on a batch (not from select_action)
            batch, _, _ = self._window_relations(batch)
        return self._world_actions(super().predict_action_chunk(batch, noise=noise))

    def forward(self, batch):
        if self.training and not self.selection_calibrated and hasattr(self, "selection_head"):
            self.calibrate_selection([batch])
        batch, energies, frames = self._window_relations(batch)
        batch.pop("task", None)
        loss, _ = super().forward(self._object_actions(batch) if ACTION in batch else batch)
        extra, info = self._selection_loss(energies, frames)
        return (loss if extra is None else loss + extra), {"diffusion_loss": loss.item(), **info}

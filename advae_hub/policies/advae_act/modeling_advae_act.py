"""`advae_act`: the scene's reference-object pairs are embedded by a (frozen) ADVAE pair encoder, the
relation-selection head of advae_hub.eval scores them for the instructed relation, and the soft-selected
object's embedding and box become ACT's environment state. Trained with ACT's loss plus the selection
cross-entropy on the demonstrated target.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import OBS_ENV_STATE

from ...data.crops import CropConfig, scene_crops
from ...eval.selection import RelationSelectionHead
from ...sim.layout import RELATIONS
from .configuration_advae_act import ADVAEACTConfig


def relation_of_task(task: str) -> int:
    """Index into RELATIONS of the relation an instruction names ("... to the top of the green cube")."""
    words = task.lower().replace(",", " ").split()
    hits = [RELATIONS.index(w) for w in words if w in RELATIONS]
    if len(hits) != 1:
        raise ValueError(f"instruction {task!r} must name exactly one of {RELATIONS}")
    return hits[0]


class ADVAEACTPolicy(ACTPolicy):
    config_class = ADVAEACTConfig
    name = "advae_act"

    def __init__(self, config: ADVAEACTConfig, **kwargs):
        self._image_key = None
        if config.use_relation_embeddings:
            encoder = _pair_encoder(config)
            d = encoder.fc_mu.out_features
            config.input_features[OBS_ENV_STATE] = PolicyFeature(type=FeatureType.ENV, shape=(d + 4,))
        super().__init__(config, **kwargs)
        if config.use_relation_embeddings:
            self.pair_encoder = encoder
            if config.freeze_encoder:
                self.pair_encoder.requires_grad_(False)
            self.selection_head = RelationSelectionHead(d + len(RELATIONS), config.head_hidden)
            self._image_key = next(iter(config.image_features))

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, config=None, **kwargs):
        from lerobot.configs.policies import PreTrainedConfig

        # The checkpoint holds the encoder's weights: build it from encoder_arch, do not fetch `encoder`.
        config = config or PreTrainedConfig.from_pretrained(pretrained_name_or_path, **{k: v for k, v in kwargs.items() if k in ("revision",)})
        config.encoder = None
        return super().from_pretrained(pretrained_name_or_path, *args, config=config, **kwargs)

    # ---- relation pathway -------------------------------------------------------------------------------
    def _relations(self, batch) -> tuple[dict, torch.Tensor]:
        cfg = self.config
        images = batch[self._image_key]
        b = images.shape[0]
        boxes = batch[cfg.boxes_feature].reshape(b, cfg.n_objects, 4).float()
        _, pairs = scene_crops(images.float().cpu(), boxes.cpu(), CropConfig())
        pairs = pairs.to(images.device)
        self.pair_encoder.train(self.training and not cfg.freeze_encoder)
        with torch.set_grad_enabled(self.training and not cfg.freeze_encoder):
            mu, _ = self.pair_encoder(pairs.flatten(0, 1))
        e = mu.view(b, cfg.n_objects - 1, -1)
        tasks = batch.get("task")
        if tasks is None:
            raise ValueError("advae_act needs the instruction (batch['task']) to know which relation to select")
        tasks = [tasks] * b if isinstance(tasks, str) else list(tasks)
        rel = F.one_hot(torch.tensor([relation_of_task(t) for t in tasks], device=e.device), len(RELATIONS)).float()
        energies = self.selection_head(torch.cat([e, rel[:, None].expand(-1, e.shape[1], -1)], dim=-1))
        w = energies.softmax(-1)
        size = float(images.shape[-1])
        feats = torch.cat([e, boxes[:, 1:] / size], dim=-1)
        batch = dict(batch)
        batch[OBS_ENV_STATE] = (w[..., None] * feats).sum(1)
        return batch, energies

    def predict_action_chunk(self, batch):
        if self.config.use_relation_embeddings:
            batch, _ = self._relations(batch)
        return super().predict_action_chunk(batch)

    @torch.no_grad()
    def select_object(self, batch) -> torch.Tensor:
        """The index (into the layout, 1..) of the object the head selects for the instruction."""
        if not self.config.use_relation_embeddings:
            raise ValueError("this is a pixels-only advae_act policy (use_relation_embeddings=False): it has no selection head")
        _, energies = self._relations(batch)
        return energies.argmax(-1) + 1

    def forward(self, batch):
        if not self.config.use_relation_embeddings:
            return super().forward(batch)
        batch, energies = self._relations(batch)
        loss, info = super().forward(batch)
        target = batch.get(self.config.target_feature)
        if target is not None:
            t = target.reshape(-1).long() - 1  # layout index 1.. -> position among the non-reference objects
            keep = t >= 0
            if keep.any():
                ce = F.cross_entropy(energies[keep], t[keep])
                loss = loss + self.config.selection_weight * ce
                info["selection_loss"] = ce.item()
                info["selection_accuracy"] = (energies[keep].argmax(-1) == t[keep]).float().mean().item()
        return loss, info


def _pair_encoder(config: ADVAEACTConfig):
    from ...models.configuration_advae import ADVAEConfig
    from ...models.modeling_advae import Encoder, RelationAutoencoder

    if config.encoder:
        model = RelationAutoencoder.from_pretrained(config.encoder)
        config.encoder_arch = {k: getattr(model.config, k) for k in ("image_size", "in_channels", "latent_dim")} | {
            "hidden_dims": list(model.config.hidden_dims)}
        return model.pair_encoder
    if not config.encoder_arch:
        raise ValueError("advae_act needs `encoder` (a zoo name, directory or Hub id) or `encoder_arch` from a saved policy")
    return Encoder(ADVAEConfig(**config.encoder_arch))

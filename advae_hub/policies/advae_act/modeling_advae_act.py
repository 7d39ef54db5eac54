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
import torch.nn.functional as F
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from torch import nn
from torchvision.ops.misc import FrozenBatchNorm2d

from ...data.crops import pair_visibility, scene_crops
from ...errors import ConfigError
from ...models.configuration_advae import ADVAEConfig
from ...models.heads import RelationSelectionHead
from ...sim.layout import RELATIONS
from .configuration_advae_act import ADVAEACTConfig


def relation_of_task(task: str) -> int:
    """Index into RELATIONS of the relation an instruction names ("... to the top of the green cube")."""
    words = task.lower().replace(",", " ").split()
    hits = [RELATIONS.index(w) for w in words if w in RELATIONS]
    if len(hits) != 1:
        raise ValueError(f"instruction {task!r} must name exactly one of {RELATIONS}")
    return hits[0]


def fourier_features(base: torch.Tensor, octaves: int) -> torch.Tensor:
    """(..., k) numbers -> themselves plus sin/cos of them at ``octaves`` frequencies (2^j * pi, j < octaves):
    (..., k * (1 + 2 * octaves)). Fourier features let a small network resolve a pixel's worth of position
    (NeRF's reason for them)."""
    if octaves == 0:
        return base
    freq = torch.pi * 2.0 ** torch.arange(octaves, device=base.device, dtype=base.dtype)
    ang = base[..., None] * freq
    return torch.cat([base, ang.sin().flatten(-2), ang.cos().flatten(-2)], dim=-1)


def box_features(boxes: torch.Tensor, image_size: float, octaves: int) -> torch.Tensor:
    """(..., 4) pixel boxes -> centre and size as fractions of the image, with their Fourier features:
    (..., 4 * (1 + 2 * octaves))."""
    x0, y0, x1, y1 = (boxes / image_size).unbind(-1)
    return fourier_features(torch.stack([(x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0], dim=-1), octaves)


def displacement_features(boxes: torch.Tensor, image_size: float, octaves: int) -> torch.Tensor:
    """(B, N, 4) pixel boxes, reference first -> (B, N - 1, 2 * (1 + 2 * octaves)): each object's box-centre
    displacement from the reference's, as fractions of the image, with its Fourier features (the evaluation's
    displacement baseline, ``advae_hub.eval.features.displacement_features``, in the policy's frame)."""
    centre = (boxes[..., :2] + boxes[..., 2:]) / (2 * image_size)
    return fourier_features(centre[:, 1:] - centre[:, :1], octaves)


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


class ADVAEACTPolicy(ACTPolicy):
    config_class = ADVAEACTConfig
    name = "advae_act"

    def __init__(self, config: ADVAEACTConfig, **kwargs):
        encoder = None
        if config.relation_pathway:
            if config.pair_features == "encoder_embedding":
                encoder = _pair_encoder(config)
                d = encoder.fc_mu.out_features
            else:
                d = 2 * (1 + 2 * config.box_frequencies)
            env_dim = d * config.act_reads_pair_features + 4 * (1 + 2 * config.box_frequencies)
            config.image_key = config.image_key or next(iter(config.image_features), None)
            if config.image_key is None:
                raise ConfigError(
                    "advae_act with a relation pathway needs a camera image feature (pair crops are cut "
                    "from it and boxes are measured in its pixels)"
                )
            if not config.act_sees_images:  # ACT gets no ResNet stream; the image only feeds the pair encoder
                config.input_features = {
                    k: f for k, f in config.input_features.items() if f.type is not FeatureType.VISUAL
                }
        elif config.instruct_pixels_only:
            env_dim = len(RELATIONS)
        if not config.relation_pathway and config.pixels_backbone == "encoder":
            encoder = _pair_encoder(config)
        if config.relation_pathway or config.instruct_pixels_only:
            config.input_features[OBS_ENV_STATE] = PolicyFeature(type=FeatureType.ENV, shape=(env_dim,))
        super().__init__(config, **kwargs)
        if config.relation_pathway:
            if encoder is not None:
                self.pair_encoder = encoder
                self.crop = ADVAEConfig.from_dict(config.encoder_arch).crop  # the encoder's own preprocessing
                if config.freeze_encoder:
                    self.pair_encoder.requires_grad_(False)
            if config.object_selection == "head":
                self.selection_head = RelationSelectionHead(d + len(RELATIONS), config.head_hidden)
        elif config.image_features:
            if config.pixels_backbone == "resnet18-bn":
                _trainable_batchnorm(self.model.backbone)
            elif config.pixels_backbone == "encoder":
                self.model.backbone = EncoderFeatureMap(encoder.features, trainable=not config.freeze_encoder)
                self.model.encoder_img_feat_input_proj = nn.Conv2d(
                    config.encoder_arch["hidden_dims"][-1], config.dim_model, 1
                )
        self.last_selection: torch.Tensor | None = None  # (B,) head's pick of the latest inference pass
        self.held_selection: torch.Tensor | None = None  # (B,) the episode's pick, with hold_selection
        self.selection_calibrated = False  # a loaded policy carries its head's statistics (from_pretrained sets it)

    def reset(self):
        super().reset()
        self.last_selection = None
        self.held_selection = None

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, config=None, **kwargs):
        from lerobot.configs.policies import PreTrainedConfig

        # The checkpoint holds the encoder's weights: build it from encoder_arch, do not fetch `encoder`.
        config = config or PreTrainedConfig.from_pretrained(
            pretrained_name_or_path, **{k: v for k, v in kwargs.items() if k in ("revision",)}
        )
        config.encoder = None
        saved = Path(pretrained_name_or_path) / "config.json"
        if saved.is_file():  # saved before a field existed: keep the behaviour the policy was trained with
            fields = json.loads(saved.read_text())
            for name, value in SAVED_BEFORE.items():
                if name not in fields:
                    setattr(config, name, value)
        policy = super().from_pretrained(pretrained_name_or_path, *args, config=config, **kwargs)
        policy.selection_calibrated = True
        return policy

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

    # ---- relation pathway -------------------------------------------------------------------------------
    def _instruction(self, batch, b: int, device) -> torch.Tensor:
        """(B, 4) one-hot of the relation each instruction names."""
        tasks = batch.get("task")
        if tasks is None:
            raise ValueError("advae_act needs the instruction (batch['task']) to know which relation to select")
        tasks = [tasks] * b if isinstance(tasks, str) else list(tasks)
        return F.one_hot(torch.tensor([relation_of_task(t) for t in tasks], device=device), len(RELATIONS)).float()

    def _pair_features(self, batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
        """(pair features (B, N - 1, d), boxes (B, N, 4), visible (B, N), image side in pixels) of a batch."""
        cfg = self.config
        images = batch[cfg.image_key]
        b, size = images.shape[0], float(images.shape[-1])
        boxes = batch[cfg.boxes_feature].reshape(b, cfg.n_objects, 4).float()
        if cfg.pair_features == "encoder_embedding":
            # On the batch's device. An object the arm hides has the box (-1, -1, -1, -1): its pair crop is zero.
            _, pairs, visible = scene_crops(images.float(), boxes, self.crop, allow_hidden=True)
            self.pair_encoder.train(self.training and not cfg.freeze_encoder)
            with torch.set_grad_enabled(self.training and not cfg.freeze_encoder):
                mu, _ = self.pair_encoder(pairs.flatten(0, 1))
            return mu.view(b, cfg.n_objects - 1, -1), boxes, visible, size
        visible = (boxes >= 0).all(-1)
        return (
            displacement_features(boxes, size, cfg.box_frequencies) * pair_visibility(visible)[..., None],
            boxes,
            visible,
            size,
        )  # hidden: zeros, as crops

    @torch.no_grad()
    def calibrate_selection(self, batches) -> None:
        """Standardise the selection head's pair features with their mean and standard deviation over the visible
        pairs of ``batches`` (preprocessed training frames), as the evaluation standardises its heads on the
        training scenes: the encoder's e_ij live at its own scale (an HSIC-trained one at a small one), and an
        unstandardised head barely learns from them in a policy's few thousand steps. ``train_policy`` calls it
        on training frames before the first step; a policy trained by another loop calibrates on its first batch."""
        if not hasattr(self, "selection_head"):
            return
        was_training, feats = self.training, []
        self.eval()
        for batch in batches:
            e, _, visible, _ = self._pair_features(batch)
            feats.append(e[pair_visibility(visible)].float())
        self.train(was_training)
        x = torch.cat(feats)
        if len(x) < 2:
            raise ValueError("calibrate_selection needs at least two visible reference-object pairs")
        head, d = self.selection_head, x.shape[1]
        head.mean[:d], head.std[:d] = x.mean(0), x.std(0).clamp_min(1e-6)  # the instruction's one-hot stays as is
        self.selection_calibrated = True

    def _relations(self, batch) -> tuple[dict, torch.Tensor | None]:
        """The batch with ACT's environment state filled in, and the selection energies (None without a head)."""
        cfg = self.config
        batch = dict(batch)
        if not cfg.relation_pathway:
            if cfg.instruct_pixels_only:
                b = batch[OBS_STATE].shape[0]
                batch[OBS_ENV_STATE] = self._instruction(batch, b, batch[OBS_STATE].device)
            return batch, None
        e, boxes, visible, size = self._pair_features(batch)
        b = e.shape[0]
        feats = box_features(boxes[:, 1:], size, cfg.box_frequencies)
        if cfg.act_reads_pair_features:
            feats = torch.cat([e, feats], dim=-1)
        target = batch.get(cfg.target_feature)
        if cfg.object_selection == "oracle" and target is None:
            raise ValueError(
                f"an oracle advae_act policy reads the instructed object from batch[{cfg.target_feature!r}] "
                "(layout index, 1..): the environment must supply it at inference too"
            )
        energies = None
        if cfg.object_selection == "head":
            rel = self._instruction(batch, b, e.device)
            energies = mask_hidden(
                self.selection_head(torch.cat([e, rel[:, None].expand(-1, e.shape[1], -1)], dim=-1)), visible
            )
        head_pick = energies.detach().argmax(-1) if energies is not None else None
        if cfg.object_selection == "oracle" or (cfg.act_input == "target" and self.training and target is not None):
            pick = target.reshape(-1).long().to(e.device).sub(1).clamp_min(0)  # the instructed / demonstrated object
        else:
            pick = head_pick
            if cfg.hold_selection and not self.training and pick is not None:
                if self.held_selection is None or self.held_selection.shape != pick.shape:
                    self.held_selection = pick
                pick = head_pick = self.held_selection
        w = (
            energies.softmax(-1)
            if energies is not None and cfg.act_input == "soft"
            else F.one_hot(pick, cfg.n_objects - 1).to(feats.dtype)
        )
        self.last_selection = (pick if head_pick is None else head_pick) + 1
        batch[OBS_ENV_STATE] = (w[..., None] * feats).sum(1)
        return batch, energies

    def predict_action_chunk(self, batch):
        batch, _ = self._relations(batch)
        return super().predict_action_chunk(batch)

    @torch.no_grad()
    def select_object(self, batch) -> torch.Tensor:
        """The index (into the layout, 1..) of the object the head (or the oracle) selects for the instruction.
        With ``hold_selection`` it is the episode's first pick until ``reset()``."""
        if not self.config.relation_pathway:
            raise ValueError(
                "this is a pixels-only advae_act policy (object_selection='none'): it has no selection head and "
                "selects no object"
            )
        self._relations(batch)
        return self.last_selection

    def forward(self, batch):
        if self.training and not self.selection_calibrated and hasattr(self, "selection_head"):
            self.calibrate_selection([batch])
        batch, energies = self._relations(batch)
        loss, info = super().forward(batch)
        if energies is None:
            return loss, info
        target = batch.get(self.config.target_feature)
        if target is not None:
            t = target.reshape(-1).long() - 1  # layout index 1.. -> position among the non-reference objects
            # no target (-1), or a hidden one (no evidence in the frame, a masked energy): no selection loss
            keep = (t >= 0) & torch.isfinite(energies.gather(1, t.clamp_min(0)[:, None]))[:, 0]
            if keep.any():
                ce = F.cross_entropy(energies[keep], t[keep])
                loss = loss + self.config.selection_weight * ce
                info["selection_loss"] = ce.item()
                info["selection_accuracy"] = (energies[keep].argmax(-1) == t[keep]).float().mean().item()
        return loss, info


def mask_hidden(energies: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """Selection energies (B, N - 1) with the objects the frame does not show masked out of the softmax: an
    object whose box is empty (the arm in front of it), or every object when the reference is hidden. A scene
    with no visible pair keeps its energies (nothing to choose among: the head's prior decides)."""
    pair_ok = pair_visibility(visible)
    pair_ok = pair_ok | ~pair_ok.any(1, keepdim=True)
    return energies.masked_fill(~pair_ok, float("-inf"))


def _pair_encoder(config: ADVAEACTConfig):
    from ...models.modeling_advae import Encoder, RelationAutoencoder

    if config.encoder:
        model = RelationAutoencoder.from_pretrained(config.encoder)
        config.encoder_arch = {k: getattr(model.config, k) for k in ("image_size", "in_channels", "latent_dim")} | {
            "hidden_dims": list(model.config.hidden_dims),
            "crop": model.config.crop.to_dict(),
        }
        return model.pair_encoder
    if not config.encoder_arch:
        raise ConfigError(
            "advae_act needs `encoder` (a zoo name, directory or Hub id) or `encoder_arch` from a saved policy"
        )
    return Encoder(ADVAEConfig(**config.encoder_arch))

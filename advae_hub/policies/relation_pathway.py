"""The relation pathway, one part any LeRobot policy can take: pair crops of the scene's reference-object pairs,
the (frozen) ADVAE pair encoder, the relation-selection head that scores them for the instructed relation, and
the selected object's features, which become the policy's environment state (``observation.environment_state``).

``RelationPathwayMixin`` goes in front of a LeRobot policy class (``class P(RelationPathwayMixin, ACTPolicy)``):
``_relation_env_dim`` sizes the environment state before the policy is built, ``_setup_relation_pathway``
registers the encoder and head after, ``_relations(batch)`` fills the environment state (and, for a policy that
acts in the selected object's frame, that frame's anchor), and ``_selection_loss`` adds the head's
cross-entropy on the demonstrated target. The modules stay attributes of the policy itself (``pair_encoder``,
``selection_head``), so saved weights keep their names. ``advae_act`` (ACT) and ``advae_diffusion`` (Diffusion
Policy) are built this way.

The config fields it reads are ``RelationPathwayConfig``'s, which both policies' configs mix in, and ACT's
``act_input`` / ``act_reads_pair_features`` where present (a policy without them is teacher-forced on the
demonstrated target and reads the box alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from ..data.crops import pair_visibility, scene_crops, visible_boxes
from ..errors import ConfigError
from ..models.configuration_advae import ADVAEConfig
from ..models.heads import RelationSelectionHead
from ..sim.layout import RELATIONS

ACTION_SPACES = ("joint", "object_ee")
OBJECT_SELECTIONS = ("head", "oracle", "none")
PAIR_FEATURES = ("encoder_embedding", "box_displacement")
EE_ACTION_DIM = 5  # end-effector target: x, y, z, top-down yaw, gripper (robot.env.EE_DIM)
# A frozen pair encoder's e_ij of a frame, computed once and carried in the batch (``pair_embeddings``): a policy
# reads them instead of cutting and encoding the pair crops again at every training step.
PAIR_EMBEDDINGS = "observation.pair_embeddings"


@dataclass
class RelationPathwayConfig:
    """The relation pathway's settings, one set for every policy that takes the pathway: mixed in before the
    LeRobot config class (``class ADVAEDiffusionConfig(RelationPathwayConfig, DiffusionConfig)``), whose
    ``__post_init__`` calls ``check_relation_pathway``.

    Relation pathway:
        object_selection: who picks the object whose features the policy reads: ``head`` (the relation head scores
            the pair features for the instructed relation), ``oracle`` (the instructed object, from
            ``target_feature``) or, where the policy has a pixels-only baseline, ``none``.
        pair_features: ``encoder_embedding`` (the pair encoder's e_ij) or ``box_displacement`` (box-centre
            displacements, no encoder), what the head scores.
        action_space: ``joint`` (7 joint targets and the gripper) or ``object_ee`` (end-effector targets relative to
            the selected object, reached by inverse kinematics).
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
        box_frequencies: octaves of the selected object's box's Fourier features.
        image_key: the camera feature the pair crops are cut from; filled in when the policy is first built.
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

    @property
    def relation_pathway(self) -> bool:
        """Whether the policy has the relation pathway: every ``object_selection`` but ``none`` (the pixels-only
        baseline of a policy that has one)."""
        return self.object_selection != "none"

    def check_relation_pathway(self, selections: tuple[str, ...] = OBJECT_SELECTIONS) -> None:
        """Refuse settings the pathway cannot run (``selections``: the ``object_selection`` values the policy
        takes), and keep an object-frame policy's actions unnormalised (it scales them itself)."""
        for name, allowed in (("object_selection", selections), ("pair_features", PAIR_FEATURES)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{self.type}'s {name} must be one of {allowed}, got {getattr(self, name)!r}")
        if (
            self.relation_pathway
            and self.pair_features == "encoder_embedding"
            and not (self.encoder or self.encoder_arch)
        ):
            baseline = ", and the pixels-only baseline is object_selection='none'" if "none" in selections else ""
            raise ConfigError(
                f"{self.type} with pair_features='encoder_embedding' needs `encoder` (a zoo name, directory or Hub "
                f"id); pair_features='box_displacement' needs none{baseline}"
            )
        check_action_space(self)
        if self.action_space == "object_ee":
            self.normalization_mapping = {**self.normalization_mapping, "ACTION": NormalizationMode.IDENTITY}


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


def mask_hidden(energies: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """Selection energies (B, N - 1) with the objects the frame does not show masked out of the softmax: an
    object whose box is empty (the arm in front of it), or every object when the reference is hidden. A scene
    with no visible pair keeps its energies (nothing to choose among: the head's prior decides)."""
    pair_ok = pair_visibility(visible)
    pair_ok = pair_ok | ~pair_ok.any(1, keepdim=True)
    return energies.masked_fill(~pair_ok, float("-inf"))


def pair_encoder_of(config):
    """The pair encoder a config names (``encoder``: zoo name, directory or Hub id), recording its architecture in
    ``config.encoder_arch`` so a saved policy rebuilds it without the original; or one built from
    ``encoder_arch`` alone (its weights then come from the policy's checkpoint)."""
    from ..models.modeling_advae import Encoder, RelationAutoencoder

    if config.encoder:
        model = RelationAutoencoder.from_pretrained(config.encoder)
        config.encoder_arch = {k: getattr(model.config, k) for k in ("image_size", "in_channels", "latent_dim")} | {
            "hidden_dims": list(model.config.hidden_dims),
            "crop": model.config.crop.to_dict(),
        }
        return model.pair_encoder
    if not config.encoder_arch:
        raise ConfigError(
            f"{config.type} needs `encoder` (a zoo name, directory or Hub id) or `encoder_arch` from a saved policy"
        )
    return Encoder(ADVAEConfig(**config.encoder_arch))


def check_action_space(config) -> None:
    if config.action_space not in ACTION_SPACES:
        raise ConfigError(f"action_space must be one of {ACTION_SPACES}, got {config.action_space!r}")
    if config.action_space == "object_ee" and config.object_selection == "none":
        raise ConfigError(
            "action_space='object_ee' acts in the frame of the selected object, and object_selection='none' selects "
            "none: use object_selection head or oracle, or action_space='joint'"
        )


class RelationPathwayMixin:
    """The relation pathway's methods for a LeRobot policy (see the module docstring)."""

    # ---- construction -----------------------------------------------------------------------------------
    @staticmethod
    def _relation_env_dim(config) -> tuple[int, object]:
        """(environment-state size, pair encoder or None) of a config's relation pathway; also fixes the image key
        and, for ``action_space='object_ee'``, the action feature. Call before the policy class's __init__."""
        check_action_space(config)
        encoder = None
        if config.pair_features == "encoder_embedding":
            encoder = pair_encoder_of(config)
            d = encoder.fc_mu.out_features
        else:
            d = 2 * (1 + 2 * config.box_frequencies)
        config.image_key = config.image_key or next(iter(config.image_features), None)
        if config.image_key is None:
            raise ConfigError(
                f"{config.type} with a relation pathway needs a camera image feature (pair crops are cut from it and "
                "boxes are measured in its pixels)"
            )
        if config.action_space == "object_ee":
            config.output_features = dict(config.output_features) | {
                ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(EE_ACTION_DIM,))
            }
        reads_pairs = getattr(config, "act_reads_pair_features", False)
        return d * reads_pairs + 4 * (1 + 2 * config.box_frequencies), encoder

    def _setup_relation_pathway(self, config, encoder) -> None:
        if encoder is not None:
            self.pair_encoder = encoder
            self.crop = ADVAEConfig.from_dict(config.encoder_arch).crop  # the encoder's own preprocessing
            if config.freeze_encoder:
                self.pair_encoder.requires_grad_(False)
        if config.object_selection == "head":
            d = encoder.fc_mu.out_features if encoder is not None else 2 * (1 + 2 * config.box_frequencies)
            self.selection_head = RelationSelectionHead(d + len(RELATIONS), config.head_hidden)
        if config.action_space == "object_ee":
            from .object_frame import ObjectFrame

            if not config.object_frame:
                config.object_frame = ObjectFrame.of_env().to_dict()  # the default arm scene's robot and camera
            self.object_frame = ObjectFrame.from_dict(config.object_frame)
        self._reset_relation_state()
        self.selection_calibrated = False  # a loaded policy carries its head's statistics (from_pretrained sets it)

    def reset(self):
        super().reset()
        self._reset_relation_state()

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *args, config=None, **kwargs):
        policy = super().from_pretrained(
            pretrained_name_or_path, *args, config=cls._saved_config(pretrained_name_or_path, config, kwargs), **kwargs
        )
        policy.selection_calibrated = True  # the checkpoint carries the head's statistics
        return policy

    @classmethod
    def _saved_config(cls, pretrained_name_or_path, config, kwargs):
        """The saved policy's config, with ``encoder`` dropped: the checkpoint holds the encoder's weights, so it is
        built from ``encoder_arch`` and not fetched."""
        from lerobot.configs.policies import PreTrainedConfig

        config = config or PreTrainedConfig.from_pretrained(
            pretrained_name_or_path, **{k: v for k, v in kwargs.items() if k in ("revision",)}
        )
        config.encoder = None
        return config

    def _reset_relation_state(self) -> None:
        self.last_selection: torch.Tensor | None = None  # (B,) head's pick of the latest inference pass
        self.held_selection: torch.Tensor | None = None  # (B,) the episode's pick, with hold_selection
        self.anchor: torch.Tensor | None = None  # (B, 2) the selected object's place (action_space object_ee)

    # ---- features ---------------------------------------------------------------------------------------
    def _instruction(self, batch, b: int, device) -> torch.Tensor:
        """(B, 4) one-hot of the relation each instruction names."""
        tasks = batch.get("task")
        if tasks is None:
            raise ValueError(
                f"{self.config.type} needs the instruction (batch['task']) to know which relation to select"
            )
        tasks = [tasks] * b if isinstance(tasks, str) else list(tasks)
        if len(tasks) != b:  # a batch of observation windows: one instruction per window
            tasks = [t for t in tasks for _ in range(b // len(tasks))]
        return F.one_hot(torch.tensor([relation_of_task(t) for t in tasks], device=device), len(RELATIONS)).float()

    def _pair_features(self, batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float]:
        """(pair features (B, N - 1, d), boxes (B, N, 4), visible (B, N), image side in pixels) of a batch; a frozen
        encoder's features come from ``batch[PAIR_EMBEDDINGS]`` where ``pair_embeddings`` put them."""
        cfg = self.config
        images = batch[cfg.image_key]
        b, size = images.shape[0], float(images.shape[-1])
        boxes = batch[cfg.boxes_feature].reshape(b, cfg.n_objects, 4).float()
        if cfg.pair_features == "encoder_embedding" and cfg.freeze_encoder and PAIR_EMBEDDINGS in batch:
            # the boxes were checked when the embeddings were computed; hidden objects carry the marker
            return batch[PAIR_EMBEDDINGS].view(b, cfg.n_objects - 1, -1), boxes, visible_boxes(boxes), size
        if cfg.pair_features == "encoder_embedding":
            # On the batch's device. An object the arm hides has the box (-1, -1, -1, -1): its pair crop is zero.
            _, pairs, visible = scene_crops(images.float(), boxes, self.crop, allow_hidden=True)
            self.pair_encoder.train(self.training and not cfg.freeze_encoder)
            with torch.set_grad_enabled(self.training and not cfg.freeze_encoder):
                mu, _ = self.pair_encoder(pairs.flatten(0, 1))
            return mu.view(b, cfg.n_objects - 1, -1), boxes, visible, size
        visible = visible_boxes(boxes)
        return (
            displacement_features(boxes, size, cfg.box_frequencies) * pair_visibility(visible)[..., None],
            boxes,
            visible,
            size,
        )  # hidden: zeros, as crops

    @torch.no_grad()
    def pair_embeddings(self, batch) -> torch.Tensor | None:
        """The frozen pair encoder's e_ij of a preprocessed batch, shaped as its frames ((B, N - 1, d), or
        (B, T, N - 1, d) for windows of T frames), to store beside the frames as ``PAIR_EMBEDDINGS``; None where
        the features are not a frozen encoder's (no encoder, as the pixels-only baseline; a fine-tuned encoder's
        change at every step)."""
        cfg = self.config
        if getattr(self, "pair_encoder", None) is None or not cfg.freeze_encoder:
            return None
        frames = self._frames({k: v for k, v in batch.items() if k != PAIR_EMBEDDINGS})
        e = self._pair_features(frames)[0]
        lead = batch[cfg.image_key].shape[: batch[cfg.image_key].ndim - 3]  # (B,) or (B, T)
        return e.reshape(*lead, *e.shape[1:])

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
            e, _, visible, _ = self._pair_features(self._frames(batch))
            feats.append(e[pair_visibility(visible)].float())
        self.train(was_training)
        x = torch.cat(feats)
        if len(x) < 2:
            raise ValueError("calibrate_selection needs at least two visible reference-object pairs")
        self.selection_head.standardize_on(x)  # the instruction's one-hot stays as is
        self.selection_calibrated = True

    def _frames(self, batch) -> dict:
        """A batch whose observations are single frames (B, ...): a policy that reads windows of observations
        (Diffusion Policy) passes the window's last frame."""
        return batch

    # ---- selection --------------------------------------------------------------------------------------
    def _relations(self, batch) -> tuple[dict, torch.Tensor | None]:
        """The batch with the environment state filled in (and ``self.anchor`` set for ``object_ee``), and the
        selection energies (None without a head)."""
        cfg = self.config
        batch = dict(batch)
        if not cfg.relation_pathway:
            if getattr(cfg, "instruct_pixels_only", False):
                b = batch[OBS_STATE].shape[0]
                batch[OBS_ENV_STATE] = self._instruction(batch, b, batch[OBS_STATE].device)
            return batch, None
        act_input = getattr(cfg, "act_input", "target")
        e, boxes, visible, size = self._pair_features(batch)
        b = e.shape[0]
        feats = box_features(boxes[:, 1:], size, cfg.box_frequencies)
        if getattr(cfg, "act_reads_pair_features", False):
            feats = torch.cat([e, feats], dim=-1)
        target = batch.get(cfg.target_feature)
        if cfg.object_selection == "oracle" and target is None:
            raise ValueError(
                f"an oracle {cfg.type} policy reads the instructed object from batch[{cfg.target_feature!r}] "
                "(layout index, 1..): the environment must supply it at inference too"
            )
        energies = None
        if cfg.object_selection == "head":
            rel = self._instruction(batch, b, e.device)
            energies = mask_hidden(
                self.selection_head(torch.cat([e, rel[:, None].expand(-1, e.shape[1], -1)], dim=-1)), visible
            )
        head_pick = energies.detach().argmax(-1) if energies is not None else None
        if cfg.object_selection == "oracle" or (act_input == "target" and self.training and target is not None):
            pick = target.reshape(-1).long().to(e.device).sub(1).clamp_min(0)  # the instructed / demonstrated object
        else:
            pick = head_pick
            if cfg.hold_selection and not self.training and pick is not None:
                if self.held_selection is None or self.held_selection.shape != pick.shape:
                    self.held_selection = pick
                pick = head_pick = self.held_selection
        w = (
            energies.softmax(-1)
            if energies is not None and act_input == "soft"
            else F.one_hot(pick, cfg.n_objects - 1).to(feats.dtype)
        )
        self.last_selection = (pick if head_pick is None else head_pick) + 1
        batch[OBS_ENV_STATE] = (w[..., None] * feats).sum(1)
        if cfg.action_space == "object_ee":
            self._place_anchor(boxes[torch.arange(b, device=boxes.device), pick + 1], size)
        return batch, energies

    def _place_anchor(self, box: torch.Tensor, size: float) -> None:
        """The selected object's place from its box in this frame; where the arm hides it, the last place seen
        (in training: no place, and that sample's actions are masked out of the loss by ``_object_actions``)."""
        anchor = self.object_frame.anchor(box.double(), size).to(box.dtype)
        seen = visible_boxes(box)
        if not self.training and self.anchor is not None and self.anchor.shape == anchor.shape:
            anchor = torch.where(seen[:, None], anchor, self.anchor)
        self.anchor, self.anchor_seen = anchor, seen

    def _selection_loss(self, energies: torch.Tensor | None, batch) -> tuple[torch.Tensor | None, dict]:
        """The head's cross-entropy on the demonstrated target (weighted by ``selection_weight``) and its info."""
        target = batch.get(self.config.target_feature)
        if energies is None or target is None:
            return None, {}
        t = target.reshape(-1).long() - 1  # layout index 1.. -> position among the non-reference objects
        # no target (-1), or a hidden one (no evidence in the frame, a masked energy): no selection loss
        keep = (t >= 0) & torch.isfinite(energies.gather(1, t.clamp_min(0)[:, None]))[:, 0]
        if not keep.any():
            return None, {}
        ce = F.cross_entropy(energies[keep], t[keep])
        acc = (energies[keep].argmax(-1) == t[keep]).float().mean().item()
        return self.config.selection_weight * ce, {"selection_loss": ce.item(), "selection_accuracy": acc}

    # ---- actions in the selected object's frame ------------------------------------------------------------
    def _object_actions(self, batch: dict) -> dict:
        """Training batch with its joint-action chunk (B, T, 8) replaced by object-frame end-effector actions (B, T,
        5) about ``self.anchor``; a sample whose target the frame hides has every action marked as padding."""
        if self.config.action_space != "object_ee" or ACTION not in batch:
            return batch
        batch = dict(batch)
        joints = batch[ACTION]
        ee = self.object_frame.end_effector(joints.double())
        batch[ACTION] = self.object_frame.to_object(ee, self.anchor.double()).to(joints.dtype)
        if "action_is_pad" in batch:
            batch["action_is_pad"] = batch["action_is_pad"] | ~self.anchor_seen[:, None]
        return batch

    def _world_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """Predicted object-frame actions (B, T, 5) -> world end-effector targets about ``self.anchor``."""
        if self.config.action_space != "object_ee":
            return actions
        return self.object_frame.to_world(actions.double(), self.anchor.double()).to(actions.dtype)

    @torch.no_grad()
    def select_object(self, batch) -> torch.Tensor:
        """The index (into the layout, 1..) of the object the head (or the oracle) selects for the instruction.
        With ``hold_selection`` it is the episode's first pick until ``reset()``."""
        if not self.config.relation_pathway:
            raise ValueError(
                f"this is a pixels-only {self.config.type} policy (object_selection='none'): it has no selection "
                "head and selects no object"
            )
        self._relations(self._frames(batch))
        return self.last_selection

"""Configuration of the `advae_act` policy: ACT plus the relation pathway (pair encoder + selection head)."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from huggingface_hub.constants import CONFIG_NAME
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.policies.act.configuration_act import ACTConfig

from ...errors import ConfigError
from ..relation_pathway import OBJECT_SELECTIONS, PAIR_FEATURES, RelationPathwayConfig  # noqa: F401  (importable here)

ACT_INPUTS = ("soft", "target")
PIXELS_BACKBONES = ("resnet18", "resnet18-bn", "encoder")
# The values pair_features had before it said where its features come from (still read, with a FutureWarning).
OLD_PAIR_FEATURES = {"embedding": "encoder_embedding", "displacement": "box_displacement"}
# Fields replaced by object_selection: a config.json or a flag with them still works, with a FutureWarning.
DEPRECATED_FIELDS = ("use_relation_embeddings", "selection")


@PreTrainedConfig.register_subclass("advae_act")
@dataclass
class ADVAEACTConfig(RelationPathwayConfig, ACTConfig):
    """ACT with relation embeddings. Defaults are sized to train on CPU and to need no download.

    What ACT acts on:
        object_selection: who picks the one object of the scene whose features ACT reads: ``head`` (the
            relation-selection head scores every reference-object pair's ``pair_features`` for the instructed
            relation), ``oracle`` (no head: the instructed object itself, read from ``target_feature``, which the
            environment must then supply at inference too; perfect selection, so what is left of the gap is
            imitation) or ``none`` (the pixels-only baseline: no relation pathway, no pair embeddings and no
            boxes; plain ACT on the camera image and joint state, see ``instruct_pixels_only`` and
            ``pixels_backbone``).
        pair_features: what describes a reference-object pair to the head (and, with ``act_reads_pair_features``,
            to ACT): ``encoder_embedding`` (the pair encoder's embedding e_ij of the pair's crops) or
            ``box_displacement`` (the reference-to-object box-centre displacement, Table 2's upper bound: no
            encoder at all, it shows what the embeddings add beyond the boxes). The old values ``embedding`` and
            ``displacement`` still read, with a FutureWarning.
        action_space: what ACT predicts: ``joint`` (the demonstrations' 7 joint targets and gripper opening) or
            ``object_ee`` (end-effector targets, x, y and yaw of the top-down tool, its height and the gripper, with
            x and y relative to the selected object's place on the table, which its box and the calibrated camera
            give; the joint targets of the demonstrations become end-effector targets by forward kinematics and the
            environment reaches the predicted ones by inverse kinematics). In the object's frame the grasp is the
            same motion wherever the object stands, whatever its shape, as in CLIPort and Transporter Networks.
        object_frame: the robot's kinematic chain and the camera of ``object_ee``, filled in from the arm scene
            when the policy is first built so a saved policy carries them.
    Relation pathway (object_selection head or oracle):
        encoder: pair encoder to start from (zoo name, directory or Hub id); its pair embeddings of the
            scene's reference-object pairs are scored by the selection head.
        encoder_arch: architecture of that encoder, filled in when the policy is first built so a saved
            policy rebuilds without the original encoder.
        freeze_encoder: keep the encoder's weights fixed (True) or fine-tune them with the policy.
        boxes_feature / target_feature: per-frame object boxes (pixels, reference first) and the index of the
            instructed object (a training label only).
        n_objects: objects per scene, reference included.
        selection_weight: weight of the selection cross-entropy in the loss.
        act_input: which object's features ACT reads: ``target`` (teacher forcing, the default: in training the
            demonstrated target's, at inference the head's pick; imitation and selection learn apart, ACT never
            sees a box blurred between two objects, and the same policy evaluated with
            ``object_selection="oracle"`` is its own oracle row) or ``soft`` (the head's softmax-weighted mix of
            every object's embedding and box, ACT's loss then also trains the head). Chosen on validation layouts
            (reports/policy-study).
        hold_selection: at inference, keep the object the head picks on an episode's first frame for the rest
            of the episode (boxes come in layout order, so the same object is followed from frame to frame) instead
            of picking again every action chunk: once the arm reaches in it hides objects, the instructed one
            among them, and a new pick then sends the arm to another object. ``reset()`` starts a new episode.
            Chosen on validation layouts (README); a policy saved before it existed keeps picking every chunk.
        act_reads_pair_features: ACT also reads the selected object's pair features (its embedding e_ij, or its
            box displacement) beside its box (True), or the box alone (False, the default: where to grasp is in
            the box; an object the demos never picked has pair features ACT never saw, its box does not). Chosen
            on validation layouts (README); a policy saved before it existed reads its pair features.
        head_hidden: width of the selection head.
        box_frequencies: the selected object's box (centre and size, as fractions of the image) reaches ACT
            with sin/cos features at this many octaves (0: the 4 raw numbers). Without them the 4 box numbers
            are drowned by the 128-d embedding and the arm reaches 4-6 cm off; the box is where the grasp goes.
        act_sees_images: also feed the camera image to ACT's own ResNet stream. False (default): ACT acts on
            the joint state and the selected object's embedding and box only (the image reaches the policy
            through the pair encoder): 0.7 M ACT weights instead of 11.9 M with the ResNet18; on 2 CPU cores
            ~14 training steps/s of batch 16 against ~2.6.
        image_key: the camera feature the pair crops are cut from; filled in when the policy is first built.
    Pixels-only baseline (object_selection none):
        instruct_pixels_only: give the baseline the instruction as a one-hot relation (ACT's environment
            state), so it is told what to pick, as the relation policy is; False gives plain ACT.
        pixels_backbone: ACT's image stream: ``resnet18`` (LeRobot's ResNet18, frozen batch-norm, from random
            initialisation: no ImageNet weights offline), ``resnet18-bn`` (the same with trainable batch-norm),
            or ``encoder`` (the conv stack of ``encoder``'s pair encoder on the whole frame: features pretrained on
            these scenes, no boxes; frozen with ``freeze_encoder``).
    Deprecated (replaced by object_selection; a saved config.json or a flag with them still works, with a warning):
        use_relation_embeddings: deprecated, use ``object_selection``: ``false`` is ``object_selection=none`` (the
            pixels-only baseline), ``true`` the relation pathway (``object_selection`` head or oracle).
        selection: deprecated, use ``object_selection``: ``head`` or ``oracle`` is ``object_selection`` head or
            oracle.
    LeRobot's own policy settings (``PreTrainedConfig``, ``ACTConfig``):
        device: where the policy is built, trained and run (``cuda``, ``cuda:0``, ``cpu`` or ``mps``; None, or a
            device that is not there: the best one available).
        use_amp: automatic mixed precision in ``lerobot-train`` and ``lerobot-eval``; ``train-policy`` trains in
            fp32 whatever it says.
        use_peft: the policy is trained with PEFT adapters (``lerobot-train``); ``train-policy`` trains every
            weight that is not frozen.
        push_to_hub / repo_id / private / tags / license: the Hub upload of ``lerobot-train`` (to ``repo_id``,
            private or not, with these tags and licence); ``train-policy`` saves the policy locally only.
        pretrained_path / pretrained_revision: a saved policy (a directory, or a Hub id at that revision) whose
            weights the policy starts from instead of fresh ones.
        optimizer_lr / optimizer_weight_decay: AdamW learning rate (``train_policy`` decays it with its
            ``lr_schedule``) and weight decay.
        optimizer_lr_backbone: learning rate of ACT's own ResNet image stream (``act_sees_images``).
    """

    # The relation pathway's fields are RelationPathwayConfig's (documented above in ACT's terms).
    act_input: str = "target"
    act_reads_pair_features: bool = False
    act_sees_images: bool = False
    instruct_pixels_only: bool = True
    pixels_backbone: str = "resnet18"
    # Deprecated: read into object_selection by __post_init__, then None (a new config.json leaves them out).
    use_relation_embeddings: bool | None = None
    selection: str | None = None

    # ACT, small and offline by default (ResNet18 from scratch; ImageNet weights would need the network).
    # The scripted demos are deterministic, so no CVAE; pre-norm without dropout at lr 1e-3 (cosine-decayed
    # by train_policy) halved the action L1 after 3000 steps against ACT's post-norm, dropout-0.1 defaults.
    pretrained_backbone_weights: str | None = None
    use_vae: bool = False
    pre_norm: bool = True
    dropout: float = 0.0
    chunk_size: int = 10
    n_action_steps: int = 10
    dim_model: int = 128
    n_heads: int = 4
    dim_feedforward: int = 512
    n_encoder_layers: int = 2
    n_decoder_layers: int = 1
    n_vae_encoder_layers: int = 2
    latent_dim: int = 16
    optimizer_lr: float = 1e-3
    optimizer_lr_backbone: float = 3e-4
    # Images stay in [0, 1] (the pair encoder expects that) and boxes stay in pixels.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    def __post_init__(self):
        super().__post_init__()
        self._read_deprecated()
        for name, allowed in (("pixels_backbone", PIXELS_BACKBONES), ("act_input", ACT_INPUTS)):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        self.check_relation_pathway(OBJECT_SELECTIONS)
        if not self.relation_pathway and self.pixels_backbone == "encoder" and not (self.encoder or self.encoder_arch):
            raise ConfigError(
                "pixels_backbone='encoder' needs `encoder` (the zoo encoder whose conv stack reads the frame)"
            )

    def _read_deprecated(self) -> None:
        """Map the fields and values ``object_selection`` and ``pair_features`` replaced onto them (with a
        FutureWarning naming the replacement), so that policies saved with them, and their flags, keep working;
        a deprecated field that contradicts ``object_selection`` is a ConfigError."""
        if self.pair_features in OLD_PAIR_FEATURES:
            new = OLD_PAIR_FEATURES[self.pair_features]
            _deprecated(f"advae_act's pair_features={self.pair_features!r} is deprecated: use pair_features={new!r}")
            self.pair_features = new
        old, implied = {}, None
        if self.selection is not None:
            if self.selection not in ("head", "oracle"):
                raise ConfigError(
                    f"selection (deprecated: use object_selection) must be head or oracle, got {self.selection!r}"
                )
            old["selection"] = self.selection
            # "head" was selection's default, written into every config.json: it says nothing on its own
            implied = "oracle" if self.selection == "oracle" else None
        if self.use_relation_embeddings is not None:
            old["use_relation_embeddings"] = self.use_relation_embeddings
            if not self.use_relation_embeddings:
                implied = "none"  # the pixels-only baseline, whatever selection said (it ignored selection)
        if not old:
            return
        given = ", ".join(f"{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in old.items())
        if implied is not None and self.object_selection not in ("head", implied):
            # object_selection is not its default: it was given, and the deprecated fields say otherwise
            raise ConfigError(
                f"advae_act got object_selection={self.object_selection} and the deprecated {given}, which means "
                f"object_selection={implied}: give object_selection alone, without {' or '.join(old)}"
            )
        if self.use_relation_embeddings and self.object_selection == "none":
            raise ConfigError(
                "advae_act got object_selection=none (the pixels-only baseline) and the deprecated "
                f"{given} (the relation pathway): give object_selection alone, without {' or '.join(old)}"
            )
        if implied is not None:
            self.object_selection = implied
        _deprecated(
            f"advae_act's {given} is deprecated: use object_selection={self.object_selection} "
            f"(one of {'/'.join(OBJECT_SELECTIONS)}; none is the pixels-only baseline)"
        )
        self.use_relation_embeddings = self.selection = None

    def _save_pretrained(self, save_directory: Path) -> None:
        """LeRobot's config.json, without the deprecated fields (None once read)."""
        super()._save_pretrained(save_directory)
        path = Path(save_directory) / CONFIG_NAME
        saved = json.loads(path.read_text())
        for name in DEPRECATED_FIELDS:
            if saved.get(name, 0) is None:
                del saved[name]
        path.write_text(json.dumps(saved, indent=4))


def _deprecated(message: str) -> None:
    warnings.warn(message, FutureWarning, stacklevel=5)

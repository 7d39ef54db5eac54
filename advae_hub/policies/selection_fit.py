"""Fitting a relation policy's selection head on labelled arm-camera scenes as well as its demonstrations.

A policy's head learns which object an instruction names from its demonstrations alone: one labelled choice per
layout, a few hundred layouts. Relation labels need no demonstration: any layout of the demo set's objects,
rendered once from the arm's camera with the arm at home, labels all four relations (``compute_relations``).
``fit_selection_head`` fits a fresh head on the demos' frames plus ``scenes`` such layouts, drawn from the demo
recipe's own object family (so a condition's unseen objects stay unseen), with early stopping on held-out
scenes, and puts it in the policy. The encoder stays frozen and ACT is untouched: a policy that is
teacher-forced on the demonstrated object (``act_input='target'``) trains ACT and head independently, so
``refit_selection_head`` turns a trained policy into one with the refitted head without retraining it.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..errors import ConfigError
from ..sim.layout import RELATIONS, compute_relations, sample_layout, scene_rng

HEAD_FIT_FILE = "selection_fit.json"


@dataclass(frozen=True)
class SelectionFitConfig:
    """Attributes:
    scenes: labelled arm-camera scenes of the demo recipe's objects (0: the demos' frames alone).
    scene_seed: their layouts derive from (scene_seed, scene index); kept apart from the demo sets' seeds and the
        study's layout bases.
    frames_per_episode: demonstration frames per successful episode, evenly spaced.
    holdout: share of scenes and episodes held out for early stopping.
    epochs / lr / weight_decay / batch_scenes: the head's Adam fit (``eval.selection.fit_selector``).
    seed: the head's initialisation and batch order.
    """

    scenes: int = 1500
    scene_seed: int = 7000
    frames_per_episode: int = 10
    holdout: float = 0.2
    epochs: int = 60
    lr: float = 1e-3
    weight_decay: float = 1e-4
    batch_scenes: int = 32
    seed: int = 0

    def __post_init__(self):
        if self.scenes < 0 or self.frames_per_episode < 1 or self.epochs < 1 or self.batch_scenes < 1:
            raise ConfigError("scenes must be >= 0; frames_per_episode, epochs and batch_scenes >= 1")
        if not 0 < self.holdout < 1:
            raise ConfigError(f"holdout must be in (0, 1), got {self.holdout}")


@dataclass
class RefitHeadConfig:
    """``advae-hub refit-head``: a copy of a trained relation policy with its head refitted.

    policy: the trained policy's directory (``train-policy`` or the study wrote it).
    output_dir: where the copy goes (written atomically).
    episodes: the demo set the policy was trained on (``name`` or ``name@version``): its frames, and the object
        family its labelled scenes are drawn from.
    episodes_root: that demo set's directory (default: the advae_hub cache).
    fit: the head's fit.
    """

    policy: str
    output_dir: str
    episodes: str
    episodes_root: str | None = None
    fit: SelectionFitConfig = field(default_factory=SelectionFitConfig)


def _embeddings(policy, pre, frame: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(pair features (N - 1, d), visible pairs (N - 1,)) of one unbatched frame, through the policy's
    preprocessor and frozen encoder."""
    from ..data.crops import pair_visibility

    batch = pre(frame)
    with torch.no_grad():
        e, _, visible, _ = policy._pair_features(batch)
    return e[0].float(), pair_visibility(visible)[0]


def labelled_scenes(policy, pre, recipe, cfg: SelectionFitConfig, env=None, progress: bool = False):
    """(features (S, N - 1, d), targets (S, 4): the object each relation names, 0-based among the non-reference
    objects) of ``cfg.scenes`` layouts of ``recipe``'s scene, rendered with the arm at home. Scenes where the arm
    hides an object are skipped."""
    from ..policies.evaluation import observation_batch
    from ..robot.env import TabletopArmEnv
    from ..robot.episodes import task_string
    from ..utils.progress import progress_bar

    env = env if env is not None and env.cfg == recipe.env else TabletopArmEnv(recipe.env)
    feats, targets = [], []
    for k in progress_bar(range(cfg.scenes), desc="selection scenes", unit="scene", disable=not progress):
        layout = sample_layout(recipe.env.scene, scene_rng(cfg.scene_seed, k))
        obs = env.reset(layout)
        e, ok = _embeddings(policy, pre, observation_batch(obs, task_string(RELATIONS[0])))
        if not bool(ok.all()):
            continue
        feats.append(e)
        targets.append(compute_relations(recipe.env.scene, layout).target - 1)
    if not feats:
        return torch.zeros(0), np.zeros((0, len(RELATIONS)), dtype=np.int64)
    return torch.stack(feats), np.stack(targets).astype(np.int64)


def demo_frames(policy, pre, episodes, frames_per_episode: int):
    """(features (F, N - 1, d), relation index (F,), target (F,), episode (F,)) of evenly spaced frames of the
    successful episodes, where the demonstrated object is visible."""
    from ..policies.relation_pathway import relation_of_task

    ds = episodes.lerobot
    index = ds.meta.episodes
    feats, rels, targets, groups = [], [], [], []
    for ep in episodes.successful_episodes():
        a, z = int(index["dataset_from_index"][ep]), int(index["dataset_to_index"][ep])
        for i in np.unique(np.linspace(a, z - 1, frames_per_episode).astype(int)):
            item = ds[int(i)]
            t = int(item["observation.target_index"].reshape(-1)[0]) - 1
            e, ok = _embeddings(policy, pre, {k: v for k, v in item.items() if k != "observation.target_index"})
            if t < 0 or not bool(ok[t]):
                continue
            feats.append(e)
            rels.append(relation_of_task(item["task"]))
            targets.append(t)
            groups.append(ep)
    return torch.stack(feats), np.asarray(rels), np.asarray(targets), np.asarray(groups)


def fit_selection_head(
    policy, pre, episodes, cfg: SelectionFitConfig | None = None, env=None, progress: bool = False
) -> dict:
    """Fit a fresh selection head of ``policy`` (an ``advae_act`` / ``advae_diffusion`` with ``object_selection=
    'head'``) on ``episodes``' frames and ``cfg.scenes`` labelled scenes of their recipe, and put it in the policy
    (standardisation statistics included). Returns the fit's record: rows, scenes and held-out accuracy."""
    from ..eval.selection import FitConfig, FrozenSelector, fit_selector
    from ..models.heads import RelationSelectionHead

    cfg = cfg or SelectionFitConfig()
    if not hasattr(policy, "selection_head"):
        raise ConfigError("fit_selection_head needs a policy with a selection head (object_selection='head')")
    if getattr(policy.config, "act_input", "target") != "target":
        raise ConfigError(
            "fit_selection_head replaces the head of a policy whose ACT was teacher-forced on the demonstrated "
            f"object (act_input='target'); this one has act_input={policy.config.act_input!r}, so its ACT was "
            "trained on its own head's picks: retrain it instead"
        )
    policy.eval()
    n_rel = len(RELATIONS)
    de, dr, dt, dg = demo_frames(policy, pre, episodes, cfg.frames_per_episode)
    se, st = labelled_scenes(policy, pre, episodes.recipe, cfg, env, progress)
    # one row per (frame, relation): a demo frame names one relation, a scene all four
    feats = torch.cat([de, se.repeat_interleave(n_rel, 0)]) if len(se) else de
    rels = np.concatenate([dr, np.tile(np.arange(n_rel), len(se))])
    targets = np.concatenate([dt, st.reshape(-1)])
    groups = np.concatenate([dg, np.repeat(np.arange(len(se)) + int(dg.max()) + 1, n_rel)])
    x = torch.cat([feats, F.one_hot(torch.as_tensor(rels), n_rel).float()[:, None].expand(-1, feats.shape[1], -1)], -1)
    held = np.random.default_rng(cfg.seed).random(int(groups.max()) + 1) < cfg.holdout
    fit_rows, stop_rows = np.flatnonzero(~held[groups]), np.flatnonzero(held[groups])
    torch.manual_seed(cfg.seed)
    head = RelationSelectionHead(feats.shape[-1] + n_rel, policy.config.head_hidden)
    head.standardize_on(feats[torch.as_tensor(fit_rows)].flatten(0, 1))  # the one-hot stays as is
    fit = FitConfig(epochs=cfg.epochs, batch_scenes=cfg.batch_scenes, lr=cfg.lr, weight_decay=cfg.weight_decay)
    model, info = fit_selector(FrozenSelector(head), lambda rows: x[rows], targets, fit_rows, stop_rows, fit, cfg.seed)
    policy.selection_head.load_state_dict(model.head.state_dict())
    policy.selection_calibrated = True
    return {
        "config": asdict(cfg),
        "demo_frames": len(de),
        "scenes": len(se),
        "rows": len(x),
        "holdout_accuracy": info["val_accuracy"],
        "episodes": f"{episodes.recipe.name}@{episodes.recipe.version}",
    }


def refit_selection_head(
    policy_dir: str | Path,
    output_dir: str | Path,
    episodes,
    cfg: SelectionFitConfig | None = None,
    env=None,
    progress: bool = False,
) -> Path:
    """A copy of the trained policy in ``policy_dir`` with its head refitted by ``fit_selection_head``, written
    atomically to ``output_dir`` (its record in ``selection_fit.json``)."""
    from ..utils.io import atomic_dir_write
    from .training import load_policy

    src, out = Path(policy_dir), Path(output_dir)
    policy, pre, _ = load_policy(src)
    record = fit_selection_head(policy, pre, episodes, cfg, env, progress)
    record["from"] = str(src)

    def write(tmp: Path) -> None:
        shutil.copytree(src, tmp, dirs_exist_ok=True)  # processors, card and training history stay the source's
        policy.save_pretrained(tmp)
        if (src / "README.md").exists():  # the training's card, not a bare one
            shutil.copy2(src / "README.md", tmp / "README.md")
        (tmp / HEAD_FIT_FILE).write_text(json.dumps(record, indent=1))

    atomic_dir_write(out, write)
    return out

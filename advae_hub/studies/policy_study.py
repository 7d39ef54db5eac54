"""Relation policy vs its bounds and the pixels-only baseline, closed loop, by Table 2 condition and seed.

For every condition (1 and 2: the demos pick only the condition's training objects; 0: all objects) and
seed, trains each policy variant on that condition's demos and rolls it out on held-out layouts whose
instructed object is a seen or an unseen one:

- ``relation``: ``advae_act`` with the frozen zoo encoder (``object_selection="head"`` on
  ``pair_features="encoder_embedding"``: the relation head picks the object; ACT learns on the demonstrated
  target's features, ``act_input="target"``);
- ``oracle``: that same policy evaluated with ``object_selection="oracle"``: its own ACT given the instructed
  object (perfect selection: what is left is imitation; it trains nothing of its own);
- ``displacement``: the same head and ACT on reference-to-object box displacements instead of pair embeddings
  (``pair_features="box_displacement"``, no encoder; Table 2's upper bound: what the embeddings add beyond the
  boxes);
- ``relation-retrained``: the relation policy trained again with another training seed (``seed +
  RETRAIN_SEED_OFFSET``) and rolled out on the same layouts: the seed-level noise floor that every difference
  between rows is read against (the summary pairs it with ``relation`` layout by layout);
- ``relation-soft``: the relation policy with ACT on the head's softmax mix (``act_input="soft"``);
- ``relation-embedding`` / ``oracle-embedding``: the relation policy whose ACT also reads the selected object's
  embedding beside its box (``act_reads_pair_features=True``, the default up to v1.2's study), and that policy
  given the instructed object;
- ``pixels``: ACT on the image, told the relation (``object_selection="none"``, ``--pixels-backbone``: the
  baseline every row is tested against); ``pixels-resnet18-bn``, ``pixels-resnet18`` and ``pixels-encoder`` are
  the same policy on a named image stream, rows of their own beside the baseline (which baseline is the stronger
  one, on the same layouts);
- ``relation-adapted``: the relation policy on the zoo encoder adapted to the arm's camera without labels
  (``advae-hub finetune --episodes advae-hub/tabletop-undirected``: its own losses on the relation crops of the
  undirected episodes, no selection loss), trained once for the study;
- ``relation-ft``: the relation policy with the encoder fine-tuned by the policy's losses;
- ``relation-ee`` / ``oracle-ee``: the relation policy acting in the selected object's frame
  (``action_space="object_ee"``: end-effector targets relative to the object's place, reached by inverse
  kinematics), and that policy given the instructed object;
- ``relation-dp`` / ``oracle-dp`` / ``relation-dp-ee`` / ``oracle-dp-ee``: the same rows for the Diffusion Policy
  family (``advae_diffusion``);
- ``relation-scenes`` / ``relation-dp-scenes``: the relation policy (ACT / Diffusion Policy) rolled out with its
  selection head refitted on its demos' frames plus ``--head_scenes`` labelled arm-camera scenes of the demo set's
  objects (``policies.selection_fit``; the low-level policy stays as trained, so it is part of that policy's job),
  read against that policy on the same layouts.

By default the policies train on the shape-diverse demonstrations (``--demo-set shapes``: a procedural shape
family beside the paper's objects, without the condition's unseen shapes); ``--demo-set paper`` trains on the
paper-object demos (the studies up to v1.3).

Every seed gets its own held-out layouts (layout seed 1000 + 100 * seed; ``--layouts-from validation``: 5000 +
100 * seed, the layouts settings are chosen on, which no study uses) and every variant of a seed the same ones,
so comparisons are paired by layout: one-sided exact paired permutation (sign-flip, i.e. exact McNemar)
tests of each variant against pixels-only, Holm-corrected over all the tests the report makes, with cluster-bootstrap intervals (seeds, then
layouts) of the differences and Wilson intervals of the rates. Per-seed spreads use ddof = 1.

Resumable: finished policies and evaluations are kept and skipped on a rerun; a changed setting that would
make them disagree is refused. Each (seed, condition, policy) is one job: ``--workers N`` runs N at a time in
local processes, ``--executor ray [--address ...]`` as Ray tasks (docs/scaling.md); the results are the same.
Writes ``results.md``, ``results.json`` (every run), ``summary.json`` (one row per condition, split and
variant: family, action space, pooled successes, Wilson interval, layout-paired p against pixels-only, and the
results per instructed object) and ``rollouts.jsonl`` (one line per rollout: seed, condition, split, variant,
layout, instructed and picked object, success, reach error) to ``--out``, and rollout videos of the first seed.
``summary_table`` makes the README's table from ``summary.json``.

    advae-hub study policy --conditions 1 2 --seeds 0 1 2 --demo-set shapes   # the defaults (newest demos)
    .venv/bin/python scripts/policy_study.py --conditions 1 2 --seeds 0 1 2   # the same (a thin wrapper)

``PolicyStudyConfig`` holds the settings and ``run_policy_study`` runs them; the rest is the study's
bookkeeping (rows, the paired summary, the report), tested on its own (tests/studies/).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.splits import PAPER_CONDITIONS
from ..errors import ConfigError
from ..eval.stats import (
    cluster_bootstrap_difference,
    holm,
    layout_paired_test,
    layout_paired_test_two_sided,
    wilson_interval,
)
from ..policies.advae_act import ADVAEACTConfig
from ..policies.evaluation import PolicyEvalConfig, RolloutResult, evaluate_policy, summarize_rollouts
from ..policies.selection_fit import HEAD_FIT_FILE, SelectionFitConfig, refit_selection_head
from ..policies.training import train_policy
from ..sim.catalog import paper_catalog
from ..sim.layout import RELATIONS
from ..utils.executor import check_executor_args

DEMOS = {0: "advae-hub/tabletop-pick", 1: "advae-hub/tabletop-pick-c1", 2: "advae-hub/tabletop-pick-c2"}
# Shape-diverse demonstrations: the paper's objects and a procedural shape family that leaves out the condition's
# unseen shapes (robot.episodes.shape_diverse_recipe).
SHAPE_DEMOS = {1: "advae-hub/tabletop-pick-c1-shapes", 2: "advae-hub/tabletop-pick-c2-shapes"}
DEMO_SETS = {"paper": DEMOS, "shapes": SHAPE_DEMOS}
METRICS = ("success_rate", "closed_on_target_rate", "median_reach_error_m", "head_selection_accuracy")
SPLITS = ("seen", "unseen")
BASELINE = "pixels"
NOISE_FLOOR = "relation-retrained"
# the relation policy with its selection head refitted on its demos' frames and labelled scenes of their objects
# (policies.selection_fit); ACT is the relation policy's own, so the row comes from that policy's job
HEAD_SCENES = "relation-scenes"
# every head-refit row and the relation policy it refits (and rolls out with its own low-level policy)
HEAD_REFITS = {HEAD_SCENES: "relation", "relation-dp-scenes": "relation-dp"}

VARIANTS = {
    "relation": "advae_act, frozen zoo encoder",
    "oracle": "oracle: the relation policy's ACT given the instructed object",
    "displacement": "head and ACT on box displacements",
    "relation-retrained": "advae_act, frozen zoo encoder, retrained with another training seed (noise floor)",
    "relation-scenes": "advae_act, frozen zoo encoder, its head refitted on labelled arm-camera scenes too",
    "relation-adapted": "advae_act, encoder adapted to the arm's frames (no labels)",
    "relation-ft": "advae_act, encoder fine-tuned with the policy",
    "relation-soft": "advae_act, ACT on the head's soft mix",
    "relation-embedding": "advae_act, ACT reads the selected object's embedding too",
    "oracle-embedding": "oracle of the embedding-reading ACT: given the instructed object",
    "relation-ee": "advae_act in the selected object's frame (end-effector actions)",
    "oracle-ee": "oracle of the object-frame ACT: given the instructed object",
    "relation-dp": "advae_diffusion (Diffusion Policy), frozen zoo encoder",
    "relation-dp-scenes": "advae_diffusion, frozen zoo encoder, its head refitted on labelled arm-camera scenes too",
    "oracle-dp": "oracle of advae_diffusion: given the instructed object",
    "relation-dp-ee": "advae_diffusion in the selected object's frame",
    "oracle-dp-ee": "oracle of the object-frame advae_diffusion",
    "pixels": "pixels only (ACT on the image, told the relation)",
    "pixels-resnet18-bn": "pixels only, LeRobot's ResNet18 with trainable batch-norm",
    "pixels-resnet18": "pixels only, LeRobot's ResNet18 with frozen batch-norm",
    "pixels-encoder": "pixels only, the zoo encoder's frozen conv stack",
}
# Settings that decide what a finished policy or evaluation is: a rerun with others would mix studies.
STUDY_SETTINGS = (
    "encoder",
    "act_images",
    "steps",
    "batch_size",
    "pixels_backbone",
    "demos_version",
    "max_steps",
    "adapt_epochs",
    "adapt_lr",
    "layouts_from",
    "act_reads_pair_features",
    "hold_selection",
    "demo_set",
    "head_scenes",
)
# What studies from before a setting existed ran with (their settings.json lacks it).
EARLIER_SETTINGS = {
    "layouts_from": "study",
    "act_reads_pair_features": True,
    "hold_selection": False,
    "demo_set": "paper",
    "head_scenes": 1500,
}
ADAPT_EPISODES = "advae-hub/tabletop-undirected"


LAYOUT_BASES = {"study": 1000, "validation": 5000}
# relation-retrained trains with seed + this (clear of every study seed) and rolls out on seed's own layouts
RETRAIN_SEED_OFFSET = 1000
PIXELS_BACKBONES = ("resnet18", "resnet18-bn", "encoder")


@dataclass
class PolicyStudyConfig:
    """The policy study: every variant trained on each condition's demos and seed, rolled out on held-out
    layouts of seen and unseen objects, and tested against pixels-only (``advae-hub study policy``).

    Attributes:
        conditions: Table 2 conditions (0: all objects; 1 and 2: the demos pick only the condition's
            training objects).
        seeds: policy seeds; every seed gets its own held-out layouts, shared by all its variants.
        variants: the study's rows, names of ``VARIANTS`` (relation, oracle, displacement, relation-adapted,
            relation-ft, relation-soft, relation-embedding, oracle-embedding, pixels, pixels-resnet18-bn,
            pixels-resnet18, pixels-encoder).
        encoder: the relation policies' encoder (a zoo name or a model folder).
        pixels_backbone: pixels-only ACT's image stream: resnet18, resnet18-bn or encoder (see
            ``ADVAEACTConfig.pixels_backbone``).
        demo_set: ``paper`` (the condition's demos over the paper's objects, ``tabletop-pick-cN``) or ``shapes``
            (``tabletop-pick-cN-shapes``: a procedural shape family beside them that leaves out the condition's
            unseen shapes; conditions 1 and 2).
        demos_version: version of the condition's demo set (default: the newest, recorded in settings.json;
            the README's 3-seed study used v1.1).
        adapt_epochs: epochs of the relation-adapted variant's encoder adaptation.
        adapt_lr: learning rate of that adaptation.
        head_scenes: labelled arm-camera scenes of the demos' objects that ``relation-scenes`` and
            ``relation-dp-scenes`` refit their relation policy's head on, beside the demos' frames
            (``policies.selection_fit``).
        act_images: the relation policy's ACT also gets the image (slower).
        act_reads_pair_features: relation policies' ACT also reads the selected object's embedding (the
            studies up to v1.2).
        hold_selection: keep the head's first pick for the episode (false: the studies up to v1.2).
        steps: optimiser steps of every policy.
        batch_size: policy training batch size.
        layouts: held-out layouts per split and seed.
        max_steps: control steps per rollout.
        videos: rollout videos per evaluation of the first seed.
        layouts_from: ``study`` (the study's held-out layouts) or ``validation`` (the layouts settings are
            chosen on, which no study uses).
        out: the study's folder (resumable: finished policies and evaluations in it are kept).
        report_only: tabulate the finished runs; train and evaluate nothing.
        executor: what runs the (seed, condition, policy) jobs: ``local`` processes, or ``ray`` tasks
            (docs/scaling.md).
        address: the Ray cluster to join (``executor=ray``; default: a private local one).
        workers: jobs at a time (local default 1: one after another in this process; ray: the cluster's CPUs).
    """

    conditions: tuple[int, ...] = (1, 2)
    seeds: tuple[int, ...] = (0, 1, 2)
    variants: tuple[str, ...] = ("relation", "relation-scenes", "oracle", "pixels")
    encoder: str = "advae-tabletop"
    pixels_backbone: str = "encoder"
    demo_set: str = "shapes"
    demos_version: str | None = None
    adapt_epochs: int = 3
    adapt_lr: float = 5e-4
    head_scenes: int = 1500
    act_images: bool = False
    act_reads_pair_features: bool = False
    hold_selection: bool = True
    steps: int = 6000
    batch_size: int = 16
    layouts: int = 64
    max_steps: int = 50
    videos: int = 2
    layouts_from: str = "study"
    out: str = "outputs/policy-study"
    report_only: bool = False
    executor: str = "local"
    address: str | None = None
    workers: int | None = None

    def __post_init__(self):
        self.conditions, self.seeds, self.variants = tuple(self.conditions), tuple(self.seeds), tuple(self.variants)
        if self.demo_set not in DEMO_SETS:
            raise ConfigError(f"demo_set must be one of {tuple(DEMO_SETS)}, got {self.demo_set!r}")
        sets = DEMO_SETS[self.demo_set]
        if not self.conditions or any(c not in sets for c in self.conditions):
            raise ConfigError(
                f"conditions of demo_set {self.demo_set!r} must be some of {sorted(sets)}, got {list(self.conditions)}"
            )
        if not self.seeds:
            raise ConfigError("seeds needs at least one seed")
        unknown = [v for v in self.variants if v not in VARIANTS]
        if not self.variants or unknown:
            raise ConfigError(f"unknown variants {unknown}; choose from {sorted(VARIANTS)}")
        if self.pixels_backbone not in PIXELS_BACKBONES:
            raise ConfigError(f"pixels_backbone must be one of {PIXELS_BACKBONES}, got {self.pixels_backbone!r}")
        if self.layouts_from not in LAYOUT_BASES:
            raise ConfigError(f"layouts_from must be one of {tuple(LAYOUT_BASES)}, got {self.layouts_from!r}")
        for name in ("steps", "batch_size", "layouts", "max_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.head_scenes < 0:
            raise ConfigError(f"head_scenes must be >= 0, got {self.head_scenes}")
        check_executor_args(self.executor, self.workers, self.address)


def layout_seed(seed: int, layouts_from: str = "study") -> int:
    """Held-out layouts of policy seed ``seed`` (``held_out_task`` adds 10 * condition + split; demos use 31-47):
    the study's, or the validation layouts that settings are chosen on."""
    return LAYOUT_BASES[layouts_from] + 100 * seed


def variant_config(
    variant: str,
    encoder: str,
    act_images: bool,
    pixels_backbone: str = "encoder",
    act_reads_pair_features: bool = False,
    hold_selection: bool = True,
) -> ADVAEACTConfig:
    if variant == "pixels":
        return ADVAEACTConfig(
            object_selection="none",
            pixels_backbone=pixels_backbone,
            encoder=encoder if pixels_backbone == "encoder" else None,
        )
    if variant == "displacement":
        return ADVAEACTConfig(
            encoder=None,
            pair_features="box_displacement",
            act_sees_images=act_images,
            act_reads_pair_features=act_reads_pair_features,
            hold_selection=hold_selection,
        )
    if variant.startswith("oracle"):
        raise ValueError(
            "an oracle row is a relation policy evaluated with object_selection='oracle': it trains nothing"
        )
    action_space = "object_ee" if variant.endswith("-ee") else "joint"
    if variant.startswith("relation-dp"):
        from ..policies.advae_diffusion import ADVAEDiffusionConfig

        return ADVAEDiffusionConfig(encoder=encoder, action_space=action_space, hold_selection=hold_selection)
    return ADVAEACTConfig(
        action_space=action_space,
        encoder=encoder,
        act_sees_images=act_images,
        freeze_encoder=variant != "relation-ft",
        act_input="soft" if variant == "relation-soft" else "target",
        act_reads_pair_features=act_reads_pair_features or variant == "relation-embedding",
        hold_selection=hold_selection,
    )


def variant_family(variant: str) -> tuple[str, str]:
    """(policy family, action space) of a variant's row: ``act`` or ``diffusion``, ``joint`` or ``object_ee``."""
    return ("diffusion" if "-dp" in variant else "act"), ("object_ee" if variant.endswith("-ee") else "joint")


def trained_policy(variant: str, pixels_backbone: str) -> tuple[str, str, str]:
    """The policy a variant's row rolls out: (the variant it is trained as, its pixels backbone, its folder name).

    An oracle row reuses its relation policy (``oracle``: ``relation``'s, ``oracle-embedding``:
    ``relation-embedding``'s), and so does a head refit (``relation-scenes``: ``relation``'s, rolled out with its
    head refitted); ``pixels`` is the study's baseline on ``pixels_backbone``; ``pixels-BACKBONE`` the same policy
    on a named image stream (the baseline's own folder when it names it)."""
    if variant.startswith("oracle"):
        relation = "relation" + variant.removeprefix("oracle")
        return relation, pixels_backbone, relation
    if variant == "pixels" or variant.startswith("pixels-"):
        backbone = pixels_backbone if variant == "pixels" else variant.removeprefix("pixels-")
        return "pixels", backbone, f"pixels-{backbone}"
    if variant == NOISE_FLOOR:
        return "relation", pixels_backbone, variant
    if variant in HEAD_REFITS:
        return HEAD_REFITS[variant], pixels_backbone, HEAD_REFITS[variant]
    return variant, pixels_backbone, variant


# rows read against another relation policy on the same layouts, beside the noise floor and the head refits:
# the object-frame action space against its family's joint actions, the Diffusion family against ACT's
PAIRED_WITH = {"relation-ee": "relation", "relation-dp": "relation", "relation-dp-ee": "relation-dp"}


def relation_of(variant: str) -> str | None:
    """The relation policy a row is read against on the same layouts: the noise floor's ``relation``, a head
    refit's own policy (``relation-dp-scenes``: ``relation-dp``), or ``PAIRED_WITH``'s; None for every other
    row."""
    return "relation" if variant == NOISE_FLOOR else HEAD_REFITS.get(variant) or PAIRED_WITH.get(variant)


def training_seed(variant: str, seed: int) -> int:
    """The seed a variant's policy trains with: the study seed, or ``seed + RETRAIN_SEED_OFFSET`` for the
    noise-floor row (its layouts stay those of ``seed``)."""
    return seed + RETRAIN_SEED_OFFSET if variant == NOISE_FLOOR else seed


def adapted_encoder(out: Path, encoder: str, epochs: int, lr: float, env=None) -> str:
    """The study's encoder adapted to the arm's camera: ``encoder`` fine-tuned with its own (unsupervised) losses
    on the relation crops of the undirected episodes (resumable; trained once, shared by every seed)."""
    from ..robot.episodes import load_episodes
    from ..train.trainer import FinetuneConfig, train

    model = out / "adapted-encoder" / "model"
    if not (model / "config.json").exists():
        train(
            FinetuneConfig(
                init_from=encoder, episodes=ADAPT_EPISODES, epochs=epochs, lr=lr, seed=0, output_dir=str(model.parent)
            ),
            dataset=load_episodes(ADAPT_EPISODES, env=env),
        )
    return str(model)


def run_row(condition: int, seed: int, variant: str, split: str, report: dict, training: set[str]) -> dict:
    """One (condition, seed, variant, split) evaluation as a row of the study; ``outcomes`` are per layout."""
    rolls = [RolloutResult(**x, frames=[]) for x in report["rollouts"]]
    # Where the head's wrong picks went: to one of the condition's training objects, against the share of
    # training objects among the objects it could wrongly pick (chance).
    wrong = [r for r in rolls if r.selected is not None and r.selected != r.target]
    chance = [np.mean([o in training for k, o in enumerate(r.objects[1:], 1) if k != r.target]) for r in wrong]
    return (
        {"condition": condition, "seed": seed, "variant": variant, "split": split}
        | {m: report[m] for m in METRICS}
        | {
            "successes": int(sum(r.success for r in rolls)),
            "n_rollouts": len(rolls),
            "outcomes": [int(r.success) for r in rolls],
            "layout_seed": report.get("seed"),
            # failures that had the instructed object up at some step (None: records from before it was kept)
            "lifted_then_dropped": None
            if any(r.dropped_target is None for r in rolls)
            else int(sum(r.dropped_target for r in rolls)),
            "wrong_picks": len(wrong),
            "wrong_picks_of_training_objects": int(sum(r.objects[r.selected] in training for r in wrong)),
            "wrong_pick_chance": float(np.sum(chance)),
            "per_relation": summarize_rollouts(rolls)["per_relation"],
            "per_object": {
                name: [sum(r.success for r in rolls if r.objects[r.target] == name), count]
                for name, count in sorted(Counter(r.objects[r.target] for r in rolls).items())
            },
        }
    )


def rollout_records(condition: int, seed: int, variant: str, split: str, report: dict) -> list[dict]:
    """One record per rollout of an evaluation: who was instructed, who was picked, and how it went."""
    return [
        {
            "seed": seed,
            "condition": condition,
            "split": split,
            "variant": variant,
            "layout_seed": report.get("seed"),
            "layout": k,
            "relation": x["relation"],
            "instructed_object": x["objects"][x["target"]],
            "picked_object": None if x["selected"] is None else x["objects"][x["selected"]],
            "lifted_objects": [x["objects"][i] for i in x["lifted"]],
            # up at some step (None in records from before it was kept): lifted_objects less these were dropped
            "lifted_during_rollout": None
            if x.get("lifted_during") is None
            else [x["objects"][i] for i in x["lifted_during"]],
            "success": bool(x["success"]),
            "reach_error_m": x["reach_error_m"]
            if x["reach_error_m"] is not None and np.isfinite(x["reach_error_m"])
            else None,
        }
        for k, x in enumerate(report["rollouts"])
    ]


def _paired(sel: list[dict], base: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Outcomes of two variants on the layouts both were rolled out on, aligned by (seed, layout)."""
    b = {r["seed"]: r["outcomes"] for r in base}
    a, o, seeds = [], [], []
    for r in sel:
        if r["seed"] in b:
            n = min(len(r["outcomes"]), len(b[r["seed"]]))
            a += r["outcomes"][:n]
            o += b[r["seed"]][:n]
            seeds += [r["seed"]] * n
    return (np.asarray(a), np.asarray(o), np.asarray(seeds)) if a else None


def summarize_study(rows: list[dict]) -> list[dict]:
    """One row per (condition, split, variant): pooled counts over seeds, a Wilson interval, the per-seed rates
    (ddof = 1), and against pixels-only the layout-paired difference with its cluster-bootstrap interval, the
    one-sided permutation p and the Holm-adjusted p over every comparison in the summary."""
    keys = sorted(
        {(r["condition"], r["split"], r["variant"]) for r in rows},
        key=lambda k: (k[0], SPLITS.index(k[1]), list(VARIANTS).index(k[2])),
    )
    out = []
    for c, split, variant in keys:
        sel = sorted(
            (r for r in rows if (r["condition"], r["split"], r["variant"]) == (c, split, variant)),
            key=lambda r: r["seed"],
        )
        k, n = sum(r["successes"] for r in sel), sum(r["n_rollouts"] for r in sel)
        rates = [r["success_rate"] for r in sel]
        heads = [r["head_selection_accuracy"] for r in sel if r["head_selection_accuracy"] is not None]
        family, action_space = variant_family(variant)
        per_object: dict[str, list[int]] = {}
        for r in sel:
            for name, (ok, count) in r.get("per_object", {}).items():
                tally = per_object.setdefault(name, [0, 0])
                tally[0], tally[1] = tally[0] + ok, tally[1] + count
        row = {
            "condition": c,
            "split": split,
            "variant": variant,
            "family": family,
            "action_space": action_space,
            "successes": k,
            "rollouts": n,
            "layouts": n,
            "seeds": [r["seed"] for r in sel],
            "success_rate": k / n if n else None,
            "wilson95": list(wilson_interval(k, n)),
            "per_seed_rates": rates,
            "per_seed_std": float(np.std(rates, ddof=1)) if len(rates) > 1 else None,
            "head_accuracy": float(np.mean(heads)) if heads else None,
            "closed_on_target_rate": float(np.mean([r["closed_on_target_rate"] for r in sel])),
            "lifted_then_dropped": None
            if any(r.get("lifted_then_dropped") is None for r in sel)
            else sum(r["lifted_then_dropped"] for r in sel),
            "per_object": {name: {"successes": a, "rollouts": b} for name, (a, b) in sorted(per_object.items())},
            "p_vs_pixels": None,
            "p_vs_pixels_holm": None,
            "diff_vs_pixels": None,
            "diff_ci95": None,
            "diff_vs_relation": None,
            "diff_vs_relation_ci95": None,
            "p_vs_relation_two_sided": None,
        }
        base = [r for r in rows if (r["condition"], r["split"], r["variant"]) == (c, split, BASELINE)]
        # the noise-floor row is read against relation, and stays out of the family Holm corrects
        paired = _paired(sel, base) if variant not in (BASELINE, NOISE_FLOOR) and base else None
        if paired is not None:
            a, b, seeds = paired
            row["diff_vs_pixels"] = float(np.mean(a - b))
            row["diff_ci95"] = list(cluster_bootstrap_difference(a, b, seeds))
            row["p_vs_pixels"] = layout_paired_test(a, b)
        # the same policy retrained (how far two trainings differ on the same layouts), its head refitted, or its
        # other action space or family
        own_policy = relation_of(variant)
        if own_policy is not None:
            relation = [r for r in rows if (r["condition"], r["split"], r["variant"]) == (c, split, own_policy)]
            paired = _paired(sel, relation) if relation else None
            if paired is not None:
                a, b, seeds = paired
                row["diff_vs_relation"] = float(np.mean(a - b))
                row["diff_vs_relation_ci95"] = list(cluster_bootstrap_difference(a, b, seeds))
                row["p_vs_relation_two_sided"] = layout_paired_test_two_sided(a, b)
        out.append(row)
    for row, p in zip(out, holm([r["p_vs_pixels"] for r in out])):
        row["p_vs_pixels_holm"] = p
    return out


SEEN_GOAL, UNSEEN_GOAL, UNSEEN_RATIO_GOAL, ORACLE_UNSEEN_GOAL = 0.90, 0.80, 0.9, 0.85  # the policy issue's targets


def oracle_of(policy: str) -> str:
    """The oracle row of a relation policy's family: the same low-level policy given the instructed object
    (``relation``, ``relation-scenes`` and the noise floor: ``oracle``; ``relation-dp``: ``oracle-dp``)."""
    trained_as = trained_policy(policy, pixels_backbone=BASELINE)[0]  # the backbone names pixels rows only
    return "oracle" + trained_as.removeprefix("relation")


# the relation policies whose targets a report checks, each against its family's oracle
TARGET_POLICIES = ("relation", *HEAD_REFITS, "relation-dp", "relation-ee", "relation-dp-ee")


def check_targets(summary: list[dict], policy: str = "relation") -> list[tuple[str, bool | None, str]]:
    """The issue's targets for a frozen-encoder relation policy (``relation``, ``relation-scenes``, or another
    family's or action space's, checked with that family's oracle): (target, met (None: not measured),
    evidence)."""
    get = {(r["condition"], r["split"], r["variant"]): r for r in summary}
    oracle_row = oracle_of(policy)

    def rate(row) -> str:
        lo, hi = row["wilson95"]
        return f"{100 * row['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"

    checks = []
    for c in sorted({r["condition"] for r in summary if r["condition"] in (1, 2)}):
        seen, unseen = get.get((c, "seen", policy)), get.get((c, "unseen", policy))
        oracle = get.get((c, "unseen", oracle_row))
        for row, goal, what in (
            (seen, SEEN_GOAL, policy),
            (unseen, UNSEEN_GOAL, policy),
            (oracle, ORACLE_UNSEEN_GOAL, oracle_row),
        ):
            if row:
                checks.append(
                    (
                        f"condition {c} {row['split']}: {what} >= {100 * goal:.0f} %",
                        row["success_rate"] >= goal,
                        rate(row),
                    )
                )
        if seen and unseen:
            ratio = unseen["success_rate"] / seen["success_rate"] if seen["success_rate"] else float("nan")
            checks.append(
                (
                    f"condition {c}: unseen >= {UNSEEN_RATIO_GOAL} x seen",
                    bool(ratio >= UNSEEN_RATIO_GOAL),
                    f"ratio {ratio:.2f}",
                )
            )
        if unseen and unseen["p_vs_pixels_holm"] is not None:
            checks.append(
                (
                    f"condition {c} unseen: {policy} beats pixels-only, layout-paired p < 0.01 (Holm)",
                    unseen["p_vs_pixels_holm"] < 0.01,
                    f"p = {unseen['p_vs_pixels_holm']:.2g}",
                )
            )
    return checks


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def report(rows: list[dict], header: str) -> str:
    summary = summarize_study(rows)
    lines = [
        header,
        "",
        "Rates pool the seeds' rollouts (one per layout; every seed has its own layouts) with 95 % Wilson intervals; "
        "per-seed spread is the standard deviation over seeds (ddof = 1). Against pixels-only: the mean per-layout "
        "difference with a 95 % cluster-bootstrap interval (seeds, then layouts), the one-sided exact paired permutation "
        f"p, and that p Holm-adjusted over all {sum(r['p_vs_pixels'] is not None for r in summary)} comparisons "
        "in this table.",
        "",
        "| condition | instructed objects | policy | seeds | success | 95 % Wilson | per-seed std | head picked it (%) | "
        "closed on it (%) | vs pixels-only (points) | p | p (Holm) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        diff = (
            "-"
            if r["diff_vs_pixels"] is None
            else (f"{100 * r['diff_vs_pixels']:+.1f} [{100 * r['diff_ci95'][0]:+.1f}, {100 * r['diff_ci95'][1]:+.1f}]")
        )
        p = "-" if r["p_vs_pixels"] is None else f"{r['p_vs_pixels']:.2g}"
        ph = "-" if r["p_vs_pixels_holm"] is None else f"{r['p_vs_pixels_holm']:.2g}"
        lines.append(
            f"| {r['condition']} | {r['split']} | {VARIANTS[r['variant']]} | {len(r['seeds'])} | "
            f"{r['successes']} / {r['rollouts']} = {_pct(r['success_rate'])} % | "
            f"[{_pct(r['wilson95'][0])}, {_pct(r['wilson95'][1])}] | {_pct(r['per_seed_std'])} | "
            f"{_pct(r['head_accuracy'])} | {_pct(r['closed_on_target_rate'])} | {diff} | {p} | {ph} |"
        )
    floor = [r for r in summary if r["diff_vs_relation"] is not None]
    if floor:
        lines += [
            "",
            "Against its relation policy on the same layouts (mean per-layout difference, 95 % cluster-bootstrap "
            "interval, two-sided exact paired p, not Holm-adjusted): a head refit against the policy it refits, "
            "object-frame actions against the same family's joint actions, the Diffusion family against ACT. "
            "The seed-level noise floor is the relation policy retrained with another training seed: a "
            "difference between rows smaller than it is not a finding.",
            "",
            "| condition | instructed objects | policy | seeds | success | its relation policy | "
            "difference (points) | p (two-sided) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in floor:
            key = (r["condition"], r["split"], relation_of(r["variant"]))
            rel = next(x for x in summary if (x["condition"], x["split"], x["variant"]) == key)
            lo, hi = r["diff_vs_relation_ci95"]
            lines.append(
                f"| {r['condition']} | {r['split']} | {VARIANTS[r['variant']]} | {len(r['seeds'])} | "
                f"{_pct(r['success_rate'])} % | "
                f"{_pct(rel['success_rate'])} % | {100 * r['diff_vs_relation']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
                f"{r['p_vs_relation_two_sided']:.2g} |"
            )
    for policy in TARGET_POLICIES:
        checks = check_targets(summary, policy) if any(r["variant"] == policy for r in summary) else []
        if checks:
            lines += ["", f"Targets ({VARIANTS[policy]}):", "", "| target | met | measured |", "|---|---|---|"]
            lines += [f"| {t} | {'yes' if ok else 'no'} | {ev} |" for t, ok, ev in checks]
    lines += [
        "",
        "Per instructed relation (success % / head picked the instructed object %, mean over seeds), and the "
        "head's wrong picks, all seeds pooled: how many went to one of the condition's training objects, against "
        "the number expected if it picked among the other objects at random:",
        "",
        "| condition | instructed objects | policy | "
        + " | ".join(RELATIONS)
        + " | wrong picks: training objects / expected / all |",
        "|---|---|---|" + "---|" * (len(RELATIONS) + 1),
    ]
    for r in summary:
        sel = [
            x for x in rows if (x["condition"], x["split"], x["variant"]) == (r["condition"], r["split"], r["variant"])
        ]

        def rel_cell(rel, sel=sel):
            vals = [x["per_relation"][rel] for x in sel if rel in x["per_relation"]]
            head = [v["head_selection_accuracy"] for v in vals if v["head_selection_accuracy"] is not None]
            return (
                "-"
                if not vals
                else f"{100 * np.mean([v['success_rate'] for v in vals]):.0f}"
                + (f" / {100 * np.mean(head):.0f}" if head else "")
            )

        wrong = sum(x["wrong_picks"] for x in sel)
        biased = (
            f"{sum(x['wrong_picks_of_training_objects'] for x in sel)} / {sum(x['wrong_pick_chance'] for x in sel):.1f} / {wrong}"
            if sel[0]["head_selection_accuracy"] is not None and not r["variant"].startswith("oracle")
            else "-"
        )
        lines.append(
            f"| {r['condition']} | {r['split']} | {VARIANTS[r['variant']]} | "
            + " | ".join(rel_cell(rel) for rel in RELATIONS)
            + f" | {biased} |"
        )
    return "\n".join(lines)


ARM_ENV = "tabletop-arm-env"  # advae_hub.utils.executor.per_process key: one arm scene per worker process


def evaluated_name(variant: str, seed: int, pixels_backbone: str) -> str:
    """The name a variant's evaluation records carry: an oracle or head-refit row its own, every other row
    its policy's folder."""
    return (
        f"{variant}-s{seed}"
        if variant.startswith("oracle") or variant in HEAD_REFITS
        else f"{trained_policy(variant, pixels_backbone)[2]}-s{seed}"
    )


def study_jobs(a, out: Path, encoder_of) -> list[dict]:
    """One job per (seed, condition, trained policy): train it unless finished, then roll out every variant's
    evaluation of it that is not finished. Rows that share a policy (an oracle and its relation policy, pixels
    and the baseline's named backbone) are one job, so no two jobs write one folder. ``encoder_of(variant)``:
    the encoder a variant's policy trains on."""
    jobs: dict[Path, dict] = {}
    for seed in a.seeds:
        for c in a.conditions:
            for variant in a.variants:
                trained_as, backbone, name = trained_policy(variant, a.pixels_backbone)
                pol = out / f"c{c}" / f"{name}-s{seed}"
                job = jobs.setdefault(
                    pol,
                    {
                        "policy": str(pol),
                        "condition": c,
                        "seed": seed,
                        "train_seed": training_seed(variant, seed),
                        "demos": DEMO_SETS[a.demo_set][c],
                        "demos_version": a.demos_version,
                        "train": None
                        if (pol / "train_history.json").exists()
                        else {
                            "config": variant_config(
                                trained_as,
                                encoder_of(trained_as),
                                a.act_images,
                                backbone,
                                a.act_reads_pair_features,
                                a.hold_selection,
                            ),
                            "steps": a.steps,
                            "batch_size": a.batch_size,
                        },
                        "evals": [],
                    },
                )
                evaluated = evaluated_name(variant, seed, a.pixels_backbone)
                for split in SPLITS:
                    rec = out / f"c{c}" / "eval" / f"{evaluated}_c{c}_{split}.json"
                    if not rec.exists() and all(e["record"] != str(rec) for e in job["evals"]):
                        job["evals"].append(
                            {
                                "record": str(rec),
                                "name": evaluated,
                                # a head-refit row rolls out the job's policy copied with its head refitted (with
                                # the policy's seed); every other row the job's policy itself
                                "refit": {
                                    "policy": str(out / f"c{c}" / evaluated),
                                    "fit": SelectionFitConfig(scenes=a.head_scenes, seed=seed),
                                }
                                if variant in HEAD_REFITS
                                else None,
                                "config": PolicyEvalConfig(
                                    condition=c,
                                    split=split,
                                    n_layouts=a.layouts,
                                    seed=layout_seed(seed, a.layouts_from),
                                    max_steps=a.max_steps,
                                    n_videos=a.videos if seed == a.seeds[0] else 0,
                                    object_selection="oracle" if variant.startswith("oracle") else None,
                                ),
                            }
                        )
    return [j for j in jobs.values() if j["train"] is not None or j["evals"]]


def policy_job(job: dict) -> None:
    """Run one ``study_jobs`` job (in this process or a worker; one arm scene per process)."""
    from ..robot.env import TabletopArmEnv
    from ..robot.episodes import load_episodes
    from ..utils.executor import per_process

    env = per_process(ARM_ENV, TabletopArmEnv)
    pol = Path(job["policy"])

    def job_demos():  # loaded once per process, and only by a job that trains or refits
        return per_process(
            ("episodes", job["demos"], job["demos_version"]),
            lambda: load_episodes(job["demos"], job["demos_version"], env=env),
        )

    if job["train"] is not None and not (pol / "train_history.json").exists():
        demos = job_demos()
        t = time.perf_counter()
        train_policy(
            demos,
            job["train"]["config"],
            pol,
            steps=job["train"]["steps"],
            batch_size=job["train"]["batch_size"],
            seed=job["train_seed"],
            progress=job["progress"],
        )
        print(f"trained {pol} in {time.perf_counter() - t:.0f} s", flush=True)
    for e in job["evals"]:
        rec = Path(e["record"])
        if not rec.exists():
            target = pol
            if e["refit"] is not None:
                target = Path(e["refit"]["policy"])
                if not (target / HEAD_FIT_FILE).exists():
                    demos = job_demos()
                    scene_env = per_process(
                        ("selection-scenes-env", job["demos"]), lambda d=demos: TabletopArmEnv(d.recipe.env)
                    )
                    t = time.perf_counter()
                    refit_selection_head(pol, target, demos, e["refit"]["fit"], env=scene_env)
                    print(f"refitted the head of {pol} as {target} in {time.perf_counter() - t:.0f} s", flush=True)
            t = time.perf_counter()
            evaluate_policy(
                target, e["config"], env=env, output_dir=rec.parent, name=e["name"], progress=job["progress"]
            )
            print(f"evaluated {rec.name} in {time.perf_counter() - t:.0f} s", flush=True)


def run_jobs(a, out: Path) -> None:
    """Train and evaluate every unfinished policy of the study on ``a.executor`` (its demos and the adapted
    encoder first, here: every job reads them)."""
    from ..robot.env import TabletopArmEnv
    from ..robot.episodes import load_episodes
    from ..utils.executor import make_executor, per_process

    with make_executor(
        a.executor, workers=1 if a.executor == "local" and a.workers is None else a.workers, address=a.address
    ) as ex:
        # in this process only when the jobs run here too: a worker makes its own arm scene
        env = per_process(ARM_ENV, TabletopArmEnv) if ex.kind == "inline" else None
        for c in a.conditions:  # recorded once, before the jobs that read them
            demos = DEMO_SETS[a.demo_set][c]
            per_process(
                ("episodes", demos, a.demos_version), lambda d=demos: load_episodes(d, a.demos_version, env=env)
            )
        adapted = (
            adapted_encoder(out, a.encoder, a.adapt_epochs, a.adapt_lr, env)
            if "relation-adapted" in a.variants
            else None
        )
        jobs = study_jobs(a, out, lambda v: adapted if v == "relation-adapted" else a.encoder)
        for j in jobs:  # per-step bars only where they do not interleave: jobs one after another here
            j["progress"] = ex.kind == "inline"
        if jobs:
            print(f"{len(jobs)} policy jobs in {ex.describe()}", flush=True)
        for _ in ex.map(
            policy_job,
            jobs,
            desc="policy study",
            unit="policy",
            progress=ex.kind != "inline",
            label=lambda j: Path(j["policy"]).name,
        ):
            pass


def _check_settings(out: Path, settings: dict) -> None:
    path = out / "settings.json"
    if path.exists():
        saved = json.loads(path.read_text())
        saved = EARLIER_SETTINGS | saved
        diff = {k: (saved.get(k), settings.get(k)) for k in STUDY_SETTINGS if saved.get(k) != settings.get(k)}
        if diff:
            raise ConfigError(
                f"{out} holds a study run with other settings ({diff}): rerun with those, or use another --out"
            )
    else:
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(settings, indent=1))


def run_policy_study(cfg: PolicyStudyConfig) -> str:
    """Run the study ``cfg`` describes (train and evaluate what is not finished, unless ``report_only``), write
    ``results.md``, ``results.json`` and ``summary.json`` to ``cfg.out``, and return the report's text."""
    out = Path(cfg.out)
    if cfg.demos_version is None and not cfg.report_only:  # record the version "newest" means today, not null
        from ..robot.episodes import get_episode_recipe

        newest = {get_episode_recipe(DEMO_SETS[cfg.demo_set][c]).version for c in cfg.conditions}
        cfg = dataclasses.replace(cfg, demos_version=newest.pop() if len(newest) == 1 else None)
    settings = {k: getattr(cfg, k) for k in STUDY_SETTINGS}
    if not cfg.report_only:
        _check_settings(out, settings)
    cat = paper_catalog()  # the arm scene's objects
    training = {c: {cat.objects[int(i)].name for i in PAPER_CONDITIONS[c].catalog_ids(cat)[0]} for c in cfg.conditions}
    t0 = time.perf_counter()
    if not cfg.report_only:
        run_jobs(cfg, out)
    rows, rollouts = [], []
    for seed in cfg.seeds:  # the rows in the study's order, whichever order the jobs finished in
        for c in cfg.conditions:
            for variant in cfg.variants:
                for split in SPLITS:
                    rec = (
                        out
                        / f"c{c}"
                        / "eval"
                        / f"{evaluated_name(variant, seed, cfg.pixels_backbone)}_c{c}_{split}.json"
                    )
                    if rec.exists():
                        record = json.loads(rec.read_text())
                        rows.append(run_row(c, seed, variant, split, record, training[c]))
                        rollouts += rollout_records(c, seed, variant, split, record)
    header = (
        f"# Policy study ({cfg.demo_set} demos, {cfg.steps} steps of batch {cfg.batch_size}, "
        f"{cfg.layouts} {cfg.layouts_from} layouts per split and seed, "
        f"encoder {cfg.encoder}, pixels-only backbone {cfg.pixels_backbone}, ACT reads the selected "
        f"{'embedding and box' if cfg.act_reads_pair_features else 'box'}, the head's pick "
        f"{'held for the episode' if cfg.hold_selection else 'made again every chunk'})"
    )
    text = (
        report(rows, header)
        + f"\n\ntotal {time.perf_counter() - t0:.0f} s this run (finished steps of earlier runs are skipped)"
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text + "\n")
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    (out / "summary.json").write_text(json.dumps(summarize_study(rows), indent=1))
    (out / "rollouts.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rollouts))
    return text


def summary_table(summary: list[dict]) -> str:
    """The README's table of a study, made from its ``summary.json`` rows: success per condition, split and
    variant with its Wilson interval and the Holm-adjusted layout-paired p against pixels-only."""
    lines = [
        "| condition | instructed objects | variant | family | actions | seeds | success | 95 % Wilson | p vs pixels (Holm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lo, hi = r["wilson95"]
        p = "-" if r.get("p_vs_pixels_holm") is None else f"{r['p_vs_pixels_holm']:.2g}"
        lines.append(
            f"| {r['condition']} | {r['split']} | {r['variant']} | {r['family']} | {r['action_space']} | "
            f"{len(r['seeds'])} | {r['successes']} / {r['rollouts']} = {_pct(r['success_rate'])} % | "
            f"[{_pct(lo)}, {_pct(hi)}] | {p} |"
        )
    return "\n".join(lines)


def per_object_table(summary: list[dict]) -> str:
    """Success per instructed object (successes / rollouts, all seeds pooled) of each row of ``summary.json``:
    which objects what is left of the gap comes from."""
    names = sorted({n for r in summary for n in r.get("per_object", {})})
    lines = [
        "| condition | instructed objects | variant | " + " | ".join(names) + " |",
        "|---|---|---|" + "---|" * len(names),
    ]
    for r in summary:
        cells = []
        for n in names:
            v = r.get("per_object", {}).get(n)
            cells.append("-" if v is None else f"{v['successes']} / {v['rollouts']}")
        lines.append(f"| {r['condition']} | {r['split']} | {r['variant']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)

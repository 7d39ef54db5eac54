"""`advae-hub` command line: ``advae-hub COMMAND [--field=value ...]``.

Each command parses its arguments with draccus into a config dataclass, as LeRobot's scripts do: every field
is ``--field=value`` (nested: ``--group.field=value``), ``--config_path=FILE.yaml`` (or .json) loads a whole
config, and arguments after it override the file. ``advae-hub COMMAND --help`` lists the fields. The older
argparse spellings (``render NAME --shard 0/4``, ``--output-dir``, ``--no-finetune``, ``--models a b``) still
work: ``legacy_args`` rewrites them first.

Errors in the input (``advae_hub.errors.AdvaeHubError``, and draccus's parse errors) print one line and exit
with status 2; any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from .errors import AdvaeHubError, ConfigError

# ---------------------------------------------------------------------------------------------------------
# Configs of the commands whose arguments are not a config of the Python API


@dataclass
class NoArgs:
    """This command takes no arguments."""


@dataclass
class RenderConfig:
    """name: registered dataset (``advae-hub datasets`` lists them). version: its version (default: newest).
    root: dataset directory (default: the advae_hub cache).
    shard: ``I/N``: render only the chunks c with c % N == I, as an independent job; then ``advae-hub merge``.
    shards: render all N shards as jobs on ``executor``, then merge: one command for what N ``--shard I/N`` jobs
        and a merge do.
    executor: what runs the shards of ``--shards``: ``local`` processes, or ``ray`` tasks (docs/scaling.md).
    address: the Ray cluster to join (``auto``: the one ``ray start --head`` started here; default: a private one).
    workers: shards at a time (local default: one process per shard up to the CPU count; ray: the cluster's CPUs).
    """

    name: str
    version: str | None = None
    root: str | None = None
    shard: str = "0/1"
    shards: int | None = None
    executor: str = "local"
    address: str | None = None
    workers: int | None = None

    def __post_init__(self):
        from .utils.executor import check_executor_args

        self.shard_index()  # a malformed shard fails here, at parse time
        check_executor_args(self.executor, self.workers, self.address)
        if self.shards is not None:
            if self.shards < 1:
                raise ConfigError(f"--shards must be >= 1, got {self.shards}")
            if self.shard != "0/1":
                raise ConfigError(
                    f"pass --shard {self.shard} (this process renders one shard) or --shards "
                    f"{self.shards} (it renders them all on an executor), not both"
                )
        elif self.executor != "local" or self.workers is not None:
            raise ConfigError("--executor and --workers fan out the shards of a render: pass --shards N with them")

    def shard_index(self) -> tuple[int, int]:
        try:
            i, n = (int(x) for x in str(self.shard).split("/"))
        except ValueError:
            raise ConfigError(f"--shard takes I/N such as 0/4, got {self.shard!r}") from None
        if not (n >= 1 and 0 <= i < n):
            raise ConfigError(f"--shard I/N needs 0 <= I < N, got {self.shard!r}")
        return i, n


@dataclass
class MergeConfig:
    """Join the shards of a sharded render of ``name`` (at ``root``, default the advae_hub cache).

    Attributes:
        name: the registered dataset whose shards were rendered (``advae-hub datasets`` lists them).
        version: its version (default: newest).
        root: the dataset directory the shards were rendered into (default: the advae_hub cache).
    """

    name: str
    version: str | None = None
    root: str | None = None


@dataclass
class SummaryConfig:
    """Load (rendering if needed) dataset ``name``, print a summary and write its PNGs to ``out``.

    Attributes:
        name: registered dataset (``advae-hub datasets`` lists them).
        version: its version (default: newest).
        root: dataset directory (default: the advae_hub cache).
        out: directory the summary's PNGs are written to.
    """

    name: str = "advae-hub/tabletop-relations-mini"
    version: str | None = None
    root: str | None = None
    out: str = "outputs/summary"


@dataclass
class CardsConfig:
    """Write the registered datasets' cards into ``out``.

    Attributes:
        out: directory the cards (one Markdown file per dataset that has one) are written to.
    """

    out: str = "dataset_cards"


@dataclass
class ReproduceConfig:
    """recipe: ``quick`` or ``paper``. output_dir: where the trained models (``train/``) and the evaluation
    (``eval/report.md``, ``eval/results.json``) go. workers: training processes (default: 2 single-thread processes on a
    CPU-only machine, 1 with a GPU; with ``--executor ray``: tasks at a time, default the cluster's CPUs).
    executor: ``local`` or ``ray`` (the trainings as Ray tasks; docs/scaling.md). address: the Ray cluster to join
    (``auto``: the one ``ray start --head`` started here; default: a private one). transfer_adapt_epochs: unsupervised adaptation epochs of every encoder
    before the transfer rows (None: the recipe's; quick 0, paper 10). seed_groups: train each variant's seeds as
    one batched computation (None: on a GPU only; see ``advae_hub.reproduce.reproduce``)."""

    recipe: str = "quick"
    output_dir: str = "outputs/reproduce"
    workers: int | None = None
    transfer_adapt_epochs: int | None = None
    seed_groups: bool | None = None
    executor: str = "local"
    address: str | None = None

    def __post_init__(self):
        from .reproduce import REPRODUCE_RECIPES
        from .utils.executor import check_executor_args

        if self.recipe not in REPRODUCE_RECIPES:
            raise ConfigError(f"unknown reproduce recipe {self.recipe!r}; choose one of {sorted(REPRODUCE_RECIPES)}")
        check_executor_args(self.executor, self.workers, self.address)
        if self.transfer_adapt_epochs is not None and self.transfer_adapt_epochs < 0:
            raise ConfigError(f"transfer_adapt_epochs must be >= 0, got {self.transfer_adapt_epochs}")


@dataclass
class FetchRobotConfig:
    """force: reinstall the Franka Panda description even if it is there."""

    force: bool = False


@dataclass
class RecordConfig:
    """name: episode dataset to record (e.g. advae-hub/tabletop-pick); none lists them. version: its version
    (default: newest). root: its directory (default: the advae_hub cache)."""

    name: str | None = None
    version: str | None = None
    root: str | None = None


ZOO_ACTIONS = ("list", "build", "ship", "push")


@dataclass
class ZooConfig:
    """action: list, build (train and install locally), ship (copy the installed build into the package's
    shipped weights; for maintainers) or push (to the Hub; needs a token and network).
    name: the zoo entry (build, ship, push). seed: training seed (build). repo_id: Hub repo (push; default the
    entry's).
    """

    action: str
    name: str | None = None
    seed: int = 0
    repo_id: str | None = None

    def __post_init__(self):
        if self.action not in ZOO_ACTIONS:
            raise ConfigError(f"zoo action must be one of {ZOO_ACTIONS}, got {self.action!r}")
        if self.action != "list" and not self.name:
            from .models.zoo import list_models

            raise ConfigError(f"zoo {self.action} needs a NAME; one of {list_models()}")


# ---------------------------------------------------------------------------------------------------------
# Commands


def cmd_doctor(cfg: NoArgs) -> int:
    from .doctor import report

    text, ok = report()
    print(text)
    return 0 if ok else 1


def cmd_datasets(cfg: NoArgs) -> int:
    from .data.registry import get_dataset_entry, list_datasets

    for key in list_datasets():
        r = get_dataset_entry(key).recipe
        print(f"{key:45s} {r.n_scenes:5d} scenes  {r.scene.image_size}px  {r.description}")
    return 0


def cmd_render(cfg: RenderConfig) -> int:
    from .data.writer import render_dataset

    if cfg.shards is not None:
        from .data.sharded import render_shards

        path = render_shards(
            cfg.name,
            cfg.version,
            root=cfg.root,
            shards=cfg.shards,
            executor=cfg.executor,
            workers=cfg.workers,
            address=cfg.address,
        )
        print(f"dataset ready at {path}")
        return 0
    shard = cfg.shard_index()
    path = render_dataset(cfg.name, cfg.version, root=cfg.root, shard=shard)
    if path is None:
        print(
            f"shard {shard[0]}/{shard[1]} finished; when every shard has, run: advae-hub merge {cfg.name}"
            + (f" --root {cfg.root}" if cfg.root else "")
        )
    else:
        print(f"dataset ready at {path}")
    return 0


def cmd_merge(cfg: MergeConfig) -> int:
    from .data.writer import merge_dataset

    print(f"dataset ready at {merge_dataset(cfg.name, cfg.version, root=cfg.root)}")
    return 0


def cmd_summary(cfg: SummaryConfig) -> int:
    from .data.loading import load_dataset
    from .data.summary import summarize

    print(summarize(load_dataset(cfg.name, cfg.version, root=cfg.root), cfg.out))
    return 0


def cmd_cards(cfg: CardsConfig) -> int:
    from .data.card import dataset_card
    from .data.registry import get_dataset_entry, list_datasets

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for key in list_datasets():
        e = get_dataset_entry(key)
        if e.card:
            (out / e.card).write_text(dataset_card(e))
            print(f"wrote {out / e.card}")
    return 0


def _episode_dataset(cfg):
    """The episode dataset ``--episodes`` names (recorded if missing), or None."""
    if not cfg.episodes:
        return None
    from .robot.episodes import load_episodes

    return load_episodes(cfg.episodes, cfg.dataset_version, root=cfg.dataset_root, progress=cfg.progress)


def cmd_train(cfg) -> int:
    from .train.trainer import train

    out = train(cfg, dataset=_episode_dataset(cfg))
    print(f"model saved to {out}" if cfg.seeds is None else f"models of seeds {cfg.seeds} saved to {out}/seed-S/model")
    return 0


def cmd_finetune(cfg) -> int:
    from .models.modeling_advae import RelationAutoencoder
    from .train.trainer import train

    cfg.model = RelationAutoencoder.from_pretrained(cfg.init_from).config.model_type
    out = train(cfg, dataset=_episode_dataset(cfg))
    print(f"fine-tuned model saved to {out}" + ("" if cfg.seeds is None else f"/seed-S/model (seeds {cfg.seeds})"))
    return 0


def cmd_zoo(cfg: ZooConfig) -> int:
    from .models.zoo import file_sha256, get_zoo_entry, installed_path, list_models, ship, shipped_path

    if cfg.action == "list":
        for name in list_models():
            e = get_zoo_entry(name)
            where = "shipped" if shipped_path(name) else "built on first use"
            print(
                f"{name:16s} {e.config.model_type:6s} recipe={e.recipe or '-':6s} {e.dataset}@{e.dataset_version}  [{where}]  "
                f"{e.description}"
            )
            if e.metrics:
                print(" " * 17 + "measured: " + ", ".join(f"{k}={v:g}" for k, v in e.metrics.items()))
        return 0
    if cfg.action == "build":
        from .eval.zoo_metrics import measure_zoo_metrics
        from .train.zoo import build_zoo_model

        path = build_zoo_model(cfg.name, seed=cfg.seed, measure=lambda m: measure_zoo_metrics(cfg.name, m))
        print(f"installed {cfg.name} at {path}")
        return 0
    if cfg.action == "ship":
        from .eval.zoo_metrics import measure_zoo_metrics
        from .models.modeling_advae import RelationAutoencoder
        from .models.zoo import CHECK_DATASET

        snapshot = ship(cfg.name, installed_path(cfg.name))
        check = measure_zoo_metrics(
            cfg.name, RelationAutoencoder.from_pretrained(snapshot), dataset=CHECK_DATASET, precision="fp32"
        )
        print(
            f"shipped {cfg.name} at {snapshot}\nrecord in its ZooEntry (with the build's figures as metrics):\n"
            f"  weights_sha256={file_sha256(snapshot / 'model.safetensors')!r},\n  check_metrics={check!r},"
        )
        return 0
    from .models.modeling_advae import RelationAutoencoder

    entry = get_zoo_entry(cfg.name)
    print(RelationAutoencoder.from_pretrained(cfg.name).push_to_hub(cfg.repo_id or entry.hub_repo_id))
    return 0


def cmd_eval(cfg) -> int:
    from .eval.evaluate import evaluate

    evaluate(cfg.load_groups(), cfg.eval_config())
    print(f"wrote {Path(cfg.output_dir) / 'report.md'} and results.json")
    return 0


def cmd_reproduce(cfg: ReproduceConfig) -> int:
    from .reproduce import reproduce

    extra = {} if cfg.transfer_adapt_epochs is None else {"transfer_adapt_epochs": cfg.transfer_adapt_epochs}
    reproduce(
        cfg.recipe,
        cfg.output_dir,
        workers=cfg.workers,
        seed_groups=cfg.seed_groups,
        executor=cfg.executor,
        address=cfg.address,
        **extra,
    )
    print(f"report: {Path(cfg.output_dir) / 'eval' / 'report.md'}")
    return 0


def cmd_study_policy(cfg) -> int:
    from .studies.policy_study import run_policy_study

    print(run_policy_study(cfg))
    return 0


def cmd_fetch_robot(cfg: FetchRobotConfig) -> int:
    from .robot.assets import fetch_panda

    print(f"Panda description at {fetch_panda(force=cfg.force)}")
    return 0


def cmd_record(cfg: RecordConfig) -> int:
    from .robot.episodes import list_episode_datasets, load_episodes

    if cfg.name is None:
        print("\n".join(list_episode_datasets()))
        return 0
    ep = load_episodes(cfg.name, cfg.version, root=cfg.root)
    rate = ep.manifest["expert_success_rate"]
    print(
        f"{ep.root}: {ep.manifest['n_episodes']} {ep.manifest['kind']} episodes"
        + (f", expert success {100 * rate:.1f} %" if rate is not None else "")
    )
    return 0


def cmd_train_policy(cfg) -> int:
    from .policies.training import train_policy
    from .robot.episodes import load_episodes

    out = train_policy(
        load_episodes(cfg.episodes, root=cfg.episodes_root),
        cfg.policy,
        cfg.output_dir,
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        seed=cfg.seed,
        progress=cfg.progress,
        successful_only=cfg.successful_only,
        cache_frames=cfg.cache_frames,
        num_workers=cfg.num_workers,
        lr_schedule=cfg.lr_schedule,
        resume=cfg.resume,
        checkpoint_every=cfg.checkpoint_every,
    )
    print(f"policy saved to {out}")
    return 0


def cmd_eval_policy(cfg) -> int:
    from .policies.evaluation import evaluate_policy
    from .robot.env import TabletopArmEnv

    env = TabletopArmEnv()
    results = []
    for p in cfg.policy:
        for run in cfg.run_configs():
            r = evaluate_policy(p, run, env=env, output_dir=cfg.output_dir)
            results.append({k: v for k, v in r.items() if k != "rollouts"})
            reach = r["median_reach_error_m"]
            print(
                f"{p} [condition {run.condition}, {run.split} objects, {r['n_rollouts']} layouts]: success "
                f"{100 * r['success_rate']:.1f} % [{100 * r['wilson95'][0]:.1f}, {100 * r['wilson95'][1]:.1f}] (95 % Wilson); closed on the instructed object "
                f"{100 * r['closed_on_target_rate']:.1f} %; median reach error "
                + (f"{100 * reach:.1f} cm" if reach is not None else "- (never closed)")
                + (
                    ""
                    if r["head_selection_accuracy"] is None
                    else f"; head picked it {100 * r['head_selection_accuracy']:.1f} %"
                )
            )
            print(
                "  per relation (success"
                + ("" if r["head_selection_accuracy"] is None else ", head picked it")
                + "): "
                + "; ".join(
                    f"{rel} {100 * v['success_rate']:.0f} %"
                    + ("" if v["head_selection_accuracy"] is None else f", {100 * v['head_selection_accuracy']:.0f} %")
                    for rel, v in r["per_relation"].items()
                )
            )
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "policy_results.json").write_text(json.dumps(results, indent=1))
    print(f"videos, frame strips and per-rollout records in {out}")
    return 0


def cmd_refit_head(cfg) -> int:
    from .policies.selection_fit import HEAD_FIT_FILE, refit_selection_head
    from .robot.episodes import load_episodes

    out = refit_selection_head(
        cfg.policy, cfg.output_dir, load_episodes(cfg.episodes, root=cfg.episodes_root), cfg.fit, progress=True
    )
    record = json.loads((out / HEAD_FIT_FILE).read_text())
    print(
        f"policy with its head refitted saved to {out}: {record['demo_frames']} demo frames and "
        f"{record['scenes']} labelled scenes, held-out accuracy {100 * record['holdout_accuracy']:.1f} %"
    )
    return 0


# ---------------------------------------------------------------------------------------------------------
# Dispatch


@dataclass(frozen=True)
class Command:
    """A subcommand: ``run(config)`` on the draccus-parsed ``config``.

    config: the config class, or ``"module:Class"`` for one imported only when the command runs (LeRobot and
        torch are slow to import).
    The rest describe the argparse CLI's spellings for ``legacy_args``: positional arguments (field names, in
    order), renamed options, list options (argparse ``nargs``) and store_true flags (the draccus arguments
    each stands for). Option names are written with underscores.
    """

    help: str
    run: Callable[[object], int]
    config: type | str
    positional: tuple[str, ...] = ()
    renames: Mapping[str, str] = field(default_factory=dict)
    lists: tuple[str, ...] = ()
    flags: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def config_class(self) -> type:
        if isinstance(self.config, type):
            return self.config
        module, _, name = self.config.partition(":")
        return getattr(importlib.import_module(module), name)


_DATASET_VERSION = {"version": "dataset_version", "root": "dataset_root"}

COMMANDS: dict[str, Command] = {
    "doctor": Command("versions, render device, and what to install", cmd_doctor, NoArgs),
    "datasets": Command("list registered datasets", cmd_datasets, NoArgs),
    "render": Command(
        "render a registered dataset (resumable, shardable)", cmd_render, RenderConfig, positional=("name",)
    ),
    "merge": Command(
        "join the shards of a sharded render (LeRobot aggregate_datasets) and verify it",
        cmd_merge,
        MergeConfig,
        positional=("name",),
    ),
    "summary": Command(
        "load (rendering if needed) a dataset, print and plot a summary",
        cmd_summary,
        SummaryConfig,
        positional=("name",),
    ),
    "cards": Command("write the registered datasets' cards", cmd_cards, CardsConfig),
    "train": Command(
        "train VAE / DVAE / ADVAE",
        cmd_train,
        "advae_hub.train.trainer:TrainConfig",
        renames=_DATASET_VERSION,
        lists=("seeds",),
    ),
    "finetune": Command(
        "continue training a pretrained model on a new dataset",
        cmd_finetune,
        "advae_hub.train.trainer:FinetuneConfig",
        renames={**_DATASET_VERSION, "from": "init_from"},
        lists=("seeds",),
    ),
    "eval": Command(
        "relation selection, k-NN probes, leakage and t-SNE for trained encoders",
        cmd_eval,
        "advae_hub.eval.evaluate:EvalRunConfig",
        renames=_DATASET_VERSION,
        lists=("models", "conditions", "head_seeds"),
        flags={"no_finetune": ("--finetune=false",)},
    ),
    "reproduce": Command(
        "render -> train (every variant, 5 seeds) -> evaluate, in one command", cmd_reproduce, ReproduceConfig
    ),
    "fetch-robot": Command(
        "install the Franka Panda description from its registry wheel (once)",
        cmd_fetch_robot,
        FetchRobotConfig,
        flags={"force": ("--force=true",)},
    ),
    "record": Command(
        "record (or list) robot interaction episode datasets with the scripted expert",
        cmd_record,
        RecordConfig,
        positional=("name",),
    ),
    "train-policy": Command(
        "train the advae_act policy (or its pixels-only baseline) on episodes",
        cmd_train_policy,
        "advae_hub.policies.training:TrainPolicyConfig",
        renames={"encoder": "policy.encoder", "root": "episodes_root"},
        flags={
            "pixels_only": (
                "--policy.object_selection=none",
                "--policy.encoder=null",
                "--policy.act_sees_images=true",
            ),
            "finetune_encoder": ("--policy.freeze_encoder=false",),
            "act_images": ("--policy.act_sees_images=true",),
            "all_demos": ("--successful_only=false",),
            "no_resume": ("--resume=false",),
            "resume": ("--resume=true",),
        },
    ),
    "eval-policy": Command(
        "closed-loop success of saved policies on held-out layouts, by condition",
        cmd_eval_policy,
        "advae_hub.policies.evaluation:PolicyEvalRunConfig",
        lists=("policy", "split"),
        renames={
            "condition": "eval.condition",
            "layouts": "eval.n_layouts",
            "max_steps": "eval.max_steps",
            "videos": "eval.n_videos",
            "seed": "eval.seed",
        },
    ),
    "refit-head": Command(
        "refit a trained relation policy's selection head on its demos and labelled arm-camera scenes",
        cmd_refit_head,
        "advae_hub.policies.selection_fit:RefitHeadConfig",
        positional=("policy",),
    ),
    "zoo": Command(
        "list, build (train and install locally) or push zoo models", cmd_zoo, ZooConfig, positional=("action", "name")
    ),
}

# Commands of two words, ``advae-hub GROUP NAME``: a ``COMMANDS`` key with a space, its first word a group.
COMMAND_GROUPS = {"study": "the studies the reports come from (advae_hub.studies): reproduce, policy"}
COMMANDS["study reproduce"] = replace(
    COMMANDS["reproduce"],
    help="the reproduction, the same as `advae-hub reproduce`: render -> train (every variant, 5 seeds) -> evaluate",
)
COMMANDS["study policy"] = Command(
    "the relation policy vs its bounds and pixels-only, closed loop, by condition and seed (resumable)",
    cmd_study_policy,
    "advae_hub.studies.policy_study:PolicyStudyConfig",
    lists=("conditions", "seeds", "variants"),
    flags={
        "act_images": ("--act_images=true",),
        "act_reads_pair_features": ("--act_reads_pair_features=true",),
        "hold_selection": ("--hold_selection=true",),
        "no_hold_selection": ("--hold_selection=false",),
        "report_only": ("--report_only=true",),
    },
)


def split_command(argv: Sequence[str]) -> tuple[str | None, list[str]]:
    """``(command, its arguments)`` of a command line: ``study policy --seeds 0`` -> ``("study policy",
    ["--seeds", "0"])``; None for a line that names no command."""
    argv = list(argv)
    if len(argv) > 1 and f"{argv[0]} {argv[1]}" in COMMANDS:
        return f"{argv[0]} {argv[1]}", argv[2:]
    return (argv[0], argv[1:]) if argv and argv[0] in COMMANDS else (None, argv)


def legacy_args(args: Sequence[str], cmd: Command) -> list[str]:
    """Rewrite the argparse CLI's spellings of ``cmd`` into draccus arguments; draccus ones pass unchanged.

    - a positional value fills the next of ``cmd.positional`` (``render NAME`` -> ``--name=NAME``);
    - dashes in option names become underscores (``--output-dir`` -> ``--output_dir``), then ``cmd.renames``
      applies (``--version`` -> ``--dataset_version``, ``--layouts`` -> ``--eval.n_layouts``);
    - a store_true flag becomes the arguments it stands for (``--no-finetune`` -> ``--finetune=false``);
    - ``--opt VALUE`` becomes ``--opt=VALUE``, and a list option's values (``--models a b``, ``--conditions
      0 1 2``, or one value ``--split=seen``) one YAML list (``--models=["a", "b"]``).
    """
    args, out, positional, i = list(args), [], list(cmd.positional), 0
    while i < len(args):
        arg = args[i]
        i += 1
        if not arg.startswith("--"):
            out.append(f"--{positional.pop(0)}={arg}" if positional and not arg.startswith("-") else arg)
            continue
        name, eq, value = arg[2:].partition("=")
        name = name.replace("-", "_")
        name = cmd.renames.get(name, name)
        followed = i < len(args) and not args[i].startswith("--")
        if name in cmd.flags and not eq and not followed:
            out.extend(cmd.flags[name])
        elif name in cmd.lists:
            values = [value] if eq else []
            while not eq and i < len(args) and not args[i].startswith("--"):
                values.append(args[i])
                i += 1
            literal = len(values) == 1 and values[0].startswith("[")  # already a YAML list
            out.append(f"--{name}={values[0] if literal else json.dumps(values)}")
        elif not eq and followed and name not in ("help", "h"):
            out.append(f"--{name}={args[i]}")
            i += 1
        else:
            out.append(f"--{name}{eq}{value}")
    return out


def config_parser(cls: type, prog: str):
    """draccus's parser of config ``cls`` (what ``draccus.parse`` builds), its ``--help`` taken from the config
    docstrings' ``Attributes:`` entries, the text the docs' CLI reference shows (``cli_docs.apply_field_help``)."""
    from draccus.argparsing import ArgumentParser
    from draccus.help_formatter import SimpleHelpFormatter

    from .cli_docs import apply_field_help, help_formatter

    parser = ArgumentParser(
        config_class=cls, prog=prog, exit_on_error=True, formatter_class=help_formatter(SimpleHelpFormatter)
    )
    apply_field_help(parser.parser, cls)
    return parser


def parse_config(command: str, args: Sequence[str]):
    """The config of ``command`` from its command-line arguments (draccus or legacy spellings). Bad arguments
    raise ``ConfigError`` (or the config's own ``AdvaeHubError``); ``--help`` and argparse's own errors (an
    unknown option, a missing value) print and exit, with status 0 and 2."""
    import yaml
    from draccus.utils import DecodingError, ParsingError

    args = legacy_args(args, COMMANDS[command])
    path = next((a.partition("=")[2] for a in args if a.startswith("--config_path=")), None)
    if path is not None and not Path(path).is_file():
        raise ConfigError(f"--config_path {path}: no such file")
    cls = COMMANDS[command].config_class()
    try:
        return config_parser(cls, f"advae-hub {command}").parse_args(args)
    except DecodingError as e:  # a value of the wrong type, an unknown field in the file, a missing field
        raise ConfigError(" ".join(str(e).split())) from e
    except ParsingError as e:  # a config's __post_init__ refused a value
        cause = e.__cause__
        while isinstance(cause, ParsingError):
            cause = cause.__cause__
        if isinstance(cause, AdvaeHubError):
            raise cause from None
        if isinstance(cause, ValueError):  # e.g. LeRobot's own config checks
            raise ConfigError(" ".join(f"{e} {cause}".split())) from e
        raise
    except yaml.YAMLError as e:
        raise ConfigError(f"--config_path {path}: {e}") from e


def _top_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="advae-hub",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="`advae-hub COMMAND --help` lists the fields of a command's config.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    groups = {}
    for name, cmd in COMMANDS.items():
        group, _, rest = name.partition(" ")
        if not rest:
            sub.add_parser(name, help=cmd.help, add_help=False)
            continue
        if group not in groups:  # ``advae-hub study --help`` lists the group's commands
            groups[group] = sub.add_parser(group, help=COMMAND_GROUPS[group], prog=f"advae-hub {group}").add_subparsers(
                dest="subcommand", required=True, metavar=group.upper()
            )
        groups[group].add_parser(rest, help=cmd.help, add_help=False)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command, args = split_command(argv)
    if command is None:
        _top_parser().parse_args(argv)  # prints the help (--help) or the error, and exits
        return 2
    if "--verbose" in args:  # every command: show the libraries' own progress bars too (utils.progress)
        args = [a for a in args if a != "--verbose"]
        os.environ["ADVAE_HUB_VERBOSE"] = "1"
    # LeRobot logs every aggregation step on the root logger; keep ours at INFO and theirs at WARNING.
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logging.getLogger("advae_hub").setLevel(logging.INFO)
    try:
        return COMMANDS[command].run(parse_config(command, args))
    except AdvaeHubError as e:
        print(f"advae-hub {command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

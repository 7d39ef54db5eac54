"""One command from nothing to the paper's tables: render -> train (every variant, several seeds) -> evaluate.

``reproduce("quick")`` fits 2 CPU cores; ``reproduce("paper")`` uses Table 1's recipe (meant for a GPU). Every
stage resumes: datasets and finished models are reused, an interrupted training run continues from its last
checkpoint. ``advae-hub reproduce`` (also ``advae-hub study reproduce``) runs it; ``advae_hub.reproduce`` is
this module under its earlier name.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError, UnknownNameError
from ..eval.evaluate import EvalConfig
from ..eval.selection import FitConfig
from ..utils.executor import Executor


@dataclass(frozen=True)
class Variant:
    """An encoder variant of the reproduction.

    Attributes:
        model: model type (``vae``, ``dvae``, ``advae``).
        overrides: ADVAEConfig fields.
        noise_seed_offset: added to the encoder seed to give the sampling-noise seed; a variant that differs
            from another only here measures the noise floor.
        dataset: its own training set instead of the recipe's (None: the recipe's). It trains the recipe's
            epochs, stopped at the optimiser steps the recipe takes on its own set, so every variant of a
            recipe sees the same number of samples.
        counterfactual: the counterfactual render of ``dataset`` that the invariance term reads
            (``TrainConfig.counterfactual``).
    """

    model: str
    overrides: dict = field(default_factory=dict)
    noise_seed_offset: int = 0
    dataset: str | None = None
    counterfactual: str | None = None


from ..models.zoo import (  # noqa: E402  (beside the variants they configure)
    APPEARANCE_INVARIANCE,
    IDENTITY_REMOVAL,
    RANDOM_OBJECTS,
    RANDOM_OBJECTS_RECOLORED,
)

# Encoder variants, label -> Variant. The lambda=0 control of every ADVAE variant is DVAE: the adversaries
# never touch the generator at lambda=0 and the noise stream starts after initialisation, so ADVAE with
# lambda=0 trains bit for bit the same encoder as DVAE (a test checks it).
# "advae-invariant" is the zoo's default encoder (advae-tabletop): ADVAE on randomised objects with the counterfactual
# invariance term; "advae-hsic" the earlier identity-removal variant (the paper recipe only).
VARIANTS: dict[str, Variant] = {
    "vae": Variant("vae"),
    "dvae": Variant("dvae"),
    "advae": Variant("advae"),
    "advae-invariant": Variant(
        "advae", APPEARANCE_INVARIANCE, dataset=RANDOM_OBJECTS, counterfactual=RANDOM_OBJECTS_RECOLORED
    ),
    "advae-hsic": Variant("advae", IDENTITY_REMOVAL),
    "dvae-noise": Variant("dvae", noise_seed_offset=1000),
}
COMPARISONS = (
    ("advae", "dvae"),
    ("advae-invariant", "dvae"),
    ("advae-invariant", "advae"),
    ("advae-hsic", "dvae"),
    ("advae-hsic", "advae"),
)
NOISE_PAIR = ("dvae", "dvae-noise")
BEST_VARIANT, BEST_CONTROL = "advae-invariant", "dvae"


@dataclass(frozen=True)
class ReproduceRecipe:
    """Attributes:
    name: recipe name.
    train_recipe: the training recipe of every encoder (advae_hub.train.recipes).
    train_epochs: override of its epochs (None: the recipe's).
    seeds: encoder-training seeds per variant.
    train_dataset: what the encoders train on.
    eval: the evaluation settings (dataset, split caps, head and fine-tuning optimisation).
    model_overrides: architecture fields for every variant (tests use a narrow encoder).
    train_overrides: further TrainConfig fields (e.g. ``{"max_steps": 3}``).
    variants: labels of ``VARIANTS`` to train.
    """

    name: str
    train_recipe: str
    train_epochs: int | None
    seeds: int
    train_dataset: str
    eval: EvalConfig
    model_overrides: dict = field(default_factory=dict)
    train_overrides: dict = field(default_factory=dict)
    variants: tuple[str, ...] = tuple(VARIANTS)


QUICK_EPOCHS = 10
# The quick recipe's encoder: the paper's five stride-2 convs at half the resolution (32 px crops) and half the
# channels. It trains about 4.5x more samples per second on a CPU thread, which is what fits 25 encoders of
# 10 epochs into the 20-minute budget; the README compares it with the full-size encoder on validation scenes.
QUICK_ARCHITECTURE = {"image_size": 32, "hidden_dims": (16, 32, 64, 128, 256)}
# Unseen shapes and colours, the transfer rows beside Table 2: primitives (NOVEL) and OBJ meshes of a dataset file
# shipped in the package (MESHES).
NOVEL = "advae-hub/tabletop-relations-novel"
MESHES = "advae-hub/tabletop-relations-meshes"
REPRODUCE_RECIPES = {
    "quick": ReproduceRecipe(
        "quick",
        "quick",
        QUICK_EPOCHS,
        5,
        "advae-hub/tabletop-relations-mini",
        EvalConfig(
            max_train_scenes=300,
            max_test_scenes=600,
            finetune=False,
            transfer_datasets=(NOVEL, MESHES),
            transfer_adapt_epochs=0,
        ),
        model_overrides=QUICK_ARCHITECTURE,
        # A quick encoder trains in about a minute: a checkpoint at each epoch end and every 20 s bounds what an
        # interruption loses; one every 50 steps as well cost 2 % of its training time.
        train_overrides={"checkpoint_every": None, "checkpoint_every_s": 20.0},
        # the HSIC variant (superseded by advae-invariant as the zoo's default) is left out to stay in the budget
        variants=("vae", "dvae", "advae", "advae-invariant", "dvae-noise"),
    ),
    "paper": ReproduceRecipe(
        "paper",
        "paper",
        None,
        5,
        "advae-hub/tabletop-relations-train",
        EvalConfig(
            max_train_scenes=None,
            max_test_scenes=None,
            finetune_fit=FitConfig(epochs=20, batch_scenes=16),
            transfer_datasets=(NOVEL, MESHES),
            transfer_adapt_epochs=10,
        ),
    ),
}


def reproduce(
    recipe: str = "quick",
    output_dir: str | Path = "outputs/reproduce",
    progress: bool = True,
    workers: int | None = None,
    seed_groups: bool | None = None,
    executor: str | Executor = "local",
    address: str | None = None,
    **eval_overrides,
) -> dict:
    """Run the whole pipeline and return the evaluation results (also in ``output_dir/eval``). ``workers``:
    training processes (default: 2 of one thread each on a CPU-only machine with at least 2 cores, which
    measured 1.12x the throughput of one process of two threads; 1 on a GPU machine). ``executor``: what runs
    the trainings (``local`` processes, ``ray`` tasks on the cluster at ``address``, or an
    ``advae_hub.utils.executor.Executor``); the saved encoders are the same bit for bit whichever runs them at
    one thread per job. ``seed_groups``: train
    the seeds of each variant as one seed group (``advae_hub.train.trainer.train_group``; default: on a GPU,
    where one small encoder leaves the device idle; on a CPU each seed trains alone, as the README's figures
    were measured). Each seed's model lands in the same folder either way; the two modes agree up to float
    rounding, not bit for bit (``results["meta"]["provenance"]["seed_groups"]`` says which ran). An interrupted run resumes in the mode it
    was started in only: the other mode's checkpoints sit in other folders (``VARIANT-seedS`` alone,
    ``VARIANT-group`` grouped)."""
    from ..data.crops import CropConfig
    from ..data.loading import load_dataset
    from ..eval.evaluate import evaluate
    from ..models.configuration_advae import ADVAEConfig
    from ..models.modeling_advae import RelationAutoencoder

    r = _recipe(recipe)
    out = Path(output_dir)
    t0 = time.perf_counter()
    transfer_datasets = eval_overrides.get("transfer_datasets", r.eval.transfer_datasets)
    novel = f" and {', '.join(transfer_datasets)} (unseen shapes)" if transfer_datasets else ""
    _stage(f"[1/3] datasets: {r.train_dataset} (training), {r.eval.dataset} (evaluation){novel}")
    crop = ADVAEConfig(**r.model_overrides).crop  # every variant shares the recipe's architecture and crops
    # The evaluation's labels and baselines read the default crops, the encoders theirs.
    held_out_crops = (CropConfig(),) + ((crop,) if crop != CropConfig() else ())
    # Every dataset the run reads is rendered and its crops cut (cached on disk) here, so that the evaluation's
    # time is the evaluation's; each dataset is a job of the executor, side by side.
    _prepare_datasets(
        [(r.train_dataset, None, (crop,))]
        + [(spec, None, (crop,)) for spec in _variant_datasets(r)]
        + [(r.eval.dataset, r.eval.dataset_version, held_out_crops)]
        + [(spec, None, held_out_crops) for spec in transfer_datasets],
        executor,
        workers,
        address,
        progress,
    )
    train_ds = load_dataset(r.train_dataset, progress=progress)
    eval_ds = load_dataset(r.eval.dataset, r.eval.dataset_version, progress=progress)
    held_out = [eval_ds] + [load_dataset(spec, progress=progress) for spec in transfer_datasets]
    for ds in held_out:  # read back from the crop cache, once per process
        for c in held_out_crops:
            ds.pairs(c, progress=progress)
    t_datasets = time.perf_counter() - t0
    t_train = time.perf_counter()
    model_dirs = train_encoders(
        recipe,
        out,
        progress=progress,
        workers=workers,
        seed_groups=seed_groups,
        dataset=train_ds,
        executor=executor,
        address=address,
    )
    train_seconds = time.perf_counter() - t_train
    groups: dict[str, list] = {label: [] for label in r.variants}
    for (label, _seed), model_dir in model_dirs.items():
        groups[label].append(RelationAutoencoder.from_pretrained(model_dir))
    _stage(f"[3/3] evaluation on {eval_ds.name}@{eval_ds.version}")
    labels = set(r.variants)
    eval_overrides.setdefault("comparisons", tuple((a, b) for a, b in COMPARISONS if {a, b} <= labels))
    eval_overrides.setdefault("noise_pair", NOISE_PAIR if set(NOISE_PAIR) <= labels else None)
    eval_overrides.setdefault(
        "target_variants", tuple((v, BEST_CONTROL) for v in (BEST_VARIANT, "advae") if {v, BEST_CONTROL} <= labels)
    )
    cfg = dataclasses.replace(r.eval, output_dir=str(out / "eval"), progress=progress, **eval_overrides)
    provenance = {
        "reproduce_recipe": r.name,
        "train_recipe": r.train_recipe,
        "train_epochs": r.train_epochs,
        "seeds": r.seeds,
        "train_dataset": f"{train_ds.name}@{train_ds.version}",
        "seed_groups": _use_seed_groups(seed_groups),
        "train_precision": _train_precision(r),
        "seconds_before_evaluation": round(time.perf_counter() - t0, 1),
        "dataset_seconds": round(t_datasets, 1),
        "training_seconds": round(train_seconds, 1),
    }
    results = evaluate(
        groups, cfg, dataset=eval_ds, calibration_pairs=train_ds.pairs(crop, progress=False), provenance=provenance
    )
    _stage(f"done in {(time.perf_counter() - t0) / 60:.1f} min: {out / 'eval' / 'report.md'}")
    return results


def _train_precision(r: ReproduceRecipe) -> str:
    """What the encoders' training precision resolves to here, and why (it changes the trained encoders)."""
    from ..train.recipes import get_recipe
    from ..train.trainer import resolve_device
    from ..utils.amp import choose_precision

    requested = r.train_overrides.get("precision") or get_recipe(r.train_recipe).precision
    choice = choose_precision(requested, resolve_device(r.train_overrides.get("device", "auto")))
    return f"{choice.used} ({choice.requested}: {choice.reason})"


def _recipe(name: str) -> ReproduceRecipe:
    try:
        return REPRODUCE_RECIPES[name]
    except KeyError:
        raise UnknownNameError(
            f"unknown reproduce recipe {name!r}; choose one of {sorted(REPRODUCE_RECIPES)}"
        ) from None


def train_encoders(
    recipe: str = "quick",
    output_dir: str | Path = "outputs/reproduce",
    progress: bool = True,
    workers: int | None = None,
    seed_groups: bool | None = None,
    dataset=None,
    executor: str | Executor = "local",
    address: str | None = None,
) -> dict[tuple[str, int], Path]:
    """Stage 2 of ``reproduce``: train every (variant, seed) of the recipe that is not trained yet into
    ``output_dir/train/VARIANT-seedS/model`` (see ``reproduce`` for ``workers``, ``executor``, ``address`` and
    ``seed_groups``); returns those folders by (variant, seed), in the recipe's order."""
    from ..data.loading import load_dataset
    from ..models.configuration_advae import ADVAEConfig
    from ..train.trainer import TrainConfig, train_group

    r = _recipe(recipe)
    out = Path(output_dir)
    train_ds = dataset if dataset is not None else load_dataset(r.train_dataset, progress=progress)
    crop = ADVAEConfig(**r.model_overrides).crop  # every variant shares the recipe's architecture and crops
    train_ds.pairs(crop, progress=progress)  # decode once: every run (and worker) reads the crop cache
    runs = [(label, seed) for seed in range(r.seeds) for label in r.variants]
    recipe_steps = _recipe_steps(r, len(train_ds.pairs(crop, progress=False)))
    configs = {}
    for label, seed in runs:
        v = VARIANTS[label]
        run_dir = _run_dir(out, label, seed)
        budget = {} if v.dataset is None else {"max_steps": recipe_steps}  # a set of its own: the recipe's steps
        configs[(label, seed)] = TrainConfig(
            model=v.model,
            recipe=r.train_recipe,
            dataset=v.dataset or train_ds.name,
            dataset_version=None if v.dataset else train_ds.version,
            counterfactual=v.counterfactual,
            output_dir=str(run_dir),
            seed=seed,
            noise_seed=seed + v.noise_seed_offset,
            epochs=r.train_epochs,
            model_overrides={**r.model_overrides, **v.overrides},
            progress=progress,
            **(r.train_overrides | budget),
        )
    todo = [
        k for k in runs if not (Path(configs[k].output_dir) / "model" / "config.json").exists()
    ]  # atomic: present = done
    for k in set(runs) - set(todo):
        _check_architecture(Path(configs[k].output_dir) / "model", r.model_overrides | VARIANTS[k[0]].overrides)
    grouped = _use_seed_groups(seed_groups) and r.seeds > 1
    # A job: the configs trained together and the group's folder (None: one seed alone, in its own folder).
    if grouped:
        # A variant with any seed left trains as its whole group, so the group (and its folder's checkpoint) is
        # always the same one: a group that finished but was stopped while saving its members resumes at its
        # last step and only saves them again.
        jobs = [
            ([configs[(label, s)] for s in range(r.seeds)], str(out / "train" / f"{label}-group"))
            for label in r.variants
            if any(k[0] == label for k in todo)
        ]
    else:
        jobs = [([configs[k]], None) for k in todo]
    what = "seed groups" if grouped else "encoders"
    pool = _train_executor(executor, workers, address) if jobs else None
    if pool is not None and pool.kind != "inline":
        _stage(
            f"[2/3] training {len(todo)} of {len(runs)} encoders as {len(jobs)} {what} ({r.train_recipe} recipe) in "
            f"{pool.describe()}"
        )
        try:
            entries = [train_ds.entry] + [load_dataset(spec, progress=False).entry for spec in _variant_datasets(r)]
            _train_parallel(jobs, pool, progress, entries)
        finally:
            if pool is not executor:  # made here: release its workers (a caller's executor stays the caller's)
                pool.close()
    else:
        for k, (cfgs, group_dir) in enumerate(jobs, 1):
            seeds = ", ".join(str(c.seed) for c in cfgs)
            _stage(
                f"[2/3] training {k}/{len(jobs)}: {Path(cfgs[0].output_dir).name.rsplit('-seed', 1)[0]}, seed{'s' if len(cfgs) > 1 else ''} "
                f"{seeds} ({r.train_recipe} recipe)"
            )
            own_set = cfgs[0].dataset == train_ds.name
            train_group(cfgs, dataset=train_ds if own_set else None, group_dir=group_dir)
    return {k: Path(configs[k].output_dir) / "model" for k in runs}


def _prepare_datasets(jobs: list, executor: str | Executor, workers: int | None, address: str | None, progress: bool):
    """Render (or fetch) every ``(name, version, crops)`` of ``jobs`` and cut its crops into the crop cache, each
    dataset a job of the executor (the trainings' executor), the largest first."""
    import functools

    from ..data.registry import get_dataset_entry

    def entry(name, version):
        try:
            return get_dataset_entry(name, version)
        except KeyError:  # a dataset file's path, not a registered name
            return None

    entries = [e for e in (entry(n, v) for n, v, _ in jobs) if e is not None]
    scenes = [e.recipe.n_scenes if (e := entry(n, v)) is not None else 0 for n, v, _ in jobs]
    order = sorted(range(len(jobs)), key=lambda i: -scenes[i])
    pool = _train_executor(executor, workers, address)
    try:
        pool.run(
            functools.partial(_prepare_dataset, entries=entries, progress=progress and pool.kind == "inline"),
            [jobs[i] for i in order],
            desc="datasets",
            unit="scene",
            progress=progress and pool.kind != "inline",
            weights=[max(1, scenes[i]) for i in order],
            label=lambda job: job[0].split("/")[-1],
        )
    finally:
        if pool is not executor:
            pool.close()


def _prepare_dataset(job: tuple, entries: list, progress: bool = False) -> None:
    """One job of ``_prepare_datasets`` in a worker: a dataset loaded (rendered when no copy is found) and its
    crops cut into the crop cache."""
    from ..data.loading import load_dataset

    _register(entries)
    name, version, crops = job
    ds = load_dataset(name, version, progress=progress)
    for c in crops:
        ds.pairs(c, progress=progress)


def _register(entries: list) -> None:
    """Register in this process the datasets that the caller registered at run time (a user catalog)."""
    from ..data.registry import get_dataset_entry, register_dataset

    for entry in entries:
        try:
            get_dataset_entry(entry.name, entry.version)
        except KeyError:
            register_dataset(entry)


def _variant_datasets(r: ReproduceRecipe) -> list[str]:
    """The training sets (and counterfactual renders) of the recipe's variants that bring their own."""
    specs = [s for label in r.variants for s in (VARIANTS[label].dataset, VARIANTS[label].counterfactual) if s]
    return list(dict.fromkeys(specs))


def _recipe_steps(r: ReproduceRecipe, n_pairs: int) -> int:
    """The optimiser steps of the recipe on its own training set (``n_pairs`` pairs): the budget of a variant
    that trains on another set (``r.train_overrides["max_steps"]`` caps it, as it caps every run)."""
    from ..train.recipes import get_recipe

    tr = get_recipe(r.train_recipe)
    batch = r.train_overrides.get("batch_size") or tr.batch_size
    steps = (r.train_epochs or tr.epochs) * max(1, n_pairs // batch)
    cap = r.train_overrides.get("max_steps")
    return steps if cap is None else min(steps, cap)


def _run_dir(out: Path, label: str, seed: int) -> Path:
    return out / "train" / f"{label}-seed{seed}"


def trained_encoders(output_dir: str | Path, variant: str) -> list:
    """The finished encoders of ``variant`` in a reproduce output folder (``train/VARIANT-seedS/model``), in seed
    order: what ``train_encoders`` wrote, e.g. for a comparison on validation scenes."""
    from ..models.modeling_advae import RelationAutoencoder

    dirs = (Path(output_dir) / "train").glob(f"{variant}-seed*/model")
    return [
        RelationAutoencoder.from_pretrained(d)
        for d in sorted(dirs, key=lambda p: int(p.parent.name.rsplit("seed", 1)[1]))
    ]


def _check_architecture(model_dir: Path, overrides: dict) -> None:
    """Refuse to reuse an encoder an older recipe trained with other settings than this recipe's."""
    import json

    from ..models.configuration_advae import ADVAEConfig

    want = ADVAEConfig(**overrides).to_dict()
    have = json.loads((model_dir / "config.json").read_text())
    differ = sorted(
        k for k in ("image_size", "hidden_dims", "latent_dim", "crop", *overrides) if have.get(k) != want.get(k)
    )
    if differ:
        raise ConfigError(
            f"{model_dir} was trained with other settings than this recipe's ({', '.join(differ)}: "
            f"{ {k: have.get(k) for k in differ} } vs { {k: want.get(k) for k in differ} }); pass another "
            f"--output-dir, or delete {model_dir.parent} to retrain it"
        )


def _train_workers() -> int:
    import os

    import torch

    return 1 if torch.cuda.is_available() else min(2, os.cpu_count() or 1)


def _train_executor(executor: str | Executor, workers: int | None, address: str | None) -> Executor:
    """The executor of the trainings: one given, or one made by name (local: ``_train_workers()`` processes
    unless ``workers`` says; ray: ``workers`` caps the tasks in flight, else the cluster's CPUs decide)."""
    from ..utils.executor import make_executor

    if isinstance(executor, Executor):
        return executor
    if executor == "local" and workers is None:
        workers = _train_workers()
    return make_executor(executor, workers=workers, address=address)


def _use_seed_groups(seed_groups: bool | None) -> bool:
    """``seed_groups``, or by default: on a GPU."""
    import torch

    return torch.cuda.is_available() if seed_groups is None else seed_groups


def _train_one(job: tuple[list, str | None], entries: list) -> list[str]:
    """One job of ``_train_parallel`` in a worker (its torch threads set by the executor): a seed, or a seed
    group, trained (or resumed) into its folders."""
    from ..train.trainer import train_group

    _register(entries)
    cfgs, group_dir = job
    return [str(p) for p in train_group([dataclasses.replace(c, progress=False) for c in cfgs], group_dir=group_dir)]


def _train_parallel(jobs: list, executor: Executor, progress: bool, entries: list) -> None:
    import functools

    executor.run(
        functools.partial(_train_one, entries=entries),
        jobs,
        desc="train encoders",
        unit="encoder",
        progress=progress,
        weights=[len(cfgs) for cfgs, _ in jobs],
        label=lambda job: Path(job[1] or job[0][0].output_dir).name,
    )


def _stage(msg: str) -> None:
    from tqdm.auto import tqdm

    tqdm.write(msg)  # stage lines between the progress bars (the CLI's logger would print them twice)

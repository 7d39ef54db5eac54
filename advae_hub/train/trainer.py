"""The trainer: VAE / DVAE / ADVAE on a relation dataset's pair crops.

- Deterministic order: epoch e visits samples in the permutation drawn from (seed, e), so a resumed run
  replays exactly what the uninterrupted one would have (model, optimizers, schedulers and RNG restored).
- Atomic checkpoints every ``checkpoint_every`` steps or ``checkpoint_every_s`` seconds, at each epoch end and at
  the last step, under ``out/checkpoints`` (``advae_hub.train.state.TrainingRun``); the loss history is appended
  to ``out/history.jsonl`` as training goes, and ``history.json`` is written from it at the end.
- Data parallel over torch.distributed (launch with ``torchrun --nproc-per-node N``; gloo on CPU, NCCL on
  GPUs): each rank takes a slice of every global batch and gradients are averaged across ranks.
- Seed groups: ``train_group`` (or ``TrainConfig.seeds``) trains K seeds of one configuration as one batched
  computation (``advae_hub.models._seeds``: grouped convolutions, per-seed batch-norm channels, one noise stream
  per seed), the same loop as one seed; each seed follows the trajectory it follows alone, up to float rounding.
- ``train_group`` is ``TrainingSession.setup``, ``run`` and ``save``: a custom loop (logging, early stopping) calls
  the session's ``step()`` itself and gets the same weights step for step.
- ADVAE alternates: the generator (theta, phi) minimises L_VAE - lambda * min(L_ADV, blind) (plus the
  optional identity-adversary and independence terms, ``RelationAutoencoder.identity_terms``), then the
  adversaries take ``adv_steps`` steps on the detached posterior mean mu_p. ``blind`` is the error of a
  running mean of earlier object images (out of sample): beyond it the adversary knows nothing from e_ij.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from ..errors import AdvaeHubError, ConfigError
from ..models.configuration_advae import ADVAEConfig
from ..models.modeling_advae import MODEL_CLASSES, NoiseStreams, RelationAutoencoder, group_batches, seed_cat
from ..utils.amp import PrecisionChoice, autocast, check_precision, choose_precision
from ..utils.hardware import cpu_kind
from ..utils.progress import progress_bar
from .augment import augmentation_generator, permute_colors
from .checkpoint import load_legacy_checkpoint
from .recipes import TrainRecipe, get_recipe
from .state import TrainingRun, TrainObjects

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """One training run.

    Attributes:
        model: ``vae``, ``dvae`` or ``advae``.
        recipe: ``quick`` or ``paper`` (see advae_hub.train.recipes).
        dataset: registered dataset name or the path of a dataset file (.yaml; default: the recipe's).
        dataset_root: the dataset's directory when it is not in the advae_hub cache (``--root``).
        dataset_version: its version (default: newest); with ``episodes``, the episode dataset's version.
        episodes: train on the relation crops of a recorded episode dataset's frames instead (every frame in which
            the arm hides no object; ``advae-hub record`` lists them), e.g. ``advae-hub/tabletop-undirected``:
            unsupervised adaptation of a pretrained encoder (``init_from``) to the arm's camera, no labels. From
            Python, pass the loaded episodes too: ``train(cfg, dataset=load_episodes(cfg.episodes))``.
        output_dir: where checkpoints, curves, grids and the final model go.
        seed: controls initialisation, sample order and (unless ``noise_seed``) sampling noise.
        seeds: train these seeds at once, as one batched computation (``train_group``); seed S's model, history
            and plots go to ``output_dir/seed-S``, the group's checkpoints to ``output_dir``. Each seed draws its
            noise from its own seed (``seed`` and ``noise_seed`` must be left unset). Pays where one model leaves
            the device idle (a GPU, small models); on a 2-core CPU, one seed per process is as fast.
        noise_seed: seed of the sampling-noise stream alone (default: ``seed``); two runs that differ only here
            measure the noise floor of an evaluation.
        epochs / batch_size / lr: override the recipe.
        max_steps: stop after this many steps in total (for smoke runs); the run can be resumed later.
        checkpoint_every / checkpoint_every_s: a checkpoint is written after every step whose count is a multiple
            of ``checkpoint_every``, and after any step that ends ``checkpoint_every_s`` seconds or more after the
            last checkpoint (or the start of this process), whichever comes first; also at each epoch's end and
            at the last step. ``None`` turns either rule off. Checkpoints do not change the weights (except
            under data parallelism, where each one syncs the buffers from rank 0).
        resume: continue from the newest checkpoint in ``output_dir`` (it must have been written with the same
            settings, except epochs, max_steps, checkpointing, device and progress); False deletes it and the
            history and starts over. A checkpoint of the earlier layout (``out/checkpoint``) is moved to the
            current one and resumed exactly.
        counterfactual: the counterfactual render of ``dataset`` (``name`` or ``name@version``; the same geometry
            in other colours, e.g. ``advae-hub/tabletop-relations-random-recolor``) whose pair crops the invariance
            term (``ADVAEConfig.invariance_weight``, through ``model_overrides``) compares with each batch's.
        init_from: start from pretrained weights (a directory, Hub id or zoo name) to fine-tune.
        model_overrides: architecture fields (e.g. ``{"hidden_dims": [8, 16, 32, 32, 32]}`` for tests).
        precision: override the recipe's ``auto`` / ``fp32`` / ``bf16`` (``advae_hub.utils.amp.choose_precision``).
        device: ``auto`` (the local rank's GPU when there is one, else CPU), ``cpu`` or ``cuda[:N]``.
        progress: show progress bars.
    """

    model: str = "advae"
    recipe: str = "quick"
    dataset: str | None = None
    dataset_version: str | None = None
    dataset_root: str | None = None
    episodes: str | None = None
    output_dir: str = "outputs/train"
    seed: int = 0
    seeds: list[int] | None = None
    noise_seed: int | None = None
    epochs: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    max_steps: int | None = None
    checkpoint_every: int | None = 50
    checkpoint_every_s: float | None = 300.0
    counterfactual: str | None = None
    init_from: str | None = None
    model_overrides: dict = field(default_factory=dict)
    precision: str | None = None
    device: str = "auto"
    progress: bool = True
    resume: bool = True

    def __post_init__(self):
        if self.model not in MODEL_CLASSES:
            raise ConfigError(f"model must be one of {sorted(MODEL_CLASSES)}, got {self.model!r}")
        get_recipe(self.recipe)  # an unknown recipe -> UnknownNameError listing the recipes
        if self.precision is not None:  # None: the recipe's
            check_precision(self.precision)
        if not re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", self.device):
            raise ConfigError(f"device must be auto, cpu, mps, cuda or cuda:N, got {self.device!r}")
        for name in ("epochs", "batch_size", "max_steps"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1 (or null for the recipe's), got {getattr(self, name)}")
        if self.lr is not None and not self.lr > 0:
            raise ConfigError(f"lr must be > 0 (or null for the recipe's), got {self.lr}")
        if self.checkpoint_every is not None and self.checkpoint_every < 1:
            raise ConfigError(f"checkpoint_every must be >= 1 (or null), got {self.checkpoint_every}")
        if self.checkpoint_every_s is not None and not self.checkpoint_every_s > 0:
            raise ConfigError(f"checkpoint_every_s must be > 0 (or null), got {self.checkpoint_every_s}")
        if self.seeds is not None:
            self.seeds = [int(x) for x in self.seeds]
            if not self.seeds or len(set(self.seeds)) != len(self.seeds):
                raise ConfigError(f"seeds must be distinct and at least one, got {self.seeds}")
            if self.noise_seed is not None or self.seed != 0:
                raise ConfigError(
                    "seeds trains each seed with its own noise: leave seed and noise_seed unset (or train "
                    "one seed at a time with --seed / --noise_seed; from Python, train_group takes a config per seed)"
                )

    @property
    def noise_stream_seed(self) -> int:
        """The seed of the sampling noise: ``noise_seed``, else ``seed``."""
        return self.seed if self.noise_seed is None else self.noise_seed

    def group_members(self) -> list["TrainConfig"]:
        """One config per seed of ``seeds`` (output ``output_dir/seed-S``), or [self]."""
        if self.seeds is None:
            return [self]
        return [
            dataclasses.replace(self, seeds=None, seed=x, output_dir=str(Path(self.output_dir) / f"seed-{x}"))
            for x in self.seeds
        ]


# TrainConfig fields a resumed run may change: they do not alter the trajectory of the steps already taken.
_RESUMABLE_CHANGES = (
    "output_dir",
    "seeds",
    "dataset_root",
    "epochs",
    "max_steps",
    "checkpoint_every",
    "checkpoint_every_s",
    "device",
    "progress",
    "resume",
)


@dataclass
class FinetuneConfig(TrainConfig):
    """``advae-hub finetune``: a TrainConfig that starts from ``init_from`` (required) and by default trains
    on the novel-object dataset; ``model`` is taken from the pretrained model's config."""

    dataset: str | None = "advae-hub/tabletop-relations-novel"
    output_dir: str = "outputs/finetune"

    def __post_init__(self):
        if not self.init_from:
            raise ConfigError("finetune needs init_from (--from): a directory, Hub id or zoo name")
        super().__post_init__()


def _dist():
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _optimized(opt: torch.optim.Optimizer) -> list[torch.nn.Parameter]:
    return [p for group in opt.param_groups for p in group["params"]]


def _average_grads(params, world: int) -> None:
    if world == 1:
        return
    for p in params:
        if p.grad is not None:
            dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
            p.grad /= world


def _rank0_decides(flag: bool, world: int, device) -> bool:
    """Rank 0's ``flag`` on every rank (a decision taken from a clock must be the same everywhere)."""
    if world == 1:
        return flag
    t = torch.tensor([int(flag)], device=device)
    dist.broadcast(t, 0)
    return bool(t.item())


def _sync_buffers(model, world: int) -> None:
    if world == 1:
        return
    for b in model.buffers():
        dist.broadcast(b, 0)


def _counterfactual_pairs(cfg: TrainConfig, model, dataset, scenes, progress: bool):
    """The pair crops of ``cfg.counterfactual`` that the invariance term compares with ``dataset``'s, pair for pair
    (None without the term); refuses a counterfactual whose geometry is not the dataset's."""
    from ..data.loading import load_dataset
    from ..data.schema import GEOMETRY_KEYS

    weight = model.config.invariance_weight
    if not weight and not cfg.counterfactual:
        return None
    if not cfg.counterfactual:
        raise ConfigError(
            f"invariance_weight={weight} compares each pair with its counterfactual render: pass counterfactual="
            "the re-render of the training set in other colours (e.g. --counterfactual "
            "advae-hub/tabletop-relations-random-recolor for advae-hub/tabletop-relations-random), or set "
            "invariance_weight to 0"
        )
    if not weight:
        raise ConfigError(
            f"counterfactual={cfg.counterfactual!r} is read by the invariance term only: set invariance_weight > 0 "
            "(--model_overrides '{\"invariance_weight\": 1.0}') or drop counterfactual"
        )
    cf = load_dataset(cfg.counterfactual, root=None, progress=progress)
    base, other = dataset.geometry(), cf.geometry()
    differ = [k for k in GEOMETRY_KEYS if k in base and not np.array_equal(base[k], other.get(k))]
    if differ:
        raise ConfigError(
            f"{cf.name}@{cf.version} is no counterfactual render of {dataset.name}@{dataset.version}: their "
            f"{', '.join(differ)} differ. A counterfactual is the same recipe with SceneConfig.recolor_seed set "
            "(the same arrangements in other colours)"
        )
    model.config.counterfactual_dataset = f"{cf.name}@{cf.version}"
    return cf.pairs(model.transforms(), scenes=scenes, progress=progress)


def build_model(cfg: TrainConfig, recipe: TrainRecipe, dataset) -> RelationAutoencoder:
    if cfg.init_from:
        model = MODEL_CLASSES[cfg.model].from_pretrained(cfg.init_from).train()
        return model
    fields = {"kld_weight": recipe.kld_weight, "adv_weight": recipe.adv_weight, **cfg.model_overrides}
    conf = ADVAEConfig(model_type=cfg.model, **fields)
    return MODEL_CLASSES[cfg.model](conf)


def resolve_device(spec: str) -> torch.device:
    if spec != "auto":
        return torch.device(spec)
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    return torch.device("cpu")


def _value(v: torch.Tensor):
    """A logged loss: a float, or one per seed of a group."""
    v = v.detach()
    return float(v) if v.dim() == 0 else v.tolist()


def _gen_step(model, batch, opts, world, amp_dtype=None, step: int = 0, noise: NoiseStreams | None = None):
    o_i, o_j, p_ij, *counterfactual = batch  # the counterfactual render's pair crops, with invariance_weight
    advae = model.config.model_type == "advae"
    # The parameter lists the optimizers hold: walking the model's named parameters at every step (twice for the
    # adversary, once for the gradient averaging) cost about 3 % of a quick-recipe step on one CPU thread.
    gen_params = _optimized(opts["gen"])
    adv_params = _optimized(opts["adv"]) if advae else []
    # Adversary weights are frozen for the generator step; their outputs still carry gradients to e_ij, and
    # reusing the forward pass's adv_recon saves a decoder pass per step.
    for p in adv_params:
        p.requires_grad_(False)
    with autocast(o_i.device.type, amp_dtype):
        out = model(o_i, o_j, p_ij, noise=noise)
        losses = model.vae_loss(out, o_i, o_j, p_ij)
        total = losses["vae"]
        if counterfactual:
            losses["invariance"] = model.invariance_loss(out, counterfactual[0])
            total = total + model.config.invariance_weight * losses["invariance"]
        labels = None
        if advae:
            terms = model.identity_terms(out, step)
            labels = terms.pop("pseudo_labels", None)
            total = total + terms.pop("penalty")
            losses.update({k: v.detach() for k, v in terms.items()})
    for p in adv_params:
        p.requires_grad_(True)
    opts["gen"].zero_grad(set_to_none=True)
    total.sum().backward()  # a group's seeds own disjoint parameters: the sum gives each its own gradient
    _average_grads(gen_params, world)
    opts["gen"].step()
    losses["gen"] = total.detach()
    if advae:
        e_ij = model.adversary_input(out).detach()
        for _ in range(model.config.adv_steps):  # extra steps reuse the batch: only the adversaries run
            with autocast(o_i.device.type, amp_dtype):
                adv_losses = model.adversary_step_loss(e_ij, o_i, o_j, labels, mu_p=out["mu_p"].detach())
            opts["adv"].zero_grad(set_to_none=True)
            sum(adv_losses.values()).sum().backward()
            _average_grads(adv_params, world)
            opts["adv"].step()
        losses.update({k: v.detach() for k, v in adv_losses.items()})
        losses["adv_over_blind"] = adv_losses["adv"].detach() / losses["blind"].clamp_min(1e-12)
        # The bound and the pseudo-labels learn from this batch only after it was scored: out of sample.
        model.blind.update(seed_cat([o_i, o_j], model.seeds))
        if labels is not None:
            model.pseudo_labels.update(out["mu_o"][o_i.shape[0] :].detach(), labels)
    return {k: _value(v) for k, v in losses.items()}


def _migrate_legacy_checkpoint(
    legacy: Path, run: TrainingRun, objects: TrainObjects, settings: dict, rank: int, world: int
) -> dict:
    """Resume a checkpoint of the earlier layout (``out/checkpoint``): restore it, write it and its loss history
    in the current layout, then delete it. Returns the trainer counters."""
    if rank == 0:
        run.start(objects, settings, resume=False)  # nothing of the current layout exists to keep
    state = load_legacy_checkpoint(legacy, objects.modules["model"], objects.optimizers, objects.schedulers)
    history = state.pop("history")
    state.pop("config", None)
    if rank == 0:
        for record in history:
            run.log(record)
        run.save(state["global_step"], objects, state)
        log.info("moved the checkpoint of the earlier layout %s to %s", legacy, run.latest())
    if world > 1:
        dist.barrier()  # every rank has read it
    if rank == 0:
        trash = legacy.with_name(f".{legacy.name}.migrated-{os.getpid()}")
        os.rename(legacy, trash)
        shutil.rmtree(trash, ignore_errors=True)
    return state


def train(cfg: TrainConfig, dataset=None, scenes=None) -> Path:
    """Train (or resume) and return the directory of the saved model (``output_dir/model``; with ``seeds``, the
    ``output_dir`` whose ``seed-S/model`` hold them). ``scenes`` restricts training to those scene indices of the
    dataset (e.g. the adaptation half of a held-out set)."""
    if cfg.seeds is None:
        return train_group([cfg], dataset=dataset, scenes=scenes)[0]
    train_group(cfg.group_members(), dataset=dataset, scenes=scenes, group_dir=cfg.output_dir)
    return Path(cfg.output_dir)


_PER_SEED = ("seed", "noise_seed", "output_dir")  # what the configs of one group may differ in


def _group_settings(cfgs: list[TrainConfig]) -> dict:
    """What must not change between an interrupted run and its resumption; a group adds its seeds."""
    settings = {k: v for k, v in asdict(cfgs[0]).items() if k not in _RESUMABLE_CHANGES}
    if settings["counterfactual"] is None:  # checkpoints written before the field lack it
        del settings["counterfactual"]
    if len(cfgs) > 1:
        for k in ("seed", "noise_seed"):
            settings.pop(k)
        settings["group_seeds"] = [c.seed for c in cfgs]
        settings["group_noise_seeds"] = [c.noise_stream_seed for c in cfgs]
    return settings


def train_group(cfgs: list[TrainConfig], dataset=None, scenes=None, group_dir: str | Path | None = None) -> list[Path]:
    """Train K configurations that differ only in ``seed``, ``noise_seed`` and ``output_dir`` as one seed group
    (one batched computation; see the module docstring) and return their model directories. The group's
    checkpoints and history go to ``group_dir``; each seed's model, history and plots to its ``output_dir``. One
    config trains alone (``group_dir`` is its ``output_dir``).

    The same as ``TrainingSession.setup(...)``, then ``run()`` and ``save()``; a custom loop drives the session's
    ``step()`` itself."""
    session = TrainingSession.setup(cfgs, dataset=dataset, scenes=scenes, group_dir=group_dir)
    session.run()
    return session.save()


class TrainingSessionError(AdvaeHubError, RuntimeError):
    """A training session was asked for a step after its last one, or to save twice or before any step."""


@dataclass(eq=False, repr=False)
class TrainingSession:
    """One training run (a single config or a seed group), set up and ready to step: the model, its optimizers
    and schedulers, the pair crops, the checkpointed ``TrainingRun`` and the trainer counters.

    ``TrainingSession.setup(cfgs, ...)`` builds it (and resumes from the newest checkpoint, as ``train_group``
    does); each ``step()`` trains one batch exactly as one iteration of ``train_group``'s loop does, so N calls to
    ``step()`` followed by ``save()`` give the weights ``train_group`` gives with ``max_steps=N``. ``run()`` steps
    until ``done`` behind a progress bar. Sampling noise comes from torch's global generator (one seed) or from
    ``noise`` (a group): drawing from torch's global generator between steps changes the noise the next step
    draws. Under torch.distributed, every rank must call ``step()``, ``checkpoint()`` and ``save()`` the same
    number of times (they contain collectives).

    Attributes:
        cfgs: the configs of the group (one per seed).
        recipe: the recipe they train with.
        epochs / batch_size / steps_per_epoch: the resolved schedule (``batch_size`` is the global batch).
        rank / world: this process's rank and the number of processes.
        device: where the model trains.
        memory_format: the model's and batches' memory format (the recipe's ``channels_last``).
        precision: the resolved precision (``advae_hub.utils.amp.choose_precision``).
        model: the model (a stacked ``RelationAutoencoder`` for a group).
        optimizers / schedulers: ``"gen"`` (and ``"adv"`` for ADVAE).
        noise: the group's per-seed noise streams (None for one seed).
        pairs: the pair crops that batches are drawn from.
        counterfactual_pairs: the same pairs' crops in the counterfactual render (None without the invariance term).
        training_run: the checkpoints and loss history under the group's directory.
        objects: what each checkpoint saves and restores.
        state: the counters ``epoch``, ``step_in_epoch``, ``global_step`` and ``train_seconds``.
    """

    cfgs: list[TrainConfig]
    recipe: TrainRecipe
    epochs: int
    batch_size: int
    steps_per_epoch: int
    rank: int
    world: int
    device: torch.device
    memory_format: torch.memory_format
    precision: PrecisionChoice
    model: RelationAutoencoder
    optimizers: dict
    schedulers: dict
    noise: NoiseStreams | None
    pairs: object
    counterfactual_pairs: object
    training_run: TrainingRun
    objects: TrainObjects
    state: dict
    _stopped: bool = field(default=False, init=False)
    _saved: bool = field(default=False, init=False)
    _perms: list | None = field(default=None, init=False)
    _perms_epoch: int | None = field(default=None, init=False)
    _checkpointed_step: int = field(default=0, init=False)
    _unsaved_seconds: float = field(default=0.0, init=False)

    @classmethod
    def setup(
        cls, cfgs: list[TrainConfig], dataset=None, scenes=None, group_dir: str | Path | None = None
    ) -> "TrainingSession":
        """Validate the group, load the dataset (unless given) and its pair crops (``scenes``: only those scene
        indices), build the models (stacked for a group), the optimizers and schedulers, and start the run in
        ``group_dir`` (default: the single config's ``output_dir``): resumed from its newest checkpoint unless
        ``resume`` is False. Arguments as ``train_group``'s."""
        from ..data.loading import load_dataset

        if not cfgs:
            raise ConfigError("train_group needs at least one config")
        cfg, k_seeds = cfgs[0], len(cfgs)
        ref = {f: v for f, v in asdict(cfg).items() if f not in _PER_SEED}
        for other in cfgs[1:]:
            diff = sorted(f for f, v in asdict(other).items() if f not in _PER_SEED and ref[f] != v)
            if diff:
                raise ConfigError(f"the configs of a seed group may differ only in {_PER_SEED}; these differ in {diff}")
        if len({c.seed for c in cfgs}) != k_seeds or len({c.output_dir for c in cfgs}) != k_seeds:
            raise ConfigError(f"a seed group needs distinct seeds and output directories, got {[c.seed for c in cfgs]}")
        if k_seeds > 1 and group_dir is None:
            raise ConfigError("a seed group needs group_dir for its checkpoints")
        rank, world = _dist()
        recipe = get_recipe(cfg.recipe)
        epochs = cfg.epochs or recipe.epochs
        batch_size = cfg.batch_size or recipe.batch_size
        lr = cfg.lr or recipe.lr
        if batch_size % world:
            raise ConfigError(f"batch_size {batch_size} must be divisible by the number of processes {world}")
        out = Path(cfg.output_dir if group_dir is None else group_dir)
        ds_name = cfg.dataset or recipe.dataset
        if cfg.episodes and getattr(dataset, "name", None) != cfg.episodes:
            raise ConfigError(
                f"episodes={cfg.episodes!r} trains on an episode dataset the caller loads (the robot layer sits "
                f"above this one): train(cfg, dataset=advae_hub.robot.episodes.load_episodes({cfg.episodes!r})); "
                "`advae-hub train` and `advae-hub finetune` do it for --episodes"
            )
        dataset = dataset or load_dataset(
            ds_name, cfg.dataset_version, root=cfg.dataset_root, progress=cfg.progress and rank == 0
        )
        members = []
        for c in cfgs:
            torch.manual_seed(c.seed)
            members.append(build_model(c, recipe, dataset))
        model = members[0] if k_seeds == 1 else RelationAutoencoder.stack(members)
        del members
        pairs = dataset.pairs(
            model.transforms(), scenes=scenes, progress=cfg.progress and rank == 0
        )  # the crops the weights expect
        counterfactual_pairs = _counterfactual_pairs(cfg, model, dataset, scenes, cfg.progress and rank == 0)
        n = len(pairs)
        # The noise stream starts after initialisation, so variants that share modules (DVAE, ADVAE, its lambda=0
        # control) share their initialisation, data order and noise at the same seed. A group gives each seed the
        # stream it would draw alone.
        noise_seeds = [c.noise_stream_seed for c in cfgs]
        torch.manual_seed(noise_seeds[0])
        model.config.dataset, model.config.dataset_version = dataset.name, dataset.version
        model.config.recipe = recipe.name
        fmt = torch.channels_last if recipe.channels_last else torch.contiguous_format
        device = resolve_device(cfg.device)
        noise = NoiseStreams(noise_seeds, device) if k_seeds > 1 else None
        precision = choose_precision(cfg.precision or recipe.precision, device)
        if rank == 0:
            log.info("precision %s (%s: %s)", precision.used, precision.requested, precision.reason)
        model = model.to(device=device, memory_format=fmt).train()
        # foreach: the per-tensor loop's arithmetic over all tensors at once, the same weights bit for bit (not so
        # the fused kernel, whose rounding differs); CPUs otherwise get the per-tensor loop.
        opts = {"gen": torch.optim.Adam(model.generator_parameters(), lr=lr, foreach=True)}
        if model.config.model_type == "advae":
            opts["adv"] = torch.optim.Adam(model.adversary_parameters(), lr=lr, foreach=True)
        scheds = {k: torch.optim.lr_scheduler.ExponentialLR(o, gamma=recipe.gamma) for k, o in opts.items()}
        steps_per_epoch = n // batch_size
        if steps_per_epoch == 0:
            raise ConfigError(f"batch_size {batch_size} is larger than the dataset's {n} pairs")
        run = TrainingRun(out, every_steps=cfg.checkpoint_every, every_s=cfg.checkpoint_every_s, writer=rank == 0)
        objects = TrainObjects(
            modules={"model": model},
            optimizers=opts,
            schedulers=scheds,
            device=device,
            stateful={"noise": noise} if noise is not None else {},
        )
        settings = _group_settings(cfgs)
        settings["dataset_resolved"] = f"{dataset.name}@{dataset.version}"
        legacy = out / "checkpoint"
        migrate = k_seeds == 1 and cfg.resume and (legacy / "state.json").exists() and run.latest() is None
        if world > 1:
            dist.barrier()  # every rank has decided before rank 0 writes anything
        if migrate:
            state = _migrate_legacy_checkpoint(legacy, run, objects, settings, rank, world)
        else:
            state = run.start(objects, settings, resume=cfg.resume)
        if state is None:
            state = {"epoch": 0, "step_in_epoch": 0, "global_step": 0, "train_seconds": 0.0}
        elif rank == 0:
            log.info("resuming from %s at epoch %d step %d", run.latest(), state["epoch"], state["step_in_epoch"])
        _sync_buffers(model, world)
        if world > 1:
            for p in model.parameters():
                dist.broadcast(p.data, 0)
        session = cls(
            cfgs=list(cfgs),
            recipe=recipe,
            epochs=epochs,
            batch_size=batch_size,
            steps_per_epoch=steps_per_epoch,
            rank=rank,
            world=world,
            device=device,
            memory_format=fmt,
            precision=precision,
            model=model,
            optimizers=opts,
            schedulers=scheds,
            noise=noise,
            pairs=pairs,
            counterfactual_pairs=counterfactual_pairs,
            training_run=run,
            objects=objects,
            state=state,
        )
        session._checkpointed_step = state["global_step"]  # a fresh run (0) or the checkpoint it resumed
        # a run resumed at its max_steps (a build or study rerun after training ended) is done: it takes no step
        session._stopped = cfgs[0].max_steps is not None and state["global_step"] >= cfgs[0].max_steps
        return session

    def __repr__(self) -> str:
        return (
            f"TrainingSession({self.label!r}, step {self.global_step}/{self.total_steps}, epoch {self.epoch}, "
            f"done={self.done})"
        )

    @property
    def label(self) -> str:
        """The model type, and the number of seeds of a group."""
        k = len(self.cfgs)
        return self.cfgs[0].model if k == 1 else f"{self.cfgs[0].model} x{k} seeds"

    @property
    def global_step(self) -> int:
        """Steps trained so far, those of the run this session resumed included."""
        return self.state["global_step"]

    @property
    def epoch(self) -> int:
        """The epoch the next step belongs to (``epochs`` once all are trained)."""
        return self.state["epoch"]

    @property
    def total_steps(self) -> int:
        """``epochs * steps_per_epoch``: the length of the whole schedule, ignoring ``max_steps``."""
        return self.epochs * self.steps_per_epoch

    @property
    def done(self) -> bool:
        """No step is left: every epoch is trained, a step of this session reached ``max_steps``, or the session
        is saved. A run resumed at or past ``max_steps`` is done before its first step."""
        return self._saved or self._stopped or self.state["epoch"] >= self.epochs

    def _next_batch(self) -> list[torch.Tensor]:
        """This rank's slice of the next global batch, in the order that epoch ``epoch`` draws from each seed."""
        state, bs, cfgs = self.state, self.batch_size, self.cfgs
        if self._perms_epoch != state["epoch"]:
            n = len(self.pairs)
            self._perms = [
                torch.randperm(n, generator=torch.Generator().manual_seed(c.seed * 100003 + state["epoch"]))
                for c in cfgs
            ]
            self._perms_epoch = state["epoch"]
        step, per_rank = state["step_in_epoch"], bs // self.world
        idx = [
            perm[step * bs : (step + 1) * bs][self.rank * per_rank : (self.rank + 1) * per_rank] for perm in self._perms
        ]
        samples = [self.pairs.batch(i) for i in idx]
        if self.counterfactual_pairs is not None:  # the same pairs' crops in the counterfactual render
            samples = [(*t, self.counterfactual_pairs.pair_batch(i)) for t, i in zip(samples, idx)]
        if self.model.config.color_permutation:  # one permutation per sample, alike in all its crops
            samples = [
                permute_colors(t, augmentation_generator(c.seed, state["global_step"])) for t, c in zip(samples, cfgs)
            ]
        tensors = samples[0] if len(cfgs) == 1 else group_batches(samples)
        return [t.to(self.device).contiguous(memory_format=self.memory_format) for t in tensors]

    def step(self) -> dict:
        """Train one batch: the generator step (and ADVAE's adversary steps), the loss record in the history, the
        schedulers' step at an epoch's end, and a checkpoint when one is due. Returns the step's losses (floats;
        a list with one value per seed for a group). Raises ``TrainingSessionError`` once ``done``."""
        if self._saved:
            raise TrainingSessionError("this training session is saved: set up a new one to train further")
        if self.done:
            raise TrainingSessionError(
                f"this training session is done at step {self.global_step} (epoch {self.epoch} of {self.epochs}"
                + (f", max_steps {self.cfgs[0].max_steps}" if self._stopped else "")
                + "): save() it, or set up a new one with more epochs or max_steps to train further"
            )
        t0 = time.perf_counter()
        state = self.state
        batch = self._next_batch()
        losses = _gen_step(
            self.model,
            batch,
            self.optimizers,
            self.world,
            self.precision.dtype,
            step=state["global_step"],
            noise=self.noise,
        )
        if self.rank == 0:
            self.training_run.log({"step": state["global_step"], "epoch": state["epoch"], **losses})
        state["global_step"] += 1
        state["step_in_epoch"] += 1
        last = state["step_in_epoch"] == self.steps_per_epoch
        if last:
            for s in self.schedulers.values():
                s.step()
            state["epoch"] += 1
            state["step_in_epoch"] = 0
        max_steps = self.cfgs[0].max_steps
        if max_steps is not None and state["global_step"] >= max_steps:
            self._stopped = True
        due = last or self._stopped or self.training_run.due(state["global_step"])
        if self.cfgs[0].checkpoint_every_s is not None:
            due = _rank0_decides(due, self.world, self.device)
        self._unsaved_seconds += time.perf_counter() - t0
        if due:
            self.checkpoint()
        return losses

    def checkpoint(self) -> None:
        """Write a checkpoint of the current step, from which a later run resumes exactly. Every rank must call
        it (buffers are synced from rank 0 first); rank 0 writes. ``step()`` calls it when one is due."""
        t0 = time.perf_counter()
        _sync_buffers(self.model, self.world)  # a collective: every rank takes part, rank 0 writes
        if self.rank == 0:
            self.state["train_seconds"] += self._unsaved_seconds + time.perf_counter() - t0
            self._unsaved_seconds, t0 = 0.0, time.perf_counter()
            self.training_run.save(self.state["global_step"], self.objects, self.state)
        self._unsaved_seconds += time.perf_counter() - t0
        self._checkpointed_step = self.state["global_step"]

    def run(self) -> None:
        """Step until ``done``, behind a progress bar (rank 0, with ``progress``)."""
        cfg = self.cfgs[0]
        bar = progress_bar(  # a max_steps run ends early: its bar (and its time estimate) ends there too
            total=min(self.total_steps, cfg.max_steps) if cfg.max_steps is not None else self.total_steps,
            initial=self.global_step,
            desc=f"train {self.label}",
            unit="step",
            disable=not (cfg.progress and self.rank == 0),
        )
        try:
            while not self.done:
                losses = self.step()
                bar.update(1)
                bar.set_postfix(
                    vae=f"{np.mean(losses['vae']):.4f}",
                    **({"adv": f"{np.mean(losses['adv']):.4f}"} if "adv" in losses else {}),
                )
        finally:
            bar.close()

    def save(self) -> list[Path]:
        """Write each seed's model (``output_dir/model``, with its final metrics), history and plots, and return
        the model directories (on every rank; rank 0 writes). A session saved before it is ``done`` (a custom
        loop that stops early) first checkpoints its last step, so that the run resumes from there. The model is
        moved to the CPU in eval mode: the session takes no step after it."""
        if self._saved:
            raise TrainingSessionError("this training session is saved already")
        if self.state["global_step"] == 0:
            raise TrainingSessionError("this training session has trained no step: there is no model to save")
        if self.state["global_step"] != self._checkpointed_step:
            self.checkpoint()
        self._saved = True
        self.state["train_seconds"] += self._unsaved_seconds
        self._unsaved_seconds = 0.0
        if self.world > 1:
            dist.barrier()
        cfgs, k_seeds = self.cfgs, len(self.cfgs)
        finals = [Path(c.output_dir) / "model" for c in cfgs]
        if self.rank == 0:
            self.training_run.close()
            group_history = self.training_run.history()
            singles = [self.model] if k_seeds == 1 else self.model.split()
            for k, (c, single, final) in enumerate(zip(cfgs, singles, finals)):
                hist = (
                    group_history
                    if k_seeds == 1
                    else [{f: v[k] if isinstance(v, list) else v for f, v in r.items()} for r in group_history]
                )
                _save_member(
                    c,
                    single,
                    final,
                    hist,
                    self.steps_per_epoch,
                    self.state,
                    self.batch_size,
                    self.recipe,
                    self.pairs,
                    self.precision,
                )
        return finals


def _save_member(
    cfg: TrainConfig,
    model: RelationAutoencoder,
    final: Path,
    hist: list[dict],
    steps_per_epoch: int,
    state: dict,
    batch_size: int,
    recipe: TrainRecipe,
    pairs,
    precision: PrecisionChoice,
) -> None:
    """Write one seed's model (with its final metrics and the precision it trained in, on which CPU kind),
    history and plots under ``cfg.output_dir``."""
    out = Path(cfg.output_dir)
    tail = hist[-max(1, steps_per_epoch) :]
    metrics = {k: float(np.mean([h[k] for h in tail])) for k in tail[0] if k not in ("step", "epoch")}
    metrics["train_samples_per_s"] = state["global_step"] * batch_size / max(state["train_seconds"], 1e-9)
    metrics["epochs"] = state["epoch"]
    model.config.metrics = {f"final_{k}" if not k.startswith(("train", "epochs")) else k: v for k, v in metrics.items()}
    # bf16 and fp32 train different encoders, and so do CPU kinds in bf16: a model says which made it
    model.config.metrics.update(
        train_precision=precision.used,
        train_precision_reason=precision.reason,
        train_cpu_kind=cpu_kind().label if precision.device == "cpu" else precision.device,
    )
    model.to(device="cpu", memory_format=torch.contiguous_format).eval().save_pretrained(final)
    (out / "history.json").write_text(json.dumps(hist))
    from .plots import plot_history, plot_reconstructions

    plot_history(hist, out / "loss_curves.png", title=f"{cfg.model.upper()} ({recipe.name})")
    plot_reconstructions(model, pairs, out / "reconstructions.png")

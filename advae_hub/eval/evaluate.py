"""The evaluation report: relation selection under the conditions of Table 2, k-NN relation probes (Table 3),
identity leakage, a linear relation probe and t-SNE (Figure 3), for groups of encoders (one per training seed).

``evaluate(groups, cfg)`` writes ``results.json``, ``report.md`` and PNGs to ``cfg.output_dir``. It runs in
stages (setup, baselines, a pass over the encoders, batched probes per feature size, per-group aggregation,
plots) and calls the registered probes at each (``stages``; the built-in ones are in ``probe_kinds``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..data.splits import PAPER_CONDITIONS, dataset_conditions, make_split
from ..errors import ConfigError
from ..sim.layout import RELATIONS
from ..utils.amp import choose_precision
from ..utils.hardware import cpu_kind
from ..utils.memory import retained_heap
from ..utils.progress import progress_bar
from . import features as F
from .paper import PAPER_TABLE2, PAPER_TABLE3, paper_key
from .probes import AttackerConfig
from .selection import FinetuneFitConfig, FitConfig
from .stages import EncoderRun, EvalContext, ProbeBatch, pairs_for, resolve_probes
from .stats import noise_floor, paired_difference

log = logging.getLogger(__name__)


@dataclass
class EvalConfig:
    """Attributes:
    dataset / dataset_version / dataset_root: the relation dataset to evaluate on (a registered name or the path
        of a dataset file; ``dataset_root`` when it is not in the advae_hub cache) (scenes the encoders were not trained on:
        an encoder whose ``config.dataset`` is this dataset is refused).
    output_dir: where results.json, report.md and the PNGs go.
    relation: the target relation of relation selection ("top" as in the paper).
    conditions: Table 2 conditions to run (None: the dataset's own, see ``dataset_conditions``: its dataset
        file's, else the paper's 0-2 on the paper's catalog, else condition 0).
    transfer_datasets: datasets of unseen shapes (e.g. ``advae-hub/tabletop-relations-novel`` and
        ``advae-hub/tabletop-relations-meshes``), each with its own transfer rows: heads trained on this dataset's
        condition-0 training scenes are tested on half of its scenes (empty: no transfer rows).
    transfer_adapt_epochs: also fine-tune each trained encoder without labels on the other half of each transfer
        set for this many epochs before its transfer heads (0: frozen rows only).
    head_seeds: seeds of the frozen selection heads, the same for every encoder and drawn independently of
        the encoder seeds; an encoder's figure is the mean over its heads.
    comparisons: (a, b) group labels compared seed by seed (same seed = same init and data order).
    noise_pair: two groups that differ only in the sampling-noise seed: the noise floor of every comparison.
    target_variants: (variant, its lambda=0 control) pairs checked against the identity issue's targets.
    baselines: add the random-init Pixels group (Displacement, the raw-pixel probes and the leakage floor and
        ceiling need no encoder and are always there).
    finetune: also fine-tune each encoder with the head (the "ftuned" rows, one head per encoder seed).
    finetune_labels: groups that get fine-tuned rows (None: all).
    max_train_scenes / max_test_scenes: caps on split sizes (None: no cap).
    head / finetune_fit: optimisation of frozen heads and of encoder + head.
    attackers: sizes, steps and precision of the trained identity attackers (MLP, fresh adversary).
    knn_train_per_type: training pairs of each k-NN relation type (400 as in the paper; halved on small sets).
    probe_pairs: held-out pairs scored by the leakage and linear probes (the same number fit them).
    tsne_arrangements: arrangements in the t-SNE figure (100 as in the paper: 400 pairs).
    split_seed: seed of the scene splits (fixed across encoders, so every encoder sees the same test scenes).
    progress: progress bars.
    """

    dataset: str = "advae-hub/tabletop-relations"
    dataset_version: str | None = None
    dataset_root: str | None = None
    output_dir: str = "outputs/eval"
    relation: str = "top"
    conditions: tuple[int, ...] | None = None
    transfer_datasets: tuple[str, ...] = ()
    transfer_adapt_epochs: int = 0
    head_seeds: tuple[int, ...] = (1001, 1002, 1003)
    comparisons: tuple[tuple[str, str], ...] = ()
    noise_pair: tuple[str, str] | None = None
    target_variants: tuple[tuple[str, str], ...] = ()
    baselines: bool = True
    finetune: bool = True
    finetune_labels: tuple[str, ...] | None = None
    max_train_scenes: int | None = 400
    max_test_scenes: int | None = 600
    head: FitConfig = field(default_factory=FitConfig)
    attackers: AttackerConfig = field(default_factory=AttackerConfig)
    finetune_fit: FinetuneFitConfig = field(default_factory=FinetuneFitConfig)
    knn_train_per_type: int = 400
    probe_pairs: int = 2000
    tsne_arrangements: int = 100
    split_seed: int = 0
    progress: bool = True

    def __post_init__(self):
        if self.relation not in RELATIONS:
            raise ConfigError(f"relation must be one of {RELATIONS}, got {self.relation!r}")
        if self.conditions is not None and (not self.conditions or any(c < 0 for c in self.conditions)):
            raise ConfigError(
                f"conditions must be None (the dataset's own) or condition numbers, got {list(self.conditions)}"
            )
        if self.transfer_adapt_epochs < 0:
            raise ConfigError("transfer_adapt_epochs must be >= 0")
        if isinstance(self.transfer_datasets, str):
            raise ConfigError(
                f"transfer_datasets is a tuple of dataset names, got the string {self.transfer_datasets!r}: "
                f"pass ({self.transfer_datasets!r},)"
            )
        if len(set(self.transfer_datasets)) < len(self.transfer_datasets):
            raise ConfigError(f"transfer_datasets names a dataset twice: {list(self.transfer_datasets)}")
        if not self.head_seeds:
            raise ConfigError("head_seeds needs at least one seed")


@dataclass
class EvalRunConfig(EvalConfig):
    """``advae-hub eval``: an EvalConfig plus the encoders to evaluate.

    models: ``[LABEL=]SPEC[,SPEC...]`` entries; a SPEC is a zoo name, directory or Hub id, the specs of one
        label are its seeds, and a bare SPEC is its own label.
    """

    models: tuple[str, ...] = ()

    def __post_init__(self):
        super().__post_init__()
        if not self.models:
            raise ConfigError("eval needs models: zoo names, directories or Hub ids ([LABEL=]SPEC[,SPEC...])")

    def eval_config(self) -> EvalConfig:
        return EvalConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(EvalConfig)})

    def load_groups(self) -> dict[str, list]:
        """label -> the loaded encoders of that label."""
        from ..models.modeling_advae import RelationAutoencoder

        groups: dict[str, list] = {}
        for spec in self.models:
            label, _, paths = spec.rpartition("=") if "=" in spec else (spec, "", spec)
            groups.setdefault(label, []).extend(RelationAutoencoder.from_pretrained(p) for p in paths.split(",") if p)
        return groups


class _PairSubset:
    """The pairs of some scenes of a ``RelationPairs`` view (for batch-norm calibration on training scenes)."""

    def __init__(self, pairs, scenes: np.ndarray):
        per = pairs.n_pairs_per_scene
        self._pairs = pairs
        self._rows = torch.as_tensor((np.asarray(scenes)[:, None] * per + np.arange(per)[None]).reshape(-1))

    def __len__(self) -> int:
        return len(self._rows)

    def batch(self, indices):
        return self._pairs.batch(self._rows[torch.as_tensor(indices, dtype=torch.long)])


def random_init_group(pairs, n: int, calibration_pairs=None, config=None) -> list:
    """The Pixels baseline: the encoder architecture (``config``'s, default the paper's) from random
    initialisation (seeds 0..n-1), batch-norm statistics calibrated on ``calibration_pairs`` (training crops;
    ``pairs`` only when none are given)."""
    from ..models.configuration_advae import ADVAEConfig
    from ..models.modeling_advae import ADVAE, calibrate_batchnorm

    arch = (
        {k: getattr(config, k) for k in ("image_size", "in_channels", "latent_dim", "hidden_dims", "crop")}
        if config
        else {}
    )
    group = []
    for seed in range(n):
        torch.manual_seed(seed)
        m = ADVAE(ADVAEConfig(model_type="advae", **arch))
        calibrate_batchnorm(m, pairs if calibration_pairs is None else calibration_pairs)
        group.append(m.eval())
    return group


def check_disjoint(groups: dict[str, list], ds) -> None:
    """Refuse to evaluate an encoder on the arrangements it was trained on."""
    for label, models in groups.items():
        for m in models:
            trained = getattr(m.config, "dataset", None)
            if trained == ds.name and getattr(m.config, "dataset_version", None) in (None, ds.version):
                raise ConfigError(
                    f"encoder {label!r} was trained on {trained}@{ds.version}, the dataset being evaluated: its test "
                    f"scenes would be training scenes. Evaluate on another dataset (the default evaluation set is "
                    f"advae-hub/tabletop-relations; paper-sized training uses advae-hub/tabletop-relations-train)"
                )


def evaluate(
    groups: dict[str, list],
    cfg: EvalConfig,
    dataset=None,
    calibration_pairs=None,
    provenance: dict | None = None,
    probes=None,
) -> dict:
    """``groups``: label -> encoders (the k-th of every group trained with seed k; RelationAutoencoder
    instances). A ``pixels`` group (random init, batch-norm calibrated on ``calibration_pairs``, else on the
    evaluation set's training scenes) is added unless given; the Displacement baseline is always added.
    ``provenance`` (how the encoders were made, e.g. by ``reproduce``) is stored as ``meta.provenance`` and
    shown in the report. ``probes``: the probes to run, registered names or Probe objects (None: every
    registered probe, see ``stages.register_probe``). Returns the results dict, also written to results.json."""
    with retained_heap():  # the batched probes allocate the same large tensors at every step
        return _evaluate(groups, cfg, dataset, calibration_pairs, provenance, resolve_probes(probes))


class _StageClock:
    """Seconds of each stage of ``evaluate`` (``meta.stage_seconds``)."""

    def __init__(self, t_start: float):
        self.t_start, self.last, self.seconds = t_start, t_start, {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage], self.last = now - self.last, now


def _evaluate(groups, cfg: EvalConfig, dataset, calibration_pairs, provenance: dict | None, probes) -> dict:
    t_start = time.perf_counter()
    clock = _StageClock(t_start)
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    ctx = _setup(groups, cfg, dataset, calibration_pairs, probes)
    n_jobs = sum(len(g) for g in ctx.groups.values())
    clock.lap("setup")
    bar = progress_bar(total=n_jobs + 1, desc="evaluate", unit="encoder", disable=not cfg.progress)
    for probe in probes:  # Displacement: no encoder, no identity by construction (the floor); raw pixels: the ceiling
        probe.baseline(ctx)
    bar.update(1)
    clock.lap("baselines")
    runs = _encoder_pass(ctx, probes, bar)
    bar.close()
    clock.lap("encoder_features")
    probe_seconds = _batched_pass(ctx, probes, runs)
    clock.lap("batched_probes")
    for label in ctx.groups:
        mine = [r for r in runs if r.label == label]
        for probe in probes:
            probe.collect(ctx, label, mine)
    clock.lap("knn_probes")  # the per-group aggregation, where the (unbatched) k-NN probes run
    results = ctx.results
    _comparisons(results, cfg)
    comparable = _plots(ctx, probes, out)
    clock.lap("plots")
    results["meta"] = _meta(ctx, t_start, n_jobs, clock.seconds, probe_seconds, comparable, provenance)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    from .report import write_report

    write_report(results, out / "report.md")
    return results


def _setup(groups, cfg: EvalConfig, dataset, calibration_pairs, probes) -> EvalContext:
    """The dataset, its conditions and splits, the transfer set, the Pixels group, the probe pairs, and the
    results skeleton: what every probe reads."""
    from ..data.loading import load_dataset

    ds = dataset or load_dataset(cfg.dataset, cfg.dataset_version, root=cfg.dataset_root, progress=cfg.progress)
    check_disjoint(groups, ds)
    pairs = ds.pairs(progress=cfg.progress)
    n_seeds = max((len(g) for g in groups.values()), default=3)
    targets, target_ids = F.scene_targets(pairs, cfg.relation)
    available = dataset_conditions(ds.catalog, getattr(ds.entry.recipe, "conditions", None))
    conds = tuple(sorted(available)) if cfg.conditions is None else tuple(cfg.conditions)
    unknown = [c for c in conds if c not in available]
    if unknown:
        raise ConfigError(
            f"conditions {unknown} are not defined for {ds.name}@{ds.version} (catalog {ds.catalog.name!r}); "
            f"it has {sorted(available)}: define them in its dataset file or pass --conditions {' '.join(map(str, sorted(available)))}"
        )

    def split(c):
        return make_split(
            target_ids,
            ds.catalog,
            available[c],
            seed=cfg.split_seed,
            max_train=cfg.max_train_scenes,
            max_test=cfg.max_test_scenes,
        )

    splits = {c: split(c) for c in conds}
    transfers, source_split = [], None
    if cfg.transfer_datasets:
        from .transfer import TransferSet

        for spec in cfg.transfer_datasets:
            novel = load_dataset(spec, progress=cfg.progress)
            check_disjoint(groups, novel)  # the unseen shapes must be unseen
            transfers.append(TransferSet.build(novel, cfg.relation, cfg.split_seed, progress=cfg.progress))
        source_split = splits[0] if 0 in splits else split(0)
    groups = dict(groups)
    if cfg.baselines and not any(paper_key(k) == "pixels" for k in groups):
        groups["pixels"] = _pixels_group(groups, splits, ds, pairs, n_seeds, calibration_pairs, cfg)
    # Pair-level split for probes: pairs of one half of the scenes fit, the other half scores.
    rng = np.random.default_rng(cfg.split_seed)
    scene_perm = rng.permutation(len(targets))
    half = len(scene_perm) // 2
    per = pairs.n_pairs_per_scene
    to_pairs = lambda sc: (sc[:, None] * per + np.arange(per)[None]).reshape(-1)  # noqa: E731
    probe_fit = to_pairs(scene_perm[:half])[: cfg.probe_pairs]
    probe_test = to_pairs(scene_perm[half:])[: cfg.probe_pairs]
    lab = {k: np.asarray(v) for k, v in pairs.labels.items()}
    # Leakage probes score only the probe pairs: gather just their object crops (not every crop of the set).
    probe_rows = np.concatenate([probe_fit, probe_test])
    ctx = EvalContext(
        cfg=cfg,
        dataset=ds,
        pairs=pairs,
        groups=groups,
        n_seeds=n_seeds,
        targets=targets,
        target_ids=target_ids,
        available=available,
        conds=conds,
        splits=splits,
        head_jobs=[(c, h) for c in conds for h in cfg.head_seeds],
        labels=lab,
        ids=lab["catalog_id"],
        probe_fit=probe_fit,
        probe_test=probe_test,
        probe_rows=probe_rows,
        probe_objects=pairs.batch(probe_rows)[1],
        probe_tr=np.arange(len(probe_fit)),
        probe_te=np.arange(len(probe_fit), len(probe_rows)),
        transfers=transfers,
        source_split=source_split,
    )
    for probe in probes:
        section = probe.section(ctx) if probe.key else None
        if section is not None:
            ctx.results.setdefault(probe.key, section)
    ctx.results["splits"] = {str(c): _split_entry(available[c], sp) for c, sp in splits.items()}
    ctx.results["runs"] = {}
    return ctx


def _pixels_group(groups, splits, ds, pairs, n_seeds: int, calibration_pairs, cfg: EvalConfig) -> list:
    """The random-init Pixels encoders, batch-norm calibrated on training scenes that are no test scenes."""
    template = next((g[0] for g in groups.values() if g), None)
    template_pairs = pairs_for(ds, pairs, template, cfg.progress) if template is not None else pairs
    if calibration_pairs is not None and getattr(calibration_pairs, "crop", template_pairs.crop) != template_pairs.crop:
        raise ConfigError(
            f"calibration_pairs are cut as {calibration_pairs.crop} but the encoders expect "
            f"{template_pairs.crop}: pass dataset.pairs(model.transforms())"
        )
    if calibration_pairs is None:  # training scenes of some condition that are no condition's test scenes
        train_scenes = np.unique(np.concatenate([sp.train for sp in splits.values()]))
        test_scenes = np.unique(np.concatenate([sp.test for sp in splits.values()]))
        calib = np.setdiff1d(train_scenes, test_scenes)
        if len(calib) == 0:
            raise ConfigError(
                "no scene is a training scene without being some condition's test scene, so the "
                "random-init baseline cannot be calibrated; pass calibration_pairs= (training crops)"
            )
        calibration_pairs = _PairSubset(template_pairs, calib)
    return random_init_group(template_pairs, n_seeds, calibration_pairs, template.config if template else None)


def _split_entry(cond, sp) -> dict:
    codes = (
        cond.codes
        if cond.codes != ("All", "All") or cond.train_objects is None
        else (", ".join(cond.train_objects), ", ".join(cond.test_objects or ()))
    )
    return {
        **sp.sizes(),
        "train_objects": codes[0],
        "test_objects": codes[1],
        "binomial_se_at_50pct": float(np.sqrt(0.25 / len(sp.test))),
    }


def _encoder_pass(ctx: EvalContext, probes, bar) -> list[EncoderRun]:
    """Pass 1, one encoder at a time: its pair embeddings, then what each probe needs the encoder itself for
    (fine-tuned heads, embeddings of the novel set, unsupervised adaptation)."""
    runs = []
    for label, models in ctx.groups.items():
        for seed, model in enumerate(models):
            bar.set_postfix(model=label, seed=seed)
            pm = ctx.pairs_for(model)
            run = EncoderRun(label, seed, F.pair_embeddings(model, pm))
            for probe in probes:
                probe.encoder(ctx, run, model, pm)
            runs.append(run)
            bar.update(1)
    return runs


def _batched_pass(ctx: EvalContext, probes, runs: list[EncoderRun]) -> dict[str, float]:
    """Pass 2, every encoder at once: each probe runs the encoders of one feature size as one batched
    computation (each problem as it would run alone). Returns the seconds of each timed probe, summed over
    feature sizes."""
    dims = sorted({r.embeddings.shape[1] for r in runs})
    timed = [p for p in probes if p.timing]
    probe_bar = progress_bar(
        total=len(timed) * len(dims), desc=f"probes of {len(runs)} encoders", unit="probe", disable=not ctx.cfg.progress
    )
    probe_seconds: dict[str, float] = {}
    for dim in dims:
        batch = ProbeBatch(ctx, dim, [r for r in runs if r.embeddings.shape[1] == dim])
        for probe in probes:
            if probe.timing:
                probe_bar.set_postfix(probe=probe.timing.replace("_", " "))
            t = time.perf_counter()
            probe.batched(ctx, batch)
            if probe.timing:
                probe_seconds[probe.timing] = probe_seconds.get(probe.timing, 0.0) + time.perf_counter() - t
                probe_bar.update(1)
    probe_bar.close()
    return probe_seconds


def _comparisons(results: dict, cfg: EvalConfig) -> None:
    """The noise floor, the paired comparisons and the identity issue's targets."""
    results["noise_floor"] = _noise_floor(results, cfg)
    results["paired"] = {
        f"{a} - {b}": _paired(results, a, b, results["noise_floor"])
        for a, b in cfg.comparisons
        if f"{a}/frozen" in results["selection"] and f"{b}/frozen" in results["selection"]
    }
    if cfg.target_variants:
        from .report import target_rows

        results["targets"] = [t for t in (target_rows(results, *pair) for pair in cfg.target_variants) if t]


def _plots(ctx: EvalContext, probes, out: Path) -> bool:
    """Each probe's figures, then the selection figures; returns whether the paper's figures are comparable."""
    from .plots import plot_leakage_vs_selection, plot_selection

    for probe in probes:
        probe.plot(ctx, out)
    results, conds = ctx.results, ctx.conds
    rows = {k: {int(c): (v["mean"], v["ci95"]) for c, v in d.items()} for k, d in results["selection"].items()}
    # the paper's figures only beside the paper's objects and conditions
    comparable = ctx.dataset.catalog.name == "paper" and all(ctx.available[c] == PAPER_CONDITIONS.get(c) for c in conds)
    paper_rows = {
        k: PAPER_TABLE2[(paper_key(k.split("/")[0]), k.split("/")[1])]
        for k in rows
        if comparable and (paper_key(k.split("/")[0]), k.split("/")[1]) in PAPER_TABLE2
    }
    plot_selection(rows, paper_rows, out / "selection.png")
    if {1, 2} <= set(conds):
        plot_leakage_vs_selection(results, out / "leakage_vs_selection.png")
    return comparable


def _meta(ctx: EvalContext, t_start, n_jobs, stages, probe_seconds, comparable, provenance) -> dict:
    cfg, ds = ctx.cfg, ctx.dataset
    return {
        "dataset": f"{ds.name}@{ds.version}",
        "relation": cfg.relation,
        "n_seeds": ctx.n_seeds,
        "head_seeds": list(cfg.head_seeds),
        "groups": {k: len(v) for k, v in ctx.groups.items()},
        "config": _jsonable(dataclasses.asdict(cfg)),
        "seconds": time.perf_counter() - t_start,
        "seconds_per_encoder": (time.perf_counter() - t_start) / max(n_jobs, 1),
        # where the time went: fixed costs (setup: crops and splits; baselines; plots) and per-encoder work
        "stage_seconds": {k: round(v, 2) for k, v in stages.items()},
        "probe_seconds": {k: round(v, 2) for k, v in probe_seconds.items()},  # the parts of batched_probes
        "machine": f"{platform.node()}, CPU {cpu_kind().label} ({torch.get_num_threads()} torch threads)",
        "cpu": cpu_kind().to_dict(),
        # the heads' and attackers' arithmetic: bf16 and fp32 give different (equally valid) figures
        "precision": {
            "head": choose_precision(cfg.head.precision).to_dict(),
            "attackers": choose_precision(cfg.attackers.precision).to_dict(),
            **({"finetune": choose_precision(cfg.finetune_fit.precision).to_dict()} if cfg.finetune else {}),
        },
        "paper_comparable": comparable,
        "paper_table2": {f"{k[0]}/{k[1]}": v for k, v in PAPER_TABLE2.items()},
        "paper_table3": PAPER_TABLE3,
        **({"provenance": provenance} if provenance else {}),
    }


# The quantities a paired comparison and the noise floor are computed for (per-seed values of results.json).
def _paired_metrics(results: dict, label: str) -> dict[str, list[float]]:
    sel = results["selection"][f"{label}/frozen"]
    m = {f"condition {c}": sel[c]["values"] for c in sel}
    if "1" in sel and "2" in sel:
        m["conditions 1-2 (mean)"] = list((np.asarray(sel["1"]["values"]) + np.asarray(sel["2"]["values"])) / 2)
    leak = results["leakage"][label]
    m["MLP identity"] = leak["mlp_accuracy"]["values"]
    m["k-NN identity"] = leak["knn_accuracy"]["values"]
    return m


def _noise_floor(results: dict, cfg: EvalConfig) -> dict | None:
    if cfg.noise_pair is None:
        return None
    a, b = cfg.noise_pair
    if f"{a}/frozen" not in results["selection"] or f"{b}/frozen" not in results["selection"]:
        return None
    ma, mb = _paired_metrics(results, a), _paired_metrics(results, b)
    return {"pair": [a, b], "metrics": {k: noise_floor(ma[k], mb[k]) for k in ma}}


def _paired(results: dict, a: str, b: str, floor: dict | None) -> dict:
    ma, mb = _paired_metrics(results, a), _paired_metrics(results, b)
    out = {}
    for k in ma:
        n = min(len(ma[k]), len(mb[k]))
        d = paired_difference(ma[k][:n], mb[k][:n])
        if floor is not None:
            d["noise_floor"] = floor["metrics"][k]["floor"]
            d["inside_noise_floor"] = bool(abs(d["mean"]) <= d["noise_floor"])
        out[k] = d
    return out


def _jsonable(d):
    return json.loads(json.dumps(d, default=str))

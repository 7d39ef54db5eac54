"""The evaluation report: relation selection under the conditions of Table 2, k-NN relation probes (Table 3),
identity leakage, a linear relation probe and t-SNE (Figure 3), for groups of encoders (one per training seed).

``evaluate(groups, cfg)`` writes ``results.json``, ``report.md`` and PNGs to ``cfg.output_dir``.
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
from .probes import (
    AttackerConfig,
    identity_leakage,
    identity_leakages,
    knn_relation_probe,
    relation_probe,
    relation_probes,
)
from .selection import (
    FinetuneFitConfig,
    FitConfig,
    finetuned_selector,
    fit_frozen_heads,
    fit_selector,
    selection_accuracy,
)
from .stats import noise_floor, paired_difference, summarize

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
    transfer_dataset: a dataset of unseen shapes (e.g. ``advae-hub/tabletop-relations-novel``): heads trained on
        this dataset's condition-0 training scenes are tested on half of its scenes (None: no transfer rows).
    transfer_adapt_epochs: also fine-tune each trained encoder without labels on the other half for this many
        epochs before the transfer heads (0: frozen rows only).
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
    transfer_dataset: str | None = None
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


@dataclass
class _EncoderRun:
    """One encoder's features (pass 1 of ``evaluate``) and the probes fitted on them (pass 2)."""

    label: str
    seed: int
    embeddings: np.ndarray  # pair embeddings of the evaluation set, one row per pair
    novel: np.ndarray | None = None  # ... of the transfer set
    adapted: tuple | None = None  # (evaluation set, transfer set) embeddings after unsupervised adaptation
    heads: dict = field(default_factory=dict)  # condition -> test accuracy per head seed
    transfer: dict = field(default_factory=dict)  # "frozen" / "adapted" -> test accuracy per head seed
    leakage: dict = field(default_factory=dict)
    relation_probe: dict = field(default_factory=dict)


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
    groups: dict[str, list], cfg: EvalConfig, dataset=None, calibration_pairs=None, provenance: dict | None = None
) -> dict:
    """``groups``: label -> encoders (the k-th of every group trained with seed k; RelationAutoencoder
    instances). A ``pixels`` group (random init, batch-norm calibrated on ``calibration_pairs``, else on the
    evaluation set's training scenes) is added unless given; the Displacement baseline is always added.
    ``provenance`` (how the encoders were made, e.g. by ``reproduce``) is stored as ``meta.provenance`` and
    shown in the report. Returns the results dict, also written to results.json."""
    with retained_heap():  # the batched probes allocate the same large tensors at every step
        return _evaluate(groups, cfg, dataset, calibration_pairs, provenance)


def _evaluate(groups: dict[str, list], cfg: EvalConfig, dataset, calibration_pairs, provenance: dict | None) -> dict:
    from ..data.loading import load_dataset

    t_start = time.perf_counter()
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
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
    splits = {
        c: make_split(
            target_ids,
            ds.catalog,
            available[c],
            seed=cfg.split_seed,
            max_train=cfg.max_train_scenes,
            max_test=cfg.max_test_scenes,
        )
        for c in conds
    }
    transfer = None
    if cfg.transfer_dataset:
        from .transfer import TransferSet

        novel = load_dataset(cfg.transfer_dataset, progress=cfg.progress)
        check_disjoint(groups, novel)  # the unseen shapes must be unseen
        transfer = TransferSet.build(novel, cfg.relation, cfg.split_seed, progress=cfg.progress)
        source_split = (
            splits[0]
            if 0 in splits
            else make_split(
                target_ids,
                ds.catalog,
                available[0],
                seed=cfg.split_seed,
                max_train=cfg.max_train_scenes,
                max_test=cfg.max_test_scenes,
            )
        )
    groups = dict(groups)

    def pairs_for(model):
        """The evaluation pairs cut as the encoder's weights expect (``transforms()``); same rows as ``pairs``.
        Cheap after the first call per crop setting: the dataset keeps its decoded crops (data.crop_cache)."""
        crop = model.transforms()
        return pairs if crop == pairs.crop else ds.pairs(crop, progress=cfg.progress)

    if cfg.baselines and not any(paper_key(k) == "pixels" for k in groups):
        template = next((g[0] for g in groups.values() if g), None)
        template_pairs = pairs_for(template) if template is not None else pairs
        if (
            calibration_pairs is not None
            and getattr(calibration_pairs, "crop", template_pairs.crop) != template_pairs.crop
        ):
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
        groups["pixels"] = random_init_group(
            template_pairs, n_seeds, calibration_pairs, template.config if template else None
        )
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
    probe_o_j = pairs.batch(probe_rows)[1]
    probe_tr, probe_te = np.arange(len(probe_fit)), np.arange(len(probe_fit), len(probe_rows))
    ids = lab["catalog_id"]

    results: dict = {"selection": {}, "knn": {}, "leakage": {}, "relation_probe": {}, "splits": {}, "runs": {}}
    for c, sp in splits.items():
        cond = available[c]
        codes = (
            cond.codes
            if cond.codes != ("All", "All") or cond.train_objects is None
            else (", ".join(cond.train_objects), ", ".join(cond.test_objects or ()))
        )
        results["splits"][str(c)] = {
            **sp.sizes(),
            "train_objects": codes[0],
            "test_objects": codes[1],
            "binomial_se_at_50pct": float(np.sqrt(0.25 / len(sp.test))),
        }
    head_jobs = [(c, h) for c in conds for h in cfg.head_seeds]

    def frozen_runs(es: np.ndarray) -> dict[int, list[float]]:
        """Test accuracy of every (condition, head seed) head on per-scene features, trained as one batch."""
        r = fit_frozen_heads(es, targets, [splits[c] for c, _ in head_jobs], [h for _, h in head_jobs], cfg.head)
        return {c: [float(a) for (cc, _), a in zip(head_jobs, r["test"]) if cc == c] for c in conds}

    def leakage_of(feats: np.ndarray, seed: int, objects=probe_o_j) -> dict:
        return identity_leakage(
            feats[probe_rows],
            ids[probe_rows],
            objects,
            probe_tr,
            probe_te,
            seed + cfg.attackers.seed,
            attackers=cfg.attackers,
        )

    n_jobs = sum(len(g) for g in groups.values())
    stages = {"setup": time.perf_counter() - t_start}
    t_stage = time.perf_counter()
    bar = progress_bar(total=n_jobs + 1, desc="evaluate", unit="encoder", disable=not cfg.progress)
    # Displacement: no encoder, no identity by construction (the leakage floor). Raw pixels: the ceiling.
    disp_pairs = F.displacement_features(pairs)
    disp = frozen_runs(F.per_scene(disp_pairs, pairs))
    results["selection"]["displacement/frozen"] = {str(c): summarize(v) | {"head_values": v} for c, v in disp.items()}
    pix = F.pixel_features(pairs)
    results["knn"]["raw_pixels"] = _knn_group([pix] * n_seeds, lab, cfg)
    results["leakage"]["displacement"] = {k: summarize([v]) for k, v in leakage_of(disp_pairs, 0, None).items()}
    results["leakage"]["raw_pixels"] = {k: summarize([v]) for k, v in leakage_of(pix, 0, None).items()}
    for label, feats in (("displacement", disp_pairs), ("raw_pixels", pix)):
        results["relation_probe"][label] = {
            k: summarize([v]) for k, v in relation_probe(feats, lab["relation"], ids, probe_fit, probe_test, 0).items()
        }
    if transfer is not None:
        novel_disp = F.per_scene(F.displacement_features(transfer.pairs), transfer.pairs)
        v = transfer.accuracy(
            F.per_scene(disp_pairs, pairs), targets, source_split, novel_disp, cfg.head_seeds, cfg.head
        )
        results["transfer"] = {
            "dataset": f"{transfer.dataset.name}@{transfer.dataset.version}",
            "source_train_scenes": len(source_split.train),
            "test_scenes": len(transfer.test),
            "adapt_scenes": len(transfer.adapt),
            "adapt_epochs": cfg.transfer_adapt_epochs,
            "binomial_se_at_50pct": float(np.sqrt(0.25 / len(transfer.test))),
            "rows": {"displacement/frozen": summarize([float(np.mean(v))]) | {"head_values": [v]}},
        }
    bar.update(1)
    stages["baselines"], t_stage = time.perf_counter() - t_stage, time.perf_counter()

    # Pass 1, one encoder at a time: what needs the encoder itself (pair embeddings of the evaluation set and of
    # the novel set, fine-tuned heads, unsupervised adaptation).
    runs: list[_EncoderRun] = []
    tuned = {label: {c: [] for c in conds} for label in groups}
    for label, models in groups.items():
        do_adapt = transfer is not None and cfg.transfer_adapt_epochs > 0 and label != "pixels"
        do_ft = cfg.finetune and (cfg.finetune_labels is None or label in cfg.finetune_labels)
        for seed, model in enumerate(models):
            bar.set_postfix(model=label, seed=seed)
            pm = pairs_for(model)
            run = _EncoderRun(label, seed, F.pair_embeddings(model, pm))
            if do_ft:
                crops = pm.pair_crops  # (scenes, objects, 3, H, W) uint8 at the encoder's crop size
                inputs = lambda rows, crops=crops: crops[torch.as_tensor(rows)].float().div_(255.0)  # noqa: E731
                for c, sp in splits.items():
                    ft = finetuned_selector(model.pair_encoder, model.config.latent_dim, seed)
                    ft, _ = fit_selector(ft, inputs, targets, sp.train, sp.val, cfg.finetune_fit, seed)
                    tuned[label][c].append(selection_accuracy(ft, inputs, targets, sp.test))
            if transfer is not None:
                run.novel = F.pair_embeddings(model, transfer.pairs_for(model.transforms()))
                if do_adapt:
                    m2 = transfer.adapted(model, seed, cfg.transfer_adapt_epochs)
                    run.adapted = (
                        F.pair_embeddings(m2, pm),
                        F.pair_embeddings(m2, transfer.pairs_for(m2.transforms())),
                    )
            runs.append(run)
            bar.update(1)
    bar.close()
    stages["encoder_features"], t_stage = time.perf_counter() - t_stage, time.perf_counter()

    # Pass 2, every encoder at once: the trained probes of all encoders with one feature size run as one
    # batched computation each (frozen heads of every condition and head seed, transfer heads, identity
    # attackers, relation probes), each probe as it would run alone; k-NN probes are cheap and stay per encoder.
    dims = sorted({r.embeddings.shape[1] for r in runs})
    probe_bar = progress_bar(
        total=4 * len(dims), desc=f"probes of {len(runs)} encoders", unit="probe", disable=not cfg.progress
    )
    probe_seconds: dict[str, float] = {}
    last = [time.perf_counter()]

    def probe_done(name: str) -> None:  # seconds of each kind of probe, summed over feature sizes
        now = time.perf_counter()
        probe_seconds[name] = probe_seconds.get(name, 0.0) + now - last[0]
        last[0] = now
        probe_bar.update(1)

    for dim in dims:
        batch = [r for r in runs if r.embeddings.shape[1] == dim]
        probe_bar.set_postfix(probe="selection heads")
        es = np.stack([F.per_scene(r.embeddings, pairs) for r in batch])
        jobs = [(k, c, h) for k in range(len(batch)) for c, h in head_jobs]
        test = fit_frozen_heads(
            es,
            targets,
            [splits[c] for _, c, _ in jobs],
            [h for _, _, h in jobs],
            cfg.head,
            feature_index=[k for k, _, _ in jobs],
        )["test"]
        for k, r in enumerate(batch):
            r.heads = {c: [float(a) for (kk, cc, _), a in zip(jobs, test) if kk == k and cc == c] for c in conds}
        probe_done("selection_heads")
        probe_bar.set_postfix(probe="transfer heads")
        if transfer is not None:
            novel = [F.per_scene(r.novel, transfer.pairs) for r in batch]
            for r, acc in zip(
                batch, transfer.accuracies(list(es), targets, source_split, novel, cfg.head_seeds, cfg.head)
            ):
                r.transfer["frozen"] = acc
            moved = [r for r in batch if r.adapted is not None]
            if moved:
                accs = transfer.accuracies(
                    [F.per_scene(r.adapted[0], pairs) for r in moved],
                    targets,
                    source_split,
                    [F.per_scene(r.adapted[1], transfer.pairs) for r in moved],
                    cfg.head_seeds,
                    cfg.head,
                )
                for r, acc in zip(moved, accs):
                    r.transfer["adapted"] = acc
        probe_done("transfer_heads")
        probe_bar.set_postfix(probe="identity attackers")
        seeds = [r.seed for r in batch]
        leaks = identity_leakages(
            np.stack([r.embeddings[probe_rows] for r in batch]),
            ids[probe_rows],
            probe_o_j,
            probe_tr,
            probe_te,
            [s + cfg.attackers.seed for s in seeds],
            attackers=cfg.attackers,
        )
        probe_done("identity_attackers")
        probe_bar.set_postfix(probe="relation probes")
        relps = relation_probes(
            np.stack([r.embeddings for r in batch]), lab["relation"], ids, probe_fit, probe_test, seeds
        )
        probe_done("relation_probes")
        for r, leak, relp in zip(batch, leaks, relps):
            r.leakage, r.relation_probe = leak, relp

    probe_bar.close()
    stages["batched_probes"], t_stage = time.perf_counter() - t_stage, time.perf_counter()
    tsne_panels = {}
    n_tsne = cfg.tsne_arrangements * per
    for label in groups:
        mine = [r for r in runs if r.label == label]
        heads = {c: [r.heads[c] for r in mine] for c in conds}
        frozen = {c: [float(np.mean(h)) for h in heads[c]] for c in conds}  # head seeds averaged within an encoder
        results["selection"][f"{label}/frozen"] = {
            str(c): summarize(v) | {"head_values": heads[c]} for c, v in frozen.items()
        }
        if any(tuned[label][c] for c in conds):
            results["selection"][f"{label}/finetuned"] = {str(c): summarize(v) for c, v in tuned[label].items()}
        if transfer is not None:
            for mode in ("frozen", "adapted"):
                values = [r.transfer[mode] for r in mine if mode in r.transfer]
                if values:
                    results["transfer"]["rows"][f"{label}/{mode}"] = summarize([float(np.mean(v)) for v in values]) | {
                        "head_values": values
                    }
        embeds = [r.embeddings for r in mine]
        results["knn"][label] = _knn_group(embeds, lab, cfg)
        results["leakage"][label] = {k: summarize([r.leakage[k] for r in mine]) for k in mine[0].leakage}
        results["relation_probe"][label] = {
            k: summarize([r.relation_probe[k] for r in mine]) for k in mine[0].relation_probe
        }
        tsne_panels[label] = embeds[0][:n_tsne]
    stages["knn_probes"], t_stage = time.perf_counter() - t_stage, time.perf_counter()
    results["noise_floor"] = _noise_floor(results, cfg)
    results["paired"] = {
        f"{a} - {b}": _paired(results, a, b, results["noise_floor"])
        for a, b in cfg.comparisons
        if f"{a}/frozen" in results["selection"] and f"{b}/frozen" in results["selection"]
    }
    if cfg.target_variants:
        from .report import target_rows

        results["targets"] = [t for t in (target_rows(results, *pair) for pair in cfg.target_variants) if t]

    from .plots import plot_leakage_vs_selection, plot_selection, plot_tsne

    plot_tsne(tsne_panels, lab["catalog_id"][:n_tsne], lab["axis"][:n_tsne], ds.catalog, out / "tsne.png")
    rows = {k: {int(c): (v["mean"], v["ci95"]) for c, v in d.items()} for k, d in results["selection"].items()}
    # the paper's figures only beside the paper's objects and conditions
    comparable = ds.catalog.name == "paper" and all(available[c] == PAPER_CONDITIONS.get(c) for c in conds)
    paper_rows = {
        k: PAPER_TABLE2[(paper_key(k.split("/")[0]), k.split("/")[1])]
        for k in rows
        if comparable and (paper_key(k.split("/")[0]), k.split("/")[1]) in PAPER_TABLE2
    }
    plot_selection(rows, paper_rows, out / "selection.png")
    if {1, 2} <= set(conds):
        plot_leakage_vs_selection(results, out / "leakage_vs_selection.png")
    stages["plots"] = time.perf_counter() - t_stage
    results["meta"] = {
        "dataset": f"{ds.name}@{ds.version}",
        "relation": cfg.relation,
        "n_seeds": n_seeds,
        "head_seeds": list(cfg.head_seeds),
        "groups": {k: len(v) for k, v in groups.items()},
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
    (out / "results.json").write_text(json.dumps(results, indent=1))
    from .report import write_report

    write_report(results, out / "report.md")
    return results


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


def _knn_group(embeds: list[np.ndarray], lab: dict, cfg: EvalConfig) -> dict:
    runs = [
        knn_relation_probe(
            e, lab["relation"], lab["axis"], seed=s, n_train=cfg.knn_train_per_type, catalog_id=lab["catalog_id"]
        )
        for s, e in enumerate(embeds)
    ]
    return {
        t: {
            k: summarize([r[t][k] for r in runs])
            for k in ("accuracy", "control_accuracy", "selectivity", "majority_rate")
        }
        | {"n_test": runs[0][t]["n_test"], "n_train": runs[0][t]["n_train"]}
        for t in runs[0]
    }


def _jsonable(d):
    return json.loads(json.dumps(d, default=str))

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
from tqdm.auto import tqdm

from . import features as F
from .probes import identity_leakage, knn_relation_probe, linear_probe
from .selection import FitConfig, finetuned_selector, fit_selector, frozen_selector, selection_accuracy
from .splits import PAPER_CONDITIONS, make_split

log = logging.getLogger(__name__)

# Table 2 and Table 3 of the paper (test accuracy), keyed by feature label and head mode.
PAPER_TABLE2 = {
    ("displacement", "frozen"): {0: 0.995, 1: 0.994, 2: 0.993},
    ("pixels", "finetuned"): {0: 0.943, 1: 0.042, 2: 0.184},
    ("vae", "finetuned"): {0: 0.953, 1: 0.000, 2: 0.354},
    ("dvae", "finetuned"): {0: 0.963, 1: 0.091, 2: 0.246},
    ("advae", "finetuned"): {0: 0.973, 1: 0.217, 2: 0.400},
    ("pixels", "frozen"): {0: 0.943, 1: 0.459, 2: 0.502},
    ("vae", "frozen"): {0: 0.918, 1: 0.101, 2: 0.463},
    ("dvae", "frozen"): {0: 0.881, 1: 0.444, 2: 0.427},
    ("advae", "frozen"): {0: 0.928, 1: 0.660, 2: 0.593},
}
PAPER_TABLE3 = {
    "raw_pixels": {"top_bottom": 0.7489, "left_right": 0.4648},
    "vae": {"top_bottom": 0.893, "left_right": 0.941},
    "dvae": {"top_bottom": 0.910, "left_right": 0.945},
    "advae": {"top_bottom": 0.5731, "left_right": 0.7611},
}


@dataclass
class EvalConfig:
    """Attributes:
    dataset / dataset_version: the relation dataset to evaluate on (scenes the encoders were not trained on).
    output_dir: where results.json, report.md and the PNGs go.
    relation: the target relation of relation selection ("top" as in the paper).
    conditions: Table 2 conditions to run.
    finetune: also fine-tune each encoder with the head (the "ftuned" rows); costs most of the run time.
    finetune_labels: groups that get fine-tuned rows (None: all).
    max_train_scenes / max_test_scenes: caps on split sizes (None: no cap).
    head / finetune_fit: optimisation of frozen heads and of encoder + head.
    knn_train_per_type: training pairs of each k-NN relation type (400 as in the paper).
    probe_pairs: held-out pairs scored by the leakage and linear probes (the same number fit them).
    tsne_arrangements: arrangements in the t-SNE figure (100 as in the paper: 400 pairs).
    split_seed: seed of the scene splits (fixed across encoders, so every encoder sees the same test scenes).
    progress: progress bars.
    """

    dataset: str = "advae-hub/tabletop-relations"
    dataset_version: str | None = None
    output_dir: str = "outputs/eval"
    relation: str = "top"
    conditions: tuple[int, ...] = (0, 1, 2)
    finetune: bool = True
    finetune_labels: tuple[str, ...] | None = None
    max_train_scenes: int | None = 400
    max_test_scenes: int | None = 600
    head: FitConfig = field(default_factory=FitConfig)
    finetune_fit: FitConfig = field(default_factory=lambda: FitConfig(epochs=3, batch_scenes=16))
    knn_train_per_type: int = 400
    probe_pairs: int = 2000
    tsne_arrangements: int = 100
    split_seed: int = 0
    progress: bool = True


def paper_key(label: str) -> str | None:
    """The paper's row for a group label (zoo names map to their model type; random-init is 'Pixels')."""
    base = {"random-init": "pixels"}.get(label, label.removesuffix("-tabletop"))
    return base if base in ("vae", "dvae", "advae", "pixels", "displacement") else None


def _mean_std(values: list[float]) -> dict:
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if len(a) > 1 else 0.0, "values": a.tolist(), "n_seeds": len(a)}


def random_init_group(pairs, n: int, calibration_pairs=None, config=None) -> list:
    """The Pixels baseline: the encoder architecture (``config``'s, default the paper's) from random
    initialisation (seeds 0..n-1), batch-norm statistics calibrated on training crops."""
    from ..models.configuration_advae import ADVAEConfig
    from ..models.modeling_advae import ADVAE
    from ..models.zoo import calibrate_batchnorm

    arch = {k: getattr(config, k) for k in ("image_size", "in_channels", "latent_dim", "hidden_dims")} if config else {}
    group = []
    for seed in range(n):
        torch.manual_seed(seed)
        m = ADVAE(ADVAEConfig(model_type="advae", **arch))
        calibrate_batchnorm(m, pairs if calibration_pairs is None else calibration_pairs)
        group.append(m.eval())
    return group


def evaluate(groups: dict[str, list], cfg: EvalConfig, dataset=None, calibration_pairs=None, provenance: dict | None = None) -> dict:
    """``groups``: label -> encoders (one per training seed; RelationAutoencoder instances). A ``pixels`` group
    (random init, batch-norm calibrated on ``calibration_pairs`` or the evaluation pairs) is added unless given;
    the Displacement baseline is always added. ``provenance`` (how the encoders were made, e.g. by
    ``reproduce``) is stored as ``meta.provenance`` and shown in the report. Returns the results dict, also
    written to results.json."""
    from ..data.loading import load_dataset

    t_start = time.perf_counter()
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    ds = dataset or load_dataset(cfg.dataset, cfg.dataset_version, progress=cfg.progress)
    pairs = ds.pairs(progress=cfg.progress)
    n_seeds = max((len(g) for g in groups.values()), default=3)
    groups = dict(groups)
    if not any(paper_key(k) == "pixels" for k in groups):
        template = next((g[0] for g in groups.values() if g), None)
        groups["pixels"] = random_init_group(pairs, n_seeds, calibration_pairs, template.config if template else None)

    targets, target_ids = F.scene_targets(pairs, cfg.relation)
    splits = {c: make_split(target_ids, ds.catalog, PAPER_CONDITIONS[c], seed=cfg.split_seed,
                            max_train=cfg.max_train_scenes, max_test=cfg.max_test_scenes) for c in cfg.conditions}
    crops = pairs.pair_crops  # (scenes, objects, 3, H, W) uint8

    def crop_inputs(rows):
        return crops[torch.as_tensor(rows)].float().div_(255.0)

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

    results: dict = {"selection": {}, "knn": {}, "leakage": {}, "relation_probe": {}, "splits": {}}
    for c, sp in splits.items():
        results["splits"][str(c)] = {**sp.sizes(), "train_objects": PAPER_CONDITIONS[c].codes[0], "test_objects": PAPER_CONDITIONS[c].codes[1],
                                     "binomial_se_at_50pct": float(np.sqrt(0.25 / len(sp.test)))}

    n_jobs = sum(len(g) for g in groups.values())
    bar = tqdm(total=n_jobs + 1, desc="evaluate", unit="encoder", disable=not cfg.progress)
    # Displacement baseline: no encoder; head seeds 0..n-1.
    disp = F.per_scene(F.displacement_features(pairs), pairs)
    sel = {c: [] for c in cfg.conditions}
    for seed in range(n_seeds):
        for c, sp in splits.items():
            sel[c].append(_frozen_accuracy(disp, targets, sp, cfg.head, seed))
    results["selection"]["displacement/frozen"] = {str(c): _mean_std(v) for c, v in sel.items()}
    pix = F.pixel_features(pairs)
    results["knn"]["raw_pixels"] = _knn_group([pix] * n_seeds, lab, cfg)
    bar.update(1)

    tsne_panels = {}
    n_tsne = cfg.tsne_arrangements * per
    for label, models in groups.items():
        frozen = {c: [] for c in cfg.conditions}
        tuned = {c: [] for c in cfg.conditions}
        embeds, leak, relp = [], [], []
        do_ft = cfg.finetune and (cfg.finetune_labels is None or label in cfg.finetune_labels)
        for seed, model in enumerate(models):
            bar.set_postfix(model=label, seed=seed)
            e = F.pair_embeddings(model, pairs)
            embeds.append(e)
            es = F.per_scene(e, pairs)
            for c, sp in splits.items():
                frozen[c].append(_frozen_accuracy(es, targets, sp, cfg.head, seed))
                if do_ft:
                    ft = finetuned_selector(model.pair_encoder, model.config.latent_dim, seed)
                    ft, _ = fit_selector(ft, crop_inputs, targets, sp.train, sp.val, cfg.finetune_fit, seed)
                    tuned[c].append(selection_accuracy(ft, crop_inputs, targets, sp.test))
            leak.append(identity_leakage(e[probe_rows], lab["catalog_id"][probe_rows], probe_o_j, probe_tr, probe_te, seed))
            relp.append(linear_probe(e, lab["relation"], probe_fit, probe_test))
            bar.update(1)
        results["selection"][f"{label}/frozen"] = {str(c): _mean_std(v) for c, v in frozen.items()}
        if do_ft:
            results["selection"][f"{label}/finetuned"] = {str(c): _mean_std(v) for c, v in tuned.items()}
        results["knn"][label] = _knn_group(embeds, lab, cfg)
        results["leakage"][label] = {k: _mean_std([d[k] for d in leak]) for k in leak[0]}
        results["relation_probe"][label] = _mean_std(relp)
        tsne_panels[label] = embeds[0][:n_tsne]
    bar.close()

    from .plots import plot_selection, plot_tsne

    plot_tsne(tsne_panels, lab["catalog_id"][:n_tsne], lab["axis"][:n_tsne], ds.catalog, out / "tsne.png")
    rows = {k: {int(c): (v["mean"], v["std"]) for c, v in d.items()} for k, d in results["selection"].items()}
    paper_rows = {k: PAPER_TABLE2[(paper_key(k.split("/")[0]), k.split("/")[1])] for k in rows
                  if (paper_key(k.split("/")[0]), k.split("/")[1]) in PAPER_TABLE2}
    plot_selection(rows, paper_rows, out / "selection.png")
    results["meta"] = {
        "dataset": f"{ds.name}@{ds.version}",
        "relation": cfg.relation,
        "n_seeds": n_seeds,
        "groups": {k: len(v) for k, v in groups.items()},
        "config": _jsonable(dataclasses.asdict(cfg)),
        "seconds": time.perf_counter() - t_start,
        "machine": f"{platform.node()} ({torch.get_num_threads()} torch threads)",
        "paper_table2": {f"{k[0]}/{k[1]}": v for k, v in PAPER_TABLE2.items()},
        "paper_table3": PAPER_TABLE3,
        **({"provenance": provenance} if provenance else {}),
    }
    (out / "results.json").write_text(json.dumps(results, indent=1))
    from .report import write_report

    write_report(results, out / "report.md")
    return results


def _frozen_accuracy(feats: np.ndarray, targets: np.ndarray, sp, fit: FitConfig, seed: int) -> float:
    """Train a head on frozen per-scene features (scenes x objects x d) and score it on the test scenes."""
    inputs = lambda r: torch.as_tensor(feats[r])  # noqa: E731
    head, _ = fit_selector(frozen_selector(feats, sp.train, seed), inputs, targets, sp.train, sp.val, fit, seed)
    return selection_accuracy(head, inputs, targets, sp.test)


def _knn_group(embeds: list[np.ndarray], lab: dict, cfg: EvalConfig) -> dict:
    runs = [knn_relation_probe(e, lab["relation"], lab["axis"], seed=s, n_train=cfg.knn_train_per_type) for s, e in enumerate(embeds)]
    return {t: {k: _mean_std([r[t][k] for r in runs]) for k in ("accuracy", "random_label_accuracy", "majority_rate")}
            | {"n_test": runs[0][t]["n_test"], "n_train": runs[0][t]["n_train"]}
            for t in runs[0]}


def _jsonable(d):
    return json.loads(json.dumps(d, default=str))

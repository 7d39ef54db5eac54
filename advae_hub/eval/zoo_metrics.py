"""The figures a zoo entry carries, measured with the evaluation code (``advae-hub zoo build`` stores them in
the built model's config.json; ``advae_hub.models.zoo.REFERENCE_METRICS`` holds the reference build's)."""

from __future__ import annotations

import tempfile

from ..models import zoo
from .evaluate import EvalConfig, evaluate
from .probes import AttackerConfig
from .selection import FitConfig


def measure_zoo_metrics(
    name: str, model, progress: bool = True, dataset: str | None = None, precision: str | None = None
) -> dict:
    """Frozen selection per Table 2 condition (mean of three head seeds), identity attackers on the pair
    embeddings and the linear relation probe, on ``dataset`` (default the entry's ``eval_dataset``; a shipped
    entry's ``check_metrics`` use ``zoo.CHECK_DATASET``), in ``precision`` (default the entry's; the check runs
    its heads in fp32, so that no CPU kind's bf16 enters)."""
    entry = zoo.get_zoo_entry(name)
    dataset = dataset or entry.eval_dataset
    precision = precision or entry.precision
    label = "random-init" if entry.recipe is None else name
    with tempfile.TemporaryDirectory() as tmp:
        cfg = EvalConfig(
            dataset=dataset,
            output_dir=tmp,
            finetune=False,
            max_train_scenes=300,
            max_test_scenes=600,
            baselines=False,
            progress=progress,
            head=FitConfig(precision=precision),
            attackers=AttackerConfig(precision=precision),
        )
        res = evaluate({label: [model]}, cfg)
    sel = res["selection"][f"{label}/frozen"]
    leak = res["leakage"][label]
    return {
        "eval_dataset": dataset,
        **{f"selection_c{c}": round(sel[c]["mean"], 4) for c in sel},
        "knn_identity": round(leak["knn_accuracy"]["mean"], 4),
        "mlp_identity": round(leak["mlp_accuracy"]["mean"], 4),
        "linear_identity": round(leak["linear_probe_accuracy"]["mean"], 4),
        "fresh_adversary_over_blind": round(leak["fresh_adversary_relative_error"]["mean"], 4),
        "relation_probe": round(res["relation_probe"][label]["accuracy"]["mean"], 4),
    }

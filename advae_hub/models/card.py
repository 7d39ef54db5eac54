"""Generated model cards: what the weights are, what they were trained on, what they measured.

The YAML metadata is huggingface_hub's ``ModelCardData``: library, licence, tags and datasets (added by the Hub
mixin, ``HubMixin.generate_model_card``), and a ``model-index`` of the measured figures of ``config.metrics``
(``eval_results``) that the Hub shows and ``ModelCard.load(path).data.eval_results`` reads back. Figures of
the evaluation (``advae-hub zoo build``, ``advae_hub.eval.measure_zoo_metrics``) are results on the test
scenes of ``metrics["eval_dataset"]``; the final training losses (``final_*``) on the training dataset. The
other entries (throughput, epochs, the precision and CPU kind it trained in) are in the card's text only.
"""

from __future__ import annotations

import re

from huggingface_hub import EvalResult

TASK_TYPE = "image-feature-extraction"  # the Hub's task id of an encoder whose embeddings others use
EVAL_TASK = "Evaluation of the pair embeddings on held-out scenes (advae_hub.eval)"
TRAIN_TASK = "Training objective, mean over the last epoch"
# The figures of config.metrics, by key: (pattern, metric id, what it measures). The evaluation ones are results
# on metrics["eval_dataset"]'s test scenes; ``final_*`` on the training dataset. The key is the metric's name.
EVAL_METRICS = (
    (r"selection_c(\d+)", "accuracy", "relation selection by a frozen head (Table 2, condition \\1)"),
    (
        r"knn_identity",
        "accuracy",
        "object identity recovered from the pair embeddings by a k-NN classifier (leakage: lower is better)",
    ),
    (
        r"mlp_identity",
        "accuracy",
        "object identity recovered from the pair embeddings by an MLP classifier (leakage: lower is better)",
    ),
    (
        r"linear_identity",
        "accuracy",
        "object identity recovered from the pair embeddings by a linear classifier (leakage: lower is better)",
    ),
    (
        r"fresh_adversary_over_blind",
        "relative_error",
        "a fresh adversary's object reconstruction error over the blind bound (higher is better)",
    ),
    (r"relation_probe", "accuracy", "linear probe of the relation from the pair embeddings"),
)
TRAIN_METRIC = (r"final_(\w+)", "loss", "training loss term \\1")
# The entries that are no figure of the model-index, with what they say.
OTHER_ENTRIES = {
    "eval_dataset": "the dataset whose test scenes the evaluation figures were measured on",
    "train_samples_per_s": "training throughput, samples per second",
    "epochs": "training epochs",
    "train_precision": "the arithmetic it trained in",
    "train_precision_reason": "why that arithmetic",
    "train_cpu_kind": "the CPU kind (or the device) it trained on",
    "calibration_pairs": "pairs its batch-norm statistics were calibrated on",
}


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _kind(key: str) -> tuple[bool, str, str] | None:
    """``(is an evaluation figure, metric id, what it measures)`` of a ``config.metrics`` key, None if neither
    an evaluation figure nor a final training loss."""
    for pattern, metric, what in EVAL_METRICS:
        m = re.fullmatch(pattern, key)
        if m:
            return True, metric, m.expand(what)
    m = re.fullmatch(TRAIN_METRIC[0], key)
    return (False, TRAIN_METRIC[1], m.expand(TRAIN_METRIC[2])) if m else None


def eval_results(config) -> list[EvalResult]:
    """The ``model-index`` entries of ``config.metrics``: every evaluation figure (when ``eval_dataset`` says
    where it was measured) and every final training loss (when the model has a training ``dataset``); each
    named by its key."""
    metrics = config.metrics or {}
    eval_dataset = metrics.get("eval_dataset")
    out = []
    for key, value in metrics.items():
        kind = _kind(key)
        if kind is None or not _is_number(value):
            continue
        evaluation, metric, _ = kind
        if evaluation and isinstance(eval_dataset, str):
            task, dataset, name, split = EVAL_TASK, eval_dataset, eval_dataset, "test"
        elif not evaluation and config.dataset:
            task, dataset, name, split = (
                TRAIN_TASK,
                config.dataset,
                f"{config.dataset}@{config.dataset_version}",
                "train",
            )
        else:
            continue
        out.append(
            EvalResult(
                task_type=TASK_TYPE,
                task_name=task,
                dataset_type=dataset,
                dataset_name=name,
                dataset_split=split,
                metric_type=metric,
                metric_name=key,
                metric_value=value,
            )
        )
    return out


def model_name(config) -> str:
    """The ``model-index`` name of a model: its type, recipe and training dataset."""
    trained = f"{config.recipe} recipe on {config.dataset}@{config.dataset_version}" if config.dataset else "untrained"
    return f"{config.model_type.upper()} relation encoder ({trained})"


def model_card(config) -> str:
    """The card's Markdown text (without its YAML metadata)."""
    metrics = config.metrics or {}
    rows = "\n".join(
        f"| {k} | {f'{v:.4g}' if isinstance(v, float) else v} | "
        f"{_kind(k)[2] if _kind(k) else OTHER_ENTRIES.get(k, '')} |"
        for k, v in metrics.items()
    )
    ds = f"{config.dataset}@{config.dataset_version}" if config.dataset else "none (random initialisation)"
    where = ""
    if eval_results(config):
        where = (
            "\nThe evaluation figures are measured on the test scenes of "
            f"`{metrics.get('eval_dataset', '-')}`; with the final training losses (`final_*`) they are also "
            "in the card's `model-index` metadata.\n"
        )
    return f"""# {config.model_type.upper()} relation encoder

Object encoder f_o and pair encoder f_p ({config.latent_dim}-d latents, convs {list(config.hidden_dims)}, {config.image_size}x{config.image_size}
crops) from "Learning Adversarial Unsupervised Representations for Scenes from Undirected Interaction Data",
implemented by advae_hub.

- model type: `{config.model_type}`
- training recipe: `{config.recipe or "untrained"}`
- dataset: `{ds}`
- crops (`model.transforms()`): {config.crop.size} px, margin {config.crop.margin_px} px, {"letterboxed" if config.crop.keep_aspect else "stretched"}
- KLD weight {config.kld_weight}, adversarial weight {config.adv_weight if config.model_type == "advae" else "n/a"}

```python
from advae_hub import {config.model_type.upper()}
model = {config.model_type.upper()}.from_pretrained("<this repo or directory>")
e_ij = model.embed_pairs(pair_crops)   # (B, 3, 64, 64) float in [0, 1] -> (B, {config.latent_dim})
```

## Measured metrics
{where}
| metric | value | what it measures |
|---|---|---|
{rows or "| (none recorded) | | |"}
"""

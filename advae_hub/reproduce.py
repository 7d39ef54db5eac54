"""One command from nothing to the paper's tables: render -> train (every variant, several seeds) -> evaluate.

``reproduce("quick")`` fits 2 CPU cores; ``reproduce("paper")`` uses Table 1's recipe (meant for a GPU). Every
stage resumes: datasets and finished models are reused, an interrupted training run continues from its last
checkpoint.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from .eval.evaluate import EvalConfig
from .eval.selection import FitConfig

# Encoder variants: label -> (model type, architecture overrides). advae-noadv is the ablation: ADVAE's
# conditioning with the adversarial weight at zero, so the adversary trains but never shapes e_ij.
VARIANTS: dict[str, tuple[str, dict]] = {
    "vae": ("vae", {}),
    "dvae": ("dvae", {}),
    "advae": ("advae", {}),
    "advae-noadv": ("advae", {"adv_weight": 0.0}),
}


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
    """

    name: str
    train_recipe: str
    train_epochs: int | None
    seeds: int
    train_dataset: str
    eval: EvalConfig
    model_overrides: dict = field(default_factory=dict)
    train_overrides: dict = field(default_factory=dict)


REPRODUCE_RECIPES = {
    "quick": ReproduceRecipe("quick", "quick", 3, 3, "advae-hub/tabletop-relations-mini",
                             EvalConfig(max_train_scenes=300, max_test_scenes=600, finetune_labels=("pixels", "vae", "dvae", "advae"),
                                        finetune_fit=FitConfig(epochs=2, batch_scenes=16))),
    "paper": ReproduceRecipe("paper", "paper", None, 3, "advae-hub/tabletop-relations",
                             EvalConfig(max_train_scenes=None, max_test_scenes=None, finetune_fit=FitConfig(epochs=20, batch_scenes=16))),
}


def reproduce(recipe: str = "quick", output_dir: str | Path = "outputs/reproduce", progress: bool = True, **eval_overrides) -> dict:
    """Run the whole pipeline and return the evaluation results (also in ``output_dir/eval``)."""
    from .data.loading import load_dataset
    from .eval.evaluate import evaluate
    from .models.modeling_advae import RelationAutoencoder
    from .train.trainer import TrainConfig, train

    try:
        r = REPRODUCE_RECIPES[recipe]
    except KeyError:
        raise KeyError(f"unknown reproduce recipe {recipe!r}; choose one of {sorted(REPRODUCE_RECIPES)}") from None
    out = Path(output_dir)
    t0 = time.perf_counter()
    _stage(f"[1/3] datasets: {r.train_dataset} (training) and {r.eval.dataset} (evaluation)")
    train_ds = load_dataset(r.train_dataset, progress=progress)
    eval_ds = load_dataset(r.eval.dataset, r.eval.dataset_version, progress=progress)
    groups: dict[str, list] = {label: [] for label in VARIANTS}
    runs = [(label, seed) for seed in range(r.seeds) for label in VARIANTS]
    for k, (label, seed) in enumerate(runs, 1):
        model_type, overrides = VARIANTS[label]
        run_dir = out / "train" / f"{label}-seed{seed}"
        final = run_dir / "model"
        if not (final / "config.json").exists():  # saved atomically: present means complete
            _stage(f"[2/3] training {k}/{len(runs)}: {label}, seed {seed} ({r.train_recipe} recipe)")
            train(TrainConfig(model=model_type, recipe=r.train_recipe, dataset=train_ds.name, dataset_version=train_ds.version,
                              output_dir=str(run_dir), seed=seed, epochs=r.train_epochs,
                              model_overrides={**r.model_overrides, **overrides}, progress=progress, **r.train_overrides),
                  dataset=train_ds)
        groups[label].append(RelationAutoencoder.from_pretrained(final))
    _stage(f"[3/3] evaluation on {eval_ds.name}@{eval_ds.version}")
    cfg = dataclasses.replace(r.eval, output_dir=str(out / "eval"), progress=progress, **eval_overrides)
    provenance = {"reproduce_recipe": r.name, "train_recipe": r.train_recipe, "train_epochs": r.train_epochs,
                  "seeds": r.seeds, "train_dataset": f"{train_ds.name}@{train_ds.version}",
                  "seconds_before_evaluation": round(time.perf_counter() - t0, 1)}
    results = evaluate(groups, cfg, dataset=eval_ds, calibration_pairs=train_ds.pairs(progress=False), provenance=provenance)
    _stage(f"done in {(time.perf_counter() - t0) / 60:.1f} min: {out / 'eval' / 'report.md'}")
    return results


def _stage(msg: str) -> None:
    from tqdm.auto import tqdm

    tqdm.write(msg)  # stage lines between the progress bars (the CLI's logger would print them twice)

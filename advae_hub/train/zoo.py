"""Building zoo entries: train (or, for random-init, initialise and calibrate) a registered entry from its
recipe and install it into the local zoo cache. Registered with ``advae_hub.models.zoo`` on import, so
``from_pretrained(NAME)`` can build a zoo model that is neither cached nor reachable on the Hub."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path

import torch

from ..models import zoo
from ..models.modeling_advae import MODEL_CLASSES, RelationAutoencoder, calibrate_batchnorm
from ..paths import models_dir
from .recipes import get_recipe
from .trainer import TrainConfig, train

log = logging.getLogger(__name__)


def build_cost(name: str, seed: int = 0) -> str:
    """What building ``name`` means (recipe, dataset, seed) and, from the reference build's throughput, about
    how long it takes, as one phrase."""
    e = zoo.get_zoo_entry(name)
    if e.recipe is None:
        return f"random initialisation, batch-norm calibrated on {e.dataset}@{e.dataset_version} (seconds)"
    r = get_recipe(e.recipe)
    epochs = e.epochs or r.epochs
    length = f"{e.max_steps} steps" if e.max_steps else f"{epochs} epochs"
    same = ", as the reference build" if seed == 0 else ""
    what = f"the {e.recipe} recipe ({length} on {e.dataset}@{e.dataset_version}, seed {seed}{same})"
    rate = e.metrics.get("train_samples_per_s")
    if rate:
        from ..data.registry import get_dataset_entry

        recipe = get_dataset_entry(e.dataset, e.dataset_version).recipe
        samples = recipe.n_scenes * (recipe.scene.n_objects - 1) * epochs
        if e.max_steps:
            samples = min(samples, e.max_steps * r.batch_size)
        what += f", about {max(1, round(samples / rate / 60))} min on a 2-core CPU"
    return what


def build_zoo_model(
    name: str,
    output_dir: str | Path | None = None,
    seed: int = 0,
    progress: bool = True,
    measure: Callable[[RelationAutoencoder], dict] | None = None,
    **train_overrides,
) -> Path:
    """Train (or initialise and calibrate) zoo entry ``name`` and install it into the zoo cache.

    ``measure(model) -> dict`` adds figures to the config's metrics before installing (``advae-hub zoo build``
    passes ``advae_hub.eval.measure_zoo_metrics``, the evaluation layer's).
    """
    from ..data.loading import load_dataset

    entry = zoo.get_zoo_entry(name)
    log.info("building %s from %s", name, build_cost(name, seed))
    ds = load_dataset(entry.dataset, entry.dataset_version, progress=progress)
    if entry.recipe is None:
        torch.manual_seed(seed)
        config = dataclasses.replace(entry.config, dataset=ds.name, dataset_version=ds.version, recipe=None)
        model = MODEL_CLASSES[config.model_type](config)
        pairs = ds.pairs(model.transforms(), progress=progress)
        calibrate_batchnorm(model, pairs)
        model.config.metrics = {"calibration_pairs": len(pairs)}
    else:
        out = Path(output_dir) if output_dir else models_dir() / ".runs" / name
        overrides = {f: getattr(entry.config, f) for f in zoo.TRAINING_FIELDS}
        overrides["crop"] = entry.config.crop.to_dict()
        fields = {
            "epochs": entry.epochs,
            "max_steps": entry.max_steps,
            "precision": entry.precision,
            "counterfactual": entry.counterfactual,
            **train_overrides,
        }
        cfg = TrainConfig(
            model=entry.config.model_type,
            recipe=entry.recipe,
            dataset=ds.name,
            dataset_version=ds.version,
            output_dir=str(out),
            seed=seed,
            progress=progress,
            model_overrides=overrides,
            **fields,
        )
        model = MODEL_CLASSES[entry.config.model_type].from_pretrained(train(cfg, dataset=ds))
    if measure is not None:
        model.config.metrics = {**model.config.metrics, **measure(model)}
    return model.eval().save_pretrained(zoo.installed_path(name), model_card_kwargs={"model_name": name})


def _build_on_miss(name: str, seed: int = 0, progress: bool = True) -> Path:
    """What ``from_pretrained(NAME)`` runs when a zoo model is in no cache and not on the Hub."""
    print(
        f"advae_hub: {name} is not cached and the Hub is unreachable; building it from {build_cost(name, seed)}. "
        f"Install it once with `advae-hub zoo build {name}`.",
        flush=True,
    )
    return build_zoo_model(name, seed=seed, progress=progress)


zoo.set_builder(_build_on_miss)

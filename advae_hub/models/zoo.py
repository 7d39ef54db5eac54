"""The model zoo: named pretrained entries, each carrying its architecture config, transforms (crop
config), training recipe, dataset name and version, Hub repo id, and the metrics measured when it was built.

The Hub is not always reachable, so ``build_zoo_model(name)`` (``advae-hub zoo build NAME``) trains an entry
from its recipe and installs it into the local zoo cache; ``from_pretrained(NAME)`` then works offline.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from ..data.crops import CropConfig
from ..paths import models_dir
from .configuration_advae import ADVAEConfig


@dataclass(frozen=True)
class ZooEntry:
    name: str
    config: ADVAEConfig
    recipe: str | None  # None: not trained (random initialisation, batch-norm calibrated on the dataset)
    dataset: str
    dataset_version: str
    hub_repo_id: str
    hub_revision: str = "main"
    transforms: CropConfig = field(default_factory=CropConfig)
    metrics: dict = field(default_factory=dict)  # as measured by `advae-hub zoo build` (see the README)
    description: str = ""


_MINI = "advae-hub/tabletop-relations-mini"
_ZOO: dict[str, ZooEntry] = {}

# Measured on a 2-core CPU machine (seed 0): training figures from `advae-hub zoo build NAME`, the others from
# `advae-hub eval --models vae-tabletop dvae-tabletop advae-tabletop random-init --no-finetune` on
# advae-hub/tabletop-relations@v1.0 (frozen relation-selection test accuracy per Table 2 condition; k-NN
# identity accuracy of pair embeddings, chance 0.25). See the README for the seed-averaged evaluation.
MEASURED: dict[str, dict] = {
    "vae-tabletop": {"final_vae_loss": 0.0205, "train_samples_per_s": 102.2, "selection_c0": 0.945, "selection_c1": 0.717,
                     "selection_c2": 0.702, "knn_identity": 0.949},
    "dvae-tabletop": {"final_vae_loss": 0.0185, "train_samples_per_s": 75.2, "selection_c0": 0.965, "selection_c1": 0.972,
                      "selection_c2": 0.897, "knn_identity": 0.888},
    "advae-tabletop": {"final_vae_loss": 0.0194, "train_samples_per_s": 70.0, "selection_c0": 0.965, "selection_c1": 0.970,
                       "selection_c2": 0.927, "knn_identity": 0.756},
    "random-init": {"selection_c0": 0.900, "selection_c1": 0.552, "selection_c2": 0.522, "knn_identity": 0.964},
}


def _register(entry: ZooEntry) -> None:
    _ZOO[entry.name] = entry


for _type, _desc in (
    ("advae", "ADVAE: DVAE plus the adversary that removes object identity from pair embeddings"),
    ("dvae", "DVAE: pair generator conditioned on the object embeddings"),
    ("vae", "VAE: independent object and pair autoencoders"),
):
    _register(
        ZooEntry(
            name=f"{_type}-tabletop",
            config=ADVAEConfig(model_type=_type),
            recipe="quick",
            dataset=_MINI,
            dataset_version="v1.0",
            hub_repo_id=f"advae-hub/{_type}-tabletop",
            metrics=MEASURED[f"{_type}-tabletop"],
            description=_desc + " (quick recipe on the mini dataset)",
        )
    )
_register(
    ZooEntry(
        name="random-init",
        config=ADVAEConfig(model_type="advae"),
        recipe=None,
        dataset=_MINI,
        dataset_version="v1.0",
        hub_repo_id="advae-hub/random-init",
        metrics=MEASURED["random-init"],
        description="Baseline: ADVAE architecture, random weights, batch-norm statistics calibrated on the dataset",
    )
)


def list_models() -> list[str]:
    return sorted(_ZOO)


def is_zoo_name(name: str) -> bool:
    return name in _ZOO


def get_zoo_entry(name: str) -> ZooEntry:
    try:
        return _ZOO[name]
    except KeyError:
        raise KeyError(f"unknown zoo model {name!r}; available: {list_models()}") from None


def installed_path(name: str) -> Path:
    return models_dir() / name


def build_zoo_model(name: str, output_dir: str | Path | None = None, seed: int = 0, progress: bool = True, **train_overrides) -> Path:
    """Train (or, for random-init, initialise and calibrate) a zoo entry and install it into the zoo cache."""
    import torch

    from ..data.loading import load_dataset
    from .modeling_advae import MODEL_CLASSES

    entry = get_zoo_entry(name)
    dest = installed_path(name)
    ds = load_dataset(entry.dataset, entry.dataset_version, progress=progress)
    if entry.recipe is None:
        torch.manual_seed(seed)
        config = dataclasses.replace(entry.config, dataset=ds.name, dataset_version=ds.version, recipe=None)
        model = MODEL_CLASSES[config.model_type](config)
        pairs = ds.pairs(entry.transforms, progress=progress)
        calibrate_batchnorm(model, pairs)
        model.config.metrics = {"calibration_pairs": len(pairs)}
        return model.eval().save_pretrained(dest)
    from ..train.trainer import TrainConfig, train

    out = Path(output_dir) if output_dir else models_dir() / ".runs" / name
    cfg = TrainConfig(model=entry.config.model_type, recipe=entry.recipe, dataset=ds.name, dataset_version=ds.version, output_dir=str(out), seed=seed, progress=progress, **train_overrides)
    trained = train(cfg, dataset=ds)
    model = MODEL_CLASSES[entry.config.model_type].from_pretrained(trained)
    return model.save_pretrained(dest)


def calibrate_batchnorm(model, pairs, batches: int = 20, batch_size: int = 64) -> None:
    """A randomly initialised encoder's batch-norm statistics are meaningless: recompute them as cumulative
    averages over training crops (objects and pairs), without touching any weight."""
    import torch

    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    g = torch.Generator().manual_seed(0)
    perm = torch.randperm(len(pairs), generator=g)
    with torch.no_grad():
        for b in range(min(batches, len(pairs) // batch_size or 1)):
            model(*pairs.batch(perm[b * batch_size : (b + 1) * batch_size]), sample=False)
    for m in bns:
        m.momentum = 0.1
    model.eval()

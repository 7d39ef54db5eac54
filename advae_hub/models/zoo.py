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
        calibrate_batchnorm(model, ds.pairs(entry.transforms, progress=progress))
        model.config.metrics = {"calibration_pairs": len(ds.pairs(entry.transforms, progress=False))}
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
            items = [pairs[int(k)] for k in perm[b * batch_size : (b + 1) * batch_size]]
            o_i, o_j, p_ij = (torch.stack([it[m] for it in items]) for m in range(3))
            model(o_i, o_j, p_ij, sample=False)
    for m in bns:
        m.momentum = 0.1
    model.eval()

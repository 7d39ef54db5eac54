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
from ..errors import UnknownNameError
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
    metrics: dict = field(default_factory=dict)  # the reference build's, measured by `advae-hub zoo build`
    description: str = ""
    epochs: int | None = None  # None: the recipe's
    max_steps: int | None = None  # a cap for smoke-test entries
    eval_dataset: str = "advae-hub/tabletop-relations"  # where `zoo build` measures the entry's metrics


_MINI = "advae-hub/tabletop-relations-mini"
_ZOO: dict[str, ZooEntry] = {}

# The reference build's figures: `advae-hub zoo build NAME` (seed 0) on a 2-core CPU machine, which measures
# them itself with the evaluation code (advae_hub.eval.evaluate, frozen heads of seeds 1001-1003, the quick
# protocol's split caps) on the entry's eval_dataset and stores them in the built model's config.json. A local
# build's own figures are in its config; these are the ones a build should reproduce (tests/models/test_zoo.py
# checks it for the smoke-test entry).
REFERENCE_METRICS: dict[str, dict] = {
    "advae-tabletop": {"final_vae": 0.0494, "train_samples_per_s": 71.0734, "selection_c0": 0.9433, "selection_c1": 0.9083, "selection_c2": 0.9506, "knn_identity": 0.5835, "mlp_identity": 0.855, "linear_identity": 0.6965, "fresh_adversary_over_blind": 0.4368, "relation_probe": 0.96},
    "advae-paper-tabletop": {"final_vae": 0.0191, "train_samples_per_s": 69.3916, "selection_c0": 0.9692, "selection_c1": 0.9467, "selection_c2": 0.9439, "knn_identity": 0.6855, "mlp_identity": 0.938, "linear_identity": 0.829, "fresh_adversary_over_blind": 0.3797, "relation_probe": 0.975},
    "dvae-tabletop": {"final_vae": 0.0192, "train_samples_per_s": 100.2935, "selection_c0": 0.9517, "selection_c1": 0.9456, "selection_c2": 0.9283, "knn_identity": 0.821, "mlp_identity": 0.9875, "linear_identity": 0.926, "fresh_adversary_over_blind": 0.1874, "relation_probe": 0.9725},
    "vae-tabletop": {"final_vae": 0.0218, "train_samples_per_s": 107.3081, "selection_c0": 0.9542, "selection_c1": 0.8522, "selection_c2": 0.57, "knn_identity": 0.9685, "mlp_identity": 0.9845, "linear_identity": 0.952, "fresh_adversary_over_blind": 0.1307, "relation_probe": 0.966},
    "random-init": {"selection_c0": 0.8925, "selection_c1": 0.6144, "selection_c2": 0.5056, "knn_identity": 0.9645, "mlp_identity": 0.979, "linear_identity": 0.889, "fresh_adversary_over_blind": 0.1785, "relation_probe": 0.9085},
    "test-advae-tiny": {"selection_c0": 0.9042, "selection_c1": 0.9296, "selection_c2": 0.8781, "knn_identity": 0.4363,
                        "mlp_identity": 0.5713, "linear_identity": 0.36, "fresh_adversary_over_blind": 0.8107,
                        "relation_probe": 0.9075},
}

# Every ADVAEConfig field that is a training option (not architecture or provenance): what a zoo entry's
# config passes to the trainer.
_TRAINING_FIELDS = ("kld_weight", "pair_kld_weight", "adv_weight", "adv_bound", "adv_input", "adv_steps", "adv_warmup_steps", "adv_ramp_steps",
                    "blind_momentum", "identity_weight", "identity_loss", "identity_clusters", "independence_weight",
                    "independence", "hidden_dims", "latent_dim")


# The identity-removal settings of advae-tabletop beyond the paper's adversary, chosen on validation scenes
# (advae-hub/tabletop-relations-val with scripts/select_identity.py; the candidates and their figures are in
# the README), never on a test split: the HSIC independence penalty between mu_p and e_j, weight 1.
IDENTITY_REMOVAL = {"independence_weight": 1.0}


def _register(entry: ZooEntry) -> None:
    _ZOO[entry.name] = entry


for _name, _config, _desc in (
    ("advae-tabletop", ADVAEConfig(model_type="advae", **IDENTITY_REMOVAL),
     "ADVAE with an HSIC independence penalty between mu_p and e_j beside the paper's adversary d_psi"),
    ("advae-paper-tabletop", ADVAEConfig(model_type="advae"),
     "ADVAE as in the paper: the adversary d_psi regenerates (o_i, o_j) from e_ij (posterior mean, out-of-sample bound)"),
    ("dvae-tabletop", ADVAEConfig(model_type="dvae"), "DVAE: pair generator conditioned on the object embeddings"),
    ("vae-tabletop", ADVAEConfig(model_type="vae"), "VAE: independent object and pair autoencoders"),
):
    _register(
        ZooEntry(
            name=_name,
            config=_config,
            recipe="quick",
            dataset=_MINI,
            dataset_version="v1.0",
            hub_repo_id=f"advae-hub/{_name}",
            metrics=REFERENCE_METRICS.get(_name, {}),
            description=_desc + " (quick recipe, 10 epochs on the mini dataset)",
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
        metrics=REFERENCE_METRICS.get("random-init", {}),
        description="Baseline: ADVAE architecture, random weights, batch-norm statistics calibrated on the dataset",
    )
)
# A smoke-test entry (as timm's test_* models): a narrow ADVAE trained for a few steps, cheap enough for CI to
# build and check against its reference figures.
_register(
    ZooEntry(
        name="test-advae-tiny",
        config=ADVAEConfig(model_type="advae", hidden_dims=(8, 16, 16, 32, 32), latent_dim=16, **IDENTITY_REMOVAL),
        recipe="quick",
        dataset=_MINI,
        dataset_version="v1.0",
        hub_repo_id="advae-hub/test-advae-tiny",
        metrics=REFERENCE_METRICS.get("test-advae-tiny", {}),
        description="Smoke test: narrow ADVAE, 40 steps of the quick recipe",
        max_steps=40,
        eval_dataset="advae-hub/tabletop-relations-val",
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
        raise UnknownNameError(f"unknown zoo model {name!r}; available: {list_models()}") from None


def installed_path(name: str) -> Path:
    return models_dir() / name


def build_zoo_model(name: str, output_dir: str | Path | None = None, seed: int = 0, progress: bool = True,
                    evaluate: bool = True, **train_overrides) -> Path:
    """Train (or, for random-init, initialise and calibrate) a zoo entry, measure its metrics with the
    evaluation code (``evaluate=True``) and install it into the zoo cache."""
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
    else:
        from ..train.trainer import TrainConfig, train

        out = Path(output_dir) if output_dir else models_dir() / ".runs" / name
        overrides = {f: getattr(entry.config, f) for f in _TRAINING_FIELDS}
        fields = {"epochs": entry.epochs, "max_steps": entry.max_steps, **train_overrides}
        cfg = TrainConfig(model=entry.config.model_type, recipe=entry.recipe, dataset=ds.name, dataset_version=ds.version,
                          output_dir=str(out), seed=seed, progress=progress, model_overrides=overrides, **fields)
        model = MODEL_CLASSES[entry.config.model_type].from_pretrained(train(cfg, dataset=ds))
    if evaluate:
        model.config.metrics = {**model.config.metrics, **measure_zoo_metrics(name, model, progress=progress)}
    return model.eval().save_pretrained(dest)


def measure_zoo_metrics(name: str, model, progress: bool = True) -> dict:
    """The figures a zoo entry carries, from the evaluation code on the entry's eval_dataset: frozen selection
    per Table 2 condition (mean of three head seeds), identity attackers on the pair embeddings and the linear
    relation probe."""
    import tempfile

    from ..eval.evaluate import EvalConfig, evaluate

    entry = get_zoo_entry(name)
    label = "random-init" if entry.recipe is None else name
    with tempfile.TemporaryDirectory() as tmp:
        cfg = EvalConfig(dataset=entry.eval_dataset, output_dir=tmp, finetune=False, max_train_scenes=300, max_test_scenes=600,
                         baselines=False, progress=progress)
        res = evaluate({label: [model]}, cfg)
    sel = res["selection"][f"{label}/frozen"]
    leak = res["leakage"][label]
    return {"eval_dataset": entry.eval_dataset, **{f"selection_c{c}": round(sel[c]["mean"], 4) for c in sel},
            "knn_identity": round(leak["knn_accuracy"]["mean"], 4), "mlp_identity": round(leak["mlp_accuracy"]["mean"], 4),
            "linear_identity": round(leak["linear_probe_accuracy"]["mean"], 4),
            "fresh_adversary_over_blind": round(leak["fresh_adversary_relative_error"]["mean"], 4),
            "relation_probe": round(res["relation_probe"][label]["accuracy"]["mean"], 4)}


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

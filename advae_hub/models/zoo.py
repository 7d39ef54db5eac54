"""The model zoo: named pretrained entries (as timm's registry), each carrying its architecture config (with
its crop preprocessing, ``config.crop``), training recipe, dataset name and version, Hub repo id, and the
metrics measured when it was built.

``from_pretrained(NAME)`` resolves a zoo name as ``load_dataset`` resolves a dataset: the local zoo cache, then
the weights shipped with the package, then the entry's Hub repo, then a build from the registered recipe (same
recipe and seed as the reference build).

Shipped weights live in ``SHIPPED_WEIGHTS``, a Hub cache folder (``models--OWNER--NAME/refs`` and ``snapshots``)
inside the package, so they resolve through huggingface_hub's own ``snapshot_download(local_files_only=True)``
with no network and no training.
Building is training, a higher layer: ``advae_hub.train.zoo`` registers the builder here (``set_builder``), so
this module never imports the trainer.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from ..data.crops import CropConfig
from ..paths import models_dir
from ..utils.io import atomic_dir_write
from ..utils.registry import VersionedRegistry
from ._hub import CARD_NAME, CONFIG_NAME, WEIGHTS_NAME, _complete
from .configuration_advae import ADVAEConfig


@dataclass(frozen=True)
class ZooEntry:
    """One named pretrained model.

    Attributes:
        name, version: zoo name and entry version (``packaging.version`` order picks the newest).
        config: architecture and training options; ``config.crop`` is the preprocessing the weights expect.
        recipe: training recipe (``quick`` / ``paper``), None for the untrained random-init baseline.
        dataset, dataset_version: what it is trained on.
        counterfactual: the counterfactual render of ``dataset`` that the invariance term reads
            (``config.invariance_weight``; ``TrainConfig.counterfactual``).
        hub_repo_id, hub_revision: where the reference build is published.
        metrics: the reference build's figures (measured by ``advae-hub zoo build``).
        epochs, max_steps: overrides of the recipe's length (None: the recipe's).
        eval_dataset: where ``zoo build`` measures the entry's metrics.
        precision: arithmetic of its training and of the heads and attackers that measure it (``auto``: bf16
            where the CPU computes it natively; ``fp32`` gives figures that hold across CPU kinds).
        weights_sha256: digest of the reference build's ``model.safetensors``; a shipped entry's weights must
            match it (empty: nothing shipped).
        check_metrics: the reference build's figures on ``CHECK_DATASET`` (small enough for the test suite to
            re-measure from the shipped weights).
    """

    name: str
    config: ADVAEConfig
    recipe: str | None
    dataset: str
    dataset_version: str
    hub_repo_id: str
    hub_revision: str = "main"
    metrics: dict = field(default_factory=dict)
    description: str = ""
    epochs: int | None = None
    max_steps: int | None = None
    eval_dataset: str = "advae-hub/tabletop-relations"
    counterfactual: str | None = None
    version: str = "v1.0"
    precision: str = "auto"
    weights_sha256: str = ""
    check_metrics: dict = field(default_factory=dict)

    @property
    def transforms(self) -> CropConfig:
        return self.config.crop


_MINI = "advae-hub/tabletop-relations-mini"
# Where a shipped entry's check_metrics are measured: the validation scenes the test suite renders anyway.
CHECK_DATASET = "advae-hub/tabletop-relations-val"
_ZOO: VersionedRegistry[ZooEntry] = VersionedRegistry("zoo model")

# The reference build's figures: `advae-hub zoo build NAME` (seed 0) on a 2-core CPU machine, which measures
# them itself with the evaluation code (advae_hub.eval.evaluate, frozen heads of seeds 1001-1003, the quick
# protocol's split caps) on the entry's eval_dataset and stores them in the built model's config.json. A local
# build's own figures are in its config; these are the ones a build should reproduce (tests/models/test_zoo.py
# checks it for the smoke-test entry).
REFERENCE_METRICS: dict[str, dict] = {
    # fp32 (its entry's precision), built alone on a 2-core AMD EPYC (amd-avx2), 2 threads; the shipped weights' figures
    "advae-tabletop": {
        "final_vae": 0.0209,
        "train_samples_per_s": 34.5887,
        "selection_c0": 0.9442,
        "selection_c1": 0.9433,
        "selection_c2": 0.9506,
        "knn_identity": 0.32,
        "mlp_identity": 0.5235,
        "linear_identity": 0.4105,
        "fresh_adversary_over_blind": 0.9655,
        "relation_probe": 0.9765,
    },
    # fp32 (its entry's precision), built on a 2-core AMD EPYC (amd-avx2) while another training shared the cores
    # (so its samples/s is low); these are the shipped weights' figures
    "advae-paper-tabletop": {
        "final_vae": 0.0183,
        "train_samples_per_s": 6.1716,
        "selection_c0": 0.9608,
        "selection_c1": 0.9467,
        "selection_c2": 0.945,
        "knn_identity": 0.742,
        "mlp_identity": 0.975,
        "linear_identity": 0.9185,
        "fresh_adversary_over_blind": 0.299,
        "relation_probe": 0.971,
    },
    "advae-hsic-tabletop": {
        "final_vae": 0.0494,
        "train_samples_per_s": 81.117,
        "selection_c0": 0.9408,
        "selection_c1": 0.9106,
        "selection_c2": 0.9567,
        "knn_identity": 0.5835,
        "mlp_identity": 0.8555,
        "linear_identity": 0.695,
        "fresh_adversary_over_blind": 0.4701,
        "relation_probe": 0.9605,
    },
    "dvae-tabletop": {
        "final_vae": 0.0192,
        "train_samples_per_s": 114.0817,
        "selection_c0": 0.9517,
        "selection_c1": 0.9461,
        "selection_c2": 0.9283,
        "knn_identity": 0.821,
        "mlp_identity": 0.9845,
        "linear_identity": 0.9265,
        "fresh_adversary_over_blind": 0.2011,
        "relation_probe": 0.9725,
    },
    "vae-tabletop": {
        "final_vae": 0.0218,
        "train_samples_per_s": 112.1779,
        "selection_c0": 0.955,
        "selection_c1": 0.8528,
        "selection_c2": 0.5694,
        "knn_identity": 0.9685,
        "mlp_identity": 0.984,
        "linear_identity": 0.952,
        "fresh_adversary_over_blind": 0.1321,
        "relation_probe": 0.966,
    },
    "random-init": {
        "selection_c0": 0.8975,
        "selection_c1": 0.6056,
        "selection_c2": 0.5044,
        "knn_identity": 0.9645,
        "mlp_identity": 0.9775,
        "linear_identity": 0.8915,
        "fresh_adversary_over_blind": 0.1855,
        "relation_probe": 0.908,
    },
    # fp32 (its entry's precision), built on a 2-core AMD EPYC (amd-avx2) with 2 torch threads
    "test-advae-tiny": {
        "selection_c0": 0.925,
        "selection_c1": 0.9202,
        "selection_c2": 0.8423,
        "knn_identity": 0.4525,
        "mlp_identity": 0.5813,
        "linear_identity": 0.3475,
        "fresh_adversary_over_blind": 0.748,
        "relation_probe": 0.8788,
    },
}

# Every ADVAEConfig field that is a training option (not architecture or provenance): what a zoo entry's
# config passes to the trainer.
TRAINING_FIELDS = (
    "kld_weight",
    "pair_kld_weight",
    "adv_weight",
    "adv_bound",
    "adv_input",
    "adv_steps",
    "adv_warmup_steps",
    "adv_ramp_steps",
    "blind_momentum",
    "identity_weight",
    "identity_loss",
    "identity_clusters",
    "independence_weight",
    "independence",
    "color_permutation",
    "invariance_weight",
    "hidden_dims",
    "latent_dim",
    "crop",
)


# The identity-removal settings of advae-hsic-tabletop beyond the paper's adversary, chosen on validation scenes
# (advae-hub/tabletop-relations-val with experiments/select_identity.py; the candidates and their figures are in
# the README), never on a test split: the HSIC independence penalty between mu_p and e_j, weight 1.
IDENTITY_REMOVAL = {"independence_weight": 1.0}
# The default encoder's appearance invariance: randomised objects (RANDOM_OBJECTS) and the invariance term between
# each pair and the same pair in RANDOM_OBJECTS_RECOLORED (its arrangements with the other objects in other colours).
APPEARANCE_INVARIANCE = {"invariance_weight": 10.0}
RANDOM_OBJECTS = "advae-hub/tabletop-relations-random"
RANDOM_OBJECTS_RECOLORED = "advae-hub/tabletop-relations-random-recolor"


def register_zoo_model(entry: ZooEntry, overwrite: bool = False) -> ZooEntry:
    """Add a named entry (your own recipe, or a model published on the Hub) to the zoo."""
    return _ZOO.register(entry.name, entry.version, entry, overwrite=overwrite)


# advae-tabletop, the default: of the candidates compared on validation scenes with 3 seeds each
# (experiments/select_invariance.py; reports/identity-invariance), randomised objects plus the counterfactual
# invariance term (weight 10) between each pair and its render in other colours removes most identity (MLP attacker
# 40 against 87 without the term) and transfers best to unseen shapes, level on selection; on the test split (5 seeds)
# its selection is within the noise floor of the paper-faithful ADVAE. Trained and measured in fp32 so that a rebuild
# gives the same encoder on every CPU kind; shipped with the package.
register_zoo_model(
    ZooEntry(
        name="advae-tabletop",
        config=ADVAEConfig(model_type="advae", **APPEARANCE_INVARIANCE),
        recipe="quick",
        dataset=RANDOM_OBJECTS,
        dataset_version="v1.0",
        counterfactual=RANDOM_OBJECTS_RECOLORED,
        hub_repo_id="advae-hub/advae-tabletop",
        metrics=REFERENCE_METRICS.get("advae-tabletop", {}),
        description="The default encoder: ADVAE on randomised objects with the counterfactual invariance term "
        "(weight 10) against advae-hub/tabletop-relations-random-recolor, quick recipe in fp32 for 600 steps",
        max_steps=600,
        precision="fp32",
        # shipped: `advae-hub zoo build advae-tabletop && advae-hub zoo ship advae-tabletop` (amd-avx2, 2 threads)
        weights_sha256="5f7acfc3eea191c2b27d51f9f7bfbdf6f6eaa1d03aa1bad7fa6b97d56774621a",
        check_metrics={
            "eval_dataset": CHECK_DATASET,
            "selection_c0": 0.9625,
            "selection_c1": 0.9484,
            "selection_c2": 0.9122,
            "knn_identity": 0.275,
            "mlp_identity": 0.385,
            "linear_identity": 0.3562,
            "fresh_adversary_over_blind": 1.1154,
            "relation_probe": 0.9688,
        },
    )
)
# The paper-faithful ADVAE, as the paper trains it (five fixed objects), in fp32; shipped with the package.
register_zoo_model(
    ZooEntry(
        name="advae-paper-tabletop",
        config=ADVAEConfig(model_type="advae"),
        recipe="quick",
        dataset=_MINI,
        dataset_version="v1.0",
        hub_repo_id="advae-hub/advae-paper-tabletop",
        metrics=REFERENCE_METRICS.get("advae-paper-tabletop", {}),
        description="ADVAE as in the paper: the adversary d_psi regenerates (o_i, o_j) from e_ij (posterior mean, "
        "out-of-sample bound), quick recipe in fp32, 10 epochs on the mini dataset",
        precision="fp32",
        # shipped: `advae-hub zoo build advae-paper-tabletop && advae-hub zoo ship advae-paper-tabletop` (amd-avx2)
        weights_sha256="6257916083690d12e77e0c165c7fc9474a1aca4d3430c2b7d6f961687580030d",
        check_metrics={
            "eval_dataset": CHECK_DATASET,
            "selection_c0": 0.9583,
            "selection_c1": 0.9499,
            "selection_c2": 0.9355,
            "knn_identity": 0.6675,
            "mlp_identity": 0.9388,
            "linear_identity": 0.8813,
            "fresh_adversary_over_blind": 0.2923,
            "relation_probe": 0.975,
        },
    )
)
# The randomised-object candidate of the same comparison, without the invariance term.
register_zoo_model(
    ZooEntry(
        name="advae-random-tabletop",
        config=ADVAEConfig(model_type="advae"),
        recipe="quick",
        dataset="advae-hub/tabletop-relations-random",
        dataset_version="v1.0",
        hub_repo_id="advae-hub/advae-random-tabletop",
        description="ADVAE as in the paper trained on randomised objects (advae-hub/tabletop-relations-random: four of "
        "44 objects per scene), quick recipe in fp32 for 600 steps, the budget of 10 epochs on the mini dataset",
        max_steps=600,
        precision="fp32",
    )
)
for _name, _config, _desc in (
    (
        "advae-hsic-tabletop",
        ADVAEConfig(model_type="advae", **IDENTITY_REMOVAL),
        "ADVAE with an HSIC independence penalty between mu_p and e_j beside the paper's adversary d_psi",
    ),
    ("dvae-tabletop", ADVAEConfig(model_type="dvae"), "DVAE: pair generator conditioned on the object embeddings"),
    ("vae-tabletop", ADVAEConfig(model_type="vae"), "VAE: independent object and pair autoencoders"),
):
    register_zoo_model(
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
register_zoo_model(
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
register_zoo_model(
    ZooEntry(
        name="test-advae-tiny",
        config=ADVAEConfig(model_type="advae", hidden_dims=(8, 16, 16, 32, 32), latent_dim=16, **IDENTITY_REMOVAL),
        recipe="quick",
        dataset=_MINI,
        dataset_version="v1.0",
        hub_repo_id="advae-hub/test-advae-tiny",
        metrics=REFERENCE_METRICS.get("test-advae-tiny", {}),
        description="Smoke test: narrow ADVAE, 40 steps of the quick recipe in fp32",
        max_steps=40,
        eval_dataset="advae-hub/tabletop-relations-val",
        # fp32: its reference figures are checked on every CPU kind CI lands on, and bf16 (native, emulated or
        # absent) trains a different encoder on each
        precision="fp32",
        # shipped: `advae-hub zoo build test-advae-tiny && advae-hub zoo ship test-advae-tiny` (amd-avx2, 2 threads)
        weights_sha256="885771adb55e4314f7a2f590cf70d38eb81c7daa528649bfe6836b1babab57b2",
        # its eval_dataset is CHECK_DATASET and it measures in fp32: its check figures are its metrics
        check_metrics={"eval_dataset": CHECK_DATASET, **REFERENCE_METRICS["test-advae-tiny"]},
    )
)


def list_models() -> list[str]:
    return _ZOO.names()


def is_zoo_name(name: str) -> bool:
    return str(name) in _ZOO


def get_zoo_entry(name: str, version: str | None = None) -> ZooEntry:
    """``name`` or ``name@version``; unknown names get the closest zoo names in the error."""
    return _ZOO.get(name, version)


def installed_path(name: str) -> Path:
    return models_dir() / name


SHIPPED_WEIGHTS = Path(__file__).with_name("weights")
_SHIPPED_FILES = (CONFIG_NAME, WEIGHTS_NAME, CARD_NAME)


def _repo_folder(repo_id: str) -> Path:
    return SHIPPED_WEIGHTS / ("models--" + repo_id.replace("/", "--"))


def shipped_path(name: str) -> Path | None:
    """The snapshot folder of ``name``'s shipped weights, resolved by huggingface_hub offline; None if none ship."""
    from huggingface_hub import snapshot_download

    entry = get_zoo_entry(name)
    if not entry.weights_sha256 or not _repo_folder(entry.hub_repo_id).is_dir():
        return None
    try:
        path = Path(
            snapshot_download(
                entry.hub_repo_id, revision=entry.hub_revision, cache_dir=SHIPPED_WEIGHTS, local_files_only=True
            )
        )
    except Exception:  # a partial or foreign folder: not shipped, resolution goes on to the Hub
        return None
    return path if _complete(path) else None


def shipped_models() -> list[str]:
    return [n for n in list_models() if shipped_path(n) is not None]


def file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def ship(name: str, directory: str | Path) -> Path:
    """Copy a saved build of ``name`` (config.json, model.safetensors, README.md) into ``SHIPPED_WEIGHTS`` as
    the Hub cache layout ``snapshot_download`` reads; returns the snapshot folder. Maintainers run it through
    ``advae-hub zoo ship NAME`` and then record the printed digest as the entry's ``weights_sha256``."""
    entry = get_zoo_entry(name)
    src = Path(directory)
    missing = [f for f in _SHIPPED_FILES if not (src / f).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{src} lacks {missing}: ship a complete save_pretrained folder (advae-hub zoo build {name})"
        )
    digest = hashlib.sha1()  # the snapshot's name stands in for a Hub commit hash: 40 hex digits of its content
    for f in _SHIPPED_FILES:
        digest.update(f.encode() + b"\0" + (src / f).read_bytes())
    commit = digest.hexdigest()
    repo = _repo_folder(entry.hub_repo_id)
    shutil.rmtree(repo, ignore_errors=True)
    snapshot = atomic_dir_write(
        repo / "snapshots" / commit, lambda tmp: [shutil.copyfile(src / f, tmp / f) for f in _SHIPPED_FILES]
    )
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / entry.hub_revision).write_text(commit)
    return snapshot


# name, seed, progress -> installed directory. Registered by advae_hub.train.zoo (a higher layer).
_BUILDER: Callable[..., Path] | None = None


def set_builder(builder: Callable[..., Path]) -> None:
    global _BUILDER
    _BUILDER = builder


def build(name: str, seed: int = 0, progress: bool = True) -> Path:
    """Build and install a zoo entry with the registered builder (``advae_hub.train.zoo.build_zoo_model``)."""
    if _BUILDER is None:
        raise RuntimeError("no zoo builder registered: import advae_hub (advae_hub.train.zoo registers it)")
    return _BUILDER(name, seed=seed, progress=progress)

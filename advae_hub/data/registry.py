"""The registry of named, versioned datasets: plain data mapping (name, version) to a recipe and a checksum.

The checksum covers every scene's geometry (boxes, poses, angles, labels, seeds): the same name and version
always give the same geometry, and it is verified after rendering and on load.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..errors import ConfigError
from ..sim.catalog import get_catalog
from ..sim.layout import SceneConfig
from ..utils.registry import VersionedRegistry
from .splits import Condition

SCHEMA_VERSION = 1  # bump when the stored features change


@dataclass(frozen=True)
class DatasetRecipe:
    """How to render one dataset version.

    Attributes:
        name: repo id, e.g. ``advae-hub/tabletop-relations``.
        version: dataset version, also the Hub revision (git tag) it is published under.
        scene: scene config (catalog, camera, image size, layout rules).
        n_scenes: number of table arrangements.
        seed: base seed; scene i uses the stream (seed, i, attempt).
        chunk_size: scenes per atomically written chunk, the unit of resume and of sharding.
        fps: nominal LeRobot frame rate (the frames are independent arrangements, not a trajectory).
        description: one line for listings and the card.
        conditions: generalisation conditions defined with the dataset (a dataset file's ``conditions``);
            None for the built-in datasets, whose conditions are ``splits.PAPER_CONDITIONS``. Part of
            ``to_dict`` (and so of the recipe's fingerprint) only when set.
    """

    name: str
    version: str
    scene: SceneConfig
    n_scenes: int
    seed: int
    chunk_size: int = 100
    fps: int = 10
    description: str = ""
    conditions: tuple[Condition, ...] | None = None

    def validate(self) -> None:
        self.scene.validate()
        if self.n_scenes < 1:
            raise ConfigError(f"n_scenes must be >= 1, got {self.n_scenes}")
        if self.chunk_size < 1:
            raise ConfigError(f"chunk_size must be >= 1, got {self.chunk_size}")
        if self.conditions is not None:
            indices = [c.index for c in self.conditions]
            if len(set(indices)) != len(indices):
                raise ConfigError(f"condition indices must be unique, got {indices}")
            for c in self.conditions:
                c.validate(self.scene.catalog)

    @property
    def n_chunks(self) -> int:
        return -(-self.n_scenes // self.chunk_size)

    def chunk_range(self, chunk: int) -> range:
        return range(chunk * self.chunk_size, min(self.n_scenes, (chunk + 1) * self.chunk_size))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["scene"]["catalog"]["objects"] = [dataclasses.asdict(o) for o in self.scene.catalog.objects]
        if self.conditions is None:  # the built-in recipes' fingerprints predate the field
            del d["conditions"]
        if self.scene.recolor_seed is None:  # as do those of recipes without a counterfactual render
            del d["scene"]["recolor_seed"]
        return d


@dataclass(frozen=True)
class DatasetEntry:
    recipe: DatasetRecipe
    checksum: str | None  # None: not yet pinned (user datasets); verified when set
    card: str = ""  # file name under dataset_cards/
    source: str = ""  # the dataset file (YAML) it was read from, if any
    pinned_in: str = ""  # where ``checksum`` is pinned when not in this registry: a lock file or the dataset file

    @property
    def name(self) -> str:
        return self.recipe.name

    @property
    def version(self) -> str:
        return self.recipe.version


_REGISTRY: VersionedRegistry[DatasetEntry] = VersionedRegistry("dataset", " (or register_dataset() your own)")


def register_dataset(entry: DatasetEntry, overwrite: bool = False) -> DatasetEntry:
    """Add a dataset version (for example one rendered from your own catalog) to the registry."""
    entry.recipe.validate()
    return _REGISTRY.register(entry.name, entry.version, entry, overwrite=overwrite)


def list_datasets() -> list[str]:
    """Registered dataset names as ``name@version``, newest version last per name."""
    _register_builtin_files()
    return _REGISTRY.keys()


def get_dataset_entry(name: str, version: str | None = None) -> DatasetEntry:
    """``name`` or ``name@version``; the newest version (``packaging.version`` order) when none is given."""
    _register_builtin_files()
    return _REGISTRY.get(name, version)


# Built-in datasets described by a dataset file shipped in the package (under data/files, with the meshes they
# name): name -> (file, card). Their pins are the lock files beside them.
BUILTIN_FILES = {
    "advae-hub/tabletop-relations-meshes": ("tabletop-relations-meshes.yaml", "tabletop-relations-meshes.md"),
}
_builtin_files_registered = False


def _register_builtin_files() -> None:
    """Register ``BUILTIN_FILES`` on the first lookup: reading a file needs ``dataset_file``, which imports this
    module, so it cannot happen at import."""
    global _builtin_files_registered
    if _builtin_files_registered:
        return
    _builtin_files_registered = True
    from pathlib import Path

    from .dataset_file import load_dataset_file

    for file, card in BUILTIN_FILES.values():
        entry = load_dataset_file(Path(__file__).with_name("files") / file)
        register_dataset(dataclasses.replace(entry, card=card))


# name, catalog, arrangements, seed, chunk size, card, description
_BUILTIN = [
    (
        "advae-hub/tabletop-relations",
        "paper",
        2000,
        2023,
        100,
        "tabletop-relations.md",
        "Paper-sized: 2000 arrangements of the paper's five objects (10,000 object and 8,000 pair crops)",
    ),
    (
        "advae-hub/tabletop-relations-mini",
        "paper",
        240,
        7,
        40,
        "tabletop-relations-mini.md",
        "Mini: 240 arrangements of the paper's objects, for tests and the quickstart",
    ),
    (
        "advae-hub/tabletop-relations-novel",
        "novel",
        400,
        11,
        50,
        "tabletop-relations-novel.md",
        "Unseen shapes and colours around the same green cube, for fine-tuning recipes",
    ),
    (
        "advae-hub/tabletop-relations-val",
        "paper",
        400,
        31,
        50,
        "tabletop-relations-val.md",
        "Validation: 400 arrangements of the paper's objects for choosing settings, disjoint from training and test sets",
    ),
    (
        "advae-hub/tabletop-relations-train",
        "paper",
        2000,
        2024,
        100,
        "tabletop-relations-train.md",
        "Paper-sized training set: 2000 arrangements, disjoint from the evaluation set advae-hub/tabletop-relations",
    ),
    (
        "advae-hub/tabletop-relations-random",
        "random",
        960,
        2027,
        80,
        "tabletop-relations-random.md",
        "Randomised objects: 960 arrangements of the green cube and four objects drawn per scene from 44 (the "
        "paper's four and 40 procedural ones), none of the novel set's shapes or colours",
    ),
    (
        "advae-hub/tabletop-relations-random-recolor",
        "random",
        960,
        2027,
        80,
        "tabletop-relations-random-recolor.md",
        "Counterfactual of advae-hub/tabletop-relations-random: its 960 arrangements, object for object and pose for "
        "pose, with every object but the reference in other colours, for appearance-invariance training",
    ),
]
# Objects per scene, reference included, where a scene draws from a larger catalog (default: the whole catalog).
_OBJECTS_PER_SCENE = {"advae-hub/tabletop-relations-random": 5, "advae-hub/tabletop-relations-random-recolor": 5}
# The counterfactual renders (the same recipe as the dataset they re-render) and the seed of their colours.
_RECOLOR_SEED = {"advae-hub/tabletop-relations-random-recolor": 1}


def _builtin() -> None:
    for name, catalog, n, seed, chunk, card, desc in _BUILTIN:
        scene = SceneConfig(
            catalog=get_catalog(catalog),
            objects_per_scene=_OBJECTS_PER_SCENE.get(name),
            recolor_seed=_RECOLOR_SEED.get(name),
        )
        recipe = DatasetRecipe(
            name=name, version="v1.0", scene=scene, n_scenes=n, seed=seed, chunk_size=chunk, description=desc
        )
        register_dataset(DatasetEntry(recipe, checksum=PINNED[f"{name}@v1.0"], card=card))


# Geometry checksums measured by rendering each recipe with `advae-hub render NAME` (see meta/advae_hub.json).
PINNED: dict[str, str | None] = {
    "advae-hub/tabletop-relations@v1.0": "fe35a4b8a7586b7f27e5699e6e2903bff5055025cf2cca0c943742382b661c0b",
    "advae-hub/tabletop-relations-mini@v1.0": "2b9b9b55eba3b428fa01a4e0a9d8093c0fa6b602142c6bc75ac0e73f8ebf92ff",
    "advae-hub/tabletop-relations-novel@v1.0": "13de8af12c17b5274e88fa1be21eb95ba43d9c4bbbea0a8f451d9047072ec007",
    "advae-hub/tabletop-relations-val@v1.0": "414f0be83f48a42dd2bcf7078c83fca1dd82fd4b495e83ea4da65e561e24983d",
    "advae-hub/tabletop-relations-train@v1.0": "2c5dbe5ece430a987474d701e418b8265e2738135ae10947899976c704ccdb24",
    "advae-hub/tabletop-relations-random@v1.0": "0c602b1c3f8e21efacaac32f5560328015df2ad1da1028ea1e8a95e13337b59c",
    # the same geometry as the dataset it re-renders in other colours
    "advae-hub/tabletop-relations-random-recolor@v1.0": "0c602b1c3f8e21efacaac32f5560328015df2ad1da1028ea1e8a95e13337b59c",
}

_builtin()

"""Generalization conditions of Table 2 and the scene splits they induce.

The classifier always sees every object of a scene; a condition only decides which objects may be the one that
satisfies the target relation. A training scene is one whose target object is in ``train_objects``; a test
scene one whose target is in ``test_objects``. So no test-split object ever satisfies the target in training.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, UnknownNameError
from ..sim.catalog import Catalog


@dataclass(frozen=True)
class Condition:
    """Attributes:
    index: the condition number of Table 2.
    train_objects: object names that may be the target in train/val scenes (None: every non-reference object).
    test_objects: object names that are the target in test scenes (None: every non-reference object).
    codes: the paper's two-letter codes, for reports.
    description: one line for reports (dataset files set it).
    """

    index: int
    train_objects: tuple[str, ...] | None
    test_objects: tuple[str, ...] | None
    codes: tuple[str, str] = ("All", "All")
    description: str = ""

    def validate(self, catalog: Catalog) -> None:
        """Every named object is in ``catalog`` and is not its reference object (which is never a target)."""
        names = [o.name for o in catalog.objects]
        ref = catalog.objects[catalog.reference_index].name
        for field_name in ("train_objects", "test_objects"):
            for n in getattr(self, field_name) or ():
                if n not in names:
                    raise ValueError(
                        f"condition {self.index}: {field_name} names {n!r}, which catalog "
                        f"{catalog.name!r} lacks; have {names}"
                    )
                if n == ref:
                    raise ValueError(
                        f"condition {self.index}: {field_name} names the reference object {n!r}, which "
                        "is never a target; list only other objects"
                    )

    def catalog_ids(self, catalog: Catalog) -> tuple[np.ndarray, np.ndarray]:
        everything = [i for i, o in enumerate(catalog.objects) if not o.reference]

        def ids(names):
            if names is None:
                return np.asarray(everything)
            try:
                return np.asarray([catalog.index(n) for n in names])
            except KeyError as e:
                raise UnknownNameError(
                    f"condition {self.index} names objects that catalog {catalog.name!r} lacks ({e}); conditions 1 "
                    "and 2 are defined for the paper's catalog, use condition 0 or define a Condition for yours"
                ) from None

        return ids(self.train_objects), ids(self.test_objects)


# R=red, B=blue, Y=yellow, P=pink; second letter B=boxy, C=round (cylinder, half-sphere).
PAPER_CONDITIONS: dict[int, Condition] = {
    0: Condition(0, None, None),
    1: Condition(1, ("blue_cylinder", "pink_half_sphere"), ("red_cube", "yellow_prism"), ("BC, PC", "RB, YB")),
    2: Condition(2, ("red_cube", "blue_cylinder"), ("yellow_prism", "pink_half_sphere"), ("RB, BC", "YB, PC")),
}


def dataset_conditions(catalog: Catalog, defined: tuple[Condition, ...] | None = None) -> dict[int, Condition]:
    """The conditions a dataset is evaluated under: condition 0 always; the ones its dataset file defines when
    it defines any; otherwise the paper's 1 and 2 when the catalog has their objects."""
    out = {0: PAPER_CONDITIONS[0]}
    if defined:
        for c in defined:
            c.catalog_ids(catalog)  # names every object the catalog lacks
            out[c.index] = c
        return out
    for c in (1, 2):
        try:
            PAPER_CONDITIONS[c].catalog_ids(catalog)
        except KeyError:
            continue
        out[c] = PAPER_CONDITIONS[c]
    return out


@dataclass(frozen=True)
class SceneSplit:
    """Scene rows (into a ``RelationPairs`` view) of each split."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray

    def sizes(self) -> dict[str, int]:
        return {"train": len(self.train), "val": len(self.val), "test": len(self.test)}


def make_split(
    target_catalog_id: np.ndarray,
    catalog: Catalog,
    condition: Condition,
    seed: int = 0,
    val_fraction: float = 0.2,
    test_fraction: float = 0.2,
    max_train: int | None = None,
    max_test: int | None = None,
) -> SceneSplit:
    """Split scenes by the catalog id of each scene's target object (``target_catalog_id``, shape (S,)).

    Condition 0 (same objects everywhere) holds out ``test_fraction`` of the scenes at random; conditions 1 and
    2 test on every scene whose target is a test object. ``val_fraction`` of the training scenes is held out
    for model selection. ``max_*`` cap the sizes (after shuffling) to bound the cost of a quick run.
    """
    rng = np.random.default_rng(seed)
    train_ids, test_ids = condition.catalog_ids(catalog)
    scenes = np.arange(len(target_catalog_id))
    if condition.train_objects is None and condition.test_objects is None:
        perm = rng.permutation(scenes)
        n_test = int(round(test_fraction * len(perm)))
        test, trainval = perm[:n_test], perm[n_test:]
    else:
        trainval = rng.permutation(scenes[np.isin(target_catalog_id, train_ids)])
        test = rng.permutation(scenes[np.isin(target_catalog_id, test_ids)])
    n_val = int(round(val_fraction * len(trainval)))
    val, train = trainval[:n_val], trainval[n_val:]
    if max_train is not None:
        train, val = train[:max_train], val[: max(1, int(round(max_train * val_fraction / (1 - val_fraction))))]
    if max_test is not None:
        test = test[:max_test]
    if min(len(train), len(val), len(test)) == 0:
        raise ConfigError(
            f"condition {condition.index} leaves an empty split ({len(train)} train, {len(val)} val, {len(test)} "
            "test scenes); the dataset is too small or its objects never satisfy the target relation"
        )
    return SceneSplit(np.sort(train), np.sort(val), np.sort(test))

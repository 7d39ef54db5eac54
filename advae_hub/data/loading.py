"""Load a dataset by name and version: local cache -> Hub -> render from the recipe, then verify.

``load_dataset`` returns a ``TabletopRelations``: the LeRobot dataset (``.lerobot``) plus torch views
that yield the paper's training tuples ``(o_i, o_j, p_ij, labels)``. Crops are derived on load from the
stored full images and boxes (RoIAlign, a few seconds for the full dataset) rather than stored, so the crop
size, margin and aspect handling stay a choice of the consumer.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import ConfigError
from ..sim.catalog import Catalog, ObjectSpec
from ..sim.layout import RELATIONS
from ..utils.io import atomic_dir_write
from ..utils.progress import progress_bar, quiet_libraries
from . import schema
from .crops import CropConfig, scene_crops, to_uint8
from .integrity import check_lerobot_files
from .registry import SCHEMA_VERSION, DatasetEntry, get_dataset_entry
from .writer import (
    MANIFEST,
    DatasetIntegrityError,
    _names_a_file,
    default_root,
    is_complete,
    read_geometry,
    render_dataset,
)

log = logging.getLogger(__name__)
DEFAULT_CROP = CropConfig()  # the paper's 64x64 crops (a frozen dataclass: safe as a shared default)
SOURCES = ("auto", "local", "hub", "render")


def _catalog_from_manifest(manifest: dict) -> Catalog:
    cat = manifest["recipe"]["scene"]["catalog"]
    objs = tuple(ObjectSpec(**{**o, "size": tuple(o["size"]), "color": tuple(o["color"])}) for o in cat["objects"])
    return Catalog(name=cat["name"], objects=objs)


def render_command(entry: DatasetEntry, root: Path | None = None) -> str:
    """The CLI command that renders ``entry`` into ``root`` (``--root`` only where it is not the default)."""
    where = "" if root is None or Path(root) == default_root(entry.name, entry.version) else f" --root {root}"
    if entry.source:  # a dataset file: render the file
        return f"advae-hub render {entry.source}{where}"
    return f"advae-hub render {entry.name} --version {entry.version}{where}"


def verify_dataset(root: Path, entry: DatasetEntry) -> dict:
    """Check a finished dataset against its registry entry; return its manifest. Raises DatasetIntegrityError
    naming what differs and how to fix it."""
    root = Path(root)
    fix = f"delete {root} and run `{render_command(entry, root)}`"
    if not is_complete(root):
        build = root.with_name(root.name + ".build")
        hint = (
            f"a partial render is at {build}: rerun `{render_command(entry, root)}` to resume it"
            if build.exists()
            else fix
        )
        raise DatasetIntegrityError(f"{root} is not a finished advae_hub dataset (no {MANIFEST}); {hint}")
    manifest = json.loads((root / MANIFEST).read_text())
    if manifest.get("name") != entry.name:
        raise DatasetIntegrityError(
            f"{root} holds dataset {manifest.get('name')!r}, not {entry.name!r}: pass the matching name or root"
        )
    if manifest.get("version") != entry.version:
        raise DatasetIntegrityError(
            f"{root} holds {entry.name} version {manifest.get('version')!r}, not {entry.version!r}: pass "
            f"version={manifest.get('version')!r} or point root at the {entry.version} copy"
        )
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetIntegrityError(
            f"{root} uses dataset schema {manifest.get('schema_version')}, this advae_hub reads schema "
            f"{SCHEMA_VERSION}: {fix}, or install the advae_hub release that wrote it"
        )
    info = check_lerobot_files(root, fix)  # format version, and every file the metadata lists
    want = schema.features(entry.recipe.scene.n_objects, entry.recipe.scene.image_size)
    have = info.get("features", {})
    bad = [
        k
        for k, spec in want.items()
        if k not in have or have[k]["dtype"] != spec["dtype"] or tuple(have[k]["shape"]) != tuple(spec["shape"])
    ]
    if bad:
        raise DatasetIntegrityError(f"{root}: features {bad} are missing or differ from the registry's schema; {fix}")
    checksum = schema.geometry_checksum(read_geometry(root))
    if checksum != manifest.get("checksum"):
        raise DatasetIntegrityError(
            f"{root}: stored geometry was modified (checksum {checksum} != manifest {manifest.get('checksum')}); {fix}"
        )
    if entry.checksum is not None and checksum != entry.checksum:
        where = f"the pin in {entry.pinned_in}" if entry.pinned_in else "the registry's"
        raise DatasetIntegrityError(
            f"{root}: geometry checksum {checksum} differs from {where} {entry.checksum} for "
            f"{entry.name}@{entry.version}; {fix}"
        )
    if entry.checksum is None:  # nothing pins the geometry: at least the recipe must be the one rendered
        want_recipe = json.loads(json.dumps(entry.recipe.to_dict()))
        if manifest.get("recipe") != want_recipe:
            changed = recipe_changes(manifest.get("recipe") or {}, want_recipe)
            raise DatasetIntegrityError(
                f"{root} holds a render of another recipe for {entry.name}@{entry.version} (changed: "
                f"{'; '.join(changed[:6]) or 'unknown'}); bump the dataset's version, or {fix}"
            )
    return manifest


def _flatten(value, prefix: str = "") -> dict:
    """Nested dicts and lists of dicts -> {dotted.path[i]: leaf}; lists of plain values are leaves."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, list) and any(isinstance(v, (dict, list)) for v in value):
        out = {}
        for i, v in enumerate(value):
            out.update(_flatten(v, f"{prefix}[{i}]"))
        return out
    return {prefix: value}


def recipe_diff(old: dict, new: dict) -> list[tuple[str, object, object]]:
    """``(path, old, new)`` for every leaf that differs between two (JSON) recipe dicts, in path order;
    ``"(absent)"`` stands for a leaf only one of them has."""
    a, b = _flatten(old), _flatten(new)
    return [
        (k, a.get(k, "(absent)"), b.get(k, "(absent)"))
        for k in sorted(set(a) | set(b))
        if k not in a or k not in b or a[k] != b[k]
    ]


def recipe_changes(old: dict, new: dict) -> list[str]:
    """``path: old -> new`` for every leaf that differs between two (JSON) recipe dicts, in path order."""
    return [f"{k}: {a} -> {b}" for k, a, b in recipe_diff(old, new)]


def _hub_offline() -> bool:
    from huggingface_hub import constants

    return bool(constants.HF_HUB_OFFLINE)


def _download(entry: DatasetEntry, root: Path, verbose: bool | None = None) -> bool:
    """Fetch the dataset from the Hub at revision ``version`` into ``root``. False when unreachable."""
    if _hub_offline():
        return False
    from huggingface_hub import hf_hub_download
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    def fetch(tmp: Path) -> None:
        with quiet_libraries(verbose):
            LeRobotDataset(entry.name, root=tmp, revision=entry.version)
            hf_hub_download(entry.name, MANIFEST, repo_type="dataset", revision=entry.version, local_dir=tmp)
        verify_dataset(tmp, entry)

    try:
        atomic_dir_write(root, fetch, replace=False, create=False)
        return True
    except DatasetIntegrityError:
        raise
    except Exception as e:  # network, auth, missing repo: fall back to rendering
        log.info("could not fetch %s@%s from the Hub (%s); rendering it locally", entry.name, entry.version, e)
        return False


def load_dataset(
    name: str | os.PathLike,
    version: str | None = None,
    root: str | Path | None = None,
    source: str = "auto",
    progress: bool = True,
    verbose: bool | None = None,
) -> "TabletopRelations":
    """Load a registered dataset by name (``"advae-hub/tabletop-relations-mini"``, optionally ``name@version``),
    or a dataset file (a ``.yaml`` path, ``data.dataset_file``): registered, rendered if needed, and verified
    against its pinned geometry (pinned on its first render).

    Args:
        version: registry version; default the newest.
        root: the dataset directory; default ``<cache>/datasets/<name>/<version>`` (set ADVAE_HUB_CACHE).
        source: ``auto`` (local, then Hub, then render), or only ``local``, ``hub`` or ``render``.
        verbose: also show LeRobot's, ``datasets``' and ``huggingface_hub``'s own progress bars (hidden under
            ours by default); None follows the ``ADVAE_HUB_VERBOSE`` environment variable.
    """
    if source not in SOURCES:
        raise ConfigError(f"source must be one of {SOURCES}, got {source!r}")
    if _names_a_file(name):
        from .dataset_file import load_dataset_from_file

        return load_dataset_from_file(name, version, root=root, source=source, progress=progress)
    entry = get_dataset_entry(name, version)
    root = Path(root) if root is not None else default_root(entry.name, entry.version)
    if not is_complete(root):
        if source == "local":
            raise DatasetIntegrityError(
                f"{entry.name}@{entry.version} is not at {root}; run `{render_command(entry, root)}` or use source='auto'"
            )
        fetched = source in ("auto", "hub") and _download(entry, root, verbose)
        if not fetched:
            if source == "hub":
                raise DatasetIntegrityError(f"{entry.name}@{entry.version} could not be fetched from the Hub")
            render_dataset(entry.name, entry.version, root=root, progress=progress, verbose=verbose)
    return TabletopRelations(root, entry, verbose)


@dataclass
class TabletopRelations:
    """A verified relation dataset on disk."""

    root: Path
    entry: DatasetEntry
    verbose: bool | None = None  # show the libraries' own progress bars (None: ADVAE_HUB_VERBOSE)

    def __post_init__(self):
        self.root = Path(self.root)
        self.manifest = verify_dataset(self.root, self.entry)
        self.catalog = _catalog_from_manifest(self.manifest)
        self.n_objects = self.entry.recipe.scene.n_objects
        self._lerobot = None
        self._geometry = None
        self._images_fp = None

    @property
    def name(self) -> str:
        return self.entry.name

    @property
    def version(self) -> str:
        return self.entry.version

    @property
    def lerobot(self):
        """The underlying ``LeRobotDataset`` (frames = arrangements)."""
        if self._lerobot is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            with quiet_libraries(self.verbose):
                self._lerobot = LeRobotDataset(self.entry.name, root=self.root)
        return self._lerobot

    def __len__(self) -> int:
        return self.entry.recipe.n_scenes

    def geometry(self) -> dict[str, np.ndarray]:
        """All geometry and labels in scene order, per-object keys shaped (scenes, N, ...)."""
        if self._geometry is None:
            cols = read_geometry(self.root)
            order = np.argsort(cols["scene.index"].reshape(-1), kind="stable")
            self._geometry = {k: schema.unflatten(k, v[order], self.n_objects) for k, v in cols.items()}
        return self._geometry

    def images(self, scenes: np.ndarray | list[int] | None = None, batch: int = 64, progress: bool = False):
        """Yield (scene indices, float images (B, 3, H, W) in [0, 1]) in scene order."""
        hf = self.lerobot.hf_dataset.select_columns([schema.IMAGE_KEY, "scene.index"])
        row_of = {int(s): r for r, s in enumerate(np.asarray(hf["scene.index"]).reshape(-1))}
        wanted = np.arange(len(self)) if scenes is None else np.asarray(scenes)
        for start in progress_bar(range(0, len(wanted), batch), desc="decode images", disable=not progress):
            idx = wanted[start : start + batch]
            rows = hf.select([row_of[int(s)] for s in idx])
            yield idx, torch.stack(list(rows[schema.IMAGE_KEY]))

    def crops(
        self, crop: CropConfig = DEFAULT_CROP, scenes=None, progress: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
        """Object crops (S, N, 3, s, s) and pair crops (S, N - 1, 3, s, s) as uint8, with their scene indices.
        Decoded once per dataset version and crop setting (``advae_hub.data.crop_cache``)."""
        from .crop_cache import cached_crops, image_fingerprint

        if self._images_fp is None:
            self._images_fp = image_fingerprint(self.root)
        objs, pairs, order = cached_crops(
            self.manifest.get("checksum"),
            crop,
            lambda: self._decode_crops(crop, None, progress),
            images=self._images_fp,
        )
        if scenes is None:
            return objs, pairs, order
        wanted = torch.as_tensor(np.asarray(scenes), dtype=torch.long)
        return objs[wanted], pairs[wanted], np.asarray(scenes)

    def _decode_crops(self, crop: CropConfig, scenes, progress: bool):
        boxes = torch.from_numpy(self.geometry()["objects.box"])
        objs, pairs, order = [], [], []
        for idx, images in self.images(scenes, progress=progress):
            o, p = scene_crops(images, boxes[idx], crop, scene_ids=idx)
            objs.append(to_uint8(o))
            pairs.append(to_uint8(p))
            order.append(idx)
        return torch.cat(objs), torch.cat(pairs), np.concatenate(order)

    def pairs(self, crop: CropConfig = DEFAULT_CROP, scenes=None, progress: bool = True) -> "RelationPairs":
        """Torch view over (reference, object) pairs: items are ``(o_i, o_j, p_ij, labels)``."""
        return RelationPairs(self, crop, scenes, progress)


def _unit(crops: torch.Tensor) -> torch.Tensor:
    """uint8 crops as float32 in [0, 1]."""
    return crops.to(torch.float32).div_(255.0)


class PairCrops(Dataset):
    """One item per (image, non-reference object) of uint8 crops: o_i the reference crop, o_j the object crop,
    p_ij the pair crop (float32 CHW in [0, 1] when read); ``labels`` are per-item arrays (evaluation only)."""

    def __init__(
        self,
        objects: torch.Tensor,
        pair_crops: torch.Tensor,
        scenes: np.ndarray,
        crop: CropConfig,
        labels: dict[str, np.ndarray] | None = None,
    ):
        self.crop, self.objects, self.pair_crops, self.scenes = crop, objects, pair_crops, np.asarray(scenes)
        self.n_pairs_per_scene = pair_crops.shape[1]
        n = self.n_pairs_per_scene + 1
        self.labels = {
            "scene": np.repeat(self.scenes, n - 1),
            "object_index": np.tile(np.arange(1, n), len(self.scenes)),
        }
        self.labels.update(labels or {})

    def __len__(self) -> int:
        return self.pair_crops.shape[0] * self.n_pairs_per_scene

    def __getitem__(self, k: int):
        if not 0 <= k < len(self):
            raise IndexError(k)
        o_i, o_j, p_ij = self.batch([k])
        labels = {key: torch.as_tensor(v[k]) for key, v in self.labels.items()}
        return o_i[0], o_j[0], p_ij[0], labels

    def batch(self, indices) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(o_i, o_j, p_ij) in [0, 1] for many pair indices at once, gathered without per-item Python work."""
        s, j = self._scene_and_slot(indices)
        return _unit(self.objects[s, 0]), _unit(self.objects[s, j + 1]), _unit(self.pair_crops[s, j])

    def pair_batch(self, indices) -> torch.Tensor:
        """p_ij alone, as ``batch(indices)[2]``, without gathering the object crops."""
        s, j = self._scene_and_slot(indices)
        return _unit(self.pair_crops[s, j])

    def _scene_and_slot(self, indices) -> tuple[torch.Tensor, torch.Tensor]:
        k = torch.as_tensor(indices, dtype=torch.long)
        if len(k) and (int(k.min()) < 0 or int(k.max()) >= len(self)):
            raise IndexError(f"pair indices must lie in [0, {len(self)})")
        return k // self.n_pairs_per_scene, k % self.n_pairs_per_scene


class RelationPairs(PairCrops):
    """``PairCrops`` of a relation dataset, with its ground-truth labels."""

    def __init__(self, ds: TabletopRelations, crop: CropConfig, scenes=None, progress: bool = True):
        objects, pair_crops, s = ds.crops(crop, scenes, progress)
        g = ds.geometry()
        n = ds.n_objects
        targets = g["relation.target"][s]  # (S, 4) object index within the scene
        obj_idx = np.arange(1, n)[None, :]
        labels = {
            "catalog_id": g["objects.catalog_id"][s, 1:].reshape(-1),
            "relation": g["objects.relation"][s, 1:].reshape(-1),
            "axis": g["objects.axis"][s, 1:].reshape(-1),
            "pixel_angle_deg": g["objects.pixel_angle_deg"][s, 1:].reshape(-1),
            "displacement": (g["objects.pixel_center"][s, 1:] - g["objects.pixel_center"][s, :1]).reshape(-1, 2),
            "is_target": (targets[:, None, :] == obj_idx[:, :, None]).reshape(-1, len(RELATIONS)),
        }
        super().__init__(
            objects,
            pair_crops,
            s,
            crop,
            {k: v.astype(np.float32) if v.dtype.kind == "f" else v for k, v in labels.items()},
        )

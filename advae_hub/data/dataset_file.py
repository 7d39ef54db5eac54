"""Dataset files: a relation dataset (catalog, arrangements, conditions) described in YAML, pinned on first render.

A dataset file names a dataset (``name``, ``version``), says how many arrangements to render and how
(``n_scenes``, ``seed``, ``image_size``, optional ``chunk_size`` and ``objects_per_scene``), lists its object
catalog (exactly one ``reference: true``; sizes in metres; mesh paths relative to the file) and optionally the
generalisation conditions. ``dataset_file.schema.json`` (JSON Schema, shipped with the package) checks its
form, naming the path of each problem in the file (``catalog[2].size: expected 2 numbers for a cylinder``);
semantic checks follow (mesh files exist, names are unique, one reference, conditions name catalog objects,
``SceneConfig.validate``).

Pinning: the first finished render of a file writes its geometry checksum (the one the registry pins for the
built-in datasets) and a summary of its recipe into ``<file>.lock.json`` beside it, or, with ``pin: in_file``,
``checksum:`` and ``pinned_recipe:`` lines into the file itself. Later renders and loads verify against the
pin; if the file (or a mesh file, or an advae_hub default it relies on) changed, loading fails before any
rendering and names the fields that differ.

Public API: ``load_dataset_file(path) -> DatasetEntry``, ``is_dataset_file(spec)``, ``resolve_dataset(spec,
version)`` (registers a file's dataset, or looks a name up in the registry), ``lock_path(path)``;
``advae_hub.load_dataset`` and ``render_dataset`` accept a file's path through them.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
import re
import time
from importlib import resources
from pathlib import Path

from ..errors import AdvaeHubError, ConfigError
from ..sim.catalog import Catalog, ObjectSpec
from ..sim.layout import SceneConfig
from ..sim.meshes import obj_bounds
from ..utils.io import atomic_write
from ..utils.registry import parse_version
from .registry import DatasetEntry, DatasetRecipe, get_dataset_entry, register_dataset
from .splits import Condition
from .writer import MANIFEST, DatasetIntegrityError, default_root, is_complete

log = logging.getLogger(__name__)

SUFFIXES = (".yaml", ".yml")
LOCK_SUFFIX = ".lock.json"
PIN_MODES = ("lock", "in_file")
PIN_COMMENT = "# geometry pinned by advae_hub on the first render; delete the next two lines to re-pin"
SHAPE_ALIASES = {"half-sphere": "half_sphere"}
# Named colours a file may use instead of RGBA; also the labels that ``color_name`` defaults to.
COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.75, 0.2, 1.0),  # the paper's reference cube
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "orange": (1.0, 0.55, 0.05, 1.0),
    "purple": (0.55, 0.2, 0.8, 1.0),
    "pink": (0.95, 0.45, 0.75, 1.0),
    "cyan": (0.1, 0.8, 0.85, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "gray": (0.5, 0.5, 0.5, 1.0),
    "grey": (0.5, 0.5, 0.5, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "brown": (0.45, 0.28, 0.12, 1.0),
}
# ``shape_class`` when a file does not set it (the paper's labels: "boxy" and "round").
DEFAULT_SHAPE_CLASS = {
    "box": "boxy",
    "cylinder": "round",
    "half_sphere": "round",
    "sphere": "round",
    "capsule": "round",
    "cone": "round",
    "mesh": "mesh",
}


class DatasetFileError(ConfigError):
    """A dataset file is malformed. ``problems`` lists each one as ``path.in.file: what is wrong``."""

    def __init__(self, file: str | Path, problems: list[str]):
        self.file, self.problems = Path(file), list(problems)
        lines = "\n".join(f"  {p}" for p in self.problems)
        super().__init__(f"{file}: {len(self.problems)} problem{'s' if len(self.problems) > 1 else ''}:\n{lines}")


class DatasetFileMissing(AdvaeHubError, FileNotFoundError):
    """The path given as a dataset file does not exist."""


class DatasetFileChanged(DatasetIntegrityError):
    """A dataset file no longer describes the geometry it was pinned for. ``changes`` lists the fields."""

    def __init__(self, message: str, changes: list[str]):
        self.changes = changes
        super().__init__(message)


def is_dataset_file(spec: str | os.PathLike) -> bool:
    """True for the path of an existing ``.yaml`` / ``.yml`` file (a dataset file rather than a registered name)."""
    return str(spec).lower().endswith(SUFFIXES) and Path(spec).is_file()


def lock_path(path: str | os.PathLike) -> Path:
    """``<file>.lock.json``, beside the dataset file, where its geometry checksum is pinned (``pin: lock``)."""
    path = Path(path)
    return path.with_name(path.name + LOCK_SUFFIX)


@functools.cache
def schema() -> dict:
    """The JSON Schema of dataset files (``advae_hub/data/dataset_file.schema.json``)."""
    return json.loads(resources.files("advae_hub.data").joinpath("dataset_file.schema.json").read_text())


# ---- reading --------------------------------------------------------------------------------------------


def _path_str(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _schema_problems(doc) -> list[str]:
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema())
    problems = []

    def order(e):  # by path in the file, list indices numerically
        return [(0, p, "") if isinstance(p, int) else (1, 0, str(p)) for p in e.absolute_path], e.message

    for e in sorted(validator.iter_errors(doc), key=order):
        where = _path_str(e.absolute_path)
        custom = e.schema.get("x-message") if isinstance(e.schema, dict) else None
        if custom and e.validator not in ("required", "additionalProperties"):
            got = json.dumps(e.instance, default=str)
            got = got if len(got) < 60 else got[:56] + " ..."
            msg = f"{where}: {custom} (got {got})"
        elif e.validator == "additionalProperties":
            allowed = sorted(e.schema.get("properties", {}))
            msg = f"{where}: {e.message}; known fields: {', '.join(allowed)}"
        else:
            msg = f"{where}: {e.message}"
        if msg not in problems:
            problems.append(msg)
    return problems


def read_dataset_file(path: str | os.PathLike) -> dict:
    """The file's YAML mapping, checked against the JSON Schema; DatasetFileError naming each problem's path."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise DatasetFileMissing(f"dataset file {path} does not exist; pass the path of a .yaml dataset file")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise DatasetFileError(path, [f"{at}not valid YAML ({getattr(e, 'problem', None) or e})"]) from None
    if not isinstance(doc, dict):
        raise DatasetFileError(path, ["(top level): expected a mapping of fields (name:, version:, catalog:, ...)"])
    problems = _schema_problems(doc)
    if problems:
        raise DatasetFileError(path, problems)
    return doc


def _nearest_color_name(rgba) -> str:
    return min(COLORS, key=lambda n: sum((a - b) ** 2 for a, b in zip(COLORS[n][:3], rgba[:3])))


def _object(item: dict, i: int, base: Path, problems: list[str]) -> ObjectSpec | None:
    where = f"catalog[{i}]"
    shape = SHAPE_ALIASES.get(item["shape"], item["shape"])
    color = item["color"]
    if isinstance(color, str):
        rgba, color_name = COLORS[color], ("gray" if color == "grey" else color)
    else:
        rgba, color_name = tuple(float(c) for c in color), _nearest_color_name(color)
    mesh_path = None
    if shape == "mesh":
        mesh = Path(item["mesh"])
        full = mesh if mesh.is_absolute() else base / mesh
        if full.suffix.lower() != ".obj":
            problems.append(
                f"{where}.mesh: {item['mesh']!r} is not an .obj file; convert it to OBJ (faces consistently oriented)"
            )
            return None
        if not full.is_file():
            problems.append(
                f"{where}.mesh: mesh file {item['mesh']!r} not found (looked for {full}; mesh paths "
                "are relative to the dataset file)"
            )
            return None
        try:
            lo, hi = obj_bounds(full)
        except (ValueError, IndexError) as e:
            problems.append(f"{where}.mesh: cannot read {full} as an OBJ mesh ({e})")
            return None
        if any(high - low <= 0 for low, high in zip(lo, hi)):
            problems.append(f"{where}.mesh: {full} is flat (zero extent along an axis); a mesh object needs volume")
            return None
        mesh_path = str(full.resolve())
    return ObjectSpec(
        name=item["name"],
        shape=shape,
        size=tuple(float(s) for s in item["size"]),
        color=rgba,  # type: ignore[arg-type]
        shape_class=item.get("shape_class", DEFAULT_SHAPE_CLASS[shape]),
        color_name=item.get("color_name", color_name),
        mesh_path=mesh_path,
        reference=bool(item.get("reference", False)),
    )


def _recipe(doc: dict, path: Path) -> DatasetRecipe:
    problems: list[str] = []
    base = path.parent
    if str(doc["name"]).lower().endswith(SUFFIXES):
        problems.append(f"name: {doc['name']!r} ends like a file name; pick a dataset name such as me/novel-shapes")
    try:
        parse_version(doc["version"])
    except ValueError as e:
        problems.append(f"version: {e}")
    items = doc["catalog"]
    names = [o["name"] for o in items]
    for i, n in enumerate(names):
        if n in names[:i]:
            problems.append(
                f"catalog[{i}].name: {n!r} is already the name of catalog[{names.index(n)}]; names must be unique"
            )
    refs = [i for i, o in enumerate(items) if o.get("reference", False)]
    if len(refs) != 1:
        marked = ", ".join(f"catalog[{i}] ({names[i]})" for i in refs) or "none"
        problems.append(
            f"catalog: exactly one object needs reference: true (the green cube of the paper); marked: {marked}"
        )
    objects = [_object(item, i, base, problems) for i, item in enumerate(items)]
    conditions = None
    if "conditions" in doc:
        conditions = []
        ref_name = names[refs[0]] if len(refs) == 1 else None
        seen: dict[int, int] = {}
        for c, cond in enumerate(doc["conditions"]):
            if cond["index"] in seen:
                problems.append(
                    f"conditions[{c}].index: {cond['index']} is already the index of conditions[{seen[cond['index']]}]"
                )
            seen.setdefault(cond["index"], c)
            for key in ("train_objects", "test_objects"):
                for j, n in enumerate(cond.get(key) or ()):
                    if n not in names:
                        problems.append(
                            f"conditions[{c}].{key}[{j}]: no object {n!r} in the catalog; have {', '.join(names)}"
                        )
                    elif n == ref_name:
                        problems.append(
                            f"conditions[{c}].{key}[{j}]: {n!r} is the reference object, which is never a "
                            "target; list only other objects"
                        )
            train, test = cond.get("train_objects"), cond.get("test_objects")
            conditions.append(
                Condition(
                    index=cond["index"],
                    train_objects=tuple(train) if train else None,
                    test_objects=tuple(test) if test else None,
                    codes=(", ".join(train) if train else "All", ", ".join(test) if test else "All"),
                    description=cond.get("description", ""),
                )
            )
    if problems:
        raise DatasetFileError(path, problems)
    catalog = Catalog(name=doc["name"], objects=tuple(objects))  # type: ignore[arg-type]
    scene = SceneConfig(catalog=catalog, objects_per_scene=doc.get("objects_per_scene"), image_size=doc["image_size"])
    recipe = DatasetRecipe(
        name=doc["name"],
        version=doc["version"],
        scene=scene,
        n_scenes=doc["n_scenes"],
        seed=doc["seed"],
        chunk_size=doc.get("chunk_size", DatasetRecipe.chunk_size),
        description=doc.get("description", f"Rendered from the dataset file {path.name}"),
        conditions=tuple(conditions) if conditions is not None else None,
    )
    try:
        recipe.validate()
    except ValueError as e:  # SceneConfig's own checks: objects_per_scene, sizes, layout feasibility
        key = next((k for k in ("objects_per_scene", "image_size", "chunk_size", "n_scenes") if k in str(e)), "catalog")
        raise DatasetFileError(path, [f"{key}: {e}"]) from None
    return recipe


# ---- pins ----------------------------------------------------------------------------------------------


def _sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def recipe_summary(recipe: DatasetRecipe, base: Path) -> dict:
    """The recipe as JSON, with mesh paths relative to the file's folder and each mesh file's sha256: what a
    pin records, so that moving the folder keeps the pin and editing a mesh file breaks it."""
    d = json.loads(json.dumps(recipe.to_dict()))
    for o in d["scene"]["catalog"]["objects"]:
        if o.get("mesh_path"):
            o["mesh_sha256"] = _sha256(o["mesh_path"])
            o["mesh_path"] = os.path.relpath(o["mesh_path"], base.resolve())
    return d


def recipe_fingerprint(summary: dict) -> str:
    return hashlib.sha256(json.dumps(summary, sort_keys=True).encode()).hexdigest()


_OBJECT_FIELD = re.compile(r"^scene\.catalog\.objects\[(\d+)\]\.(\w+)$")
_FILE_FIELD = {"mesh_path": "mesh", "mesh_sha256": "mesh (file contents)", "color": "color"}


def describe_changes(old: dict, new: dict) -> list[str]:
    """Differences between two recipe summaries, named as fields of the dataset file."""
    from .loading import recipe_diff

    new_objects = new.get("scene", {}).get("catalog", {}).get("objects", [])
    out = []
    for path, a, b in recipe_diff(old, new):
        m = _OBJECT_FIELD.match(path)
        if path == "scene.catalog.name":
            continue  # the dataset's name, listed as `name`
        if m:
            i, key = int(m.group(1)), m.group(2)
            label = f" ({new_objects[i]['name']})" if i < len(new_objects) and key != "name" else ""
            field = f"catalog[{i}].{_FILE_FIELD.get(key, key)}{label}"
        elif path in ("scene.image_size", "scene.objects_per_scene"):
            field = path.split(".", 1)[1]
        elif path.startswith("scene."):
            field = f"{path} (an advae_hub default the file does not set)"
        else:
            field = path
        out.append(f"{field}: {json.dumps(a)} -> {json.dumps(b)}")
    return out


def _advae_hub_version() -> str:
    import importlib.metadata as md

    try:
        return md.version("advae-hub")
    except md.PackageNotFoundError:
        return "unknown"


def _changed(path: Path, pinned_in: Path, checksum: str, changes: list[str], root: Path) -> DatasetFileChanged:
    shown = "\n".join(f"  {c}" for c in changes[:12]) + ("\n  ..." if len(changes) > 12 else "")
    how = f"delete {pinned_in}" if pinned_in != path else f"delete the checksum: and pinned_recipe: lines of {path}"
    return DatasetFileChanged(
        f"{path} changed since its geometry was pinned (checksum {checksum[:16]}... in {pinned_in}):\n{shown}\n"
        f"Undo the change to keep the pinned dataset; or bump `version:` in the file to render the change as a new "
        f"version (recommended); or, to accept it under the same version, {how} to re-pin on the next render "
        f"(and delete the old render at {root}).",
        changes,
    )


def _read_pin(path: Path, doc: dict, recipe: DatasetRecipe) -> tuple[str | None, str]:
    """(pinned checksum or None, where it is pinned); DatasetFileChanged when the recipe moved on since."""
    summary = recipe_summary(recipe, path.parent)
    fp = recipe_fingerprint(summary)
    root = default_root(recipe.name, recipe.version)
    if doc.get("pin", "lock") == "in_file":
        checksum = doc.get("checksum")
        if checksum is None:
            return None, ""
        pinned = doc.get("pinned_recipe")
        if pinned is not None and pinned != fp:
            changes = [
                "the recipe's fingerprint differs from pinned_recipe (no render of the pinned recipe at "
                f"{root} to name the fields from; a mesh file's contents may have changed)"
            ]
            if is_complete(root):
                old = json.loads((root / MANIFEST).read_text()).get("recipe", {})
                named = describe_changes(old, json.loads(json.dumps(recipe.to_dict())))
                changes = named or ["a mesh file's contents (the recipe's fields are unchanged)"]
            raise _changed(path, path, checksum, changes, root)
        return checksum, str(path)
    lock = lock_path(path)
    if not lock.is_file():
        return None, ""
    try:
        pin = json.loads(lock.read_text())
        pinned_name, pinned_version, checksum = pin["name"], pin["version"], pin["checksum"]
    except (ValueError, KeyError, TypeError) as e:
        raise DatasetFileError(
            path, [f"lock file {lock} is unreadable ({e!r}); delete it to re-pin on the next render"]
        ) from None
    if (pinned_name, pinned_version) != (recipe.name, recipe.version):
        log.info(
            "%s pins %s@%s, not %s@%s: the next render of %s pins the new version",
            lock,
            pinned_name,
            pinned_version,
            recipe.name,
            recipe.version,
            path,
        )
        return None, ""
    if pin.get("recipe_fingerprint") != fp:
        changes = describe_changes(pin.get("recipe", {}), summary) or [
            "the recipe's fingerprint (the lock has no summary)"
        ]
        raise _changed(path, lock, checksum, changes, root)
    return checksum, str(lock)


def load_dataset_file(path: str | os.PathLike) -> DatasetEntry:
    """Read, validate and build a dataset file's entry (recipe, scene config, catalog, conditions), with its
    pinned checksum when it has one. Raises DatasetFileError (malformed file, each problem's path named) or
    DatasetFileChanged (the file no longer matches its pin, the changed fields named). Registers nothing."""
    path = Path(path)
    doc = read_dataset_file(path)
    recipe = _recipe(doc, path)
    checksum, pinned_in = _read_pin(path, doc, recipe)
    return DatasetEntry(recipe, checksum, source=str(path), pinned_in=pinned_in)


def _register(entry: DatasetEntry) -> DatasetEntry:
    """Register a file's entry. The same file again replaces its earlier entry (the file is the source of truth
    and its pin was checked); another file's or the code's entry under the same name@version must have the
    same recipe, and its pinned checksum holds."""
    try:
        old = get_dataset_entry(entry.name, entry.version)
    except KeyError:
        return register_dataset(entry)
    same_file = bool(old.source) and Path(old.source).resolve() == Path(entry.source).resolve()
    if not same_file:
        if old.recipe != entry.recipe:
            from .loading import recipe_changes

            changed = recipe_changes(
                json.loads(json.dumps(old.recipe.to_dict())), json.loads(json.dumps(entry.recipe.to_dict()))
            )
            raise ConfigError(
                f"{entry.name}@{entry.version} is already registered ({old.source or 'by code'}) with another recipe "
                f"(changed: {'; '.join(changed[:4])}); give {entry.source} another name or version"
            )
        if old.checksum and entry.checksum and old.checksum != entry.checksum:
            raise ConfigError(
                f"{entry.name}@{entry.version} is registered ({old.source or 'by code'}) with checksum "
                f"{old.checksum}, but {entry.pinned_in} pins {entry.checksum}; give {entry.source} another "
                "name or version"
            )
        if old.checksum and entry.checksum is None:  # the earlier pin holds for the same recipe
            entry = dataclasses.replace(entry, checksum=old.checksum, pinned_in=old.pinned_in)
    elif old.recipe != entry.recipe:
        log.info("%s changed since it was registered in this process; registering its new recipe", entry.source)
    return register_dataset(entry, overwrite=True)


def resolve_dataset(spec: str | os.PathLike, version: str | None = None) -> DatasetEntry:
    """A dataset file's entry, registered under its name and version (again if identical; an error if another
    recipe has that name and version), or the registered entry of a name (``name`` or ``name@version``)."""
    text = str(spec)
    if text.lower().endswith(SUFFIXES):
        if not is_dataset_file(text):
            raise DatasetFileMissing(
                f"dataset file {text} does not exist; pass the path of a .yaml dataset file "
                "or a registered dataset name (`advae-hub datasets` lists them)"
            )
        entry = load_dataset_file(text)
        if version is not None and version != entry.version:
            raise ConfigError(
                f"{text} defines {entry.name}@{entry.version}, not version {version!r}: drop the version "
                "argument or edit the file's version: field"
            )
        return _register(entry)
    return get_dataset_entry(text, version)


def _write_pin(path: Path, entry: DatasetEntry, checksum: str) -> DatasetEntry:
    """Record ``checksum`` as the file's pin (lock file or in-file fields) and register the pinned entry."""
    import yaml

    summary = recipe_summary(entry.recipe, path.parent)
    fp = recipe_fingerprint(summary)
    doc = read_dataset_file(path)
    if doc.get("pin", "lock") == "in_file":
        keep = [
            line
            for line in path.read_text().splitlines()
            if not re.match(r"^(checksum|pinned_recipe)\s*:", line) and line.strip() != PIN_COMMENT
        ]
        text = "\n".join(keep).rstrip("\n") + f"\n{PIN_COMMENT}\nchecksum: {checksum}\npinned_recipe: {fp}\n"
        want = {
            **{k: v for k, v in doc.items() if k not in ("checksum", "pinned_recipe")},
            "checksum": checksum,
            "pinned_recipe": fp,
        }
        if yaml.safe_load(text) != want:
            raise DatasetFileError(
                path,
                [
                    "checksum: cannot append the pin to this file (its last lines continue a "
                    "block); end it with a top-level field, or use pin: lock"
                ],
            )
        atomic_write(path, text)
        pinned_in = str(path)
    else:
        lock = lock_path(path)
        atomic_write(
            lock,
            json.dumps(
                {
                    "name": entry.name,
                    "version": entry.version,
                    "checksum": checksum,
                    "advae_hub_version": _advae_hub_version(),
                    "pinned_unix": int(time.time()),
                    "recipe_fingerprint": fp,
                    "recipe": summary,
                },
                indent=2,
            )
            + "\n",
        )
        pinned_in = str(lock)
    log.info("pinned %s@%s geometry %s in %s", entry.name, entry.version, checksum[:16], pinned_in)
    return register_dataset(dataclasses.replace(entry, checksum=checksum, pinned_in=pinned_in), overwrite=True)


def _verify_and_pin(path: Path, entry: DatasetEntry, root: Path) -> DatasetEntry:
    """Verify a finished render against the file's pin (or, unpinned, against its recipe), pinning it if new."""
    from .loading import verify_dataset

    manifest = verify_dataset(root, entry)
    return entry if entry.checksum is not None else _write_pin(path, entry, manifest["checksum"])


# ---- what writer.render_dataset / merge_dataset and loading.load_dataset call for a file -------------------


def render_dataset_file(path, version=None, root=None, shard=(0, 1), progress=True, renderer=None) -> Path | None:
    """``render_dataset`` of a dataset file: register it, render, verify against its pin or pin it."""
    from .writer import render_dataset

    entry = resolve_dataset(path, version)
    out = render_dataset(entry.name, entry.version, root=root, shard=shard, progress=progress, renderer=renderer)
    if out is not None:
        _verify_and_pin(Path(path), entry, out)
    return out


def merge_dataset_file(path, version=None, root=None) -> Path:
    """``merge_dataset`` of a dataset file's shards, then verify against its pin or pin it."""
    from .writer import merge_dataset

    entry = resolve_dataset(path, version)
    out = merge_dataset(entry.name, entry.version, root=root)
    _verify_and_pin(Path(path), entry, out)
    return out


def load_dataset_from_file(path, version=None, root=None, source="auto", progress=True):
    """``load_dataset`` of a dataset file: register it, load (rendering if needed), verify, pin a first render."""
    from .loading import load_dataset

    entry = resolve_dataset(path, version)
    ds = load_dataset(entry.name, entry.version, root=root, source=source, progress=progress)
    if entry.checksum is None:
        ds.entry = _write_pin(Path(path), entry, ds.manifest["checksum"])
    return ds

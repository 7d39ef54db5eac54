"""Dataset files: the example loads, bad files name the problem's path, and the first render pins the geometry."""

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

import advae_hub
from advae_hub.data.dataset_file import (
    DatasetFileChanged,
    DatasetFileError,
    is_dataset_file,
    load_dataset_file,
    lock_path,
    resolve_dataset,
    schema,
)
from advae_hub.data.registry import get_dataset_entry
from advae_hub.data.writer import DatasetIntegrityError, default_root, render_dataset

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "novel-shapes" / "dataset.yaml"


def example_doc() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def write_copy(folder: Path, doc: dict, name: str = "dataset.yaml") -> Path:
    """A dataset file in ``folder`` with the example's mesh beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXAMPLE.parent / "torus.obj", folder / "torus.obj")
    path = folder / name
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def tiny_doc(name: str, **changes) -> dict:
    doc = example_doc()
    doc.update({"name": f"test/{name}", "n_scenes": 6, "chunk_size": 3, **changes})
    return doc


def test_the_example_loads_and_its_schema_is_valid():
    import jsonschema

    jsonschema.Draft202012Validator.check_schema(schema())
    assert is_dataset_file(str(EXAMPLE)) and not is_dataset_file("advae-hub/tabletop-relations")
    assert not is_dataset_file(str(EXAMPLE.with_name("missing.yaml")))
    entry = load_dataset_file(EXAMPLE)
    r = entry.recipe
    assert (r.name, r.version, r.n_scenes, r.seed, r.chunk_size, r.scene.image_size) == (
        "my-lab/novel-shapes",
        "v1.0",
        80,
        17,
        40,
        128,
    )
    cat = r.scene.catalog
    assert [o.shape for o in cat.objects] == ["box", "mesh", "capsule", "cone", "sphere"]
    assert cat.objects[cat.reference_index].name == "green_cube"
    torus = cat.objects[cat.index("orange_torus")]
    assert Path(torus.mesh_path) == (EXAMPLE.parent / "torus.obj").resolve()  # relative to the file
    assert torus.half_extents() == pytest.approx((1.4 * 0.016, 1.4 * 0.016, 0.4 * 0.016))
    assert (torus.shape_class, torus.color_name) == ("ring", "orange")  # set; and derived from the nearest colour
    sphere = cat.objects[cat.index("white_sphere")]
    assert sphere.color == (0.92, 0.92, 0.92, 1.0) and (sphere.shape_class, sphere.color_name) == ("round", "white")
    (cond,) = r.conditions
    assert cond.index == 1 and cond.train_objects == ("red_capsule", "white_sphere")
    assert cond.test_objects == ("orange_torus", "blue_cone") and "torus" in cond.description
    assert "conditions" in r.to_dict()  # part of the fingerprint when set ...
    assert "conditions" not in get_dataset_entry("advae-hub/tabletop-relations-mini").recipe.to_dict()  # ... only then


def test_the_example_torus_is_closed_and_outward():
    from ..helpers import closed_and_outward

    text = (EXAMPLE.parent / "torus.obj").read_text()
    v, vol = closed_and_outward(text)
    assert sum(line.startswith("f ") for line in text.splitlines()) == 576
    assert vol == pytest.approx(2 * np.pi**2 * 1.0 * 0.4**2, rel=0.08)  # positive: faces point out (24 x 12 polygons)
    np.testing.assert_allclose(v.max(0), [1.4, 1.4, 0.4], atol=0.02)


def test_the_example_lock_pins_its_geometry():
    lock = json.loads(lock_path(EXAMPLE).read_text())
    assert (lock["name"], lock["version"]) == ("my-lab/novel-shapes", "v1.0") and len(lock["checksum"]) == 64
    assert load_dataset_file(EXAMPLE).checksum == lock["checksum"]  # the committed lock matches the file


def _set(path, value):
    def change(doc):
        *keys, last = path
        node = doc
        for k in keys:
            node = node[k]
        node[last] = value

    return change


BAD = {
    "unknown shape": (
        _set(("catalog", 2, "shape"), "pyramid"),
        r"catalog\[2\]\.shape: unknown shape; use one of .*capsule, cone",
    ),
    "wrong size length": (
        _set(("catalog", 3, "size"), [0.02]),
        r"catalog\[3\]\.size: expected 2 numbers for a cone \(radius, half_height",
    ),
    "size not a list": (
        _set(("catalog", 4, "size"), 0.02),
        r"catalog\[4\]\.size: expected 1 number for a sphere \(radius",
    ),
    "missing mesh": (_set(("catalog", 1, "mesh"), "nope.obj"), r"catalog\[1\]\.mesh: mesh file 'nope.obj' not found"),
    "not an obj": (_set(("catalog", 1, "mesh"), "torus.stl"), r"catalog\[1\]\.mesh: 'torus.stl' is not an .obj file"),
    "two references": (
        _set(("catalog", 4, "reference"), True),
        r"catalog: exactly one object needs reference: true.*catalog\[0\] \(green_cube\), catalog\[4\] \(white_sphere\)",
    ),
    "unknown condition object": (
        _set(("conditions", 0, "test_objects", 1), "purple_torus"),
        r"conditions\[0\]\.test_objects\[1\]: no object 'purple_torus' in the catalog",
    ),
    "reference as a target": (
        _set(("conditions", 0, "train_objects", 0), "green_cube"),
        r"conditions\[0\]\.train_objects\[0\]: 'green_cube' is the reference object",
    ),
    "duplicate name": (
        lambda doc: doc.pop("conditions") and _set(("catalog", 3, "name"), "red_capsule")(doc),
        r"catalog\[3\]\.name: 'red_capsule' is already the name of catalog\[2\]",
    ),
    "unknown colour": (
        _set(("catalog", 3, "color"), "magenta"),
        r"catalog\[3\]\.color: expected RGBA as 4 numbers in \[0, 1\] or one of red",
    ),
    "colour out of range": (_set(("catalog", 3, "color"), [1.2, 0, 0, 1]), r"catalog\[3\]\.color: expected RGBA"),
    "unquoted version": (_set(("version",), 1.0), r"version: expected a version string such as v1.0"),
    "misspelt field": (
        _set(("catalog", 3, "colour"), "red"),
        r"catalog\[3\]: Additional properties .*'colour' was unexpected",
    ),
    "mesh on a primitive": (
        _set(("catalog", 3, "mesh"), "torus.obj"),
        r"catalog\[3\]\.mesh: mesh is only for shape: mesh",
    ),
    "too many objects per scene": (
        _set(("objects_per_scene",), 9),
        r"objects_per_scene: objects_per_scene=9 must be between 2 and the catalog size 5",
    ),
    "small image": (_set(("image_size",), 32), r"image_size: expected a whole number of pixels >= 64"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_files_name_the_path_of_the_problem(tmp_path, case):
    change, message = BAD[case]
    doc = copy.deepcopy(example_doc())
    change(doc)
    path = write_copy(tmp_path, doc)
    with pytest.raises(DatasetFileError, match=message) as err:
        load_dataset_file(path)
    assert str(path) in str(err.value) and len(err.value.problems) == 1, err.value.problems


def test_shape_aliases_and_missing_files(tmp_path):
    doc = example_doc()
    doc["catalog"].append({"name": "pink_dome", "shape": "half-sphere", "size": [0.025], "color": "pink"})
    entry = load_dataset_file(write_copy(tmp_path, doc))
    dome = entry.recipe.scene.catalog.objects[5]
    assert (dome.shape, dome.shape_class, dome.color_name) == ("half_sphere", "round", "pink")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        resolve_dataset(tmp_path / "nope.yaml")
    (tmp_path / "broken.yaml").write_text("name: [unclosed\n")
    with pytest.raises(DatasetFileError, match="not valid YAML"):
        load_dataset_file(tmp_path / "broken.yaml")


def test_resolve_registers_a_file_once_and_refuses_a_clash(tmp_path):
    a = write_copy(tmp_path / "a", tiny_doc("resolve"))
    entry = resolve_dataset(str(a))
    assert get_dataset_entry("test/resolve", "v1.0") == entry and "test/resolve@v1.0" in advae_hub.list_datasets()
    assert resolve_dataset(str(a)) == entry  # the same recipe again: fine
    assert resolve_dataset("test/resolve") == entry  # and by name
    b = write_copy(tmp_path / "a", tiny_doc("resolve", seed=99), name="other.yaml")  # another file, same mesh
    with pytest.raises(
        ValueError, match=r"test/resolve@v1.0 is already registered .*with another recipe \(changed: seed: 17 -> 99"
    ):
        resolve_dataset(str(b))
    with pytest.raises(ValueError, match="not version 'v2.0'"):
        resolve_dataset(str(a), version="v2.0")
    builtin = write_copy(tmp_path / "c", {**tiny_doc("x"), "name": "advae-hub/tabletop-relations-mini"})
    with pytest.raises(ValueError, match="already registered \\(by code\\)"):
        resolve_dataset(str(builtin))


def _edit(path: Path, change) -> None:
    doc = yaml.safe_load(path.read_text())
    change(doc)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


@pytest.mark.slow  # renders a dataset file three times
def test_first_render_writes_the_lock_later_ones_verify_and_edits_are_named(tmp_path):
    path = write_copy(tmp_path, tiny_doc("pinned"))
    lock = lock_path(path)
    assert lock.name == "dataset.yaml.lock.json" and not lock.exists()
    root = render_dataset(path, progress=False)
    assert root == default_root("test/pinned", "v1.0")
    pin = json.loads(lock.read_text())
    manifest = json.loads((root / "meta/advae_hub.json").read_text())
    assert pin["checksum"] == manifest["checksum"] and pin["advae_hub_version"]
    assert (pin["name"], pin["version"]) == ("test/pinned", "v1.0")
    assert manifest["recipe"]["conditions"][0]["test_objects"] == ["orange_torus", "blue_cone"]  # they travel along

    ds = advae_hub.load_dataset(str(path), source="local")  # verifies against the lock
    assert len(ds) == 6 and ds.entry.checksum == pin["checksum"] and ds.entry.pinned_in == str(lock)
    assert ds.geometry()["objects.box"].shape == (6, 5, 4)
    assert render_dataset(path, progress=False) == root and json.loads(lock.read_text()) == pin  # verified, unchanged

    lock.write_text(json.dumps({**pin, "checksum": "0" * 64}))  # a pin the render does not match
    with pytest.raises(DatasetIntegrityError, match=r"differs from the pin in .*dataset.yaml.lock.json"):
        advae_hub.load_dataset(path)
    lock.write_text(json.dumps(pin))

    _edit(path, _set(("catalog", 3, "size"), [0.02, 0.03]))
    for attempt in (lambda: advae_hub.load_dataset(path), lambda: render_dataset(path, progress=False)):
        with pytest.raises(
            DatasetFileChanged, match=r"catalog\[3\]\.size \(blue_cone\): \[0.02, 0.025\] -> \[0.02, 0.03\]"
        ) as err:
            attempt()
        assert f"delete {lock}" in str(err.value) and "bump `version:`" in str(err.value)
        assert err.value.changes == ["catalog[3].size (blue_cone): [0.02, 0.025] -> [0.02, 0.03]"]

    lock.unlink()  # accept the change under the same version: the old render is now stale and says so
    with pytest.raises(DatasetIntegrityError, match=r"another recipe .*scene\.catalog\.objects\[3\]\.size"):
        advae_hub.load_dataset(path)
    shutil.rmtree(root)
    advae_hub.load_dataset(path)  # renders the new recipe and pins it
    assert json.loads(lock.read_text())["checksum"] != pin["checksum"]


def test_a_changed_mesh_file_breaks_the_pin(tmp_path):
    path = write_copy(tmp_path, tiny_doc("mesh-pin", n_scenes=3))
    render_dataset(path, progress=False)
    mesh = path.parent / "torus.obj"
    mesh.write_text(mesh.read_text().replace("v 1.400000 0.000000 0.000000", "v 1.500000 0.000000 0.000000"))
    with pytest.raises(DatasetFileChanged, match=r"catalog\[1\]\.mesh \(file contents\) \(orange_torus\)"):
        load_dataset_file(path)


def test_pin_in_file_appends_the_checksum_and_keeps_the_content(tmp_path):
    path = write_copy(tmp_path, tiny_doc("in-file", pin="in_file", n_scenes=3))
    before = path.read_text()
    render_dataset(path, progress=False)
    after = path.read_text()
    assert after.startswith(before.rstrip("\n")) and not lock_path(path).exists()
    doc = yaml.safe_load(after)
    manifest = json.loads((default_root("test/in-file", "v1.0") / "meta/advae_hub.json").read_text())
    assert doc["checksum"] == manifest["checksum"] and len(doc["pinned_recipe"]) == 64
    entry = load_dataset_file(path)
    assert entry.checksum == doc["checksum"] and entry.pinned_in == str(path)
    advae_hub.load_dataset(path, source="local")
    render_dataset(path, progress=False)
    assert path.read_text() == after  # verified, not rewritten

    _edit(path, _set(("image_size",), 96))
    with pytest.raises(DatasetFileChanged, match=r"image_size: 128 -> 96") as err:
        advae_hub.load_dataset(path)
    assert "delete the checksum: and pinned_recipe: lines" in str(err.value)


def test_sharded_render_of_a_file_pins_on_merge(tmp_path):
    from advae_hub.data.writer import merge_dataset

    path = write_copy(tmp_path, tiny_doc("sharded", n_scenes=2, chunk_size=1))
    assert render_dataset(path, shard=(0, 2), progress=False) is None
    assert render_dataset(path, shard=(1, 2), progress=False) is None
    assert not lock_path(path).exists()  # nothing is pinned before the merge verifies the whole dataset
    root = merge_dataset(path)
    pin = json.loads(lock_path(path).read_text())
    assert pin["checksum"] == json.loads((root / "meta/advae_hub.json").read_text())["checksum"]
    with pytest.raises(DatasetIntegrityError, match=r"sharded@v1.0 is not at .*advae-hub render .*dataset.yaml"):
        advae_hub.load_dataset(path, root=tmp_path / "elsewhere", source="local")

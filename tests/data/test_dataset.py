import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import advae_hub
from advae_hub.data import schema
from advae_hub.data.registry import DatasetEntry
from advae_hub.data.writer import DatasetIntegrityError, is_complete, read_geometry, render_dataset

from ..helpers import MINI, tiny_recipe

REPO = Path(__file__).resolve().parents[2]


def test_name_and_version_round_trip_offline(mini):
    assert os.environ["HF_HUB_OFFLINE"] == "1"
    again = advae_hub.load_dataset(MINI, version="v1.0", source="local")
    assert again.root == mini.root and again.version == "v1.0"
    assert again.manifest["checksum"] == advae_hub.get_dataset_entry(MINI).checksum  # the pinned geometry
    assert f"{MINI}@v1.0" in advae_hub.list_datasets()
    g = again.geometry()
    assert g["objects.box"].shape == (240, 5, 4)
    np.testing.assert_array_equal(g["scene.index"].reshape(-1), np.arange(240))


def test_readable_by_plain_lerobot_dataset(mini):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(MINI, root=mini.root)
    assert ds.meta.info.codebase_version == "v3.0"
    assert ds.num_frames == 240
    item = ds[7]
    assert item["observation.image"].shape == (3, 256, 256)
    assert item["observation.image"].min() >= 0 and item["observation.image"].max() <= 1
    assert item["objects.box"].shape == (20,)
    assert int(item["scene.index"]) == 7


@pytest.mark.slow
def test_pair_view_items(mini):
    pairs = mini.pairs(scenes=np.arange(10), progress=False)
    assert len(pairs) == 40
    o_i, o_j, p_ij, labels = pairs[6]
    for t in (o_i, o_j, p_ij):
        assert t.shape == (3, 64, 64) and t.dtype == torch.float32
        assert t.min() >= 0 and t.max() <= 1 and t.std() > 0.01
    g = mini.geometry()
    s, k = divmod(6, 4)
    assert labels["scene"] == s and labels["object_index"] == k + 1
    assert labels["catalog_id"] == g["objects.catalog_id"][s, k + 1]
    assert labels["relation"] == g["objects.relation"][s, k + 1]
    # exactly one pair per scene is the target of each relation
    is_t = pairs.labels["is_target"].reshape(10, 4, 4)
    assert (is_t.sum(1) == 1).all()
    # the reference crop is green-dominant, the same image in every pair of a scene
    assert o_i[1].mean() > o_i[0].mean() and torch.equal(pairs[4][0], pairs[5][0])
    loader = torch.utils.data.DataLoader(pairs, batch_size=8)
    batch = next(iter(loader))
    assert batch[2].shape == (8, 3, 64, 64) and batch[3]["is_target"].shape == (8, 4)


@pytest.mark.slow
def test_shards_are_independent_processes_and_merge_separately(tmp_path, renderer):
    from advae_hub.data.writer import merge_dataset

    recipe = tiny_recipe()
    single = render_dataset(recipe, root=tmp_path / "single", renderer=renderer, progress=False)
    root = tmp_path / "sharded"
    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "from tests.helpers import tiny_recipe\n"
        "from advae_hub.data.writer import render_dataset\n"
        "assert render_dataset(tiny_recipe(), root=%r, shard=(int(sys.argv[1]), 2), progress=False) is None\n"
    ) % (str(REPO), str(root))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen([sys.executable, "-c", code, str(i)], env=env, stderr=subprocess.PIPE) for i in (0, 1)]
    for p in procs:
        assert p.wait(timeout=300) == 0, p.stderr.read().decode()[-2000:]
    assert not is_complete(root)
    shard_dirs = sorted(p.name for p in (root.parent / "sharded.build" / "shards").iterdir())
    assert shard_dirs == ["shard-000-of-002", "shard-001-of-002"]  # each shard wrote only its own folder
    sharded = merge_dataset(recipe, root=root)  # a separate step, in this process
    assert is_complete(sharded)
    a, b = read_geometry(single), read_geometry(sharded)
    assert schema.geometry_checksum(a) == schema.geometry_checksum(b)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    da, db = LeRobotDataset(recipe.name, root=single), LeRobotDataset(recipe.name, root=sharded)
    assert da.num_frames == db.num_frames == 12
    for k in (0, 5, 11):
        assert torch.equal(da[k]["observation.image"], db[k]["observation.image"])


def test_merge_names_the_unfinished_shards(tmp_path, renderer):
    from advae_hub.data.writer import merge_dataset

    recipe = tiny_recipe()
    assert render_dataset(recipe, root=tmp_path / "half", shard=(1, 3), renderer=renderer, progress=False) is None
    with pytest.raises(DatasetIntegrityError, match=r"chunks \[0, 2\] are not rendered yet .*c % N"):
        merge_dataset(recipe, root=tmp_path / "half")
    assert not (tmp_path / "half").exists()


@pytest.mark.slow
def test_resume_after_kill_9(tmp_path, renderer):
    root = tmp_path / "killed"
    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "from tests.helpers import tiny_recipe\n"
        "from advae_hub.data.writer import render_dataset\n"
        "render_dataset(tiny_recipe(n_scenes=40, chunk_size=4), root=%r, progress=False)\n"
    ) % (str(REPO), str(root))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    chunks = root.with_name("killed.build") / "shards" / "shard-000-of-001"
    deadline = time.time() + 240
    while time.time() < deadline:
        done = [p for p in chunks.glob("chunk-*") if ".tmp" not in p.name] if chunks.exists() else []
        if len(done) >= 2:
            break
        assert proc.poll() is None, "the render finished or died before it could be killed"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not is_complete(root)
    with pytest.raises(DatasetIntegrityError, match="partial render"):
        advae_hub.TabletopRelations(root, DatasetEntry(tiny_recipe(n_scenes=40, chunk_size=4), None))
    kept = {p.name for p in chunks.glob("chunk-*") if ".tmp" not in p.name}
    assert len(kept) >= 2
    resumed = render_dataset(tiny_recipe(n_scenes=40, chunk_size=4), root=root, renderer=renderer, progress=False)
    g = read_geometry(resumed)
    np.testing.assert_array_equal(np.sort(g["scene.index"].reshape(-1)), np.arange(40))  # none lost or doubled
    fresh = render_dataset(
        tiny_recipe(n_scenes=40, chunk_size=4), root=tmp_path / "fresh", renderer=renderer, progress=False
    )
    assert schema.geometry_checksum(g) == schema.geometry_checksum(read_geometry(fresh))
    assert not root.with_name("killed.build").exists()


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_mismatches_are_named(tmp_path, mini):
    entry = advae_hub.get_dataset_entry(MINI)
    with pytest.raises(DatasetIntegrityError, match="version 'v1.0', not 'v9'"):
        import dataclasses

        other = DatasetEntry(dataclasses.replace(entry.recipe, version="v9"), None)
        advae_hub.TabletopRelations(mini.root, other)
    bad = _copy(mini.root, tmp_path / "schema")
    m = json.loads((bad / "meta/advae_hub.json").read_text())
    m["schema_version"] = 0
    (bad / "meta/advae_hub.json").write_text(json.dumps(m))
    with pytest.raises(DatasetIntegrityError, match="schema 0"):
        advae_hub.TabletopRelations(bad, entry)
    tampered = _copy(mini.root, tmp_path / "tampered")
    m = json.loads((tampered / "meta/advae_hub.json").read_text())
    m["checksum"] = "0" * 64
    (tampered / "meta/advae_hub.json").write_text(json.dumps(m))
    with pytest.raises(DatasetIntegrityError, match="modified"):
        advae_hub.TabletopRelations(tampered, entry)
    feats = _copy(mini.root, tmp_path / "features")
    info = json.loads((feats / "meta/info.json").read_text())
    info["features"]["objects.box"]["shape"] = [10]
    (feats / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetIntegrityError, match=r"\['objects.box'\]"):
        advae_hub.TabletopRelations(feats, entry)


def test_unknown_names_and_versions():
    with pytest.raises(KeyError, match="registered"):
        advae_hub.load_dataset("advae-hub/nope")
    with pytest.raises(KeyError, match="available versions"):
        advae_hub.load_dataset(MINI, version="v0.1")


def test_offline_local_only_says_how_to_render(tmp_path):
    with pytest.raises(DatasetIntegrityError, match="advae-hub render"):
        advae_hub.load_dataset(MINI, root=tmp_path / "empty", source="local")


def test_foreign_directory_is_not_overwritten(tmp_path, renderer):
    root = tmp_path / "foreign"
    root.mkdir()
    (root / "precious.txt").write_text("keep me")
    with pytest.raises(DatasetIntegrityError, match="not a finished advae_hub dataset"):
        render_dataset(tiny_recipe(), root=root, renderer=renderer, progress=False)
    assert (root / "precious.txt").read_text() == "keep me"


@pytest.mark.slow
def test_cli_render_and_datasets(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "advae_hub.cli", "datasets"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0 and "advae-hub/tabletop-relations@v1.0" in out.stdout and "2000 scenes" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "advae_hub.cli", "render", MINI, "--shard", "3/2"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "0 <= I < N" in bad.stderr


@pytest.mark.slow
def test_crops_are_decoded_once_and_shared(mini, _isolated_cache):
    from advae_hub.data import crop_cache

    a = mini.crops(progress=False)
    key = crop_cache.cache_key(
        mini.manifest["checksum"], mini.pairs(progress=False).crop, crop_cache.image_fingerprint(mini.root)
    )
    folder = _isolated_cache / "crops" / key
    assert sorted(p.name for p in folder.iterdir()) == ["objects.npy", "pairs.npy", "scenes.npy"]
    assert mini.crops(progress=False)[1] is a[1]  # the same tensor: one copy per process
    crop_cache.clear_memory()
    b = mini.crops(progress=False)  # from disk
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    sub = mini.crops(scenes=[5, 2], progress=False)
    assert torch.equal(sub[1], a[1][[5, 2]]) and list(sub[2]) == [5, 2]
    from advae_hub.data.crops import CropConfig

    other = mini.crops(CropConfig(margin_px=6.0), scenes=[0], progress=False)  # other settings, other entry
    assert not torch.equal(other[0], a[0][[0]])


def _many_objects_recipe(n_objects: int, max_attempts: int = 20):
    import dataclasses

    from advae_hub.sim.catalog import Catalog, ObjectSpec, paper_catalog

    paper = paper_catalog()
    small = tuple(ObjectSpec(f"cube_{k}", "box", (0.008,) * 3, (0.9, 0.1, 0.1, 1.0), "boxy", "red") for k in range(12))
    cat = Catalog("many", (paper.objects[paper.reference_index], *small))
    base = tiny_recipe()
    scene = dataclasses.replace(
        base.scene, catalog=cat, objects_per_scene=n_objects, min_angle_sep_deg=30.0, max_attempts=max_attempts
    )
    return dataclasses.replace(base, scene=scene)


def test_impossible_layouts_fail_before_anything_is_written(tmp_path, monkeypatch):
    from advae_hub.data import writer

    def no_renderer(*a, **k):
        raise AssertionError("the renderer was started")

    monkeypatch.setattr(writer, "SceneRenderer", no_renderer)
    root = tmp_path / "cache" / "ds"
    # the reference + 12 at 30 degrees: provably impossible for random angles, refused by validate()
    with pytest.raises(ValueError, match=r"12 objects around the reference .*objects_per_scene to 12 or less"):
        render_dataset(_many_objects_recipe(13), root=root, progress=False)
    # the reference + 11 at 30 degrees passes validate() but no layout is ever drawn: found by sampling first
    with pytest.raises(
        ValueError,
        match=r"advae-hub/test-tiny@v1.0: scene 0 has no valid layout in 20 attempts with "
        r"12 objects .*min_angle_sep_deg=30.0.*nothing was rendered or written.*"
        r"lower objects_per_scene or min_angle_sep_deg",
    ):
        render_dataset(_many_objects_recipe(12), root=root, progress=False)
    assert not root.exists() and not root.with_name("ds.build").exists()
    assert list(tmp_path.iterdir()) == []  # not even the parent folder


def test_old_lerobot_format_says_to_re_render_not_convert(tmp_path, mini):
    old = _copy(mini.root, tmp_path / "old")
    info = json.loads((old / "meta/info.json").read_text())
    info["codebase_version"] = "v2.1"
    (old / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(
        DatasetIntegrityError,
        match=rf"{old} is a LeRobot v2.1 dataset, but the installed lerobot .* reads "
        rf"v3.0 datasets: delete {old} and run `advae-hub render {MINI} "
        rf"--version v1.0 --root {old}`",
    ):
        advae_hub.load_dataset(MINI, root=old, source="local")


def test_missing_files_are_named_with_the_fix_before_lerobot_reads(tmp_path, mini):
    fix = rf"delete {{root}} and run `advae-hub render {MINI} --version v1.0 --root {{root}}`"
    gone_meta = _copy(mini.root, tmp_path / "no_meta")
    (gone_meta / "meta/episodes/chunk-000/file-000.parquet").unlink()
    with pytest.raises(
        DatasetIntegrityError,
        match=r"meta/episodes/chunk-000/file-000.parquet is missing: info.json counts "
        r"6 episodes, .* holds 0 .*" + fix.format(root=gone_meta),
    ):
        advae_hub.load_dataset(MINI, root=gone_meta, source="local")
    gone_data = _copy(mini.root, tmp_path / "no_data")
    (gone_data / "data/chunk-000/file-000.parquet").unlink()
    with pytest.raises(
        DatasetIntegrityError,
        match=r"data/chunk-000/file-000.parquet is missing \(it holds episodes "
        r"\[0, 1, 2, 3, 4\] ...\); " + fix.format(root=gone_data),
    ):
        advae_hub.load_dataset(MINI, root=gone_data, source="local")


def test_the_fix_leaves_out_root_for_the_default_folder(tmp_path, mini, monkeypatch):
    monkeypatch.setenv("ADVAE_HUB_CACHE", str(tmp_path))
    from advae_hub.data.writer import default_root

    root = _copy(mini.root, default_root(MINI, "v1.0"))
    (root / "data/chunk-000/file-000.parquet").unlink()
    with pytest.raises(DatasetIntegrityError, match=rf"and run `advae-hub render {MINI} --version v1.0`$"):
        advae_hub.load_dataset(MINI, source="local")

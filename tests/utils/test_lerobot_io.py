"""The faster LeRobot helpers that dataset writes use give LeRobot's own results and are in effect in a block only;
a merged dataset's stats file is the same from one process to the next."""

import json

import datasets
import numpy as np
from PIL import Image

from advae_hub.utils import lerobot_io
from advae_hub.utils.lerobot_io import (
    embed_images_batched,
    fast_lerobot_writes,
    load_episodes_columns,
    stats_in_feature_order,
)


def _table(ds: datasets.Dataset):
    return ds.with_format("arrow")[:]


def test_batched_embedding_embeds_the_same_bytes_in_the_same_rows(tmp_path, monkeypatch):
    from lerobot.datasets import io_utils

    monkeypatch.setattr(lerobot_io, "EMBED_BATCH_ROWS", 3)  # 7 rows: three batches, the last one short
    rng = np.random.default_rng(0)
    paths = []
    for k in range(7):
        p = tmp_path / f"frame-{k}.png"
        Image.fromarray(rng.integers(0, 256, (16, 16, 3), dtype=np.uint8)).save(p)
        paths.append(str(p))
    features = datasets.Features(
        {
            "observation.image": datasets.Image(),
            "index": datasets.Value("int64"),
            "box": datasets.List(datasets.Value("float32"), length=4),
        }
    )
    ds = datasets.Dataset.from_dict(
        {"observation.image": paths, "index": list(range(7)), "box": rng.random((7, 4)).tolist()}, features=features
    )
    theirs, ours = _table(io_utils.embed_images(ds)), _table(embed_images_batched(ds))
    assert ours.equals(theirs)
    assert (
        ours.column("observation.image")[3].as_py()["bytes"] == (tmp_path / "frame-3.png").read_bytes()
    )  # embedded, not a path


def test_episode_columns_read_as_lerobot_reads_them(mini):
    from lerobot.datasets import io_utils

    theirs, ours = io_utils.load_episodes(mini.root), load_episodes_columns(mini.root)
    assert ours.column_names == theirs.column_names and not any(c.startswith("stats/") for c in ours.column_names)
    assert ours.features == theirs.features
    assert _table(ours).equals(_table(theirs))


def test_the_fast_helpers_are_in_effect_inside_the_block_only():
    from lerobot.datasets import dataset_metadata, dataset_writer, io_utils

    before = (
        io_utils.embed_images,
        dataset_writer.embed_images,
        io_utils.load_episodes,
        dataset_metadata.load_episodes,
    )
    with fast_lerobot_writes():
        assert dataset_writer.embed_images is io_utils.embed_images is embed_images_batched  # save_episode's
        assert dataset_metadata.load_episodes is load_episodes_columns  # every chunk's metadata in a merge
    assert (
        io_utils.embed_images,
        dataset_writer.embed_images,
        io_utils.load_episodes,
        dataset_metadata.load_episodes,
    ) == before


def test_a_merged_dataset_lists_its_stats_in_the_features_order(mini):
    # LeRobot gathers them in a set: without the rewrite the order follows this process's string hashing
    info = json.loads((mini.root / "meta" / "info.json").read_text())
    stats = json.loads((mini.root / "meta" / "stats.json").read_text())
    assert len(stats) > 10 and list(stats) == [k for k in info["features"] if k in stats]


def test_the_stats_rewrite_keeps_every_value(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"features": {"b": {}, "a": {}, "c": {}}}))
    stats = {"c": {"mean": [0.5]}, "extra": {"max": [2]}, "a": {"min": [1.0, 2.0]}, "b": {"std": [0.1]}}
    (tmp_path / "meta" / "stats.json").write_text(json.dumps(stats))
    stats_in_feature_order(tmp_path)
    again = json.loads((tmp_path / "meta" / "stats.json").read_text())
    assert list(again) == ["b", "a", "c", "extra"] and again == stats

"""LeRobot's dataset writes, with less per-row Python overhead and the same data.

Two of LeRobot's helpers spend most of what writing a chunk and merging chunks cost in Python, rebuilding
``datasets`` ``Features`` for this project's columns of nested shapes again and again:

- ``io_utils.embed_images`` maps ``embed_table_storage`` over a dataset one row at a time, and every call
  rebuilds the table's ``Features`` from its Arrow schema. ``embed_table_storage`` works on whole tables, so
  mapping it over batches of rows embeds the same bytes in the same rows.
- ``io_utils.load_episodes`` (every ``LeRobotDatasetMetadata``, so every chunk that ``aggregate_datasets``
  reads) converts the episodes parquet, with its hundreds of ``stats/`` columns, into an Arrow cache through
  ``datasets``' parquet builder, then drops the ``stats/`` columns. Reading only the other columns with pyarrow
  gives the same table.

``fast_lerobot_writes`` swaps both in for a block. The datasets written inside it hold the same rows, bit for
bit, and the same metadata files; the data files' schema metadata differs only in ``datasets``' fingerprint of
the transform (``tests/utils/test_lerobot_io.py`` checks both helpers against LeRobot's own).
``stats_in_feature_order`` makes a merged dataset's ``meta/stats.json`` the same file from one process to the next.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

from .progress import patch_attribute

# The LeRobot modules that call each helper by a name of their own (``from .io_utils import ...``).
_CALLERS = {
    "embed_images": ("lerobot.datasets.io_utils", "lerobot.datasets.dataset_writer"),
    "load_episodes": ("lerobot.datasets.io_utils", "lerobot.datasets.dataset_metadata"),
}
EMBED_BATCH_ROWS = 1000


def embed_images_batched(dataset):
    """``lerobot.datasets.io_utils.embed_images``, mapping ``embed_table_storage`` over batches of rows."""
    from datasets.table import embed_table_storage

    fmt = dataset.format
    dataset = dataset.with_format("arrow")
    dataset = dataset.map(embed_table_storage, batched=True, batch_size=EMBED_BATCH_ROWS)
    return dataset.with_format(**fmt)


def load_episodes_columns(local_dir: Path):
    """``lerobot.datasets.io_utils.load_episodes``: the episodes table without its ``stats/`` columns, read with
    pyarrow into memory (one row per episode) instead of through an Arrow cache of every column."""
    import datasets
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import EPISODES_DIR

    paths = sorted((Path(local_dir) / EPISODES_DIR).glob("*/*.parquet"))
    if not paths:
        raise FileNotFoundError(
            f"Provided directory does not contain any parquet file: {Path(local_dir) / EPISODES_DIR}"
        )
    columns = [c for c in pq.read_schema(paths[0]).names if not c.startswith("stats/")]
    table = pa.concat_tables([pq.read_table(p, columns=columns) for p in paths])
    return datasets.Dataset(table)


_FAST = {"embed_images": embed_images_batched, "load_episodes": load_episodes_columns}


@contextmanager
def fast_lerobot_writes() -> Iterator[None]:
    """Inside the block, LeRobot's dataset writes (``save_episode``, ``aggregate_datasets``) use
    ``embed_images_batched`` and ``load_episodes_columns``; outside it, LeRobot is as it was. Imports LeRobot's
    dataset modules."""
    with ExitStack() as stack:
        for helper, modules in _CALLERS.items():
            for name in modules:
                module = importlib.import_module(name)
                if hasattr(module, helper):
                    patch_attribute(stack, module, helper, _FAST[helper])
        yield


def stats_in_feature_order(root: Path) -> None:
    """Rewrite ``root/meta/stats.json`` with its features in ``meta/info.json``'s order. LeRobot's
    ``aggregate_stats`` collects the features in a set, so a merged dataset lists them in an order that changes
    from process to process (Python's per-process string hashing): the same render gave files that differ.
    The values are left as they are, and the file is written by LeRobot's own ``write_json``."""
    import json

    from lerobot.datasets.io_utils import INFO_PATH, STATS_PATH
    from lerobot.utils.io_utils import write_json

    path = Path(root) / STATS_PATH
    if not path.exists():
        return
    stats = json.loads(path.read_text())
    order = list(json.loads((Path(root) / INFO_PATH).read_text())["features"])
    ordered = {k: stats[k] for k in order if k in stats} | {k: stats[k] for k in sorted(stats) if k not in order}
    write_json(ordered, path)

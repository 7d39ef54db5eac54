"""Render a registered recipe into a LeRobot v3.0 dataset: chunked, shardable, resumable, atomic.

The build machinery (``D.build/`` with finished and in-progress chunks, merged and renamed into
``D = <cache>/datasets/<name>/<version>`` only once verified) is ``advae_hub.utils.chunked``: a kill -9 loses at
most the chunk in progress and a rerun skips finished chunks. ``shard=(i, n)`` renders chunks ``c`` with
``c % n == i``, so n processes (or machines sharing the folder) split the work; whichever finishes the last
chunk merges with LeRobot's own ``aggregate_datasets``. Single-process rendering takes the same path, so a
sharded render equals a single-process one.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import AdvaeHubError, ConfigError
from ..paths import datasets_dir
from ..sim.catalog import counterfactual_colors
from ..sim.layout import Layout, check_layouts, compute_relations, sample_layout, scene_rng
from ..sim.renderer import RenderedScene, SceneRenderer
from ..utils.chunked import ChunkedBuild
from ..utils.lerobot_io import fast_lerobot_writes
from ..utils.progress import progress_bar, quiet_libraries
from . import schema
from .registry import SCHEMA_VERSION, DatasetRecipe, get_dataset_entry

log = logging.getLogger(__name__)
MANIFEST = "meta/advae_hub.json"


class DatasetIntegrityError(AdvaeHubError, RuntimeError):
    """A dataset on disk does not match what the registry says it should be."""


def default_root(name: str, version: str) -> Path:
    return datasets_dir() / name / version


def is_complete(root: Path) -> bool:
    return (Path(root) / MANIFEST).is_file()


@dataclass
class Scene:
    """One generated arrangement: its layout, rendering and ground truth, ready to store."""

    index: int
    attempt: int
    layout: Layout
    rendered: RenderedScene

    def frame(self, recipe: DatasetRecipe) -> dict:
        rel = compute_relations(recipe.scene, self.layout)
        lay, r = self.layout, self.rendered
        f32 = lambda a: np.asarray(a, dtype=np.float32).reshape(-1)  # noqa: E731
        i64 = lambda a: np.asarray(a, dtype=np.int64).reshape(-1)  # noqa: E731
        return {
            schema.IMAGE_KEY: r.image,
            "objects.catalog_id": i64(lay.object_ids),
            "objects.box": f32(r.boxes),
            "objects.visible_px": i64(r.visible_px),
            "objects.position": f32(lay.positions),
            "objects.quaternion": f32(lay.quaternions()),
            "objects.world_angle_deg": f32(lay.world_angle_deg),
            "objects.world_distance": f32(lay.world_distance),
            "objects.pixel_center": f32(rel.image_center),
            "objects.pixel_angle_deg": f32(rel.image_angle_deg),
            "objects.pixel_distance": f32(rel.image_distance_px),
            "objects.relation": i64(rel.relation),
            "objects.axis": i64(rel.axis),
            "scene.index": i64([self.index]),
            "scene.seed": i64([recipe.seed]),
            "scene.attempt": i64([self.attempt]),
            "relation.target": i64(rel.target),
            "task": schema.TASK,
        }


MIN_VISIBLE_PX = 40


def scene_colors(recipe: DatasetRecipe, index: int):
    """The colours scene ``index`` is rendered in: None (the catalog's), or for a counterfactual recipe the
    reference's own colour and ``counterfactual_colors`` for the others."""
    scene = recipe.scene
    if scene.recolor_seed is None:
        return None
    ref = scene.catalog.objects[scene.catalog.reference_index].color
    return (ref, *counterfactual_colors(scene.recolor_seed, index, scene.n_objects - 1))


def generate_scene(recipe: DatasetRecipe, index: int, renderer: SceneRenderer, first: Layout | None = None) -> Scene:
    """Scene ``index`` of a recipe. A layout in which some object is (nearly) hidden behind another is
    redrawn from the next attempt's stream, so the result stays a pure function of (recipe, index).
    ``first``: the layout of attempt 0 when already sampled (``check_layouts``). A counterfactual recipe
    (``SceneConfig.recolor_seed``) renders the same layout in its scene's other colours: the masks, and so the
    attempt kept, are those of the recipe without it."""
    colors = scene_colors(recipe, index)
    for attempt in range(100):
        if attempt == 0 and first is not None:
            layout = first
        else:
            layout = sample_layout(recipe.scene, scene_rng(recipe.seed, index, attempt))
        rendered = renderer.render(layout, colors)
        if rendered.visible_px.min() >= MIN_VISIBLE_PX:
            return Scene(index, attempt, layout, rendered)
    raise RuntimeError(f"scene {index}: every attempt left an object hidden; spread the objects further apart")


def _write_chunk(
    recipe: DatasetRecipe, chunk: int, out: Path, renderer: SceneRenderer, bar, layouts: dict[int, Layout] | None = None
) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = schema.features(recipe.scene.n_objects, recipe.scene.image_size)
    ds = LeRobotDataset.create(recipe.name, recipe.fps, feats, root=out, use_videos=False)
    for index in recipe.chunk_range(chunk):
        ds.add_frame(generate_scene(recipe, index, renderer, (layouts or {}).get(index)).frame(recipe))
        bar.update(1)
    # One episode per chunk: LeRobot's save_episode costs ~0.1 s, 8x a scene's rendering, so one episode per
    # arrangement would dominate. Frames are independent arrangements; `scene.index` identifies each.
    with fast_lerobot_writes():
        ds.save_episode()
    ds.finalize()


def read_geometry(root: Path) -> dict[str, np.ndarray]:
    """The geometry columns of a stored dataset, straight from its parquet files (no image decoding)."""
    import pyarrow.parquet as pq

    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetIntegrityError(f"{root} has no data files under data/; it is not a LeRobot v3.0 dataset")
    tables = [pq.read_table(f, columns=schema.GEOMETRY_KEYS) for f in files]
    cols = {}
    for key in schema.GEOMETRY_KEYS:
        cols[key] = np.concatenate([np.asarray(t.column(key).to_pylist()) for t in tables])
    return cols


def _finish(recipe: DatasetRecipe, merged: Path, expected: str | None, pinned_in: str = "") -> None:
    """Verify a merged dataset's geometry against the pinned checksum and write its manifest and card."""
    checksum = schema.geometry_checksum(read_geometry(merged))
    if expected is not None and checksum != expected:
        where = pinned_in or "the registry"
        fix = (
            f"If the new geometry is intended, delete the pin in {pinned_in} to re-pin it, or bump the file's version."
            if pinned_in
            else "Report it, or render under a new version."
        )
        raise DatasetIntegrityError(
            f"rendered {recipe.name}@{recipe.version} has geometry checksum {checksum}, but {where} pins "
            f"{expected}. The renderer or a dependency changed the geometry (kept for inspection at {merged}). {fix}"
        )
    manifest = {
        "name": recipe.name,
        "version": recipe.version,
        "schema_version": SCHEMA_VERSION,
        "checksum": checksum,
        "n_scenes": recipe.n_scenes,
        "recipe": recipe.to_dict(),
        "created_unix": int(time.time()),
    }
    (merged / MANIFEST).write_text(json.dumps(manifest, indent=2))
    from .card import dataset_card
    from .registry import DatasetEntry

    (merged / "README.md").write_text(dataset_card(DatasetEntry(recipe, checksum)))


def _build_for(name, version, root):
    if isinstance(name, DatasetRecipe):
        recipe, expected, pinned_in = name, None, ""
    else:
        entry = get_dataset_entry(name, version)
        recipe, expected, pinned_in = entry.recipe, entry.checksum, entry.pinned_in
    recipe.validate()
    final = Path(root) if root is not None else default_root(recipe.name, recipe.version)
    build = ChunkedBuild(
        final,
        json.dumps(recipe.to_dict(), sort_keys=True),
        f"{recipe.name}@{recipe.version}",
        DatasetIntegrityError,
        n_chunks=recipe.n_chunks,
        chunk_bytes=chunk_bytes_estimate(recipe),
    )
    return recipe, (expected, pinned_in), final, build


def chunk_bytes_estimate(recipe: DatasetRecipe) -> int:
    """About how many bytes one finished chunk takes on disk, for the space a full disk's error asks for before
    any chunk is finished (then finished chunks are measured). Rendered tabletops compress to ~1/27 of their
    raw pixels as PNG (a 40-scene chunk at 256x256: 291 kB, ~40 kB of it LeRobot's metadata)."""
    return 40_000 + recipe.chunk_size * recipe.scene.image_size**2 * 3 // 25


def _names_a_file(name) -> bool:
    """A YAML dataset file's path rather than a registered name (``data.dataset_file`` reads it)."""
    return isinstance(name, (str, os.PathLike)) and str(name).lower().endswith((".yaml", ".yml"))


def render_dataset(
    name: str | os.PathLike | DatasetRecipe,
    version: str | None = None,
    root: str | Path | None = None,
    shard: tuple[int, int] = (0, 1),
    progress: bool = True,
    renderer: SceneRenderer | None = None,
    verbose: bool | None = None,
) -> Path | None:
    """Render a registered dataset, a dataset file (a ``.yaml`` path, see ``data.dataset_file``) or a
    ``DatasetRecipe`` into ``root``. A dataset file's first finished render pins its geometry checksum (a lock
    file beside it, or its ``checksum:`` field); later renders verify against the pin.

    Unsharded (``shard=(0, 1)``), renders every chunk, merges and returns the finished dataset's path. Shard
    ``(I, N)`` renders only its chunks (c % N == I) into a folder of its own and returns None: shards are
    independent jobs sharing only the output filesystem; ``merge_dataset`` joins them when all are done.
    Safe to interrupt and rerun at any point. LeRobot's and ``datasets``' own progress bars are hidden under
    ours unless ``verbose`` (default: the ``ADVAE_HUB_VERBOSE`` environment variable).
    """
    if _names_a_file(name):
        from .dataset_file import render_dataset_file

        return render_dataset_file(name, version, root=root, shard=shard, progress=progress, renderer=renderer)
    recipe, _, final, build = _build_for(name, version, root)
    i, n = shard
    if not (n >= 1 and 0 <= i < n):
        raise ConfigError(f"shard must be I/N with 0 <= I < N, got {i}/{n}")
    if is_complete(final):
        return final
    # is_complete again: another process may have renamed its finished copy into place just now
    if final.exists() and any(final.iterdir()) and not is_complete(final):
        raise DatasetIntegrityError(
            f"{final} exists but is not a finished advae_hub dataset (no {MANIFEST}); move it away or pick another root"
        )
    mine = [c for c in range(recipe.n_chunks) if c % n == i]
    todo = [c for c in mine if c not in build.finished()]
    # Every layout first (numpy, ~3 ms a scene): a config whose layouts cannot be drawn fails here, before
    # the build directory is claimed or the renderer started, so it leaves nothing behind.
    layouts = check_layouts(
        recipe.scene,
        recipe.seed,
        [s for c in todo for s in recipe.chunk_range(c)],
        label=f"{recipe.name}@{recipe.version}",
        progress=progress,
    )
    if final.exists() and not any(final.iterdir()):
        try:
            final.rmdir()  # an empty directory left by a failed Hub download
        except OSError:  # another process renamed its finished copy into place meanwhile
            pass
    build.claim()
    if todo:
        renderer = renderer or SceneRenderer(recipe.scene)
        total = sum(len(recipe.chunk_range(c)) for c in todo)
        desc = f"render {recipe.name.split('/')[-1]}@{recipe.version}" + (f" shard {i}/{n}" if n > 1 else "")
        with progress_bar(total=total, desc=desc, unit="scene", disable=not progress) as bar, quiet_libraries(verbose):
            # other processes rendering the same dataset into this root share the chunks (utils.chunked)
            build.write_chunks(
                todo,
                lambda c, tmp: _write_chunk(recipe, c, tmp, renderer, bar, layouts),
                shard=shard,
                skipped=lambda c: bar.update(len(recipe.chunk_range(c))),
            )
    if n > 1:
        log.info("shard %d/%d done; merge with `advae-hub merge %s` once every shard has finished", i, n, recipe.name)
        return None
    # by name, so the merge verifies the registry's checksum (a bare recipe has none)
    return merge_dataset(recipe if isinstance(name, DatasetRecipe) else name, version, root=final, verbose=verbose)


def merge_dataset(
    name: str | os.PathLike | DatasetRecipe,
    version: str | None = None,
    root: str | Path | None = None,
    verbose: bool | None = None,
) -> Path:
    """Join the chunks that every shard rendered into the final dataset (LeRobot's ``aggregate_datasets``),
    verify its geometry checksum, and rename it into place. Fails, naming the missing chunks and the shards
    that own them, if any shard has not finished. A dataset file's merge pins it like its render."""
    if _names_a_file(name):
        from .dataset_file import merge_dataset_file

        return merge_dataset_file(name, version, root=root)
    recipe, (expected, pinned_in), final, build = _build_for(name, version, root)
    if is_complete(final):
        return final
    done = build.finished()
    missing = [c for c in range(recipe.n_chunks) if c not in done]
    if missing and is_complete(final):  # another process merged (and removed the chunks) meanwhile
        return final
    if missing:
        raise DatasetIntegrityError(
            f"cannot merge {recipe.name}@{recipe.version}: chunks {missing[:8]}{' ...' if len(missing) > 8 else ''} "
            f"are not rendered yet (with --shard I/N, chunk c belongs to shard c % N); finish those shards first"
        )
    return build.merge(
        recipe.name, recipe.n_chunks, lambda merged: _finish(recipe, merged, expected, pinned_in), verbose=verbose
    )

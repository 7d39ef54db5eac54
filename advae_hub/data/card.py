"""Dataset cards (HF dataset-card YAML front matter + prose), written as each dataset's README.md.

The committed files under ``dataset_cards/`` are this function's output (a test keeps them in sync).
"""

from __future__ import annotations

from .registry import DatasetEntry
from .schema import GEOMETRY_KEYS, IMAGE_KEY


def front_matter(repo_id: str, n_rows: int, tags: tuple[str, ...]) -> str:
    """The YAML front matter of a LeRobot dataset's card on the Hub: licence, task, tags after ``LeRobot`` and
    ``advae_hub``, the parquet files, the name and the size class of ``n_rows``."""
    tag_lines = "\n".join(f"- {t}" for t in ("LeRobot", "advae_hub", *tags))
    return f"""---
license: apache-2.0
task_categories:
- robotics
tags:
{tag_lines}
configs:
- config_name: default
  data_files: data/*/*.parquet
pretty_name: {repo_id.split("/")[-1]}
size_categories:
- {"1K<n<10K" if n_rows >= 1000 else "n<1K"}
---"""


def dataset_card(entry: DatasetEntry) -> str:
    r = entry.recipe
    sc = r.scene
    n = sc.n_objects
    objects = "\n".join(
        f"| {o.name} | {o.shape} | {', '.join(f'{s * 100:.1f}' for s in o.size)} | {o.color_name} | "
        f"{o.shape_class} | {'yes' if o.reference else ''} |"
        for o in sc.catalog.objects
    )
    features = "\n".join(f"- `{k}`" for k in [IMAGE_KEY, *GEOMETRY_KEYS])
    draw = ""
    if n < len(sc.catalog.objects):
        draw = (
            f"\n\nEach arrangement draws its {n - 1} objects besides the reference at random from the catalog's "
            f"{len(sc.catalog.objects) - 1}, so `objects.catalog_id` differs from scene to scene."
        )
    if sc.catalog.name == "random":
        from ..sim.catalog import EXCLUDED_HUES_DEG, RANDOM_SHAPES

        hues = ", ".join(f"{k} {lo:g}-{hi:g}" for k, (lo, hi) in EXCLUDED_HUES_DEG.items())
        draw += (
            f" Besides the paper's objects, the catalog is a procedural family: shapes {', '.join(RANDOM_SHAPES)} "
            "with random sizes and saturated random colours. Kept out of it, so that "
            "`advae-hub/tabletop-relations-novel` stays unseen: spheres, boxes and cylinders within 25 % of a "
            f"novel object's size in every dimension, hues (degrees) {hues}, and white and greys (saturation "
            ">= 0.6)."
        )
    if sc.recolor_seed is not None:
        draw += (
            "\n\n**A counterfactual render.** Every arrangement is the one of the same index in the recipe without "
            f"`recolor_seed` (the same objects, poses, boxes and masks, so the same geometry checksum), rendered "
            "again with each object but the reference in another colour, drawn per scene from the stream "
            f"(recolor_seed={sc.recolor_seed}, scene index) outside the hues kept out of the randomised family: "
            "pair i of both datasets shows the same relation between objects of other looks. The colour column "
            "above is the catalog's, which this dataset does not show."
        )
    return f"""{front_matter(r.name, r.n_scenes, ("spatial-relations", "sapien"))}

# {r.name} ({r.version})

{r.description}.

Rendered with SAPIEN by [advae_hub](https://github.com/advae-hub/advae_hub) following section 4.1 of
"Learning Adversarial Unsupervised Representations for Scenes from Undirected Interaction Data": a green
reference cube near the table centre, every other object at a random angle (to the world x-axis) and
distance from it, no two within {sc.min_angle_sep_deg:g} degrees of each other as seen from the reference, no
overlaps, all fully in view of a fixed front-and-above camera.

```python
import advae_hub

# from the cache, the Hub, or rendered locally
ds = advae_hub.load_dataset("{r.name}", version="{r.version}")
pairs = ds.pairs()  # torch Dataset of (o_i, o_j, p_ij, labels), 64x64 crops
ds.lerobot  # the plain LeRobotDataset
```

## Recipe

| | |
|---|---|
| arrangements | {r.n_scenes} ({r.n_scenes * n} object crops, {r.n_scenes * (n - 1)} pair crops) |
| objects per arrangement | {n} (reference first) |
| seed | {r.seed} (scene i draws from the stream (seed, i, attempt)) |
| image | {sc.image_size}x{sc.image_size} RGB, PNG inside parquet (lossless) |
| camera | eye {sc.camera.eye}, target {sc.camera.target}, vertical fov {sc.camera.fovy_deg:g} deg |
| distance to reference | {sc.distance_range[0] * 100:g}-{sc.distance_range[1] * 100:g} cm |
| reference position | uniform in +-{sc.reference_half_range * 100:g} cm around the table centre |
| geometry checksum | `{entry.checksum or "not pinned"}` |

Catalog `{sc.catalog.name}` (sizes in cm: box half extents, cylinder radius and half height, sphere radius):

| object | shape | size | colour | shape class | reference |
|---|---|---|---|---|---|
{objects}{draw}

## Structure

LeRobot v3.0 format: one frame per arrangement, one episode per chunk of {r.chunk_size} arrangements (scenes are
independent; `scene.index` identifies each). Per-object arrays are flattened to (N * k,) with the reference
first. Features:

{features}

Boxes are exact: the tight pixel box (x1, y1, x2, y2, inclusive) of each object's segmentation mask.
Relations are ground truth for evaluation only, defined in the image plane: `objects.pixel_angle_deg` is the
angle of reference -> object centre counter-clockwise from image right, `objects.relation` its 90-degree
sector (0 left, 1 right, 2 top, 3 bottom), `objects.axis` 1 when the vertical displacement dominates, and
`relation.target` for each relation the object whose direction is closest to it.

**Crops are derived on load, not stored.** RoIAlign cuts them from the stored full images and boxes (about
2 s per 1,000 pairs on 2 CPU cores, including PNG decoding), which keeps the dataset small and leaves crop
size, margin and aspect handling (`CropConfig(keep_aspect=True)` letterboxes instead of stretching) to the
consumer.

## Reproducing

`advae-hub render {r.name} --version {r.version}` renders this exact geometry (verified against the checksum above);
`--shard I/N` splits the work across processes, merged with LeRobot's `aggregate_datasets`.
"""

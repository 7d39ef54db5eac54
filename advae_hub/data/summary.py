"""A printed and plotted summary of a relation dataset (the quickstart's output)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sim.layout import AXES, RELATIONS


def summarize(ds, out: str | Path | None = None, n_examples: int = 6) -> str:
    g = ds.geometry()
    names = [o.name for o in ds.catalog.objects]
    ids = g["objects.catalog_id"][:, 1:].reshape(-1)
    rel = g["objects.relation"][:, 1:].reshape(-1)
    axis = g["objects.axis"][:, 1:].reshape(-1)
    boxes = g["objects.box"]
    wh = boxes[..., 2:] - boxes[..., :2] + 1
    lines = [
        f"{ds.name}@{ds.version}  ({ds.root})",
        f"  scenes {len(ds)}, objects per scene {ds.n_objects}, object crops {len(ds) * ds.n_objects}, "
        f"pair crops {len(ds) * (ds.n_objects - 1)}, image {ds.entry.recipe.scene.image_size}px",
        f"  checksum {ds.manifest['checksum'][:16]}...",
        f"  object box size (px): width {wh[..., 0].mean():.1f} +- {wh[..., 0].std():.1f}, "
        f"height {wh[..., 1].mean():.1f} +- {wh[..., 1].std():.1f}",
        "  primary relation to the reference, per object:",
        "    " + f"{'object':18s}" + "".join(f"{r:>8s}" for r in RELATIONS),
    ]
    for cid in sorted(set(ids.tolist())):
        counts = [int(((ids == cid) & (rel == k)).sum()) for k in range(len(RELATIONS))]
        lines.append("    " + f"{names[cid]:18s}" + "".join(f"{c:8d}" for c in counts))
    lines.append("  primary axis: " + ", ".join(f"{a} {int((axis == k).sum())}" for k, a in enumerate(AXES)))
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        path = _plot(ds, out, n_examples)
        lines.append(f"  figure: {path}")
    return "\n".join(lines)


def _plot(ds, out: Path, n: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    g = ds.geometry()
    scenes = np.arange(min(n, len(ds)))
    _, images = next(ds.images(scenes, batch=len(scenes)))
    objs, pairs, _ = ds.crops(scenes=scenes, progress=False)
    fig, axes = plt.subplots(3, len(scenes), figsize=(2.6 * len(scenes), 8.2), squeeze=False)
    for c, s in enumerate(scenes):
        ax = axes[0, c]
        ax.imshow(images[c].permute(1, 2, 0).numpy())
        for k, b in enumerate(g["objects.box"][s]):
            color = "lime" if k == 0 else "white"
            ax.add_patch(Rectangle((b[0], b[1]), b[2] - b[0] + 1, b[3] - b[1] + 1, fill=False, color=color, lw=1))
            if k:
                ax.text(b[0], b[1] - 2, RELATIONS[g["objects.relation"][s, k]], color="white", fontsize=7)
        ax.set_title(f"scene {s}", fontsize=8)
        axes[1, c].imshow(np.concatenate([o.permute(1, 2, 0).numpy() for o in objs[c]], axis=1))
        axes[2, c].imshow(np.concatenate([p.permute(1, 2, 0).numpy() for p in pairs[c]], axis=1))
    axes[1, 0].set_ylabel("object crops o_i", fontsize=8)
    axes[2, 0].set_ylabel("pair crops p_ij", fontsize=8)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{ds.name}@{ds.version}: scenes with boxes and primary relations, 64x64 crops")
    fig.tight_layout()
    path = out / "dataset_summary.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

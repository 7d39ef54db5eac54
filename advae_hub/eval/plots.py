"""Figure 3 (t-SNE of pair embeddings, one panel per model) and the Table 2 bar chart."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.manifold import TSNE  # noqa: E402


def plot_tsne(
    panels: dict[str, np.ndarray], catalog_id: np.ndarray, axis: np.ndarray, catalog, path: Path, seed: int = 0
) -> Path:
    """``panels``: model label -> (pairs, d) embeddings of the same pairs. Colour = object type (the object's own
    colour), marker = primary relation axis (x: top/bottom, o: left/right), as in Figure 3."""
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2), squeeze=False)
    for ax, (label, x) in zip(axes[0], panels.items()):
        xy = TSNE(2, perplexity=min(30, len(x) - 1), random_state=seed, init="pca").fit_transform(x)
        for cid in np.unique(catalog_id):
            obj = catalog.objects[int(cid)]
            for a, marker in ((1, "x"), (0, "o")):
                m = (catalog_id == cid) & (axis == a)
                ax.scatter(
                    xy[m, 0],
                    xy[m, 1],
                    s=14,
                    marker=marker,
                    color=obj.color[:3],
                    facecolors=obj.color[:3] if marker == "x" else "none",
                    label=f"{obj.name} ({'top/bottom' if a else 'left/right'})",
                )
        ax.set_title(label)
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][0].legend(fontsize=6, loc="best")
    fig.suptitle(f"t-SNE of pair embeddings ({len(catalog_id)} pairs): colour = object, x = top/bottom, o = left/right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_selection(
    rows: dict[str, dict[int, tuple[float, list]]], paper: dict[str, dict[int, float]], path: Path
) -> Path:
    """Grouped bars of test accuracy per condition (ours: mean with its 95 % bootstrap interval over encoder
    seeds; paper: hollow markers)."""
    labels = list(rows)
    conds = sorted({c for r in rows.values() for c in r})
    fig, axes = plt.subplots(1, len(conds), figsize=(4.5 * len(conds), 4.5), squeeze=False, sharey=True)
    for ax, c in zip(axes[0], conds):
        y = np.arange(len(labels))
        means = np.array([rows[lab].get(c, (np.nan, [np.nan, np.nan]))[0] for lab in labels])
        ci = np.array([rows[lab].get(c, (np.nan, [np.nan, np.nan]))[1] for lab in labels])
        err = np.nan_to_num(np.stack([means - ci[:, 0], ci[:, 1] - means]).clip(min=0))
        ax.barh(y, means, xerr=err, color="tab:blue", alpha=0.7, label="ours (95 % CI)")
        py = [paper.get(lab, {}).get(c, np.nan) for lab in labels]
        ax.scatter(py, y, marker="D", facecolors="none", edgecolors="k", label="paper", zorder=3)
        ax.set_yticks(y, labels, fontsize=8)
        ax.set_xlim(0, 1)
        ax.set_title(f"condition {c}")
        ax.set_xlabel("test accuracy")
    axes[0][0].invert_yaxis()
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_leakage_vs_selection(results: dict, path: Path) -> Path:
    """One point per encoder run: post-hoc MLP identity of its pair embeddings against its frozen selection
    accuracy in conditions 1 and 2 (the paper's mechanism: less identity, better transfer to unseen targets)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True, sharey=True, squeeze=False)
    labels = [
        k.split("/")[0] for k in results["selection"] if k.endswith("/frozen") and k.split("/")[0] in results["leakage"]
    ]
    colours = plt.get_cmap("tab10")
    for ax, c in zip(axes[0], ("1", "2")):
        for i, label in enumerate(labels):
            x = results["leakage"][label]["mlp_accuracy"]["values"]
            y = results["selection"][f"{label}/frozen"][c]["values"]
            n = min(len(x), len(y))
            ax.scatter(x[:n] if len(x) >= n else x * n, y[:n], color=colours(i % 10), label=label, s=28, alpha=0.8)
        chance = next(iter(results["leakage"].values()))["chance"]["mean"]
        ax.axvline(chance, color="k", ls=":", lw=1)
        ax.set_title(f"condition {c}")
        ax.set_xlabel("MLP identity accuracy of pair embeddings (chance dotted)")
        ax.set_ylim(0, 1.02)
    axes[0][0].set_ylabel("frozen selection accuracy")
    axes[0][1].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""Loss curves and reconstruction grids, saved as PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def plot_history(history: list[dict], path: Path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in history[0] if k not in ("step", "epoch")]
    fig, axes = plt.subplots(1, len(keys), figsize=(3 * len(keys), 2.8), squeeze=False)
    steps = np.array([h["step"] for h in history])
    for ax, k in zip(axes[0], keys):
        v = np.array([h[k] for h in history])
        ax.plot(steps, v, lw=0.6, alpha=0.5)
        w = max(1, len(v) // 30)
        if len(v) >= w:
            ax.plot(steps[w - 1 :], np.convolve(v, np.ones(w) / w, mode="valid"), lw=1.5)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


@torch.no_grad()
def plot_reconstructions(model, pairs, path: Path, n: int = 8) -> Path:
    import torchvision

    items = [pairs[k] for k in range(min(n, len(pairs)))]
    o_i, o_j, p_ij = (torch.stack([it[m] for it in items]) for m in range(3))
    rec = model.reconstruct(o_i, o_j, p_ij)
    rows = [o_j, rec["recon_objects"][len(items) :], p_ij, rec["recon_pair"]]
    if "adv_recon" in rec:
        rows.append(rec["adv_recon"][:, 3:])  # the adversary's guess of o_j from e_ij alone
    grid = torchvision.utils.make_grid(torch.cat(rows), nrow=len(items), padding=2)
    torchvision.utils.save_image(grid, path)
    return Path(path)

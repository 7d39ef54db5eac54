"""The t-SNE figure (Figure 3): the first encoder of every group on ``cfg.tsne_arrangements`` arrangements."""

from __future__ import annotations

from ..stages import Probe, register_probe


@register_probe
class Tsne(Probe):
    name = "tsne"  # a figure only: no results section

    def collect(self, ctx, label, runs):
        n = ctx.cfg.tsne_arrangements * ctx.pairs_per_scene
        ctx.artifacts.setdefault("tsne", {})[label] = runs[0].embeddings[:n]

    def plot(self, ctx, out):
        from ..plots import plot_tsne

        n = ctx.cfg.tsne_arrangements * ctx.pairs_per_scene
        lab = ctx.labels
        panels = ctx.artifacts.get("tsne", {})
        plot_tsne(panels, lab["catalog_id"][:n], lab["axis"][:n], ctx.dataset.catalog, out / "tsne.png")

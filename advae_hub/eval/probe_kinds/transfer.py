"""Transfer to unseen shapes (``cfg.transfer_dataset``): heads trained on the evaluation set's condition-0
training scenes, tested on the novel set's test scenes, with each encoder frozen and, with
``cfg.transfer_adapt_epochs``, after unsupervised adaptation on the novel set's other scenes (see ``..transfer``)."""

from __future__ import annotations

import numpy as np

from .. import features as F
from ..stages import Probe, register_probe
from ..stats import summarize


@register_probe
class Transfer(Probe):
    name = "transfer"
    key = "transfer"
    timing = "transfer_heads"

    def section(self, ctx):
        t = ctx.transfer
        if t is None:
            return None
        return {
            "dataset": f"{t.dataset.name}@{t.dataset.version}",
            "source_train_scenes": len(ctx.source_split.train),
            "test_scenes": len(t.test),
            "adapt_scenes": len(t.adapt),
            "adapt_epochs": ctx.cfg.transfer_adapt_epochs,
            "binomial_se_at_50pct": float(np.sqrt(0.25 / len(t.test))),
            "rows": {},
        }

    def baseline(self, ctx):
        t = ctx.transfer
        if t is None:
            return
        novel_disp = F.per_scene(F.displacement_features(t.pairs), t.pairs)
        source = F.per_scene(ctx.displacement, ctx.pairs)
        v = t.accuracy(source, ctx.targets, ctx.source_split, novel_disp, ctx.cfg.head_seeds, ctx.cfg.head)
        ctx.results[self.key]["rows"]["displacement/frozen"] = summarize([float(np.mean(v))]) | {"head_values": [v]}

    def encoder(self, ctx, run, model, pairs):
        t = ctx.transfer
        if t is None:
            return
        state = self.state(run)
        state["novel"] = F.pair_embeddings(model, t.pairs_for(model.transforms()))
        if ctx.cfg.transfer_adapt_epochs > 0 and run.label != "pixels":
            m2 = t.adapted(model, run.seed, ctx.cfg.transfer_adapt_epochs)
            state["adapted"] = (F.pair_embeddings(m2, pairs), F.pair_embeddings(m2, t.pairs_for(m2.transforms())))

    def batched(self, ctx, batch):
        t, cfg = ctx.transfer, ctx.cfg
        if t is None:
            return
        novel = [F.per_scene(self.state(r)["novel"], t.pairs) for r in batch]
        for r, acc in zip(
            batch, t.accuracies(list(batch.per_scene), ctx.targets, ctx.source_split, novel, cfg.head_seeds, cfg.head)
        ):
            self.state(r)["frozen"] = acc
        moved = [r for r in batch if "adapted" in self.state(r)]
        if moved:
            accs = t.accuracies(
                [F.per_scene(self.state(r)["adapted"][0], ctx.pairs) for r in moved],
                ctx.targets,
                ctx.source_split,
                [F.per_scene(self.state(r)["adapted"][1], t.pairs) for r in moved],
                cfg.head_seeds,
                cfg.head,
            )
            for r, acc in zip(moved, accs):
                self.state(r)["adapted_accuracy"] = acc

    def collect(self, ctx, label, runs):
        if ctx.transfer is None:
            return
        for mode, kept in (("frozen", "frozen"), ("adapted", "adapted_accuracy")):
            values = [self.state(r)[kept] for r in runs if kept in self.state(r)]
            if values:
                ctx.results[self.key]["rows"][f"{label}/{mode}"] = summarize([float(np.mean(v)) for v in values]) | {
                    "head_values": values
                }

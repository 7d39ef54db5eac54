"""Transfer to unseen shapes (``cfg.transfer_datasets``): for each held-out set, heads trained on the evaluation
set's condition-0 training scenes, tested on that set's test scenes, with each encoder frozen and, with
``cfg.transfer_adapt_epochs``, after unsupervised adaptation on that set's other scenes (see ``..transfer``).
``results["transfer"]`` maps each set's ``name@version`` to its section."""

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
        if not ctx.transfers:
            return None
        return {
            t.key: {
                "dataset": t.key,
                "source_train_scenes": len(ctx.source_split.train),
                "test_scenes": len(t.test),
                "adapt_scenes": len(t.adapt),
                "adapt_epochs": ctx.cfg.transfer_adapt_epochs,
                "binomial_se_at_50pct": float(np.sqrt(0.25 / len(t.test))),
                "rows": {},
            }
            for t in ctx.transfers
        }

    def baseline(self, ctx):
        source = F.per_scene(ctx.displacement, ctx.pairs) if ctx.transfers else None
        for t in ctx.transfers:
            novel_disp = F.per_scene(F.displacement_features(t.pairs), t.pairs)
            v = t.accuracy(source, ctx.targets, ctx.source_split, novel_disp, ctx.cfg.head_seeds, ctx.cfg.head)
            ctx.results[self.key][t.key]["rows"]["displacement/frozen"] = summarize([float(np.mean(v))]) | {
                "head_values": [v]
            }

    def encoder(self, ctx, run, model, pairs):
        state = self.state(run)
        for t in ctx.transfers:
            state[t.key] = {"novel": F.pair_embeddings(model, t.pairs_for(model.transforms()))}
            if ctx.cfg.transfer_adapt_epochs > 0 and run.label != "pixels":
                m2 = t.adapted(model, run.seed, ctx.cfg.transfer_adapt_epochs)
                state[t.key]["adapted"] = (
                    F.pair_embeddings(m2, pairs),
                    F.pair_embeddings(m2, t.pairs_for(m2.transforms())),
                )

    def batched(self, ctx, batch):
        cfg = ctx.cfg
        for t in ctx.transfers:
            states = [self.state(r)[t.key] for r in batch]
            novel = [F.per_scene(s["novel"], t.pairs) for s in states]
            accs = t.accuracies(list(batch.per_scene), ctx.targets, ctx.source_split, novel, cfg.head_seeds, cfg.head)
            for s, acc in zip(states, accs):
                s["frozen"] = acc
            moved = [s for s in states if "adapted" in s]
            if moved:
                accs = t.accuracies(
                    [F.per_scene(s["adapted"][0], ctx.pairs) for s in moved],
                    ctx.targets,
                    ctx.source_split,
                    [F.per_scene(s["adapted"][1], t.pairs) for s in moved],
                    cfg.head_seeds,
                    cfg.head,
                )
                for s, acc in zip(moved, accs):
                    s["adapted_accuracy"] = acc

    def collect(self, ctx, label, runs):
        for t in ctx.transfers:
            states = [self.state(r)[t.key] for r in runs]
            for mode, kept in (("frozen", "frozen"), ("adapted", "adapted_accuracy")):
                values = [s[kept] for s in states if kept in s]
                if values:
                    ctx.results[self.key][t.key]["rows"][f"{label}/{mode}"] = summarize(
                        [float(np.mean(v)) for v in values]
                    ) | {"head_values": values}

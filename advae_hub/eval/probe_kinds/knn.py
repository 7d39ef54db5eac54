"""k-NN relation probes (Table 3) with their control task, per encoder (cheap: not batched)."""

from __future__ import annotations

import numpy as np

from ..probes import knn_relation_probe
from ..stages import Probe, register_probe
from ..stats import summarize


def knn_group(embeds: list[np.ndarray], lab: dict, cfg) -> dict:
    """The k-NN probes of a group's encoders (seed k probes the k-th), summarised over the group."""
    runs = [
        knn_relation_probe(
            e, lab["relation"], lab["axis"], seed=s, n_train=cfg.knn_train_per_type, catalog_id=lab["catalog_id"]
        )
        for s, e in enumerate(embeds)
    ]
    return {
        t: {
            k: summarize([r[t][k] for r in runs])
            for k in ("accuracy", "control_accuracy", "selectivity", "majority_rate")
        }
        | {"n_test": runs[0][t]["n_test"], "n_train": runs[0][t]["n_train"]}
        for t in runs[0]
    }


@register_probe
class KnnRelation(Probe):
    name = "knn"
    key = "knn"
    required = True

    def baseline(self, ctx):
        ctx.results[self.key]["raw_pixels"] = knn_group([ctx.raw_pixels] * ctx.n_seeds, ctx.labels, ctx.cfg)

    def collect(self, ctx, label, runs):
        ctx.results[self.key][label] = knn_group([r.embeddings for r in runs], ctx.labels, ctx.cfg)

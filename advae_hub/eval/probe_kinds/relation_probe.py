"""A linear relation probe with its selectivity, batched over the encoders of one feature size."""

from __future__ import annotations

import numpy as np

from ..probes import relation_probe, relation_probes
from ..stages import Probe, register_probe
from ..stats import summarize


@register_probe
class RelationProbe(Probe):
    name = "relation_probe"
    key = "relation_probe"
    timing = "relation_probes"
    required = True

    def baseline(self, ctx):
        for label, feats in ctx.baseline_features().items():
            r = relation_probe(feats, ctx.labels["relation"], ctx.ids, ctx.probe_fit, ctx.probe_test, 0)
            ctx.results[self.key][label] = {k: summarize([v]) for k, v in r.items()}

    def batched(self, ctx, batch):
        relps = relation_probes(
            np.stack([r.embeddings for r in batch]),
            ctx.labels["relation"],
            ctx.ids,
            ctx.probe_fit,
            ctx.probe_test,
            batch.seeds,
        )
        for r, relp in zip(batch, relps):
            self.state(r)["probe"] = relp

    def collect(self, ctx, label, runs):
        relps = [self.state(r)["probe"] for r in runs]
        ctx.results[self.key][label] = {k: summarize([p[k] for p in relps]) for k in relps[0]}

"""Identity leakage: trained attackers of the object's identity (logistic, MLP, k-NN, fresh adversary) on the
probe pairs, batched over the encoders of one feature size; Displacement is the floor, raw pixels the ceiling."""

from __future__ import annotations

import numpy as np

from ..probes import identity_leakage, identity_leakages
from ..stages import Probe, register_probe
from ..stats import summarize


@register_probe
class IdentityLeakage(Probe):
    name = "leakage"
    key = "leakage"
    timing = "identity_attackers"
    required = True

    def baseline(self, ctx):
        for label, feats in ctx.baseline_features().items():
            leak = identity_leakage(
                feats[ctx.probe_rows],
                ctx.ids[ctx.probe_rows],
                None,  # no fresh adversary: the baselines are no encoders
                ctx.probe_tr,
                ctx.probe_te,
                ctx.cfg.attackers.seed,
                attackers=ctx.cfg.attackers,
            )
            ctx.results[self.key][label] = {k: summarize([v]) for k, v in leak.items()}

    def batched(self, ctx, batch):
        leaks = identity_leakages(
            np.stack([r.embeddings[ctx.probe_rows] for r in batch]),
            ctx.ids[ctx.probe_rows],
            ctx.probe_objects,
            ctx.probe_tr,
            ctx.probe_te,
            [s + ctx.cfg.attackers.seed for s in batch.seeds],
            attackers=ctx.cfg.attackers,
        )
        for r, leak in zip(batch, leaks):
            self.state(r)["leakage"] = leak

    def collect(self, ctx, label, runs):
        leaks = [self.state(r)["leakage"] for r in runs]
        ctx.results[self.key][label] = {k: summarize([leak[k] for leak in leaks]) for k in leaks[0]}

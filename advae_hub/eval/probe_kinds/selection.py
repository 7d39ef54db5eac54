"""Relation selection (Table 2): frozen heads of every condition and head seed on each encoder's embeddings
(batched over the encoders of one feature size), and fine-tuned encoder + head rows where ``cfg.finetune``."""

from __future__ import annotations

import numpy as np
import torch

from .. import features as F
from ..selection import finetuned_selector, fit_frozen_heads, fit_selector, selection_accuracy
from ..stages import Probe, register_probe
from ..stats import summarize


@register_probe
class Selection(Probe):
    name = "selection"
    key = "selection"
    timing = "selection_heads"
    required = True

    def baseline(self, ctx):
        disp = ctx.frozen_heads(F.per_scene(ctx.displacement, ctx.pairs))
        ctx.results[self.key]["displacement/frozen"] = {
            str(c): summarize(v) | {"head_values": v} for c, v in disp.items()
        }

    def encoder(self, ctx, run, model, pairs):
        cfg = ctx.cfg
        if not cfg.finetune or (cfg.finetune_labels is not None and run.label not in cfg.finetune_labels):
            return
        crops = pairs.pair_crops  # (scenes, objects, 3, H, W) uint8 at the encoder's crop size
        inputs = lambda rows: crops[torch.as_tensor(rows)].float().div_(255.0)  # noqa: E731
        tuned = {}
        for c, sp in ctx.splits.items():
            ft = finetuned_selector(model.pair_encoder, model.config.latent_dim, run.seed)
            ft, _ = fit_selector(ft, inputs, ctx.targets, sp.train, sp.val, cfg.finetune_fit, run.seed)
            tuned[c] = selection_accuracy(ft, inputs, ctx.targets, sp.test)
        self.state(run)["finetuned"] = tuned

    def batched(self, ctx, batch):
        jobs = [(k, c, h) for k in range(len(batch)) for c, h in ctx.head_jobs]
        test = fit_frozen_heads(
            batch.per_scene,
            ctx.targets,
            [ctx.splits[c] for _, c, _ in jobs],
            [h for _, _, h in jobs],
            ctx.cfg.head,
            feature_index=[k for k, _, _ in jobs],
        )["test"]
        for k, r in enumerate(batch):
            self.state(r)["heads"] = {
                c: [float(a) for (kk, cc, _), a in zip(jobs, test) if kk == k and cc == c] for c in ctx.conds
            }

    def collect(self, ctx, label, runs):
        rows = ctx.results[self.key]
        heads = {c: [self.state(r)["heads"][c] for r in runs] for c in ctx.conds}
        frozen = {c: [float(np.mean(h)) for h in heads[c]] for c in ctx.conds}  # head seeds averaged per encoder
        rows[f"{label}/frozen"] = {str(c): summarize(v) | {"head_values": heads[c]} for c, v in frozen.items()}
        tuned = {c: [self.state(r)["finetuned"][c] for r in runs if "finetuned" in self.state(r)] for c in ctx.conds}
        if any(tuned[c] for c in ctx.conds):
            rows[f"{label}/finetuned"] = {str(c): summarize(v) for c, v in tuned.items()}

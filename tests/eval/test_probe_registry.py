"""The probe registry of evaluate(): a probe registered from outside the package runs at every stage and
reports for every group; unregistered, or left out of probes=, it is gone and the other results are unchanged."""

import numpy as np
import pytest
import torch

from advae_hub.errors import ConfigError
from advae_hub.eval import features as F
from advae_hub.eval.evaluate import EvalConfig, evaluate
from advae_hub.eval.probes import AttackerConfig
from advae_hub.eval.selection import FitConfig
from advae_hub.eval.stages import Probe, register_probe, registered_probes, resolve_probes, unregister_probe
from advae_hub.eval.stats import summarize
from advae_hub.models import ADVAE, VAE

ARCH = {"hidden_dims": (8, 8, 16, 16, 16)}


def _mean_norm(feats: np.ndarray) -> float:
    return float(np.linalg.norm(feats, axis=1).mean())


class EmbeddingStats(Probe):
    """Records each encoder's embedding size and mean pair-embedding norm (and the baselines')."""

    name = "embedding_stats"
    key = "embedding_stats"
    timing = "embedding_stats"

    def baseline(self, ctx):
        for label, feats in ctx.baseline_features().items():
            ctx.results[self.key][label] = {"dim": feats.shape[1], "mean_norm": summarize([_mean_norm(feats)])}

    def batched(self, ctx, batch):
        for run in batch:
            self.state(run).update(dim=batch.dim, norm=_mean_norm(run.embeddings))

    def collect(self, ctx, label, runs):
        ctx.results[self.key][label] = {
            "dim": self.state(runs[0])["dim"],
            "mean_norm": summarize([self.state(r)["norm"] for r in runs]),
        }


def _small_config(out) -> EvalConfig:
    return EvalConfig(
        dataset="advae-hub/tabletop-relations-mini",
        output_dir=str(out),
        conditions=(0,),
        max_train_scenes=30,
        max_test_scenes=30,
        head=FitConfig(epochs=1),
        head_seeds=(5,),
        finetune=False,
        baselines=False,
        attackers=AttackerConfig(mlp_hidden=8, mlp_steps=5, fresh_hidden=8, fresh_steps=5, fresh_batch=16),
        knn_train_per_type=20,
        probe_pairs=60,
        tsne_arrangements=5,
        progress=False,
    )


@pytest.mark.slow  # two evaluations
def test_a_registered_probe_reports_for_every_group_and_is_gone_once_unregistered(tmp_path, mini):
    torch.manual_seed(0)
    groups = {"vae": [VAE(latent_dim=16, **ARCH), VAE(latent_dim=16, **ARCH)], "narrow": [ADVAE(latent_dim=12, **ARCH)]}
    register_probe(EmbeddingStats)
    try:
        assert registered_probes()[-1].name == "embedding_stats"  # after the built-in ones
        with pytest.raises(ConfigError, match="already registered"):
            register_probe(EmbeddingStats)
        on = evaluate(groups, _small_config(tmp_path / "on"), dataset=mini)
    finally:
        unregister_probe("embedding_stats")
    stats = on["embedding_stats"]
    assert list(stats) == ["displacement", "raw_pixels", "vae", "narrow"]  # baselines, then every group
    assert stats["vae"]["dim"] == 16 and stats["narrow"]["dim"] == 12  # two feature sizes, two batches
    assert stats["vae"]["mean_norm"]["n_seeds"] == 2 and stats["narrow"]["mean_norm"]["n_seeds"] == 1
    pairs = mini.pairs(progress=False)
    want = _mean_norm(F.pair_embeddings(groups["narrow"][0], pairs))
    assert stats["narrow"]["mean_norm"]["values"] == [pytest.approx(want, rel=1e-5)]
    assert stats["displacement"]["dim"] == 2
    assert "embedding_stats" in on["meta"]["probe_seconds"]

    assert "embedding_stats" not in {p.name for p in registered_probes()}
    off = evaluate(groups, _small_config(tmp_path / "off"), dataset=mini)
    assert "embedding_stats" not in off and "embedding_stats" not in off["meta"]["probe_seconds"]
    assert set(off["meta"]["probe_seconds"]) == {
        "selection_heads",
        "transfer_heads",
        "identity_attackers",
        "relation_probes",
    }
    for key in ("selection", "knn", "leakage", "relation_probe"):  # the extra probe changed nothing else
        assert off[key] == on[key]


def test_probe_selection_keeps_what_the_report_reads():
    with pytest.raises(ConfigError, match="report reads"):
        resolve_probes(["selection", "knn"])
    with pytest.raises(ConfigError, match="no probe named"):
        resolve_probes(["nope"])
    extra = EmbeddingStats()
    chosen = resolve_probes([*registered_probes(), extra])  # an unregistered Probe object may be passed directly
    assert chosen[-1] is extra and [p.name for p in chosen[:-1]] == [p.name for p in registered_probes()]

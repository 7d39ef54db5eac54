"""Zoo builds measure their own figures with the evaluation code, and a build reproduces the registered
reference figures (checked on the smoke-test entry, cheap enough for CI)."""

import pytest
from huggingface_hub import ModelCard

from advae_hub import ADVAE
from advae_hub.eval import measure_zoo_metrics
from advae_hub.models.zoo import REFERENCE_METRICS, get_zoo_entry, list_models
from advae_hub.train.zoo import build_zoo_model


def test_entries_carry_their_training_options():
    e = get_zoo_entry("advae-hsic-tabletop")
    assert e.config.independence_weight > 0 and e.config.model_type == "advae"
    paper = get_zoo_entry("advae-paper-tabletop")  # the paper-faithful ADVAE keeps a name of its own
    assert paper.config.independence_weight == paper.config.invariance_weight == 0 and paper.counterfactual is None
    # the default: randomised objects and the counterfactual invariance term, trained in fp32
    default = get_zoo_entry("advae-tabletop")
    assert default.config.model_type == "advae" and default.config.independence_weight == 0
    assert default.config.invariance_weight > 0 and default.precision == "fp32"
    assert default.dataset == "advae-hub/tabletop-relations-random"
    assert default.counterfactual == "advae-hub/tabletop-relations-random-recolor"
    assert "test-advae-tiny" in list_models()


@pytest.mark.slow
def test_a_build_reproduces_its_reference_figures(mini, val, tmp_path):
    path = build_zoo_model(
        "test-advae-tiny",
        output_dir=tmp_path / "run",
        progress=False,
        measure=lambda m: measure_zoo_metrics("test-advae-tiny", m, progress=False),
    )
    m = ADVAE.from_pretrained(path)
    assert m.config.independence_weight == get_zoo_entry("test-advae-tiny").config.independence_weight
    assert m.config.hidden_dims == (8, 16, 16, 32, 32)
    got = m.config.metrics
    assert got["eval_dataset"] == "advae-hub/tabletop-relations-val" and got["final_vae"] > 0
    ref = REFERENCE_METRICS["test-advae-tiny"]
    for k in ("selection_c0", "selection_c1", "selection_c2", "knn_identity", "mlp_identity", "relation_probe"):
        # The entry trains and measures in fp32, so no kind's bf16 (native, emulated or absent) enters. fp32 still
        # reduces in a kernel- and thread-dependent order: against the reference build (amd-avx2, 2 threads) a
        # 1-thread build moved these figures by up to 3.6 points and one with oneDNN capped at AVX by up to 4.5
        # (reports/machine-kinds/README.md); 6 points covers both.
        assert got[k] == pytest.approx(ref[k], abs=0.06), k
    assert ADVAE.from_pretrained("test-advae-tiny").config.metrics == got  # installed under its zoo name
    card = ModelCard.load(path / "README.md")  # the figures, machine-readable in the card's model-index
    assert card.data.model_name == "test-advae-tiny"
    indexed = {r.metric_name: r for r in card.data.eval_results}
    assert {k: r.metric_value for k, r in indexed.items()} == {
        k: v
        for k, v in got.items()
        if k.startswith(("selection_c", "final_"))
        or k in ("knn_identity", "mlp_identity", "linear_identity", "fresh_adversary_over_blind", "relation_probe")
    }
    assert indexed["selection_c0"].dataset_type == got["eval_dataset"] and indexed["final_vae"].dataset_split == "train"

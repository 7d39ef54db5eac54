"""The mechanisms that remove identity from mu_p: each gives the pair encoder a gradient, the bound is
out of sample, ADVAE at lambda = 0 is DVAE, and a seeded run with the identity adversary on carries less
post-hoc identity than the same run with it off."""

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from advae_hub import ADVAE
from advae_hub.models._identity import BlindBound, PseudoLabels, cross_correlation, hsic
from advae_hub.train.trainer import TrainConfig, train

SMALL = {"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16}


def _pair_encoder_grad(model, step=10):
    torch.manual_seed(0)
    o_i, o_j, p_ij = torch.rand(3, 8, 3, 64, 64).unbind(0)
    # A bound from other (black) images, which a fresh adversary beats: the bounded term is active.
    model.blind.update(torch.zeros(8, 6, 64, 64))
    if hasattr(model, "identity_adversary"):  # a classifier better than chance, as after some training
        opt = torch.optim.Adam(model.adversary_parameters(), lr=1e-2)
        labels = model.pseudo_labels.assign(model(o_i, o_j, p_ij)["mu_o"][8:].detach())
        for _ in range(30):
            loss = model.adversary_step_loss(model(o_i, o_j, p_ij)["mu_p"].detach(), o_i, o_j, labels)["identity_ce"]
            opt.zero_grad()
            loss.backward()
            opt.step()
    out = model(o_i, o_j, p_ij, sample=False)
    model.zero_grad(set_to_none=True)
    model.identity_terms(out, step)["penalty"].backward()
    return sum(float(p.grad.abs().sum()) for p in model.pair_encoder.parameters() if p.grad is not None)


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"adv_weight": 0.0, "identity_weight": 1.0},
        {"adv_weight": 0.0, "independence_weight": 1.0},
        {"adv_weight": 0.0, "independence_weight": 1.0, "independence": "xcov"},
        {"adv_weight": 0.0, "identity_weight": 1.0, "identity_loss": "reversal"},
    ],
)
def test_each_adversarial_term_reaches_the_pair_encoder(options):
    torch.manual_seed(0)
    assert _pair_encoder_grad(ADVAE(**SMALL, **options)) > 0


def test_no_gradient_when_switched_off_warming_up_or_past_the_bound():
    torch.manual_seed(0)
    m = ADVAE(**SMALL)
    o = torch.rand(3, 8, 3, 64, 64).unbind(0)
    m.blind.update(torch.cat([o[0], o[1]], 1))  # the blind guess is the batch itself: nothing beats it
    out = m(*o, sample=False)
    terms = m.identity_terms(out, 0)
    assert float(terms["adv_gen"]) > float(terms["blind"])
    terms["penalty"].backward()
    assert all(p.grad is None or float(p.grad.abs().sum()) == 0 for p in m.pair_encoder.parameters())
    torch.manual_seed(0)
    assert _pair_encoder_grad(ADVAE(**SMALL, adv_weight=0.0)) == 0
    torch.manual_seed(0)
    assert _pair_encoder_grad(ADVAE(**SMALL, identity_weight=1.0, adv_warmup_steps=20), step=10) == 0


def test_the_adversary_reads_the_posterior_mean():
    torch.manual_seed(0)
    m = ADVAE(**SMALL).eval()
    x = torch.rand(4, 3, 64, 64)
    a, b = m(x, x, x, sample=True)["adv_recon"], m(x, x, x, sample=True)["adv_recon"]
    assert torch.equal(a, b)  # noise in z_p never reaches d_psi
    m2 = ADVAE(**SMALL, adv_input="sample").eval()
    assert not torch.equal(m2(x, x, x)["adv_recon"], m2(x, x, x)["adv_recon"])


def test_schedule_warmup_then_ramp():
    from advae_hub.models.configuration_advae import ADVAEConfig

    c = ADVAEConfig(adv_warmup_steps=10, adv_ramp_steps=4)
    assert [c.adversarial_scale(s) for s in (0, 9, 10, 11, 13, 100)] == [0, 0, 0.25, 0.5, 1.0, 1.0]
    with pytest.raises(ValueError, match="ADVAE options"):
        ADVAEConfig(model_type="dvae", identity_weight=1.0)


def test_blind_bound_is_out_of_sample():
    b = BlindBound(2, 4, momentum=0.9)
    x = torch.rand(8, 2, 4, 4)
    in_sample = float(((x - x.mean(0)) ** 2).mean())
    assert float(b.error(x)) == pytest.approx(in_sample)  # first batch: nothing earlier to use
    b.update(x)
    y = torch.rand(8, 2, 4, 4)
    assert float(b.error(y)) == pytest.approx(float(((y - x.mean(0)) ** 2).mean()))  # uses x only
    assert float(b.error(y)) > float(((y - y.mean(0)) ** 2).mean())  # harder than the batch's own mean


def test_pseudo_labels_recover_clusters_without_labels():
    torch.manual_seed(0)
    centres = torch.randn(4, 16) * 5
    ids = torch.arange(64) % 4
    e = centres[ids] + 0.1 * torch.randn(64, 16)
    pl = PseudoLabels(16, 4)
    labels = pl.assign(e)
    pl.update(e, labels)
    # the clustering is a relabelling of the identities: each identity maps to one cluster
    assert all(len(set(labels[ids == i].tolist())) == 1 for i in range(4))
    assert len(set(labels.tolist())) == 4


def test_dependence_penalties_see_dependence():
    torch.manual_seed(0)
    x = torch.randn(64, 8)
    dependent, independent = float(hsic(x, torch.tanh(x))), float(hsic(x, torch.randn(64, 8)))
    assert dependent > 0.8 and independent < 0.4  # normalised HSIC is biased upwards at small n
    assert float(cross_correlation(x, 2 * x)) > 5 * float(cross_correlation(x, torch.randn(64, 8)))


def test_advae_at_lambda_zero_is_dvae_bit_for_bit(tmp_path, mini):
    common = dict(recipe="quick", batch_size=8, max_steps=4, seed=3, progress=False)
    a = train(TrainConfig(model="dvae", model_overrides=SMALL, output_dir=str(tmp_path / "d"), **common), dataset=mini)
    b = train(
        TrainConfig(
            model="advae", model_overrides={**SMALL, "adv_weight": 0.0}, output_dir=str(tmp_path / "a"), **common
        ),
        dataset=mini,
    )
    wa, wb = load_file(str(a / "model.safetensors")), load_file(str(b / "model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    c = train(
        TrainConfig(model="dvae", model_overrides=SMALL, output_dir=str(tmp_path / "n"), noise_seed=99, **common),
        dataset=mini,
    )
    wc = load_file(str(c / "model.safetensors"))
    assert not all(torch.equal(wa[k], wc[k]) for k in wa)  # the noise seed alone changes the run


@pytest.mark.slow
def test_the_penalty_removes_post_hoc_identity(tmp_path, mini, val):
    """The same seeded run (init, data order, noise) with the chosen identity-removal term on and off: with it
    on, fresh attackers trained on held-out validation scenes read measurably less identity."""
    from advae_hub.eval.features import pair_embeddings
    from advae_hub.eval.probes import identity_leakage
    from advae_hub.models.zoo import IDENTITY_REMOVAL

    pairs = val.pairs(progress=False)
    ids = pairs.labels["catalog_id"]
    half = len(ids) // 2
    leak = {}
    for name, options in (("off", {"adv_weight": 0.0}), ("on", IDENTITY_REMOVAL)):
        cfg = TrainConfig(
            model="advae",
            recipe="quick",
            batch_size=16,
            max_steps=120,
            epochs=100,
            seed=0,
            checkpoint_every=10**6,
            model_overrides={**SMALL, **options},
            output_dir=str(tmp_path / name),
            progress=False,
        )
        e = pair_embeddings(ADVAE.from_pretrained(train(cfg, dataset=mini)), pairs)
        leak[name] = identity_leakage(e, ids, None, np.arange(half), np.arange(half, len(ids)), seed=0)
    for attacker in ("knn_accuracy", "mlp_accuracy", "linear_probe_accuracy"):
        assert leak["on"][attacker] < leak["off"][attacker] - 0.1, (attacker, leak)


def test_weights_saved_before_the_bound_existed_still_load(tmp_path):
    from safetensors.torch import save_file

    m = ADVAE(**SMALL)
    path = m.save_pretrained(tmp_path / "old")
    old = {k: v for k, v in load_file(str(path / "model.safetensors")).items() if not k.startswith("blind.")}
    save_file(old, str(path / "model.safetensors"))  # what the first round wrote
    back = ADVAE.from_pretrained(path)
    assert int(back.blind.count) == 0
    x = torch.rand(2, 3, 64, 64)
    assert torch.equal(back.eval().embed_pairs(x), m.eval().embed_pairs(x))

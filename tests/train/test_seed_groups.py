"""Seed groups: K seeds trained as one batched computation follow the runs each seed makes alone."""

import dataclasses
import json

import pytest
import torch

from advae_hub import ADVAE, DVAE
from advae_hub.errors import ConfigError
from advae_hub.models._seeds import NoiseStreams, split_state, stack_state
from advae_hub.models.configuration_advae import ADVAEConfig
from advae_hub.models.modeling_advae import RelationAutoencoder
from advae_hub.train.trainer import TrainConfig, train, train_group

SMALL = {"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16, "identity_weight": 1.0, "independence_weight": 1.0}
LOSSES = (
    "vae",
    "rec_objects",
    "rec_pair",
    "kld",
    "adv",
    "adv_gen",
    "blind",
    "identity_gen",
    "identity_ce",
    "dependence",
)


def _cfg(out, seed, **kw):
    base = dict(
        model="advae",
        recipe="quick",
        batch_size=8,
        max_steps=6,
        seed=seed,
        checkpoint_every=4,
        precision="fp32",
        model_overrides=SMALL,
        output_dir=str(out),
        progress=False,
    )
    return TrainConfig(**{**base, **kw})


@torch.no_grad()
def _mu_p(model_dir, crops):
    # Batch statistics: a conv bias before batch norm has no true gradient, so Adam walks it on float noise;
    # batch norm cancels it, the running means (in eval mode) only partly after a few steps.
    return RelationAutoencoder.from_pretrained(model_dir).train().pair_encoder(crops)[0]


@pytest.fixture(scope="module")
def grouped_and_alone(mini, tmp_path_factory):
    """Seeds 0, 1 and 2 (noise seed 1002) of an ADVAE with every identity mechanism on: trained as one group, and
    each alone."""
    root = tmp_path_factory.mktemp("groups")
    cfgs = [_cfg(root / f"group-seed{s}", s, noise_seed=1002 if s == 2 else None) for s in (0, 1, 2)]
    grouped = train_group(cfgs, dataset=mini, group_dir=root / "group")
    alone = [train(_cfg(root / f"alone-seed{c.seed}", c.seed, noise_seed=c.noise_seed), dataset=mini) for c in cfgs]
    return root, grouped, alone


@pytest.mark.slow
def test_each_seed_of_a_group_follows_its_run_alone(grouped_and_alone, mini):
    """Through the trainer, in float32 (data order, noise seeds and outputs wired per seed)."""
    root, grouped, alone = grouped_and_alone
    crops = mini.pairs(ADVAE.from_pretrained(alone[0]).transforms(), progress=False).batch(torch.arange(32))[2]
    for g, a in zip(grouped, alone):
        hg = json.loads((g.parent / "history.json").read_text())
        ha = json.loads((a.parent / "history.json").read_text())
        assert len(hg) == len(ha) == 6
        for key in LOSSES:  # the first step sees the same init, batch and noise: equal up to summation order
            assert hg[0][key] == pytest.approx(ha[0][key], rel=1e-5, abs=1e-7), key
        for rg, ra in zip(hg, ha):  # then rounding compounds (Adam's first steps are about lr * sign(grad))
            assert rg["vae"] == pytest.approx(ra["vae"], rel=1e-3)
        eg, ea = _mu_p(g, crops), _mu_p(a, crops)
        # the rounding of grouped and single convolutions differs by kernel: measured 0.3-2.5 % on intel-amx, up to
        # 6.8 % on amd-avx2; another seed's model differs by ~140 % (checked below)
        assert ((eg - ea).norm() / ea.norm()).item() < 0.15
    other = _mu_p(alone[1], crops)
    assert ((_mu_p(grouped[0], crops) - other).norm() / other.norm()).item() > 0.5  # the check can tell seeds apart


@pytest.mark.parametrize(
    "options",
    [
        {},  # confusion identity loss, HSIC, the adversary on mu_p
        pytest.param(  # the other losses and adversary settings: the slow tier
            {"identity_loss": "reversal", "independence": "xcov", "adv_input": "sample", "adv_steps": 2},
            marks=pytest.mark.slow,
        ),
    ],
)
def test_group_steps_equal_single_steps_in_float64(options):
    """The group's arithmetic, without float32 rounding: every weight and buffer of every seed after 5 generator
    and adversary steps equals its single run's to 1e-7 (measured about 1e-9)."""
    from advae_hub.models._seeds import group_batches
    from advae_hub.train.trainer import _gen_step

    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        cfg = ADVAEConfig(image_size=32, **SMALL, **options)
        alone = []
        for s in range(3):
            torch.manual_seed(s)
            alone.append(ADVAE(ADVAEConfig(image_size=32, **SMALL, **options)).train())
        group = RelationAutoencoder.stack([ADVAE(cfg).train() for _ in alone])
        group.load_state_dict(stack_state([m.state_dict() for m in alone]))

        def opts(m):
            return {
                "gen": torch.optim.Adam(m.generator_parameters(), 2e-3),
                "adv": torch.optim.Adam(m.adversary_parameters(), 2e-3),
            }

        g = torch.Generator().manual_seed(9)
        data = [[[torch.rand(8, 3, 32, 32, generator=g) for _ in range(3)] for _ in alone] for _ in range(5)]
        group_opts, noise = opts(group), NoiseStreams([0, 1, 1002])
        for t, batches in enumerate(data):
            _gen_step(group, group_batches(batches), group_opts, 1, None, step=t, noise=noise)
        for s, (m, noise_seed) in enumerate(zip(alone, (0, 1, 1002))):
            o = opts(m)
            torch.manual_seed(noise_seed)
            for t, batches in enumerate(data):
                _gen_step(m, batches[s], o, 1, None, step=t)
        for m, member in zip(alone, group.split()):
            a, b = m.state_dict(), member.state_dict()
            assert max((a[k] - b[k]).abs().max().item() for k in a if a[k].is_floating_point()) < 1e-7
            assert all(torch.equal(a[k], b[k]) for k in a if not a[k].is_floating_point())  # counters, flags
    finally:
        torch.set_default_dtype(default)


@pytest.mark.slow
def test_group_history_and_checkpoints(grouped_and_alone):
    root, grouped, _ = grouped_and_alone
    group_hist = [json.loads(line) for line in (root / "group" / "history.jsonl").read_text().splitlines()]
    assert len(group_hist) == 6 and len(group_hist[0]["vae"]) == 3  # one value per seed
    assert (root / "group" / "checkpoints").is_dir()
    for g in grouped:
        m = ADVAE.from_pretrained(g)
        assert m.seeds == 1 and m.config.metrics["final_vae"] > 0
        assert (g.parent / "loss_curves.png").stat().st_size > 1000


@pytest.mark.slow
def test_a_group_resumes_where_it_stopped(grouped_and_alone, mini, tmp_path):
    root, grouped, _ = grouped_and_alone
    cfgs = [_cfg(tmp_path / f"seed{s}", s, noise_seed=1002 if s == 2 else None) for s in (0, 1, 2)]
    train_group(
        [_cfg(c.output_dir, c.seed, noise_seed=c.noise_seed, max_steps=4) for c in cfgs],
        dataset=mini,
        group_dir=tmp_path / "group",
    )  # stops at the step-4 checkpoint, as a killed run would have left it
    resumed = train_group(cfgs, dataset=mini, group_dir=tmp_path / "group")
    for a, b in zip(resumed, grouped):
        sa, sb = ADVAE.from_pretrained(a).state_dict(), ADVAE.from_pretrained(b).state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)  # noise streams, optimizers and data order restored


def test_train_with_seeds_writes_one_folder_per_seed(mini, tmp_path):
    cfg = TrainConfig(
        model="dvae",
        recipe="quick",
        batch_size=8,
        max_steps=2,
        seeds=[4, 5],
        model_overrides={"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16},
        output_dir=str(tmp_path),
        progress=False,
    )
    assert train(cfg, dataset=mini) == tmp_path
    for s in (4, 5):
        assert DVAE.from_pretrained(tmp_path / f"seed-{s}" / "model").config.model_type == "dvae"
    # wiring: seed 5's first step in the group saw its own init, batch and noise
    alone = train(
        dataclasses.replace(cfg, seeds=None, seed=5, max_steps=1, output_dir=str(tmp_path / "alone")), dataset=mini
    )
    first_alone = json.loads((alone.parent / "history.json").read_text())[0]
    first_grouped = json.loads((tmp_path / "seed-5" / "history.json").read_text())[0]
    for key in ("vae", "rec_objects", "rec_pair", "kld"):
        assert first_grouped[key] == pytest.approx(first_alone[key], rel=1e-2), key  # bf16 (the quick recipe)
    assert first_grouped["vae"] != pytest.approx(
        json.loads((tmp_path / "seed-4" / "history.json").read_text())[0]["vae"], rel=1e-2
    )


def test_bad_groups_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="differ only in"):
        train_group([_cfg(tmp_path / "a", 0), _cfg(tmp_path / "b", 1, lr=1e-4)], group_dir=tmp_path)
    with pytest.raises(ConfigError, match="distinct"):
        train_group([_cfg(tmp_path / "a", 0), _cfg(tmp_path / "b", 0)], group_dir=tmp_path)
    with pytest.raises(ConfigError, match="leave seed and noise_seed unset"):
        TrainConfig(seeds=[0, 1], noise_seed=3)
    with pytest.raises(ConfigError, match="one config"):
        RelationAutoencoder.stack([ADVAE(ADVAEConfig(**SMALL)), ADVAE(ADVAEConfig(**{**SMALL, "latent_dim": 8}))])


def test_stack_and_split_are_inverse():
    models = []
    for s in range(3):
        torch.manual_seed(s)
        models.append(ADVAE(ADVAEConfig(**SMALL)))
    back = RelationAutoencoder.stack(models).split()
    for m, b in zip(models, back):
        assert all(torch.equal(m.state_dict()[k], b.state_dict()[k]) for k in m.state_dict())
    state = {"w": torch.arange(6.0).view(6, 1), "count": torch.tensor(3)}
    assert torch.equal(stack_state(split_state(state, 3))["w"], state["w"])
    with pytest.raises(ValueError, match="shared"):
        stack_state([{"count": torch.tensor(1)}, {"count": torch.tensor(2)}])


def test_noise_streams_draw_what_each_seed_draws_alone():
    streams = NoiseStreams([7, 8])
    like = torch.empty(0)
    drawn = streams.randn(5, 3, like)
    for k, s in enumerate((7, 8)):
        torch.manual_seed(s)
        assert torch.equal(drawn[:, 3 * k : 3 * (k + 1)], torch.randn_like(torch.empty(5, 3)))

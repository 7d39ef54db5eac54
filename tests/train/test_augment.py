"""Colour-permutation augmentation: one RGB permutation per sample, the same in o_i, o_j and p_ij, drawn from
a stream keyed by (seed, step); switched on through the model config, it changes what the trainer sees."""

import pytest
import torch

from advae_hub import ADVAE
from advae_hub.train import trainer
from advae_hub.train.augment import augmentation_generator, permute_colors
from advae_hub.train.trainer import TrainConfig, train

SMALL = {"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16}


def test_one_permutation_per_sample_shared_by_its_three_crops():
    b = 64
    base = torch.arange(3.0).view(1, 3, 1, 1).expand(b, 3, 4, 4)
    o_i, o_j, p = permute_colors((base, base + 10, base + 20), augmentation_generator(0, 0))
    perm = o_i[:, :, 0, 0].long()
    assert torch.equal(o_j[:, :, 0, 0] - 10, perm.float()) and torch.equal(p[:, :, 0, 0] - 20, perm.float())
    assert torch.equal(perm.sort(dim=1).values, torch.arange(3).expand(b, 3))  # each row a permutation
    assert len({tuple(r) for r in perm.tolist()}) == 6  # all six occur in 64 draws
    again = permute_colors((base,), augmentation_generator(0, 0))[0]
    assert torch.equal(again, o_i) and not torch.equal(permute_colors((base,), augmentation_generator(0, 1))[0], o_i)
    with pytest.raises(ValueError, match="one batch"):
        permute_colors((base, base[:2]), augmentation_generator(0, 0))


def _seen_batches(monkeypatch) -> list:
    seen, real = [], trainer._gen_step

    def spy(model, batch, *a, **k):
        seen.append([t.clone() for t in batch])
        return real(model, batch, *a, **k)

    monkeypatch.setattr(trainer, "_gen_step", spy)
    return seen


@pytest.mark.parametrize("on", [False, True])
def test_the_trainer_permutes_colours_only_when_the_config_says_so(tmp_path, mini, monkeypatch, on):
    seen = _seen_batches(monkeypatch)
    cfg = TrainConfig(
        model="advae",
        recipe="quick",
        batch_size=8,
        epochs=1,
        max_steps=2,
        seed=3,
        progress=False,
        model_overrides={**SMALL, "color_permutation": on},
        output_dir=str(tmp_path / "run"),
    )
    final = train(cfg, dataset=mini)
    assert ADVAE.from_pretrained(final).config.color_permutation is on
    pairs = mini.pairs(ADVAE.from_pretrained(final).transforms(), progress=False)
    n = len(pairs)
    for step, batch in enumerate(seen):  # the batch the loop drew, before and after augmentation
        idx = torch.randperm(n, generator=torch.Generator().manual_seed(3 * 100003 + 0))[step * 8 : (step + 1) * 8]
        plain = pairs.batch(idx)
        want = permute_colors(plain, augmentation_generator(3, step)) if on else plain
        for got, w in zip(batch, want):
            assert torch.equal(got, w)
    if on:  # and the augmentation changed something: some sample's channels were swapped
        assert any(
            not torch.equal(b[2], p)
            for b, p in zip(
                seen,
                [
                    pairs.batch(
                        torch.randperm(n, generator=torch.Generator().manual_seed(300009))[s * 8 : (s + 1) * 8]
                    )[2]
                    for s in range(2)
                ],
            )
        )

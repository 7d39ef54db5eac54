"""Counterfactual renders and the invariance term: the same arrangement rendered again in other colours keeps every
box and mask, and training with ``invariance_weight`` pulls each pair's code towards its counterfactual's."""

import colorsys
import dataclasses

import numpy as np
import pytest
import torch

from advae_hub import ADVAE, load_dataset
from advae_hub.data.registry import DatasetEntry, get_dataset_entry, register_dataset
from advae_hub.data.writer import render_dataset, scene_colors
from advae_hub.errors import ConfigError
from advae_hub.sim.catalog import EXCLUDED_HUES_DEG, counterfactual_colors
from advae_hub.sim.layout import sample_layout, scene_rng
from advae_hub.train import trainer
from advae_hub.train.trainer import TrainConfig, train

from ..helpers import tiny_recipe

SMALL = {"hidden_dims": [8, 16, 16, 32, 32], "latent_dim": 16}
BASE, RECOLORED = "advae-hub/test-cf-base", "advae-hub/test-cf-recolor"


def test_counterfactual_colours_are_a_pure_function_of_seed_and_scene_and_avoid_the_kept_out_hues():
    assert counterfactual_colors(1, 7, 4) == counterfactual_colors(1, 7, 4)
    assert counterfactual_colors(1, 7, 4) != counterfactual_colors(1, 8, 4) != counterfactual_colors(2, 7, 4)
    colors = [c for i in range(200) for c in counterfactual_colors(1, i, 4)]
    hues = [360 * colorsys.rgb_to_hsv(*c[:3])[0] for c in colors]
    for lo, hi in EXCLUDED_HUES_DEG.values():  # rounding to 4 digits moves a hue by far less than 0.1 degree
        assert not any(lo + 0.1 <= h < hi - 0.1 for h in hues)
    assert len({round(h) for h in hues}) > 150  # and they do vary


def test_a_counterfactual_render_keeps_every_mask_and_recolours_only_the_other_objects(renderer):
    cfg = renderer.cfg
    layout = sample_layout(cfg, scene_rng(9, 3))
    plain = renderer.render(layout)
    recipe = dataclasses.replace(tiny_recipe(), scene=dataclasses.replace(cfg, recolor_seed=4))
    cf = renderer.render(layout, scene_colors(recipe, 3))
    np.testing.assert_array_equal(cf.masks, plain.masks)
    np.testing.assert_array_equal(cf.boxes, plain.boxes)
    ref = plain.masks[0]
    assert np.array_equal(cf.image[ref], plain.image[ref])  # the reference keeps its green
    diffs = [  # every other object changes colour (a new colour may happen to lie near the old one)
        np.abs(cf.image[plain.masks[k]].astype(int) - plain.image[plain.masks[k]].astype(int)).mean()
        for k in range(1, len(plain.masks))
    ]
    assert min(diffs) > 3 and max(diffs) > 20, diffs
    again = renderer.render(layout)  # and the next plain render shows the catalog's colours again
    np.testing.assert_array_equal(again.image, plain.image)
    with pytest.raises(ValueError, match="one RGBA per object"):
        renderer.render(layout, scene_colors(recipe, 3)[:2])


@pytest.fixture(scope="module")
def counterfactual_pair(renderer):
    """A 12-scene dataset and its counterfactual render (``recolor_seed``), both rendered once."""
    base = dataclasses.replace(tiny_recipe(), name=BASE)
    recolored = dataclasses.replace(base, name=RECOLORED, scene=dataclasses.replace(base.scene, recolor_seed=3))
    for r in (base, recolored):
        register_dataset(DatasetEntry(r, checksum=None), overwrite=True)
        render_dataset(r.name, renderer=renderer, progress=False)
    return load_dataset(BASE), load_dataset(RECOLORED)


def test_the_counterfactual_dataset_has_the_geometry_and_checksum_of_its_base_and_other_pixels(counterfactual_pair):
    base, cf = counterfactual_pair
    assert base.manifest["checksum"] == cf.manifest["checksum"]
    for k, v in base.geometry().items():
        np.testing.assert_array_equal(v, cf.geometry()[k])
    p, q = base.pairs(progress=False), cf.pairs(progress=False)
    assert len(p) == len(q) and not torch.equal(p.batch(torch.arange(8))[2], q.batch(torch.arange(8))[2])
    # the recipe's fingerprint says which is which, and a recipe without recolor_seed keeps its old fingerprint
    assert "recolor_seed" not in base.manifest["recipe"]["scene"]
    assert cf.manifest["recipe"]["scene"]["recolor_seed"] == 3
    assert "recolor_seed" not in get_dataset_entry("advae-hub/tabletop-relations-random").recipe.to_dict()["scene"]


def _cfg(tmp_path, weight: float, counterfactual: str | None = RECOLORED, steps: int = 24, **kw) -> TrainConfig:
    return TrainConfig(
        model="advae",
        recipe="quick",
        dataset=BASE,
        counterfactual=counterfactual,
        batch_size=8,
        epochs=40,
        max_steps=steps,
        seed=2,
        progress=False,
        precision="fp32",
        model_overrides={**SMALL, "invariance_weight": weight},
        output_dir=str(tmp_path / f"w{weight}"),
        **kw,
    )


def _invariance(model, base, cf) -> float:
    """The trained codes' normalised distance between each pair and its counterfactual, on every pair."""
    p, q = base.pairs(model.transforms(), progress=False), cf.pairs(model.transforms(), progress=False)
    idx = torch.arange(len(p))
    mu, mu_cf = model.eval().embed_pairs(p.batch(idx)[2]), model.embed_pairs(q.batch(idx)[2])
    return float((mu - mu_cf).pow(2).mean() / mu.var(dim=0).mean())


def test_the_invariance_term_pulls_pair_codes_towards_their_counterfactuals_and_only_when_on(
    tmp_path, counterfactual_pair, monkeypatch
):
    base, cf = counterfactual_pair
    seen, real = [], trainer._gen_step

    def spy(model, batch, *a, **k):
        seen.append(len(batch))
        return real(model, batch, *a, **k)

    monkeypatch.setattr(trainer, "_gen_step", spy)
    off = ADVAE.from_pretrained(train(_cfg(tmp_path, 0.0, counterfactual=None)))
    assert set(seen) == {3}  # without the term, no counterfactual crops are drawn
    seen.clear()
    on = ADVAE.from_pretrained(train(_cfg(tmp_path, 10.0)))
    assert set(seen) == {4}
    assert on.config.counterfactual_dataset == f"{RECOLORED}@v1.0" and off.config.counterfactual_dataset is None
    d_off, d_on = _invariance(off, base, cf), _invariance(on, base, cf)
    assert d_on < 0.5 * d_off, (d_on, d_off)


def test_the_invariance_term_refuses_missing_unused_or_mismatched_counterfactuals(tmp_path, counterfactual_pair, mini):
    with pytest.raises(ConfigError, match="counterfactual render: pass counterfactual="):
        train(_cfg(tmp_path, 1.0, counterfactual=None))
    with pytest.raises(ConfigError, match="read by the invariance term only"):
        train(_cfg(tmp_path, 0.0))
    with pytest.raises(ConfigError, match="no counterfactual render of"):
        train(_cfg(tmp_path, 1.0, counterfactual=mini.name))


def test_the_invariance_loss_is_zero_for_identical_renders_and_per_seed_in_a_group():
    torch.manual_seed(0)
    model, second = ADVAE(**SMALL).train(), ADVAE(**SMALL).train()
    group = ADVAE.stack([model, second])
    x, other = torch.rand(6, 3, 64, 64), torch.rand(6, 3, 64, 64)
    with torch.no_grad():
        out = model(x, x, x, sample=False)
        assert float(model.invariance_loss(out, x)) == pytest.approx(0.0, abs=1e-6)
        assert float(model.invariance_loss(out, other)) > 0.1
        gx = torch.cat([x, x], dim=1)
        per_seed = group.invariance_loss(group(gx, gx, gx, sample=False), torch.cat([other, x], dim=1))
    assert per_seed.shape == (2,) and float(per_seed[1]) == pytest.approx(0.0, abs=1e-6) and float(per_seed[0]) > 0.1

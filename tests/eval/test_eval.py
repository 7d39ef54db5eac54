"""Evaluation: the splits of Table 2, the relation-selection head, the baselines, the probes, and a tiny
end-to-end run through evaluate() and reproduce()."""

import json

import numpy as np
import pytest
import torch

from advae_hub.data.splits import PAPER_CONDITIONS, make_split
from advae_hub.errors import ConfigError
from advae_hub.eval import features as F
from advae_hub.eval.evaluate import EvalConfig, evaluate, random_init_group
from advae_hub.eval.probes import fresh_adversary_error, identity_leakage, knn_relation_probe, variance_explained
from advae_hub.eval.selection import (
    FitConfig,
    RelationSelectionHead,
    finetuned_selector,
    fit_frozen_heads,
    fit_selector,
    frozen_selector,
    selection_accuracy,
)
from advae_hub.models import ADVAE, VAE
from advae_hub.sim.catalog import novel_catalog
from advae_hub.utils.amp import choose_precision
from advae_hub.utils.hardware import cpu_kind

NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}


@pytest.fixture(scope="module")
def pairs(mini):
    return mini.pairs(progress=False)


@pytest.mark.parametrize("cond", [0, 1, 2])
def test_no_test_object_is_ever_a_training_target(mini, pairs, cond):
    _, ids = F.scene_targets(pairs, "top")
    sp = make_split(ids, mini.catalog, PAPER_CONDITIONS[cond], seed=0)
    assert not set(sp.train) & set(sp.test) and not set(sp.val) & set(sp.test) and not set(sp.train) & set(sp.val)
    train_ids, test_ids = PAPER_CONDITIONS[cond].catalog_ids(mini.catalog)
    assert set(ids[sp.train]) | set(ids[sp.val]) <= set(train_ids)
    assert set(ids[sp.test]) <= set(test_ids)
    if cond:
        assert not set(ids[np.concatenate([sp.train, sp.val])]) & set(ids[sp.test])
        names = {mini.catalog.objects[i].name for i in ids[sp.test]}
        assert names == set(PAPER_CONDITIONS[cond].test_objects)
    else:
        assert len(sp.test) == round(0.2 * len(ids))


def test_conditions_name_missing_objects_of_a_user_catalog():
    with pytest.raises(KeyError, match="condition 1 .*lacks"):
        make_split(np.array([1, 2, 3]), novel_catalog(), PAPER_CONDITIONS[1])


def test_scene_targets_match_the_geometry(mini, pairs):
    pos, ids = F.scene_targets(pairs, "top")
    g = mini.geometry()
    want = g["relation.target"][:, 2] - 1  # RELATIONS = (left, right, top, bottom)
    assert np.array_equal(pos, want)
    assert np.array_equal(ids, g["objects.catalog_id"][np.arange(len(pos)), want + 1])
    with pytest.raises(ValueError, match="unknown relation"):
        F.scene_targets(pairs, "above")


def test_head_scores_objects_independently_of_their_number():
    torch.manual_seed(0)
    head = RelationSelectionHead(5)
    for n in (2, 4, 7):
        x = torch.randn(3, n, 5)
        e = head(x)
        assert e.shape == (3, n)
        perm = torch.randperm(n)
        assert torch.allclose(head(x[:, perm]), e[:, perm])  # one object at a time: permutation equivariant


def test_displacement_baseline_learns_top_of(mini, pairs):
    disp = F.per_scene(F.displacement_features(pairs), pairs)
    g = mini.geometry()
    c = g["objects.pixel_center"]
    assert np.allclose(disp, c[:, 1:] - c[:, :1])
    targets, ids = F.scene_targets(pairs, "top")
    sp = make_split(ids, mini.catalog, PAPER_CONDITIONS[1], seed=0)
    x = lambda r: torch.as_tensor(disp[r])  # noqa: E731
    head, info = fit_selector(frozen_selector(disp, sp.train, 0), x, targets, sp.train, sp.val, FitConfig(epochs=40), 0)
    # Displacement carries no identity, so it generalises to the unseen objects of condition 1 (paper: 99.4 %).
    assert selection_accuracy(head, x, targets, sp.test) > 0.85
    assert max(info["val_curve"]) == info["val_accuracy"]


def test_finetuning_trains_a_copy_of_the_encoder(mini, pairs):
    torch.manual_seed(0)
    model = ADVAE(**NARROW).eval()
    before = {k: v.clone() for k, v in model.pair_encoder.state_dict().items()}
    targets, ids = F.scene_targets(pairs, "top")
    sp = make_split(ids, mini.catalog, PAPER_CONDITIONS[0], seed=0, max_train=32)
    crops = lambda r: pairs.pair_crops[torch.as_tensor(r)].float() / 255  # noqa: E731
    ft, _ = fit_selector(
        finetuned_selector(model.pair_encoder, 16, 0),
        crops,
        targets,
        sp.train,
        sp.val,
        FitConfig(epochs=1, batch_scenes=8),
        0,
    )
    assert any(not torch.equal(before[k], v) for k, v in ft.encoder.state_dict().items() if k.endswith("weight"))
    assert all(torch.equal(before[k], v) for k, v in model.pair_encoder.state_dict().items())


@pytest.mark.slow
def test_random_init_baseline_is_batchnorm_calibrated(pairs):
    (m,) = random_init_group(pairs, 1, config=ADVAE(**NARROW).config)
    bn = m.pair_encoder.features[1]
    assert m.config.hidden_dims == NARROW["hidden_dims"]
    assert not torch.allclose(bn.running_mean, torch.zeros_like(bn.running_mean))
    assert bn.num_batches_tracked > 0


@pytest.mark.slow
def test_probes_separate_identity_from_noise():
    rng = np.random.default_rng(0)
    ids = rng.integers(1, 5, 800)
    objects = torch.rand(4, 3, 16, 16)[torch.as_tensor(ids - 1)]
    identity = np.eye(5)[ids] + 0.05 * rng.normal(size=(800, 5))
    noise = rng.normal(size=(800, 5))
    tr, te = np.arange(400), np.arange(400, 800)
    assert variance_explained(identity, ids) > 0.9 and variance_explained(noise, ids) < 0.05
    leak, clean = (identity_leakage(f, ids, objects, tr, te, seed=0) for f in (identity, noise))
    assert leak["knn_accuracy"] > 0.95 and clean["knn_accuracy"] < 0.4
    assert leak["mlp_accuracy"] > 0.95 and clean["mlp_accuracy"] < 0.4
    assert leak["fresh_adversary_relative_error"] < 0.2 < 0.9 < clean["fresh_adversary_relative_error"]
    assert fresh_adversary_error(noise, objects, tr, te, seed=0, steps=50)["blind_mse"] > 0


def test_knn_probe_and_its_control_task_tell_relation_from_identity():
    rng = np.random.default_rng(1)
    n = 1200
    axis = rng.integers(0, 2, n)
    relation = np.where(axis == 1, rng.choice([2, 3], n), rng.choice([0, 1], n))
    ids = rng.integers(1, 5, n)
    relational = np.stack([relation == 2, relation == 0], 1).astype(float) + 0.1 * rng.normal(size=(n, 2))
    memorising = np.concatenate([relational, 3 * np.eye(5)[ids]], 1)  # the relation and the object's identity
    clean, leaky = (
        knn_relation_probe(f, relation, axis, seed=0, n_train=400, catalog_id=ids) for f in (relational, memorising)
    )
    for t in ("top_bottom", "left_right"):
        assert clean[t]["accuracy"] > 0.95 and leaky[t]["accuracy"] > 0.95
        # the control label is a function of (object, relation): only identity-carrying features fit it
        assert leaky[t]["control_accuracy"] > 0.95 and clean[t]["control_accuracy"] < 0.8
        assert clean[t]["selectivity"] > leaky[t]["selectivity"] + 0.15
    small = knn_relation_probe(relational[:300], relation[:300], axis[:300], seed=0, n_train=400)
    assert small["top_bottom"]["n_train"] < 400  # adapts to a small dataset instead of failing
    with pytest.raises(ValueError, match="bigger dataset"):
        knn_relation_probe(relational[:20], relation[:20], axis[:20], seed=0, n_train=400)


@pytest.mark.slow
def test_mlp_attacker_reads_identity_a_linear_probe_misses():
    from advae_hub.eval.probes import linear_probe, mlp_probe

    rng = np.random.default_rng(0)
    n = 1600
    ids = rng.integers(0, 4, n)
    angle = rng.uniform(0, 2 * np.pi, n)
    radius = 1.0 + ids + 0.1 * rng.normal(size=n)  # identity on concentric rings: no linear boundary
    x = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1).astype(np.float32)
    tr, te = np.arange(800), np.arange(800, n)
    assert mlp_probe(x, ids, tr, te, seed=0) > linear_probe(x, ids, tr, te) + 0.2


@pytest.mark.slow
def test_evaluate_end_to_end_writes_report(tmp_path, mini):
    torch.manual_seed(0)
    groups = {"vae": [VAE(**NARROW), VAE(**NARROW)], "advae": [ADVAE(**NARROW), ADVAE(**NARROW)]}
    cfg = EvalConfig(
        dataset=mini.name,
        output_dir=str(tmp_path),
        max_train_scenes=40,
        max_test_scenes=40,
        head=FitConfig(epochs=3),
        head_seeds=(5, 6),
        finetune_fit=FitConfig(epochs=1, batch_scenes=16),
        finetune_labels=("advae",),
        comparisons=(("advae", "vae"),),
        noise_pair=("vae", "advae"),
        target_variants=(("advae", "vae"),),
        knn_train_per_type=100,
        probe_pairs=200,
        tsne_arrangements=10,
        progress=False,
    )
    results = evaluate(groups, cfg, dataset=mini)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["selection"].keys() == results["selection"].keys()
    assert set(results["selection"]) == {
        "displacement/frozen",
        "vae/frozen",
        "advae/frozen",
        "advae/finetuned",
        "pixels/frozen",
    }
    row = results["selection"]["advae/frozen"]["1"]
    assert len(row["values"]) == 2 and len(row["head_values"]) == 2 and len(row["head_values"][0]) == 2
    assert row["values"][0] == pytest.approx(np.mean(row["head_values"][0]))  # head seeds averaged per encoder
    assert row["ci95"][0] <= row["mean"] <= row["ci95"][1]
    # three epochs of the head on 40 scenes already lift displacement far above chance (25 %, four objects)
    assert results["selection"]["displacement/frozen"]["0"]["mean"] > 0.6
    assert results["leakage"]["advae"]["knn_accuracy"]["n_seeds"] == 2
    assert results["leakage"]["displacement"]["mlp_accuracy"]["mean"] < 0.45  # the floor carries no identity
    assert results["leakage"]["raw_pixels"]["mlp_accuracy"]["mean"] > 0.9  # the ceiling carries all of it
    d = results["paired"]["advae - vae"]["conditions 1-2 (mean)"]
    want = np.mean(
        [
            (a1 + a2) / 2 - (b1 + b2) / 2
            for a1, a2, b1, b2 in zip(
                results["selection"]["advae/frozen"]["1"]["values"],
                results["selection"]["advae/frozen"]["2"]["values"],
                results["selection"]["vae/frozen"]["1"]["values"],
                results["selection"]["vae/frozen"]["2"]["values"],
            )
        ]
    )
    assert d["mean"] == pytest.approx(want) and "inside_noise_floor" in d
    assert {r["met"] for r in results["targets"][0]["rows"]} == {False}  # untrained encoders meet no target
    report = (tmp_path / "report.md").read_text()
    assert "{99.5}" in report and "ADVAE (frozen)" in report and "{66.0}" in report  # the paper's figures beside ours
    assert "Noise floor" in report and "Targets of the identity issue" in report
    for png in ("tsne.png", "selection.png", "leakage_vs_selection.png"):
        assert (tmp_path / png).stat().st_size > 10_000


def test_evaluation_refuses_the_encoders_training_scenes(mini):
    m = VAE(**NARROW)
    m.config.dataset, m.config.dataset_version = mini.name, mini.version
    with pytest.raises(ValueError, match="trained on .*being evaluated"):
        evaluate({"vae": [m]}, EvalConfig(dataset=mini.name, progress=False), dataset=mini)


@pytest.mark.slow
def test_reproduce_chains_train_and_eval(tmp_path, mini, renderer, monkeypatch):
    import dataclasses

    from advae_hub import load_dataset
    from advae_hub import reproduce as rp
    from advae_hub.data.registry import DatasetEntry, get_dataset_entry, register_dataset
    from advae_hub.data.writer import render_dataset

    from ..helpers import tiny_recipe

    # Encoders train on a small set of their own and are evaluated on the mini set's other arrangements.
    train_recipe = dataclasses.replace(
        tiny_recipe(n_scenes=24, chunk_size=12, seed=77), name="advae-hub/test-reproduce-train"
    )
    register_dataset(DatasetEntry(train_recipe, checksum=None), overwrite=True)
    render_dataset(train_recipe.name, renderer=renderer, progress=False)
    # The invariant variant trains on a set of its own: 12 randomised arrangements and their counterfactual render.
    own = dataclasses.replace(
        get_dataset_entry(rp.RANDOM_OBJECTS).recipe, name="advae-hub/test-reproduce-random", n_scenes=12, chunk_size=12
    )
    own_cf = dataclasses.replace(
        own, name="advae-hub/test-reproduce-random-recolor", scene=dataclasses.replace(own.scene, recolor_seed=1)
    )
    for r in (own, own_cf):
        register_dataset(DatasetEntry(r, checksum=None), overwrite=True)
        render_dataset(r.name, progress=False)  # its own renderer: another catalog than the mini set's
    invariant = dataclasses.replace(rp.VARIANTS[rp.BEST_VARIANT], dataset=own.name, counterfactual=own_cf.name)
    monkeypatch.setitem(rp.VARIANTS, rp.BEST_VARIANT, invariant)
    tiny = rp.ReproduceRecipe(
        "tiny",
        "quick",
        1,
        2,
        train_recipe.name,
        EvalConfig(
            dataset=mini.name,
            max_train_scenes=30,
            max_test_scenes=30,
            finetune=False,
            head=FitConfig(epochs=2),
            head_seeds=(1, 2),
            knn_train_per_type=100,
            probe_pairs=100,
            tsne_arrangements=5,
        ),
        model_overrides=dict(NARROW),
        train_overrides={"max_steps": 2, "batch_size": 8},
    )
    monkeypatch.setitem(rp.REPRODUCE_RECIPES, "tiny", tiny)
    results = rp.reproduce("tiny", tmp_path, progress=False)
    assert set(results["meta"]["groups"]) == {*rp.VARIANTS, "pixels"}
    best = ADVAE.from_pretrained(tmp_path / "train" / f"{rp.BEST_VARIANT}-seed1" / "model")
    assert (
        best.config.invariance_weight == rp.APPEARANCE_INVARIANCE["invariance_weight"]
        and best.config.hidden_dims == NARROW["hidden_dims"]
    )
    # on its own set and counterfactual, for the recipe's steps (the other variants' budget, here max_steps)
    assert (best.config.dataset, best.config.counterfactual_dataset) == (own.name, f"{own_cf.name}@{own_cf.version}")
    assert len(json.loads((tmp_path / "train" / f"{rp.BEST_VARIANT}-seed1" / "history.json").read_text())) == 2
    assert set(results["paired"]) == {f"{a} - {b}" for a, b in rp.COMPARISONS}
    assert results["noise_floor"]["pair"] == list(rp.NOISE_PAIR)
    report = (tmp_path / "eval" / "report.md").read_text()
    assert "Noise floor" in report and "Paired differences" in report
    # which arithmetic made the figures, and on which CPU kind (bf16 and fp32 give different tables)
    assert results["meta"]["precision"]["head"] == choose_precision("auto").to_dict()
    assert results["meta"]["cpu"]["label"] == cpu_kind().label and "Precision: head " in report
    mtime = (tmp_path / "train" / "vae-seed0" / "model" / "model.safetensors").stat().st_mtime
    rp.reproduce("tiny", tmp_path, progress=False)  # finished models are reused, not retrained
    assert (tmp_path / "train" / "vae-seed0" / "model" / "model.safetensors").stat().st_mtime == mtime
    assert load_dataset(train_recipe.name).name == train_recipe.name
    # Seed groups (the default on a GPU): each variant's seeds train together, and land where single runs land.
    grouped = rp.train_encoders("tiny", tmp_path / "grouped", progress=False, seed_groups=True)
    assert list(grouped) == [(label, seed) for seed in (0, 1) for label in rp.VARIANTS]  # reproduce's order
    for label in rp.VARIANTS:
        assert (tmp_path / "grouped" / "train" / f"{label}-group" / "checkpoints").is_dir()
        for seed in (0, 1):
            alone = json.loads((tmp_path / "train" / f"{label}-seed{seed}" / "history.json").read_text())
            together = json.loads((tmp_path / "grouped" / "train" / f"{label}-seed{seed}" / "history.json").read_text())
            assert together[0]["vae"] == pytest.approx(alone[0]["vae"], rel=1e-2)  # same init, batch and noise (bf16)


def test_conditions_come_from_the_dataset():
    from advae_hub.data.splits import Condition, dataset_conditions
    from advae_hub.sim.catalog import paper_catalog

    assert sorted(dataset_conditions(paper_catalog())) == [0, 1, 2]
    assert sorted(dataset_conditions(novel_catalog())) == [0]  # the paper's 1 and 2 name objects it lacks
    own = Condition(3, ("orange_sphere", "purple_cylinder"), ("cyan_slab", "white_cube"))
    assert dataset_conditions(novel_catalog(), (own,)) == {0: PAPER_CONDITIONS[0], 3: own}
    with pytest.raises(KeyError, match="lacks"):
        dataset_conditions(novel_catalog(), (Condition(4, ("red_cube",), ("white_cube",)),))


def _tiny_copy(base: str, name: str):
    """24 arrangements of a registered dataset's catalog, rendered under ``name``."""
    import dataclasses

    from advae_hub import load_dataset
    from advae_hub.data.registry import DatasetEntry, get_dataset_entry, register_dataset
    from advae_hub.data.writer import render_dataset

    recipe = dataclasses.replace(get_dataset_entry(base).recipe, name=name, n_scenes=24, chunk_size=12, seed=5)
    register_dataset(DatasetEntry(recipe, checksum=None), overwrite=True)
    render_dataset(recipe.name, progress=False)
    return load_dataset(recipe.name)


@pytest.fixture(scope="module")
def tiny_novel(mini):
    """24 arrangements of the novel catalog (unseen shapes and colours)."""
    return _tiny_copy("advae-hub/tabletop-relations-novel", "advae-hub/test-novel-tiny")


@pytest.mark.slow
def test_transfer_to_unseen_shapes_frozen_and_adapted(tmp_path, mini, tiny_novel, tiny_meshes):
    from advae_hub.eval.transfer import TransferSet

    t = TransferSet.build(tiny_novel, "top", seed=0)
    assert not set(t.test) & set(t.adapt) and sorted([*t.test, *t.adapt]) == list(
        range(24)
    )  # adapt never on test scenes
    torch.manual_seed(0)
    m = ADVAE(**NARROW)
    m.config.recipe = "quick"
    adapted = t.adapted(m, seed=0, epochs=1)
    assert adapted.config.dataset == tiny_novel.name  # fine-tuned, without labels, on the novel set
    assert not torch.equal(adapted.pair_encoder.fc_mu.weight, m.pair_encoder.fc_mu.weight)
    cfg = EvalConfig(
        dataset=mini.name,
        output_dir=str(tmp_path),
        conditions=(0,),
        max_train_scenes=60,
        max_test_scenes=40,
        head=FitConfig(epochs=3),
        head_seeds=(5,),
        finetune=False,
        knn_train_per_type=100,
        probe_pairs=200,
        tsne_arrangements=10,
        transfer_datasets=(tiny_novel.name, tiny_meshes.name),
        transfer_adapt_epochs=1,
        progress=False,
    )
    results = evaluate({"advae": [m]}, cfg, dataset=mini)
    keys = [f"{tiny_novel.name}@v1.0", f"{tiny_meshes.name}@v1.0"]
    assert list(results["transfer"]) == keys  # one section per held-out set, in the config's order
    report = (tmp_path / "report.md").read_text()
    sections = report.split("## Transfer to unseen shapes")[1:]
    assert len(sections) == 2
    for key, section in zip(keys, sections):
        tr = results["transfer"][key]
        assert set(tr["rows"]) == {"displacement/frozen", "advae/frozen", "advae/adapted", "pixels/frozen"}
        assert tr["test_scenes"] == 12 and tr["adapt_scenes"] == 12 and tr["dataset"] == key
        # box geometry transfers to any shape: far above the 25 % of a guess among four objects
        assert tr["rows"]["displacement/frozen"]["mean"] > 0.5
        assert f"tested on {key}" in section.splitlines()[0]
        rows = [line for line in section.split("## ")[0].splitlines() if line.startswith("| ") and "---" not in line]
        assert [r.split(" | ")[0] for r in rows[1:]] == ["| Displacement", "| ADVAE", "| Pixels"]
        assert rows[3].endswith("| - |")  # the untrained baseline is not adapted
    # the two sets are scored apart: their frozen rows differ
    assert results["transfer"][keys[0]]["rows"]["advae/frozen"] != results["transfer"][keys[1]]["rows"]["advae/frozen"]
    assert "Too small for a reliable figure" in report  # 12 novel test scenes, flagged


@pytest.fixture(scope="module")
def tiny_meshes(mini):
    """24 arrangements of the built-in mesh transfer set's catalog (OBJ meshes in held-out colours)."""
    return _tiny_copy("advae-hub/tabletop-relations-meshes", "advae-hub/test-meshes-tiny")


@pytest.mark.slow
def test_unknown_conditions_are_refused_with_the_available_ones(mini, tiny_novel):
    with pytest.raises(ValueError, match=r"conditions \[1\] are not defined .*it has \[0\]"):
        evaluate(
            {"vae": [VAE(**NARROW)]},
            EvalConfig(dataset=tiny_novel.name, conditions=(0, 1), progress=False),
            dataset=tiny_novel,
        )


@pytest.mark.slow
def test_no_paper_figures_beside_another_catalog(tmp_path, tiny_novel):
    cfg = EvalConfig(
        dataset=tiny_novel.name,
        output_dir=str(tmp_path),
        max_train_scenes=30,
        max_test_scenes=30,
        head=FitConfig(epochs=2),
        head_seeds=(5,),
        finetune=False,
        knn_train_per_type=20,
        probe_pairs=40,
        tsne_arrangements=5,
        progress=False,
    )
    results = evaluate({"vae": [VAE(**NARROW)]}, cfg, dataset=tiny_novel)
    assert results["meta"]["paper_comparable"] is False and list(results["splits"]) == ["0"]
    report = (tmp_path / "report.md").read_text()
    assert "{99.5}" not in report and "{-}" not in report and "follows in braces" not in report


def _identity_features(n_problems: int, n: int = 600, seed: int = 0):
    """Features whose first columns carry the object id with problem-dependent strength (so problems differ)."""
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, 4, n)
    x = rng.normal(size=(n_problems, n, 16)).astype(np.float32)
    for e in range(n_problems):
        x[e, :, :4] += (0.5 + e) * np.eye(4, dtype=np.float32)[ids]
    return x, ids, np.arange(n // 2), np.arange(n // 2, n)


def test_linear_probes_reach_scikit_learns_optimum_together_or_alone():
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from advae_hub.eval.probes import linear_probe, linear_probes

    x, ids, tr, te = _identity_features(3)
    together = linear_probes(x, ids, tr, te)
    for e in range(3):
        alone = linear_probe(x[e], ids, tr, te)
        sk = (
            make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
            .fit(x[e][tr], ids[tr])
            .score(x[e][te], ids[te])
        )
        assert abs(together[e] - alone) <= 1 / len(te) and abs(alone - sk) <= 2 / len(te)
    assert together[0] < together[2]  # the problems really are different ones


def test_batched_attackers_follow_the_trajectory_each_would_follow_alone():
    from advae_hub.eval.probes import fresh_adversary_error, fresh_adversary_errors, mlp_probe, mlp_probes

    x, ids, tr, te = _identity_features(3)
    objects = torch.rand(4, 3, 16, 16)[torch.as_tensor(ids)]
    seeds = [3, 4, 5]
    mlp = mlp_probes(x, ids, tr, te, seeds, steps=40, precision="fp32")
    adv = fresh_adversary_errors(x, objects, tr, te, seeds, steps=40, precision="fp32")
    for e, s in enumerate(seeds):
        assert abs(mlp[e] - mlp_probe(x[e], ids, tr, te, s, steps=40, precision="fp32")) <= 1 / len(te)
        alone = fresh_adversary_error(x[e], objects, tr, te, s, steps=40, precision="fp32")
        assert adv[e]["adversary_mse"] == pytest.approx(alone["adversary_mse"], rel=1e-4)
    # different seeds and features give different attackers: a batch that shared weights would not
    assert len({round(a["adversary_mse"], 6) for a in adv}) == 3
    assert fresh_adversary_error(x[0], objects, tr, te, 4, steps=40, precision="fp32")[
        "adversary_mse"
    ] != pytest.approx(adv[0]["adversary_mse"], rel=1e-4)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_frozen_heads_of_several_feature_sets_train_as_they_would_alone(precision):
    from advae_hub.data.splits import SceneSplit

    rng = np.random.default_rng(2)
    targets = rng.integers(0, 4, 200)
    feats = rng.normal(size=(2, 200, 4, 8)).astype(np.float32)
    feats[0, np.arange(200), targets, 0] += 3.0  # feature set 0 marks the target, set 1 is noise
    sp = SceneSplit(np.arange(100), np.arange(100, 140), np.arange(140, 200))
    cfg = FitConfig(epochs=4, precision=precision)
    together = fit_frozen_heads(feats, targets, [sp] * 4, [1, 2, 1, 2], cfg, feature_index=[0, 0, 1, 1])
    # fp32: the same arithmetic; bf16: products rounded to 8 bits, so one scene may flip
    tol = 1e-9 if precision == "fp32" else 1 / 40
    for f in range(2):
        alone = fit_frozen_heads(feats[f], targets, [sp] * 2, [1, 2], cfg)
        np.testing.assert_allclose(together["test"][2 * f : 2 * f + 2], alone["test"], atol=tol)
        np.testing.assert_allclose(together["val"][2 * f : 2 * f + 2], alone["val"], atol=tol)
    assert together["test"][:2].min() > 0.9 > 0.5 > together["test"][2:].max()


def test_probe_settings_reject_bad_values():
    from advae_hub.eval.probes import AttackerConfig

    with pytest.raises(ConfigError, match="precision"):
        FitConfig(precision="fp16")
    with pytest.raises(ConfigError, match="precision"):
        AttackerConfig(precision="int8")
    with pytest.raises(ConfigError, match=">= 1"):
        AttackerConfig(fresh_steps=0)


def test_transfer_datasets_reject_a_bare_string_and_repeats():
    with pytest.raises(ConfigError, match=r"pass \('advae-hub/tabletop-relations-novel',\)"):
        EvalConfig(transfer_datasets="advae-hub/tabletop-relations-novel")
    with pytest.raises(ConfigError, match="twice"):
        EvalConfig(transfer_datasets=("advae-hub/tabletop-relations-novel",) * 2)

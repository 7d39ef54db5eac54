"""The policy study's bookkeeping (advae_hub.studies.policy_study, ``advae-hub study policy``): pooled counts,
per-relation cells, wrong-pick bias, and a tiny study end to end."""

from pathlib import Path

import pytest
from scipy.stats import binomtest

from advae_hub.cli import main
from advae_hub.studies import policy_study

NAMES = ["green_cube", "red_cube", "blue_cylinder", "yellow_prism", "pink_half_sphere"]
TRAINING = {"blue_cylinder", "pink_half_sphere"}  # condition 1


@pytest.fixture(scope="module")
def study():
    return policy_study


def _run_study(args: list[str]) -> None:
    """The study from the command line (the flags of scripts/policy_study.py)."""
    assert main(["study", "policy", *args]) == 0


def _report(rollouts):
    picks = [x["selected"] == x["target"] for x in rollouts if x["selected"] is not None]
    return {
        "success_rate": sum(x["success"] for x in rollouts) / len(rollouts),
        "closed_on_target_rate": 0.5,
        "median_reach_error_m": 0.02,
        "head_selection_accuracy": sum(picks) / len(picks) if picks else None,
        "rollouts": rollouts,
    }


def _rollouts(successes, relation_cycle=("left", "right", "top", "bottom"), selected=None):
    return [
        dict(
            relation=relation_cycle[i % 4],
            target=1,
            selected=selected,
            success=bool(ok),
            lifted=[1] if ok else [],
            reach_error_m=0.01,
            closed_on=1,
            objects=NAMES,
        )
        for i, ok in enumerate(successes)
    ]


def test_study_rows_and_report(study):
    # (relation, target, head's pick, success): two wrong picks, one of them a training object (blue cylinder).
    relation = [
        dict(
            relation=r,
            target=t,
            selected=s,
            success=ok,
            lifted=[t] if ok else [],
            reach_error_m=0.01,
            closed_on=s,
            objects=NAMES,
        )
        for r, t, s, ok in (("left", 3, 2, False), ("right", 1, 1, True), ("top", 3, 1, False), ("bottom", 1, 1, False))
    ]
    pixels = [dict(x, selected=None, success=x["relation"] == "top") for x in relation]
    rows = [
        study.run_row(1, 0, "relation", "unseen", _report(relation), TRAINING),
        study.run_row(1, 0, "pixels", "unseen", _report(pixels), TRAINING),
    ]
    rel = rows[0]
    assert (rel["successes"], rel["n_rollouts"], rel["wrong_picks"], rel["wrong_picks_of_training_objects"]) == (
        1,
        4,
        2,
        1,
    )
    assert rel["outcomes"] == [0, 1, 0, 0]
    # Each wrong pick had red cube, blue cylinder and pink half-sphere to err to: 2 of 3 are training objects.
    assert rel["wrong_pick_chance"] == pytest.approx(4 / 3)

    def rates(row, relation):
        return {k: row["per_relation"][relation][k] for k in ("success_rate", "head_selection_accuracy")}

    assert rates(rel, "right") == {"success_rate": 1.0, "head_selection_accuracy": 1.0}
    assert rates(rows[1], "top") == {"success_rate": 1.0, "head_selection_accuracy": None}
    text = study.report(rows, "# test")
    assert "| 0 / 0 | 100 / 100 | 0 / 0 | 0 / 100 | 1 / 1.3 / 2 |" in text


def test_summary_pairs_by_seed_and_layout_and_corrects_for_every_comparison(study):
    from scipy.stats import binomtest

    from advae_hub.eval.stats import holm, layout_paired_test

    rows = []
    for seed in (0, 1, 2):
        # the relation policy lifts the object on layouts 0-9 of each seed, pixels-only on layouts 8-11
        rel = [i < 10 for i in range(16)]
        pix = [8 <= i < 12 for i in range(16)]
        rows.append(study.run_row(1, seed, "relation", "unseen", _report(_rollouts(rel, selected=1)), TRAINING))
        rows.append(study.run_row(1, seed, "pixels", "unseen", _report(_rollouts(pix)), TRAINING))
        rows.append(study.run_row(1, seed, "oracle", "unseen", _report(_rollouts([True] * 16, selected=1)), TRAINING))
    rows.append(study.run_row(1, 0, "relation", "seen", _report(_rollouts([True] * 16, selected=1)), TRAINING))
    summary = study.summarize_study(rows)
    get = {(r["split"], r["variant"]): r for r in summary}
    rel = get["unseen", "relation"]
    assert (rel["successes"], rel["rollouts"], rel["seeds"]) == (30, 48, [0, 1, 2])
    ci = binomtest(30, 48).proportion_ci(method="wilson")
    assert rel["wilson95"] == [pytest.approx(ci.low), pytest.approx(ci.high)]
    assert rel["per_seed_std"] == pytest.approx(0.0)
    assert rel["diff_vs_pixels"] == pytest.approx((30 - 12) / 48)
    assert rel["diff_ci95"][0] < rel["diff_vs_pixels"] < rel["diff_ci95"][1]
    a = [int(i < 10) for i in range(16)] * 3
    b = [int(8 <= i < 12) for i in range(16)] * 3
    assert rel["p_vs_pixels"] == pytest.approx(layout_paired_test(a, b))  # paired by (seed, layout)
    ps = [r["p_vs_pixels"] for r in summary]
    assert sum(p is not None for p in ps) == 2  # relation and oracle on unseen; seen has no pixels row to pair with
    assert [r["p_vs_pixels_holm"] for r in summary] == holm(ps)
    assert get["seen", "relation"]["p_vs_pixels"] is None and get["unseen", "pixels"]["p_vs_pixels"] is None
    for r in summary:  # the fields summary.json promises
        assert {
            "condition",
            "split",
            "variant",
            "successes",
            "rollouts",
            "layouts",
            "seeds",
            "wilson95",
            "p_vs_pixels",
            "family",
            "action_space",
            "per_object",
        } <= set(r)
        assert sum(v["rollouts"] for v in r["per_object"].values()) == r["rollouts"]
    checks = {t: ok for t, ok, _ in study.check_targets(summary)}
    assert checks["condition 1 seen: relation >= 90 %"] is True  # 16 / 16
    assert checks["condition 1 unseen: relation >= 80 %"] is False  # 62.5 %
    assert checks["condition 1 unseen: oracle >= 85 %"] is True  # 48 / 48
    assert checks["condition 1: unseen >= 0.9 x seen"] is False  # 0.625 / 1.0
    assert "condition 1 unseen: relation beats pixels-only, layout-paired p < 0.01 (Holm)" in checks
    # another family's policy is read against its own oracle, never the ACT one
    dp = [
        r | {"variant": r["variant"].replace("relation", "relation-dp").replace("oracle", "oracle-dp")} for r in summary
    ]
    dp_checks = {t: ok for t, ok, _ in study.check_targets(summary + dp, "relation-dp")}
    assert (
        "condition 1 unseen: oracle-dp >= 85 %" in dp_checks and "condition 1 unseen: oracle >= 85 %" not in dp_checks
    )
    assert study.oracle_of("relation-scenes") == "oracle" and study.oracle_of("relation-dp-ee") == "oracle-dp-ee"


def test_layouts_differ_by_seed_and_stay_clear_of_the_demos(study):
    seeds = [study.layout_seed(s) + 10 * c + k for s in range(5) for c in (0, 1, 2) for k in (0, 1)]
    assert len(set(seeds)) == len(seeds) and min(seeds) > 47


def test_named_pixels_backbones_are_policies_of_their_own(study):
    assert study.trained_policy("pixels", "encoder") == ("pixels", "encoder", "pixels-encoder")
    assert study.trained_policy("pixels-resnet18-bn", "encoder") == ("pixels", "resnet18-bn", "pixels-resnet18-bn")
    # naming the baseline's own backbone shares its policy (and its rollouts) instead of training it twice
    assert study.trained_policy("pixels-encoder", "encoder")[2] == study.trained_policy("pixels", "encoder")[2]
    assert study.trained_policy("oracle", "encoder") == ("relation", "encoder", "relation")
    assert study.trained_policy("displacement", "encoder") == ("displacement", "encoder", "displacement")
    assert set(study.VARIANTS) >= {"pixels-resnet18-bn", "pixels-resnet18", "pixels-encoder"}
    cfg = study.variant_config("pixels", "advae-tabletop", False, "resnet18-bn")
    assert (cfg.object_selection, cfg.pixels_backbone, cfg.encoder) == ("none", "resnet18-bn", None)


def test_embedding_reading_rows_and_validation_layouts(study):
    assert study.trained_policy("oracle-embedding", "encoder") == (
        "relation-embedding",
        "encoder",
        "relation-embedding",
    )
    assert study.variant_config("relation-embedding", "advae-tabletop", False).act_reads_pair_features is True
    assert study.variant_config("relation", "advae-tabletop", False).act_reads_pair_features is False
    study_seeds = {study.layout_seed(s) + 10 * c + k for s in range(5) for c in (0, 1, 2) for k in (0, 1)}
    val_seeds = {study.layout_seed(s, "validation") + 10 * c + k for s in range(5) for c in (0, 1, 2) for k in (0, 1)}
    assert len(val_seeds) == 30 and not study_seeds & val_seeds  # settings are never chosen on study layouts


@pytest.mark.filterwarnings("error::FutureWarning")  # the study spells every mode with the current names
def test_variants_are_built_with_the_named_modes(study, tmp_path):
    modes = {
        v: (c.object_selection, c.pair_features, c.encoder)
        for v in ("relation", "displacement", "pixels")
        for c in [study.variant_config(v, "advae-tabletop", False, "resnet18")]
    }
    assert modes == {
        "relation": ("head", "encoder_embedding", "advae-tabletop"),
        "displacement": ("head", "box_displacement", None),
        "pixels": ("none", "encoder_embedding", None),  # pair_features plays no part without the relation pathway
    }
    with pytest.raises(ValueError, match="object_selection='oracle'"):
        study.variant_config("oracle", "advae-tabletop", False)
    cfg = study.PolicyStudyConfig(conditions=(1,), seeds=(0,), variants=("relation", "oracle", "displacement"))
    jobs = study.study_jobs(cfg, tmp_path, lambda variant: None if variant == "displacement" else "advae-tabletop")
    evals = {e["name"]: e["config"].object_selection for j in jobs for e in j["evals"]}
    assert evals == {"relation-s0": None, "oracle-s0": "oracle", "displacement-s0": None}


NARROW = {"hidden_dims": (8, 8, 16, 16, 16), "latent_dim": 16}


@pytest.mark.slow
def test_a_tiny_study_on_ray_matches_the_study_in_this_process(
    study, ray_cluster, pick_mini, arm_env, tmp_path, monkeypatch
):
    import json

    import torch

    from advae_hub.models import ADVAE
    from advae_hub.utils.executor import per_process

    cache = tmp_path / "cache"  # where the Ray workers find the session's recorded pick-mini episodes
    link = cache / "datasets" / pick_mini.recipe.name / pick_mini.recipe.version
    link.parent.mkdir(parents=True)
    link.symlink_to(pick_mini.root, target_is_directory=True)
    monkeypatch.setenv("ADVAE_HUB_CACHE", str(cache))
    for demo_set in study.DEMO_SETS.values():  # the study's demos, whichever set is the default
        monkeypatch.setitem(demo_set, 1, pick_mini.recipe.name)
    torch.manual_seed(0)
    encoder = ADVAE(**NARROW).eval().save_pretrained(tmp_path / "encoder")
    # relation and oracle share one policy (one job), pixels is the other job
    args = [
        "--conditions",
        "1",
        "--seeds",
        "0",
        "--variants",
        "relation",
        "oracle",
        "pixels",
        "--encoder",
        str(encoder),
        "--steps",
        "2",
        "--batch-size",
        "4",
        "--layouts",
        "2",
        "--max-steps",
        "3",
        "--videos",
        "0",
    ]
    per_process(study.ARM_ENV, lambda: arm_env)  # jobs in this process roll out in the session's arm scene
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in a worker: results are bit for bit the same at the same threads per job
    try:
        _run_study(args + ["--out", str(tmp_path / "here")])
    finally:
        torch.set_num_threads(threads)
    _run_study(args + ["--out", str(tmp_path / "ray"), "--executor", "ray"])
    here, ray = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("here", "ray"))
    assert [(r["variant"], r["split"]) for r in ray] == [
        (v, s) for v in ("relation", "oracle", "pixels") for s in study.SPLITS
    ]
    assert here == ray
    policies = sorted(p.relative_to(tmp_path / "here") for p in (tmp_path / "here").glob("c1/*-s0/model.safetensors"))
    assert [p.parent.name for p in policies] == ["pixels-encoder-s0", "relation-s0"]
    for p in policies:
        assert (tmp_path / "here" / p).read_bytes() == (tmp_path / "ray" / p).read_bytes()
    mtime = (tmp_path / "ray" / policies[0]).stat().st_mtime_ns
    _run_study(args + ["--out", str(tmp_path / "ray"), "--executor", "ray"])  # finished: trains and rolls out nothing
    assert (tmp_path / "ray" / policies[0]).stat().st_mtime_ns == mtime
    lines = [json.loads(x) for x in (tmp_path / "ray" / "rollouts.jsonl").read_text().splitlines()]
    assert len(lines) == sum(r["n_rollouts"] for r in ray)  # one record per rollout, anyone can recompute from
    for r in ray:
        mine = [x for x in lines if (x["variant"], x["split"], x["seed"]) == (r["variant"], r["split"], r["seed"])]
        assert [int(x["success"]) for x in mine] == r["outcomes"]


def test_records_per_rollout_and_the_generated_table(study):
    report = _report(_rollouts([1, 0, 1, 1], selected=2))
    recs = study.rollout_records(1, 0, "relation-ee", "unseen", report | {"seed": 5000})
    assert [r["success"] for r in recs] == [True, False, True, True] and recs[1]["lifted_objects"] == []
    assert {r["instructed_object"] for r in recs} == {"red_cube"} and {r["picked_object"] for r in recs} == {
        "blue_cylinder"
    }
    assert [r["layout"] for r in recs] == [0, 1, 2, 3] and recs[0]["layout_seed"] == 5000
    rows = [study.run_row(1, 0, v, "unseen", report, TRAINING) for v in ("relation-ee", "relation-dp", "pixels")]
    summary = study.summarize_study(rows)
    fam = {r["variant"]: (r["family"], r["action_space"]) for r in summary}
    assert fam == {
        "relation-ee": ("act", "object_ee"),
        "relation-dp": ("diffusion", "joint"),
        "pixels": ("act", "joint"),
    }
    assert summary[0]["per_object"] == {"red_cube": {"successes": 3, "rollouts": 4}}
    table = study.summary_table(summary)
    assert table.count("\n") == 1 + len(summary) and "3 / 4 = 75.0 %" in table


def test_new_variants_build_their_family_and_action_space(study):
    from advae_hub.policies.advae_diffusion import ADVAEDiffusionConfig

    ee = study.variant_config("relation-ee", "enc", False)
    dp = study.variant_config("relation-dp-ee", "enc", False)
    assert ee.type == "advae_act" and ee.action_space == "object_ee"
    assert isinstance(dp, ADVAEDiffusionConfig) and dp.action_space == "object_ee" and dp.encoder == "enc"
    assert study.trained_policy("oracle-dp-ee", "encoder") == ("relation-dp-ee", "encoder", "relation-dp-ee")
    with pytest.raises(Exception, match="demo_set"):
        study.PolicyStudyConfig(demo_set="nope")
    with pytest.raises(Exception, match="conditions of demo_set 'shapes'"):
        study.PolicyStudyConfig(demo_set="shapes", conditions=(0,))


def test_the_noise_floor_retrains_the_relation_policy_with_another_seed_on_the_same_layouts(study, tmp_path):
    cfg = study.PolicyStudyConfig(conditions=(1,), seeds=(0, 1), variants=("relation", "relation-retrained"))
    jobs = {Path(j["policy"]).name: j for j in study.study_jobs(cfg, tmp_path, lambda variant: "advae-tabletop")}
    for seed in (0, 1):
        relation, retrained = jobs[f"relation-s{seed}"], jobs[f"relation-retrained-s{seed}"]
        # the same policy, trained with another seed ...
        assert relation["train_seed"] == seed and retrained["train_seed"] == seed + study.RETRAIN_SEED_OFFSET
        assert retrained["train"]["config"] == relation["train"]["config"]
        # ... and rolled out on the same layouts
        assert [e["config"] for e in retrained["evals"]] == [e["config"] for e in relation["evals"]]

    rows = []
    for seed in (0, 1, 2):
        rel = [i < 10 for i in range(16)]
        again = [2 <= i < 10 or i == 12 for i in range(16)]  # loses layouts 0-1, wins layout 12
        rows.append(study.run_row(1, seed, "relation", "unseen", _report(_rollouts(rel, selected=1)), TRAINING))
        rows.append(
            study.run_row(1, seed, "relation-retrained", "unseen", _report(_rollouts(again, selected=1)), TRAINING)
        )
        rows.append(study.run_row(1, seed, "pixels", "unseen", _report(_rollouts([False] * 16)), TRAINING))
    summary = study.summarize_study(rows)
    floor = next(r for r in summary if r["variant"] == "relation-retrained")
    assert floor["diff_vs_relation"] == pytest.approx(-1 / 16)
    lo, hi = floor["diff_vs_relation_ci95"]
    assert lo <= floor["diff_vs_relation"] <= hi
    assert floor["p_vs_relation_two_sided"] == pytest.approx(2 * binomtest(6, 9, alternative="greater").pvalue)
    assert floor["p_vs_pixels"] is None  # outside the family of comparisons against the baseline
    assert sum(r["p_vs_pixels"] is not None for r in summary) == 1
    assert "seed-level noise floor" in study.report(rows, "# study")
    assert floor["lifted_then_dropped"] is None  # records without lifted_during: unknown, not zero


def test_a_diffusion_head_refit_is_read_against_its_own_policy(study, tmp_path):
    variants = ("relation", "relation-dp", "oracle-dp", "relation-dp-scenes")
    cfg = study.PolicyStudyConfig(conditions=(1,), seeds=(0,), variants=variants)
    jobs = {Path(j["policy"]).name: j for j in study.study_jobs(cfg, tmp_path, lambda variant: "advae-tabletop")}
    assert sorted(jobs) == ["relation-dp-s0", "relation-s0"]  # the oracle and the refit roll out relation-dp's
    dp = jobs["relation-dp-s0"]
    assert [e["name"] for e in dp["evals"]] == ["relation-dp-s0"] * 2 + ["oracle-dp-s0"] * 2 + [
        "relation-dp-scenes-s0"
    ] * 2
    assert [e["refit"]["policy"] for e in dp["evals"] if e["refit"]] == [
        str(tmp_path / "c1" / "relation-dp-scenes-s0")
    ] * 2
    assert study.variant_family("relation-dp-scenes") == ("diffusion", "joint")
    assert study.oracle_of("relation-dp-scenes") == "oracle-dp"

    act, diffusion, refit = [i < 8 for i in range(16)], [i < 4 for i in range(16)], [i < 6 for i in range(16)]
    rows = [
        study.run_row(1, 0, v, "unseen", _report(_rollouts(o, selected=1)), TRAINING)
        for v, o in (("relation", act), ("relation-dp", diffusion), ("relation-dp-scenes", refit))
    ]
    summary = {r["variant"]: r for r in study.summarize_study(rows)}
    # against relation-dp (4 / 16), not relation (8 / 16)
    assert summary["relation-dp-scenes"]["diff_vs_relation"] == pytest.approx(2 / 16)
    assert summary["relation-dp"]["diff_vs_relation"] == pytest.approx(-4 / 16)  # the family against ACT's
    assert summary["relation"]["diff_vs_relation"] is None


def test_object_frame_rows_are_read_against_their_family_joint_actions(study):
    joint, ee, dp, dp_ee = ([i < k for i in range(16)] for k in (10, 7, 5, 9))
    rows = [
        study.run_row(1, 0, v, "seen", _report(_rollouts(o, selected=1)), TRAINING)
        for v, o in (("relation", joint), ("relation-ee", ee), ("relation-dp", dp), ("relation-dp-ee", dp_ee))
    ]
    summary = {r["variant"]: r for r in study.summarize_study(rows)}
    assert summary["relation-ee"]["diff_vs_relation"] == pytest.approx(-3 / 16)
    assert summary["relation-dp-ee"]["diff_vs_relation"] == pytest.approx(4 / 16)  # against relation-dp
    # the object frame keeps its own oracle, whatever it is paired with
    assert study.oracle_of("relation-ee") == "oracle-ee" and study.oracle_of("relation-dp") == "oracle-dp"
    assert study.oracle_of(study.NOISE_FLOOR) == "oracle"
    text = study.report(rows, "# study")
    assert "object-frame actions against the same family's joint actions" in text


def test_the_summary_counts_failures_that_lifted_the_object_and_let_it_go(study):
    rolls = _rollouts([True, False, False, False], selected=1)
    for x, during in zip(rolls, ([1], [1], [], [2])):
        x["lifted_during"] = during  # rollout 1 had the instructed object up and lost it; 2 never; 3 lifted another
    row = study.run_row(1, 0, "relation", "seen", _report(rolls), TRAINING)
    assert row["lifted_then_dropped"] == 1
    assert study.summarize_study([row])[0]["lifted_then_dropped"] == 1


@pytest.mark.slow
def test_relation_scenes_rolls_out_the_relation_policy_with_its_head_refitted(
    study, pick_mini, arm_env, tmp_path, monkeypatch
):
    import json

    import torch

    from advae_hub.models import ADVAE
    from advae_hub.policies.selection_fit import HEAD_FIT_FILE
    from advae_hub.utils.executor import per_process

    for demo_set in study.DEMO_SETS.values():  # the study's demos, whichever set is the default
        monkeypatch.setitem(demo_set, 1, pick_mini.recipe.name)
    cfg = study.PolicyStudyConfig(conditions=(1,), seeds=(0,), variants=("relation", "relation-scenes"), head_scenes=8)
    jobs = study.study_jobs(cfg, tmp_path, lambda variant: "advae-tabletop")
    assert [Path(j["policy"]).name for j in jobs] == ["relation-s0"]  # one trained policy, two rows
    refits = [e for e in jobs[0]["evals"] if e["refit"]]
    assert [e["name"] for e in refits] == ["relation-scenes-s0"] * 2
    assert {e["refit"]["fit"].scenes for e in refits} == {8}

    torch.manual_seed(0)
    encoder = ADVAE(**NARROW).eval().save_pretrained(tmp_path / "encoder")
    per_process(study.ARM_ENV, lambda: arm_env)
    out = tmp_path / "study"
    args = ["--conditions", "1", "--seeds", "0", "--variants", "relation", "relation-scenes", "--encoder"]
    _run_study(
        args
        + [str(encoder), "--steps", "2", "--batch-size", "4", "--layouts", "2", "--max-steps", "2", "--videos", "0"]
        + ["--head-scenes", "8", "--out", str(out)]
    )
    refit = out / "c1" / "relation-scenes-s0"
    assert json.loads((refit / HEAD_FIT_FILE).read_text())["from"] == str(out / "c1" / "relation-s0")
    record = json.loads((out / "c1" / "eval" / "relation-scenes-s0_c1_seen.json").read_text())
    assert record["policy"] == str(refit)
    summary = json.loads((out / "summary.json").read_text())
    row = next(r for r in summary if (r["variant"], r["split"]) == ("relation-scenes", "seen"))
    assert row["diff_vs_relation"] is not None  # read against the policy it came from, on the same layouts

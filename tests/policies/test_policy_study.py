"""The policy study's bookkeeping (scripts/policy_study.py): pooled counts, per-relation cells, wrong-pick bias."""

import importlib.util
from pathlib import Path

import pytest

NAMES = ["green_cube", "red_cube", "blue_cylinder", "yellow_prism", "pink_half_sphere"]
TRAINING = {"blue_cylinder", "pink_half_sphere"}  # condition 1


@pytest.fixture(scope="module")
def study():
    path = Path(__file__).parents[2] / "scripts" / "policy_study.py"
    spec = importlib.util.spec_from_file_location("policy_study", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _report(rollouts):
    picks = [x["selected"] == x["target"] for x in rollouts if x["selected"] is not None]
    return {"success_rate": sum(x["success"] for x in rollouts) / len(rollouts), "closed_on_target_rate": 0.5,
            "median_reach_error_m": 0.02, "head_selection_accuracy": sum(picks) / len(picks) if picks else None,
            "rollouts": rollouts}


def test_study_rows_and_report(study):
    # (relation, target, head's pick, success): two wrong picks, one of them a training object (blue cylinder).
    relation = [dict(relation=r, target=t, selected=s, success=ok, lifted=[t] if ok else [], reach_error_m=0.01, closed_on=s)
                for r, t, s, ok in
                (("left", 3, 2, False), ("right", 1, 1, True), ("top", 3, 1, False), ("bottom", 1, 1, False))]
    pixels = [dict(x, selected=None, success=x["relation"] == "top") for x in relation]
    rows = [study.run_row(1, 0, "relation", "unseen", _report(relation), [NAMES] * 4, TRAINING),
            study.run_row(1, 0, "pixels", "unseen", _report(pixels), [NAMES] * 4, TRAINING)]
    rel = rows[0]
    assert (rel["successes"], rel["n_rollouts"], rel["wrong_picks"], rel["wrong_picks_of_training_objects"]) == (1, 4, 2, 1)
    # Each wrong pick had red cube, blue cylinder and pink half-sphere to err to: 2 of 3 are training objects.
    assert rel["wrong_pick_chance"] == pytest.approx(4 / 3)

    def rates(row, relation):
        return {k: row["per_relation"][relation][k] for k in ("success_rate", "head_selection_accuracy")}

    assert rates(rel, "right") == {"success_rate": 1.0, "head_selection_accuracy": 1.0}
    assert rates(rows[1], "top") == {"success_rate": 1.0, "head_selection_accuracy": None}
    text = study.report(rows, [1], ["relation", "pixels"], "# test")
    pooled = next(line for line in text.splitlines() if line.startswith("| 1 | unseen | 1 / 4 | 1 / 4 |"))
    from scipy.stats import fisher_exact

    # equal counts: the one-sided Fisher p of "relation beats pixels", nothing near significance
    assert float(pooled.split("|")[-2]) == pytest.approx(fisher_exact([[1, 3], [1, 3]], alternative="greater").pvalue, abs=1e-3)
    assert "| 0 / 0 | 100 / 100 | 0 / 0 | 0 / 100 | 1 / 1.3 / 2 |" in text

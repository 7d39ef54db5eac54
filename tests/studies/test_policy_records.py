"""The committed policy-study records: every report folder with a summary.json shows the tables made from it
(``summary_table``, ``per_object_table``), its rollouts.jsonl recomputes every row's counts, and the study's
README shows the newest folder's table."""

import json
from collections import Counter
from pathlib import Path

import pytest

from advae_hub.studies.policy_study import per_object_table, summary_table

REPORTS = Path(__file__).resolve().parents[2] / "reports" / "policy-study"
RECORDS = sorted(p.parent for p in REPORTS.glob("*/summary.json"))


@pytest.mark.parametrize("folder", RECORDS, ids=[p.name for p in RECORDS])
def test_the_report_shows_the_tables_of_its_records_and_the_rollouts_recompute_them(folder):
    summary = json.loads((folder / "summary.json").read_text())
    text = (folder / "README.md").read_text()
    assert summary_table(summary) in text and per_object_table(summary) in text
    rollouts = [json.loads(x) for x in (folder / "rollouts.jsonl").read_text().splitlines()]
    n = Counter((r["condition"], r["split"], r["variant"]) for r in rollouts)
    k = Counter((r["condition"], r["split"], r["variant"]) for r in rollouts if r["success"])
    for row in summary:
        key = (row["condition"], row["split"], row["variant"])
        assert (k[key], n[key]) == (row["successes"], row["rollouts"])


def test_the_study_readme_shows_the_newest_records_table():
    newest = RECORDS[-1]  # the folders are named by date
    summary = json.loads((newest / "summary.json").read_text())
    text = (REPORTS / "README.md").read_text()
    assert f"]({newest.name}/README.md)" in text and summary_table(summary) in text


def test_there_are_records():
    assert RECORDS, f"no policy-study records (summary.json) under {REPORTS}"

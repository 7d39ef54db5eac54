"""Failure split and median reach error of a policy study's rollouts.jsonl (`python failures.py rollouts.jsonl`)."""

import json
import sys
from collections import defaultdict
from pathlib import Path
from statistics import median


def median_cm(rollouts: list[dict]) -> str:
    return f"{100 * median(r['reach_error_m'] for r in rollouts):.1f}" if rollouts else "-"


groups = defaultdict(list)
for line in Path(sys.argv[1]).read_text().splitlines():
    r = json.loads(line)
    groups[(r["condition"], r["split"], r["variant"])].append(r)
print(
    "| condition | split | variant | success | nothing lifted | another object lifted | median reach error (cm), successes / failures |"
)
print("|---|---|---|---|---|---|---|")
for (c, split, variant), rs in sorted(groups.items()):
    ok = [r for r in rs if r["success"]]
    bad = [r for r in rs if not r["success"]]
    nothing = sum(not r["lifted_objects"] for r in bad)
    print(
        f"| {c} | {split} | {variant} | {len(ok)} / {len(rs)} | {nothing} | {len(bad) - nothing} | "
        f"{median_cm(ok)} / {median_cm(bad)} |"
    )

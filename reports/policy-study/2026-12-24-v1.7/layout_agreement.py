"""How often two rows' rollouts on one layout end differently when both act on the instructed object
(`python layout_agreement.py rollouts.jsonl`): pairs of rows by seed and layout."""

import json
import sys
from collections import defaultdict
from pathlib import Path

PAIRS = (
    ("relation-dp", "relation-dp-scenes"),
    ("relation-dp", "oracle-dp"),
    ("relation", "relation-scenes"),
    ("relation", "oracle"),
)

by_layout = defaultdict(dict)
for line in Path(sys.argv[1]).read_text().splitlines():
    r = json.loads(line)
    by_layout[(r["condition"], r["split"], r["seed"], r["layout"])][r["variant"]] = r
print("| rows | layouts where both acted on the instructed object | outcomes differ |")
print("|---|---|---|")
for a, b in PAIRS:
    both = [
        (v[a]["success"], v[b]["success"])
        for v in by_layout.values()
        if a in v and b in v and all(v[x]["picked_object"] == v[x]["instructed_object"] for x in (a, b))
    ]
    differ = sum(x != y for x, y in both)
    share = f"{100 * differ / len(both):.0f} %" if both else "no common layout"
    print(f"| {a} / {b} | {len(both)} | {differ} ({share}) |")

"""Layout-paired comparison of two policy-study records (rollouts.jsonl): the same variant on the same layouts
(condition, split, seed, layout), e.g. one set of demonstrations against another.

    python compare.py NEW/rollouts.jsonl OLD/rollouts.jsonl relation oracle

Prints per condition, split and variant: both rates, the mean per-layout difference with its 95 % cluster-
bootstrap interval (seeds, then layouts) and the two-sided exact paired p (``layout_paired_test_two_sided``), as
``advae_hub.eval.stats`` computes them."""

import json
import sys
from pathlib import Path

import numpy as np

from advae_hub.eval.stats import cluster_bootstrap_difference, layout_paired_test_two_sided


def load(path):
    return {
        (r["condition"], r["split"], r["variant"], r["seed"], r["layout"]): int(r["success"])
        for r in map(json.loads, Path(path).read_text().splitlines())
    }


new, old = load(sys.argv[1]), load(sys.argv[2])
print(
    "| condition | instructed objects | variant | seeds | new | old | difference (points) [95 % cluster bootstrap] | p (two-sided, exact paired) |"
)
print("|---|---|---|---|---|---|---|---|")
for variant in sys.argv[3:]:
    for c, split in sorted({(k[0], k[1]) for k in new if k[2] == variant}, key=lambda x: (x[0], x[1] != "seen")):
        keys = sorted(k for k in new if k[:3] == (c, split, variant) and k in old)
        if not keys:
            continue
        a = np.array([new[k] for k in keys])
        b = np.array([old[k] for k in keys])
        seeds = np.array([k[3] for k in keys])
        lo, hi = cluster_bootstrap_difference(a, b, seeds)
        p = layout_paired_test_two_sided(a, b)
        print(
            f"| {c} | {split} | {variant} | {sorted(set(seeds.tolist()))} | {a.sum()} / {len(a)} = {100 * a.mean():.1f} % | "
            f"{b.sum()} / {len(b)} = {100 * b.mean():.1f} % | {100 * (a - b).mean():+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] | {p:.2g} |"
        )

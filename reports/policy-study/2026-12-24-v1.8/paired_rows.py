"""Two rows of a policy study paired by seed and layout (`python paired_rows.py rollouts.jsonl ROW BASE`): the
mean per-layout difference with the study's cluster bootstrap and two-sided exact paired test, per condition
and split."""

import json
import sys
from pathlib import Path

import numpy as np

from advae_hub.eval.stats import cluster_bootstrap_difference, layout_paired_test_two_sided

path, row, base = sys.argv[1:4]
rollouts = [json.loads(x) for x in Path(path).read_text().splitlines()]


def outcomes(c, split, variant):
    return {
        (r["seed"], r["layout"]): int(r["success"])
        for r in rollouts
        if (r["condition"], r["split"], r["variant"]) == (c, split, variant)
    }


for c in sorted({r["condition"] for r in rollouts}):
    for split in ("seen", "unseen"):
        a, b = outcomes(c, split, row), outcomes(c, split, base)
        keys = sorted(set(a) & set(b))
        if not keys:
            continue
        x, y = np.array([a[k] for k in keys]), np.array([b[k] for k in keys])
        seeds = np.array([k[0] for k in keys])
        lo, hi = cluster_bootstrap_difference(x, y, seeds)
        print(
            f"| {c} | {split} | {row} vs {base} | {len(set(seeds))} | {len(keys)} | {100 * x.mean():.1f} % | "
            f"{100 * y.mean():.1f} % | {100 * (x - y).mean():+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
            f"{layout_paired_test_two_sided(x, y):.2g} |"
        )

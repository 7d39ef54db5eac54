"""Relation-embedding policy vs pixels-only policy, closed loop, by Table 2 condition and seed.

For every condition (0: all objects; 1 and 2: the demos pick only the condition's training objects) and seed,
trains ``advae_act`` with the frozen zoo encoder and the pixels-only baseline (same ACT, told the relation as
a one-hot) on that condition's demos, then rolls both out on held-out layouts whose instructed object is a
seen or an unseen one. Resumable: finished policies and evaluations are kept and skipped on a rerun.
Prints and writes a Markdown table (mean ± std over seeds) and a JSON of everything.

    .venv/bin/python scripts/policy_study.py --steps 3000 --seeds 0 1 2 --layouts 16
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.evaluation import PolicyEvalConfig, evaluate_policy
from advae_hub.policies.training import train_policy
from advae_hub.robot.env import TabletopArmEnv
from advae_hub.robot.episodes import load_episodes
from advae_hub.sim.layout import RELATIONS

DEMOS = {0: "advae-hub/tabletop-pick", 1: "advae-hub/tabletop-pick-c1", 2: "advae-hub/tabletop-pick-c2"}
METRICS = ("success_rate", "closed_on_target_rate", "median_reach_error_m", "head_selection_accuracy")


VARIANTS = {
    "relation": "advae_act, frozen zoo encoder",
    "relation-ft": "advae_act, zoo encoder fine-tuned with the policy",
    "pixels": "pixels only (same ACT on the image, told the relation)",
}


def variant_config(variant: str, encoder: str, act_images: bool) -> ADVAEACTConfig:
    if variant == "pixels":
        return ADVAEACTConfig(encoder=None, use_relation_embeddings=False)
    return ADVAEACTConfig(encoder=encoder, act_sees_images=act_images, freeze_encoder=variant == "relation")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--conditions", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--variants", nargs="+", default=["relation", "pixels"], choices=sorted(VARIANTS))
    p.add_argument("--encoder", default="advae-tabletop")
    p.add_argument("--act-images", action="store_true", help="relation policy's ACT also gets the image (slower)")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--layouts", type=int, default=16)
    p.add_argument("--videos", type=int, default=1)
    p.add_argument("--out", default="outputs/policy-study")
    p.add_argument("--report-only", action="store_true", help="tabulate the finished runs; train and evaluate nothing")
    a = p.parse_args()
    out = Path(a.out)
    env = None if a.report_only else TabletopArmEnv()
    rows, t0 = [], time.perf_counter()
    for c in a.conditions:
        episodes = None if a.report_only else load_episodes(DEMOS[c], env=env)
        for seed in a.seeds:
            for variant in a.variants:
                pol = out / f"c{c}" / f"{variant}-s{seed}"
                if a.report_only and not (pol / "train_history.json").exists():
                    continue
                if not (pol / "train_history.json").exists():
                    t = time.perf_counter()
                    train_policy(episodes, variant_config(variant, a.encoder, a.act_images), pol, steps=a.steps,
                                 batch_size=a.batch_size, seed=seed)
                    print(f"trained {pol} in {time.perf_counter() - t:.0f} s", flush=True)
                for split in ("seen", "unseen"):
                    rec = out / f"c{c}" / "eval" / f"{pol.name}_c{c}_{split}.json"
                    if a.report_only and not rec.exists():
                        continue
                    if not rec.exists():
                        evaluate_policy(pol, PolicyEvalConfig(condition=c, split=split, n_layouts=a.layouts, n_videos=a.videos),
                                        env=env, output_dir=rec.parent)
                    r = json.loads(rec.read_text())
                    per_rel = {rel: [x for x in r["rollouts"] if x["relation"] == rel] for rel in RELATIONS}
                    rows.append({"condition": c, "seed": seed, "variant": variant, "split": split} | {m: r[m] for m in METRICS}
                                | {"per_relation": {rel: {"success_rate": float(np.mean([x["success"] for x in xs])),
                                                          "head_selection_accuracy": None if xs[0]["selected"] is None else
                                                          float(np.mean([x["selected"] == x["target"] for x in xs]))}
                                                    for rel, xs in per_rel.items() if xs}})
    lines = [f"# Policy study ({a.steps} steps of batch {a.batch_size}, {a.layouts} layouts per split)", "",
             "mean ± std over the seeds listed; n = number of seeds with results", "",
             "| condition | instructed objects | policy | n | success | closed on instructed object | median reach error (cm) | head picked it (%) |",
             "|---|---|---|---|---|---|---|---|"]

    def cell(vals, scale=100.0, digits=1):
        v = np.asarray([x for x in vals if x is not None], dtype=float)
        return "-" if not len(v) else f"{scale * v.mean():.{digits}f} ± {scale * v.std():.{digits}f}"

    for c in a.conditions:
        for split in ("seen", "unseen"):
            for variant in a.variants:
                sel = [r for r in rows if (r["condition"], r["split"], r["variant"]) == (c, split, variant)]
                if not sel:
                    continue
                lines.append(f"| {c} | {split} | {VARIANTS[variant]} | {len(sel)} (seeds {', '.join(str(r['seed']) for r in sel)}) | {cell([r['success_rate'] for r in sel])} % | "
                             f"{cell([r['closed_on_target_rate'] for r in sel])} % | "
                             f"{cell([r['median_reach_error_m'] for r in sel])} | {cell([r['head_selection_accuracy'] for r in sel])} |")
    lines += ["", "Per instructed relation (success % / head picked it %, mean over seeds):", "",
              "| condition | instructed objects | policy | " + " | ".join(RELATIONS) + " |", "|---|---|---|" + "---|" * len(RELATIONS)]
    for c in a.conditions:
        for split in ("seen", "unseen"):
            for variant in a.variants:
                sel = [r for r in rows if (r["condition"], r["split"], r["variant"]) == (c, split, variant)]
                if not sel:
                    continue

                def rel_cell(rel):
                    vals = [r["per_relation"][rel] for r in sel if rel in r["per_relation"]]
                    if not vals:
                        return "-"
                    head = [v["head_selection_accuracy"] for v in vals if v["head_selection_accuracy"] is not None]
                    return f"{100 * np.mean([v['success_rate'] for v in vals]):.0f}" + (f" / {100 * np.mean(head):.0f}" if head else "")

                lines.append(f"| {c} | {split} | {VARIANTS[variant]} | " + " | ".join(rel_cell(rel) for rel in RELATIONS) + " |")
    lines += ["", f"total {time.perf_counter() - t0:.0f} s this run (finished steps of earlier runs are skipped)"]
    text = "\n".join(lines)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text + "\n")
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    print(text)


if __name__ == "__main__":
    main()

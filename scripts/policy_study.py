"""Relation-embedding policy vs pixels-only policy, closed loop, by Table 2 condition and seed.

For every condition (0: all objects; 1 and 2: the demos pick only the condition's training objects) and seed,
trains ``advae_act`` with the frozen zoo encoder and the pixels-only baseline (same ACT, told the relation as
a one-hot) on that condition's demos, then rolls both out on held-out layouts whose instructed object is a
seen or an unseen one. Resumable: finished policies and evaluations are kept and skipped on a rerun.
Prints and writes a Markdown report (mean ± std over seeds, a pooled test of relation vs pixels-only, results
per instructed relation, and where the relation head's wrong picks went) and a JSON of every run.

    .venv/bin/python scripts/policy_study.py --steps 3000 --seeds 0 1 2 --layouts 16
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from advae_hub.data.splits import PAPER_CONDITIONS
from advae_hub.policies.advae_act import ADVAEACTConfig
from advae_hub.policies.evaluation import PolicyEvalConfig, RolloutResult, evaluate_policy, held_out_tasks, summarize_rollouts
from advae_hub.policies.training import train_policy
from advae_hub.robot.env import TabletopArmEnv
from advae_hub.robot.episodes import load_episodes
from advae_hub.sim.catalog import paper_catalog
from advae_hub.sim.layout import RELATIONS

DEMOS = {0: "advae-hub/tabletop-pick", 1: "advae-hub/tabletop-pick-c1", 2: "advae-hub/tabletop-pick-c2"}
METRICS = ("success_rate", "closed_on_target_rate", "median_reach_error_m", "head_selection_accuracy")
SPLITS = ("seen", "unseen")

VARIANTS = {
    "relation": "advae_act, frozen zoo encoder",
    "relation-ft": "advae_act, zoo encoder fine-tuned with the policy",
    "pixels": "pixels only (same ACT on the image, told the relation)",
}


def variant_config(variant: str, encoder: str, act_images: bool) -> ADVAEACTConfig:
    if variant == "pixels":
        return ADVAEACTConfig(encoder=None, use_relation_embeddings=False)
    return ADVAEACTConfig(encoder=encoder, act_sees_images=act_images, freeze_encoder=variant == "relation")


class LayoutNames:
    """Object names of each rollout's layout: from the record, or (records written before rollouts carried
    them) by redrawing the same held-out tasks."""

    def __init__(self, layouts: int, env: TabletopArmEnv | None = None):
        self.layouts, self.env, self.cache = layouts, env, {}

    def __call__(self, condition: int, split: str, rollouts: list[dict]) -> list[list[str]]:
        if all("objects" in x for x in rollouts):
            return [x["objects"] for x in rollouts]
        if (condition, split) not in self.cache:
            self.env = self.env or TabletopArmEnv()
            cat = self.env.cfg.scene.catalog
            tasks = held_out_tasks(self.env, PolicyEvalConfig(condition=condition, split=split, n_layouts=self.layouts))
            self.cache[condition, split] = [[cat.objects[int(i)].name for i in lay.object_ids] for lay, _ in tasks]
        return self.cache[condition, split][: len(rollouts)]


def run_row(condition: int, seed: int, variant: str, split: str, report: dict, names: list[list[str]], training: set[str]) -> dict:
    """One (condition, seed, variant, split) evaluation as a row of the study."""
    rolls = [RolloutResult(**(x | {"objects": n}), frames=[]) for x, n in zip(report["rollouts"], names)]
    # Where the head's wrong picks went: to one of the condition's training objects, against the share of
    # training objects among the objects it could wrongly pick (chance).
    wrong = [r for r in rolls if r.selected is not None and r.selected != r.target]
    chance = [np.mean([o in training for k, o in enumerate(r.objects[1:], 1) if k != r.target]) for r in wrong]
    return ({"condition": condition, "seed": seed, "variant": variant, "split": split} | {m: report[m] for m in METRICS}
            | {"successes": int(sum(r.success for r in rolls)), "n_rollouts": len(rolls),
               "wrong_picks": len(wrong), "wrong_picks_of_training_objects": int(sum(r.objects[r.selected] in training for r in wrong)),
               "wrong_pick_chance": float(np.sum(chance)),
               "per_relation": summarize_rollouts(rolls)["per_relation"]})


def report(rows: list[dict], conditions, variants, header: str) -> str:
    def groups():
        for c in conditions:
            for split in SPLITS:
                for variant in variants:
                    sel = [r for r in rows if (r["condition"], r["split"], r["variant"]) == (c, split, variant)]
                    if sel:
                        yield c, split, variant, sel

    def cell(vals, scale=100.0, digits=1):
        v = np.asarray([x for x in vals if x is not None], dtype=float)
        return "-" if not len(v) else f"{scale * v.mean():.{digits}f} ± {scale * v.std():.{digits}f}"

    lines = [header, "", "mean ± std over the seeds listed; n = number of seeds with results", "",
             "| condition | instructed objects | policy | n | success | closed on instructed object | median reach error (cm) | head picked it (%) |",
             "|---|---|---|---|---|---|---|---|"]
    for c, split, variant, sel in groups():
        lines.append(f"| {c} | {split} | {VARIANTS[variant]} | {len(sel)} (seeds {', '.join(str(r['seed']) for r in sel)}) | "
                     f"{cell([r['success_rate'] for r in sel])} % | {cell([r['closed_on_target_rate'] for r in sel])} % | "
                     f"{cell([r['median_reach_error_m'] for r in sel])} | {cell([r['head_selection_accuracy'] for r in sel])} |")
    if "relation" in variants and "pixels" in variants:
        from scipy.stats import fisher_exact

        lines += ["", "Relation policy vs pixels-only, rollouts of all seeds pooled (one-sided Fisher exact test that the "
                  "relation policy succeeds more often; the seeds share the layouts, so the rollouts are not independent "
                  "and p is optimistic):", "",
                  "| condition | instructed objects | relation policy | pixels only | p |", "|---|---|---|---|---|"]
        pooled = {(c, s, v): (sum(r["successes"] for r in sel), sum(r["n_rollouts"] for r in sel)) for c, s, v, sel in groups()}
        for c in conditions:
            for split in SPLITS:
                if (c, split, "relation") in pooled and (c, split, "pixels") in pooled:
                    (ks, ns), (kp, np_) = pooled[c, split, "relation"], pooled[c, split, "pixels"]
                    p = fisher_exact([[ks, ns - ks], [kp, np_ - kp]], alternative="greater").pvalue
                    lines.append(f"| {c} | {split} | {ks} / {ns} | {kp} / {np_} | {'< 0.001' if p < 0.001 else f'{p:.3f}'} |")
    lines += ["", "Per instructed relation (success % / head picked it %, mean over seeds), and the relation head's wrong "
              "picks, all seeds pooled: how many went to one of the condition's training objects, against the number "
              "expected if it picked among the other objects at random:", "",
              "| condition | instructed objects | policy | " + " | ".join(RELATIONS) + " | wrong picks: training objects / expected / all |",
              "|---|---|---|" + "---|" * (len(RELATIONS) + 1)]
    for c, split, variant, sel in groups():
        def rel_cell(rel):
            vals = [r["per_relation"][rel] for r in sel if rel in r["per_relation"]]
            head = [v["head_selection_accuracy"] for v in vals if v["head_selection_accuracy"] is not None]
            return "-" if not vals else f"{100 * np.mean([v['success_rate'] for v in vals]):.0f}" + (f" / {100 * np.mean(head):.0f}" if head else "")

        wrong = sum(r["wrong_picks"] for r in sel)
        biased = (f"{sum(r['wrong_picks_of_training_objects'] for r in sel)} / {sum(r['wrong_pick_chance'] for r in sel):.1f} / {wrong}"
                  if sel[0]["head_selection_accuracy"] is not None else "-")
        lines.append(f"| {c} | {split} | {VARIANTS[variant]} | " + " | ".join(rel_cell(rel) for rel in RELATIONS) + f" | {biased} |")
    return "\n".join(lines)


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
    names = LayoutNames(a.layouts, env)
    cat = paper_catalog()  # the arm scene's objects
    rows, t0 = [], time.perf_counter()
    for c in a.conditions:
        episodes = None if a.report_only else load_episodes(DEMOS[c], env=env)
        training = {cat.objects[int(i)].name for i in PAPER_CONDITIONS[c].catalog_ids(cat)[0]}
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
                for split in SPLITS:
                    rec = out / f"c{c}" / "eval" / f"{pol.name}_c{c}_{split}.json"
                    if a.report_only and not rec.exists():
                        continue
                    if not rec.exists():
                        evaluate_policy(pol, PolicyEvalConfig(condition=c, split=split, n_layouts=a.layouts, n_videos=a.videos),
                                        env=env, output_dir=rec.parent)
                    r = json.loads(rec.read_text())
                    rows.append(run_row(c, seed, variant, split, r, names(c, split, r["rollouts"]), training))
    text = report(rows, a.conditions, a.variants, f"# Policy study ({a.steps} steps of batch {a.batch_size}, {a.layouts} layouts per split)")
    text += f"\n\ntotal {time.perf_counter() - t0:.0f} s this run (finished steps of earlier runs are skipped)"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text + "\n")
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    print(text)


if __name__ == "__main__":
    main()

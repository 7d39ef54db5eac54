"""Choose the appearance-invariance settings on validation scenes, with several seeds per candidate.

Each candidate is an ADVAE training setting (a training dataset and ``ADVAEConfig`` overrides) trained with the
quick recipe at an equal budget of optimiser steps (``--max-steps``, 600: the quick recipe's 10 epochs on the
mini set), all its seeds as one seed group. Every candidate is then measured by the library's evaluation
(``advae_hub.eval.evaluate``) on ``advae-hub/tabletop-relations-val`` (400 arrangements disjoint from every
training and test set), with transfer rows on ``advae-hub/tabletop-relations-novel`` and ``-meshes``: frozen selection in
conditions 0-2, identity attackers (k-NN, MLP) on the pair embeddings, transfer to unseen shapes, seed-paired
differences against the paper-faithful ADVAE and their intervals. The report is written to OUT/eval.

    python experiments/select_invariance.py --seeds 0 1 2 --output-dir outputs/select-invariance
    python experiments/select_invariance.py --only advae-paper advae-random --seeds 0 1 2
    python experiments/select_invariance.py --only advae-random advae-random-inv1 advae-random-inv10 \
        --baseline advae-random

The ``-inv`` candidates add the counterfactual invariance term (``invariance_weight``) between each pair and the
same pair in ``advae-hub/tabletop-relations-random-recolor`` (the randomised set's arrangements in other colours).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from advae_hub import load_dataset
from advae_hub.eval.evaluate import EvalConfig, evaluate
from advae_hub.eval.probes import AttackerConfig
from advae_hub.eval.selection import FitConfig
from advae_hub.models.modeling_advae import RelationAutoencoder
from advae_hub.train.trainer import TrainConfig, train_group

MINI = "advae-hub/tabletop-relations-mini"
RANDOM = "advae-hub/tabletop-relations-random"
RECOLOR = "advae-hub/tabletop-relations-random-recolor"  # RANDOM's arrangements in other colours
# name -> (training dataset, ADVAEConfig overrides, counterfactual render of the training dataset)
CANDIDATES = {
    "advae-paper": (MINI, {}, None),
    "advae-hsic": (MINI, {"independence_weight": 1.0}, None),
    "advae-color": (MINI, {"color_permutation": True}, None),
    "advae-random": (RANDOM, {}, None),
    "advae-random-color": (RANDOM, {"color_permutation": True}, None),
    "advae-random-inv1": (RANDOM, {"invariance_weight": 1.0}, RECOLOR),
    "advae-random-inv10": (RANDOM, {"invariance_weight": 10.0}, RECOLOR),
    "advae-random-inv30": (RANDOM, {"invariance_weight": 30.0}, RECOLOR),
}


def print_rows(res: dict, names) -> None:
    """One line per group of an evaluation's results: selection per condition, MLP and k-NN identity, transfer to
    each held-out set."""
    for n in names:
        sel = res["selection"][f"{n}/frozen"]
        leak = res["leakage"][n]
        transfer = {
            k.split("/")[1].removeprefix("tabletop-relations-"): t["rows"] for k, t in res.get("transfer", {}).items()
        }
        print(
            f"{n:>20}: selection "
            + " / ".join(f"{100 * sel[c]['mean']:.1f}" for c in sel)
            + f"  MLP identity {100 * leak['mlp_accuracy']['mean']:.1f}  k-NN {100 * leak['knn_accuracy']['mean']:.1f}"
            + "".join(
                f"  transfer {k} {100 * r[f'{n}/frozen']['mean']:.1f}"
                for k, r in transfer.items()
                if f"{n}/frozen" in r
            )
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="*", default=None, help="run only these candidates")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--max-steps", type=int, default=600)
    p.add_argument(
        "--precision", default="fp32", help="training and probe arithmetic (fp32: the same on every CPU kind)"
    )
    p.add_argument("--output-dir", default="outputs/select-invariance")
    p.add_argument("--train-only", action="store_true", help="train the candidates and stop (evaluate in a later run)")
    p.add_argument("--baseline", default="advae-paper", help="the candidate every other is compared with, seed-paired")
    args = p.parse_args()
    cands = {k: v for k, v in CANDIDATES.items() if not args.only or k in args.only}
    out = Path(args.output_dir)
    groups, timings = {}, {}
    for name, (dataset, overrides, counterfactual) in cands.items():
        ds = load_dataset(dataset)
        cfgs = [
            TrainConfig(
                model="advae",
                recipe="quick",
                dataset=ds.name,
                counterfactual=counterfactual,
                output_dir=str(out / "train" / f"{name}-seed{s}"),
                seed=s,
                epochs=100,
                max_steps=args.max_steps,
                model_overrides=overrides,
                progress=False,
                precision=args.precision,
            )
            for s in args.seeds
        ]
        t0 = time.perf_counter()
        finals = [Path(c.output_dir) / "model" for c in cfgs]
        if not all((f / "config.json").exists() for f in finals):
            finals = train_group(
                cfgs, dataset=ds, group_dir=out / "train" / f"{name}-group-{'-'.join(map(str, args.seeds))}"
            )
        timings[name] = round(time.perf_counter() - t0, 1)
        print(f"{name}: trained {len(cfgs)} seeds in {timings[name]} s", flush=True)
        groups[name] = [RelationAutoencoder.from_pretrained(f) for f in finals]
    if args.train_only:
        return
    names = list(groups)
    cfg = EvalConfig(
        dataset="advae-hub/tabletop-relations-val",
        transfer_datasets=("advae-hub/tabletop-relations-novel", "advae-hub/tabletop-relations-meshes"),
        output_dir=str(out / "eval"),
        finetune=False,
        baselines=False,
        progress=False,
        comparisons=tuple((n, args.baseline) for n in names if n != args.baseline and args.baseline in groups),
        head=FitConfig(precision=args.precision),
        attackers=AttackerConfig(precision=args.precision),
    )
    t0 = time.perf_counter()
    res = evaluate(
        groups,
        cfg,
        provenance={
            "command": "python experiments/select_invariance.py "
            + " ".join(
                f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                for k, v in vars(args).items()
                if v
            ),
            "train_seconds": timings,
        },
    )
    print(f"evaluated {sum(len(g) for g in groups.values())} encoders in {time.perf_counter() - t0:.0f} s")
    print(
        f"{'displacement':>20}: selection "
        + " / ".join(f"{100 * v['mean']:.1f}" for v in res["selection"]["displacement/frozen"].values())
        + f"  MLP identity {100 * res['leakage']['displacement']['mlp_accuracy']['mean']:.1f}  transfer "
        + " / ".join(f"{100 * t['rows']['displacement/frozen']['mean']:.1f}" for t in res["transfer"].values())
    )
    print_rows(res, names)
    (out / "select.json").write_text(json.dumps({"args": vars(args), "train_seconds": timings}, indent=1))


if __name__ == "__main__":
    main()

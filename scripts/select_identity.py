"""Choose the identity-removal settings on validation scenes, never on a test split.

Trains candidate ADVAE settings on the quick recipe's training set (advae-hub/tabletop-relations-mini) and
evaluates them with the evaluation's own code on advae-hub/tabletop-relations-val (400 arrangements drawn with
a seed of their own, disjoint from training and from the evaluation set advae-hub/tabletop-relations):
frozen selection in conditions 0-2, identity attackers and the relation probe, paired against DVAE (the
lambda = 0 control). Prints one line per candidate and writes ``OUT/select.json`` and the evaluation report.

    python scripts/select_identity.py --seeds 0 1 --epochs 10
    python scripts/select_identity.py --candidates 'id1={"identity_weight": 1.0, "adv_steps": 2}'
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from advae_hub import load_dataset
from advae_hub.eval.evaluate import EvalConfig, evaluate
from advae_hub.models.modeling_advae import RelationAutoencoder
from advae_hub.train.trainer import TrainConfig, train

DEFAULT_CANDIDATES = {
    "dvae": ("dvae", {}),
    "advae": ("advae", {}),
    "advae-sample": ("advae", {"adv_input": "sample"}),
    "id-confusion-1": ("advae", {"identity_weight": 1.0, "adv_steps": 2}),
    "id-confusion-0.1": ("advae", {"identity_weight": 0.1, "adv_steps": 2}),
    "id-reversal-1": ("advae", {"identity_weight": 1.0, "identity_loss": "reversal", "adv_steps": 2}),
    "hsic-1": ("advae", {"independence_weight": 1.0}),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--candidates", nargs="*", default=None,
                   help="NAME=JSON ADVAEConfig overrides (model advae); default: a built-in list with dvae and advae")
    p.add_argument("--only", nargs="*", default=None, help="run only these built-in candidates")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--output-dir", default="outputs/select")
    args = p.parse_args()
    cands = dict(DEFAULT_CANDIDATES)
    if args.candidates:
        cands = {"dvae": ("dvae", {})}
        for c in args.candidates:
            name, js = c.split("=", 1)
            cands[name] = ("advae", json.loads(js))
    if args.only:
        cands = {k: v for k, v in cands.items() if k in args.only or k == "dvae"}
    out = Path(args.output_dir)
    train_ds = load_dataset("advae-hub/tabletop-relations-mini")
    val = load_dataset("advae-hub/tabletop-relations-val")
    groups = {}
    for name, (model, overrides) in cands.items():
        groups[name] = []
        for seed in args.seeds:
            run = out / "train" / f"{name}-seed{seed}"
            if not (run / "model" / "config.json").exists():
                train(TrainConfig(model=model, recipe="quick", dataset=train_ds.name, output_dir=str(run), seed=seed,
                                  epochs=args.epochs, model_overrides=overrides), dataset=train_ds)
            groups[name].append(RelationAutoencoder.from_pretrained(run / "model"))
    cfg = EvalConfig(dataset=val.name, output_dir=str(out / "eval"), finetune=False, max_train_scenes=None,
                     max_test_scenes=None, knn_train_per_type=200, probe_pairs=800,
                     comparisons=tuple((n, "dvae") for n in cands if n != "dvae"))
    res = evaluate(groups, cfg, dataset=val)
    rows = {}
    for name in cands:
        sel = res["selection"][f"{name}/frozen"]
        leak = res["leakage"][name]
        rows[name] = {"c0": sel["0"]["mean"], "c1": sel["1"]["mean"], "c2": sel["2"]["mean"],
                      "knn_identity": leak["knn_accuracy"]["mean"], "mlp_identity": leak["mlp_accuracy"]["mean"],
                      "linear_identity": leak["linear_probe_accuracy"]["mean"],
                      "fresh_adversary": leak["fresh_adversary_relative_error"]["mean"],
                      "relation_probe": res["relation_probe"][name]["accuracy"]["mean"],
                      "overrides": cands[name][1]}
        r = rows[name]
        print(f"{name:>20}: selection {100 * r['c0']:.1f} / {100 * r['c1']:.1f} / {100 * r['c2']:.1f}  identity k-NN "
              f"{100 * r['knn_identity']:.1f} linear {100 * r['linear_identity']:.1f} MLP {100 * r['mlp_identity']:.1f}  "
              f"fresh/blind {r['fresh_adversary']:.2f}  relation probe {100 * r['relation_probe']:.1f}")
    (out / "select.json").write_text(json.dumps({"seeds": args.seeds, "epochs": args.epochs, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()

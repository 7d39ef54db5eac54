"""Compare the encoders of two reproductions on validation scenes, seed by seed.

A recipe change (a smaller encoder, fewer epochs) has to be shown on validation data before it replaces the
one it changes, never on the test split. This evaluates the trained encoders of two ``reproduce`` output
folders (``A/train/<variant>-seed<k>/model`` and the same under ``B``) on ``advae-hub/tabletop-relations-val``
(400 arrangements of their own seed, disjoint from the training set and from the evaluation set) with the
evaluation's own code, and writes the report there: frozen relation selection in conditions 0-2, identity
attackers and probes per variant and recipe, and for every variant the paired difference B - A (same seed =
same data order and noise; the initialisations differ with the architecture) with its 95 % interval, beside
the noise floor (DVAE against DVAE with another noise seed, under B).

    .venv/bin/python experiments/compare_recipes.py --a outputs/reproduce-64px --b outputs/reproduce \\
        --output-dir outputs/compare-recipes
"""

from __future__ import annotations

import argparse
from pathlib import Path

from advae_hub import load_dataset
from advae_hub.eval.evaluate import EvalConfig, evaluate
from advae_hub.studies.reproduction import VARIANTS, trained_encoders


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", required=True, help="reproduce output folder of the recipe being replaced")
    ap.add_argument("--b", required=True, help="reproduce output folder of the candidate recipe")
    ap.add_argument("--dataset", default="advae-hub/tabletop-relations-val")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--output-dir", default="outputs/compare-recipes")
    args = ap.parse_args()
    groups = {}
    for v in args.variants:
        for tag, root in (("A", args.a), ("B", args.b)):
            group = trained_encoders(root, v)
            if not group:
                raise SystemExit(
                    f"no trained encoders of {v!r} under {root}/train: run advae-hub reproduce there first"
                )
            groups[f"{v}@{tag}"] = group
    noise = ("dvae@B", "dvae-noise@B") if {"dvae", "dvae-noise"} <= set(args.variants) else None
    cfg = EvalConfig(
        dataset=args.dataset,
        output_dir=args.output_dir,
        baselines=False,
        finetune=False,
        max_train_scenes=None,
        max_test_scenes=None,
        comparisons=tuple((f"{v}@B", f"{v}@A") for v in args.variants),
        noise_pair=noise,
    )
    results = evaluate(groups, cfg, dataset=load_dataset(args.dataset))
    sel = results["selection"]
    print(f"{'variant':<12} {'recipe':<6} {'c0':>6} {'c1':>6} {'c2':>6} {'MLP id':>7} {'k-NN id':>8}")
    for v in args.variants:
        for tag in ("A", "B"):
            s, leak = sel[f"{v}@{tag}/frozen"], results["leakage"][f"{v}@{tag}"]
            print(
                f"{v:<12} {tag:<6} "
                + " ".join(f"{100 * s[c]['mean']:6.1f}" for c in ("0", "1", "2"))
                + f" {100 * leak['mlp_accuracy']['mean']:7.1f} {100 * leak['knn_accuracy']['mean']:8.1f}"
            )
    for name, d in results["paired"].items():
        cells = "; ".join(
            f"{k} {100 * m['mean']:+.1f} [{100 * m['ci95'][0]:+.1f}, {100 * m['ci95'][1]:+.1f}]" for k, m in d.items()
        )
        print(f"{name}: {cells}")
    print(f"report: {Path(args.output_dir) / 'report.md'}")


if __name__ == "__main__":
    main()

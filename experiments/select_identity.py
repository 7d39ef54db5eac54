"""Choose the identity-removal settings on validation scenes, never on a test split.

Trains candidate settings with the quick recipe (10 epochs on advae-hub/tabletop-relations-mini) and probes
them on advae-hub/tabletop-relations-val (400 arrangements with a seed of their own, disjoint from training and
from the evaluation set advae-hub/tabletop-relations), with the evaluation's own functions:
- frozen relation selection in conditions 0, 1, 2 on the validation set's own splits (three heads per encoder,
  seeds 1-3, trained together by ``fit_frozen_heads``; their mean);
- identity attackers on the standardised pair embeddings (``identity_leakage``: k-NN, logistic, MLP), fitted on
  the first half of the validation pairs and scored on the second;
- the linear relation probe and its control task (``relation_probe``).

The rule the README applies: among ADVAE-family candidates whose relation probe stays >= 95 %, the lowest MLP
identity. Prints one line per candidate and writes ``OUT/select.json``.

    python experiments/select_identity.py --seeds 0
    python experiments/select_identity.py --only advae hsic-1 --seeds 0 1
    python experiments/select_identity.py --candidates 'mine={"independence_weight": 2.0}'
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from advae_hub import load_dataset
from advae_hub.data.splits import PAPER_CONDITIONS, make_split
from advae_hub.eval import features as F
from advae_hub.eval.probes import identity_leakage, relation_probe
from advae_hub.eval.selection import fit_frozen_heads
from advae_hub.models.modeling_advae import RelationAutoencoder
from advae_hub.train.trainer import TrainConfig, train

CANDIDATES = {
    "dvae": ("dvae", {}),
    "advae": ("advae", {}),
    "id-confusion-1": ("advae", {"identity_weight": 1.0, "adv_steps": 2}),
    "id-confusion-0.3-k4": (
        "advae",
        {
            "identity_weight": 0.3,
            "identity_clusters": 4,
            "adv_steps": 2,
            "adv_warmup_steps": 120,
            "adv_ramp_steps": 120,
        },
    ),
    "hsic-1": ("advae", {"independence_weight": 1.0}),
    "hsic-5": ("advae", {"independence_weight": 5.0}),
    "pair-kl-0.002": ("advae", {"pair_kld_weight": 0.002}),
    "pair-kl-0.01": ("advae", {"pair_kld_weight": 0.01}),
}


def probe(model, pairs, targets, splits) -> dict:
    e = F.pair_embeddings(model, pairs)
    heads = fit_frozen_heads(F.per_scene(e, pairs), targets, splits * 3, [s for s in (1, 2, 3) for _ in splits])
    sel = heads["test"].reshape(3, len(splits)).mean(0)
    ids, n = pairs.labels["catalog_id"], len(e)
    fit, score = np.arange(n // 8 * 4), np.arange(n // 8 * 4, n)
    leak = identity_leakage(e, ids, None, fit, score, 0)
    rel = relation_probe(e, pairs.labels["relation"], ids, fit, score, 0)
    return {
        **{f"c{c}": float(v) for c, v in enumerate(sel)},
        "knn_identity": leak["knn_accuracy"],
        "linear_identity": leak["linear_probe_accuracy"],
        "mlp_identity": leak["mlp_accuracy"],
        "relation_probe": rel["accuracy"],
        "relation_control": rel["control_accuracy"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--candidates", nargs="*", default=None, help="NAME=JSON ADVAEConfig overrides (model advae), added to the list"
    )
    p.add_argument("--only", nargs="*", default=None, help="run only these candidates")
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--output-dir", default="outputs/select")
    args = p.parse_args()
    cands = dict(CANDIDATES)
    for c in args.candidates or []:
        name, js = c.split("=", 1)
        cands[name] = ("advae", json.loads(js))
    if args.only:
        cands = {k: v for k, v in cands.items() if k in args.only}
    out = Path(args.output_dir)
    train_ds = load_dataset("advae-hub/tabletop-relations-mini")
    val = load_dataset("advae-hub/tabletop-relations-val")
    pairs = val.pairs(progress=False)
    targets, target_ids = F.scene_targets(pairs, "top")
    splits = [make_split(target_ids, val.catalog, PAPER_CONDITIONS[c], seed=0) for c in (0, 1, 2)]
    rows = []
    for name, (model, overrides) in cands.items():
        for seed in args.seeds:
            run = out / "train" / f"{name}-seed{seed}"
            if not (run / "model" / "config.json").exists():
                train(
                    TrainConfig(
                        model=model,
                        recipe="quick",
                        dataset=train_ds.name,
                        output_dir=str(run),
                        seed=seed,
                        epochs=args.epochs,
                        model_overrides=overrides,
                        progress=False,
                    ),
                    dataset=train_ds,
                )
            r = {
                "candidate": name,
                "seed": seed,
                "overrides": overrides,
                **probe(RelationAutoencoder.from_pretrained(run / "model"), pairs, targets, splits),
            }
            rows.append(r)
            print(
                f"{name:>20} seed {seed}: selection {100 * r['c0']:.1f} / {100 * r['c1']:.1f} / {100 * r['c2']:.1f}   "
                f"identity k-NN {100 * r['knn_identity']:.1f} linear {100 * r['linear_identity']:.1f} "
                f"MLP {100 * r['mlp_identity']:.1f}   relation probe {100 * r['relation_probe']:.1f} "
                f"(control {100 * r['relation_control']:.1f})",
                flush=True,
            )
    out.mkdir(parents=True, exist_ok=True)
    (out / "select.json").write_text(json.dumps({"epochs": args.epochs, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()

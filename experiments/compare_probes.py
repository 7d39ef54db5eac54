"""Compare two settings of the evaluation's probes on validation scenes, encoder by encoder.

A cheaper probe (bf16 selection heads, a smaller or shorter fresh adversary) may replace the evaluation's only
if it measures the same thing. This evaluates the trained encoders of a ``reproduce`` output folder
(``ROOT/train/<variant>-seed<k>/model``) on ``advae-hub/tabletop-relations-val`` (scenes of their own seed, never
used for training or testing) three times with the evaluation's own code: the baseline settings (A: the
evaluation's defaults, changed by the ``--base-*`` options), the baseline with other probe seeds (A', the probes'
own noise floor: other head seeds, attacker seed + 1000), and the candidate (B: the baseline changed by the other
options). For every metric it prints the mean paired difference B - A over all encoders with its 95 % bootstrap
interval beside A' - A, the rank correlation of B and A across all encoders and its mean within variants (5 seeds
each), and the time of the batched probes of each run. The transfer heads are the same code as the frozen heads
(``fit_frozen_heads``) and are not run here.

    # this round's check: the previous defaults (fp32 heads, 512-wide fresh adversary) against the new ones
    .venv/bin/python experiments/compare_probes.py --encoders outputs/reproduce \\
        --base-head-precision fp32 --base-fresh-hidden 512 --head-precision bf16 --fresh-hidden 256
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy import stats

from advae_hub import load_dataset
from advae_hub.eval.evaluate import EvalConfig, evaluate
from advae_hub.eval.stats import bootstrap_ci
from advae_hub.studies.reproduction import VARIANTS, trained_encoders

METRICS = {  # name -> (section, key) of results.json; selection rows are per condition
    "MLP identity": ("leakage", "mlp_accuracy"),
    "linear identity": ("leakage", "linear_probe_accuracy"),
    "k-NN identity": ("leakage", "knn_accuracy"),
    "fresh adversary / blind": ("leakage", "fresh_adversary_relative_error"),
    "relation probe": ("relation_probe", "accuracy"),
}


def per_encoder(results: dict, labels: list[str]) -> dict[str, np.ndarray]:
    """metric -> one value per encoder (labels in order, seeds in order)."""
    out: dict[str, list] = {}
    for label in labels:
        for c, row in results["selection"][f"{label}/frozen"].items():
            out.setdefault(f"selection c{c}", []).extend(row["values"])
        for name, (section, key) in METRICS.items():
            if key in results[section][label]:
                out.setdefault(name, []).extend(results[section][label][key]["values"])
    return {k: np.asarray(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--encoders", required=True, help="reproduce output folder with train/<variant>-seed<k>/model")
    ap.add_argument("--dataset", default="advae-hub/tabletop-relations-val")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    for prefix, who in (("", "candidate"), ("base-", "baseline (default: the evaluation's)")):
        ap.add_argument(f"--{prefix}head-precision", choices=("fp32", "bf16"), help=f"{who}: frozen heads' precision")
        ap.add_argument(f"--{prefix}head-epochs", type=int, help=f"{who}: frozen heads' epochs")
        ap.add_argument(f"--{prefix}mlp-hidden", type=int, help=f"{who}: MLP attacker width")
        ap.add_argument(f"--{prefix}mlp-steps", type=int, help=f"{who}: MLP attacker steps")
        ap.add_argument(f"--{prefix}fresh-hidden", type=int, help=f"{who}: fresh adversary width")
        ap.add_argument(f"--{prefix}fresh-steps", type=int, help=f"{who}: fresh adversary steps")
    ap.add_argument("--output-dir", default="outputs/compare-probes")
    args = ap.parse_args()
    groups = {}
    for v in args.variants:
        group = trained_encoders(args.encoders, v)
        if not group:
            raise SystemExit(
                f"no trained encoders of {v!r} under {args.encoders}/train: run advae-hub reproduce there first"
            )
        groups[v] = group
    ds = load_dataset(args.dataset)

    def settings(prefix: str) -> tuple[dict, dict]:
        a = {
            k: getattr(args, prefix + k)
            for k in ("head_precision", "head_epochs", "mlp_hidden", "mlp_steps", "fresh_hidden", "fresh_steps")
            if getattr(args, prefix + k) is not None
        }
        head = {k.removeprefix("head_"): v for k, v in a.items() if k.startswith("head_")}
        return head, {k: v for k, v in a.items() if not k.startswith("head_")}

    default = EvalConfig(
        dataset=args.dataset,
        baselines=False,
        finetune=False,
        max_train_scenes=None,
        max_test_scenes=None,
        progress=False,
    )
    base_head, base_attack = settings("base_")
    base = dataclasses.replace(
        default,
        head=dataclasses.replace(default.head, **base_head),
        attackers=dataclasses.replace(default.attackers, **base_attack),
    )
    head, attack = settings("")
    if not head and not attack:
        raise SystemExit("give at least one candidate setting (--head-precision, --fresh-hidden, ...)")
    runs = {
        "A": base,
        "A'": dataclasses.replace(
            base,
            head_seeds=tuple(s + 1000 for s in base.head_seeds),
            attackers=dataclasses.replace(base.attackers, seed=1000),
        ),
        "B": dataclasses.replace(
            base, head=dataclasses.replace(base.head, **head), attackers=dataclasses.replace(base.attackers, **attack)
        ),
    }
    values, seconds = {}, {}
    out = Path(args.output_dir)
    for tag, cfg in runs.items():
        res = evaluate(groups, dataclasses.replace(cfg, output_dir=str(out / tag.replace("'", "-prime"))), dataset=ds)
        values[tag] = per_encoder(res, list(groups))
        seconds[tag] = res["meta"]["stage_seconds"]["batched_probes"]
        print(f"{tag}: batched probes {seconds[tag]:.1f} s for {sum(map(len, groups.values()))} encoders", flush=True)
    report = {
        "baseline": {"head": dataclasses.asdict(base.head), "attackers": dataclasses.asdict(base.attackers)},
        "candidate": {"head": head, "attackers": attack},
        "batched_probe_seconds": seconds,
        "metrics": {},
    }
    variant_of = np.concatenate([[v] * len(g) for v, g in groups.items()])
    print(
        f"{'metric':<26} {'A mean':>8} {'B - A [95 % CI]':>24} {"floor: A' - A [95 % CI]":>26} {'Spearman all / within':>22}"
    )
    for name in values["A"]:
        a, a2, b = (values[t][name] for t in ("A", "A'", "B"))
        d, dn = b - a, a2 - a
        ci, cin = bootstrap_ci(d), bootstrap_ci(dn)
        rho = float(stats.spearmanr(a, b).statistic)
        within = [stats.spearmanr(a[variant_of == v], b[variant_of == v]).statistic for v in groups]
        rho_within = float(np.nanmean(within)) if not np.all(np.isnan(within)) else float("nan")
        report["metrics"][name] = {
            "a_mean": float(a.mean()),
            "b_minus_a": float(d.mean()),
            "b_minus_a_ci95": ci,
            "floor_mean": float(dn.mean()),
            "floor_ci95": cin,
            "floor_mean_abs": float(np.abs(dn).mean()),
            "b_minus_a_mean_abs": float(np.abs(d).mean()),
            "spearman": rho,
            "spearman_within_variants": rho_within,
        }
        print(
            f"{name:<26} {a.mean():8.3f} {d.mean():+8.3f} [{ci[0]:+.3f}, {ci[1]:+.3f}] "
            f"{dn.mean():+9.3f} [{cin[0]:+.3f}, {cin[1]:+.3f}] {rho:10.3f} / {rho_within:.3f}"
        )
    print(f"batched probes: A {seconds['A']:.1f} s, B {seconds['B']:.1f} s ({seconds['A'] / seconds['B']:.2f}x)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "comparison.json").write_text(json.dumps(report, indent=1))
    print(f"written: {out / 'comparison.json'}")


if __name__ == "__main__":
    main()

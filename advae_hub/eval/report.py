"""report.md from results.json: our numbers (mean +- std over encoder seeds) beside the paper's."""

from __future__ import annotations

from pathlib import Path

_DISPLAY = {"displacement": "Displacement", "pixels": "Pixels", "random-init": "Pixels", "vae": "VAE", "dvae": "DVAE",
            "advae": "ADVAE", "advae-noadv": "ADVAE, lambda=0 (ablation)"}


def display(label: str) -> str:
    return _DISPLAY.get(label, _DISPLAY.get(label.removesuffix("-tabletop"), label))


def _pct(d: dict | None) -> str:
    if d is None:
        return "-"
    return f"{100 * d['mean']:.1f} ± {100 * d['std']:.1f}" if d.get("n_seeds", 1) > 1 else f"{100 * d['mean']:.1f}"


def _paper(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def write_report(results: dict, path: Path) -> Path:
    from .evaluate import paper_key

    meta = results["meta"]
    p2, p3 = meta["paper_table2"], meta["paper_table3"]
    conds = sorted(results["splits"], key=int)
    lines = [
        f"# Evaluation report: {meta['dataset']}",
        "",
        f"Every figure of ours is the mean ± standard deviation over {meta['n_seeds']} encoder-training seeds "
        f"(a head seed per encoder seed); the paper's figure is in brackets. Run time {meta['seconds'] / 60:.1f} min "
        f"on {meta['machine']}.",
        *(["", "Encoders: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in meta["provenance"].items()) + "."]
          if meta.get("provenance") else []),
        "",
        f"## Relation selection (Table 2): test accuracy, target relation \"{meta['relation']}\", in %",
        "",
        "| Condition | train/val targets | test targets | train / val / test scenes | binomial s.e. at 50 % |",
        "|---|---|---|---|---|",
    ]
    for c in conds:
        s = results["splits"][c]
        lines.append(f"| {c} | {s['train_objects']} | {s['test_objects']} | {s['train']} / {s['val']} / {s['test']} | {100 * s['binomial_se_at_50pct']:.1f} |")
    lines += ["", "| Features | " + " | ".join(f"condition {c}" for c in conds) + " |", "|---|" + "---|" * len(conds)]
    rank = ["displacement", "pixels", "vae", "dvae", "advae"]

    def sort_key(key):
        label, mode = key.split("/")
        pk = paper_key(label)
        return (label != "displacement", mode != "finetuned", rank.index(pk) if pk in rank else 9, label)

    order = sorted(results["selection"], key=sort_key)
    for key in order:
        label, mode = key.split("/")
        paper = p2.get(f"{paper_key(label)}/{mode}", {})
        name = display(label) + ("" if label == "displacement" else f" ({'ftuned' if mode == 'finetuned' else 'frozen'})")
        cells = [f"{_pct(results['selection'][key].get(c))} [{_paper(paper.get(c, paper.get(int(c))))}]" for c in conds]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "![relation selection](selection.png)", "",
              "## k-NN relation probes (Table 3), in %", "",
              f"k-NN (k=5) on embeddings, trained on {_first(results['knn'])['top_bottom']['n_train']} pairs per relation type, "
              f"tested on {_first(results['knn'])['top_bottom']['n_test']} (top-bottom) and {_first(results['knn'])['left_right']['n_test']} "
              "(left-right) held-out pairs. The random-label control trains on shuffled labels; it should score no better than "
              "a constant guess of the majority class (last column). The paper's k-NN data had a moving arm in view; ours does not.", "",
              "| Features | top-bottom | left-right | random labels (tb / lr) | majority class (tb / lr) |", "|---|---|---|---|---|"]
    for label, r in results["knn"].items():
        pk = "raw_pixels" if label == "raw_pixels" else paper_key(label)
        paper = p3.get(pk, {}) if pk != "pixels" else {}
        name = "Raw pixels (16x16)" if label == "raw_pixels" else display(label)
        lines.append(f"| {name} | {_pct(r['top_bottom']['accuracy'])} [{_paper(paper.get('top_bottom'))}] | "
                     f"{_pct(r['left_right']['accuracy'])} [{_paper(paper.get('left_right'))}] | "
                     f"{_pct(r['top_bottom']['random_label_accuracy'])} / {_pct(r['left_right']['random_label_accuracy'])} | "
                     f"{_pct(r['top_bottom']['majority_rate'])} / {_pct(r['left_right']['majority_rate'])} |")
    lines += ["", "## Object identity left in pair embeddings (not in the paper)", "",
              "On held-out pairs. Lower means less identity. Variance explained: share of the embedding's variance explained by "
              "object identity. k-NN and linear probe: identity accuracy (chance 25 % for the paper's four objects; the "
              "linear probe saturates even for weak encoders, so it is not the only measure). Fresh adversary: error of an "
              "adversary trained after the fact on the frozen embeddings to regenerate the object crop, relative to a blind "
              "guess of the mean object image (1.0 = no identity recoverable; higher = less leakage).", "",
              "| Encoder | variance explained | k-NN identity | linear-probe identity | fresh adversary / blind (higher = less) | linear probe of the relation (4-way) |",
              "|---|---|---|---|---|---|"]
    for label, r in results["leakage"].items():
        lines.append(f"| {display(label)} | {_pct(r['variance_explained'])} | {_pct(r['knn_accuracy'])} | {_pct(r['linear_probe_accuracy'])} | "
                     f"{r['fresh_adversary_relative_error']['mean']:.3f} ± {r['fresh_adversary_relative_error']['std']:.3f} | "
                     f"{_pct(results['relation_probe'][label])} |")
    abl = _ablation(results)
    if abl:
        lines += ["", "## Ablation: what the adversary adds", "", *abl]
    lines += ["", "## Figure 3: t-SNE of pair embeddings", "", "![t-SNE](tsne.png)", ""]
    path.write_text("\n".join(lines))
    return path


def _first(d: dict) -> dict:
    return next(iter(d.values()))


def _ablation(results: dict) -> list[str]:
    """ADVAE against ADVAE with lambda = 0 (same conditioning, adversary without influence)."""
    full = next((k for k in results["leakage"] if k.removesuffix("-tabletop") == "advae"), None)
    if full is None or "advae-noadv" not in results["leakage"]:
        return []
    rows = ["| Measure | ADVAE | ADVAE, lambda=0 | difference |", "|---|---|---|---|"]
    for c in sorted(results["splits"], key=int):
        a, b = results["selection"][f"{full}/frozen"][c], results["selection"]["advae-noadv/frozen"][c]
        rows.append(f"| selection, condition {c} (frozen) | {_pct(a)} | {_pct(b)} | {100 * (a['mean'] - b['mean']):+.1f} |")
    for k, name in (("variance_explained", "identity variance explained"), ("knn_accuracy", "k-NN identity"),
                    ("fresh_adversary_relative_error", "fresh adversary / blind")):
        a, b = results["leakage"][full][k], results["leakage"]["advae-noadv"][k]
        scale = 1 if k.startswith("fresh") else 100
        rows.append(f"| {name} | {scale * a['mean']:.3g} | {scale * b['mean']:.3g} | {scale * (a['mean'] - b['mean']):+.3g} |")
    return rows

"""report.md from results.json: our numbers (mean and 95 % bootstrap interval over encoder seeds) beside the
paper's, paired differences read against the noise floor, and the identity issue's targets."""

from __future__ import annotations

from pathlib import Path

from .paper import paper_key

_DISPLAY = {
    "displacement": "Displacement",
    "pixels": "Pixels",
    "random-init": "Pixels",
    "vae": "VAE",
    "dvae": "DVAE",
    "advae": "ADVAE",
    "advae-noadv": "ADVAE, lambda=0 (ablation)",
    "raw_pixels": "Raw pixels (16x16)",
    "dvae-noise": "DVAE, other noise seed (noise floor)",
    "advae-hsic": "ADVAE + HSIC penalty",
    "advae-invariant": "ADVAE, invariant (random objects + counterfactual)",
    "advae-id": "ADVAE + identity adversary",
}

# The identity issue's targets for the best ADVAE-family variant (quick recipe).
TARGETS = {
    "selection_c0": 0.97,
    "selection_c12": 0.95,
    "half_width": 0.03,
    "knn_identity": 0.35,
    "mlp_identity": 0.40,
    "fresh_adversary": 0.7,
    "relation_probe": 0.95,
    "beats_control_by": 0.05,
}


def display(label: str) -> str:
    return _DISPLAY.get(label, _DISPLAY.get(label.removesuffix("-tabletop"), label))


def _pct(d: dict | None) -> str:
    if d is None:
        return "-"
    if d.get("n_seeds", 1) > 1:
        lo, hi = d["ci95"]
        return f"{100 * d['mean']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"{100 * d['mean']:.1f}"


def _hw(d: dict) -> float:
    """Half-width of the wider of the bootstrap and t intervals (five seeds: the bootstrap under-covers)."""
    return max((d[k][1] - d[k][0]) / 2 for k in ("ci95", "ci95_t") if k in d)


def _ratio(d: dict) -> str:
    if d.get("n_seeds", 1) > 1:
        return f"{d['mean']:.2f} [{d['ci95'][0]:.2f}, {d['ci95'][1]:.2f}]"
    return f"{d['mean']:.2f}"


def _paper(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


SMALL_SPLIT_SE = 0.05  # a test split whose binomial s.e. at 50 % exceeds this is flagged as too small


def _transfer_sections(results: dict) -> list[str]:
    lines = []
    for t in (results.get("transfer") or {}).values():
        lines += [
            f"## Transfer to unseen shapes: heads trained on this set, tested on {t['dataset']}, in %",
            "",
            f"Frozen heads (the same head seeds) trained on {t['source_train_scenes']} condition-0 training scenes "
            f"of the evaluation set and tested on {t['test_scenes']} scenes of {t['dataset']} (shapes and colours no "
            f"encoder or head has seen; binomial s.e. {100 * t['binomial_se_at_50pct']:.1f} points at 50 %). "
            + (
                f"Adapted: each encoder first fine-tuned without labels (its own VAE objective) for "
                f"{t['adapt_epochs']} epochs on the other {t['adapt_scenes']} scenes of that set. "
                if t["adapt_epochs"]
                else ""
            )
            + "Displacement (box geometry only, no pixels) is the geometric reference.",
            "",
            "| Features | frozen encoder | adapted encoder |",
            "|---|---|---|",
        ]
        rows = t["rows"]
        for label in dict.fromkeys(k.split("/")[0] for k in rows):
            lines.append(
                f"| {display(label)} | {_pct(rows.get(f'{label}/frozen'))} | {_pct(rows.get(f'{label}/adapted'))} |"
            )
        lines.append("")
    return lines


def write_report(results: dict, path: Path) -> Path:

    meta = results["meta"]
    # The paper's figures only beside the paper's objects (a user catalog has other objects and conditions).
    comparable = meta.get("paper_comparable", True)
    p2, p3 = (meta["paper_table2"], meta["paper_table3"]) if comparable else ({}, {})
    conds = sorted(results["splits"], key=int)
    lines = [
        f"# Evaluation report: {meta['dataset']}",
        "",
        f"Every figure of ours is the mean over {meta['n_seeds']} encoder-training seeds with its 95 % percentile "
        f"bootstrap interval over seeds in brackets; each encoder's selection figure is the mean of "
        f"{len(meta.get('head_seeds', [0]))} frozen heads with seeds {meta.get('head_seeds')} (the same for every "
        f"encoder). The paper's figure follows in braces. Run time {meta['seconds'] / 60:.1f} min "
        f"({meta.get('seconds_per_encoder', 0):.1f} s per encoder) on {meta['machine']}.",
        *(
            ["", "Encoders: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in meta["provenance"].items()) + "."]
            if meta.get("provenance")
            else []
        ),
        *(
            [
                "",
                "Precision: "
                + "; ".join(
                    f"{part} {c['used']} ({c['requested']}: {c['reason']})" for part, c in meta["precision"].items()
                )
                + ".",
            ]
            if meta.get("precision")
            else []
        ),
        "",
        f'## Relation selection (Table 2): test accuracy, target relation "{meta["relation"]}", in %',
        "",
        "| Condition | train/val targets | test targets | train / val / test scenes | binomial s.e. at 50 % |",
        "|---|---|---|---|---|",
    ]
    for c in conds:
        s = results["splits"][c]
        lines.append(
            f"| {c} | {s['train_objects']} | {s['test_objects']} | {s['train']} / {s['val']} / {s['test']} | {100 * s['binomial_se_at_50pct']:.1f} |"
        )
    lines += ["", "| Features | " + " | ".join(f"condition {c}" for c in conds) + " |", "|---|" + "---|" * len(conds)]
    rank = ["displacement", "pixels", "vae", "dvae", "advae"]

    def sort_key(key):
        label, mode = key.split("/")
        pk = paper_key(label)
        return (label != "displacement", mode != "finetuned", rank.index(pk) if pk in rank else 9, label)

    for key in sorted(results["selection"], key=sort_key):
        label, mode = key.split("/")
        paper = p2.get(f"{paper_key(label)}/{mode}", {})
        name = display(label) + (
            "" if label == "displacement" else f" ({'ftuned' if mode == 'finetuned' else 'frozen'})"
        )
        cells = [
            f"{_pct(results['selection'][key].get(c))} {{{_paper(paper.get(c, paper.get(int(c))))}}}" for c in conds
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "![relation selection](selection.png)", ""]
    small = [c for c in conds if results["splits"][c]["binomial_se_at_50pct"] > SMALL_SPLIT_SE]
    if small:
        lines += [
            f"Too small for a reliable figure: condition(s) {', '.join(small)} test on fewer than "
            f"{round(0.25 / SMALL_SPLIT_SE**2)} scenes (binomial s.e. above {100 * SMALL_SPLIT_SE:.0f} points at 50 %); "
            "render more arrangements for them.",
            "",
        ]
    lines += _transfer_sections(results)
    lines += _paired_section(results)
    lines += _targets_section(results)
    knn0 = next(iter(results["knn"].values()))
    lines += [
        "## k-NN relation probes (Table 3), in %",
        "",
        f"k-NN (k=5) on standardised embeddings, trained on {knn0['top_bottom']['n_train']} pairs per relation type, "
        f"tested on {knn0['top_bottom']['n_test']} (top-bottom) and {knn0['left_right']['n_test']} (left-right) held-out "
        f"pairs (binomial s.e. {100 * (0.25 / max(1, min(knn0['top_bottom']['n_test'], knn0['left_right']['n_test']))) ** 0.5:.1f} "
        "points at 50 %). The control task (Hewitt & Liang, 2019) gives each (object, relation) a random but consistent label: "
        "features that score well on it memorise identity. Selectivity = accuracy - control accuracy (higher is better). "
        "The paper's k-NN data had a moving arm in view; ours does not.",
        "",
        "| Features | top-bottom | left-right | control (tb / lr) | selectivity (tb / lr) | majority class (tb / lr) |",
        "|---|---|---|---|---|---|",
    ]
    for label, r in results["knn"].items():
        pk = "raw_pixels" if label == "raw_pixels" else paper_key(label)
        paper = p3.get(pk, {}) if pk != "pixels" else {}
        tb, lr = r["top_bottom"], r["left_right"]
        lines.append(
            f"| {display(label)} | {_pct(tb['accuracy'])} {{{_paper(paper.get('top_bottom'))}}} | "
            f"{_pct(lr['accuracy'])} {{{_paper(paper.get('left_right'))}}} | "
            f"{_pct(tb['control_accuracy'])} / {_pct(lr['control_accuracy'])} | "
            f"{_pct(tb['selectivity'])} / {_pct(lr['selectivity'])} | "
            f"{_pct(tb['majority_rate'])} / {_pct(lr['majority_rate'])} |"
        )
    lines += [
        "",
        "## Object identity left in pair embeddings (not in the paper)",
        "",
        "Post-hoc attackers trained after the encoder is frozen, on the standardised pair embeddings of one half of "
        "the evaluation scenes, scored on the other half. Lower identity accuracy means less identity (chance 25 % "
        "for the paper's four objects). Fresh adversary / blind: error of an MLP trained to regenerate the object "
        "crop from the embedding, relative to the mean object image (1.0 = nothing recoverable). Displacement is the "
        "floor (no identity by construction), raw pixels the ceiling. The linear relation probe (4-way) comes with "
        "its control task and selectivity.",
        "",
        "| Features | variance explained | k-NN identity | linear identity | MLP identity | fresh adversary / blind | "
        "relation probe | control | selectivity |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, r in results["leakage"].items():
        rp = results["relation_probe"].get(label, {})
        fresh = _ratio(r["fresh_adversary_relative_error"]) if "fresh_adversary_relative_error" in r else "-"
        lines.append(
            f"| {display(label)} | {_pct(r['variance_explained'])} | {_pct(r['knn_accuracy'])} | "
            f"{_pct(r['linear_probe_accuracy'])} | {_pct(r['mlp_accuracy'])} | {fresh} | "
            f"{_pct(rp.get('accuracy'))} | {_pct(rp.get('control_accuracy'))} | {_pct(rp.get('selectivity'))} |"
        )
    lines += [
        "",
        "![identity leakage against selection](leakage_vs_selection.png)",
        "",
        "## Figure 3: t-SNE of pair embeddings",
        "",
        "![t-SNE](tsne.png)",
        "",
    ]
    text = "\n".join(lines)
    if not comparable:  # no paper figure to show: drop the empty braces
        text = text.replace(" {-}", "").replace(" The paper's figure follows in braces.", "")
    path.write_text(text)
    return path


def _paired_section(results: dict) -> list[str]:
    paired = results.get("paired") or {}
    floor = results.get("noise_floor")
    if not paired and not floor:
        return []
    lines = ["## Paired differences (same seed = same initialisation and data order), in points", ""]
    if floor:
        a, b = floor["pair"]
        lines += [
            f"Noise floor: {display(a)} against {display(b)}, which differ only in the sampling-noise seed. One "
            "retrain moves a run by the mean absolute difference; the floor is the 95 % Student-t bound of a mean "
            f"of {floor['metrics'][next(iter(floor['metrics']))]['n_seeds']} such noise differences, the scale "
            "of a comparison of means. A difference of means within the floor is marked *within noise*; "
            "(excl. 0) marks one whose bootstrap and t intervals both exclude zero.",
            "",
            "| Measure | one retrain (mean abs. difference) | floor for a mean over seeds |",
            "|---|---|---|",
        ]
        for k, v in floor["metrics"].items():
            lines.append(f"| {k} | {100 * v['per_run']:.1f} | {100 * v['floor']:.1f} |")
        lines.append("")
    if paired:
        measures = list(next(iter(paired.values())))
        lines += ["| Comparison | " + " | ".join(measures) + " |", "|---|" + "---|" * len(measures)]
        for name, d in paired.items():
            cells = []
            for m in measures:
                v = d[m]
                mark = (
                    " *within noise*" if v.get("inside_noise_floor") else (" (excl. 0)" if v["excludes_zero"] else "")
                )
                cells.append(f"{100 * v['mean']:+.1f} [{100 * v['ci95'][0]:+.1f}, {100 * v['ci95'][1]:+.1f}]{mark}")
            a, b = name.split(" - ")
            lines.append(f"| {display(a)} - {display(b)} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _targets_section(results: dict) -> list[str]:
    blocks = results.get("targets") or []
    if isinstance(blocks, dict):
        blocks = [blocks]
    if not blocks:
        return []
    lines = [
        "## Targets of the identity issue",
        "",
        "Half-widths are those of the wider of the bootstrap and Student-t intervals; the control of every ADVAE "
        "variant is DVAE (ADVAE at lambda = 0 trains the same encoder bit for bit).",
        "",
        "| Target | " + " | ".join(f"{display(t['variant'])}" for t in blocks) + " |",
        "|---|" + "---|" * len(blocks),
    ]
    for i, row in enumerate(blocks[0]["rows"]):
        cells = []
        for t in blocks:
            r = t["rows"][i]
            cells.append(f"{r['measured']} {'(met)' if r['met'] else '**(not met)**'}")
        lines.append(f"| {row['target']} | " + " | ".join(cells) + " |")
    return lines + [""]


def target_rows(results: dict, variant: str, control: str) -> dict | None:
    """Check the identity issue's targets for ``variant`` against its lambda = 0 ``control``."""
    if f"{variant}/frozen" not in results["selection"] or variant not in results["leakage"]:
        return None
    sel = results["selection"][f"{variant}/frozen"]
    leak = results["leakage"][variant]
    rows = []

    def add(target, d, ok):
        rows.append({"target": target, "measured": _pct(d) if isinstance(d, dict) else d, "met": bool(ok)})

    hw = _hw

    if "0" in sel:
        add(
            ">= 97 % selection, condition 0, half-width <= 3",
            sel["0"],
            sel["0"]["mean"] >= TARGETS["selection_c0"] and hw(sel["0"]) <= TARGETS["half_width"],
        )
    for c in ("1", "2"):
        if c in sel:
            add(
                f">= 95 % selection, condition {c}, half-width <= 3",
                sel[c],
                sel[c]["mean"] >= TARGETS["selection_c12"] and hw(sel[c]) <= TARGETS["half_width"],
            )
    add("k-NN identity <= 35 %", leak["knn_accuracy"], leak["knn_accuracy"]["mean"] <= TARGETS["knn_identity"])
    add("MLP identity <= 40 %", leak["mlp_accuracy"], leak["mlp_accuracy"]["mean"] <= TARGETS["mlp_identity"])
    fa = leak["fresh_adversary_relative_error"]
    add("fresh adversary / blind >= 0.7", _ratio(fa), fa["mean"] >= TARGETS["fresh_adversary"])
    rp = results["relation_probe"][variant]["accuracy"]
    add("linear relation probe >= 95 %", rp, rp["mean"] >= TARGETS["relation_probe"])
    for key, t in (results.get("transfer") or {}).items():  # unseen shapes: box geometry alone is the reference
        mine, ref = t["rows"].get(f"{variant}/frozen"), t["rows"].get("displacement/frozen")
        if mine is not None and ref is not None:
            add(f"transfer to {key} >= displacement ({100 * ref['mean']:.1f} %)", mine, mine["mean"] >= ref["mean"])
    d = (results.get("paired") or {}).get(f"{variant} - {control}", {}).get("conditions 1-2 (mean)")
    if d is not None:
        measured = f"{100 * d['mean']:+.1f} [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] points"
        add(
            ">= +5 points over its lambda=0 control on conditions 1-2, interval excluding 0",
            measured,
            d["mean"] >= TARGETS["beats_control_by"] and d["excludes_zero"] and d["ci95"][0] > 0,
        )
    return {"variant": variant, "control": control, "rows": rows}

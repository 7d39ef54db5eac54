"""The setting chosen on validation scenes, measured once on the test split beside the quick reproduction.

Evaluates the encoders of ``experiments/select_invariance.py`` (one candidate, 5 seeds) with the quick
reproduction's evaluation settings on ``advae-hub/tabletop-relations`` (its test scenes) with transfer rows on
``advae-hub/tabletop-relations-novel``, beside the reproduction's paper-faithful ADVAE and DVAE and the DVAE with
another noise seed (the noise floor), seed-paired. The report goes to OUT.

    python experiments/test_invariance.py --candidate advae-random-inv10 \
        --candidates-dir outputs/select-invariance --reproduction-dir outputs/reproduce --output-dir outputs/test-invariance
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from select_invariance import print_rows  # the script's folder is on sys.path

from advae_hub.eval.evaluate import evaluate
from advae_hub.models.modeling_advae import RelationAutoencoder
from advae_hub.studies.reproduction import REPRODUCE_RECIPES

REFERENCE_GROUPS = ("advae", "dvae", "dvae-noise")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--candidate", default="advae-random-inv10")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--candidates-dir", default="outputs/select-invariance")
    p.add_argument("--reproduction-dir", default="outputs/reproduce")
    p.add_argument("--output-dir", default="outputs/test-invariance")
    args = p.parse_args()
    load = lambda d: RelationAutoencoder.from_pretrained(d)  # noqa: E731
    groups = {
        args.candidate: [
            load(Path(args.candidates_dir) / "train" / f"{args.candidate}-seed{s}" / "model") for s in args.seeds
        ]
    }
    for label in REFERENCE_GROUPS:
        groups[label] = [load(Path(args.reproduction_dir) / "train" / f"{label}-seed{s}" / "model") for s in args.seeds]
    cfg = dataclasses.replace(
        REPRODUCE_RECIPES["quick"].eval,
        output_dir=args.output_dir,
        progress=False,
        comparisons=((args.candidate, "advae"), (args.candidate, "dvae"), ("advae", "dvae")),
        noise_pair=("dvae", "dvae-noise"),
    )
    t0 = time.perf_counter()
    res = evaluate(
        groups,
        cfg,
        provenance={
            "command": "python experiments/test_invariance.py "
            + " ".join(
                f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                for k, v in vars(args).items()
            )
        },
    )
    print(f"evaluated {sum(len(g) for g in groups.values())} encoders in {time.perf_counter() - t0:.0f} s")
    print_rows(res, groups)


if __name__ == "__main__":
    main()

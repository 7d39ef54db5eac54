"""Make the README / docs figure docs/assets/tabletop-mini.png: four scenes of the mini dataset with their
boxes and primary relations, their object crops and their pair crops (what `advae-hub summary` plots), scaled
down and palette-quantised to stay well under 200 kB.

    .venv/bin/python scripts/make_docs_figure.py [--out docs/assets/tabletop-mini.png] [--scenes 4]

Renders advae-hub/tabletop-relations-mini first if it is not in the cache (about a minute on 2 CPU cores).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from PIL import Image

import advae_hub
from advae_hub.data.summary import summarize


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="docs/assets/tabletop-mini.png")
    p.add_argument("--scenes", type=int, default=4)
    p.add_argument("--width", type=int, default=960, help="width of the PNG in pixels")
    args = p.parse_args()
    ds = advae_hub.load_dataset("advae-hub/tabletop-relations-mini")
    with tempfile.TemporaryDirectory() as tmp:
        summarize(ds, out=tmp, n_examples=args.scenes)
        img = Image.open(Path(tmp) / "dataset_summary.png").convert("RGB")
    img = img.resize((args.width, round(img.height * args.width / img.width)), Image.LANCZOS)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    img.quantize(colors=192, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    print(f"{out}: {img.width}x{img.height}, {out.stat().st_size / 1024:.0f} kB")


if __name__ == "__main__":
    main()

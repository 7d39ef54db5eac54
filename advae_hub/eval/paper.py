"""The paper's reported figures (Tables 2 and 3), which the report prints beside ours."""

from __future__ import annotations

# Table 2 and Table 3 of the paper (test accuracy), keyed by feature label and head mode.
PAPER_TABLE2 = {
    ("displacement", "frozen"): {0: 0.995, 1: 0.994, 2: 0.993},
    ("pixels", "finetuned"): {0: 0.943, 1: 0.042, 2: 0.184},
    ("vae", "finetuned"): {0: 0.953, 1: 0.000, 2: 0.354},
    ("dvae", "finetuned"): {0: 0.963, 1: 0.091, 2: 0.246},
    ("advae", "finetuned"): {0: 0.973, 1: 0.217, 2: 0.400},
    ("pixels", "frozen"): {0: 0.943, 1: 0.459, 2: 0.502},
    ("vae", "frozen"): {0: 0.918, 1: 0.101, 2: 0.463},
    ("dvae", "frozen"): {0: 0.881, 1: 0.444, 2: 0.427},
    ("advae", "frozen"): {0: 0.928, 1: 0.660, 2: 0.593},
}
PAPER_TABLE3 = {
    "raw_pixels": {"top_bottom": 0.7489, "left_right": 0.4648},
    "vae": {"top_bottom": 0.893, "left_right": 0.941},
    "dvae": {"top_bottom": 0.910, "left_right": 0.945},
    "advae": {"top_bottom": 0.5731, "left_right": 0.7611},
}


def paper_key(label: str) -> str | None:
    """The paper's row for a group label (zoo names map to their model type; random-init is 'Pixels')."""
    base = {"random-init": "pixels"}.get(label, label.removesuffix("-tabletop"))
    return base if base in ("vae", "dvae", "advae", "pixels", "displacement") else None

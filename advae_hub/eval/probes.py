"""Probes of what pair embeddings carry: k-NN relation classification (Table 3) with its random-label control,
a linear relation probe, and four measures of object-identity leakage (the quantity ADVAE is meant to remove).

All are fitted on one set of pairs and scored on held-out pairs.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.linear_model import LogisticRegression
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from torch import nn

from ..sim.layout import RELATIONS

# Table 3's two relation types: pairs whose primary axis is vertical are top/bottom, horizontal left/right.
RELATION_TYPES = {"top_bottom": (1, ("top", "bottom")), "left_right": (0, ("left", "right"))}


def knn_relation_probe(feats: np.ndarray, relation: np.ndarray, axis: np.ndarray, seed: int, n_train: int = 400,
                       max_test: int | None = None, k: int = 5) -> dict:
    """Per relation type: k-NN accuracy trained on ``n_train`` pairs, tested on the held-out rest; and the same
    classifier trained on shuffled labels (must stay near chance, 50 %)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, (ax, rels) in RELATION_TYPES.items():
        rows = rng.permutation(np.flatnonzero(axis == ax))
        y = (relation[rows] == RELATIONS.index(rels[0])).astype(int)
        if len(rows) <= n_train:
            raise ValueError(f"k-NN probe {name}: {len(rows)} pairs, need more than n_train={n_train}; use a bigger dataset")
        tr, te = slice(0, n_train), slice(n_train, None if max_test is None else n_train + max_test)
        knn = KNeighborsClassifier(k).fit(feats[rows[tr]], y[tr])
        shuffled = KNeighborsClassifier(k).fit(feats[rows[tr]], rng.permutation(y[tr]))
        out[name] = {
            "accuracy": float(knn.score(feats[rows[te]], y[te])),
            "random_label_accuracy": float(shuffled.score(feats[rows[te]], y[te])),
            "majority_rate": float(max(y[te].mean(), 1 - y[te].mean())),  # what a constant guess scores
            "n_train": n_train,
            "n_test": int(len(y[te])),
        }
    return out


def linear_probe(feats: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray) -> float:
    """Held-out accuracy of a logistic regression on standardized features."""
    clf = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    return float(clf.fit(feats[train], y[train]).score(feats[test], y[test]))


def variance_explained(feats: np.ndarray, y: np.ndarray) -> float:
    """Share of the embedding's total variance explained by the class means (eta squared, summed over dims)."""
    mu = feats.mean(0)
    total = ((feats - mu) ** 2).sum()
    between = sum((y == c).sum() * ((feats[y == c].mean(0) - mu) ** 2).sum() for c in np.unique(y))
    return float(between / max(total, 1e-12))


class _FreshAdversary(nn.Module):
    """An MLP that regenerates the (downsampled) object crop from a frozen pair embedding."""

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 512):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out_dim), nn.Sigmoid())

    def forward(self, x):
        return self.net(x)


def fresh_adversary_error(feats: np.ndarray, objects: torch.Tensor, train: np.ndarray, test: np.ndarray, seed: int,
                          size: int = 16, steps: int = 600, lr: float = 1e-3) -> dict:
    """Train a new adversary after the fact on frozen embeddings to regenerate the object crop o_j, and compare
    its held-out error with a blind baseline that always predicts the mean training object image.
    ``relative_error`` near 1 means the embeddings say nothing about the object's appearance."""
    torch.manual_seed(seed)
    target = F.adaptive_avg_pool2d(objects.float(), size).flatten(1)
    x = torch.as_tensor(feats, dtype=torch.float32)
    mean, std = x[train].mean(0), x[train].std(0).clamp_min(1e-6)
    x = (x - mean) / std
    adv = _FreshAdversary(x.shape[1], target.shape[1])
    opt = torch.optim.Adam(adv.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    tr = torch.as_tensor(train)
    for _ in range(steps):
        b = tr[torch.randint(len(tr), (256,), generator=g)]
        loss = F.mse_loss(adv(x[b]), target[b])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        err = float(F.mse_loss(adv(x[test]), target[test]))
        blind = float(F.mse_loss(target[train].mean(0, keepdim=True).expand(len(test), -1), target[test]))
    return {"adversary_mse": err, "blind_mse": blind, "relative_error": err / max(blind, 1e-12)}


def identity_leakage(feats: np.ndarray, catalog_id: np.ndarray, objects: torch.Tensor, train: np.ndarray,
                     test: np.ndarray, seed: int, k: int = 5) -> dict:
    """Object identity left in pair embeddings, four ways, on held-out pairs. Chance is 1 / number of objects."""
    knn = KNeighborsClassifier(k).fit(feats[train], catalog_id[train])
    return {
        "variance_explained": variance_explained(feats[test], catalog_id[test]),
        "knn_accuracy": float(knn.score(feats[test], catalog_id[test])),
        "linear_probe_accuracy": linear_probe(feats, catalog_id, train, test),
        **{f"fresh_adversary_{k_}": v for k_, v in fresh_adversary_error(feats, objects, train, test, seed).items()},
        "chance": 1.0 / len(np.unique(catalog_id)),
    }

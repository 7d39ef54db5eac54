"""Probes of what pair embeddings carry: k-NN relation classification (Table 3) with its control task, a
linear relation probe with its selectivity, and post-hoc attackers of object identity (the quantity ADVAE is
meant to remove).

All are fitted on one set of pairs and scored on held-out pairs of other scenes, on standardised features
(statistics of the fitting pairs), as the selection head sees them. Control tasks follow Hewitt & Liang
(2019): each (object, relation bin) gets a random but consistent label; a probe that scores well on it is
memorising identity, and selectivity = probe accuracy - control accuracy says how much of a probe's accuracy
the relation itself explains.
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

from ..errors import ConfigError
from ..sim.layout import RELATIONS

# Table 3's two relation types: pairs whose primary axis is vertical are top/bottom, horizontal left/right.
RELATION_TYPES = {"top_bottom": (1, ("top", "bottom")), "left_right": (0, ("left", "right"))}


def control_labels(catalog_id: np.ndarray, relation_bin: np.ndarray, n_classes: int, seed: int) -> np.ndarray:
    """Hewitt & Liang's control task: a random label in [0, n_classes) per (object, relation bin), the same
    wherever that combination occurs. Within each bin the objects' labels are a random balanced assignment, so
    the bin alone predicts no label better than the objects' frequencies: features that carry the relation and
    no identity score near chance, features that also carry identity can fit it."""
    rng = np.random.default_rng(10_007 + seed)
    objects = np.unique(catalog_id)
    out = np.empty(len(catalog_id), dtype=np.int64)
    for b in np.unique(relation_bin):
        labels = rng.permutation(np.resize(np.arange(n_classes), len(objects)))
        rows = relation_bin == b
        out[rows] = labels[np.searchsorted(objects, catalog_id[rows])]
    return out


def knn_relation_probe(feats: np.ndarray, relation: np.ndarray, axis: np.ndarray, seed: int, n_train: int = 400,
                       max_test: int | None = None, k: int = 5, catalog_id: np.ndarray | None = None,
                       standardize: bool = True) -> dict:
    """Per relation type: k-NN accuracy trained on ``n_train`` pairs, tested on the held-out rest; with
    ``catalog_id``, the same classifier on the control task (a random binary label per object and relation)
    and the selectivity. ``n_train`` shrinks to half of the available pairs on small datasets (the result
    records the sizes used)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, (ax, rels) in RELATION_TYPES.items():
        rows = rng.permutation(np.flatnonzero(axis == ax))
        y = (relation[rows] == RELATIONS.index(rels[0])).astype(int)
        if len(rows) < 20:
            raise ConfigError(f"k-NN probe {name}: only {len(rows)} pairs of this type; render a bigger dataset")
        n_tr = min(n_train, len(rows) // 2)
        tr, te = slice(0, n_tr), slice(n_tr, None if max_test is None else n_tr + max_test)
        x = feats[rows]
        if standardize:
            x = StandardScaler().fit(x[tr]).transform(x)
        knn = KNeighborsClassifier(k).fit(x[tr], y[tr])
        r = {
            "accuracy": float(knn.score(x[te], y[te])),
            "majority_rate": float(max(y[te].mean(), 1 - y[te].mean())),  # what a constant guess scores
            "n_train": n_tr,
            "n_test": int(len(y[te])),
        }
        if catalog_id is not None:
            yc = control_labels(catalog_id[rows], y, 2, seed)
            r["control_accuracy"] = float(KNeighborsClassifier(k).fit(x[tr], yc[tr]).score(x[te], yc[te]))
            r["selectivity"] = r["accuracy"] - r["control_accuracy"]
        out[name] = r
    return out


def linear_probe(feats: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray) -> float:
    """Held-out accuracy of a logistic regression on standardized features."""
    clf = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    return float(clf.fit(feats[train], y[train]).score(feats[test], y[test]))


def mlp_probe(feats: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray, seed: int,
              hidden: int = 256, steps: int = 800, lr: float = 1e-3, weight_decay: float = 1e-4) -> float:
    """Held-out accuracy of a two-hidden-layer MLP classifier (a non-linear post-hoc attacker) trained with
    Adam on standardized features, full batch."""
    torch.manual_seed(seed)
    x = torch.as_tensor(feats, dtype=torch.float32)
    mean, std = x[train].mean(0), x[train].std(0).clamp_min(1e-6)
    x = (x - mean) / std
    classes, yy = np.unique(y, return_inverse=True)
    t = torch.as_tensor(yy.reshape(-1), dtype=torch.long)
    net = nn.Sequential(nn.Linear(x.shape[1], hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, len(classes)))
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    tr, te = torch.as_tensor(train), torch.as_tensor(test)
    for _ in range(steps):
        loss = F.cross_entropy(net(x[tr]), t[tr])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        return float((net(x[te]).argmax(1) == t[te]).float().mean())


def relation_probe(feats: np.ndarray, relation: np.ndarray, catalog_id: np.ndarray, train: np.ndarray,
                   test: np.ndarray, seed: int) -> dict:
    """Linear relation probe (four relations), its control task and the selectivity."""
    acc = linear_probe(feats, relation, train, test)
    control = linear_probe(feats, control_labels(catalog_id, relation, len(RELATIONS), seed), train, test)
    return {"accuracy": acc, "control_accuracy": control, "selectivity": acc - control}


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


def identity_leakage(feats: np.ndarray, catalog_id: np.ndarray, objects: torch.Tensor | None, train: np.ndarray,
                     test: np.ndarray, seed: int, k: int = 5) -> dict:
    """Object identity left in pair embeddings, on held-out pairs of other scenes and standardized features:
    variance explained, k-NN, logistic and MLP attackers, and a fresh adversary regenerating the object crop
    (skipped when ``objects`` is None). Chance is 1 / number of objects."""
    x = StandardScaler().fit(feats[train]).transform(feats).astype(np.float32)
    knn = KNeighborsClassifier(k).fit(x[train], catalog_id[train])
    out = {
        "variance_explained": variance_explained(x[test], catalog_id[test]),
        "knn_accuracy": float(knn.score(x[test], catalog_id[test])),
        "linear_probe_accuracy": linear_probe(x, catalog_id, train, test),
        "mlp_accuracy": mlp_probe(x, catalog_id, train, test, seed),
        "chance": 1.0 / len(np.unique(catalog_id)),
    }
    if objects is not None:
        out.update({f"fresh_adversary_{k_}": v for k_, v in fresh_adversary_error(x, objects, train, test, seed).items()})
    return out


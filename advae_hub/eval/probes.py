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

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.neighbors import KNeighborsClassifier
from sklearn.preprocessing import StandardScaler

from ..errors import ConfigError
from ..sim.layout import RELATIONS
from ..utils.amp import autocast, autocast_dtype, check_precision
from ._stacked import StackedMLP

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


def knn_relation_probe(
    feats: np.ndarray,
    relation: np.ndarray,
    axis: np.ndarray,
    seed: int,
    n_train: int = 400,
    max_test: int | None = None,
    k: int = 5,
    catalog_id: np.ndarray | None = None,
    standardize: bool = True,
) -> dict:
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


@dataclass(frozen=True)
class AttackerConfig:
    """The trained identity attackers of ``identity_leakages``.

    MLP classifier of the object's identity (two hidden layers, full-batch Adam):
        mlp_hidden: units per hidden layer.
        mlp_steps: full-batch Adam steps.
    Fresh adversary regenerating the object crop (two hidden layers, minibatch Adam):
        fresh_hidden: units per hidden layer.
        fresh_steps: Adam steps of ``fresh_batch`` pairs.
        fresh_batch: pairs per step.
    precision: matrix products of both: ``auto`` (bf16 where the CPU computes it natively, else fp32), ``bf16``
        (autocast, fp32 weights and loss) or ``fp32``.
    seed: added to each encoder's seed to seed its attackers (initialisation, minibatches); another value
        gives the attackers' own noise floor.
    """

    mlp_hidden: int = 128
    mlp_steps: int = 800
    fresh_hidden: int = 256
    fresh_steps: int = 600
    fresh_batch: int = 256
    precision: str = "auto"
    seed: int = 0

    def __post_init__(self):
        if min(self.mlp_hidden, self.mlp_steps, self.fresh_hidden, self.fresh_steps, self.fresh_batch) < 1:
            raise ConfigError(f"attacker sizes and steps must be >= 1, got {self}")
        check_precision(self.precision)


def _stacked(feats) -> torch.Tensor:
    """Features of E problems as one float32 tensor (E, N, D); a single (N, D) array is a batch of one."""
    x = torch.as_tensor(np.asarray(feats), dtype=torch.float32)
    return x[None] if x.ndim == 2 else x


def _standardized(x: torch.Tensor, train: np.ndarray) -> torch.Tensor:
    """Each problem standardised with the statistics of its fitting rows (population std, as StandardScaler)."""
    tr = x[:, torch.as_tensor(train)]
    return (x - tr.mean(1, keepdim=True)) / tr.std(1, unbiased=False, keepdim=True).clamp_min(1e-6)


def _class_indices(y: np.ndarray) -> tuple[torch.Tensor, int]:
    y = np.asarray(y)
    classes, inv = np.unique(y, return_inverse=True)
    return torch.as_tensor(inv.reshape(y.shape), dtype=torch.long), len(classes)


def _labels_per_problem(y, n_problems: int) -> np.ndarray:
    y = np.asarray(y)
    return np.broadcast_to(y, (n_problems, y.shape[-1])) if y.ndim == 1 else y


def linear_probes(feats, y, train: np.ndarray, test: np.ndarray, C: float = 1.0, max_iter: int = 500) -> np.ndarray:
    """Held-out accuracy of an L2-regularised multinomial logistic regression (scikit-learn's objective with
    ``C``: mean cross-entropy + ||W||^2 / (2 C n); intercepts not penalised) on standardized features, for E
    problems at once: ``feats`` (E, N, D) or (N, D), ``y`` (N,) shared or (E, N). The problems are separate and
    strictly convex, so L-BFGS on their sum reaches each one's own optimum: fitted together or alone, the
    same classifiers."""
    x = _standardized(_stacked(feats), train)
    n_problems, _, d = x.shape
    t, k = _class_indices(_labels_per_problem(y, n_problems))
    tr, te = torch.as_tensor(train), torch.as_tensor(test)
    xt, tt = x[:, tr], t[:, tr]
    w = torch.zeros(n_problems, d, k, requires_grad=True)
    b = torch.zeros(n_problems, 1, k, requires_grad=True)
    opt = torch.optim.LBFGS(
        [w, b],
        lr=1.0,
        max_iter=max_iter,
        tolerance_grad=1e-6,
        tolerance_change=1e-10,
        history_size=20,
        line_search_fn="strong_wolfe",
    )

    def closure():
        opt.zero_grad()
        logits = torch.baddbmm(b, xt, w)
        ce = F.cross_entropy(logits.flatten(0, 1), tt.flatten(), reduction="sum") / len(tr)
        loss = ce + (w * w).sum() / (2 * C * len(tr))
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        return (torch.baddbmm(b, x[:, te], w).argmax(-1) == t[:, te]).float().mean(1).numpy()


def linear_probe(feats: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray) -> float:
    """Held-out accuracy of a logistic regression on standardized features (``linear_probes`` for one)."""
    return float(linear_probes(feats, y, train, test)[0])


def mlp_probes(
    feats,
    y,
    train: np.ndarray,
    test: np.ndarray,
    seeds: list[int],
    hidden: int = 128,
    steps: int = 800,
    lr: float = 1e-3,
    weight_decay: float = 1e-4,
    precision: str = "auto",
) -> np.ndarray:
    """Held-out accuracy of two-hidden-layer MLP classifiers (non-linear post-hoc attackers; 128 units per layer:
    256 scored the same within 0.1 point on average over 25 quick-recipe encoders, on validation scenes as on
    the evaluation set, at 2.5x the cost) trained with Adam
    on standardized features, full batch, for E problems at once (``feats`` (E, N, D), one seed each); each
    equals the same MLP trained alone up to float rounding. ``precision``: matrix products in ``bf16``
    (autocast, fp32 weights and loss; about 6x faster on CPUs with AMX), ``fp32``, or ``auto`` (bf16 where the CPU
    computes it natively)."""
    x = _standardized(_stacked(feats), train)
    n_problems, _, d = x.shape
    if len(seeds) != n_problems:
        raise ValueError(f"mlp_probes needs one seed per problem: {n_problems} problems, {len(seeds)} seeds")
    t, k = _class_indices(_labels_per_problem(y, n_problems))
    net = StackedMLP.seeded([d, hidden, hidden, k], list(seeds))
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay, fused=True)
    tr, te = torch.as_tensor(train), torch.as_tensor(test)
    amp = autocast_dtype(precision, torch.device("cpu"))
    # cast once what autocast would cast at every step (the same rounding, so the same attacker)
    xt, tt = x[:, tr].to(amp or torch.float32), t[:, tr].flatten()
    for _ in range(steps):
        # summed over problems: each problem's gradient is its own mean cross-entropy's
        with autocast("cpu", amp):
            logits = net(xt)
        loss = F.cross_entropy(logits.float().flatten(0, 1), tt, reduction="sum") / len(tr)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        return (net(x[:, te]).argmax(-1) == t[:, te]).float().mean(1).numpy()


def mlp_probe(feats: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray, seed: int, **kw) -> float:
    """Held-out accuracy of one MLP attacker (``mlp_probes`` for one problem)."""
    return float(mlp_probes(feats, y, train, test, [seed], **kw)[0])


def relation_probes(
    feats, relation: np.ndarray, catalog_id: np.ndarray, train: np.ndarray, test: np.ndarray, seeds: list[int]
) -> list[dict]:
    """Linear relation probe (four relations), its control task and the selectivity, for E feature sets at
    once (``feats`` (E, N, D), one control seed each): the 2E logistic regressions are fitted together."""
    x = _stacked(feats)
    controls = [control_labels(catalog_id, relation, len(RELATIONS), s) for s in seeds]
    y = np.stack([np.asarray(relation)] * len(x) + controls)
    acc = linear_probes(torch.cat([x, x]), y, train, test)
    n = len(x)
    return [
        {"accuracy": float(acc[e]), "control_accuracy": float(acc[n + e]), "selectivity": float(acc[e] - acc[n + e])}
        for e in range(n)
    ]


def relation_probe(
    feats: np.ndarray, relation: np.ndarray, catalog_id: np.ndarray, train: np.ndarray, test: np.ndarray, seed: int
) -> dict:
    """Linear relation probe (four relations), its control task and the selectivity."""
    return relation_probes(feats, relation, catalog_id, train, test, [seed])[0]


def variance_explained(feats: np.ndarray, y: np.ndarray) -> float:
    """Share of the embedding's total variance explained by the class means (eta squared, summed over dims)."""
    mu = feats.mean(0)
    total = ((feats - mu) ** 2).sum()
    between = sum((y == c).sum() * ((feats[y == c].mean(0) - mu) ** 2).sum() for c in np.unique(y))
    return float(between / max(total, 1e-12))


def fresh_adversary_errors(
    feats,
    objects: torch.Tensor,
    train: np.ndarray,
    test: np.ndarray,
    seeds: list[int],
    size: int = 16,
    steps: int = 600,
    lr: float = 1e-3,
    hidden: int = 256,
    batch: int = 256,
    precision: str = "auto",
) -> list[dict]:
    """Train a new adversary after the fact on frozen embeddings to regenerate the object crop o_j (an MLP with
    a sigmoid output, on standardized features), and compare its held-out error with a blind baseline that
    always predicts the mean training object image. ``relative_error`` near 1 means the embeddings say nothing
    about the object's appearance. 256 units per layer: on validation scenes 512 scored relative errors 0.011
    lower on average (about its own seed-to-seed spread; rank correlation 0.998 across 25 encoders) at 1.6x the
    cost (README, "Evaluation speed"). E feature sets at once (``feats`` (E, N, D), one seed each: initialisation
    and minibatches), each as if trained alone; ``precision`` as in ``mlp_probes``."""
    x = _standardized(_stacked(feats), train)
    n_problems, _, d = x.shape
    target = F.adaptive_avg_pool2d(objects.float(), size).flatten(1)
    adv = StackedMLP.seeded([d, hidden, hidden, target.shape[1]], list(seeds))
    opt = torch.optim.Adam(adv.parameters(), lr=lr, fused=True)
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    tr, te = torch.as_tensor(train), torch.as_tensor(test)
    rows = torch.arange(n_problems)[:, None]
    amp = autocast_dtype(precision, torch.device("cpu"))
    xa = x.to(amp or torch.float32)  # cast once what autocast would cast at every step (the same rounding)
    for _ in range(steps):
        b = torch.stack([tr[torch.randint(len(tr), (batch,), generator=g)] for g in gens])  # (E, batch)
        with autocast("cpu", amp):
            out = adv(xa[rows, b])
        loss = F.mse_loss(torch.sigmoid(out.float()), target[b], reduction="sum") / (batch * target.shape[1])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        err = ((torch.sigmoid(adv(x[:, te])) - target[te]) ** 2).mean((1, 2))
        blind = float(F.mse_loss(target[tr].mean(0, keepdim=True).expand(len(te), -1), target[te]))
    return [
        {"adversary_mse": float(e), "blind_mse": blind, "relative_error": float(e) / max(blind, 1e-12)} for e in err
    ]


def fresh_adversary_error(
    feats: np.ndarray, objects: torch.Tensor, train: np.ndarray, test: np.ndarray, seed: int, **kw
) -> dict:
    """``fresh_adversary_errors`` for one feature set."""
    return fresh_adversary_errors(feats, objects, train, test, [seed], **kw)[0]


def identity_leakages(
    feats,
    catalog_id: np.ndarray,
    objects: torch.Tensor | None,
    train: np.ndarray,
    test: np.ndarray,
    seeds: list[int],
    k: int = 5,
    attackers: AttackerConfig = AttackerConfig(),
) -> list[dict]:
    """Object identity left in pair embeddings, on held-out pairs of other scenes and standardized features:
    variance explained, k-NN, logistic and MLP attackers, and a fresh adversary regenerating the object crop
    (skipped when ``objects`` is None). Chance is 1 / number of objects. E feature sets at once (``feats``
    (E, N, D), one seed each): the trained attackers of all of them run as one batched computation."""
    x = _standardized(_stacked(feats), train)
    xs = x.numpy()
    linear = linear_probes(x, catalog_id, train, test)
    a = attackers
    mlp = mlp_probes(
        x, catalog_id, train, test, list(seeds), hidden=a.mlp_hidden, steps=a.mlp_steps, precision=a.precision
    )
    fresh = (
        None
        if objects is None
        else fresh_adversary_errors(
            x,
            objects,
            train,
            test,
            list(seeds),
            hidden=a.fresh_hidden,
            steps=a.fresh_steps,
            batch=a.fresh_batch,
            precision=a.precision,
        )
    )
    out = []
    for e in range(len(xs)):
        knn = KNeighborsClassifier(k).fit(xs[e][train], catalog_id[train])
        r = {
            "variance_explained": variance_explained(xs[e][test], catalog_id[test]),
            "knn_accuracy": float(knn.score(xs[e][test], catalog_id[test])),
            "linear_probe_accuracy": float(linear[e]),
            "mlp_accuracy": float(mlp[e]),
            "chance": 1.0 / len(np.unique(catalog_id)),
        }
        if fresh is not None:
            r.update({f"fresh_adversary_{k_}": v for k_, v in fresh[e].items()})
        out.append(r)
    return out


def identity_leakage(
    feats: np.ndarray,
    catalog_id: np.ndarray,
    objects: torch.Tensor | None,
    train: np.ndarray,
    test: np.ndarray,
    seed: int,
    k: int = 5,
    attackers: AttackerConfig = AttackerConfig(),
) -> dict:
    """``identity_leakages`` for one feature set."""
    return identity_leakages(feats, catalog_id, objects, train, test, [seed], k, attackers)[0]

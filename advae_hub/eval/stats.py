"""Statistics of an evaluation whose unit is the encoder seed: means with 95 % bootstrap intervals, paired
differences between variants trained with the same seeds, and the noise floor they are read against.

One convention everywhere: standard deviations use ddof = 1; intervals are percentile bootstraps over
encoder seeds (``scipy.stats.bootstrap``) with a fixed resampling seed, so a report is reproducible. With five
seeds a percentile bootstrap under-covers (its interval is narrower than a 95 % one should be), so every
summary also carries the Student-t interval (``ci95_t``), and a paired difference counts as excluding zero only
when both intervals do.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

N_RESAMPLES = 10_000


def bootstrap_ci(values, confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values`` (one per encoder seed)."""
    a = np.asarray(values, dtype=float)
    if len(a) < 2 or np.allclose(a, a[0]):
        m = float(a.mean()) if len(a) else float("nan")
        return m, m
    res = stats.bootstrap(
        (a,),
        np.mean,
        confidence_level=confidence,
        n_resamples=N_RESAMPLES,
        method="percentile",
        random_state=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def t_interval(values, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean."""
    a = np.asarray(values, dtype=float)
    m = float(a.mean()) if len(a) else float("nan")
    if len(a) < 2:
        return m, m
    h = float(stats.t.ppf(0.5 + confidence / 2, len(a) - 1) * a.std(ddof=1) / np.sqrt(len(a)))
    return m - h, m + h


def summarize(values) -> dict:
    """Mean, std (ddof = 1), 95 % bootstrap and t intervals, and the per-seed values."""
    a = np.asarray(values, dtype=float)
    lo, hi = bootstrap_ci(a)
    tlo, thi = t_interval(a)
    return {
        "mean": float(a.mean()),
        "std": float(a.std(ddof=1)) if len(a) > 1 else 0.0,
        "ci95": [lo, hi],
        "ci95_t": [tlo, thi],
        "values": a.tolist(),
        "n_seeds": len(a),
    }


def paired_difference(a, b) -> dict:
    """``a - b`` seed by seed (same seed = same initialisation and data order), with its 95 % interval."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired runs need the same seeds: {a.shape} vs {b.shape}")
    d = summarize(a - b)
    d["excludes_zero"] = bool(all(ci[0] > 0 or ci[1] < 0 for ci in (d["ci95"], d["ci95_t"])))
    return d


def noise_floor(a, b) -> dict:
    """The floor of a comparison: two runs of one variant that differ only in the sampling-noise seed.

    Their per-seed differences d are what retraining with other noise does to one run. A comparison of two
    variants is a mean over n seeds, whose noise part has standard deviation sd(d) / sqrt(n), so ``floor`` is
    the 95 % two-sided Student-t bound of that mean: a difference of means within it cannot be told apart from
    retraining with other noise. ``per_run`` (the mean absolute difference) is what one retrain moves."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    n = len(d)
    sd = float(d.std(ddof=1)) if n > 1 else float("nan")
    floor = float(stats.t.ppf(0.975, n - 1) * sd / np.sqrt(n)) if n > 1 else float("nan")
    return {"per_run": float(np.abs(d).mean()), "sd": sd, "floor": floor, "values": d.tolist(), "n_seeds": n}


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a rate (``scipy.stats.binomtest``)."""
    if trials == 0:
        return 0.0, 1.0
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def binomial_half_width(p: float, n: int) -> float:
    """Half-width of a normal-approximation 95 % interval of a rate p measured on n trials."""
    return float(1.96 * np.sqrt(max(p * (1 - p), 1e-12) / max(n, 1)))


# ---- closed-loop studies, whose unit is the layout ------------------------------------------------------------
def layout_paired_test(a, b) -> float:
    """One-sided p that policy ``a`` succeeds more often than ``b`` on the same layouts: the exact paired
    permutation (sign-flip) test of the mean per-layout difference. ``a`` and ``b`` are 0/1 outcomes aligned by
    layout, one rollout each (layouts of different seeds are different layouts: every (seed, layout) is a unit).
    Only discordant layouts change sign, so the permutation distribution is Binomial(discordant, 1/2) and the
    test is exact McNemar (``scipy.stats.binomtest``), with no Monte-Carlo floor under small p."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired outcomes need the same layouts: {a.shape} vs {b.shape}")
    if not (np.isin(a, (0, 1)).all() and np.isin(b, (0, 1)).all()):
        raise ValueError("layout outcomes must be 0 (failure) or 1 (success)")
    wins, losses = int(((a == 1) & (b == 0)).sum()), int(((a == 0) & (b == 1)).sum())
    if wins + losses == 0:
        return 1.0
    return float(stats.binomtest(wins, wins + losses, 0.5, alternative="greater").pvalue)


def layout_paired_test_two_sided(a, b) -> float:
    """Two-sided p of the same exact paired test: twice the smaller one-sided ``layout_paired_test``, at most 1
    (for a difference read either way, such as two trainings of one policy)."""
    return min(1.0, 2 * min(layout_paired_test(a, b), layout_paired_test(b, a)))


def cluster_bootstrap_difference(
    a, b, clusters, seed: int = 0, n_resamples: int = N_RESAMPLES, confidence: float = 0.95
) -> tuple[float, float]:
    """Percentile interval of mean(a - b) over paired layouts, resampling seeds (``clusters``: the policy seed
    of each layout) and then layouts within each drawn seed: a seed's layouts share one trained policy, so
    they are not independent of each other."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    clusters = np.asarray(clusters)
    groups = [d[clusters == c] for c in np.unique(clusters)]
    rng = np.random.default_rng(seed)
    means = np.empty(n_resamples)
    for r in range(n_resamples):
        drawn = [groups[i] for i in rng.integers(len(groups), size=len(groups))]
        means[r] = np.mean(np.concatenate([g[rng.integers(len(g), size=len(g))] for g in drawn]))
    lo, hi = np.quantile(means, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(lo), float(hi)


def holm(pvalues) -> list[float]:
    """Holm-Bonferroni adjusted p-values (family-wise error over all the tests given; None entries skipped)."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    order = sorted(idx, key=lambda i: pvalues[i])
    adjusted, running = list(pvalues), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted

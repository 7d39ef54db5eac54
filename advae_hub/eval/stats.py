"""Statistics of an evaluation whose unit is the encoder seed: means with 95 % bootstrap intervals, paired
differences between variants trained with the same seeds, and the noise floor they are read against.

One convention everywhere: standard deviations use ddof = 1; intervals are percentile bootstraps over
encoder seeds (``scipy.stats.bootstrap``) with a fixed resampling seed, so a report is reproducible.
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
    res = stats.bootstrap((a,), np.mean, confidence_level=confidence, n_resamples=N_RESAMPLES, method="percentile",
                          random_state=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def summarize(values) -> dict:
    """Mean, std (ddof = 1), 95 % bootstrap interval and the per-seed values."""
    a = np.asarray(values, dtype=float)
    lo, hi = bootstrap_ci(a)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if len(a) > 1 else 0.0, "ci95": [lo, hi],
            "values": a.tolist(), "n_seeds": len(a)}


def paired_difference(a, b) -> dict:
    """``a - b`` seed by seed (same seed = same initialisation and data order), with its 95 % interval."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired runs need the same seeds: {a.shape} vs {b.shape}")
    d = summarize(a - b)
    d["excludes_zero"] = bool(d["ci95"][0] > 0 or d["ci95"][1] < 0)
    return d


def noise_floor(a, b) -> dict:
    """The floor of a comparison: two runs of one variant that differ only in the sampling-noise seed.
    ``floor`` is the upper 95 % bound of their mean absolute paired difference; a difference whose mean lies
    within it cannot be told apart from retraining with other noise."""
    d = np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    s = summarize(d)
    return {"mean_abs_difference": s["mean"], "floor": s["ci95"][1], "values": s["values"], "n_seeds": s["n_seeds"]}


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a rate (``scipy.stats.binomtest``)."""
    if trials == 0:
        return 0.0, 1.0
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def binomial_half_width(p: float, n: int) -> float:
    """Half-width of a normal-approximation 95 % interval of a rate p measured on n trials."""
    return float(1.96 * np.sqrt(max(p * (1 - p), 1e-12) / max(n, 1)))

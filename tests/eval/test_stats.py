"""Seed-level statistics: bootstrap intervals, paired differences, the noise floor, Wilson intervals, and the
batched frozen heads that make several head seeds per encoder affordable."""

import numpy as np
import pytest

from advae_hub.data.splits import SceneSplit
from advae_hub.eval.selection import FitConfig, fit_frozen_heads
from advae_hub.eval.stats import bootstrap_ci, noise_floor, paired_difference, summarize, wilson_interval


def test_bootstrap_interval_brackets_the_mean_and_shrinks_with_agreement():
    wide = summarize([0.5, 0.7, 0.9, 0.6, 0.8])
    narrow = summarize([0.69, 0.70, 0.71, 0.70, 0.70])
    for s in (wide, narrow):
        assert s["ci95"][0] <= s["mean"] <= s["ci95"][1]
    assert narrow["ci95"][1] - narrow["ci95"][0] < 0.1 * (wide["ci95"][1] - wide["ci95"][0])
    assert wide["std"] == pytest.approx(np.std([0.5, 0.7, 0.9, 0.6, 0.8], ddof=1))
    assert bootstrap_ci([0.3]) == (0.3, 0.3)


def test_pairing_finds_a_consistent_gain_that_unpaired_spread_hides():
    base = np.array([0.55, 0.95, 0.70, 0.85, 0.60])  # seeds swing by 40 points
    better = base + np.array([0.04, 0.05, 0.06, 0.05, 0.05])
    d = paired_difference(better, base)
    assert d["excludes_zero"] and d["ci95"][0] > 0.03 and d["ci95_t"][0] > 0.03
    a, b = summarize(better), summarize(base)
    assert a["ci95"][0] < b["ci95"][1]  # unpaired intervals overlap
    assert not paired_difference(base + np.array([0.05, -0.05, 0.04, -0.04, 0.0]), base)["excludes_zero"]
    with pytest.raises(ValueError, match="same seeds"):
        paired_difference([1, 2], [1, 2, 3])


def test_noise_floor_is_on_the_scale_of_a_mean_over_seeds():
    a, b = [0.7, 0.8, 0.9, 0.75, 0.6], [0.6, 0.85, 0.9, 0.8, 0.65]
    f = noise_floor(a, b)
    d = np.subtract(a, b)
    assert f["per_run"] == pytest.approx(np.abs(d).mean())
    from scipy import stats

    assert f["floor"] == pytest.approx(stats.t.ppf(0.975, 4) * d.std(ddof=1) / np.sqrt(5))
    # more seeds of the same noise shrink the floor of a mean
    assert noise_floor(a * 4, b * 4)["floor"] < f["floor"]


def test_wilson_interval_is_never_degenerate():
    lo, hi = wilson_interval(0, 16)
    assert lo == 0 and 0.15 < hi < 0.25
    lo, hi = wilson_interval(16, 16)
    assert hi == pytest.approx(1.0) and 0.75 < lo < 0.85


def test_batched_heads_learn_each_split_on_its_own():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(400, 4, 6)).astype(np.float32)
    targets = feats[:, :, 0].argmax(1)  # learnable from feature 0
    a = SceneSplit(np.arange(0, 240), np.arange(240, 320), np.arange(320, 400))
    b = SceneSplit(np.arange(0, 120), np.arange(240, 280), np.arange(320, 360))
    shuffled = rng.permutation(400)
    c = SceneSplit(shuffled[:240], shuffled[240:320], shuffled[320:])
    r = fit_frozen_heads(feats, targets, [a, b, c], [1, 2, 3], FitConfig(epochs=25))
    assert (r["test"] > 0.85).all() and r["val"].shape == (3,)
    noise = rng.integers(0, 4, 400)  # targets no feature predicts: the heads stay near chance
    r = fit_frozen_heads(feats, noise, [a], [1], FitConfig(epochs=10))
    assert r["test"][0] < 0.45


def test_layout_paired_test_counts_layouts_not_rollouts():
    from advae_hub.eval.stats import layout_paired_test

    # 10 of 16 layouts: a wins on 6, loses on none. Exact sign-flip p = 2^-6 (only the 6 discordant layouts flip).
    a = np.array([1] * 6 + [1] * 2 + [0] * 8)
    b = np.array([0] * 6 + [1] * 2 + [0] * 8)
    assert layout_paired_test(a, b) == pytest.approx(2.0**-6)
    assert layout_paired_test(b, a) == pytest.approx(1.0)
    assert layout_paired_test(a, a) == 1.0
    # the evidence is the number of discordant layouts: 12 of 64 is strong, 4 of 16 is not (p = 2^-4)
    many = layout_paired_test(np.r_[np.ones(12), np.zeros(52)], np.zeros(64))
    few = layout_paired_test(np.r_[np.ones(4), np.zeros(12)], np.zeros(16))
    assert many < 0.001 < few
    with pytest.raises(ValueError, match="same layouts"):
        layout_paired_test([1, 0], [1])
    # the exact test is the sign-flip permutation test: scipy's Monte-Carlo version agrees
    from scipy.stats import permutation_test

    rng = np.random.default_rng(1)
    x, y = (rng.random(40) < 0.6).astype(int), (rng.random(40) < 0.4).astype(int)
    mc = permutation_test(
        (x, y),
        lambda u, v, axis: np.mean(u - v, axis=axis),
        permutation_type="samples",
        vectorized=True,
        alternative="greater",
        n_resamples=20000,
        random_state=np.random.default_rng(0),
    ).pvalue
    assert layout_paired_test(x, y) == pytest.approx(mc, abs=0.01)


def test_cluster_bootstrap_widens_when_seeds_disagree():
    from advae_hub.eval.stats import cluster_bootstrap_difference

    rng = np.random.default_rng(0)
    b = np.zeros(192)
    same = (rng.random(192) < 0.5).astype(float)  # every seed +50 points
    apart = np.r_[np.ones(64), np.ones(32), np.zeros(32), np.zeros(64)]  # seeds at +100, +50, 0: same mean
    clusters = np.repeat([0, 1, 2], 64)
    lo_s, hi_s = cluster_bootstrap_difference(same, b, clusters, n_resamples=2000)
    lo_a, hi_a = cluster_bootstrap_difference(apart, b, clusters, n_resamples=2000)
    assert lo_s < same.mean() < hi_s and lo_a < apart.mean() < hi_a
    assert hi_a - lo_a > 3 * (hi_s - lo_s)  # the seed-level spread is in the interval


def test_holm_adjusts_in_order_and_keeps_missing_tests_out():
    from advae_hub.eval.stats import holm

    adj = holm([0.01, 0.04, None, 0.03])
    assert adj[2] is None
    assert adj[0] == pytest.approx(0.03) and adj[3] == pytest.approx(0.06) and adj[1] == pytest.approx(0.06)
    assert holm([0.5, 0.9]) == [pytest.approx(1.0), pytest.approx(1.0)]

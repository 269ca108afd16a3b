"""The statistics layer (``experiments/stats.py``) against computations written out here.

Every reported interval goes through these functions. Each test checks a returned number
against an independent computation (a sort and a slice for the IQM, the quantile formula by
hand, a Monte Carlo bootstrap with its own generator and ten times the resamples), never
against the implementation's own steps, so a change in how an interval is computed (its
level, its resampling, which values it keeps) fails here (issue 26, item 5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from etc_envs.experiments.stats import (
    CONFIDENCE,
    N_RESAMPLES,
    bootstrap_ci,
    iqm,
    paired_resamples,
    percentile_interval,
    stratified_iqm_ci,
)


# ------------------------------------------------------------------ oracles
def iqm_oracle(values):
    """The mean of what is left after dropping ⌊n/4⌋ values from each end of the sorted list."""
    x = sorted(float(v) for v in values)
    cut = len(x) // 4
    middle = x[cut:len(x) - cut]
    return sum(middle) / len(middle)


def quantile_oracle(sorted_values, q):
    """The linear-interpolation quantile (NumPy's default, Hyndman–Fan type 7), by hand."""
    pos = q * (len(sorted_values) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (pos - lo) * (sorted_values[hi] - sorted_values[lo])


def mc_interval(samples):
    """The central 95 % of ``samples`` by the quantile oracle."""
    s = sorted(samples)
    return quantile_oracle(s, 0.025), quantile_oracle(s, 0.975)


def bootstrap_oracle(x, resamples=20000, seed=12345):
    """Percentile bootstrap of the mean: resample with replacement, take the central 95 %."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(resamples, len(x)))
    return mc_interval(list(np.asarray(x)[idx].mean(axis=1)))


def stratified_oracle(per_seed, statistic, resamples=20000, seed=54321):
    """Stratified bootstrap: draw the seeds, then each drawn seed's episodes, with replacement."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(resamples):
        drawn = []
        for k in rng.integers(0, len(per_seed), size=len(per_seed)):
            a = per_seed[k]
            drawn.append(a[rng.integers(0, len(a), size=len(a))])
        out.append(statistic(drawn))
    return mc_interval(out)


def close(interval, oracle, width_share=0.1):
    """Both ends within ``width_share`` of the oracle's width (Monte Carlo error at 2000
    resamples is ~1.5 % of the width at the 2.5 % and 97.5 % points of a smooth law)."""
    width = oracle[1] - oracle[0]
    return (abs(interval[0] - oracle[0]) <= width_share * width
            and abs(interval[1] - oracle[1]) <= width_share * width)


# ------------------------------------------------------------------ iqm
@pytest.mark.parametrize("n", list(range(1, 22)) + [40, 101])
def test_iqm_is_the_mean_of_the_middle_half(n):
    x = np.random.default_rng(n).lognormal(size=n)
    assert iqm(x) == pytest.approx(iqm_oracle(x), rel=1e-12, abs=0)
    assert iqm(x) == pytest.approx(sps.trim_mean(x, 0.25), rel=1e-12, abs=0)
    assert iqm(list(x[::-1])) == pytest.approx(iqm_oracle(x), rel=1e-12, abs=0)  # order-free


def test_iqm_drops_the_outliers_and_propagates_nan():
    assert iqm([1.0, 2.0, 3.0, 1e9]) == pytest.approx(2.5)   # 4 values: the middle two
    assert iqm([5.0, -1e9, 6.0, 7.0, 1e9, 6.0, 5.0, 7.0]) == pytest.approx(6.0)
    assert math.isnan(iqm([1.0, math.nan, 2.0]))
    assert math.isnan(iqm([]))


# ------------------------------------------------------------------ percentile_interval
def test_percentile_interval_is_the_central_95_percent_of_the_finite_samples():
    s = np.random.default_rng(0).normal(size=2000)
    lo, hi = percentile_interval(s)
    assert (lo, hi) == pytest.approx(mc_interval(list(s)), rel=0, abs=1e-12)
    # non-finite samples are dropped, not counted as extremes
    with_nan = np.concatenate([s, [math.nan] * 500, [math.inf] * 300, [-math.inf] * 200])
    assert percentile_interval(with_nan) == pytest.approx((lo, hi), rel=0, abs=1e-12)
    assert CONFIDENCE == 0.95


def test_percentile_interval_needs_half_of_the_samples_finite():
    s = np.arange(10.0)
    half = np.concatenate([s, [math.nan] * 10])
    assert percentile_interval(half) == pytest.approx(mc_interval(list(s)))   # exactly half
    assert percentile_interval(np.concatenate([half, [math.nan]])) is None   # fewer
    assert percentile_interval([math.nan, math.inf]) is None
    assert percentile_interval([]) is None
    assert percentile_interval([3.0]) == (3.0, 3.0)


# ------------------------------------------------------------------ bootstrap_ci
@pytest.mark.parametrize("n", [5, 32])
def test_bootstrap_ci_is_the_percentile_bootstrap_of_the_mean(n):
    x = np.random.default_rng(100 + n).lognormal(sigma=0.7, size=n)
    ci = bootstrap_ci(x)
    assert close(ci, bootstrap_oracle(x)), (ci, bootstrap_oracle(x))
    # and the normal approximation for the mean of 32 (a check on the oracle too)
    if n == 32:
        se = x.std(ddof=1) / math.sqrt(n)
        assert ci[0] == pytest.approx(x.mean() - 1.96 * se, abs=0.25 * se)
        assert ci[1] == pytest.approx(x.mean() + 1.96 * se, abs=0.25 * se)


def test_bootstrap_ci_edge_cases_and_seeding():
    assert bootstrap_ci([1.0]) is None
    assert bootstrap_ci([]) is None
    assert bootstrap_ci([1.0, math.nan, 2.0]) is None
    assert bootstrap_ci([1.0, math.inf]) is None
    assert bootstrap_ci([2.5, 2.5, 2.5]) == (2.5, 2.5)
    x = np.random.default_rng(3).normal(size=20)
    assert bootstrap_ci(x) == bootstrap_ci(x, seed=0)
    assert bootstrap_ci(x, seed=1) != bootstrap_ci(x, seed=0)
    assert bootstrap_ci(x.reshape(4, 5)) == bootstrap_ci(x)   # any shape: the values


# ------------------------------------------------------------------ paired_resamples
def test_paired_resamples_draw_every_episode_uniformly():
    idx = paired_resamples(5, seed=7)
    assert idx.shape == (N_RESAMPLES, 5) and np.issubdtype(idx.dtype, np.integer)
    counts = np.bincount(idx.ravel(), minlength=5)
    assert counts.size == 5   # nothing outside 0..4
    expected = idx.size / 5
    assert np.all(np.abs(counts - expected) < 5 * math.sqrt(expected))   # 0 and 4 drawn too
    assert np.array_equal(idx, paired_resamples(5, seed=7))
    assert not np.array_equal(idx, paired_resamples(5, seed=8))
    assert paired_resamples(3, n_resamples=11).shape == (11, 3)
    assert not paired_resamples(1).any()
    with pytest.raises(ValueError, match="at least one episode"):
        paired_resamples(0)


# ------------------------------------------------------------------ stratified_iqm_ci
def _seed_arrays():
    rng = np.random.default_rng(11)
    return [rng.normal(loc=m, scale=0.5, size=16) for m in (1.0, 1.3, 0.8, 1.6, 1.1, 0.9)]


def test_stratified_iqm_ci_point_and_interval():
    per_seed = _seed_arrays()
    point, ci = stratified_iqm_ci(per_seed)
    assert point == pytest.approx(iqm_oracle([a.mean() for a in per_seed]), rel=1e-12)
    oracle = stratified_oracle(per_seed, lambda xs: iqm_oracle([x.mean() for x in xs]),
                               resamples=6000)
    assert close(ci, oracle), (ci, oracle)


def test_stratified_iqm_ci_resamples_the_episodes_within_each_seed():
    # six seeds with the same episodes: drawing seeds alone changes nothing, so the whole
    # width comes from the episodes drawn within each seed
    same = [np.linspace(0.0, 2.0, 9)] * 6
    point, (lo, hi) = stratified_iqm_ci(same)
    assert point == pytest.approx(1.0)
    oracle = stratified_oracle(same, lambda xs: iqm_oracle([x.mean() for x in xs]),
                               resamples=6000)
    assert hi - lo > 0.1 and close((lo, hi), oracle), ((lo, hi), oracle)


def test_stratified_iqm_ci_with_a_statistic_and_its_edge_cases():
    per_seed = _seed_arrays()

    def best(xs):
        return max(float(np.median(x)) for x in xs)

    point, ci = stratified_iqm_ci(per_seed, best, seed=3)
    assert point == pytest.approx(best(per_seed))
    assert close(ci, stratified_oracle(per_seed, best, resamples=6000))
    assert stratified_iqm_ci(per_seed, best, seed=3) == (point, ci)
    one_point, one_ci = stratified_iqm_ci([np.array([1.0, 2.0, 4.0])])
    assert one_point == pytest.approx(7 / 3) and one_ci is None
    with pytest.raises(ValueError, match="at least one training seed"):
        stratified_iqm_ci([])
    assert stratified_iqm_ci([np.ones(4)] * 3) == (1.0, (1.0, 1.0))


def test_iqm_of_values_with_a_nan_is_nan_even_where_it_would_be_trimmed():
    # NumPy sorts NaN last: trimming would drop it and report the middle of the rest
    assert math.isnan(iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, math.nan]))


def test_stratified_iqm_ci_draws_every_seed_and_gives_two_seeds_an_interval():
    # seed 0 is the outlier: an interval that never draws it would top out at 1
    outlier = [np.full(8, 10.0), np.full(8, 1.0), np.full(8, 1.0)]
    point, (lo, hi) = stratified_iqm_ci(outlier)
    assert point == pytest.approx(4.0)   # three seeds: nothing trimmed, their mean
    oracle = stratified_oracle(outlier, lambda xs: iqm_oracle([x.mean() for x in xs]),
                               resamples=6000)
    assert (lo, hi) == pytest.approx(oracle, abs=1e-9)   # a discrete law: the same atoms
    assert hi == pytest.approx(10.0)
    two = [np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])]
    point, ci = stratified_iqm_ci(two)
    assert point == pytest.approx(3.5) and ci is not None and ci[0] < 3.5 < ci[1]


def test_the_default_seeds_are_zero():
    # a report is reproducible from its data: every interval's default seed is 0
    per_seed = _seed_arrays()
    assert stratified_iqm_ci(per_seed) == stratified_iqm_ci(per_seed, seed=0)
    x = per_seed[0]
    assert bootstrap_ci(x) == bootstrap_ci(x, seed=0)
    assert np.array_equal(paired_resamples(4), paired_resamples(4, seed=0))


def test_bootstrap_ci_is_the_percentile_bootstrap_written_out():
    # scipy's percentile bootstrap with an integer seed: a RandomState draws all the
    # resamples at once, and the interval is the 2.5 / 97.5 % linear percentiles of their
    # means; a constant sample is its own interval; a missing value (None) is no interval
    from etc_envs.experiments.stats import bootstrap_ci

    rng = np.random.default_rng(1)
    for seed, n_resamples, size in ((0, 500, 9), (3, 2000, 5), (7, 1000, 2)):
        x = rng.lognormal(size=size)
        idx = np.random.RandomState(seed).randint(0, size, (n_resamples, size))
        lo, hi = np.percentile(x[idx].mean(axis=1), [2.5, 97.5])
        got = bootstrap_ci(list(x), seed=seed, n_resamples=n_resamples)
        assert got == pytest.approx((lo, hi), rel=1e-12)
    assert bootstrap_ci([2.5, 2.5, 2.5]) == (2.5, 2.5)
    assert bootstrap_ci([1.0]) is None and bootstrap_ci([1.0, float("nan")]) is None
    assert bootstrap_ci([1.0, None, 2.0]) is None   # a null read back from JSON

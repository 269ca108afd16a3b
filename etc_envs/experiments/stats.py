"""Statistics of benchmark results: bootstrap intervals, paired resampling, IQM over seeds.

Pure functions on numpy arrays. Every interval is a 95 % percentile bootstrap with a fixed
seed, so a report is reproducible from its data:

* :func:`bootstrap_ci` — the interval of a mean over episodes (``scipy.stats.bootstrap``).
* :func:`paired_resamples` — episode indices of paired bootstrap resamples: every policy
  evaluated on the same episodes is resampled with the *same* indices, so a statistic that
  compares policies (a ratio of rates read off two fronts, say) keeps the pairing.
* :func:`iqm` and :func:`stratified_iqm_ci` — the interquartile mean across training seeds
  and its stratified bootstrap interval (resample seeds, and episodes within each seed), as
  rliable computes them (Agarwal et al., "Deep RL at the edge of the statistical precipice",
  NeurIPS 2021).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats as _stats

from etc_envs.checks import UsageError

__all__ = ["bootstrap_ci", "paired_resamples", "percentile_interval", "iqm",
           "stratified_iqm_ci", "N_RESAMPLES", "CONFIDENCE"]

#: Bootstrap resamples of every interval.
N_RESAMPLES = 2000
#: Confidence level of every interval.
CONFIDENCE = 0.95


def bootstrap_ci(values: Sequence[float] | np.ndarray, *, seed: int = 0,
                 n_resamples: int = N_RESAMPLES) -> tuple[float, float] | None:
    """95 % percentile-bootstrap interval of the mean of ``values`` (one per episode).

    Returns ``None`` for fewer than two values or any non-finite value (a diverged episode
    has no meaningful mean), and ``(v, v)`` when every value is ``v``.
    """
    x = np.asarray(values, dtype=float).ravel()
    if x.size < 2 or not np.isfinite(x).all():
        return None
    if np.all(x == x[0]):
        return (float(x[0]), float(x[0]))
    res = _stats.bootstrap((x,), np.mean, n_resamples=n_resamples, method="percentile",
                           confidence_level=CONFIDENCE, random_state=seed, vectorized=True)
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def paired_resamples(n: int, *, seed: int = 0, n_resamples: int = N_RESAMPLES) -> np.ndarray:
    """Indices ``(n_resamples, n)`` of paired bootstrap resamples of ``n`` episodes."""
    if n < 1:
        raise UsageError(f"need at least one episode, got {n}")
    return np.random.default_rng(seed).integers(0, n, size=(n_resamples, n))


def percentile_interval(samples: np.ndarray) -> tuple[float, float] | None:
    """The central 95 % of finite bootstrap ``samples``; ``None`` if fewer than half are.

    A statistic that is undefined on some resamples (a rate beyond a front, say) gives NaN
    there; when that happens on more than half of them no interval is reported.
    """
    s = np.asarray(samples, dtype=float).ravel()
    ok = s[np.isfinite(s)]
    if ok.size == 0 or ok.size < 0.5 * s.size:
        return None
    alpha = (1 - CONFIDENCE) / 2
    lo, hi = np.quantile(ok, [alpha, 1 - alpha])
    return (float(lo), float(hi))


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``).

    The same numbers as scipy's, computed as scipy computes them (``np.partition`` at the
    cut points, then the mean of the middle), without scipy's per-call wrapper: a stratified
    bootstrap calls this tens of thousands of times (0.5 ms each through scipy). NaN in,
    NaN out (scipy's ``nan_policy="propagate"``).
    """
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0 or np.isnan(x).any():
        return float("nan")
    low = int(0.25 * x.size)
    middle = np.partition(x, (low, x.size - low - 1))[low:x.size - low]
    return float(np.mean(middle))


def stratified_iqm_ci(per_seed: Sequence[np.ndarray],
                      statistic: Callable[[list[np.ndarray]], float] | None = None, *,
                      seed: int = 0, n_resamples: int = N_RESAMPLES
                      ) -> tuple[float, tuple[float, float] | None]:
    """IQM across training seeds and its stratified bootstrap interval.

    Args:
        per_seed: one array of per-episode values per training seed.
        statistic: maps the per-seed arrays to one number; default: the IQM over seeds of
            each seed's mean.
        seed: seed of the resampling.
        n_resamples: bootstrap resamples.

    Returns:
        ``(point estimate, 95 % interval or None)``. Each resample draws the seeds with
        replacement and, within each drawn seed, its episodes with replacement.
    """
    arrays = [np.asarray(a, dtype=float).ravel() for a in per_seed]
    if not arrays:
        raise UsageError("need at least one training seed")
    stat = statistic or (lambda xs: iqm([x.mean() for x in xs]))
    point = float(stat(arrays))
    if len(arrays) < 2:
        return point, None
    rng = np.random.default_rng(seed)
    out = np.empty(n_resamples)
    for r in range(n_resamples):
        picks = rng.integers(0, len(arrays), size=len(arrays))
        drawn = [arrays[k][rng.integers(0, arrays[k].size, size=arrays[k].size)]
                 for k in picks]
        out[r] = stat(drawn)
    return point, percentile_interval(out)

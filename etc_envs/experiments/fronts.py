"""Pareto fronts of (event rate, error) points, both minimised.

Which points are non-dominated (:func:`pareto_mask`), and the rate a front needs for a given
error (:func:`interpolate_rate`).

The tuner (:mod:`etc_envs.experiments.tuning`), the report's numbers
(:mod:`etc_envs.experiments.pareto`) and the plots read fronts through these two functions;
they depend on numpy alone, so every layer of the experiments can import them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pareto_mask", "interpolate_rate"]


def pareto_mask(rate: np.ndarray, disagreement: np.ndarray) -> np.ndarray:
    """Non-dominated points when both the event rate and the disagreement are to be minimised.

    Point ``i`` is dominated when some point is no worse in both and better in one (a NaN
    compares false: it neither dominates nor is dominated). Compared in blocks of rows, all
    pairs at once: a report's bootstrap builds fronts hundreds of thousands of times.
    """
    rate, dis = np.asarray(rate, float).ravel(), np.asarray(disagreement, float).ravel()
    keep = np.ones(rate.shape, dtype=bool)
    block = max(1, 2**20 // max(rate.size, 1))   # rows per block: ~1M pairs at a time
    for lo in range(0, rate.size, block):
        r, d = rate[lo:lo + block, None], dis[lo:lo + block, None]
        dominated = (rate <= r) & (dis <= d) & ((rate < r) | (dis < d))
        keep[lo:lo + block] = ~dominated.any(axis=1)
    return keep


def interpolate_rate(rate: np.ndarray, disagreement: np.ndarray, target: float) -> float:
    """Event rate a family needs to reach ``target`` disagreement, read off its Pareto front.

    Interpolates linearly in log-log coordinates between the front's points; returns NaN when
    ``target`` lies outside the front's disagreement range.
    """
    mask = pareto_mask(rate, disagreement) & (np.asarray(rate) > 0)
    r, d = np.asarray(rate, float)[mask], np.asarray(disagreement, float)[mask]
    if r.size == 0:
        return float("nan")
    order = np.argsort(d)
    ld, lr = np.log(d[order]), np.log(r[order])
    lt = np.log(target)
    if lt < ld[0] - 1e-12 or lt > ld[-1] + 1e-12:
        return float("nan")
    return float(np.exp(np.interp(lt, ld, lr)))

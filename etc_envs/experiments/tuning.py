"""Tuned analytic baselines: every trigger family swept on training seeds, judged held out.

The benchmark compares triggers on ``comm_error`` (the deviation from the
ideal-communication twin, :mod:`etc_envs.experiments.metrics`) against the broadcast rate.
A family is *tuned* when, for every error level, its best parameters are chosen on
**tuning seeds** and then evaluated on **held-out seeds** (paired: every policy sees the same
held-out episodes):

1. :func:`family_grid` lists a family's parameter grid for a scenario;
2. every grid point runs on ``tune_episodes`` episodes from ``tune_seed``
   (:func:`etc_envs.experiments.metrics.evaluate_many`, one batch per family);
3. the points on the family's tuning front (non-dominated in rate and ``comm_error``, no
   diverged episode) and the family's best point for each price λ (minimum of
   ``J_λ = comm_error/ℓ + λ·rate`` on the tuning seeds) are evaluated on
   ``eval_episodes`` episodes from ``eval_seed``.

:func:`tune_families` returns those held-out points with their per-episode figures, which
:mod:`etc_envs.experiments.pareto` turns into fronts, intervals and comparisons. Families
(and the spec each grid point is): ``etc`` (``c0, c1, rate``), ``periodic`` (period),
``mixed`` (σ, c0), ``dynamic`` (σ, β, θ, leader threshold), ``predictive`` (Δ, first-order
hold), ``relative`` (σ, leader threshold), ``random`` (skip probability); ``always`` is
every family's limit.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from baselines.spec import parse_policy
from etc_envs.experiments.metrics import evaluate_many, pareto_mask
from etc_envs.experiments.stats import bootstrap_ci
from etc_envs.scenarios import Scenario

__all__ = ["FAMILIES", "TUNED_FAMILIES", "family_grid", "tune_families", "point_row",
           "evaluate_specs", "TUNE_SEED", "EVAL_SEED", "DEFAULT_PRICES"]

#: Every swept family, in report order.
FAMILIES: tuple[str, ...] = ("etc", "periodic", "mixed", "dynamic", "predictive", "relative",
                             "random")
#: The analytic families a learned trigger is held to (the best of these per error level).
TUNED_FAMILIES: tuple[str, ...] = ("etc", "periodic", "mixed", "dynamic", "predictive")
#: Seeds of the tuning episodes (disjoint from training seeds and from EVAL_SEED's).
TUNE_SEED = 2_000_000
#: Seeds of the held-out evaluation episodes.
EVAL_SEED = 1_000_000
#: Prices λ at which every family's J_λ-optimal point is tuned by default.
DEFAULT_PRICES: tuple[float, ...] = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


def _g(value: float) -> str:
    return f"{value:.6g}"


def family_grid(scenario: Scenario, family: str, quick: bool = False) -> list[str]:
    """The policy specs a family is tuned over on ``scenario``.

    Absolute parameters are scaled by the scenario's threshold ``a = c0 + c1`` (0.02 m on
    the simulation scenarios); periods are whole numbers of checks ``dt``.

    Raises:
        ValueError: unknown family.
    """
    c0, c1, rate = scenario.c0, scenario.c1, scenario.threshold.rate
    a = c0 + c1
    if family == "etc":
        scales = [0.5, 2, 8] if quick else [0.125, 0.25, 0.5, 1, 2, 4, 8, 16]
        mixes = [0, 1] if quick else [0, 1, 4]
        rates = [1.0] if quick else [0.5, 1.0, 2.0]
        specs = []
        for s in scales:
            for k in mixes:
                for r in ([1.0] if k == 0 else rates):
                    specs.append(f"etc:c0={_g(s * c0)},c1={_g(k * s * c1)},rate={_g(r * rate)}")
        return specs
    if family == "periodic":
        steps = [2, 4, 16] if quick else [2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64]
        return [f"periodic:{_g(k * scenario.dt)}" for k in steps]
    if family == "mixed":
        sigmas = [0, 0.03] if quick else [0, 0.01, 0.03, 0.1, 0.3]
        levels = [0.25, 1, 4] if quick else [0.0625, 0.125, 0.25, 0.5, 1, 2, 4, 8]
        return [f"mixed:{_g(s)},{_g(k * a)}" for s in sigmas for k in levels]
    if family == "dynamic":
        sigmas = [1e-3] if quick else [1e-5, 1e-4, 1e-3, 1e-2]
        betas = [1.0] if quick else [1.0, 10.0]
        thetas = [1.0, 10.0]
        leaders = [1.0] if quick else [0.5, 2, 8]
        return [f"dynamic:{_g(s)},{_g(b)},{_g(t)},leader={_g(k * a)}"
                for s in sigmas for b in betas for t in thetas for k in leaders]
    if family == "predictive":
        levels = [0.25, 1, 4] if quick else [2.0**k for k in range(-6, 5)]
        return [f"predictive:{_g(k * a)}" for k in levels]
    if family == "relative":
        sigmas = [0.01, 0.1] if quick else [0.001, 0.003, 0.01, 0.03, 0.1, 0.2]
        leaders = [1.0] if quick else [0.5, 2, 8]
        return [f"relative:{_g(s)},leader={_g(k * a)}" for s in sigmas for k in leaders]
    if family == "random":
        return [f"random:{_g(p)}" for p in ([0.5, 0.9] if quick else
                                             [0.5, 0.8, 0.9, 0.95, 0.98])]
    if family == "always":
        return ["always"]
    raise ValueError(f"unknown family {family!r}; choose from {', '.join(FAMILIES)}")


def evaluate_specs(scenario: Scenario, specs: Sequence[str], *, episodes: int, seed: int,
                   progress: bool = False) -> list[dict[str, np.ndarray]]:
    """Per-episode figures of policy specs on the same episodes (paired, batched)."""
    return evaluate_many(scenario, [parse_policy(s) for s in specs], episodes=episodes,
                         seed=seed, progress=progress)


def _mean(stats: dict[str, np.ndarray], key: str) -> float:
    return float(np.mean(stats[key]))


def j_value(stats: dict[str, np.ndarray], price: float, length_scale: float) -> float:
    """``J_λ = comm_error/ℓ + λ·events_per_agent_per_s`` (the ``fidelity`` reward's cost)."""
    return _mean(stats, "comm_error") / length_scale + price * _mean(
        stats, "events_per_agent_per_s")


def point_row(scenario: Scenario, family: str, spec: str, stats: dict[str, np.ndarray], *,
              seed: int, label: str | None = None, **extra: Any) -> dict[str, Any]:
    """One held-out point: means, 95 % intervals and per-episode values (JSON-ready)."""
    keys = ("events_per_agent_per_s", "comm_error", "mean_disagreement",
            "excess_disagreement", "ideal_disagreement")
    diverged = int(np.sum(stats["diverged"]))
    row: dict[str, Any] = {"scenario": scenario.name, "family": family, "spec": spec,
                           "label": label or spec, "episodes": int(len(stats["diverged"])),
                           "seed": int(seed), "diverged_episodes": diverged,
                           "forced_events": int(np.sum(stats["forced_events"]))}
    row.update({key: _mean(stats, key) for key in keys})
    row["ci95"] = {key: None if diverged else bootstrap_ci(stats[key])
                   for key in ("events_per_agent_per_s", "comm_error", "mean_disagreement")}
    row["per_episode"] = {key: [float(v) for v in stats[key]]
                          for key in ("events_per_agent_per_s", "comm_error",
                                      "mean_disagreement")}
    row.update(extra)
    return row


def tune_families(scenario: Scenario, families: Iterable[str] = FAMILIES, *,
                  tune_episodes: int = 8, eval_episodes: int = 32, tune_seed: int = TUNE_SEED,
                  eval_seed: int = EVAL_SEED, prices: Sequence[float] = DEFAULT_PRICES,
                  quick: bool = False, progress: bool = False) -> list[dict[str, Any]]:
    """Tune every family on training seeds and evaluate its chosen points held out.

    Args:
        scenario: the scenario.
        families: families to tune (``always`` is always added: every family's limit).
        tune_episodes: episodes per grid point on the tuning seeds.
        eval_episodes: held-out episodes per chosen point (paired).
        tune_seed: seed of the tuning episodes.
        eval_seed: seed of the held-out episodes.
        prices: λ values whose J_λ-optimal point of each family is also kept.
        quick: short grids (smoke tests).
        progress: progress bars.

    Returns:
        Held-out point rows (:func:`point_row`), each with ``tuned_for`` (the λ values it is
        J-optimal for on the tuning seeds), ``on_tuning_front``, ``tune_rate`` and
        ``tune_error``. Points with a diverged tuning episode are never chosen; the count of
        grid points dropped that way is in ``grid_diverged`` of the family's rows.
    """
    families = [f for f in dict.fromkeys(families) if f != "always"]
    ell = scenario.length_scale
    rows: list[dict[str, Any]] = []
    always = evaluate_specs(scenario, ["always"], episodes=eval_episodes, seed=eval_seed)[0]
    rows.append(point_row(scenario, "always", "always", always, seed=eval_seed,
                          tuned_for=[float(p) for p in prices], on_tuning_front=True,
                          tune_rate=1.0 / scenario.dt, tune_error=0.0, grid_size=1,
                          grid_diverged=0))
    iterator: Iterable[str] = families
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(families, desc=f"tuning on {scenario.name}", unit="family",
                        leave=False)
    for family in iterator:
        grid = family_grid(scenario, family, quick)
        tuned = evaluate_specs(scenario, grid, episodes=tune_episodes, seed=tune_seed)
        ok = [k for k, st in enumerate(tuned) if not st["diverged"].any()
              and math.isfinite(_mean(st, "comm_error"))]
        if not ok:
            continue
        rate = np.array([_mean(tuned[k], "events_per_agent_per_s") for k in ok])
        err = np.array([_mean(tuned[k], "comm_error") for k in ok])
        front = {ok[i] for i in np.flatnonzero(pareto_mask(rate, err))}
        best_for: dict[int, list[float]] = {}
        for price in prices:
            # the family's limit, always (rate 1/dt, error 0), competes too
            js = [j_value(tuned[k], price, ell) for k in ok]
            k = ok[int(np.argmin(js))]
            j_always = price / scenario.dt
            if min(js) <= j_always:
                best_for.setdefault(k, []).append(float(price))
        chosen = sorted(front | set(best_for))
        held = evaluate_specs(scenario, [grid[k] for k in chosen], episodes=eval_episodes,
                              seed=eval_seed)
        for k, stats in zip(chosen, held, strict=True):
            rows.append(point_row(
                scenario, family, grid[k], stats, seed=eval_seed,
                tuned_for=best_for.get(k, []), on_tuning_front=k in front,
                tune_rate=_mean(tuned[k], "events_per_agent_per_s"),
                tune_error=_mean(tuned[k], "comm_error"), grid_size=len(grid),
                grid_diverged=len(grid) - len(ok)))
    return rows

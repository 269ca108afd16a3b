"""Rough CPU-time estimates, printed before long work and checked against ``--max-cpu-hours``.

The figures are this machine's measured rates (2 idle cores, numpy path, analytic rules), so
they are estimates of order, not promises: a learned policy, a loaded machine or another CPU
changes them. What they are for is to say *before* an hour-long command starts that it is
one, and to refuse it when the user set a budget it does not fit.

Rates (measured 2026-12-22 with ``evaluate`` of ``etc`` and ``predictive`` on paper-sim-all,
noisy-team and large-dag, 16–512 episodes; the limit's from ``python train.py``'s benchmark):

- one batched step costs about :data:`STEP_S` plus :data:`AGENT_STEP_S` per agent and episode
  of the batch, and every episode :data:`EPISODE_SETUP_S` to set up (its generators);
- one simulated step of a lookahead's rollouts costs about :data:`ROLLOUT_STEP_S`;
- tuning a scenario with no fitting table costs what ``python -m etc_envs tune`` recorded in
  the shipped table of that name (``written.cpu_s``, at 8 tuning episodes), scaled by
  episodes, steps and agents.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from etc_envs.checks import UsageError
from etc_envs.experiments.limit import LIMIT_MAX_AGENTS, limit_kinds
from etc_envs.experiments.tuned import TunerSettings, find_table, shipped_table
from etc_envs.experiments.tuning import FAMILIES
from etc_envs.scenarios import Scenario, make_scenario

__all__ = ["STEP_S", "AGENT_STEP_S", "EPISODE_SETUP_S", "ROLLOUT_STEP_S", "evaluate_cpu_s",
           "tuning_cpu_s", "limit_cpu_s", "benchmark_cpu_s", "check_budget", "describe"]

#: CPU seconds of one batched simulator step, before its agents (numpy's per-call overhead).
STEP_S = 4e-4
#: CPU seconds per agent and episode of one batched step.
AGENT_STEP_S = 1.2e-7
#: CPU seconds to set up one episode (its random generators), before any step.
EPISODE_SETUP_S = 5e-4
#: CPU seconds per simulated step of a lookahead's rollouts (the limit's batches).
ROLLOUT_STEP_S = 1.5e-4
#: The shipped table used to scale the tuning cost of a scenario with none of its own.
_REFERENCE = "paper-sim-all"
#: Held-out points per family (``tune_families``' ``held_out_points``).
_HELD_OUT_POINTS = 16


def evaluate_cpu_s(scenario: Scenario, episodes: int) -> float:
    """CPU seconds to evaluate an analytic rule on ``episodes`` episodes of ``scenario``."""
    steps, agents = scenario.params.num_steps, scenario.topology.n + 1
    return steps * (STEP_S + AGENT_STEP_S * episodes * agents) + EPISODE_SETUP_S * episodes


def _recorded(name: str) -> tuple[float, int] | None:
    """(``written.cpu_s``, its tuning episodes) of the shipped table named ``name``."""
    table = shipped_table(name)
    try:
        return float(table.written["cpu_s"]), table.settings.tune_episodes
    except (AttributeError, KeyError, TypeError, ValueError):   # no table, or no record
        return None


def tuning_cpu_s(scenario: Scenario, tune_episodes: int, *, quick: bool = False) -> float:
    """CPU seconds to tune every family on ``scenario`` now (no table fits).

    Scaled from the shipped table of the scenario's name (else paper-sim-all's) by tuning
    episodes, steps and agents; a quick search is about a quarter of a full one.
    """
    own = _recorded(scenario.name)
    name = scenario.name if own is not None else _REFERENCE
    cpu, episodes = own or _recorded(_REFERENCE) or (165.0, 8)
    ref = make_scenario(name)
    scale = (tune_episodes / episodes) * (scenario.params.num_steps / ref.params.num_steps)
    if own is None:
        scale *= (scenario.topology.n + 1) / (ref.topology.n + 1)
    return cpu * scale * (0.25 if quick else 1.0)


def limit_cpu_s(scenario: Scenario, *, points: int, episodes: int, horizon: float,
                lookahead: float, futures: int) -> float:
    """CPU seconds of ``points`` lookahead points with ``futures`` sampled futures each.

    A point simulates ``(n+2)·H/dt`` rollout steps per step and sampled future (one for the
    clairvoyant limit, ``futures = 0``; :meth:`etc_envs.baselines.lookahead.Lookahead.cost`)
    over its episodes' steps; the rate is the limit's on its default 4 episodes.
    """
    dt = scenario.dt
    steps = math.ceil(min(horizon, scenario.horizon) / dt)
    window = max(1, round(lookahead / dt))
    per_point = (scenario.topology.n + 2) * window * max(1, futures) * steps
    return points * per_point * ROLLOUT_STEP_S * max(1.0, episodes / 4)


def benchmark_cpu_s(scenarios: Sequence[Scenario], families: Sequence[str], *,
                    settings: TunerSettings, eval_episodes: int,
                    tables: Sequence[Any] | None, limit: bool | None, limit_prices: int,
                    limit_episodes: int, limit_horizon: float, limit_lookahead: float,
                    limit_futures: int) -> dict[str, float]:
    """The benchmark's estimated CPU seconds: ``tuning``, ``limit``, ``held_out``, ``total``.

    Tuning counts the families no table in ``tables`` fits (``None``: every one), each its
    share of :func:`tuning_cpu_s`; the limit runs where ``limit`` is on, or (``None``) on
    teams of at most :data:`etc_envs.experiments.limit.LIMIT_MAX_AGENTS` agents, with a causal
    point beside each clairvoyant one where the scenario draws after its reset (and an
    ``acks`` one on bursty links: :func:`etc_envs.experiments.limit.limit_kinds`).
    """
    fams = [f for f in dict.fromkeys(families) if f != "always"]
    tuning = limit_s = held = 0.0
    for sc in scenarios:
        table = None if tables is None else find_table(sc.fingerprint, settings, tables)[0]
        untuned = [f for f in fams if table is None or f not in table.families]
        share = len(untuned) / max(1, len([f for f in FAMILIES if f != "always"]))
        tuning += share * tuning_cpu_s(sc, settings.tune_episodes, quick=settings.quick)
        held += len(fams) * evaluate_cpu_s(sc, _HELD_OUT_POINTS * eval_episodes)
        runs = limit if limit is not None else sc.topology.n + 1 <= LIMIT_MAX_AGENTS
        if runs:   # the clairvoyant points, the causal ones where draws follow the reset
            kinds = [k for kind, k, _ in limit_kinds(sc, limit_futures)
                     if kind != "causal" or sc.params.random_after_reset]
            limit_s += sum(limit_cpu_s(sc, points=limit_prices, episodes=limit_episodes,
                                       horizon=limit_horizon, lookahead=limit_lookahead,
                                       futures=k) for k in kinds)
    return {"tuning": tuning, "limit": limit_s, "held_out": held,
            "total": tuning + limit_s + held}


def describe(seconds: float) -> str:
    """``seconds`` as a rounded figure: ``40 s``, ``12 CPU-min``, ``3.5 CPU-hours``."""
    if seconds < 90:
        return f"{seconds:.0f} CPU-s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} CPU-min"
    return f"{seconds / 3600:.1f} CPU-hours"


def check_budget(seconds: float, max_cpu_hours: float | None, what: str) -> None:
    """Refuse work estimated beyond ``max_cpu_hours`` (``None``: no budget).

    Raises:
        ValueError: the estimate exceeds the budget (one line with both figures).
    """
    if max_cpu_hours is not None and seconds > max_cpu_hours * 3600:
        raise UsageError(f"{what} would take about {describe(seconds)} by this machine's "
                         f"measured rates, beyond --max-cpu-hours {max_cpu_hours:g}; raise it "
                         "or cut the work (fewer episodes or scenarios, a shorter horizon)")

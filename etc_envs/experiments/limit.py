"""The limits beside the best tuned rule: how much room centralised triggers find.

For each price λ, :func:`limit_rows` takes the best tuned family's J_λ-best point (chosen on
the tuning seeds, as every tuned point is) as the base of ``lookahead:H,price=λ:BASE``
(:class:`etc_envs.baselines.lookahead.Lookahead`) and runs it on the first ``episodes`` held-out
episodes, cut to ``horizon`` seconds (the limit costs ``(n+2)·H/dt`` simulated steps per
step, so it runs on fewer and shorter episodes than the families). On exactly those
episodes it re-evaluates every tuned family's held-out points (cheap, stacked), and
reads the limit's events ratio to the best of those fronts at the limit's comm_error, with
a 95 % paired bootstrap interval (:func:`etc_envs.experiments.pareto.compare_policy`).

Two limits: the *clairvoyant* one rolls out on the episode's own future (its disturbances,
noise and losses: room no causal trigger can reach), the *causal* one on ``futures``
sampled futures (``lookahead:H,price=λ,futures=K:BASE``). Where the scenario draws nothing
after its reset (:attr:`~etc_envs.sim.params.SimParams.random_after_reset` is False) the
sampled futures are the episode's own and the two decide alike
(``tests/baselines/test_triggers.py::test_causal_limit_is_the_clairvoyant_one_without_randomness``),
so the causal rows are the clairvoyant ones, marked ``same_as_clairvoyant``, not a second run.
On bursty links a third limit runs beside them, ``acks``
(``lookahead:H,price=λ,futures=K,links=acks:BASE``): causal, and starting each future from
the links' state as the senders' acknowledgements tell it instead of the true one (no sender
sees whether a link is in a bad spell now). The results are references, never competitors:
the report draws them as "limit (clairvoyant)", "limit (causal)" and "limit (acks)" and
never counts one as ``best``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from etc_envs.baselines.lookahead import Lookahead
from etc_envs.baselines.spec import parse_policy
from etc_envs.experiments.pareto import compare_policy
from etc_envs.experiments.tuning import BEST_FAMILIES, EVAL_SEED, evaluate_specs, point_row
from etc_envs.scenarios import Scenario
from etc_envs.sim.channel import binds

__all__ = ["limit_rows", "LIMIT_PRICES", "LIMIT_EPISODES", "LIMIT_HORIZON", "LIMIT_LOOKAHEAD",
           "LIMIT_MAX_AGENTS", "LIMIT_FUTURES", "limit_kinds", "quick_limit"]

#: Prices λ at which the limit runs by default.
LIMIT_PRICES: tuple[float, ...] = (1e-4, 1e-3)
#: Held-out episodes the limit runs on (the first ones: the held-out sets are nested).
LIMIT_EPISODES = 4
#: Their length (s).
LIMIT_HORIZON = 5.0
#: The lookahead ``H`` (s).
LIMIT_LOOKAHEAD = 0.1
#: Teams larger than this (leader included) are skipped by default: the cost grows as n².
LIMIT_MAX_AGENTS = 21
#: Sampled futures of the causal limit (each costs one clairvoyant limit).
LIMIT_FUTURES = 4


def quick_limit(episodes: int, horizon: float, lookahead: float, futures: int
                ) -> tuple[int, float, float, int]:
    """The limit's ``(episodes, horizon, lookahead, futures)`` cut for a quick run.

    Smoke tests: at most 2 episodes of 1 s, ``H`` at most 0.05 s and 1 sampled future.
    """
    return min(episodes, 2), min(horizon, 1.0), min(lookahead, 0.05), min(futures, 1)


def limit_kinds(scenario: Scenario, futures: int) -> list[tuple[str, int, str]]:
    """The limits run on ``scenario``: ``(kind, futures, links)`` each.

    The clairvoyant one always; with ``futures`` ≥ 1 the causal one; and on bursty links
    without a binding shared channel the ``acks`` one (causal, its links' present known
    from acknowledgements: :class:`~etc_envs.baselines.lookahead.Lookahead`'s ``links``).
    """
    kinds = [("clairvoyant", 0, "true")]
    if futures:
        kinds.append(("causal", int(futures), "true"))
        cfg = scenario.params.links
        if cfg.bursty and not binds(cfg.capacity, scenario.topology.n + 1):
            kinds.append(("acks", int(futures), "acks"))
    return kinds


def _base_for(rows: Sequence[dict[str, Any]], price: float, length_scale: float
              ) -> dict[str, Any] | None:
    """The tuned families' J_λ-best point for ``price``, judged on the tuning seeds."""
    tuned = [r for r in rows if r["family"] in BEST_FAMILIES and not r.get("diverged_episodes")
             and any(math.isclose(price, q) for q in r.get("tuned_for") or [])]
    if not tuned:
        return None
    return min(tuned, key=lambda r: r["tune_error"] / length_scale + price * r["tune_rate"])


def limit_rows(scenario: Scenario, family_rows: Sequence[dict[str, Any]], *,
               prices: Sequence[float] = LIMIT_PRICES, episodes: int = LIMIT_EPISODES,
               horizon: float = LIMIT_HORIZON, lookahead: float = LIMIT_LOOKAHEAD,
               futures: int = LIMIT_FUTURES, seed: int = EVAL_SEED, progress: bool = False
               ) -> dict[str, Any]:
    """Run the limit on ``scenario`` and compare it with the best tuned family, paired.

    Args:
        scenario: the scenario (its horizon is cut to ``horizon``).
        family_rows: the scenario's tuned rows (:func:`etc_envs.experiments.tuning.
            tune_families`), whose specs are re-evaluated on the limit's episodes.
        prices: λ of each limit point (its base is the best family's point tuned for λ).
        episodes: the first held-out episodes it runs on.
        horizon: their length (s).
        lookahead: ``H`` (s).
        futures: ``K``, the causal limit's sampled futures (0: the clairvoyant limit only).
        seed: the held-out seed.
        progress: print a line per point.

    Returns:
        ``{"scenario", "episodes", "horizon", "lookahead", "futures", "reference", "points",
        "seconds"}``: ``reference`` holds the families' rows on the limit's episodes
        (``family`` as tuned), ``points`` one row per limit and λ (``family="limit"``,
        ``limit``: ``"clairvoyant"``, ``"causal"`` or ``"acks"`` (:func:`limit_kinds`),
        ``futures``, ``same_as_clairvoyant``)
        with ``base`` (the base spec and family), ``cpu_seconds``, ``events_ratio`` to the best
        reference front at its comm_error with ``events_ratio_ci`` and ``events_where``, its
        ``error_ratio`` to that front at its rate with ``error_ratio_ci`` and ``error_where``,
        and
        the same for the base rule itself (``base_events_ratio``: 1 when the base is on the
        best front, more when another family's point dominates it on these episodes).
    """
    t0 = time.time()
    short = scenario.with_horizon(min(float(horizon), scenario.horizon))
    ell = scenario.length_scale
    # every tuned family's held-out points (its front and its λ-best points, the bases
    # among them): the report's fronts are made of the same rows
    front = [r for r in family_rows if r["family"] in BEST_FAMILIES
             and not r.get("diverged_episodes")]
    specs = list(dict.fromkeys(r["spec"] for r in front))
    family_of = {r["spec"]: r["family"] for r in front}
    stats = evaluate_specs(short, specs, episodes=episodes, seed=seed)
    reference = [point_row(short, family_of[s], s, st, seed=seed)
                 for s, st in zip(specs, stats, strict=True)]
    by_spec = {r["spec"]: r for r in reference}
    bases = [(price, base) for price in prices
             if (base := _base_for(family_rows, price, ell)) is not None]
    points: list[dict[str, Any]] = []
    for kind, k, links in limit_kinds(short, futures):
        if kind == "causal" and not short.params.random_after_reset:
            # nothing is drawn after the reset: the sampled futures are the episode's own
            points += [dict(p, limit=kind, futures=k, same_as_clairvoyant=True,
                            label=p["label"].replace("(clairvoyant)", "(causal)"),
                            spec=Lookahead(lookahead, parse_policy(p["base"]["spec"]),
                                           price=p["price"], futures=k).spec)
                       for p in points if p["limit"] == "clairvoyant"]
            continue
        runs = [(price, base, Lookahead(lookahead, parse_policy(base["spec"]), price=price,
                                        futures=k, links=links)) for price, base in bases]
        # every λ's lookahead in one batch where their bases stack (one family): a small
        # batch's step costs its overhead, so two points cost little more than one
        c0 = time.process_time()
        stats = evaluate_specs(short, [policy.spec for _, _, policy in runs],
                               episodes=episodes, seed=seed) if runs else []
        cpu = (time.process_time() - c0) / max(1, len(runs))
        for (price, base, policy), st in zip(runs, stats, strict=True):
            row = point_row(short, "limit", policy.spec, st, seed=seed,
                            label=f"limit ({kind}) λ={price:g}", price=float(price),
                            base={"spec": base["spec"], "family": base["family"]},
                            cpu_seconds=round(cpu, 1), limit=kind, futures=k,
                            same_as_clairvoyant=False)
            best = next((c for c in compare_policy(row, reference) if c["family"] == "best"),
                        None)
            if best is not None:   # both directions: where the best front is flat (a floor)
                # its events ratio is ill-conditioned or beyond the sweep, its error ratio not
                row.update({k: best[k] for k in ("events_ratio", "events_ratio_ci",
                                                 "events_where", "error_ratio",
                                                 "error_ratio_ci", "error_where")})
            base_best = next((c for c in compare_policy(by_spec[base["spec"]], reference)
                              if c["family"] == "best"), None)
            if base_best is not None:
                row["base_events_ratio"] = base_best["events_ratio"]
            points.append(row)
            if progress:
                ratio = row.get("events_ratio")
                said = (f"{ratio:.3g}" if ratio is not None and math.isfinite(ratio)
                        else row.get("events_where") or "n/a")   # e.g. beyond the sweep
                print(f"  {kind} limit on {scenario.name} at λ={price:g}: "
                      f"{row['events_per_agent_per_s']:.3g} events/agent/s, comm_error "
                      f"{row['comm_error']:.3g}, events ratio to best {said} "
                      f"({cpu:.0f} s CPU)", flush=True)
    return {"scenario": scenario.name, "episodes": int(episodes), "horizon": short.horizon,
            "lookahead": float(lookahead), "futures": int(futures), "reference": reference,
            "points": points,
            "seconds": round(time.time() - t0, 1)}

"""The benchmark: tuned analytic families and any policies, compared on comm_error, reported.

``python -m etc_envs benchmark --out DIR [--scenario NAME ...] [--policy LABEL=SPEC ...]``
runs :func:`run_benchmark`: for every scenario it tunes every trigger family
(:func:`etc_envs.experiments.tuning.tune_families`), evaluates the given policies on the
same held-out episodes (with :func:`etc_envs.experiments.metrics.evaluate`, so bound
violations and forced broadcasts are counted as well), and writes the report of
:func:`etc_envs.experiments.report.write_report` (``report.md``, ``pareto.csv``,
``pareto.png``, ``pareto_payload.png``, ``limit.png``, ``comparison.json``) plus
``points.json`` (every row with its per-episode values, enough to recompute any interval)
and ``limit.json`` (the limit's points and the families re-evaluated on its episodes).
``train.py`` and ``sweep.py`` call the same function with their learned policies.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from etc_envs.checks import write_json
from etc_envs.experiments.benchmark_tasks import (
    evaluate_policy_row,
    limit_for,
    policy_points,
    run_on_ray,
)
from etc_envs.experiments.cost import benchmark_cpu_s, check_budget, describe
from etc_envs.experiments.limit import (
    LIMIT_EPISODES,
    LIMIT_FUTURES,
    LIMIT_HORIZON,
    LIMIT_LOOKAHEAD,
    LIMIT_PRICES,
    quick_limit,
)
from etc_envs.experiments.report import write_report
from etc_envs.experiments.tuned import TunerSettings
from etc_envs.experiments.tuning import (
    DEFAULT_PRICES,
    EVAL_SEED,
    FAMILIES,
    SHIPPED_TABLES,
    TUNE_SEED,
    tune_families,
)
from etc_envs.scenarios import Scenario

__all__ = ["run_benchmark", "evaluate_policy_row"]

#: Estimates above this many CPU seconds are printed even without ``progress``.
ESTIMATE_NOTICE_S = 60.0


def run_benchmark(scenarios: Sequence[Scenario], out_dir: str | Path, *,
                  policies: Mapping[str, Any] | None = None,
                  prices: Mapping[str, float] | None = None,
                  families: Sequence[str] = FAMILIES, tune_episodes: int = 8,
                  eval_episodes: int = 32, tune_seed: int = TUNE_SEED,
                  eval_seed: int = EVAL_SEED, quick: bool = False,
                  safety_threshold: float | None = None, title: str = "etc-envs benchmark",
                  notes: Sequence[str] = (), extra_points: Sequence[dict[str, Any]] = (),
                  policy_fields: Mapping[str, Mapping[str, Any]] | None = None,
                  limit: bool | None = None, limit_prices: Sequence[float] = LIMIT_PRICES,
                  limit_episodes: int = LIMIT_EPISODES, limit_horizon: float = LIMIT_HORIZON,
                  limit_lookahead: float = LIMIT_LOOKAHEAD,
                  limit_futures: int = LIMIT_FUTURES, progress: bool = False,
                  ray: bool = False,
                  tables: Sequence[str | os.PathLike[str]] | None = SHIPPED_TABLES,
                  max_cpu_hours: float | None = None
                  ) -> tuple[list[dict[str, Any]], Path]:
    """Tune the families, evaluate the policies held out, write the report.

    With ``ray=True`` the same work runs as Ray tasks
    (:func:`etc_envs.experiments.benchmark_tasks.run_on_ray`): one per scenario × family
    (a family's adaptive search is one task), one per scenario's limit and one per scenario's
    policies (one batch, as here), each with the serial run's seeds, gathered in the serial
    order, so ``pareto.csv`` is the serial run's byte for byte; only the times in
    ``report.md`` differ (a scenario's are the sums of its tasks'). Ray is the ``ray``
    extra; a running instance (``ray.init``) is used, else a private local one is started and
    stopped.

    Args:
        scenarios: scenarios to benchmark on.
        out_dir: output folder.
        policies: ``{label: policy}`` (an object or a SPEC string) to compare.
        prices: λ per policy label (its J_λ table); policies without one get the
            default prices' tables.
        families: trigger families to tune.
        tune_episodes: episodes per grid point on the tuning seeds.
        eval_episodes: held-out episodes (paired across every point).
        tune_seed: seed of the tuning episodes.
        eval_seed: seed of the held-out episodes.
        quick: short grids, two refinement rounds, and a small limit (2 episodes of at
            most 1 s, H at most 0.05 s, at most 1 sampled future).
        safety_threshold: the cap applied to the policies (not to the families).
        title: report title.
        notes: lines under the title.
        extra_points: policy rows evaluated elsewhere (:func:`evaluate_policy_row` with the
            same held-out episodes), added to their scenario's comparison.
        policy_fields: extra fields of each policy label's rows (``lambda`` and
            ``train_seed`` put a policy in the report's table over training seeds).
        limit: run the limit (:mod:`etc_envs.experiments.limit`) on every scenario
            (``None``: on teams of at most ``LIMIT_MAX_AGENTS`` agents; the report says
            where it was skipped and why).
        limit_prices: λ of the limit's points.
        limit_episodes: held-out episodes the limit runs on (the first ones).
        limit_horizon: their length (s).
        limit_lookahead: the limit's lookahead ``H`` (s).
        limit_futures: the causal limit's sampled futures ``K`` (0: the clairvoyant limit
            only).
        progress: a progress bar per scenario (with ``ray``: a line per finished task and
            scenario).
        ray: run on Ray (default: here, in order).
        tables: folders of tuned tables (:mod:`etc_envs.experiments.tuned`) whose searches
            are reused where they fit the scenario and the tuner's settings (default: the
            package's own); ``None``: every family is tuned now. The report says, per
            family, "shipped" or "tuned now".
        max_cpu_hours: refuse, before any work, a benchmark whose estimated CPU time
            (:func:`etc_envs.experiments.cost.benchmark_cpu_s`, printed on stderr when over a
            minute or with ``progress``) exceeds this (``None``: no budget).

    Returns:
        ``(points, path of report.md)``.

    Raises:
        ValueError: the estimate exceeds ``max_cpu_hours``.
    """
    policies = dict(policies or {})
    prices = dict(prices or {})
    fields = dict(policy_fields or {})
    # the families are also tuned for every policy's own λ (its J_λ table)
    tune_prices = tuple(sorted({*DEFAULT_PRICES, *prices.values(),
                                *(p["price"] for p in extra_points if p.get("price"))}))
    if quick:   # smoke tests: a small limit
        limit_episodes, limit_horizon, limit_lookahead, limit_futures = quick_limit(
            limit_episodes, limit_horizon, limit_lookahead, limit_futures)
    tune_kw = {"tune_episodes": tune_episodes, "eval_episodes": eval_episodes,
               "tune_seed": tune_seed, "eval_seed": eval_seed, "prices": tune_prices,
               "quick": quick, "tables": None if tables is None else tuple(tables)}
    limit_kw = {"run": limit, "prices": limit_prices, "episodes": limit_episodes,
                "horizon": limit_horizon, "lookahead": limit_lookahead,
                "futures": limit_futures, "seed": eval_seed}
    policy_kw = {"episodes": eval_episodes, "seed": eval_seed,
                 "safety_threshold": safety_threshold}
    cost = benchmark_cpu_s(
        scenarios, families, settings=TunerSettings(tune_episodes, tune_seed, tune_prices, quick),
        eval_episodes=eval_episodes, tables=tables, limit=limit,
        limit_prices=len(limit_prices), limit_episodes=limit_episodes,
        limit_horizon=limit_horizon, limit_lookahead=limit_lookahead,
        limit_futures=limit_futures)
    if progress or cost["total"] > ESTIMATE_NOTICE_S:
        print(f"benchmark: about {describe(cost['total'])} by this machine's measured rates "
              f"(tuning {describe(cost['tuning'])}, limit {describe(cost['limit'])}, held out "
              f"{describe(cost['held_out'])}; an estimate, etc_envs.experiments.cost)",
              file=sys.stderr, flush=True)
    check_budget(cost["total"], max_cpu_hours, "the benchmark")
    points: list[dict[str, Any]] = []
    limits: dict[str, dict[str, Any]] = {}
    timing: dict[str, dict[str, float]] = {}
    start = time.time()
    ran_on: list[str] = []
    if ray:   # the same work as Ray tasks, gathered in the order of the loop below
        results, limits, timing, where = run_on_ray(
            scenarios, families=families, policies=policies, prices=prices, fields=fields,
            tune=tune_kw, limit=limit_kw, policy=policy_kw, progress=progress)
        for scenario, (tuned, rows) in zip(scenarios, results, strict=True):
            points += [*tuned, *rows, *(p for p in extra_points
                                       if p["scenario"] == scenario.name)]
        ran_on.append(where)
    fams = [f for f in dict.fromkeys(families) if f != "always"]
    for scenario in () if ray else scenarios:
        t0, c0 = time.time(), time.process_time()
        bar = tqdm(total=len(fams) + 1 + bool(policies), desc=scenario.name, unit="step",
                   disable=not progress, leave=True)
        bar.set_postfix_str("tuned rules")
        tuned = tune_families(scenario, fams, **tune_kw, progress=progress,
                              on_family=lambda _, bar=bar: bar.update(1))
        points += tuned
        timing[scenario.name] = {"tuning_wall_s": round(time.time() - t0, 1),
                                 "tuning_cpu_s": round(time.process_time() - c0, 1)}
        bar.set_postfix_str("limit")
        limits[scenario.name] = limit_for(scenario, tuned, **limit_kw, progress=progress)
        bar.update(1)
        if policies:
            bar.set_postfix_str(f"{len(policies)} policies")
            points += policy_points(scenario, policies, tuned, prices=prices, fields=fields,
                                    **policy_kw)
            bar.update(1)
        bar.close()
        points += [p for p in extra_points if p["scenario"] == scenario.name]
        if progress:
            print(f"benchmark: {scenario.name} done in {time.time() - t0:.0f} s", flush=True)
        timing[scenario.name]["total_wall_s"] = round(time.time() - t0, 1)
        timing[scenario.name]["total_cpu_s"] = round(time.process_time() - c0, 1)
    lines = [f"Tuning: {tune_episodes} episodes per evaluated point (seed {tune_seed}); held "
             f"out: {eval_episodes} episodes (seed {eval_seed}); "
             f"{'quick' if quick else 'full'} search; {time.time() - start:.0f} s in all.",
             _sources(points), *ran_on, *notes]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = write_report(points, out, {s.name: s for s in scenarios}, title=title,
                          notes=lines, prices=tune_prices, limits=limits, timing=timing)
    # nonfinite="keep": a diverged episode's per-episode NaN stays a number for a reader
    write_json(out / "points.json", points, indent=0, nonfinite="keep")
    write_json(out / "limit.json", limits, indent=0, nonfinite="keep")
    return points, report


def _sources(points: Sequence[dict[str, Any]]) -> str:
    """One line: per scenario, which families' searches were shipped and which tuned now."""
    by: dict[str, dict[str, list[str]]] = {}
    for p in points:
        search = p.get("search")
        if search and p["family"] not in ("always", "learned", "limit"):
            fams = by.setdefault(p["scenario"], {}).setdefault(
                search.get("source", "tuned now"), [])
            if p["family"] not in fams:
                fams.append(p["family"])
    parts = [f"{name}: " + "; ".join(f"{source} {', '.join(fams)}"
                                     for source, fams in sources.items())
             for name, sources in by.items()]
    return ("Tuned rules (shipped: the package's tuned tables, "
            "`python -m etc_envs tune`; tuned now: searched in this run): "
            + (" | ".join(parts) if parts else "none") + ".")

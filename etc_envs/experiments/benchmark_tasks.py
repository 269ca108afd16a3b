"""The benchmark's units of work, run in order here or spread over Ray tasks (``--ray``).

:func:`etc_envs.experiments.benchmark.run_benchmark` is made of three kinds of work per
scenario, and :func:`run_on_ray` runs each piece of each kind as one Ray task:

* **a family's tuning** (one task per scenario × family): ``tune_families(scenario,
  [family])``, the family's whole search and the held-out evaluation of the points it chose.
  The search is adaptive (each refinement round's points come from the front of the rounds
  before, :func:`etc_envs.experiments.tuning.search_family`) and a round's points run as
  one stacked batch (:func:`etc_envs.experiments.metrics.evaluate_many`, whose results
  depend on the batch at the 1e-12 level), so a family's search is never split: splitting
  it would change the figures. What is independent, the scenarios × families, runs in
  parallel. Each task also evaluates ``always`` (every family's limit, ``eval_episodes``
  held-out episodes, a small fraction of a search); the first family's copy is kept;
* **the limit** (one task per scenario): :func:`limit_for`, on the scenario's tuned rows,
  so it starts when the scenario's families are tuned;
* **the policies** (one task per scenario): :func:`policy_points`, on the same tuned rows (a
  learned threshold policy's base rule may come from them), all of them as one batch as
  the serial run evaluates them.

**Same results as the serial run.** Every task calls the serial run's own functions with
the serial run's arguments, its seeds among them (``tune_seed`` and ``eval_seed`` for every
family, ``eval_seed`` for the limit and the policies): no seed depends on a task's place or
on which worker runs it. :func:`tuned_rows` puts a scenario's family rows back in the order
``tune_families(scenario, families)`` returns them, and the results are gathered in the
serial order (scenarios as given; per scenario the tuned rows, the policies, the extra
points), so ``pareto.csv`` is byte for byte the serial run's
(``tests/experiments/test_benchmark_ray.py``).
Only times differ: in ``report.md`` a scenario's times are the sums of its tasks' times.

Ray is imported inside :func:`run_on_ray` only (the optional ``ray`` extra). It uses the Ray
instance this process runs (``ray.init``, or :func:`etc_envs.experiments.cluster.start_ray`
as ``benchmark --ray [--address ADDR]`` does), else starts a private local one; workers
must import ``etc_envs`` (README, "The benchmark on a Ray cluster").
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from etc_envs.baselines.spec import parse_policy
from etc_envs.experiments.cluster import start_ray
from etc_envs.experiments.limit import LIMIT_MAX_AGENTS, limit_rows
from etc_envs.experiments.metrics import evaluate, evaluate_each
from etc_envs.experiments.pareto import policy_row
from etc_envs.experiments.tuning import EVAL_SEED, best_tuned, tune_families
from etc_envs.scenarios import Scenario

__all__ = ["evaluate_policy_row", "limit_for", "policy_points", "tuned_rows", "run_on_ray"]


def evaluate_policy_row(scenario: Scenario, policy: Any, *, label: str, episodes: int,
                        seed: int = EVAL_SEED, safety_threshold: float | None = None,
                        price: float | None = None, family: str = "learned",
                        progress: bool = False) -> dict[str, Any]:
    """Evaluate one policy (an object or a SPEC) on the held-out episodes: its benchmark row.

    The row carries the :func:`etc_envs.experiments.metrics.evaluate` figures the comparison needs
    (per-episode rate, ``comm_error``, ``‖δ‖``) plus ``bound_violations``,
    ``threshold_respected`` and ``forced_events`` (the safety cap's broadcasts).
    """
    if isinstance(policy, str):
        policy = parse_policy(policy)
    res = evaluate(scenario, policy, episodes=episodes, seed=seed, price=price or 0.0,
                   safety_threshold=safety_threshold, progress=progress)
    return _row(scenario, res, label=label, seed=seed, family=family, price=price,
                safety_threshold=safety_threshold)


def _row(scenario: Scenario, res: dict[str, Any], *, label: str, seed: int, family: str,
         price: float | None, safety_threshold: float | None) -> dict[str, Any]:
    """A policy's benchmark row from its :func:`~etc_envs.experiments.metrics.evaluate` JSON."""
    per = {key: np.asarray(values, dtype=float) for key, values in res["per_episode"].items()}
    stats = {**per, "diverged": per["diverged"].astype(bool),
             "forced_events": per["forced_events"].astype(np.int64)}
    return policy_row(scenario, stats, label=label, spec=str(res["policy"]), seed=seed,
                      family=family, price=price,
                      bound_violations=res["bound_violations"],
                      threshold_respected=res["threshold_respected"],
                      safety_threshold=safety_threshold)


def tuned_rows(parts: Sequence[Sequence[dict[str, Any]]]) -> list[dict[str, Any]]:
    """A scenario's tuned rows from its families tuned one at a time, in the serial order.

    ``parts[k]`` is ``tune_families(scenario, [families[k]])`` (``always`` first, then the
    family's rows); the result is ``tune_families(scenario, families)``: one ``always``
    row, then each family's rows in the order of ``families``.
    """
    if not parts:
        return []
    return [*parts[0][:1], *(row for part in parts for row in part[1:])]


def limit_for(scenario: Scenario, tuned: Sequence[dict[str, Any]], *, run: bool | None,
              prices: Sequence[float], episodes: int, horizon: float, lookahead: float,
              futures: int, seed: int, progress: bool = False) -> dict[str, Any]:
    """The limit on ``scenario`` (:func:`~etc_envs.experiments.limit.limit_rows`), or why not.

    ``run``: ``True`` always, ``False`` never, ``None`` on teams of at most
    ``LIMIT_MAX_AGENTS`` agents; a skipped limit is ``{"scenario", "skipped": reason}``.
    """
    agents = scenario.topology.n + 1
    if run or (run is None and agents <= LIMIT_MAX_AGENTS):
        return limit_rows(scenario, tuned, prices=prices, episodes=episodes, horizon=horizon,
                          lookahead=lookahead, futures=futures, seed=seed,
                          progress=progress)
    if run is False:
        return {"scenario": scenario.name, "skipped": "not run: not asked for (limit=False: "
                "a smoke run, or train.py --no-limit)"}
    return {"scenario": scenario.name, "skipped": (
        f"not run: {agents} agents (the limit costs (n+2)·H/dt steps per step; "
        f"it runs on teams of at most {LIMIT_MAX_AGENTS} unless asked)")}


def policy_points(scenario: Scenario, policies: Mapping[str, Any],
                  tuned: Sequence[dict[str, Any]], *, prices: Mapping[str, float | None],
                  fields: Mapping[str, Mapping[str, Any]], episodes: int, seed: int,
                  safety_threshold: float | None) -> list[dict[str, Any]]:
    """Every policy's benchmark row on ``scenario`` (each with its label's extra ``fields``).

    The policies run on the same held-out episodes, the stackable ones (learned policies of
    one hold, analytic families) as one batch
    (:func:`etc_envs.experiments.metrics.evaluate_each`). A learned threshold policy without
    a base rule for ``scenario`` in its zip gets the scenario's tuned rule of its base family
    at its λ (:func:`_base_fallback`).
    """
    labels, bound = list(policies), []
    for label in labels:
        policy = policies[label]
        if isinstance(policy, str):
            policy = parse_policy(policy)
        if getattr(policy, "continuous", False):   # a learned threshold policy's base rule
            policy = policy.for_scenario(
                scenario, fallback=None if scenario.name in policy.bases
                else _base_fallback(policy, tuned, prices.get(label), scenario))
        bound.append(policy)
    results = evaluate_each(scenario, bound, episodes=episodes, seed=seed,
                            prices=[prices.get(label) or 0.0 for label in labels],
                            safety_threshold=safety_threshold)
    return [{**_row(scenario, res, label=label, seed=seed, family="learned",
                    price=prices.get(label), safety_threshold=safety_threshold),
             **fields.get(label, {})} for label, res in zip(labels, results, strict=True)]


def _base_fallback(policy: Any, tuned: Sequence[dict[str, Any]], price: float | None,
                   scenario: Scenario) -> str | None:
    """The base rule a threshold policy gets where its zip holds none for ``scenario``.

    The benchmark's own tuning of the policy's base family at its λ: the point with the least
    ``J_λ`` on the tuning seeds (:func:`~etc_envs.experiments.tuning.best_tuned`), so a
    policy evaluated on a scenario it never saw scales that scenario's tuned rule.
    """
    price = policy.price if price is None else price
    family = getattr(policy, "base_family", None)
    if price is None or family is None or not any(r["family"] == family for r in tuned):
        return None   # for_scenario then says the policy has no base rule here
    return str(best_tuned(tuned, [family], float(price), scenario.length_scale)["spec"])


# ------------------------------------------------------------------ Ray tasks
def _timed(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float, float]:
    """``(fn(*args, **kwargs), wall seconds, CPU seconds)``."""
    t0, c0 = time.time(), time.process_time()
    out = fn(*args, **kwargs)
    return out, time.time() - t0, time.process_time() - c0


def _tune_task(scenario: Scenario, family: str | None, kwargs: dict[str, Any]
               ) -> tuple[Any, float, float]:
    """One family tuned on one scenario (``None``: ``always`` only, no family given)."""
    return _timed(tune_families, scenario, [] if family is None else [family], **kwargs)


def _limit_task(scenario: Scenario, kwargs: dict[str, Any], *parts: tuple[Any, float, float]
                ) -> tuple[Any, float, float]:
    """The limit on one scenario, from its tuning tasks' results."""
    return _timed(limit_for, scenario, tuned_rows([p[0] for p in parts]), **kwargs)


def _policy_task(scenario: Scenario, policies: Mapping[str, Any], kwargs: dict[str, Any],
                 *parts: tuple[Any, float, float]) -> tuple[Any, float, float]:
    """Every policy on one scenario (one batch, as the serial run), from its tuning tasks."""
    return _timed(policy_points, scenario, policies, tuned_rows([p[0] for p in parts]),
                  **kwargs)


def run_on_ray(scenarios: Sequence[Scenario], *, families: Sequence[str],
               policies: Mapping[str, Any], prices: Mapping[str, float],
               fields: Mapping[str, Mapping[str, Any]], tune: Mapping[str, Any],
               limit: Mapping[str, Any], policy: Mapping[str, Any], progress: bool = False
               ) -> tuple[list[tuple[list[dict[str, Any]], list[dict[str, Any]]]],
                          dict[str, dict[str, Any]], dict[str, dict[str, float]], str]:
    """Run the benchmark's work as Ray tasks (Ray started here if it is not yet).

    Args:
        scenarios: the scenarios.
        families: the families to tune (duplicates and ``always`` dropped, as
            :func:`~etc_envs.experiments.tuning.tune_families` does).
        policies: ``{label: policy}`` (objects or SPEC strings; shipped to the workers, so
            they must pickle).
        prices: λ per policy label.
        fields: extra fields per policy label.
        tune: keyword arguments of ``tune_families`` (the serial run's).
        limit: keyword arguments of :func:`limit_for` (the serial run's).
        policy: keyword arguments of :func:`policy_points` but ``prices`` and ``fields``.
        progress: a line per finished task and per finished scenario.

    Returns:
        ``(per scenario (tuned rows, policy rows), limits, timing, note)``, in the serial
        order; ``timing`` per scenario: ``tuning_wall_s``, ``tuning_cpu_s`` (sums over its
        tuning tasks) and ``total_wall_s`` (over all its tasks); ``note``: a line for the
        report (how many tasks ran on how many CPUs).
    """
    import ray

    owns = not ray.is_initialized()
    if owns:
        start_ray()
    try:
        return _submit_and_gather(ray, scenarios, families=families, policies=policies,
                                  prices=prices, fields=fields, tune=tune, limit=limit,
                                  policy=policy, progress=progress)
    finally:
        if owns:
            ray.shutdown()


def _submit_and_gather(ray: Any, scenarios: Sequence[Scenario], *, families: Sequence[str],
                       policies: Mapping[str, Any], prices: Mapping[str, float],
                       fields: Mapping[str, Mapping[str, Any]], tune: Mapping[str, Any],
                       limit: Mapping[str, Any], policy: Mapping[str, Any], progress: bool
                       ) -> tuple[list[tuple[list[dict[str, Any]], list[dict[str, Any]]]],
                                  dict[str, dict[str, Any]], dict[str, dict[str, float]], str]:
    """:func:`run_on_ray` with Ray running: submit every task, then gather in order."""
    remote = ray.remote(num_cpus=1, max_retries=0)
    tune_r, limit_r, policy_r = (remote(f) for f in (_tune_task, _limit_task, _policy_task))
    names = [f for f in dict.fromkeys(families) if f != "always"]
    tune_kw, limit_kw = {**tune, "progress": False}, {**limit, "progress": False}
    policy_ref = ray.put(dict(policies))
    plan: list[dict[str, Any]] = []   # per scenario: its task references, by kind
    what: dict[Any, tuple[int, str]] = {}   # reference -> (scenario index, task name)
    for i, scenario in enumerate(scenarios):
        sc = ray.put(scenario)
        tunes = [tune_r.remote(sc, f, tune_kw) for f in (names or [None])]
        lim = limit_r.remote(sc, limit_kw, *tunes)
        # a scenario's policies are one task: the serial run evaluates them as one batch
        pols = [policy_r.remote(sc, policy_ref, {**policy, "prices": dict(prices),
                                                 "fields": dict(fields)}, *tunes)
                ] if policies else []
        plan.append({"tune": tunes, "limit": lim, "policies": pols})
        what.update({ref: (i, f"{scenario.name}/{f or 'always'}")
                     for ref, f in zip(tunes, names or [None], strict=True)})
        what[lim] = (i, f"{scenario.name}/limit")
        what.update({ref: (i, f"{scenario.name}/policies") for ref in pols})
    total, start = len(what), time.time()
    pending, left = list(what), [len(p["tune"]) + 1 + len(p["policies"]) for p in plan]
    try:
        while pending:   # wait for them as they finish (progress), then gather in order
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i, name = what[ref]
                left[i] -= 1
                if progress:
                    _, wall, _ = ray.get(ref)
                    print(f"  {name}: done in {wall:.0f} s ({total - len(pending)}/{total} "
                          "tasks)", flush=True)
                    if not left[i]:
                        print(f"benchmark: {scenarios[i].name} done in "
                              f"{time.time() - start:.0f} s", flush=True)
        results, limits, timing = [], {}, {}
        for scenario, refs in zip(scenarios, plan, strict=True):
            tunes = ray.get(refs["tune"])
            lim, lim_wall, _ = ray.get(refs["limit"])
            pols = ray.get(refs["policies"])
            results.append((tuned_rows([t[0] for t in tunes]),
                            [row for p in pols for row in p[0]]))
            limits[scenario.name] = lim
            tuning_wall = sum(t[1] for t in tunes)
            timing[scenario.name] = {
                "tuning_wall_s": round(tuning_wall, 1),
                "tuning_cpu_s": round(sum(t[2] for t in tunes), 1),
                "total_wall_s": round(tuning_wall + lim_wall + sum(p[1] for p in pols), 1)}
    except ray.exceptions.RayTaskError as exc:   # the task's own error, not Ray's wrapper
        cause = getattr(exc, "cause", None)
        if isinstance(cause, Exception):
            raise cause from None
        raise
    cpus = float(ray.cluster_resources().get("CPU", 0))
    note = (f"Run as {total} Ray tasks on {cpus:g} CPUs in {time.time() - start:.0f} s; a "
            "scenario's times are the sums of its tasks' times.")
    return results, limits, timing, note

"""Tuned analytic baselines: every trigger family searched on tuning seeds, judged held out.

The benchmark compares triggers on ``comm_error`` (the deviation from the
ideal-communication twin, :mod:`etc_envs.experiments.metrics`) against the broadcast rate.
A family is *tuned* when, for every error level, its best parameters are chosen on
**tuning seeds** and then evaluated on **held-out seeds** (paired: every policy sees the same
held-out episodes):

1. :func:`family_space` is a family's search space on a scenario (every parameter, the
   leader's own threshold among them, in log scale); :func:`family_grid` its initial grid;
2. :func:`search_family` runs the grid on ``tune_episodes`` episodes from ``tune_seed``
   (:func:`etc_envs.experiments.metrics.evaluate_many`, stacked), then refines around the
   tuning front (and each price's J_λ-best point) until a round 2× finer than the one
   before moves the front by at most 3 % (:func:`front_shift`), or says it did not converge;
3. the points on the family's tuning front (non-dominated in rate and ``comm_error``, no
   diverged episode; at most ``held_out_points``, spread in rate) and the family's best point
   for each price λ (minimum of ``J_λ = comm_error/ℓ + λ·rate`` on the tuning seeds) are
   evaluated on ``eval_episodes`` episodes from ``eval_seed``.

:func:`tune_families` returns those held-out points with their per-episode figures and the
search's record, which :mod:`etc_envs.experiments.pareto` turns into fronts, intervals and
comparisons. Families (and their parameters): ``etc`` (c0, c1 as a multiple of c0, rate,
leader), ``periodic`` (period, leader period), ``mixed`` (σ, c0, leader), ``dynamic`` (σ, β,
θ, leader), ``predictive`` (Δ, leader; first-order hold), ``relative`` (σ, leader),
``random`` (skip probability, a fixed grid); ``always`` is every family's limit. Opt-in,
outside :data:`FAMILIES` (so no default result changes): :data:`ENGINEERED_FAMILIES`,
``filtered`` (Δ, the filter's τ in checks, hysteresis H, leader; first-order hold).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from etc_envs.baselines import families
from etc_envs.baselines.spec import parse_policy
from etc_envs.checks import UsageError
from etc_envs.experiments.fronts import pareto_mask
from etc_envs.experiments.metrics import evaluate_many
from etc_envs.experiments.stats import bootstrap_ci
from etc_envs.experiments.tuned import (
    SHIPPED,
    SHIPPED_DIR,
    FamilyRecord,
    TunerSettings,
    find_table,
)
from etc_envs.scenarios import Scenario

__all__ = ["best_tuned", "FAMILIES", "TUNED_FAMILIES", "ENGINEERED_FAMILIES", "BEST_FAMILIES",
           "family_grid",
           "family_space", "Param", "Space", "Search", "search_family", "front_shift",
           "tune_families", "point_row",
           "evaluate_specs", "TUNE_SEED", "EVAL_SEED", "DEFAULT_PRICES", "family_record",
           "chosen_points", "tune_records", "SHIPPED_TABLES", "j_of_point",
           "write_tuned_table"]

#: Every swept family, in report order: the tuned ones, then the references
#: (:func:`etc_envs.baselines.families.sweep`; each family's flags are in its registry entry).
FAMILIES: tuple[str, ...] = families.sweep()
#: The analytic families a learned trigger is held to (the best of these per error level).
TUNED_FAMILIES: tuple[str, ...] = families.names(tuned=True)
#: Opt-in families, tuned only when asked for (``--family filtered``, ``causal_room.py
#: --families``): the rules a control engineer would add against sensing noise.
#: Not in :data:`FAMILIES` or :data:`TUNED_FAMILIES`, so the default benchmark and the shipped
#: tables stay as they are; where one is tuned, the ``best`` front ranges over it too
#: (:data:`BEST_FAMILIES`).
ENGINEERED_FAMILIES: tuple[str, ...] = families.names(engineered=True)
#: The families the ``best`` rule (the report's, the limit's base) is the best of: the tuned
#: ones, and every engineered one a run tuned (absent families are skipped).
BEST_FAMILIES: tuple[str, ...] = TUNED_FAMILIES + ENGINEERED_FAMILIES
#: Seeds of the tuning episodes (disjoint from training seeds and from EVAL_SEED's).
TUNE_SEED = 2_000_000
#: Seeds of the held-out evaluation episodes.
EVAL_SEED = 1_000_000
#: Prices λ at which every family's J_λ-optimal point is tuned by default.
DEFAULT_PRICES: tuple[float, ...] = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


@dataclass(frozen=True)
class Param(families.Axis):
    """One tuned parameter: the registry's axis with the tuner's steps in log2 coordinates.

    The fields (name, bounds, initial grid, integer or not) are those of
    :class:`~etc_envs.baselines.families.Axis`.
    """

    def clip(self, log2: float) -> float:
        """The value at ``log2`` coordinates, clipped to the bounds (and rounded)."""
        value = float(np.clip(2.0 ** log2, self.lo, self.hi))
        return float(max(1, round(value))) if self.integer else value

    @property
    def step(self) -> float:
        """The initial grid's spacing in log2 (the refinement starts at half of it)."""
        logs = np.log2(sorted(self.start))
        return float(np.min(np.diff(logs))) if len(logs) > 1 else 2.0


@dataclass(frozen=True)
class Space:
    """A family's search space: its parameters and the spec of a point.

    Attributes:
        family: the family.
        params: its tuned parameters (the leader's own threshold among them).
        build: ``build(values) -> spec`` for a ``{name: value}`` point.
        refine: whether the tuner refines the initial grid (``random`` is a reference only).
    """

    family: str
    params: tuple[Param, ...]
    build: Callable[[dict[str, float]], str]
    refine: bool = True

    def grid(self) -> list[dict[str, float]]:
        """Every point of the initial grid (the product of the ``start`` values)."""
        return [dict(zip([p.name for p in self.params], values, strict=True))
                for values in itertools.product(*(p.start for p in self.params))]

    def midpoint(self, a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
        """The point halfway between ``a`` and ``b`` in log2 coordinates."""
        return {p.name: p.clip(0.5 * (math.log2(a[p.name]) + math.log2(b[p.name])))
                for p in self.params}

    def quick(self) -> Space:
        """The same space with every other value of each initial grid (smoke tests)."""
        return Space(self.family, tuple(dataclasses.replace(p, start=p.start[::2])
                                        for p in self.params), self.build, self.refine)

    def neighbours(self, point: dict[str, float], scale: float) -> list[dict[str, float]]:
        """The points ``scale`` of each axis's initial step away from ``point``, in bounds."""
        out = []
        for p in self.params:
            for sign in (-1.0, 1.0):
                value = p.clip(math.log2(point[p.name]) + sign * scale * p.step)
                if value != point[p.name]:
                    out.append({**point, p.name: value})
        return out


def family_space(scenario: Scenario, family: str) -> Space:
    """The search space of ``family`` on ``scenario``: its registry entry's, on its scales.

    The axes and the spec of a point are the family's
    :attr:`~etc_envs.baselines.families.Family.space`
    (:data:`etc_envs.baselines.families.REGISTRY`), read with the scenario's
    :class:`~etc_envs.baselines.families.Scales`: absolute parameters are scaled by the
    scenario's threshold: levels (``etc``'s c0, the mixed rule's c0, predictive's Δ) are
    multiples of ``c0`` or ``a = c0 + c1`` (0.02 m on the simulation scenarios); periods are
    whole numbers of checks ``dt``. The leader's own threshold (``leader=C``) is a multiple of
    the followers' level (for ``periodic``: of their period), searched jointly with the rest.
    ``filtered``'s time constant is a multiple of ``dt`` from 1 (no filter).

    Raises:
        ValueError: unknown family (or one without a search space).
    """
    space = families.get(family).space if family in families.names() else None
    if space is None:   # not a family, or one the tuner cannot search
        raise UsageError(f"unknown family {family!r}; choose from "
                         f"{', '.join(FAMILIES + ENGINEERED_FAMILIES)}")
    scales = families.Scales(scenario.c0, scenario.c1, scenario.threshold.rate, scenario.dt)
    return Space(family, tuple(Param(a.name, a.lo, a.hi, a.start, a.integer)
                               for a in space.axes),
                 functools.partial(space.build, scales), space.refine)


def family_grid(scenario: Scenario, family: str, quick: bool = False) -> list[str]:
    """The specs of a family's initial grid on ``scenario`` (``quick``: every other value).

    Raises:
        ValueError: unknown family.
    """
    space = family_space(scenario, family)
    if quick:
        space = space.quick()
    return list(dict.fromkeys(space.build(v) for v in space.grid()))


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
    keys = ("events_per_agent_per_s", "payload_per_agent_per_s", "comm_error",
            "mean_disagreement", "excess_disagreement", "ideal_disagreement")
    diverged = int(np.sum(stats["diverged"]))
    row: dict[str, Any] = {"scenario": scenario.name, "family": family, "spec": spec,
                           "label": label or spec, "episodes": int(len(stats["diverged"])),
                           "seed": int(seed), "diverged_episodes": diverged,
                           "forced_events": int(np.sum(stats["forced_events"]))}
    row.update({key: _mean(stats, key) for key in keys})
    row["ci95"] = {key: None if diverged else bootstrap_ci(stats[key])
                   for key in ("events_per_agent_per_s", "comm_error", "mean_disagreement")}
    row["per_episode"] = {key: [float(v) for v in stats[key]]
                          for key in ("events_per_agent_per_s", "payload_per_agent_per_s",
                                      "comm_error", "mean_disagreement")}
    row.update(extra)
    return row


def _curve(rate: np.ndarray, err: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A tuning front as ``(log rate, log comm_error)``, sorted by rate (positive points)."""
    ok = (rate > 0) & (err > 0)
    rate, err = rate[ok], err[ok]
    keep = pareto_mask(rate, err)
    order = np.argsort(rate[keep])
    return np.log(rate[keep][order]), np.log(err[keep][order])


def front_shift(old: tuple[np.ndarray, np.ndarray], new: tuple[np.ndarray, np.ndarray],
                window: tuple[float, float] = (1.0, 50.0), checks: int = 32) -> float:
    """How far a front moved, read in its well-conditioned direction.

    Both fronts (``(log rate, log comm_error)``, :func:`_curve`) are read at ``checks`` rates
    spread over their common rate range inside ``window`` (events/agent/s). At each, the
    move is the relative fall of comm_error at the same rate, or the relative fall of the
    rate at the same comm_error, whichever is smaller: where a front is nearly vertical
    (rate ~ constant over a decade of error) the first is ill-conditioned, where it is flat
    the second. The result is the largest move (0 when the fronts share no range).
    """
    (lr0, le0), (lr1, le1) = old, new
    if lr0.size < 2 or lr1.size < 2:
        return 0.0 if lr0.size == lr1.size else 1.0
    lo = max(lr0[0], lr1[0], math.log(window[0]))
    hi = min(lr0[-1], lr1[-1], math.log(window[1]))
    if hi <= lo:
        return 0.0
    grid = np.linspace(lo, hi, checks)
    e0, e1 = np.interp(grid, lr0, le0), np.interp(grid, lr1, le1)
    by_error = 1.0 - np.exp(np.minimum(e1 - e0, 0.0))
    # the new front's rate at the old front's error (error falls with rate along a front)
    order = np.argsort(le1)
    r1 = np.interp(e0, le1[order], lr1[order])
    by_rate = 1.0 - np.exp(np.minimum(r1 - grid, 0.0))
    return float(np.max(np.minimum(by_error, by_rate)))


def _spread(indices: Sequence[int], rate: np.ndarray, most: int) -> list[int]:
    """At most ``most`` of ``indices`` (front points), spread evenly in log rate.

    The ends of the front's widest gaps in log rate come first (a front read across a gap
    is interpolated, so that is where a search pays), then the points nearest to rates
    spaced evenly in log rate.
    """
    order = sorted(set(indices), key=lambda k: rate[k])
    if len(order) <= most:
        return order
    logs = np.log(np.maximum(rate[order], 1e-300))
    picks: list[int] = [0, len(order) - 1]
    for gap in np.argsort(np.diff(logs))[::-1][: most // 4]:
        picks += [int(gap), int(gap) + 1]
    for target in np.linspace(logs[0], logs[-1], most):
        picks.append(int(np.argmin(np.abs(logs - target))))
    chosen = list(dict.fromkeys(picks))[:most]
    return [order[i] for i in sorted(chosen)]


@dataclass
class Search:
    """What the tuner evaluated for one family on the tuning seeds, and how it converged.

    Attributes:
        specs: every evaluated spec, in evaluation order.
        stats: their per-episode figures (:func:`etc_envs.experiments.metrics.evaluate_many`).
        rounds: refinement rounds run after the initial grid.
        shifts: the front's move (:func:`front_shift`) in each round.
        converged: the last round (2× finer than the one before) moved it by at most the
            tolerance.
        seconds: wall time of the search.
    """

    specs: list[str]
    stats: list[dict[str, np.ndarray]]
    rounds: int = 0
    shifts: list[float] = field(default_factory=list)
    converged: bool = False
    seconds: float = 0.0

    def summary(self, tolerance: float) -> dict[str, Any]:
        """The JSON of the search (every held-out row of the family carries it)."""
        return {"evaluations": len(self.specs), "rounds": self.rounds,
                "shifts": [round(x, 5) for x in self.shifts], "converged": self.converged,
                "tolerance": tolerance, "seconds": round(self.seconds, 2)}


def search_family(scenario: Scenario, family: str, *, episodes: int, seed: int,
                  prices: Sequence[float] = DEFAULT_PRICES, quick: bool = False,
                  max_rounds: int = 12, tolerance: float = 0.03, refine_points: int = 12,
                  progress: bool = False) -> Search:
    """Tune one family on the tuning seeds by successive grid refinement until it stops paying.

    The initial grid (:func:`family_grid`) runs first. Each round then evaluates the
    neighbours, one step along every axis, of up to ``refine_points`` points of the current
    tuning front (spread in rate) and of each price's J_λ-best point, and the midpoints (in
    log parameters) of the ``refine_points`` widest gaps in rate between neighbouring front
    points. The first step is the initial grid's spacing (so the front's ends can extend past
    the grid). While a round moves the front by more than ``tolerance`` (:func:`front_shift`,
    read in the front's well-conditioned direction) the next round searches on at the same
    step; otherwise the step halves.
    **Converged**: a round 2× finer than the one before moved the front by at most
    ``tolerance``. Otherwise it stops after ``max_rounds`` (``quick``: 2) and says so.
    Points with a diverged episode never count.
    """
    t0 = time.time()
    space = family_space(scenario, family)
    if quick:
        space, max_rounds = space.quick(), min(max_rounds, 2)
    points: dict[str, dict[str, float]] = {}
    for values in space.grid():
        points.setdefault(space.build(values), values)
    search = Search(list(points), evaluate_specs(scenario, list(points), episodes=episodes,
                                                 seed=seed))
    ell = scenario.length_scale
    if not space.refine:
        search.converged, search.seconds = True, time.time() - t0
        return search
    scale, finer = 1.0, False   # the step (a fraction of the initial grid's) and whether
    for rnd in range(1, max_rounds + 1):   # this round is 2× finer than the one before
        rate, err, ok = _figures(search.stats)
        before = _curve(rate[ok], err[ok])
        front = [int(k) for k in np.flatnonzero(ok)[pareto_mask(rate[ok], err[ok])]]
        centres = set(_spread(front, rate, refine_points))
        for price in prices:
            if ok.any():
                js = [j_value(search.stats[k], price, ell) if ok[k] else math.inf
                      for k in range(len(search.specs))]
                centres.add(int(np.argmin(js)))
        candidates = [values for k in sorted(centres)
                      for values in space.neighbours(points[search.specs[k]], scale)]
        # and the midpoints (in log parameters) of the front's widest gaps in rate: a front
        # read across a gap is interpolated, so that is where a search pays
        front.sort(key=lambda k: rate[k])
        gaps = np.diff(np.log(np.maximum(rate[front], 1e-300))) if len(front) > 1 else []
        for g in np.argsort(gaps)[::-1][:refine_points]:
            a, b = points[search.specs[front[g]]], points[search.specs[front[g + 1]]]
            candidates.append(space.midpoint(a, b))
        new: dict[str, dict[str, float]] = {}
        for values in candidates:
            spec = space.build(values)
            if spec not in points and spec not in new:
                new[spec] = values
        search.rounds = rnd
        if not new:   # nothing new at this step: the front cannot move here; refine
            search.shifts.append(0.0)
            scale, finer = scale / 2, True
            continue
        points.update(new)
        search.specs += list(new)
        search.stats += evaluate_specs(scenario, list(new), episodes=episodes, seed=seed)
        rate, err, ok = _figures(search.stats)
        search.shifts.append(front_shift(before, _curve(rate[ok], err[ok])))
        if progress:
            print(f"  {scenario.name}/{family}: round {rnd} (step ×{scale:g}), "
                  f"{len(search.specs)} points, front moved {100 * search.shifts[-1]:.1f} %",
                  flush=True)
        if search.shifts[-1] <= tolerance:
            if finer:   # a search 2× finer moved the front by at most the tolerance
                search.converged = True
                break
            scale, finer = scale / 2, True
        else:           # still moving at this step: search on from the new front
            finer = False
    search.seconds = time.time() - t0
    return search


def _figures(stats: Sequence[dict[str, np.ndarray]]
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean rate, mean comm_error and usability (no diverged episode, finite) per point."""
    rate = np.array([_mean(st, "events_per_agent_per_s") for st in stats])
    err = np.array([_mean(st, "comm_error") for st in stats])
    ok = np.array([not st["diverged"].any() for st in stats]) & np.isfinite(err)
    return rate, err, ok


def j_of_point(point: dict[str, Any], price: float, length_scale: float) -> float:
    """``J_λ`` of a tuned point or row from its tuning figures (``tune_error``, ``tune_rate``)."""
    return point["tune_error"] / length_scale + price * point["tune_rate"]


def best_tuned(rows: Sequence[dict[str, Any]], families: Iterable[str], price: float,
               length_scale: float) -> dict[str, Any]:
    """The row of ``families`` with the least ``J_λ`` *on the tuning seeds*.

    ``J_λ = tune_error/ℓ + λ·tune_rate`` over the rows of :func:`tune_families` (its front
    points and each λ's J-best point), so the choice never reads a held-out figure.

    Raises:
        ValueError: no row of those families.
    """
    families = set(families)
    rows = [r for r in rows if r["family"] in families and "tune_error" in r]
    if not rows:
        raise UsageError(f"no tuned row of {sorted(families)}")
    return min(rows, key=lambda r: j_of_point(r, price, length_scale))


#: Where :func:`tune_families` looks for tuned tables by default: the package's own.
SHIPPED_TABLES: tuple[str, ...] = (SHIPPED,)
#: Relative tolerance of a shipped table's spot check (its J_λ-best points re-evaluated).
SPOT_CHECK_RTOL = 1e-6


def family_record(scenario: Scenario, family: str, search: Search, *,
                  prices: Sequence[float], tolerance: float) -> FamilyRecord:
    """What ``search`` chose: its tuning front and each λ's J_λ-best point (a table's entry).

    A λ's J_λ-best point (least ``J_λ`` on the tuning seeds among the points without a
    diverged episode) is kept only where it beats ``always`` (rate ``1/dt``, error 0), every
    family's limit.
    """
    grid, tuned = search.specs, search.stats
    rate, err, okm = _figures(tuned)
    ok = [int(k) for k in np.flatnonzero(okm)]
    record = FamilyRecord(family, [], len(grid), len(grid) - len(ok),
                          {**search.summary(tolerance), "source": "tuned now"})
    if not ok:
        return record
    front = {ok[i] for i in np.flatnonzero(pareto_mask(rate[ok], err[ok]))}
    best_for: dict[int, list[float]] = {}
    for price in sorted(float(p) for p in prices):
        js = [j_value(tuned[k], price, scenario.length_scale) for k in ok]
        if min(js) <= price / scenario.dt:   # the family's limit, always, competes too
            best_for.setdefault(ok[int(np.argmin(js))], []).append(price)
    record.points = [{"k": k, "spec": grid[k], "tune_rate": float(rate[k]),
                      "tune_error": float(err[k]), "front": k in front,
                      "best_for": best_for.get(k, [])}
                     for k in sorted(front | set(best_for))]
    return record


def chosen_points(record: FamilyRecord, prices: Sequence[float], held_out_points: int
                  ) -> list[tuple[dict[str, Any], list[float], bool]]:
    """The points of ``record`` evaluated held out, as ``(point, tuned_for, on_front)``.

    At most ``held_out_points`` of its tuning front, spread in rate (:func:`_spread`), and
    the J_λ-best point of every λ in ``prices``, in search order.
    """
    wanted = {float(p) for p in prices}
    rate = np.full(max(record.grid_size, 1), np.nan)
    for p in record.points:
        rate[p["k"]] = p["tune_rate"]
    front = set(_spread([p["k"] for p in record.points if p["front"]], rate, held_out_points))
    out = []
    for p in record.points:
        tuned_for = [q for q in p["best_for"] if q in wanted]
        if p["k"] in front or tuned_for:
            out.append((p, tuned_for, p["k"] in front))
    return out


#: Spot checks done in this process: ``(fingerprint, settings, points checked) -> verdict``.
#: The same points of the same scenario give the same figures while the code is the same,
#: so the main job's training runs and its benchmark check each table entry once.
_SPOT_CHECKS: dict[tuple[Any, ...], str | None] = {}


def _spot_check(scenario: Scenario, record: FamilyRecord, settings: TunerSettings
                ) -> str | None:
    """Re-evaluate a shipped record's J_λ-best points on the tuning seeds (``None``: agree)."""
    points = [p for p in record.points if set(p["best_for"]) & set(settings.prices)]
    points = points or record.points[:1]
    if not points:
        return None
    key = None if scenario.fingerprint is None else (
        scenario.fingerprint, settings.tune_episodes, settings.tune_seed,
        tuple((p["spec"], p["tune_rate"], p["tune_error"]) for p in points))
    if key is not None and key in _SPOT_CHECKS:
        return _SPOT_CHECKS[key]
    verdict = _spot_check_now(scenario, points, settings)
    if key is not None:
        _SPOT_CHECKS[key] = verdict
    return verdict


def _spot_check_now(scenario: Scenario, points: list[dict[str, Any]], settings: TunerSettings
                    ) -> str | None:
    """:func:`_spot_check` of ``points``, evaluated now."""
    stats = evaluate_specs(scenario, [p["spec"] for p in points],
                           episodes=settings.tune_episodes, seed=settings.tune_seed)
    for p, st in zip(points, stats, strict=True):
        for key, figure in (("events_per_agent_per_s", "tune_rate"),
                            ("comm_error", "tune_error")):
            now = _mean(st, key)
            if not math.isclose(now, p[figure], rel_tol=SPOT_CHECK_RTOL, abs_tol=1e-15):
                return (f"stale: {p['spec']} gives {key} {now:.9g} on the tuning seeds, the "
                        f"table {p[figure]:.9g} (the code simulates differently now)")
    return None


def tune_records(scenario: Scenario, families: Iterable[str], settings: TunerSettings, *,
                 tables: Sequence[str | os.PathLike[str]] | None = SHIPPED_TABLES,
                 progress: bool = False) -> list[FamilyRecord]:
    """Each family's :class:`FamilyRecord`: from a tuned table where one fits, else searched.

    A table fits when its fingerprint is the scenario's, its settings serve ``settings``
    (:func:`etc_envs.experiments.tuned.find_table`), it holds the family, and the family's
    spot check (its J_λ-best points re-evaluated on the tuning seeds) gives the table's
    figures; the record's ``search`` then says ``source: shipped`` (and ``table``: the file),
    else ``source: tuned now`` with the ``reason``.

    Args:
        scenario: the scenario.
        families: the families.
        settings: the tuner's settings (:func:`search_family`'s).
        tables: folders to look for tables in (``None``: tune every family now).
        progress: a line per family saying where its record came from.
    """
    table, why = (None, "asked to tune now") if tables is None else find_table(
        scenario.fingerprint, settings, tables)
    records = []
    for family in families:
        record, reason = None, why
        if table is not None:
            if family not in table.families:
                reason = f"{table.path.name} has no {family!r}" if table.path else why
            else:
                record = table.families[family]
                reason = _spot_check(scenario, record, settings) or ""
                if reason:
                    record = None
        if record is not None:
            record = dataclasses.replace(record, search={
                **record.search, "source": "shipped",
                "table": str(table.path.name if table and table.path else "")})
            if progress:
                print(f"  {scenario.name}/{family}: shipped tuned table "
                      f"{record.search['table']} (spot check passed)", flush=True)
        else:
            search = search_family(scenario, family, episodes=settings.tune_episodes,
                                   seed=settings.tune_seed, prices=settings.prices,
                                   quick=settings.quick, max_rounds=settings.max_rounds,
                                   tolerance=settings.tolerance,
                                   refine_points=settings.refine_points, progress=progress)
            record = family_record(scenario, family, search, prices=settings.prices,
                                   tolerance=settings.tolerance)
            record.search["reason"] = reason
            if progress:
                print(f"  {scenario.name}/{family}: tuned now ({reason})", flush=True)
        records.append(record)
    return records


def tune_families(scenario: Scenario, families: Iterable[str] = FAMILIES, *,
                  tune_episodes: int = 8, eval_episodes: int = 32, tune_seed: int = TUNE_SEED,
                  eval_seed: int = EVAL_SEED, prices: Sequence[float] = DEFAULT_PRICES,
                  quick: bool = False, max_rounds: int = 12, tolerance: float = 0.03,
                  held_out_points: int = 16,
                  tables: Sequence[str | os.PathLike[str]] | None = SHIPPED_TABLES,
                  progress: bool = False, on_family: Callable[[str], Any] | None = None
                  ) -> list[dict[str, Any]]:
    """Tune every family on tuning seeds (or take its shipped table) and evaluate it held out.

    Args:
        scenario: the scenario.
        families: families to tune (``always`` is always added: every family's limit).
        tune_episodes: episodes per evaluated point on the tuning seeds.
        eval_episodes: held-out episodes per chosen point (paired).
        tune_seed: seed of the tuning episodes.
        eval_seed: seed of the held-out episodes.
        prices: λ values whose J_λ-optimal point of each family is also kept.
        quick: short grids and one refinement round (smoke tests).
        max_rounds: refinement rounds at most (:func:`search_family`).
        tolerance: the convergence rule: a round 2× finer moved the front by at most this.
        held_out_points: tuning-front points evaluated held out, at most (spread in rate).
        tables: folders of tuned tables to reuse where one fits (:func:`tune_records`;
            default: the package's own); ``None``: tune every family now.
        progress: progress output (a line per family and per refinement round).
        on_family: called with each family's name once its rows are done (a progress bar's
            hook).

    Returns:
        Held-out point rows (:func:`point_row`), each with ``tuned_for`` (the λ values it is
        J-optimal for on the tuning seeds), ``on_tuning_front``, ``tune_rate``,
        ``tune_error``, ``grid_size`` (points evaluated), ``grid_diverged`` (of those, the
        ones dropped for a diverged tuning episode) and ``search``
        (:meth:`Search.summary`: rounds, the front's move per round, converged, seconds;
        ``source``: ``shipped`` or ``tuned now``).
    """
    families = [f for f in dict.fromkeys(families) if f != "always"]
    rows: list[dict[str, Any]] = []
    always = evaluate_specs(scenario, ["always"], episodes=eval_episodes, seed=eval_seed)[0]
    rows.append(point_row(scenario, "always", "always", always, seed=eval_seed,
                          tuned_for=[float(p) for p in prices], on_tuning_front=True,
                          tune_rate=1.0 / scenario.dt, tune_error=0.0, grid_size=1,
                          grid_diverged=0))
    settings = TunerSettings(tune_episodes=tune_episodes, tune_seed=tune_seed, prices=prices,
                             quick=quick, max_rounds=max_rounds, tolerance=tolerance)
    for family in families:
        record = tune_records(scenario, [family], settings, tables=tables,
                              progress=progress)[0]
        chosen = chosen_points(record, settings.prices, held_out_points)
        if not chosen:
            continue
        held = evaluate_specs(scenario, [p["spec"] for p, _, _ in chosen],
                              episodes=eval_episodes, seed=eval_seed)
        for (p, tuned_for, on_front), stats in zip(chosen, held, strict=True):
            rows.append(point_row(
                scenario, family, p["spec"], stats, seed=eval_seed, tuned_for=tuned_for,
                on_tuning_front=on_front, tune_rate=p["tune_rate"],
                tune_error=p["tune_error"], grid_size=record.grid_size,
                grid_diverged=record.grid_diverged, search=record.search))
        if on_family is not None:
            on_family(family)
    return rows


def write_tuned_table(scenario: Scenario, families: Iterable[str] = FAMILIES, *,
                      settings: TunerSettings | None = None,
                      out_dir: str | os.PathLike[str] = SHIPPED_DIR,
                      progress: bool = False) -> Path:
    """Tune every family of ``scenario`` now and write its tuned table to ``out_dir``.

    ``python -m etc_envs tune`` runs this; the package's own tables (``out_dir`` by
    default) are what the benchmark, ``train.py`` and ``sweep.py`` reuse.

    Args:
        scenario: the scenario (it must have a fingerprint).
        families: the families (``always`` needs no tuning and is skipped).
        settings: the tuner's settings (default: the benchmark's, at the default prices).
        out_dir: the folder of the table.
        progress: progress output.

    Raises:
        ValueError: the scenario has no fingerprint (a factory that cannot be described).
    """
    from datetime import datetime, timezone

    from etc_envs import __version__
    from etc_envs.experiments.tuned import write_table
    from etc_envs.scenarios import SCENARIO_NAMES, make_scenario

    if scenario.fingerprint is None:
        raise UsageError(f"scenario {scenario.name!r} cannot be fingerprinted (a reference or "
                         "robot factory that is not a module-level class or function), so no "
                         "table can be written for it")
    settings = settings or TunerSettings(tune_episodes=8, tune_seed=TUNE_SEED,
                                         prices=DEFAULT_PRICES)
    fams = [f for f in dict.fromkeys(families) if f != "always"]
    t0, c0 = time.time(), time.process_time()
    records = tune_records(scenario, fams, settings, tables=None, progress=progress)
    default = (scenario.name in SCENARIO_NAMES
               and make_scenario(scenario.name).fingerprint == scenario.fingerprint)
    written = {"by": "python -m etc_envs tune", "version": __version__,
               "date": datetime.now(timezone.utc).strftime("%Y-%m-%d"),
               "wall_s": round(time.time() - t0, 1),
               "cpu_s": round(time.process_time() - c0, 1)}
    return write_table(scenario.name, scenario.fingerprint, settings, records, out_dir,
                       default=default, written=written)

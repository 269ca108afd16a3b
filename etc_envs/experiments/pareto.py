"""Comparisons of triggers on fronts of (events per agent per second, comm_error).

The benchmark's metric is ``comm_error``: the time-averaged deviation ``‖X − X_ideal‖_F`` of
the followers from the ideal-communication twin (0 for ``always``, see
:mod:`etc_envs.experiments.metrics`). Fronts of rate against it are well conditioned (log-log slopes
about −1.2 to −1.5), unlike fronts against the paper's ``‖δ‖``, which on the paper's
scenarios is ~98 % the control law's lag.

Points are the rows of :func:`etc_envs.experiments.tuning.tune_families` (tuned analytic families,
held out) plus any other evaluated policy (``family="learned"``, :func:`policy_row`), all on
the same held-out episodes, so every interval below is a **paired** bootstrap over episodes
(:mod:`etc_envs.experiments.stats`): each resample draws the same episode indices for every point.

For a policy point ``P = (r_P, e_P)`` and a family front ``F`` (its non-dominated held-out
points, interpolated linearly in log-log):

* ``events_ratio`` = ``r_P / r_F(e_P)``: the policy's events over the family's at equal
  ``comm_error`` (< 1: the policy needs fewer);
* ``error_ratio`` = ``e_P / e_F(r_P)``: the policy's ``comm_error`` over the family's at
  equal rate (< 1: the policy deviates less);
* ``J_λ = comm_error/ℓ + λ·rate`` of the policy and of the family's point tuned for that λ.

A point outside a front's range is **beyond the sweep** (denser than the family's densest
point or sparser than its sparsest): reported as such, never as a number, and never
counted as meeting a target. ``best`` is, at every error level (or rate), the best of the
:data:`~etc_envs.experiments.tuning.BEST_FAMILIES` on its own front (no number when a family beyond
its sweep could be better still).
Each front's **hypervolume** is the share of a fixed log-log box, ``rate ∈ [0.5, 1/dt]``,
``comm_error ∈ [1e-4·ℓ, ℓ]``, that it dominates (larger is better).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from etc_envs.checks import UsageError, write_json
from etc_envs.experiments.metrics import pareto_mask
from etc_envs.experiments.stats import (
    N_RESAMPLES,
    iqm,
    paired_resamples,
    percentile_interval,
    stratified_iqm_ci,
)
from etc_envs.experiments.tuning import BEST_FAMILIES, point_row
from etc_envs.scenarios import Scenario

__all__ = ["Front", "hypervolume", "hv_box", "policy_row", "compare_policy", "family_table",
           "j_table", "seed_table", "write_report", "CSV_FIELDS", "REPORT_RATES",
           "PAYLOAD_RATES", "BEYOND"]

#: Columns of ``pareto.csv``.
CSV_FIELDS = ("scenario", "family", "spec", "label", "events_per_agent_per_s",
              "events_lo", "events_hi", "comm_error", "comm_error_lo", "comm_error_hi",
              "mean_disagreement", "excess_disagreement", "ideal_disagreement",
              "forced_events", "diverged_episodes", "episodes", "seed", "tuned_for",
              "tune_rate", "tune_error")
#: Rates (events per agent per second) at which the families' errors are compared.
REPORT_RATES: tuple[float, ...] = (5.0, 10.0, 20.0)
#: Payloads (numbers sent per agent per second) at which they are compared on that axis.
PAYLOAD_RATES: tuple[float, ...] = (10.0, 20.0, 40.0)
#: The two axes a front is read on.
EVENTS, PAYLOAD = "events_per_agent_per_s", "payload_per_agent_per_s"
#: How a value beyond a front's swept range is reported.
BEYOND = "beyond the sweep"


class Front:
    """A family's front: its non-dominated points with positive, finite rate and error.

    Args:
        rates: events per agent per second of the family's points.
        errors: their ``comm_error``.
    """

    def __init__(self, rates: Sequence[float] | np.ndarray,
                 errors: Sequence[float] | np.ndarray) -> None:
        r, e = np.asarray(rates, float), np.asarray(errors, float)
        ok = np.isfinite(r) & np.isfinite(e) & (r > 0) & (e > 0)
        r, e = r[ok], e[ok]
        keep = pareto_mask(r, e) if r.size else np.zeros(0, bool)
        order = np.argsort(r[keep])
        self.rates, self.errors = r[keep][order], e[keep][order]  # rate up, error down
        # log-log coordinates, read by every interpolation (a bootstrap reads a front often)
        self._log_rates, self._log_errors = np.log(self.rates), np.log(self.errors)

    def __len__(self) -> int:
        return int(self.rates.size)

    def rate_at(self, error: float) -> float:
        """Events the family needs for ``comm_error = error`` (NaN beyond the sweep)."""
        if len(self) == 0 or not (error > 0):
            return math.nan
        le, lr = self._log_errors[::-1], self._log_rates[::-1]  # error ascending
        x = math.log(error)
        if x < le[0] - 1e-12 or x > le[-1] + 1e-12:
            return math.nan
        return float(np.exp(np.interp(x, le, lr)))

    def error_at(self, rate: float) -> float:
        """The family's ``comm_error`` at ``rate`` events per agent per s (NaN beyond)."""
        if len(self) == 0 or not (rate > 0):
            return math.nan
        lr, le = self._log_rates, self._log_errors
        x = math.log(rate)
        if x < lr[0] - 1e-12 or x > lr[-1] + 1e-12:
            return math.nan
        return float(np.exp(np.interp(x, lr, le)))

    def where(self, *, error: float | None = None, rate: float | None = None) -> str:
        """``""`` inside the swept range, else why not (for reports)."""
        if len(self) == 0:
            return "no points"
        if error is not None:
            if error < self.errors.min():
                return f"{BEYOND}: needs > {self.rates.max():.3g}"
            if error > self.errors.max():
                return f"{BEYOND}: needs < {self.rates.min():.3g}"
        if rate is not None:
            if rate > self.rates.max():
                return f"{BEYOND}: error < {self.errors.min():.3g}"
            if rate < self.rates.min():
                return f"{BEYOND}: error > {self.errors.max():.3g}"
        return ""


def hv_box(scenario_dt: float, length_scale: float) -> tuple[float, float, float, float]:
    """The fixed hypervolume box ``(rate_lo, rate_hi, error_lo, error_hi)`` of a scenario."""
    return (0.5, 1.0 / scenario_dt, 1e-4 * length_scale, 1.0 * length_scale)


def hypervolume(front: Front, box: tuple[float, float, float, float]) -> float:
    """Share of the log-log ``box`` dominated by ``front`` (0: nothing, 1: all of it)."""
    r_lo, r_hi, e_lo, e_hi = (math.log(v) for v in box)
    if len(front) == 0:
        return 0.0
    x = np.log(np.clip(front.rates, math.exp(r_lo), None))
    y = np.log(np.clip(front.errors, math.exp(e_lo), None))
    inside = (x < r_hi) & (y < e_hi)
    x, y = x[inside], y[inside]
    if x.size == 0:
        return 0.0
    xs = np.append(x, r_hi)          # rate ascending: each point rules until the next
    area = float(np.sum(np.diff(xs) * (e_hi - y)))
    return area / ((r_hi - r_lo) * (e_hi - e_lo))


def policy_row(scenario: Scenario, stats: dict[str, np.ndarray], *, label: str, spec: str,
               seed: int, family: str = "learned", **extra: Any) -> dict[str, Any]:
    """A point row for any evaluated policy (per-episode figures from ``evaluate_many``).

    The row's ``failed`` is :func:`failure`'s reason (``""``: not failed).
    """
    row = point_row(scenario, family, spec, stats, seed=seed, label=label, **extra)
    row["failed"] = failure(row, scenario)
    return row


def failure(row: dict[str, Any], scenario: Scenario) -> str:
    """Why a policy's row is a failure (``""`` when it is not).

    A policy has *failed* when it stops communicating (no broadcast on some held-out
    episode), when its mean ``comm_error`` exceeds the scenario's length scale ``ℓ`` (it
    lets the team drift as far as the task is wide), or when an episode diverged, whatever
    the divergence flag of the others says.
    """
    ell = scenario.length_scale
    per = row.get("per_episode", {})
    rates = np.asarray(per.get("events_per_agent_per_s", [row["events_per_agent_per_s"]]))
    reasons = []
    if (rates <= 0).any():
        reasons.append(f"stops communicating on {int((rates <= 0).sum())} episodes")
    if not row["comm_error"] <= ell:   # NaN fails too
        reasons.append(f"comm_error {row['comm_error']:.3g} > ℓ = {ell:g} {scenario.units}")
    if row.get("diverged_episodes"):
        reasons.append(f"{row['diverged_episodes']} diverged episodes")
    return "; ".join(reasons)


# ------------------------------------------------------------------ resampling
class _Paired:
    """Means of every point of one scenario under paired bootstrap resamples of episodes."""

    def __init__(self, points: Sequence[dict[str, Any]], seed: int = 0) -> None:
        sizes = {len(p["per_episode"]["comm_error"]) for p in points}
        if len(sizes) != 1:
            raise UsageError(f"points of one scenario must share their episodes, got {sizes}")
        self.idx = paired_resamples(sizes.pop(), seed=seed)

    def means(self, point: dict[str, Any], key: str) -> np.ndarray:
        values = np.asarray(point["per_episode"][key], dtype=float)
        return values[self.idx].mean(axis=1)


def _fronts_by_resample(paired: _Paired, points: Sequence[dict[str, Any]], x: str = EVENTS
                        ) -> tuple[np.ndarray, np.ndarray]:
    rates = np.array([paired.means(p, x) for p in points])
    errors = np.array([paired.means(p, "comm_error") for p in points])
    return rates, errors   # (points, resamples)


def _families(points: Sequence[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for p in points:
        if p["family"] not in ("always", "learned", "limit") and not p.get("diverged_episodes"):
            out.setdefault(p["family"], []).append(p)
    return out


def _front(points: Sequence[dict[str, Any]], x: str = EVENTS) -> Front:
    return Front([p[x] for p in points], [p["comm_error"] for p in points])


def _best(fronts: dict[str, Front], *, error: float | None = None,
          rate: float | None = None) -> tuple[float, str]:
    """The best tuned family's value at ``error`` (its rate) or at ``rate`` (its error).

    The minimum over :data:`~etc_envs.experiments.tuning.BEST_FAMILIES` of each family's own
    interpolated value (families are not interpolated with each other: between two
    families' points no rule exists). A family beyond its sweep bounds its value from one
    side: if a bound could undercut the minimum, the best is not a number (``where`` says
    which family and why); if no family has a value, neither has the best.
    """
    values, notes = [], []
    for fam in BEST_FAMILIES:
        front = fronts.get(fam)
        if front is None or len(front) == 0:
            continue
        v = front.rate_at(error) if error is not None else front.error_at(rate)  # type: ignore[arg-type]
        if math.isfinite(v):
            values.append(v)
            continue
        # beyond the sweep: the family's value is below its least swept value, or above the
        # largest; only "below" can undercut the others
        if error is not None:
            below = error > front.errors.max()      # needs fewer events than its sparsest
            bound = front.rates.min()
        else:
            below = rate > front.rates.max()        # less error than its densest point
            bound = front.errors.min()
        if below:
            notes.append((bound, f"{fam} {front.where(error=error, rate=rate)}"))
    best = min(values) if values else math.nan
    undercut = [text for bound, text in notes if not bound >= best]
    if undercut:
        return math.nan, "; ".join(undercut)
    if not values:
        return math.nan, f"{BEYOND} for every tuned family"
    return best, ""


def compare_policy(point: dict[str, Any], points: Sequence[dict[str, Any]], *,
                   seed: int = 0, samples: bool = False, x: str = EVENTS,
                   cache: dict[tuple[Any, ...], list[Front]] | None = None
                   ) -> list[dict[str, Any]]:
    """One row per family (and ``best``): the policy's ratios with 95 % paired intervals.

    Args:
        point: the policy's row (same scenario and held-out episodes as ``points``).
        points: the scenario's family rows.
        seed: seed of the bootstrap.
        samples: also return each row's bootstrap samples of the events ratio
            (``events_ratio_samples``, one per paired resample of the episodes).
        x: the axis: events (default) or payload (``payload_per_agent_per_s``; the
            "events" ratios are then ratios of numbers sent).
        cache: where each family's fronts under the resamples are kept between calls (they
            depend on the family's rows, the axis and the resamples, not on the policy: a
            report comparing many policies with one scenario's families builds them once).

    Returns:
        Rows with ``family``, ``family_rate`` (its events at the policy's error, NaN beyond
        the sweep), ``events_ratio`` and ``events_ratio_ci``, ``family_error`` (at the
        policy's rate), ``error_ratio`` and ``error_ratio_ci``, and ``events_where`` /
        ``error_where`` (``""`` or why the value is beyond the sweep).
    """
    fams = _families(points)
    if x != EVENTS:
        fams = {f: [p for p in ps if x in p] for f, ps in fams.items()}
        fams = {f: ps for f, ps in fams.items() if ps}
    paired = _Paired([point] + [p for ps in fams.values() for p in ps], seed=seed)
    r_p = paired.means(point, x)
    e_p = paired.means(point, "comm_error")
    n = r_p.size
    fronts = {fam: _front(members, x) for fam, members in fams.items()}
    boot = {}
    for fam, members in fams.items():
        key = (x, seed, n, *(id(p) for p in members))
        if cache is None or key not in cache:
            rates, errors = _fronts_by_resample(paired, members, x)
            fronts_k = [Front(rates[:, k], errors[:, k]) for k in range(n)]
            if cache is None:
                boot[fam] = fronts_k
                continue
            cache[key] = fronts_k
        boot[fam] = cache[key]
    rate_p, err_p = point[x], point["comm_error"]
    rows = []
    for fam in [*fams, "best"]:
        if fam == "best":
            if not any(f in fams for f in BEST_FAMILIES):
                continue
            f_rate, ev_where = _best(fronts, error=err_p)
            f_err, er_where = _best(fronts, rate=rate_p)
            ev = np.array([r_p[k] / _best({f: b[k] for f, b in boot.items()},
                                          error=e_p[k])[0] for k in range(n)])
            er = np.array([e_p[k] / _best({f: b[k] for f, b in boot.items()},
                                          rate=r_p[k])[0] for k in range(n)])
        else:
            front = fronts[fam]
            f_rate, ev_where = front.rate_at(err_p), front.where(error=err_p)
            f_err, er_where = front.error_at(rate_p), front.where(rate=rate_p)
            ev = np.array([r_p[k] / boot[fam][k].rate_at(e_p[k]) for k in range(n)])
            er = np.array([e_p[k] / boot[fam][k].error_at(r_p[k]) for k in range(n)])
        rows.append({
            "scenario": point["scenario"], "label": point["label"], "family": fam,
            "family_rate": f_rate, "events_ratio": rate_p / f_rate,
            "events_ratio_ci": percentile_interval(ev) if math.isfinite(f_rate) else None,
            "events_where": ev_where,
            "family_error": f_err, "error_ratio": err_p / f_err,
            "error_ratio_ci": percentile_interval(er) if math.isfinite(f_err) else None,
            "error_where": er_where,
            **({"events_ratio_samples": ev} if samples else {}),
        })
    return rows


class _PolicyTables:
    """Each policy row's :func:`compare_policy` (with samples) and :func:`j_table`, once.

    One report's per-policy sections and its :func:`seed_table` share them.
    """

    def __init__(self, points: Sequence[dict[str, Any]], scenarios: dict[str, Scenario],
                 seed: int = 0) -> None:
        self.scenarios, self.seed = scenarios, seed
        self.families: dict[str, list[dict[str, Any]]] = {}
        for p in points:
            if p["family"] != "learned":
                self.families.setdefault(p["scenario"], []).append(p)
        self._compare: dict[tuple[str, str], list[dict[str, Any]]] = {}
        self._j: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
        self._fronts: dict[tuple[Any, ...], list[Front]] = {}   # compare_policy's cache

    def compare(self, point: dict[str, Any]) -> list[dict[str, Any]]:
        key = (point["scenario"], point["label"])
        if key not in self._compare:
            self._compare[key] = compare_policy(point, self.families[point["scenario"]],
                                                seed=self.seed, samples=True,
                                                cache=self._fronts)
        return self._compare[key]

    def payload_ratio(self, point: dict[str, Any]) -> tuple[float, str]:
        """The policy's payload over the best family's at its ``comm_error`` (and where)."""
        if PAYLOAD not in point:
            return math.nan, "no payload"
        key = (point["scenario"], point["label"], PAYLOAD)
        if key not in self._compare:
            self._compare[key] = compare_policy(point, self.families[point["scenario"]],
                                                seed=self.seed, x=PAYLOAD, cache=self._fronts)
        best = next((c for c in self._compare[key] if c["family"] == "best"), None)
        return (math.nan, "no tuned family") if best is None else (best["events_ratio"],
                                                                   best["events_where"])

    def j(self, point: dict[str, Any], price: float) -> list[dict[str, Any]]:
        key = (point["scenario"], point["label"], float(price))
        if key not in self._j:
            sc = self.scenarios[point["scenario"]]
            self._j[key] = j_table(point, self.families[point["scenario"]], price,
                                   sc.length_scale, sc.dt, seed=self.seed)
        return self._j[key]


def seed_table(points: Sequence[dict[str, Any]], scenarios: dict[str, Scenario], *,
               seed: int = 0, tables: _PolicyTables | None = None) -> list[dict[str, Any]]:
    """The learned front over training seeds: one row per scenario, λ and training set.

    Policy rows with ``lambda`` and ``train_seed`` are grouped (``train_scenario`` too, when
    a sweep trains on several). Per group: the IQM over seeds of each seed's events ratio to
    the best tuned family at the seed's own ``comm_error``, with a 95 % stratified bootstrap
    interval (each resample draws the seeds with replacement and the held-out episodes, paired
    with the families'); the IQM of the payload ratio (the same on the payload axis, without
    an interval); the IQM of rate and ``comm_error`` (:func:`stratified_iqm_ci`); each
    seed's ``J_λ`` rank among the families tuned for λ; diverged episodes. A seed whose ratio is
    not a number (beyond a family's sweep) makes the group's ratio not a number, with the
    reason in ``where``. ``tables``: the report's shared comparisons (built here if ``None``).
    """
    tables = tables or _PolicyTables(points, scenarios, seed)

    groups: dict[tuple[str, float, str], list[dict[str, Any]]] = {}
    for p in points:
        if p["family"] == "learned" and p.get("lambda") is not None \
                and p.get("train_seed") is not None:
            key = (p["scenario"], float(p["lambda"]), str(p.get("train_scenario") or ""))
            groups.setdefault(key, []).append(p)
    rows = []
    for (name, lam, trained_on), members in sorted(groups.items()):
        members = sorted(members, key=lambda p: p["train_seed"])
        ratios, boots, wheres, ranks, payload = [], [], [], [], []
        for p in members:
            comp = tables.compare(p)
            best = next((c for c in comp if c["family"] == "best"), None)
            ratios.append(math.nan if best is None else best["events_ratio"])
            boots.append(np.full(N_RESAMPLES, math.nan) if best is None
                         else best["events_ratio_samples"])
            wheres.append("no tuned family" if best is None else best["events_where"])
            jt = tables.j(p, lam)
            ranks.append(next(r["rank"] for r in jt if r["who"] == "policy"))
            payload.append(tables.payload_ratio(p)[0])
        ok = all(math.isfinite(r) for r in ratios)
        ratio, ci = (iqm(ratios), None) if ok else (math.nan, None)
        if ok and len(members) > 1:
            rng = np.random.default_rng(seed)
            picks = rng.integers(0, len(members), size=(N_RESAMPLES, len(members)))
            stacked = np.stack(boots)   # (seeds, resamples)
            ci = percentile_interval(np.array([iqm(stacked[pick, r])
                                               for r, pick in enumerate(picks)]))
        rate, rate_ci = stratified_iqm_ci(
            [np.asarray(p["per_episode"]["events_per_agent_per_s"]) for p in members],
            seed=seed)
        err, err_ci = stratified_iqm_ci(
            [np.asarray(p["per_episode"]["comm_error"]) for p in members], seed=seed)
        rows.append({"scenario": name, "lambda": lam, "train_scenario": trained_on,
                     "seeds": [p["train_seed"] for p in members],
                     "events_ratio_vs_best": ratio, "events_ratio_vs_best_ci": ci,
                     "per_seed_ratio": ratios,
                     "payload_ratio_vs_best": (iqm(payload) if all(map(math.isfinite, payload))
                                               else math.nan),
                     "per_seed_payload_ratio": payload,
                     "where": "; ".join(dict.fromkeys(w for w in wheres if w)),
                     "rate_iqm": rate, "rate_iqm_ci": rate_ci,
                     "comm_error_iqm": err, "comm_error_iqm_ci": err_ci,
                     "j_ranks": ranks, "j_entries": len(jt),
                     "failed": {str(p["train_seed"]): p["failed"] for p in members
                                if p.get("failed")},
                     "diverged_episodes": sum(int(p.get("diverged_episodes") or 0)
                                              for p in members)})
    return rows


def family_table(points: Sequence[dict[str, Any]], box: tuple[float, float, float, float], *,
                 rates: Sequence[float] = REPORT_RATES, seed: int = 0, x: str = EVENTS
                 ) -> list[dict[str, Any]]:
    """Per family: hypervolume and ``comm_error`` at each of ``rates``, with 95 % intervals.

    ``x`` is the axis the fronts are read on: events (default) or payload
    (``payload_per_agent_per_s``; ``rates`` are then numbers sent per agent per second).

    Returns:
        Rows with ``family``, ``hypervolume``, ``hypervolume_ci`` and for each rate ``r``
        ``error_at_<r>``, ``error_at_<r>_ci`` and ``where_<r>``.
    """
    fams = _families(points)
    if not fams:
        return []
    paired = _Paired([p for ps in fams.values() for p in ps], seed=seed)
    fronts = {fam: _front(members, x) for fam, members in fams.items()}
    boot = {}
    for fam, members in fams.items():
        rs, es = _fronts_by_resample(paired, members, x)
        boot[fam] = [Front(rs[:, k], es[:, k]) for k in range(rs.shape[1])]
    rows = []
    for fam, front in fronts.items():
        row: dict[str, Any] = {"family": fam, "hypervolume": hypervolume(front, box),
                               "hypervolume_ci": percentile_interval(
                                   np.array([hypervolume(f, box) for f in boot[fam]])),
                               "_front": front}
        for r in rates:
            key = f"error_at_{r:g}"
            row[key] = front.error_at(r)
            row[key + "_ci"] = (percentile_interval(np.array([f.error_at(r)
                                                              for f in boot[fam]]))
                                if math.isfinite(row[key]) else None)
            row[f"where_{r:g}"] = front.where(rate=r)
        rows.append(row)
    tuned = [f for f in BEST_FAMILIES if f in fronts]
    if tuned:
        n = len(next(iter(boot.values())))

        def pooled(fs: dict[str, Front]) -> Front:
            # the union of the fronts: what dominates a region is a real rule's point
            return Front(np.concatenate([fs[f].rates for f in tuned]),
                         np.concatenate([fs[f].errors for f in tuned]))

        row = {"family": "best", "hypervolume": hypervolume(pooled(fronts), box),
               "hypervolume_ci": percentile_interval(np.array(
                   [hypervolume(pooled({f: boot[f][k] for f in tuned}), box)
                    for k in range(n)])), "_front": None}
        for r in rates:
            key = f"error_at_{r:g}"
            row[key], row[f"where_{r:g}"] = _best(fronts, rate=r)
            row[key + "_ci"] = (percentile_interval(np.array(
                [_best({f: b[k] for f, b in boot.items()}, rate=r)[0] for k in range(n)]))
                if math.isfinite(row[key]) else None)
        rows.append(row)
    return rows


def winners(table: Sequence[dict[str, Any]], rates: Sequence[float] = REPORT_RATES,
            families: Sequence[str] = BEST_FAMILIES + ("relative", "random")
            ) -> dict[str, str]:
    """The family with the lowest ``comm_error`` at each rate (``"none"`` if none reaches).

    A family whose densest point already has fewer events than the rate is at most its
    least error there (``error < X``, beyond its sweep): it wins if ``X`` is below every
    other family's value, and is then named with that bound.
    """
    out = {}
    for r in rates:
        key = f"error_at_{r:g}"
        cands = []
        for row in table:
            if row["family"] not in families:
                continue
            if math.isfinite(row[key]):
                cands.append((row[key], row["family"]))
            elif row.get("_front") is not None and r > row["_front"].rates.max():
                bound = float(row["_front"].errors.min())
                cands.append((bound, f"{row['family']} (error < {bound:.3g}, beyond its "
                                     "sweep)"))
        out[f"{r:g}"] = min(cands)[1] if cands else "none"
    return out


def j_table(point: dict[str, Any], points: Sequence[dict[str, Any]], price: float,
            length_scale: float, dt: float, *, seed: int = 0) -> list[dict[str, Any]]:
    """``J_λ`` of the policy and of each family's point tuned for ``price``, paired.

    A family whose tuning found nothing better than ``always`` for this λ is represented by
    ``always`` (``J = λ/dt``). Rows are sorted by ``J`` (rank 1 is best) and carry the
    difference ``J − J_policy`` with its 95 % interval (> 0: the policy is better).
    """
    fams = {f: ps for f, ps in _families(points).items() if f != "best"}
    always = [p for p in points if p["family"] == "always"]
    chosen = {}
    for fam, members in fams.items():
        tuned = [p for p in members if any(math.isclose(price, q) for q in p["tuned_for"])]
        chosen[fam] = tuned[0] if tuned else (always[0] if always else None)
    entries = {"policy": point, **{f: p for f, p in chosen.items() if p is not None}}
    paired = _Paired(list(entries.values()), seed=seed)

    def j_boot(p: dict[str, Any]) -> np.ndarray:
        return (paired.means(p, "comm_error") / length_scale
                + price * paired.means(p, "events_per_agent_per_s"))

    base = j_boot(point)
    rows = []
    for name, p in entries.items():
        j = p["comm_error"] / length_scale + price * p["events_per_agent_per_s"]
        rows.append({"who": name, "spec": p["spec"], "J": j,
                     "rate": p["events_per_agent_per_s"], "comm_error": p["comm_error"],
                     "minus_policy": j - (point["comm_error"] / length_scale
                                          + price * point["events_per_agent_per_s"]),
                     "minus_policy_ci": None if name == "policy" else
                     percentile_interval(j_boot(p) - base)})
    rows.sort(key=lambda row: row["J"])
    for k, row in enumerate(rows, start=1):
        row["rank"] = k
    return rows


# ------------------------------------------------------------------ report
def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return "n/a" if math.isnan(x) else f"{x:.{digits}g}"
    return str(x)


def _ci(value: float, ci: Sequence[float] | None, where: str = "") -> str:
    if where:
        return where
    if not math.isfinite(value):
        return "n/a"
    if ci is None:
        return f"{value:.3g}"
    return f"{value:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"


def _csv_row(p: dict[str, Any]) -> dict[str, Any]:
    ci = p.get("ci95") or {}
    ev, ce = ci.get("events_per_agent_per_s"), ci.get("comm_error")
    return {**{k: p.get(k) for k in CSV_FIELDS},
            "events_lo": ev[0] if ev else None, "events_hi": ev[1] if ev else None,
            "comm_error_lo": ce[0] if ce else None, "comm_error_hi": ce[1] if ce else None,
            "tuned_for": " ".join(f"{q:g}" for q in p.get("tuned_for") or [])}


def _plot_fronts(points: Sequence[dict[str, Any]], scenarios: dict[str, Scenario],
                 names: Sequence[str], path: Path, x: str, limits: dict[str, Any]) -> None:
    """One panel per scenario: the fronts against ``x`` (events or payload).

    With ``x = "limit"`` it draws each scenario's limit points over the families' fronts
    re-evaluated on the limit's own episodes.
    """
    # here: matplotlib (half a second) loads only when a figure is drawn
    from matplotlib.figure import Figure

    from etc_envs.experiments.plots import plot_pareto, save_figure

    cols = min(3, len(names))
    rows_n = math.ceil(len(names) / cols)
    fig = Figure(figsize=(5.8 * cols, 4.6 * rows_n), constrained_layout=True)
    axes = fig.subplots(rows_n, cols, squeeze=False).ravel()
    for ax in axes[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes, names, strict=False):
        sc = scenarios[name]
        box = hv_box(sc.dt, sc.length_scale)
        if x == "limit":
            lim = limits.get(name) or {}
            shown = [*lim.get("reference", []),
                     *({**p, "family": f"limit ({p.get('limit', 'clairvoyant')})"}
                       for p in lim.get("points", []))]
            key = EVENTS
        else:
            shown = [p for p in points if p["scenario"] == name and p["family"] != "always"
                     and not p.get("diverged_episodes") and x in p]
            key = x
        if not shown:
            ax.set_title(f"{name}: {(limits.get(name) or {}).get('skipped', 'no points')}",
                         fontsize=8)
            continue
        plot_pareto(ax, shown, x_key=key, y_key="comm_error", units=sc.units)
        if x == PAYLOAD:
            ax.set_xlabel("numbers sent per agent per second (1/s)")
        low = min([p["comm_error"] for p in shown if p["comm_error"] > 0] or [box[2]])
        ax.set_ylim(0.5 * min(low, box[2]), box[3])   # points above ℓ are off the plot
        what = (f"limit on {lim.get('episodes')} episodes of {lim.get('horizon'):g} s"
                if x == "limit" else f"points above {box[3]:g} {sc.units} not shown")
        ax.set_title(f"{name} ({what})", fontsize=9)
    save_figure(fig, path)


def _limit_cell(points: Sequence[dict[str, Any]]) -> str:
    """The verdict's limit cell: per limit (clairvoyant, causal), each λ's events ratio."""
    parts = []
    for kind in ("clairvoyant", "causal"):
        mine = [p for p in points if p.get("limit", "clairvoyant") == kind]
        if not mine:
            continue
        if all(p.get("same_as_clairvoyant") for p in mine):
            parts.append(f"{kind}: = clairvoyant (nothing random after the reset)")
            continue
        parts.append(f"{kind}: " + "; ".join(
            f"λ={p['price']:g}: " + _ci(p.get("events_ratio", math.nan),
                                        p.get("events_ratio_ci"), p.get("events_where", ""))
            for p in mine))
    return " / ".join(parts) or "n/a"


def _verdict(name: str, table: Sequence[dict[str, Any]], rates: Sequence[float],
             limit: dict[str, Any] | None, policies: Sequence[tuple[str, str]]) -> str:
    """One row of the verdict table (markdown)."""
    by_family = {row["family"]: row for row in table}
    best = by_family.get("best")
    cells = [name]
    for r in rates:
        key = f"error_at_{r:g}"
        if best is None:
            cells.append("n/a")
            continue
        who = [f for f in BEST_FAMILIES if f in by_family
               and math.isclose(by_family[f][key], best[key], rel_tol=1e-12)]
        value = _ci(best[key], best[key + "_ci"], best[f"where_{r:g}"])
        cells.append(f"{who[0]} {value}" if who and not best[f"where_{r:g}"] else value)
    if limit is None:
        cells.append("n/a")
    elif limit.get("skipped"):
        cells.append(limit["skipped"].split(" (")[0])
    else:
        cells.append(_limit_cell(limit["points"]))
    cells.append("; ".join(f"{label}: {ratio}" for label, ratio in policies) or "—")
    return "| " + " | ".join(cells) + " |"


def write_report(points: Sequence[dict[str, Any]], out_dir: str | Path,
                 scenarios: dict[str, Scenario], *, title: str = "etc-envs benchmark report",
                 notes: Iterable[str] = (), prices: Sequence[float] = (),
                 rates: Sequence[float] = REPORT_RATES,
                 limits: dict[str, dict[str, Any]] | None = None,
                 timing: dict[str, dict[str, float]] | None = None) -> Path:
    """Write ``pareto.csv``, the figures, ``comparison.json`` and ``report.md``.

    ``report.md`` opens with its verdict: one table, per scenario, of the best tuned family
    at each of ``rates`` (its comm_error and interval), the limit's events ratio to it and
    each policy's events ratio to it (per λ over training seeds for a sweep). Per-scenario
    sections follow (fronts against events and against payload, the tuner's search and
    time, the limit, each policy); every row with its per-episode values is in
    ``pareto.csv`` / the benchmark's ``points.json``.

    Args:
        points: family rows (:func:`etc_envs.experiments.tuning.tune_families`) and policy rows
            (``family="learned"``) of one or more scenarios.
        out_dir: folder (created).
        scenarios: the scenarios by name (their ``dt`` and length scale set the boxes).
        title: report title.
        notes: lines written under the title.
        prices: λ values for the J_λ tables of policy rows (a policy row's own ``price``
            is used when it has one).
        rates: rates of the per-family error table.
        limits: per scenario, :func:`etc_envs.experiments.limit.limit_rows` (or a dict with
            ``skipped``: why not).
        timing: per scenario, ``tuning_wall_s``, ``tuning_cpu_s`` and ``total_wall_s``.

    Returns:
        The path of ``report.md``.
    """
    limits, timing = dict(limits or {}), dict(timing or {})
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "pareto.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(_csv_row(p) for p in points)
    names = list(dict.fromkeys(p["scenario"] for p in points))
    _plot_fronts(points, scenarios, names, out / "pareto.png", EVENTS, limits)
    _plot_fronts(points, scenarios, names, out / "pareto_payload.png", PAYLOAD, limits)
    if any(lim.get("points") for lim in limits.values()):
        _plot_fronts(points, scenarios, names, out / "limit.png", "limit", limits)

    summary: dict[str, Any] = {}
    tables = _PolicyTables(points, scenarios)   # each policy compared once
    seeds = seed_table(points, scenarios, tables=tables)
    verdict, sections = [], []
    for name in names:
        sc = scenarios[name]
        pts = [p for p in points if p["scenario"] == name]
        fam_points = [p for p in pts if p["family"] not in ("learned", "limit")]
        box = hv_box(sc.dt, sc.length_scale)
        table = family_table(fam_points, box, rates=rates)
        with_payload = [p for p in fam_points if PAYLOAD in p]
        payload_table = family_table(with_payload, (1.0, 6.0 / sc.dt, box[2], box[3]),
                                     rates=PAYLOAD_RATES, x=PAYLOAD) if with_payload else []
        win = winners(table, rates)
        policy_cells = []
        scenario_seeds = [r for r in seeds if r["scenario"] == name]
        if scenario_seeds:   # a sweep: per λ over training seeds
            for r in scenario_seeds:
                failed = (f" **FAILED: {len(r['failed'])} of {len(r['seeds'])} seeds**"
                          if r["failed"] else "")
                policy_cells.append((f"learned λ={r['lambda']:g} (IQM of {len(r['seeds'])})",
                                     _ci(r["events_ratio_vs_best"], r["events_ratio_vs_best_ci"],
                                         "" if math.isfinite(r["events_ratio_vs_best"])
                                         else "not a number")
                                     + f" (payload {_fmt(r['payload_ratio_vs_best'], 3)})"
                                     + failed))
        else:
            for p in (q for q in pts if q["family"] == "learned"):
                best = next((c for c in tables.compare(p) if c["family"] == "best"), None)
                failed = f" **FAILED** ({p['failed']})" if p.get("failed") else ""
                payload = _fmt(tables.payload_ratio(p)[0], 3)
                policy_cells.append((p["label"], ("n/a" if best is None else _ci(
                    best["events_ratio"], best["events_ratio_ci"], best["events_where"]))
                    + f" (payload {payload})" + failed))
        verdict.append(_verdict(name, table, rates, limits.get(name), policy_cells))
        sections += _scenario_section(name, sc, pts, fam_points, table, payload_table, win,
                                      box, rates, limits.get(name), timing.get(name), tables,
                                      prices, summary, markdown_policies=not seeds)
    lines = [f"# {title}", "",
             "**Verdict.** Per scenario: the best tuned family at each rate (comm_error in "
             "the scenario's units, 95 % paired bootstrap interval over held-out episodes), "
             "the limits' events ratios to the best (centralised references, never "
             "competitors; < 1 is the room left below the best rule, on the limits' own "
             "episodes: the clairvoyant limit foresees the episode's noise and losses, the "
             "causal one rolls out on sampled futures), and each policy's events ratio to "
             "the best at its own comm_error (< 1: fewer events than the best analytic "
             "rule), with its payload ratio (numbers sent) beside it. Axis: events per "
             "agent per second.", "",
             "| scenario | " + " | ".join(f"best at {r:g} /s" for r in rates)
             + " | limits: events ratio to best | policies: events ratio to best |",
             "|---|" + "---|" * len(rates) + "---|---|", *verdict, "", *notes, "",
             "Metric: `comm_error`, the time-averaged ‖X − X_ideal‖_F of the followers from "
             "the same team broadcasting at every check over ideal links (0 for `always`), "
             "against events per agent per second (leader included) and, in a second table, "
             "against the payload (numbers sent per agent per second: 2 per position, 4 with "
             "the first-order hold's velocity). Every family is tuned: its search (a grid, "
             "then rounds of refinement around its front until a round 2× finer moves the "
             "front by at most the tolerance) runs on tuning seeds, the points of its tuning "
             "front (and its J_λ-best points) are evaluated on the held-out episodes every "
             "policy shares. Intervals: 95 % paired bootstrap over held-out episodes. "
             "'beyond the sweep' marks a value outside a family's swept range: it is never a "
             "number and never meets a target. `best` is, at each level, the best of the "
             f"tuned families ({', '.join(BEST_FAMILIES)}, where tuned), each on its own "
             "front; it is "
             "not a number when a family beyond its sweep could be better still. Every row "
             "with its per-episode values is in `pareto.csv` and `points.json`.", "",
             *sections]
    if seeds:
        lines += _seed_section(seeds)
        summary["seed_table"] = [dict(r) for r in seeds]
    lines += ["![fronts against events](pareto.png)", "",
              "![fronts against payload](pareto_payload.png)", ""]
    if (out / "limit.png").exists() and any(lim.get("points") for lim in limits.values()):
        lines += ["![the limit on its episodes](limit.png)", ""]
    write_json(out / "comparison.json", summary, indent=1)
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _scenario_section(name: str, sc: Scenario, pts: Sequence[dict[str, Any]],
                      fam_points: Sequence[dict[str, Any]], table: Sequence[dict[str, Any]],
                      payload_table: Sequence[dict[str, Any]], win: dict[str, str],
                      box: tuple[float, float, float, float], rates: Sequence[float],
                      limit: dict[str, Any] | None, timing: dict[str, float] | None,
                      tables: _PolicyTables, prices: Sequence[float],
                      summary: dict[str, Any], markdown_policies: bool = True) -> list[str]:
    """The report's section of one scenario (and its entry in ``summary``).

    With ``markdown_policies=False`` (a run over training seeds: per-λ summaries in the
    report) each policy's tables go to ``summary`` (``comparison.json``) only.
    """
    always = next((p for p in pts if p["family"] == "always"), None)
    diverged = sum(p.get("diverged_episodes", 0) for p in pts)
    grid_div = {p["family"]: p.get("grid_diverged", 0) for p in fam_points}
    lines = [f"## {name}", "",
             f"{pts[0]['episodes']} held-out episodes (seed {pts[0]['seed']}); "
             f"`always`: mean ‖δ‖ {_fmt(always['mean_disagreement']) if always else 'n/a'}"
             f" {sc.units}; diverged held-out episodes: {diverged}; diverged points on the "
             "tuning seeds (never chosen): "
             + ", ".join(f"{f} {n}" for f, n in grid_div.items() if f != "always") + ".",
             "", f"Hypervolume box: rate [{box[0]:g}, {box[1]:g}] /s, comm_error "
             f"[{box[2]:g}, {box[3]:g}] {sc.units} (log-log, share dominated).", "",
             "Axis: events per agent per second.", "",
             "| family | hypervolume | " + " | ".join(
                 f"comm_error at {r:g}/s" for r in rates) + " |",
             "|---|---|" + "---|" * len(rates)]
    for row in table:
        cells = [row["family"], _ci(row["hypervolume"], row["hypervolume_ci"])]
        cells += [_ci(row[f"error_at_{r:g}"], row[f"error_at_{r:g}_ci"],
                      row[f"where_{r:g}"]) for r in rates]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Lowest comm_error: " + ", ".join(
        f"at {r}/s **{f}**" for r, f in win.items()) + ". Hypervolumes are of the "
        "fronts' staircases (no interpolation); `best`'s is that of the tuned families' "
        "points pooled.", ""]
    if payload_table:
        lines += ["Axis: payload, numbers sent per agent per second.", "",
                  "| family | " + " | ".join(f"comm_error at {r:g} numbers/s"
                                            for r in PAYLOAD_RATES) + " |",
                  "|---|" + "---|" * len(PAYLOAD_RATES)]
        for row in payload_table:
            lines.append("| " + " | ".join([row["family"], *(
                _ci(row[f"error_at_{r:g}"], row[f"error_at_{r:g}_ci"], row[f"where_{r:g}"])
                for r in PAYLOAD_RATES)]) + " |")
        lines.append("")
    searches = {p["family"]: p["search"] for p in fam_points if p.get("search")}
    if searches:
        lines += ["Tuner: where each family's search comes from (**shipped**: the package's "
                  "tuned table for this scenario's fingerprint and these settings, its spot "
                  "check passed; **tuned now**: searched in this run, and why no table "
                  "served), points evaluated on the tuning seeds, refinement rounds, the "
                  "front's move in each round (in its well-conditioned direction), whether "
                  "the last round, 2× finer than the one before, moved it by at most the "
                  "tolerance, and the search's time (when it ran).", "",
                  "| family | source | points | rounds | moves (%) | converged | seconds |",
                  "|---|---|---|---|---|---|---|"]
        for fam, srch in searches.items():
            source = srch.get("source", "tuned now")
            if source == "shipped":
                source = f"shipped (`{srch.get('table', '')}`)"
            elif srch.get("reason"):
                source = f"tuned now ({srch['reason']})"
            lines.append(f"| {fam} | {source} | {srch['evaluations']} | {srch['rounds']} | "
                         + ", ".join(f"{100 * m:.1f}" for m in srch["shifts"])
                         + f" | {'yes' if srch['converged'] else 'NO'} "
                         f"(≤ {100 * srch['tolerance']:g} %) | {srch['seconds']:.0f} |")
        lines.append("")
    if timing:
        lines += [f"Time on this scenario: tuning {timing.get('tuning_wall_s', 0):.0f} s wall "
                  f"({timing.get('tuning_cpu_s', 0):.0f} s CPU); with the limit and the "
                  f"policies {timing.get('total_wall_s', 0):.0f} s wall.", ""]
    if limit and limit.get("skipped"):
        lines += [f"Limit: {limit['skipped']}.", ""]
    elif limit:
        lines += [f"Limits (centralised; `lookahead:{limit['lookahead']:g}` over the best "
                  f"family's J_λ-best point): clairvoyant (rolls out on the episode's own "
                  f"future: its noise and losses) and causal (on "
                  f"{limit.get('futures', 0)} sampled futures of every random draw, the same "
                  f"for every candidate decision), on the first {limit['episodes']} "
                  f"held-out episodes, {limit['horizon']:g} s long, against every tuned "
                  "family's front re-evaluated on those episodes; references, never `best`. "
                  "Where nothing is random after the reset the causal limit is the "
                  "clairvoyant one (the same decisions; not run twice). "
                  f"{limit['seconds']:.0f} s wall.", "",
                  "| limit | λ | base | events/agent/s | comm_error | events ratio to best | "
                  "base's ratio to best | CPU s |", "|---|---|---|---|---|---|---|---|"]
        for p in limit["points"]:
            kind = p.get("limit", "clairvoyant")
            kind += " (= clairvoyant)" if p.get("same_as_clairvoyant") else ""
            lines.append(f"| {kind} | {p['price']:g} | {p['base']['spec']} | "
                         f"{p['events_per_agent_per_s']:.3g} | {p['comm_error']:.3g} | "
                         + _ci(p.get("events_ratio", math.nan), p.get("events_ratio_ci"),
                               p.get("events_where", "")) + " | "
                         + _fmt(p.get("base_events_ratio"), 3) + f" | {p['cpu_seconds']:.0f} |")
        lines.append("")
    table_json = [{k: v for k, v in row.items() if k != "_front"} for row in table]
    payload_json = [{k: v for k, v in row.items() if k != "_front"} for row in payload_table]
    summary[name] = {"families": table_json, "families_by_payload": payload_json,
                     "winners": win, "search": searches, "timing": timing,
                     "limit": None if limit is None else {
                         k: v for k, v in limit.items() if k != "reference"},
                     "always_mean_disagreement": always and always["mean_disagreement"],
                     "policies": {}}
    learned = [q for q in pts if q["family"] == "learned"]
    if learned and not markdown_policies:
        lines += [f"{len(learned)} learned policies: per-λ summaries in the verdict and in "
                  "'Learned front over training seeds'; each policy's tables in "
                  "`comparison.json`.", ""]
    for p in learned:
        comp = [{k: v for k, v in c.items() if k != "events_ratio_samples"}
                for c in tables.compare(p)]
        policy_lines = [
            f"### {p['label']}: {p['events_per_agent_per_s']:.3g} events/agent/s, "
            f"comm_error {p['comm_error']:.3g} {sc.units}"
            + (f", {p['diverged_episodes']} diverged episodes"
               if p.get("diverged_episodes") else "")
            + (f" — **FAILED**: {p['failed']}" if p.get("failed") else ""), "",
            "Axis: events per agent per second.", "",
            "| family | its events at this comm_error | events ratio | its "
            "comm_error at this rate | comm_error ratio |", "|---|---|---|---|---|"]
        for c in comp:
            policy_lines.append("| " + " | ".join([
                c["family"], _fmt(c["family_rate"]) if not c["events_where"]
                else c["events_where"],
                _ci(c["events_ratio"], c["events_ratio_ci"], c["events_where"]),
                _fmt(c["family_error"]) if not c["error_where"] else c["error_where"],
                _ci(c["error_ratio"], c["error_ratio_ci"], c["error_where"])]) + " |")
        own = [p["price"]] if p.get("price") is not None else list(prices)
        js = {}
        for price in own:
            jt = tables.j(p, price)
            js[f"{price:g}"] = jt
            rank = next(r["rank"] for r in jt if r["who"] == "policy")
            policy_lines += [
                "", f"J_λ = comm_error/ℓ + λ·rate at λ = {price:g}: the policy ranks "
                f"{rank} of {len(jt)}.", "",
                "| rank | who | spec | J | J − J_policy |", "|---|---|---|---|---|"]
            for r in jt:
                policy_lines.append(
                    f"| {r['rank']} | {r['who']} | {r['spec']} | {r['J']:.4g} | "
                    + ("—" if r["who"] == "policy" else
                       _ci(r["minus_policy"], r["minus_policy_ci"])) + " |")
        policy_lines.append("")
        if markdown_policies:
            lines += policy_lines
        summary[name]["policies"][p["label"]] = {"compare": comp, "J": js}
    return lines


def _seed_section(seeds: Sequence[dict[str, Any]]) -> list[str]:
    """The report's table of the learned front over training seeds."""
    lines = ["## Learned front over training seeds", "",
             "Per scenario and λ: the interquartile mean (IQM) over training seeds of each "
             "seed's events ratio to the best tuned family at that seed's comm_error "
             "(< 1: fewer events than the best analytic rule for the same deviation), "
             "with a 95 % stratified bootstrap interval over seeds and held-out episodes; "
             "the same ratio on the payload axis (numbers sent, IQM); "
             "IQM rate and comm_error; each seed's J_λ rank among the families tuned for "
             "λ (1: best); the seeds whose policy *failed* (stopped communicating, let "
             "comm_error exceed the scenario's length scale, or diverged). Axis: events per "
             "agent per second.", "",
             "| scenario | λ | seeds | IQM events/agent/s | IQM comm_error | events ratio "
             "vs best (IQM) | per seed | payload ratio vs best (IQM) | J_λ ranks | failed |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in seeds:
        where = f" ({r['where']})" if r["where"] else ""
        lines.append("| " + " | ".join([
            r["scenario"] + (f" (trained on {r['train_scenario']})"
                             if r["train_scenario"] else ""),
            f"{r['lambda']:g}", str(len(r["seeds"])),
            _ci(r["rate_iqm"], r["rate_iqm_ci"]), _ci(r["comm_error_iqm"],
                                                      r["comm_error_iqm_ci"]),
            _ci(r["events_ratio_vs_best"], r["events_ratio_vs_best_ci"],
                "" if math.isfinite(r["events_ratio_vs_best"]) else "not a number"),
            ", ".join(_fmt(x, 3) for x in r["per_seed_ratio"]) + where,
            _fmt(r["payload_ratio_vs_best"], 3),
            ", ".join(f"{k}/{r['j_entries']}" for k in r["j_ranks"]),
            "; ".join(f"**seed {seed}: {why}**" for seed, why in r["failed"].items())
            or "0"]) + " |")
    return [*lines, ""]

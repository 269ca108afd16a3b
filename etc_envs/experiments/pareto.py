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

This module is the numbers (fronts, interpolation, ratios, hypervolumes, the paired
bootstraps and the tables of rows built from them); :mod:`etc_envs.experiments.report` writes
them out (markdown, CSV, matplotlib, ``comparison.json``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from etc_envs.checks import UsageError
from etc_envs.experiments.fronts import pareto_mask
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
           "j_table", "seed_table", "winners", "failure", "REPORT_RATES", "PAYLOAD_RATES",
           "BEYOND", "EVENTS", "PAYLOAD"]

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


def __getattr__(name: str) -> Any:
    # write_report moved to etc_envs.experiments.report (which imports this module); the
    # old name still resolves, on first use, for scripts that import it from here
    if name == "write_report":
        from etc_envs.experiments.report import write_report

        return write_report
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

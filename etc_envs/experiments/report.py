"""The benchmark's report: ``report.md``, ``pareto.csv``, the figures and ``comparison.json``.

:func:`write_report` turns the rows of a benchmark (or of a training run or a sweep) into
files: the verdict table and per-scenario sections in markdown, every row in
``pareto.csv``, the fronts drawn with matplotlib (loaded only to draw) and the summary's
tables in ``comparison.json`` (through :func:`etc_envs.checks.write_json`). The numbers
themselves (fronts, ratios, hypervolumes, the paired bootstraps) are
:mod:`etc_envs.experiments.pareto`'s; nothing here computes a front.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from etc_envs.checks import write_json
from etc_envs.experiments.pareto import (
    EVENTS,
    PAYLOAD,
    PAYLOAD_RATES,
    REPORT_RATES,
    _PolicyTables,
    family_table,
    hv_box,
    seed_table,
    winners,
)
from etc_envs.experiments.tuning import BEST_FAMILIES
from etc_envs.scenarios import Scenario

__all__ = ["write_report", "CSV_FIELDS"]

#: Columns of ``pareto.csv``.
CSV_FIELDS = ("scenario", "family", "spec", "label", "events_per_agent_per_s",
              "events_lo", "events_hi", "comm_error", "comm_error_lo", "comm_error_hi",
              "mean_disagreement", "excess_disagreement", "ideal_disagreement",
              "forced_events", "diverged_episodes", "episodes", "seed", "tuned_for",
              "tune_rate", "tune_error")


def _figure(x: Any, digits: int = 4) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, float):
        return "n/a" if math.isnan(x) else f"{x:.{digits}g}"
    return str(x)


def _ci(value: float | None, ci: Sequence[float] | None, where: str = "") -> str:
    if where:
        return where
    if value is None or not math.isfinite(value):   # None: a figure JSON kept as null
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
    """The verdict's limit cell: per limit (clairvoyant, causal, acks), each λ's events ratio."""
    parts = []
    for kind in ("clairvoyant", "causal", "acks"):
        mine = [p for p in points if p.get("limit", "clairvoyant") == kind]
        if not mine:
            continue
        if all(p.get("same_as_clairvoyant") for p in mine):
            parts.append(f"{kind}: = clairvoyant (nothing random after the reset)")
            continue
        parts.append(f"{kind}: " + "; ".join(f"λ={p['price']:g}: " + _limit_ratio(p)
                                             for p in mine))
    return " / ".join(parts) or "n/a"


def _limit_ratio(point: dict[str, Any]) -> str:
    """A limit point's events ratio; beyond the sweep, its comm_error ratio at its rate too."""
    said = _ci(point.get("events_ratio", math.nan), point.get("events_ratio_ci"),
               point.get("events_where", ""))
    error = point.get("error_ratio")
    if point.get("events_where") and error is not None and math.isfinite(error):
        said += " (comm_error " + _ci(error, point.get("error_ratio_ci")) + "× at its rate)"
    return said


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
                                     + f" (payload {_figure(r['payload_ratio_vs_best'], 3)})"
                                     + failed))
        else:
            for p in (q for q in pts if q["family"] == "learned"):
                best = next((c for c in tables.compare(p) if c["family"] == "best"), None)
                failed = f" **FAILED** ({p['failed']})" if p.get("failed") else ""
                payload = _figure(tables.payload_ratio(p)[0], 3)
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
             f"`always`: mean ‖δ‖ {_figure(always['mean_disagreement']) if always else 'n/a'}"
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
                  + ("On bursty links the acks limit is the causal one starting each future "
                     "from the links' state as the senders' acknowledgements tell it, not "
                     "the true one. " if any(p.get("limit") == "acks" for p in limit["points"])
                     else "")
                  +
                  f"{limit['seconds']:.0f} s wall.", "",
                  "| limit | λ | base | events/agent/s | comm_error | events ratio to best | "
                  "comm_error ratio to best at its rate | base's ratio to best | CPU s |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for p in limit["points"]:
            kind = p.get("limit", "clairvoyant")
            kind += " (= clairvoyant)" if p.get("same_as_clairvoyant") else ""
            lines.append(f"| {kind} | {p['price']:g} | {p['base']['spec']} | "
                         f"{p['events_per_agent_per_s']:.3g} | {p['comm_error']:.3g} | "
                         + _ci(p.get("events_ratio", math.nan), p.get("events_ratio_ci"),
                               p.get("events_where", "")) + " | "
                         + _ci(p.get("error_ratio"), p.get("error_ratio_ci"),
                               p.get("error_where", "")) + " | "
                         + _figure(p.get("base_events_ratio"), 3) + f" | {p['cpu_seconds']:.0f} |")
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
                c["family"], _figure(c["family_rate"]) if not c["events_where"]
                else c["events_where"],
                _ci(c["events_ratio"], c["events_ratio_ci"], c["events_where"]),
                _figure(c["family_error"]) if not c["error_where"] else c["error_where"],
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
            ", ".join(_figure(x, 3) for x in r["per_seed_ratio"]) + where,
            _figure(r["payload_ratio_vs_best"], 3),
            ", ".join(f"{k}/{r['j_entries']}" for k in r["j_ranks"]),
            "; ".join(f"**seed {seed}: {why}**" for seed, why in r["failed"].items())
            or "0"]) + " |")
    return [*lines, ""]

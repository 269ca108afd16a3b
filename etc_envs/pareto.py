"""Pareto fronts of trigger families (events per agent per second vs mean disagreement).

:func:`baseline_points` sweeps the analytic families on held-out seeds; :func:`compare`
reads, for each learned point, the rate each baseline family needs for the same mean
disagreement (interpolated on its front); :func:`write_report` writes ``pareto.csv``,
``pareto.png`` and ``report.md``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from baselines.spec import parse_policy
from etc_envs.metrics import evaluate, interpolate_rate, pareto_mask
from etc_envs.scenarios import Scenario

__all__ = ["baseline_specs", "baseline_points", "evaluate_point", "compare", "write_report",
           "CSV_FIELDS"]

CSV_FIELDS = ("scenario", "family", "spec", "label", "events_per_agent_per_s",
              "mean_disagreement", "final_disagreement", "forced_events", "bound_violations",
              "episodes", "seed")


def baseline_specs(scenario: Scenario, quick: bool = False) -> dict[str, list[str]]:
    """Policy specs of each baseline family's sweep for a scenario.

    ``always`` is the common limit of every family. ETC scales both ``c0`` and ``c1`` of the
    scenario's paper threshold; periodic sweeps periods from two steps (one step is ``always``)
    to the longest that stays stable on the simulation graphs; relative sweeps σ; random-skip
    sweeps the skip probability.
    """
    c0, c1 = scenario.c0, scenario.c1
    scales = [0.5, 1, 4, 16] if quick else [0.25, 0.5, 1, 2, 4, 8, 16, 32, 64]
    periods_steps = [2, 4, 16] if quick else [2, 4, 8, 16, 24, 32]
    sigmas = [0.01, 0.1] if quick else [0.003, 0.01, 0.03, 0.1, 0.2]
    skips = [0.5, 0.9] if quick else [0.5, 0.8, 0.9, 0.95, 0.98]
    return {
        "always": ["always"],
        "etc": [f"etc:c0={c0 * s:g},c1={c1 * s:g}" for s in scales],
        "periodic": [f"periodic:{k * scenario.dt:g}" for k in periods_steps],
        "relative": [f"relative:{s:g}" for s in sigmas],
        "random": [f"random:{p:g}" for p in skips],
    }


def evaluate_point(scenario: Scenario, family: str, spec: str, *, episodes: int, seed: int,
                   label: str | None = None, safety_threshold: float | None = None
                   ) -> dict[str, Any]:
    """Evaluate one policy spec and return its CSV row."""
    res = evaluate(scenario, parse_policy(spec), episodes=episodes, seed=seed,
                   safety_threshold=safety_threshold)
    return {"scenario": scenario.name, "family": family, "spec": spec,
            "label": label or spec, "events_per_agent_per_s": res["events_per_agent_per_s"],
            "mean_disagreement": res["mean_disagreement"],
            "final_disagreement": res["final_disagreement"],
            "forced_events": res["forced_events"], "bound_violations": res["bound_violations"],
            "episodes": episodes, "seed": seed}


def baseline_points(scenario: Scenario, *, episodes: int, seed: int, quick: bool = False,
                    progress: bool = False) -> list[dict[str, Any]]:
    """Evaluate every baseline family's sweep on ``episodes`` held-out episodes."""
    jobs = [(fam, spec) for fam, specs in baseline_specs(scenario, quick).items()
            for spec in specs]
    if progress:
        from tqdm.auto import tqdm

        jobs = tqdm(jobs, desc=f"baselines on {scenario.name}", unit="policy")
    return [evaluate_point(scenario, fam, spec, episodes=episodes, seed=seed)
            for fam, spec in jobs]


def _finite(row: dict[str, Any]) -> bool:
    return math.isfinite(row["mean_disagreement"]) and row["mean_disagreement"] < 1e6


def compare(points: Sequence[dict[str, Any]], learned_family: str = "learned"
            ) -> list[dict[str, Any]]:
    """For each learned point, each baseline family's rate at the same disagreement.

    Every baseline family tends to ``always`` (broadcast at every check) in its limit (ETC
    and relative thresholds → 0, skip probability → 0, period → dt), so the ``always`` point
    closes each family's front. A learned point with less disagreement than every point of a
    family's front (``always`` included) is out of that family's reach: its rate there is
    ``inf`` and the ratio 0. A point with more disagreement than a family's sparsest front
    point is dominated by it: the family needs at most that point's rate (``<family>_bound``
    is ``"≤"``, and the ratio is then a lower bound).

    Returns rows with ``scenario``, ``label``, the learned ``rate`` and ``disagreement``, and
    per family ``<family>_rate``, ``<family>_ratio`` = learned rate / family rate and
    ``<family>_bound`` (``""`` or ``"≤"``).
    """
    rows = []
    skip = {learned_family, "always"}
    families = sorted({q["family"] for q in points} - skip)
    for p in points:
        if p["family"] != learned_family:
            continue
        row: dict[str, Any] = {"scenario": p["scenario"], "label": p["label"],
                               "rate": p["events_per_agent_per_s"],
                               "disagreement": p["mean_disagreement"]}
        same = [q for q in points if q["scenario"] == p["scenario"] and _finite(q)]
        limit = [q for q in same if q["family"] == "always"]
        for fam in families:
            own = [q for q in same if q["family"] == fam]
            front = own + limit
            rates = np.array([q["events_per_agent_per_s"] for q in front])
            dis = np.array([q["mean_disagreement"] for q in front])
            bound = ""
            if not own:
                rate = math.nan
            elif p["mean_disagreement"] < dis.min():
                rate = math.inf
            elif p["mean_disagreement"] > dis[pareto_mask(rates, dis)].max():
                # the family's sparsest front point already does better: it needs at most that
                bound = "≤"
                rate = float(rates[pareto_mask(rates, dis)].min())
            else:
                rate = interpolate_rate(rates, dis, p["mean_disagreement"])
            row[f"{fam}_rate"] = rate
            row[f"{fam}_ratio"] = p["events_per_agent_per_s"] / rate if rate > 0 else math.nan
            row[f"{fam}_bound"] = bound
        rows.append(row)
    return rows


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        if math.isinf(x):
            return "unreachable"
        return "n/a" if math.isnan(x) else f"{x:.4g}"
    return str(x)


def write_report(points: Sequence[dict[str, Any]], out_dir: str | Path, *,
                 title: str = "etc-envs Pareto report", notes: Iterable[str] = ()) -> Path:
    """Write ``pareto.csv``, ``pareto.png`` (one panel per scenario) and ``report.md``.

    Returns:
        The path of ``report.md``.
    """
    from matplotlib.figure import Figure

    from etc_envs.plots import plot_pareto, save_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "pareto.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(points)
    scenarios = list(dict.fromkeys(p["scenario"] for p in points))
    fig = Figure(figsize=(5.5 * len(scenarios), 4.5), constrained_layout=True)
    axes = fig.subplots(1, len(scenarios), squeeze=False)[0]
    for ax, name in zip(axes, scenarios, strict=True):
        plot_pareto(ax, [p for p in points if p["scenario"] == name and _finite(p)])
        ax.set_title(name)
    save_figure(fig, out / "pareto.png")
    rows = compare(points)
    lines = [f"# {title}", "", *notes, "",
             "Held-out evaluation: events per agent per second (leader included) against the "
             "time-averaged ‖δ(t)‖_F. For each learned point, the rate each baseline family "
             "needs for the same mean disagreement, interpolated log-log on its Pareto front "
             "(unreachable: less than any point of the family reaches, broadcasting at every check "
             "included, the common limit of every family; ≤: more than the family's sparsest "
             "point, which then does better with that many events), and the ratio learned / "
             "baseline.", ""]
    if rows:
        fams = [k[:-5] for k in rows[0] if k.endswith("_rate") and k != "rate"]
        head = ["scenario", "policy", "rate", "mean disagreement"]
        head += [f"{f} rate" for f in fams] + [f"ratio vs {f}" for f in fams]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in rows:
            cells = [_fmt(c) for c in (r["scenario"], r["label"], r["rate"], r["disagreement"])]
            cells += [r[f"{f}_bound"] + _fmt(r[f"{f}_rate"]) for f in fams]
            cells += [("≥" if r[f"{f}_bound"] else "") + _fmt(r[f"{f}_ratio"]) for f in fams]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## All points", "", "| scenario | family | policy | rate | mean disagreement "
              "| forced | bound violations |", "|---|---|---|---|---|---|---|"]
    for p in points:
        lines.append("| " + " | ".join(_fmt(p[k]) for k in (
            "scenario", "family", "label", "events_per_agent_per_s", "mean_disagreement",
            "forced_events", "bound_violations")) + " |")
    lines += ["", "![Pareto fronts](pareto.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path

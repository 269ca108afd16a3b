"""Robustness of triggers to lossy, delayed links: a loss × delay grid per scenario.

``python -m etc_envs robustness --out DIR`` evaluates the paper trigger, periodic
broadcasting and (when shipped) the pretrained learned policy on every combination of packet
loss and message delay, and writes ``robustness.csv``, ``robustness.md`` and
``robustness.png``. A learned threshold policy runs on its zip's base rule for each scenario
(or the ``base`` given); where it holds none, its cells are left out and the report says so
(:func:`missing_bases`).
"""

from __future__ import annotations

import csv
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

from etc_envs.baselines.learned import PRETRAINED, pretrained_config
from etc_envs.baselines.spec import parse_policy
from etc_envs.experiments.metrics import evaluate
from etc_envs.scenarios import make_scenario

__all__ = ["default_policies", "missing_bases", "robustness_rows", "write_robustness"]

FIELDS = ("scenario", "policy", "loss", "delay", "mean_disagreement", "final_disagreement",
          "events_per_agent_per_s", "messages_sent", "messages_dropped", "bound_violations")


def default_policies(periodic: float = 0.05) -> dict[str, tuple[str, float | None]]:
    """Label → (policy spec, safety cap): ``etc``, ``periodic`` and the pretrained policy.

    The periodic period defaults to 50 ms: longer periods make the sampled loop unstable on
    the paper's simulation graphs even without faults (README, "Reproducing the paper").
    """
    policies: dict[str, tuple[str, float | None]] = {
        "etc": ("etc", None), f"periodic:{periodic:g}": (f"periodic:{periodic:g}", None)}
    if PRETRAINED.is_file():
        policies["learned (pretrained)"] = (str(PRETRAINED),
                                            pretrained_config().get("safety_threshold"))
    return policies


def _parse(spec: str, trust_policy_file: bool) -> Any:
    return parse_policy(spec, trust=True) if trust_policy_file else parse_policy(spec)


def missing_bases(scenarios: Sequence[str], policies: dict[str, tuple[str, float | None]], *,
                  base: str | None = None, trust_policy_file: bool = False
                  ) -> list[tuple[str, str]]:
    """The (scenario, label) pairs whose learned threshold policy holds no base rule there.

    A threshold policy scales a base rule tuned for the scenario (its zip's ``bases``); with
    ``base`` given every scenario has one, so the list is empty.

    Raises:
        ValueError: ``base`` is not a rule with a threshold (``predictive`` or ``mixed``).
    """
    missing = []
    for label, (spec, _) in policies.items():
        policy = _parse(spec, trust_policy_file)
        if not getattr(policy, "continuous", False):
            continue
        if base is not None:
            policy.for_scenario(scenarios[0], base=base)   # a bad base: one error, up front
            continue
        missing += [(name, label) for name in scenarios
                    if policy.base is None and name not in policy.bases]
    return missing


def robustness_rows(scenarios: Sequence[str], policies: dict[str, tuple[str, float | None]],
                    losses: Sequence[float] = (0.0, 0.1, 0.3),
                    delays: Sequence[int] = (0, 1, 3), *, episodes: int = 4, seed: int = 0,
                    horizon: float | None = None, progress: bool = False,
                    trust_policy_file: bool = False, base: str | None = None,
                    skip: Collection[tuple[str, str]] = ()) -> list[dict[str, Any]]:
    """Evaluate every (scenario, policy, loss, delay) combination on the same seeds.

    Args:
        scenarios: registered scenario names.
        policies: label → (policy spec, safety cap), as :func:`default_policies` gives.
        losses: packet-loss probabilities of the grid.
        delays: message delays of the grid, in steps of each scenario's dt.
        episodes: episodes per cell.
        seed: the seed of every cell (the same episodes for every policy).
        horizon: episode length in seconds (default: each scenario's).
        progress: show a progress bar.
        trust_policy_file: passed on to :func:`etc_envs.baselines.spec.parse_policy` as
            ``trust=True`` (only when set) for the policies given as model files.
        base: the base rule (a policy spec) of every learned threshold policy, instead of its
            zip's rule for each scenario.
        skip: (scenario, label) pairs left out, e.g. :func:`missing_bases`.

    Returns:
        One row per cell with the :data:`FIELDS`.

    Raises:
        ValueError: a learned threshold policy holds no base rule for a scenario not skipped.
    """
    jobs = [(s, label, loss, delay) for s in scenarios for label in policies
            for loss in losses for delay in delays if (s, label) not in skip]
    if progress:
        from tqdm.auto import tqdm

        jobs = tqdm(jobs, desc="robustness", unit="run")
    rows = []
    for name, label, loss, delay in jobs:
        spec, cap = policies[label]
        scenario = make_scenario(name, horizon=horizon).with_links(loss=loss, delay=delay)
        policy = _parse(spec, trust_policy_file)
        if base is not None and getattr(policy, "continuous", False):
            policy = policy.for_scenario(scenario, base=base)
        res = evaluate(scenario, policy, episodes=episodes, seed=seed, safety_threshold=cap)
        rows.append({"scenario": name, "policy": label, "loss": loss, "delay": delay,
                     **{k: res[k] for k in FIELDS[4:]}})
    return rows


def write_robustness(rows: Sequence[dict[str, Any]], out_dir: str | Path,
                     skipped: Sequence[tuple[str, str]] = ()) -> Path:
    """Write ``robustness.csv``, ``robustness.md`` (one table per scenario) and a plot.

    ``skipped`` (scenario, label) pairs are named under their scenario's table as left out
    for want of a base rule.
    """
    # here: matplotlib (half a second) loads only when a figure is drawn
    from matplotlib.figure import Figure

    from etc_envs.experiments.plots import save_figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "robustness.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    lines = ["# Robustness to packet loss and delay", "",
             "Mean disagreement ‖δ‖ (time average) / events per agent per second, same seeds "
             "for every cell. Delay is in steps of the scenario's dt. The valid bound assumes "
             "ideal links, so bound violations under faults are expected.", ""]
    fig = Figure(figsize=(5.5 * len(scenarios), 4.2), constrained_layout=True)
    axes = fig.subplots(1, len(scenarios), squeeze=False)[0]
    for ax, name in zip(axes, scenarios, strict=True):
        sub = [r for r in rows if r["scenario"] == name]
        delays = sorted({r["delay"] for r in sub})
        lines += [f"## {name}", "", "| policy | loss | " + " | ".join(
            f"delay {d}" for d in delays) + " |", "|---|---|" + "---|" * len(delays)]
        for label in dict.fromkeys(r["policy"] for r in sub):
            for loss in sorted({r["loss"] for r in sub}):
                cells = {r["delay"]: r for r in sub if r["policy"] == label
                         and r["loss"] == loss}
                lines.append(f"| {label} | {loss:g} | " + " | ".join(
                    f"{cells[d]['mean_disagreement']:.4g} / "
                    f"{cells[d]['events_per_agent_per_s']:.3g}" for d in delays) + " |")
            mine = [r for r in sub if r["policy"] == label]
            ax.plot([f"{r['loss']:g}/{r['delay']}" for r in mine],
                    [r["mean_disagreement"] for r in mine], marker="o", label=label)
        lines += [f"{label} is left out here: it scales a base rule's threshold and holds none "
                  f"for {name} (give one with --base SPEC)." for sname, label in skipped
                  if sname == name]
        lines.append("")
        ax.set_yscale("log")
        ax.set_xlabel("loss / delay (steps)")
        ax.set_ylabel("mean disagreement")
        ax.set_title(name)
        ax.tick_params(axis="x", rotation=60)
        ax.legend()
    save_figure(fig, out / "robustness.png")
    path = out / "robustness.md"
    path.write_text("\n".join(lines))
    return path

"""Room a causal trigger could take: the best tuned rule, the causal and the clairvoyant limit.

A script, not a test (issue 27, item 2). For each candidate task (a registered scenario, or
``paper-sim-all`` with one option of the model changed) it tunes every family of
``TUNED_FAMILIES`` (a registered scenario reads the shipped tables; a changed one is tuned
now: its fingerprint differs), evaluates them on held-out episodes and runs both limits
(:mod:`etc_envs.experiments.limit`) on the first held-out episodes, then prints per task
the best rule at 5, 10 and 20 events/agent/s and each limit's events ratio to the best
front at its comm_error, with its 95 % paired interval. A causal ratio at most 0.75 is room
a causal (but centralised) trigger reaches; a clairvoyant ratio alone is not.

    python studies/causal_room.py                        # the two leads of issue 27
    python studies/causal_room.py --task noisy-team --out /tmp/room
    python studies/causal_room.py --task "paper-sim-all:loss=0.3" --futures 8
    python studies/causal_room.py --task "paper-sim-all:capacity=2" --out /tmp/room/cap2
    python studies/causal_room.py --task "paper-sim-all:position_noise=0.001" \
        --families tuned,filtered --out /tmp/room_filtered

``--families`` adds opt-in families (:data:`~etc_envs.experiments.tuning.
ENGINEERED_FAMILIES`, e.g. ``filtered``): they are tuned with the rest, count in the best
front and may give the limit its base (a room that a better rule takes is no room), and the
table says beside each task what the best of the default families alone gives at the same
rates (``without``).

Each task writes a full benchmark report under ``--out/<task>/``. It takes long: about
6 CPU-minutes of tuning and ``(1 + K)·2`` limit points of ~30 CPU-s each per task.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from etc_envs.experiments.benchmark import run_benchmark  # noqa: E402
from etc_envs.experiments.tuning import (  # noqa: E402
    ENGINEERED_FAMILIES,
    FAMILIES,
    TUNED_FAMILIES,
)
from etc_envs.scenarios import Scenario, make_scenario  # noqa: E402

#: The two leads of issue 27 (a prototype's causal rollout found room on both).
LEADS = ("paper-sim-all:position_noise=0.001", "paper-sim-all:loss=0.3")
#: Options a task may change, and where they go (``capacity`` and ``contention``: the shared
#: channel of :mod:`etc_envs.sim.channel`, e.g. ``paper-sim-all:capacity=2,contention=queue``).
_LINK_OPTIONS = ("loss", "delay", "capacity", "contention", "burst_enter", "burst_exit",
                 "burst_loss")
#: Link options that are integers, and those that are words; the rest are numbers.
_INT_OPTIONS = ("delay", "capacity")
_WORD_OPTIONS = ("contention",)
_PARAM_OPTIONS = ("position_noise", "motion_noise")


def task_scenario(task: str) -> Scenario:
    """``NAME[:KEY=VALUE,...]``: a registered scenario with link or noise options changed.

    Raises:
        ValueError: an unknown option or a value that is not a number.
    """
    name, _, opts = task.partition(":")
    sc = make_scenario(name)
    links, params = {}, {}
    for item in filter(None, (o.strip() for o in opts.split(","))):
        key, eq, value = item.partition("=")
        if not eq or key not in _LINK_OPTIONS + _PARAM_OPTIONS:
            raise ValueError(f"bad option {item!r}: KEY=VALUE with KEY one of "
                             f"{', '.join(_LINK_OPTIONS + _PARAM_OPTIONS)}")
        target = links if key in _LINK_OPTIONS else params
        if key in _WORD_OPTIONS:
            target[key] = value.strip()
        else:
            target[key] = int(value) if key in _INT_OPTIONS else float(value)
    if links:
        sc = sc.with_links(**links)
    if params:
        sc = sc.with_params(**params)
    return replace(sc, name=task.replace(":", "+").replace("=", "-").replace(",", "+"))


def parse_families(text: str) -> tuple[str, ...]:
    """``--families``: comma-separated names; ``tuned`` stands for every TUNED_FAMILIES member.

    Raises:
        ValueError: an unknown family, or none.
    """
    known = FAMILIES + ENGINEERED_FAMILIES
    out: list[str] = []
    for name in filter(None, (t.strip() for t in text.split(","))):
        if name == "tuned":
            out += TUNED_FAMILIES
        elif name in known:
            out.append(name)
        else:
            raise ValueError(f"unknown family {name!r}; choose from tuned, "
                             f"{', '.join(known)}")
    if not out:
        raise ValueError("--families names no family")
    return tuple(dict.fromkeys(out))


def best_of(summary: dict, families: Sequence[str], rate: float) -> float:
    """The least comm_error at ``rate`` among ``families``' own fronts (NaN: none reads it)."""
    values = [row.get(f"error_at_{rate:g}", math.nan) for row in summary["families"]
              if row["family"] in families]
    values = [v for v in values if v is not None and math.isfinite(v)]
    return min(values) if values else math.nan


def main(argv: list[str] | None = None) -> int:
    """Run every task and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", action="append", default=[],
                        help="NAME[:KEY=VALUE,...] (repeatable; default: the two leads)")
    parser.add_argument("--out", default="causal_room", help="folder of the reports")
    parser.add_argument("--episodes", type=int, default=32, help="held-out episodes")
    parser.add_argument("--futures", type=int, default=4, help="the causal limit's K")
    parser.add_argument("--limit-episodes", type=int, default=4)
    parser.add_argument("--quick", action="store_true", help="short grids (a smoke run)")
    parser.add_argument("--horizon", type=float, default=None, help="episode length (s)")
    parser.add_argument("--families", default="tuned",
                        help="comma-separated families to tune ('tuned': "
                             f"{','.join(TUNED_FAMILIES)}; opt-in: "
                             f"{','.join(ENGINEERED_FAMILIES)}); default: tuned")
    args = parser.parse_args(argv)
    try:
        families = parse_families(args.families)
    except ValueError as exc:
        parser.error(str(exc))
    extra = [f for f in families if f in ENGINEERED_FAMILIES]
    rows = []
    for task in args.task or LEADS:
        sc = task_scenario(task)
        if args.horizon:
            sc = sc.with_horizon(args.horizon)
        t0, c0 = time.time(), time.process_time()
        out = Path(args.out) / sc.name
        # the best front and the limit's base range over the opt-in families tuned here too
        # (tuning.BEST_FAMILIES)
        run_benchmark([sc], out, families=families, eval_episodes=args.episodes,
                      limit=True, limit_episodes=args.limit_episodes,
                      limit_futures=args.futures, progress=True, quick=args.quick,
                      title=f"etc-envs: room on {task}")
        summary = json.loads((out / "comparison.json").read_text())[sc.name]
        best = next(r for r in summary["families"] if r["family"] == "best")
        without = {r: best_of(summary, TUNED_FAMILIES, r) for r in (5, 10, 20)}
        rows.append((task, best, without, summary["limit"]["points"],
                     time.process_time() - c0, time.time() - t0))
    over = "+".join(["best", *extra])
    print(f"\ntask | {over} at 5 / 10 / 20 events/agent/s"
          f"{' (without ' + ','.join(extra) + ')' if extra else ''} | limit: λ: base: events "
          "ratio [95 %] | CPU s | wall s")
    for task, best, without, points, cpu, wall in rows:
        at = " / ".join(f"{_num(best.get(f'error_at_{r:g}')):.3g}" for r in (5, 10, 20))
        if extra:
            at += " (" + " / ".join(f"{without[r]:.3g}" for r in (5, 10, 20)) + ")"
        lim = "; ".join(
            f"{p['limit']}{' (= clairvoyant)' if p.get('same_as_clairvoyant') else ''} "
            f"λ={p['price']:g}: {p.get('base', {}).get('family', '?')}: "
            f"{_ratio(p)}" for p in points)
        print(f"{task} | {at} | {lim} | {cpu:.0f} | {wall:.0f}")
    return 0


def _num(value: float | None) -> float:
    """A value of the report (``None``: no value, e.g. a rate the front does not reach)."""
    return math.nan if value is None else float(value)


def _ci(ci: list[float] | None) -> str:
    return "[n/a]" if ci is None else f"[{ci[0]:.3g}, {ci[1]:.3g}]"


def _ratio(point: dict) -> str:
    """A limit point's events ratio with its interval, or why it has none (beyond the sweep),
    and its comm_error ratio to the best front at its rate (the well-conditioned reading
    where that front is flat)."""
    ratio = _num(point.get("events_ratio"))
    if not math.isfinite(ratio):
        where = point.get("events_where") or "no ratio"
        said = f"{where} ({point['events_per_agent_per_s']:.3g} events/agent/s, comm_error " \
               f"{point['comm_error']:.3g})"
    else:
        said = f"{ratio:.3g} {_ci(point.get('events_ratio_ci'))}"
    error = _num(point.get("error_ratio"))
    if math.isfinite(error):
        said += f", comm_error {error:.3g}× {_ci(point.get('error_ratio_ci'))} at its rate"
    return said


if __name__ == "__main__":
    raise SystemExit(main())

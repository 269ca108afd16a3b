"""Learners with the information the room needs: do they take any of the causal room?

A script, not a test. On ``noisy-sensing`` at λ = 1e-4 (``--scenario``,
``--price``), where the causal limit needs 0.537× the best rule's events (``--room``;
``studies/causal_room.py --task noisy-sensing --families tuned,filtered`` measured it), it
trains three learners on the residual threshold action over the tuner's base rule
(``train.py --action threshold --base best``):

* ``ppo``: PPO on the default observation;
* ``ppo+feedback``: PPO on ``--observation feedback`` (the channel's feedback appended);
* ``recurrent+feedback``: sb3-contrib's RecurrentPPO (``--algo recurrent-ppo``) on it;

each with ``--train-seeds`` seeds of ``--total-timesteps`` agent-steps (``--no-limit``: the
limit is measured once already). Then one benchmark on ``--episodes`` held-out episodes puts
every seed's *kept* policy (the paired selection's choice on the tuning seeds, which may be
the start, the base rule itself) and its *last* snapshot (what the training reached, kept or
not) beside every tuned family **and** the engineered ones of ``--extra-families``
(``filtered``, the best rule here; ``resend`` on ``bursty-team``), and reads each
one's events ratio to the best front at its comm_error, with its 95 % paired interval, and
to the front of its base rule's family (``--base-family``): a learned point can sit nearer
the best front than its start only by moving along its own family's front (where the best
rule's lead is smaller), and the second ratio tells that from a better trigger.

It prints the verdict first: per learner, the IQM over seeds of the kept and of the last
snapshots' ratios (with a 95 % bootstrap interval over the seeds), and the share of the room
``(1 − ratio) / (1 − room)`` they take; then each seed's lines. Usage::

    python studies/learners_room.py --total-timesteps 250000 --train-seeds 5 --out /tmp/room
    python studies/learners_room.py --scenario bursty-team --price 1e-3 --room 0.573 \
        --extra-families resend --base-family resend

``--room-error E`` also reads every point at equal rate (its comm_error ratio to the best
front at its rate) against a limit's comm_error ratio ``E``: on a front that is flat
(``bursty-team`` below 0.0185, where no rule gets at any rate) the events ratio is beyond
the sweep or ill-conditioned, and this reading is the one to trust.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from etc_envs.experiments.benchmark import run_benchmark  # noqa: E402
from etc_envs.experiments.stats import iqm, stratified_iqm_ci  # noqa: E402
from etc_envs.experiments.tuning import ENGINEERED_FAMILIES, FAMILIES  # noqa: E402
from etc_envs.scenarios import make_scenario  # noqa: E402

LEARNERS = {
    "ppo": [],
    "ppo+feedback": ["--observation", "feedback"],
    "recurrent+feedback": ["--algo", "recurrent-ppo", "--observation", "feedback"],
}
#: The causal limit's events ratio to the best rule on noisy-sensing at λ = 1e-4.
ROOM = 0.537


def children_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def train(name: str, args: argparse.Namespace) -> dict:
    """One learner's ``train.py`` run: its folder, CPU time and its selection's lines."""
    cmd = [sys.executable, str(ROOT / "train.py"), "--exp-name", name.replace("+", "_"),
           "--scenarios", args.scenario, "--eval-scenarios", args.scenario,
           "--lambdas", str(args.price), "--train-seeds", str(args.train_seeds),
           "--total-timesteps", str(args.total_timesteps), "--action", "threshold",
           "--base", "best", "--eval-episodes", "2", "--no-limit",
           "--out", str(Path(args.out) / name), "--no-progress", *LEARNERS[name]]
    before = children_cpu()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    cpu = children_cpu() - before
    if proc.returncode:
        raise SystemExit(f"{name}: train.py exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    run_dir = Path(re.search(r"^run directory: (.+)$", proc.stdout, re.M).group(1))
    kept = re.findall(r"kept the policy at (\d+) agent-steps", proc.stdout)
    return {"dir": run_dir, "cpu": cpu, "stdout": proc.stdout, "kept_steps": kept}


def policies_of(name: str, run: dict, price: float, seeds: int) -> dict[str, str]:
    """Label -> zip of every seed's kept policy and last snapshot."""
    out = {}
    for k in range(seeds):
        tag = f"lambda{price:g}" if seeds == 1 else f"lambda{price:g}_seed{1 + k}"
        out[f"{name} seed{1 + k} kept"] = str(run["dir"] / f"model_{tag}.zip")
        snaps = sorted((run["dir"] / "candidates" / tag).glob("*_steps.zip"),
                       key=lambda p: int(p.stem.split("_")[-2]))
        out[f"{name} seed{1 + k} last"] = str(snaps[-1])
    return out


def ratio_to_best(summary: dict, label: str, family: str = "best", reading: str = "events"
                  ) -> tuple[float, list[float] | None, str]:
    """A policy's ratio to a front (``best``: all families').

    ``reading="events"``: its events ratio at its comm_error; ``"error"``: its comm_error
    ratio at its rate (the well-conditioned reading where the front is flat).
    """
    row = next(r for r in summary["policies"][label]["compare"] if r["family"] == family)
    ratio = row[f"{reading}_ratio"]
    return (float("nan") if ratio is None else ratio), row.get(f"{reading}_ratio_ci"), \
        row.get(f"{reading}_where", "")


def _bracket(ci: list[float] | tuple[float, float] | None) -> str:
    """`` [lo, hi]`` of an interval, or nothing without one."""
    return "" if ci is None else f" [{ci[0]:.3g}, {ci[1]:.3g}]"


def seed_iqm(values: list[float]) -> tuple[float, tuple[float, float] | None]:
    """IQM over training seeds and its 95 % bootstrap interval, resampling the seeds.

    One number per seed, so :func:`~etc_envs.experiments.stats.stratified_iqm_ci`'s
    resampling within a seed leaves it as it is: the interval is the seeds' bootstrap.
    """
    x = np.asarray(values, dtype=float)
    if x.size < 2 or not np.isfinite(x).all():
        return iqm(x), None
    return stratified_iqm_ci([np.array([v]) for v in x])


def main(argv: list[str] | None = None) -> int:
    """Train every learner, evaluate them beside the best rule, print the verdict first."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="noisy-sensing")
    ap.add_argument("--price", type=float, default=1e-4)
    ap.add_argument("--room", type=float, default=ROOM,
                    help="the causal limit's events ratio to the best rule (default: "
                         "%(default)s; nan where it is beyond the sweep)")
    ap.add_argument("--room-error", type=float, default=None,
                    help="a limit's comm_error ratio to the best rule at its rate: the verdict "
                         "then also reads every learner at equal rate, with its share of this "
                         "room (on bursty-team, whose best front is flat)")
    ap.add_argument("--base-family", default="predictive",
                    help="the family of the base rule the learners scale (default: %(default)s)")
    ap.add_argument("--total-timesteps", type=int, default=250_000)
    ap.add_argument("--train-seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=32, help="held-out episodes")
    ap.add_argument("--out", default="runs/learners_room")
    ap.add_argument("--learners", nargs="*", default=list(LEARNERS), choices=list(LEARNERS))
    ap.add_argument("--extra-families", nargs="*", default=["filtered"],
                    choices=list(ENGINEERED_FAMILIES),
                    help="engineered families the best rule ranges over beside the default "
                         "ones (default: filtered, the best rule on noisy-sensing; resend on "
                         "bursty-team)")
    args = ap.parse_args(argv)
    t0, c0 = time.time(), time.process_time()
    runs, policies = {}, {}
    for name in args.learners:
        runs[name] = train(name, args)
        policies.update(policies_of(name, runs[name], args.price, args.train_seeds))
        print(f"{name}: trained in {runs[name]['cpu']:.0f} CPU-s ({runs[name]['dir']})",
              file=sys.stderr, flush=True)
    sc = make_scenario(args.scenario)
    out = Path(args.out) / "benchmark"
    run_benchmark([sc], out, policies=policies, prices=dict.fromkeys(policies, args.price),
                  families=(*FAMILIES, *args.extra_families), eval_episodes=args.episodes,
                  limit=False,
                  title=f"etc-envs: learners on {args.scenario} at λ={args.price:g}")
    summary = json.loads((out / "comparison.json").read_text())[sc.name]
    eval_cpu = time.process_time() - c0
    lines, verdict = [], []
    for name in args.learners:
        per = {kind: [ratio_to_best(summary, f"{name} seed{1 + k} {kind}")
                      for k in range(args.train_seeds)] for kind in ("kept", "last")}
        own = {kind: [ratio_to_best(summary, f"{name} seed{1 + k} {kind}", args.base_family)
                      for k in range(args.train_seeds)] for kind in ("kept", "last")}
        parts = []
        for kind in ("kept", "last"):
            point, ci = seed_iqm([r for r, _, _ in per[kind]])
            base, base_ci = seed_iqm([r for r, _, _ in own[kind]])
            share = (1 - point) / (1 - args.room)   # nan without an events room
            ci_text = _bracket(ci)
            base_text = _bracket(base_ci)
            share_text = f"share of the room {share:+.0%}" if np.isfinite(share) else \
                "no events room given"
            parts.append(f"{kind} {point:.3g}×{ci_text} ({share_text}; "
                         f"{base:.3g}×{base_text} of its base family's front)")
        if args.room_error is not None:   # the same points read at equal rate
            for kind in ("kept", "last"):
                point, ci = seed_iqm([ratio_to_best(summary, f"{name} seed{1 + k} {kind}",
                                                    reading="error")[0]
                                      for k in range(args.train_seeds)])
                share = (1 - point) / (1 - args.room_error)
                ci_text = _bracket(ci)
                parts.append(f"{kind} comm_error {point:.3g}×{ci_text} at equal rate (share "
                             f"of that room {share:+.0%})")
        moved = sum(steps != "0" for steps in runs[name]["kept_steps"])
        verdict.append(f"  {name}: {'; '.join(parts)}; selection kept a trained snapshot in "
                       f"{moved} of {args.train_seeds} seeds; {runs[name]['cpu']:.0f} CPU-s")
        for k in range(args.train_seeds):
            for kind in ("kept", "last"):
                r, ci, where = per[kind][k]
                b, b_ci, _ = own[kind][k]
                ci_text = _bracket(ci)
                b_text = _bracket(b_ci)
                lines.append(f"  {name} seed{1 + k} {kind}: {r:.3g}×{ci_text} of the best, "
                             f"{b:.3g}×{b_text} of {args.base_family} {where}".rstrip())
        lines += ["  " + line for line in runs[name]["stdout"].splitlines()
                  if "snapshot at" in line or "kept the policy" in line]
    best = next(r for r in summary["families"] if r["family"] == "best")
    at = " / ".join(f"{best.get(f'error_at_{r}') or float('nan'):.3g}" for r in (5, 10, 20))
    print(f"verdict: on {args.scenario} at λ={args.price:g}, events ratio to the best rule "
          f"(tuned families + {', '.join(args.extra_families) or 'nothing'}; {at} at "
          f"5 / 10 / 20 events/agent/s) at equal "
          f"comm_error, IQM over {args.train_seeds} seeds; "
          + (f"the causal limit is {args.room}× (share 100 %)" if np.isfinite(args.room)
             else "no events room given (beyond the sweep)")
          + ("" if args.room_error is None else f"; at equal rate its comm_error is "
             f"{args.room_error}× the best rule's") + ":")
    print("\n".join(verdict))
    print(f"\nper seed (95 % paired interval over {args.episodes} held-out episodes):")
    print("\n".join(lines))
    print(f"\nCPU: training {sum(r['cpu'] for r in runs.values()):.0f} s (children), "
          f"benchmark {eval_cpu:.0f} s; wall {time.time() - t0:.0f} s; report: {out}/report.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

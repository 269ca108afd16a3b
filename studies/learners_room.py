"""Learners with the information the room needs (issue 27, item 4): a driver, not yet a result.

Trains, on ``noisy-sensing`` at λ = 1e-4 (``--scenario``, ``--price`` to change), the three
learners on the residual threshold action (the base rule from the tuner, ``--base best``):

* ``ppo``: PPO on the default observation;
* ``ppo+feedback``: PPO on ``--observation feedback`` (channel feedback appended);
* ``recurrent+feedback``: sb3-contrib's RecurrentPPO (``--algo recurrent-ppo``) on it;

each with ``--train-seeds`` seeds and ``--total-timesteps`` agent-steps, through ``train.py``
(its paired selection on the tuning seeds and its held-out evaluation against the base rule).
It prints, per learner, the CPU time of its run and the lines ``train.py`` prints about the
policy it kept and its held-out comparison; the verdict line says how many learners kept a
policy other than their start (the base rule). Usage::

    python studies/learners_room.py --total-timesteps 200000 --train-seeds 2 --out /tmp/room

Not measured yet (see the report of the helper that wrote it): the figures need a budget of
CPU hours, which the session that wrote this did not have.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
from pathlib import Path

LEARNERS = {
    "ppo": [],
    "ppo+feedback": ["--observation", "feedback"],
    "recurrent+feedback": ["--algo", "recurrent-ppo", "--observation", "feedback"],
}


def children_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    """Run every learner; print the verdict first, then each learner's lines."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="noisy-sensing")
    ap.add_argument("--price", type=float, default=1e-4)
    ap.add_argument("--total-timesteps", type=int, default=100_000)
    ap.add_argument("--train-seeds", type=int, default=1)
    ap.add_argument("--eval-episodes", type=int, default=32)
    ap.add_argument("--out", default="runs/learners_room")
    ap.add_argument("--learners", nargs="*", default=list(LEARNERS), choices=list(LEARNERS))
    args = ap.parse_args(argv)
    train = Path(__file__).resolve().parents[1] / "train.py"
    rows = []
    for name in args.learners:
        cmd = [sys.executable, str(train), "--exp-name", name.replace("+", "_"),
               "--scenarios", args.scenario, "--eval-scenarios", args.scenario,
               "--lambdas", str(args.price), "--train-seeds", str(args.train_seeds),
               "--total-timesteps", str(args.total_timesteps), "--action", "threshold",
               "--base", "best", "--eval-episodes", str(args.eval_episodes),
               "--out", str(Path(args.out) / name), "--no-progress", *LEARNERS[name]]
        before = children_cpu()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        cpu = children_cpu() - before
        kept = [line for line in proc.stdout.splitlines() if "kept the policy" in line]
        moved = [line for line in kept if " at 0 agent-steps " not in line]
        rows.append((name, proc.returncode, cpu, kept, moved, proc.stdout, proc.stderr))
    moved_any = [r[0] for r in rows if r[4]]
    print(f"verdict: {len(moved_any)} of {len(rows)} learners kept a policy other than the "
          f"base rule on the tuning seeds ({', '.join(moved_any) or 'none'}); held-out "
          "figures below, per learner")
    for name, rc, cpu, kept, _, out, err in rows:
        print(f"\n== {name}: exit {rc}, {cpu:.0f} CPU-s")
        for line in kept:
            print("  " + line)
        tail = [line for line in out.splitlines() if "J_" in line or "ratio" in line][-12:]
        for line in tail:
            print("  " + line)
        if rc:
            print("  " + "\n  ".join(err.strip().splitlines()[-5:]))
    return 0 if all(r[1] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())

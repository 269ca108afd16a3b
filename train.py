"""Train learned triggering policies with PPO and compare them with the analytic triggers.

The main job of etc-envs (:mod:`etc_envs.main_job`; ``etc-envs train`` after a wheel install
runs the same): ``python train.py`` trains one shared policy that decides, for every robot and
the leader, when to broadcast; then it evaluates it on held-out seeds with the paper's event
trigger and the other rule families, each tuned, and writes ``runs/<run-name>/`` with
``config.json``, the model zips, ``metrics.json``, ``pareto.csv``, ``pareto.png`` and
``report.md``. The command line is :class:`etc_envs.training.Config` (cleanrl's style: one
typed dataclass, ``tyro``).

Examples:
    python train.py                                  # default: ~9 min on an idle 2-core machine
    python train.py --smoke --out /tmp/runs           # a smoke run, about a minute
    python train.py --action binary --hold first-order   # broadcast decisions, not thresholds
    python train.py --lambdas 0.003 0.01 0.03         # a sweep of the communication price
    python train.py --distribution random-dag        # train on random DAGs, paper held out
    python train.py --resume runs/<run-name> --total-timesteps 2000000

Exit status: 0; 2 after a bad input (one line ``train.py: error: ... (see --help)``, before
any folder is made: budgets above 10^10 agent-steps, configurations whose estimated memory
exceeds the machine's, resume points of another policy or past the budget are refused);
130 after Ctrl-C (one line ``train.py: interrupted``; the run folder resumes), 143 after
SIGTERM (one line ``train.py: terminated``, the same clean stop). A resumed run locks its
folder (the lock dies with its process: a killed run's ``.lock`` file never blocks a resume),
and one with nothing left to train is left as it is. The first lines printed are the plan:
each stage with its estimated CPU time (:func:`etc_envs.training.plan`).
"""

from __future__ import annotations

import signal
import sys

_SIGINTS: list[int] = []


def _on_sigint(signum: int, frame: object) -> None:
    """Ctrl-C during the imports: remembered, then raised as ``KeyboardInterrupt``.

    Remembered because a C extension that initialises while it lands may swallow the
    exception it raises (the run then went on to the end); the check after the imports
    still stops it.
    """
    _SIGINTS.append(signum)
    raise KeyboardInterrupt


if __name__ == "__main__":
    # also when started with SIGINT ignored (a background job of a script): Ctrl-C stops it
    # anyway (etc_envs.runs.interruptible does the same for every command)
    signal.signal(signal.SIGINT, _on_sigint)
try:
    from etc_envs.main_job import EVAL_SEED, Config, main, parse_args
except (KeyboardInterrupt, ImportError) as exc:
    # a Ctrl-C that lands while a C extension initialises can surface as its ImportError
    # (numpy's "PyCapsule_Import could not import module ..."): an interrupt all the same
    if isinstance(exc, ImportError) and not _SIGINTS:
        raise
    print("train.py: interrupted", file=sys.stderr)
    raise SystemExit(130) from None
if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if _SIGINTS:   # a Ctrl-C in the imports whose KeyboardInterrupt an extension swallowed
        print("train.py: interrupted", file=sys.stderr)
        raise SystemExit(130)

__all__ = ["Config", "EVAL_SEED", "main", "parse_args"]

if __name__ == "__main__":
    raise SystemExit(main())

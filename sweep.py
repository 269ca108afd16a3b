r"""Run λ × seed × scenario sweeps of learned triggers as Ray Tune trials, in one report.

A thin entry point on :mod:`etc_envs.sweep` (see there for what a trial does and where the
sweep writes). The flags are :class:`etc_envs.training.Config`'s, the same as ``train.py``'s
(``--lambdas`` and ``--scenarios`` are grid axes, ``--seeds`` replaces ``--seed``), plus the
grid's seeds, ``--eval-horizon``, ``--name`` and the Ray flags (``--address``, ``--num-cpus``,
``--cpus-per-trial``, ``--storage``). Ray is an optional extra: ``pip install ".[ray]"``.

Examples:
    python sweep.py --lambdas 0.0003 0.001 0.003 --seeds 1 2 3          # 9 trials, local
    python sweep.py --lambdas 0.001 0.01 --seeds 1 --total-timesteps 2048 --eval-episodes 1 \
        --quick-eval --eval-horizon 2 --num-cpus 2                      # tiny smoke sweep
    python sweep.py --address auto --scenarios paper-sim-all paper-sim-partial \
        --seeds 1 2 3 4 --storage /shared/ray_results                   # on a cluster

``--address`` is ``auto``, ``local``, ``ray://HOST:PORT`` or ``HOST:PORT`` (checked, then
reached over TCP within 5 s, before any folder is made); ``--cpus-per-trial`` must fit the
CPUs there. A sweep has no ``--resume`` (that is ``train.py``'s). Exit status: 0; 1 when a
trial failed; 2 after a bad input (one line); 130 after Ctrl-C (``sweep.py: interrupted``).
"""

from __future__ import annotations

from etc_envs.sweep import SweepConfig, main, parse_args, run_trial

__all__ = ["SweepConfig", "main", "parse_args", "run_trial"]

if __name__ == "__main__":
    raise SystemExit(main())

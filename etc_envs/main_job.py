"""The main job: train learned triggers with PPO, compare them with the tuned analytic rules.

``python train.py`` in a checkout and ``etc-envs train`` after an install run :func:`main`:
one shared policy decides, for every robot and the leader, when to broadcast; it is then
evaluated on held-out seeds beside the paper's event trigger and the other rule families (each
tuned), and ``runs/<run-name>/`` gets ``config.json``, the model zips, ``metrics.json``,
``pareto.csv``, ``pareto.png`` and ``report.md``.

The command line is :class:`etc_envs.training.Config` (``tyro``), the training
:func:`etc_envs.training.train_one`, the report :func:`etc_envs.experiments.benchmark.
run_benchmark`.
"""


from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

from etc_envs.runs import ResumePoint, find_resume_point, unique_run_dir, write_json
from etc_envs.training import (
    EVAL_SEED,
    Config,
    explicit_fields,
    model_tag,
    parse_cli,
    resume_config,
    seed_everything,
    train_one,
)

__all__ = ["Config", "EVAL_SEED", "main", "parse_args"]


def parse_args(argv: list[str] | None = None, prog: str = "train.py") -> Config:
    """The :class:`Config` of the command line (``--help`` lists every field).

    Raises:
        SystemExit: 0 after ``--help``; 2 after a one-line error on stderr.
    """
    return parse_cli(Config, argv, prog)


def _error(prog: str, message: str) -> int:
    """Print ``PROG: error: MESSAGE (see --help)`` on stderr; return exit status 2."""
    print(f"{prog}: error: {' '.join(message.split())} (see --help)", file=sys.stderr)
    return 2


def _start(cfg: Config) -> str:
    """How training starts, for the report."""
    if cfg.action == "threshold" and cfg.warm_start == "best":
        return "starting at the base rule (action 0)"
    if cfg.warm_start == "none":
        return "no warm start"
    return f"warm start `{cfg.warm_start}` ({cfg.warm_start_rounds} behaviour-cloning rounds)"


def main(argv: list[str] | None = None, prog: str = "train.py") -> int:
    """Train, evaluate on held-out seeds, write the report; returns an exit code.

    Every input is checked before any work starts; a bad one is one line
    ``PROG: error: ...`` on stderr and exit status 2.

    Args:
        argv: the arguments (``None``: ``sys.argv[1:]``).
        prog: the program name in messages (``train.py``, or ``etc-envs train``).
    """
    try:
        cfg = parse_args(argv, prog)
    except SystemExit as exc:  # --help (0) or a one-line usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else 2
    runs = [dataclasses.replace(cfg, seed=cfg.seed + k) for k in range(cfg.train_seeds)]
    starts: dict[tuple[int, float], ResumePoint | None] = {}
    try:
        if cfg.resume:
            cfg = resume_config(cfg, explicit_fields(argv))
            runs = [dataclasses.replace(cfg, seed=cfg.seed + k) for k in range(cfg.train_seeds)]
            run_dir = Path(cfg.resume)
            starts = {(run.seed, price): find_resume_point(run_dir, model_tag(run, price))
                      for run in runs for price in cfg.lambdas}
        else:
            tag = cfg.distribution or "+".join(cfg.scenarios)
            run_name = f"{tag}__{cfg.exp_name}__{cfg.seed}__{int(time.time())}"
            run_dir = unique_run_dir(Path(cfg.out), run_name)
        write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    except (ValueError, OSError) as exc:
        return _error(prog, str(exc))
    print(f"run directory: {run_dir}")
    from etc_envs.experiments.benchmark import run_benchmark
    from etc_envs.scenarios import make_scenario

    t0 = time.time()
    models: dict[tuple[int, float], Path] = {}
    for run in runs:   # every (seed, λ) from the one seeding block, then seeded generators
        for price in cfg.lambdas:
            seed_everything(run.seed)
            models[run.seed, price] = train_one(run, price, run_dir,
                                                starts.get((run.seed, price)))
    train_s = time.time() - t0

    def label(seed: int, price: float) -> str:
        return f"learned λ={price:g}" + (f" seed={seed}" if cfg.train_seeds > 1 else "")

    labels = {label(*key): str(path) for key, path in models.items()}
    fields = {label(*key): {"lambda": key[1], "train_seed": key[0]} for key in models}
    seeds = ", ".join(str(run.seed) for run in runs)
    action = (f"threshold action on base `{cfg.base}` (multiplier in [1/{cfg.action_range:g}, "
              f"{cfg.action_range:g}])" if cfg.action == "threshold" else "binary action")
    notes = [f"Run `{run_dir.name}`: PPO, {cfg.total_timesteps} agent-steps per λ and seed "
             f"(seeds {seeds}), {action}, hold `{cfg.hold or 'auto'}`, objective "
             f"`{cfg.objective}`, {_start(cfg)}, trained on "
             f"{cfg.distribution or ', '.join(cfg.scenarios)}; training took {train_s:.0f} s."]
    if cfg.safety_threshold is not None:
        notes.append(f"Safety cap ‖e_i‖ ≤ {cfg.safety_threshold:g} on the learned policies: "
                     "forced broadcasts are counted in their rows (`forced_events`).")
    points, report = run_benchmark(
        [make_scenario(name, horizon=cfg.horizon if cfg.smoke else None)
         for name in cfg.eval_scenarios], run_dir, policies=labels,
        prices={label(*key): key[1] for key in models}, policy_fields=fields,
        tune_episodes=cfg.tune_episodes, eval_episodes=cfg.eval_episodes,
        quick=cfg.quick_eval, safety_threshold=cfg.safety_threshold,
        title=f"etc-envs training report: {run_dir.name}", notes=notes,
        limit=False if cfg.smoke else None, progress=cfg.progress)
    wall = time.time() - t0
    write_json(run_dir / "metrics.json",
               {"points": points, "train_seconds": train_s, "wall_seconds": wall,
                "models": {label(*key): str(v) for key, v in models.items()}},
               sanitise=True, indent=1)
    print(f"report: {report} ({wall:.0f} s)")
    return 0



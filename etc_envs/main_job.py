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
import shutil
import sys
import time
import warnings
from pathlib import Path

from etc_envs.runs import (
    EXIT_TERMINATED,
    ResumePoint,
    Terminated,
    find_resume_point,
    interruptible,
    lock_run_dir,
    unique_run_dir,
    write_json,
)
from etc_envs.scenarios import make_scenario
from etc_envs.training import (
    EVAL_SEED,
    Config,
    check_resume_point,
    explicit_fields,
    model_tag,
    parse_cli,
    plan_lines,
    resume_config,
    run_complete,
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


def _steps(starts: dict[tuple[int, float], ResumePoint | None]) -> str:
    """The agent-steps the resume points hold: ``N``, or ``N1-N2`` where they differ."""
    steps = sorted({start.num_timesteps for start in starts.values() if start is not None})
    if not steps:
        return "0"
    return f"{steps[0]}" if len(steps) == 1 else f"{steps[0]}-{steps[-1]}"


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
    ``PROG: error: ...`` on stderr and exit status 2 (warnings raised while checking are
    shown only when the checks pass). Ctrl-C is one line ``PROG: interrupted`` and exit
    status 130 (every zip and JSON file is written atomically, so the run folder holds
    only whole files and ``--resume`` continues it); SIGTERM likewise, with one line
    ``PROG: terminated`` and exit status 143 (:class:`etc_envs.runs.Terminated`). The run
    folder is locked (:func:`etc_envs.runs.lock_run_dir`) while the run lasts: a second
    ``--resume`` of it is refused, while a killed run's left ``.lock`` never blocks one.

    Args:
        argv: the arguments (``None``: ``sys.argv[1:]``).
        prog: the program name in messages (``train.py``, or ``etc-envs train``).
    """
    interruptible()
    try:
        return _main(argv, prog)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Terminated:   # SIGTERM: unwound like Ctrl-C (the lock released, files whole)
        print(f"{prog}: terminated", file=sys.stderr)
        return EXIT_TERMINATED


def _main(argv: list[str] | None, prog: str) -> int:
    """:func:`main` without its Ctrl-C handling."""
    with warnings.catch_warnings(record=True) as held:
        checked = _prepare(argv, prog)
    if isinstance(checked, int):
        return checked   # an error (its one line printed; the held warnings dropped) or done
    for w in held:   # the inputs are good: what was held back is shown now
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    cfg, runs, run_dir, starts, lock, skipped = checked
    for line in skipped:
        print(line, file=sys.stderr)
    try:
        _print_plan(cfg, starts)
        return _train_and_report(cfg, runs, run_dir, starts)
    finally:
        if lock is not None:
            lock.close()


def _prepare(argv: list[str] | None, prog: str) -> int | tuple:
    """Every check before work starts; the run folder made (or locked) and its config saved.

    Returns:
        An exit code (a one-line error printed, or a resumed run already complete), or
        ``(cfg, runs, run_dir, starts, lock, skipped)``.
    """
    try:
        cfg = parse_args(argv, prog)
    except Terminated:
        raise
    except SystemExit as exc:  # --help (0) or a one-line usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else 2
    runs = [dataclasses.replace(cfg, seed=cfg.seed + k) for k in range(cfg.train_seeds)]
    starts: dict[tuple[int, float], ResumePoint | None] = {}
    skipped: list[str] = []
    lock = None
    fresh: Path | None = None
    try:
        if cfg.resume:
            cfg = resume_config(cfg, explicit_fields(argv))
            runs = [dataclasses.replace(cfg, seed=cfg.seed + k) for k in range(cfg.train_seeds)]
            run_dir = Path(cfg.resume)
            lock = lock_run_dir(run_dir)
            complete = True
            for run in runs:
                for price in cfg.lambdas:
                    tag = model_tag(run, price)
                    start = find_resume_point(run_dir, tag, skipped=skipped)
                    if start is not None:
                        check_resume_point(run, start)
                    starts[run.seed, price] = start
                    complete &= start is not None and run_complete(
                        run, start, run_dir / f"model_{tag}.zip")
            if complete and (run_dir / "metrics.json").is_file():
                if lock is not None:
                    lock.close()
                print(f"run {run_dir} is complete at {_steps(starts)} agent-steps per model "
                      f"(its budget: --total-timesteps {cfg.total_timesteps}, which PPO rounds "
                      "up to whole rollouts); nothing to train, its files are left as they "
                      "are (a larger --total-timesteps trains further)")
                return 0
        else:
            tag = cfg.distribution or "+".join(cfg.scenarios)
            run_name = f"{tag}__{cfg.exp_name}__{cfg.seed}__{int(time.time())}"
            run_dir = fresh = unique_run_dir(Path(cfg.out), run_name)
            lock = lock_run_dir(run_dir)
        write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    except (ValueError, OSError) as exc:
        if lock is not None:
            lock.close()
        if fresh is not None:   # nothing half-made: the new, empty run folder goes again
            shutil.rmtree(fresh, ignore_errors=True)
        return _error(prog, str(exc))
    except BaseException:
        if lock is not None:
            lock.close()
        if fresh is not None:
            shutil.rmtree(fresh, ignore_errors=True)
        raise
    return cfg, runs, run_dir, starts, lock, skipped


def _print_plan(cfg: Config, starts: dict[tuple[int, float], ResumePoint | None]) -> None:
    """Print the stages ahead and their estimated CPU time (:func:`plan_lines`), first.

    An estimate that fails (it reads the shipped tables) is one line, never the run's end.
    """
    trained = {key: start.num_timesteps for key, start in starts.items() if start is not None}
    try:
        lines = plan_lines(cfg, trained)
    except Exception as exc:  # noqa: BLE001 - a display; the run goes on without it
        lines = [f"plan: no estimate ({type(exc).__name__}: {' '.join(str(exc).split())[:120]})"]
    print("\n".join(lines), flush=True)


def _train_and_report(cfg: Config, runs: list[Config], run_dir: Path,
                      starts: dict[tuple[int, float], ResumePoint | None]) -> int:
    """Train every (seed, λ), evaluate, write the report (the checks have passed)."""
    print(f"run directory: {run_dir}")
    from etc_envs.experiments.benchmark import run_benchmark  # at each call: tests replace it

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
        limit=False if cfg.smoke or not cfg.limit else None, progress=cfg.progress)
    wall = time.time() - t0
    write_json(run_dir / "metrics.json",
               {"points": points, "train_seconds": train_s, "wall_seconds": wall,
                "models": {label(*key): str(v) for key, v in models.items()}},
               sanitise=True, indent=1)
    print(f"report: {report} ({wall:.0f} s)")
    return 0



r"""Run λ × seed × scenario sweeps of learned triggers as Ray Tune trials, in one report.

Each trial trains one shared PPO trigger policy with ``train.py``'s machinery
(:func:`train.train_one`) for one communication price λ, one seed and one training scenario,
then evaluates it on held-out seeds (``train.EVAL_SEED``) on every evaluation scenario and
reports its Pareto points to Tune. After the sweep the driver evaluates the analytic baseline
families once per evaluation scenario and writes ONE merged report to ``OUT/<name>/``:
``pareto.csv``, ``pareto.png``, ``report.md`` and ``sweep.json`` (the grid, each trial's wall
time and the total wall time). Models are saved under ``OUT/<name>/trials/<trial>/``; Tune's
own records under ``OUT/<name>/tune/`` (``--storage DIR``: ``DIR/<name>/``).

Ray is an optional extra: ``pip install ".[ray]"``. Without ``--address`` the sweep starts a
private local Ray instance (``--num-cpus`` CPUs, no dashboard); with ``--address ADDR`` (for
example ``auto`` or ``ray://head:10001``) it joins a running cluster and ships the repository
to the workers as the job's working directory. On a cluster, pass a ``--storage`` every node
can reach (a shared path or a ``s3://`` URI); models stay on the node that trained them unless
``--out`` is on a shared filesystem.

Examples:
    python sweep.py --lambdas 0.0003 0.001 0.003 --seeds 1 2 3          # 9 trials, local
    python sweep.py --lambdas 0.001 0.01 --seeds 1 --total-timesteps 2048 --eval-episodes 1 \
        --quick-eval --eval-horizon 2 --num-cpus 2                       # tiny smoke sweep
    python sweep.py --address auto --scenarios paper-sim-all paper-sim-partial \
        --seeds 1 2 3 4 --storage /shared/ray_results                   # on a cluster
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent

#: Repository paths never shipped to cluster workers.
_EXCLUDES = [".venv/", ".git/", "runs/", "sweeps/", "**/__pycache__/", "*.egg-info/",
             ".pytest_cache/", ".ruff_cache/", ".hypothesis/"]


def _train_module() -> Any:
    """Import ``train.py`` (the repository root is put on ``sys.path`` if needed)."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import train

    return train


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Parse the command line (``--help`` lists every flag).

    Args:
        argv: arguments without the program name (``None``: ``sys.argv[1:]``).

    Returns:
        The parsed flags.
    """
    train = _train_module()
    defaults = train.Config
    parser = train.OneLineArgumentParser(
        prog="sweep.py", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    grid = parser.add_argument_group("grid (one Tune trial per combination)")
    grid.add_argument("--lambdas", nargs="+", type=float, default=list(defaults.lambdas),
                      help="communication prices λ")
    grid.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3],
                      help="training seeds")
    grid.add_argument("--scenarios", nargs="+", default=["paper-sim-all"],
                      help="training scenarios (one policy per scenario)")
    trial = parser.add_argument_group("each trial")
    trial.add_argument("--total-timesteps", type=int, default=defaults.total_timesteps,
                       help="agent-steps of training per trial")
    trial.add_argument("--teams", type=int, default=defaults.teams,
                       help="parallel teams of the training VecEnv")
    trial.add_argument("--train-horizon", type=float, default=None,
                       help="training episode length in s (default: the scenario's)")
    trial.add_argument("--eval-scenarios", nargs="+", default=None,
                       help="held-out evaluation scenarios (default: the --scenarios)")
    trial.add_argument("--eval-episodes", type=int, default=defaults.eval_episodes,
                       help="held-out episodes per evaluated policy")
    trial.add_argument("--eval-horizon", type=float, default=None,
                       help="evaluation episode length in s (default: the scenario's)")
    trial.add_argument("--quick-eval", action="store_true",
                       help="short baseline sweeps (smoke tests)")
    out = parser.add_argument_group("output")
    out.add_argument("--out", default="sweeps", help="the sweep writes OUT/<name>/")
    out.add_argument("--name", default=None,
                     help="sweep name (default: sweep__<unix time>)")
    out.add_argument("--storage", default=None,
                     help="Tune storage path (default: OUT/<name>/tune)")
    ray_args = parser.add_argument_group("ray")
    ray_args.add_argument("--address", default=None,
                          help="address of a running Ray cluster (default: start one locally)")
    ray_args.add_argument("--num-cpus", type=int, default=None,
                          help="CPUs of the local Ray instance (default: all of this machine)")
    ray_args.add_argument("--cpus-per-trial", type=float, default=1.0,
                          help="CPUs Tune reserves for each trial")
    args = parser.parse_args(argv)
    args.eval_scenarios = args.eval_scenarios or list(args.scenarios)
    args.name = args.name or f"sweep__{int(time.time())}"
    try:
        check_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    return args


def check_args(args: argparse.Namespace) -> None:
    """Check every flag before any work starts (a trial's config included).

    Args:
        args: the parsed flags.

    Raises:
        ValueError: one line naming the flag and what is wrong with it.
    """
    train = _train_module()
    from etc_envs.scenarios import SCENARIO_NAMES

    args.lambdas = list(train.check_prices(args.lambdas, "--lambdas"))
    for flag, names in (("--scenarios", args.scenarios),
                        ("--eval-scenarios", args.eval_scenarios)):
        for name in names:
            if name not in SCENARIO_NAMES:
                raise ValueError(f"{flag}: unknown scenario {name!r}; choose from "
                                 f"{', '.join(SCENARIO_NAMES)}")
        if len(set(names)) != len(names):
            raise ValueError(f"{flag} names a scenario twice")
    for seed in args.seeds:
        if not 0 <= seed <= train.MAX_SEED:
            raise ValueError(f"--seeds must be in [0, {train.MAX_SEED}], got {seed}")
    if len(set(args.seeds)) != len(args.seeds):
        raise ValueError("--seeds has a value twice")
    for flag in ("total_timesteps", "teams", "eval_episodes"):
        if getattr(args, flag) < 1:
            raise ValueError(f"--{flag.replace('_', '-')} must be >= 1, "
                             f"got {getattr(args, flag)}")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise ValueError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    if not (math.isfinite(args.cpus_per_trial) and args.cpus_per_trial > 0):
        raise ValueError(f"--cpus-per-trial must be positive and finite, "
                         f"got {args.cpus_per_trial}")
    train.check_horizon(args.train_horizon, list(args.scenarios), "--train-horizon")
    train.check_horizon(args.eval_horizon, list(args.eval_scenarios), "--eval-horizon")
    train.check_name(args.name, "--name")
    train.check_output_dir(args.out, "--out")
    if args.storage is not None and "://" not in args.storage:
        train.check_output_dir(args.storage, "--storage")
    out_dir = Path(args.out) / args.name
    # the trials differ only in λ, seed and scenario, each checked above: one config per
    # training scenario covers the rest of what a trial checks
    for scenario in args.scenarios:
        trial_config(train, lam=args.lambdas[0], seed=args.seeds[0], scenario=scenario,
                     eval_scenarios=args.eval_scenarios, total_timesteps=args.total_timesteps,
                     teams=args.teams, train_horizon=args.train_horizon,
                     eval_episodes=args.eval_episodes, trials_dir=str(out_dir / "trials"))


def trial_config(train: Any, **config: Any) -> Any:
    """The :class:`train.Config` of one trial (its ``__post_init__`` checks it).

    Args:
        train: the ``train`` module.
        **config: the trial's ``lam``, ``seed``, ``scenario``, ``eval_scenarios``,
            ``total_timesteps``, ``teams``, ``train_horizon``, ``eval_episodes`` and
            ``trials_dir`` (further keys are ignored).

    Returns:
        The configuration; its ``out`` is the trials folder, where the trial writes.
    """
    return train.Config(seed=int(config["seed"]), scenarios=(str(config["scenario"]),),
                        lambdas=(float(config["lam"]),),
                        eval_scenarios=tuple(config["eval_scenarios"]),
                        total_timesteps=int(config["total_timesteps"]),
                        teams=int(config["teams"]), horizon=config["train_horizon"],
                        eval_episodes=int(config["eval_episodes"]), progress=False,
                        out=str(config["trials_dir"]))


def trial_label(lam: float, seed: int, scenario: str, multi_scenario: bool) -> str:
    """The report label of one learned point.

    Args:
        lam: communication price λ.
        seed: training seed.
        scenario: training scenario.
        multi_scenario: whether the grid has several training scenarios (then it is named).

    Returns:
        For example ``"learned λ=0.001 seed=1"``.
    """
    label = f"learned λ={lam:g} seed={seed}"
    return f"{label} on {scenario}" if multi_scenario else label


def run_trial(config: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one (λ, seed, training scenario) trial; works with or without Ray.

    Args:
        config: ``lam``, ``seed``, ``scenario`` (the grid point) and ``total_timesteps``,
            ``teams``, ``train_horizon``, ``eval_scenarios``, ``eval_episodes``,
            ``eval_horizon``, ``multi_scenario``, ``trials_dir`` (absolute).

    Returns:
        The trial's result: ``points_json`` (its Pareto points, a JSON list of CSV rows, one
        per evaluation scenario), ``mean_disagreement`` and ``events_per_agent_per_s``
        (averaged over those points), ``train_seconds``, ``wall_seconds`` and ``model``.
    """
    t0 = time.time()
    import numpy as np

    train = _train_module()
    from etc_envs.benchmark import evaluate_policy_row
    from etc_envs.scenarios import make_scenario

    lam, seed, scenario = float(config["lam"]), int(config["seed"]), str(config["scenario"])
    cfg = trial_config(train, **config)
    train.seed_everything(seed)
    run_dir = Path(config["trials_dir"]) / f"{scenario}__lambda{lam:g}__seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    model = train.train_one(cfg, lam, run_dir)
    train_s = time.time() - t0
    label = trial_label(lam, seed, scenario, bool(config["multi_scenario"]))
    points = []
    for name in cfg.eval_scenarios:
        point = evaluate_policy_row(make_scenario(name, horizon=config["eval_horizon"]),
                                    str(model), label=label, episodes=cfg.eval_episodes,
                                    seed=train.EVAL_SEED, price=lam,
                                    safety_threshold=cfg.safety_threshold)
        points.append({**point, "lambda": lam, "train_seed": seed, "train_scenario": scenario})
    return {"points_json": json.dumps(points),
            "mean_disagreement": float(np.mean([p["mean_disagreement"] for p in points])),
            "events_per_agent_per_s": float(np.mean([p["events_per_agent_per_s"]
                                                     for p in points])),
            "train_seconds": train_s, "wall_seconds": time.time() - t0, "model": str(model)}


def _tune_trial(config: dict[str, Any]) -> None:
    """Tune function trainable: run one trial and report its result once."""
    from ray import tune

    tune.report(run_trial(config))


def _quiet_ray_env() -> None:
    """Environment variables that make Ray and Tune start fast and print little."""
    for key, value in {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AIR_NEW_OUTPUT": "0",
                       "RAY_DEDUP_LOGS": "1", "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC"
                       "_THRESHOLD_S": "1000"}.items():
        os.environ.setdefault(key, value)


def _init_ray(args: argparse.Namespace) -> None:
    """Start a local Ray instance or connect to ``--address``."""
    import logging

    import ray

    quiet = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
             "logging_level": logging.WARNING}
    if args.address:
        runtime_env = {"working_dir": str(ROOT), "excludes": _EXCLUDES,
                       "env_vars": {"OMP_NUM_THREADS": "1"}}
        ray.init(address=args.address, runtime_env=runtime_env, **quiet)
    else:
        # workers import `train` and `sweep` from the repository root (etc_envs and baselines
        # are found either way when the package is installed)
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
        runtime_env = {"env_vars": {"PYTHONPATH": path, "OMP_NUM_THREADS": "1"}}
        ray.init(num_cpus=args.num_cpus, runtime_env=runtime_env,
                 object_store_memory=200 * 1024 ** 2, **quiet)


def run_sweep(args: argparse.Namespace) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run the grid as Tune trials.

    Args:
        args: the parsed flags (Ray already initialised).

    Returns:
        The learned points of every finished trial and one record per trial (grid point,
        status, wall time, model path or error).
    """
    from ray import tune

    out_dir = (Path(args.out) / args.name).resolve()
    storage = args.storage or str(out_dir)
    if "://" not in storage:
        storage = str(Path(storage).resolve())
    param_space = {
        "lam": tune.grid_search(list(args.lambdas)),
        "seed": tune.grid_search(list(args.seeds)),
        "scenario": tune.grid_search(list(args.scenarios)),
        "total_timesteps": args.total_timesteps, "teams": args.teams,
        "train_horizon": args.train_horizon, "eval_scenarios": list(args.eval_scenarios),
        "eval_episodes": args.eval_episodes, "eval_horizon": args.eval_horizon,
        "multi_scenario": len(args.scenarios) > 1, "trials_dir": str(out_dir / "trials"),
    }
    tuner = tune.Tuner(
        tune.with_resources(_tune_trial, {"cpu": args.cpus_per_trial}),
        param_space=param_space,
        tune_config=tune.TuneConfig(num_samples=1),
        run_config=tune.RunConfig(name="tune" if args.storage is None else args.name,
                                  storage_path=storage, verbose=0,
                                  failure_config=tune.FailureConfig(max_failures=0)),
    )
    results = tuner.fit()
    points: list[dict[str, Any]] = []
    trials: list[dict[str, Any]] = []
    for res in results:
        cfg = res.config or {}
        record: dict[str, Any] = {"lambda": cfg.get("lam"), "seed": cfg.get("seed"),
                                  "scenario": cfg.get("scenario")}
        metrics = res.metrics or {}
        if res.error is None and "points_json" in metrics:
            points += json.loads(metrics["points_json"])
            record.update(status="ok", wall_seconds=metrics["wall_seconds"],
                          train_seconds=metrics["train_seconds"], model=metrics["model"])
        else:
            record.update(status="error", error=str(res.error).strip().splitlines()[-1:])
        trials.append(record)
    trials.sort(key=lambda r: (str(r["scenario"]), r["lambda"] or 0.0, r["seed"] or 0))
    return points, trials


def main(argv: list[str] | None = None) -> int:
    """Run the sweep, evaluate the baselines, write the merged report.

    Args:
        argv: arguments without the program name (``None``: ``sys.argv[1:]``).

    Returns:
        0 on success, 1 when a trial failed (the report holds the others), 2 without Ray.
    """
    try:
        args = parse_args(argv)
    except SystemExit as exc:  # --help (0) or a one-line usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else 2
    try:
        import ray
        from ray import tune  # noqa: F401
    except ImportError:
        print('sweep.py needs Ray Tune: pip install ".[ray]"', file=sys.stderr)
        return 2
    t0 = time.time()
    _quiet_ray_env()
    out_dir = Path(args.out) / args.name
    folders = [out_dir] if args.storage is None or "://" in args.storage else [
        Path(args.storage), out_dir]
    for folder in folders:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"sweep.py: error: cannot create {folder}: {exc} (see --help)",
                  file=sys.stderr)
            return 2
    owns_ray = not ray.is_initialized()
    if owns_ray:
        _init_ray(args)
    try:
        learned, trials = run_sweep(args)
        resources = ray.cluster_resources()
    finally:
        if owns_ray:
            ray.shutdown()
    sweep_s = time.time() - t0

    import torch

    torch.set_num_threads(1)
    from etc_envs.benchmark import run_benchmark
    from etc_envs.scenarios import make_scenario

    train = _train_module()
    wall = time.time() - t0
    ok = [t for t in trials if t["status"] == "ok"]
    where = f"the Ray cluster at {args.address}" if args.address else "a local Ray instance"
    notes = [f"Sweep `{args.name}`: {len(trials)} Ray Tune trials ({len(ok)} finished) on "
             f"{where} ({resources.get('CPU', 0):g} CPUs, {args.cpus_per_trial:g} per trial): "
             f"λ ∈ {{{', '.join(f'{lam:g}' for lam in args.lambdas)}}} × seeds "
             f"{{{', '.join(map(str, args.seeds))}}} × training scenarios "
             f"{{{', '.join(args.scenarios)}}}, PPO with {args.total_timesteps} agent-steps "
             "per trial.",
             f"Evaluated on {args.eval_episodes} held-out episodes (seed {train.EVAL_SEED})"
             + (f", horizon {args.eval_horizon:g} s" if args.eval_horizon else "") + ".",
             f"Trials took {sweep_s:.0f} s (Ray start included)."]
    _, report = run_benchmark([make_scenario(name, horizon=args.eval_horizon)
                               for name in args.eval_scenarios], out_dir,
                              eval_episodes=args.eval_episodes, eval_seed=train.EVAL_SEED,
                              quick=args.quick_eval, extra_points=learned,
                              title=f"etc-envs sweep report: {args.name}", notes=notes)
    wall = time.time() - t0
    summary = {
        "name": args.name, "ray_version": ray.__version__, "address": args.address,
        "cluster_cpus": resources.get("CPU"), "cpus_per_trial": args.cpus_per_trial,
        "grid": {"lambdas": list(args.lambdas), "seeds": list(args.seeds),
                 "scenarios": list(args.scenarios)},
        "total_timesteps": args.total_timesteps, "teams": args.teams,
        "train_horizon": args.train_horizon, "eval_scenarios": list(args.eval_scenarios),
        "eval_episodes": args.eval_episodes, "eval_horizon": args.eval_horizon,
        "eval_seed": train.EVAL_SEED, "quick_eval": args.quick_eval,
        "trials": trials, "sweep_seconds": sweep_s, "wall_seconds": wall,
    }
    train.write_json(out_dir / "sweep.json", summary, sanitise=True)
    print(f"report: {report} ({len(ok)}/{len(trials)} trials, {wall:.1f} s)")
    failed = [t for t in trials if t["status"] != "ok"]
    for t in failed:
        print(f"trial failed: λ={t['lambda']} seed={t['seed']} {t['scenario']}: {t['error']}",
              file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

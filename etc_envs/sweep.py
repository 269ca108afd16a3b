r"""λ × seed × scenario sweeps of learned triggers as Ray Tune trials, merged into one report.

Each trial is one :func:`etc_envs.training.train_one` run, for one communication price λ, one
training seed and one training scenario, of the configuration
``dataclasses.replace(base, seed=s, lambdas=(lam,), scenarios=(scenario,))``; it is then
evaluated on held-out seeds (:data:`etc_envs.training.EVAL_SEED`) on every evaluation
scenario and reports its Pareto points to Tune. After the sweep the driver evaluates the
analytic baseline families once per evaluation scenario and writes ONE merged report to
``OUT/<name>/``: ``pareto.csv``, ``pareto.png``, ``report.md`` and ``sweep.json`` (the grid,
the base configuration, each trial's wall time and the total wall time). Models are saved
under ``OUT/<name>/trials/<trial>/``; Tune's own records under ``OUT/<name>/tune/``
(``--storage DIR``: ``DIR/<name>/``).

The command line (``sweep.py``) is :class:`SweepConfig`: every field of
:class:`~etc_envs.training.Config` (``--lambdas`` and ``--scenarios`` are grid axes, and
``--seeds`` replaces ``--seed``), plus the grid's seeds, the evaluation horizon, the sweep's
name and the Ray flags.

Ray is an optional extra: ``pip install ".[ray]"``. Without ``--address`` the sweep starts a
private local Ray instance (``--num-cpus`` CPUs, no dashboard); with ``--address ADDR`` (for
example ``auto`` or ``ray://head:10001``) it joins a running cluster and ships the repository
to the workers as the job's working directory. On a cluster, pass a ``--storage`` every node
can reach (a shared path or a ``s3://`` URI); models stay on the node that trained them unless
``--out`` is on a shared filesystem.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import tyro

from etc_envs.baselines.learned import LearnedTrigger
from etc_envs.checks import UsageError, json_text
from etc_envs.experiments.benchmark import evaluate_policy_row
from etc_envs.experiments.cluster import (  # the Ray address rules, shared with benchmark
    _EXCLUDES,
    _ROOT,
    CONNECT_TIMEOUT_S,
    _held_stderr_fd,
    check_reachable,
    parse_address,
)
from etc_envs.runs import check_output_dir, interruptible, write_json
from etc_envs.scenarios import make_scenario
from etc_envs.training import (
    EVAL_SEED,
    MAX_SEED,
    Config,
    base_spec,
    best_teacher,
    check_horizon,
    check_name,
    known_teachers,
    parse_cli,
    remember_teachers,
    seed_everything,
    train_one,
)

__all__ = ["SweepConfig", "parse_args", "parse_address", "CONNECT_TIMEOUT_S", "trial_config",
           "trial_label", "run_trial", "run_sweep", "main"]



def _sweep_base() -> Config:
    return Config(out="sweeps", scenarios=("paper-sim-all",), eval_scenarios=("paper-sim-all",),
                  progress=False)


def _local_cpus(num_cpus: int | None) -> int:
    """The CPUs a local Ray instance gets: ``--num-cpus``, or this machine's."""
    return num_cpus if num_cpus is not None else os.cpu_count() or 1


@dataclass
class SweepConfig:
    """Run λ × seed × scenario sweeps of learned triggers as Ray Tune trials, in one report."""

    base: Annotated[Config, tyro.conf.arg(name="")] = field(default_factory=_sweep_base)
    """every trial's configuration (its --lambdas and --scenarios are grid axes)"""
    seeds: tuple[int, ...] = (1, 2, 3)
    """training seeds, a grid axis (each trial's --seed)"""
    mix: bool = False
    """train every trial on all --scenarios together (one policy for all of them) instead of
    one trial per training scenario"""
    eval_horizon: float | None = None
    """evaluation episode length in s (default: the scenario's)"""
    name: str | None = None
    """sweep name (default: sweep__<unix time>); the sweep writes OUT/<name>/"""
    storage: str | None = None
    """Tune storage path (default: OUT/<name>/tune)"""
    address: str | None = None
    """address of a running Ray cluster: auto, ray://HOST:PORT or HOST:PORT (default, or
    local: start a private instance on this machine)"""
    num_cpus: int | None = None
    """CPUs of the local Ray instance (default: all of this machine)"""
    cpus_per_trial: float = 1.0
    """CPUs Tune reserves for each trial"""

    def __post_init__(self) -> None:
        """Check every field before any work starts (one trial's config per scenario).

        Raises:
            ValueError: one line naming the flag and what is wrong with it.
        """
        if not isinstance(self.base, Config):
            raise UsageError(f"base must be a Config, got {type(self.base).__name__}")
        if not self.seeds:
            raise UsageError("--seeds needs at least one seed")
        for seed in self.seeds:
            if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
                raise UsageError(f"--seeds must be integers in [0, {MAX_SEED}], got {seed!r}")
        if len(set(self.seeds)) != len(self.seeds):
            raise UsageError("--seeds has a value twice")
        if self.num_cpus is not None and self.num_cpus < 1:
            raise UsageError(f"--num-cpus must be >= 1, got {self.num_cpus}")
        if not (math.isfinite(self.cpus_per_trial) and self.cpus_per_trial > 0):
            raise UsageError(f"--cpus-per-trial must be positive and finite, "
                             f"got {self.cpus_per_trial}")
        if self.base.resume is not None:
            raise UsageError("--resume continues one train.py run; a sweep cannot be resumed "
                             "(run the sweep again, or resume a trial's folder with train.py)")
        kind, _, _ = parse_address(self.address)
        if kind == "local" and self.cpus_per_trial > _local_cpus(self.num_cpus):
            raise UsageError(f"--cpus-per-trial {self.cpus_per_trial:g} is more than the "
                             f"{_local_cpus(self.num_cpus)} CPUs of the local Ray instance "
                             "(--num-cpus, default this machine's): no trial could start")
        check_horizon(self.eval_horizon, list(self.base.eval_scenarios), "--eval-horizon")
        self.name = check_name(self.name or f"sweep__{int(time.time())}", "--name")
        if self.storage is not None and "://" not in self.storage:
            check_output_dir(self.storage, "--storage")
        for scenario in self.train_sets:   # the rest of what a trial checks
            trial_config(self.base, self.base.lambdas[0], self.seeds[0], scenario,
                         str(self.out_dir / "trials"))

    @property
    def train_sets(self) -> list[str]:
        """The scenario axis: each training scenario, or all of them joined by ``+``."""
        return ["+".join(self.base.scenarios)] if self.mix else list(self.base.scenarios)

    @property
    def out_dir(self) -> Path:
        """``OUT/<name>``, where the sweep writes."""
        return Path(self.base.out) / str(self.name)


def parse_args(argv: list[str] | None = None, prog: str = "sweep.py") -> SweepConfig:
    """The :class:`SweepConfig` of the command line (``--help`` lists every flag).

    Raises:
        SystemExit: 0 after ``--help``; 2 after a one-line error on stderr.
    """
    return parse_cli(SweepConfig, argv, prog)


def trial_config(base: Config, lam: float, seed: int, scenario: str, trials_dir: str) -> Config:
    """The configuration of one trial: ``base`` at one grid point, writing to ``trials_dir``.

    Its ``__post_init__`` checks it again.
    """
    return dataclasses.replace(base, seed=int(seed), lambdas=(float(lam),),
                               scenarios=tuple(str(scenario).split("+")), distribution=None,
                               progress=False, out=str(trials_dir), resume=None, train_seeds=1)


def trial_label(lam: float, seed: int, scenario: str, multi_scenario: bool) -> str:
    """The report label of one learned point, e.g. ``"learned λ=0.001 seed=1"``.

    Args:
        lam: communication price λ.
        seed: training seed.
        scenario: training scenario.
        multi_scenario: whether the grid has several training scenarios (then it is named).
    """
    label = f"learned λ={lam:g} seed={seed}"
    return f"{label} on {scenario}" if multi_scenario else label


def run_trial(config: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one (λ, seed, training scenario) trial; works with or without Ray.

    Args:
        config: ``lam``, ``seed``, ``scenario`` (the grid point), ``base`` (the base
            :class:`Config` as a dict), ``eval_horizon``, ``multi_scenario`` and
            ``trials_dir`` (absolute).

    Returns:
        The trial's result: ``points_json`` (its Pareto points, a JSON list of CSV rows, one
        per evaluation scenario), ``mean_disagreement`` and ``events_per_agent_per_s``
        (averaged over those points), ``train_seconds``, ``wall_seconds`` and ``model``.
    """
    t0 = time.time()
    import numpy as np

    lam, seed, scenario = float(config["lam"]), int(config["seed"]), str(config["scenario"])
    cfg = trial_config(Config(**config["base"]), lam, seed, scenario, config["trials_dir"])
    remember_teachers(config.get("teachers") or {})
    seed_everything(seed)
    run_dir = Path(config["trials_dir"]) / f"{scenario}__lambda{lam:g}__seed{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    model = train_one(cfg, lam, run_dir)
    train_s = time.time() - t0
    label = trial_label(lam, seed, scenario, bool(config["multi_scenario"]))
    points = []
    policy = LearnedTrigger(model)
    for name in cfg.eval_scenarios:
        sc = make_scenario(name, horizon=config["eval_horizon"])
        if policy.continuous:   # its base rule there: the one it trained on, else tuned for λ
            policy = policy.for_scenario(sc, fallback=base_spec(
                cfg, make_scenario(name, horizon=cfg.horizon), lam))
        point = evaluate_policy_row(sc, policy, label=label, episodes=cfg.eval_episodes,
                                    seed=EVAL_SEED, price=lam,
                                    safety_threshold=cfg.safety_threshold)
        points.append({**point, "lambda": lam, "train_seed": seed, "train_scenario": scenario})
    return {"points_json": json_text(points, nonfinite="keep"),
            "mean_disagreement": float(np.mean([p["mean_disagreement"] for p in points])),
            "events_per_agent_per_s": float(np.mean([p["events_per_agent_per_s"]
                                                     for p in points])),
            "train_seconds": train_s, "wall_seconds": time.time() - t0, "model": str(model)}


def _teachers(cfg: SweepConfig) -> dict[str, str]:
    """Rules the trials need, chosen once in the driver.

    The teachers of ``--warm-start best`` (binary), or the base rules of a threshold action
    on every training and evaluation scenario.
    """
    if cfg.base.action == "threshold":
        for scenario in dict.fromkeys((*cfg.base.scenarios, *cfg.base.eval_scenarios)):
            sc = make_scenario(scenario, horizon=cfg.base.horizon)
            for lam in cfg.base.lambdas:
                base_spec(cfg.base, sc, lam)
        return known_teachers()
    if cfg.base.warm_start != "best":
        return {}
    for scenario in cfg.base.scenarios:
        sc = make_scenario(scenario, horizon=cfg.base.horizon)
        for lam in cfg.base.lambdas:
            best_teacher(sc, lam, episodes=cfg.base.tune_episodes, quick=cfg.base.quick_eval,
                         prices=cfg.base.lambdas)
    return known_teachers()


def _tune_trial(config: dict[str, Any]) -> None:
    """Tune function trainable: run one trial and report its result once."""
    from ray import tune

    tune.report(run_trial(config))


def _quiet_ray_env() -> None:
    """Environment variables that make Ray and Tune start fast and print little."""
    # Tune's own SIGINT handler stops the trials and returns as if they had failed; without
    # it Ctrl-C is a KeyboardInterrupt, which main() turns into one line and exit 130
    for key, value in {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AIR_NEW_OUTPUT": "0",
                       "RAY_DEDUP_LOGS": "1", "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC"
                       "_THRESHOLD_S": "1000", "TUNE_DISABLE_SIGINT_HANDLER": "1"}.items():
        os.environ.setdefault(key, value)


def _init_ray(cfg: SweepConfig) -> None:
    """Start a local Ray instance or connect to ``--address``."""
    import logging

    import ray

    quiet = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
             "logging_level": logging.WARNING}
    if parse_address(cfg.address)[0] != "local":
        runtime_env = {"working_dir": str(_ROOT), "excludes": _EXCLUDES,
                       "env_vars": {"OMP_NUM_THREADS": "1"}}
        ray.init(address=cfg.address, runtime_env=runtime_env, **quiet)
    else:
        # local workers find etc_envs where this process found it (installed or a checkout)
        path = os.pathsep.join(p for p in (str(_ROOT), os.environ.get("PYTHONPATH")) if p)
        runtime_env = {"env_vars": {"PYTHONPATH": path, "OMP_NUM_THREADS": "1"}}
        # "local", never None: with None, Ray joins the cluster `ray start` last recorded on
        # this machine (/tmp/ray/ray_current_cluster, stale or not) and refuses num_cpus
        ray.init(address="local", num_cpus=cfg.num_cpus, runtime_env=runtime_env,
                 object_store_memory=200 * 1024 ** 2, **quiet)


def run_sweep(cfg: SweepConfig) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Run the grid as Tune trials (Ray already initialised).

    Returns:
        The learned points of every finished trial and one record per trial (grid point,
        status, wall time, model path or error).
    """
    from ray import tune

    out_dir = cfg.out_dir.resolve()
    storage = cfg.storage or str(out_dir)
    if "://" not in storage:
        storage = str(Path(storage).resolve())
    base = cfg.base
    param_space = {
        "lam": tune.grid_search(list(base.lambdas)),
        "seed": tune.grid_search(list(cfg.seeds)),
        "scenario": tune.grid_search(cfg.train_sets),
        "base": dataclasses.asdict(base), "eval_horizon": cfg.eval_horizon,
        "multi_scenario": len(cfg.train_sets) > 1, "trials_dir": str(out_dir / "trials"),
        "teachers": _teachers(cfg),
    }
    tuner = tune.Tuner(
        tune.with_resources(_tune_trial, {"cpu": cfg.cpus_per_trial}),
        param_space=param_space,
        tune_config=tune.TuneConfig(num_samples=1),
        run_config=tune.RunConfig(name="tune" if cfg.storage is None else cfg.name,
                                  storage_path=storage, verbose=0,
                                  failure_config=tune.FailureConfig(max_failures=0)),
    )
    results = tuner.fit()
    points: list[dict[str, Any]] = []
    trials: list[dict[str, Any]] = []
    for res in results:
        grid = res.config or {}
        record: dict[str, Any] = {"lambda": grid.get("lam"), "seed": grid.get("seed"),
                                  "scenario": grid.get("scenario")}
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


def main(argv: list[str] | None = None, prog: str = "sweep.py") -> int:
    """Run the sweep, evaluate the baselines, write the merged report.

    Every input is checked before any folder is made: the flags, Ray's presence,
    ``--address`` (its form, then a TCP connection within :data:`CONNECT_TIMEOUT_S`), Ray's
    start, and ``--cpus-per-trial`` against the CPUs there are. A bad one is one line
    ``PROG: error: ... (see --help)`` on stderr (warnings raised while checking are shown
    only when the checks pass). Ctrl-C is one line ``PROG: interrupted``, exit status 130.

    Args:
        argv: arguments without the program name (``None``: ``sys.argv[1:]``).
        prog: the program name in messages (``sweep.py``, or ``etc-envs sweep``).

    Returns:
        0 on success, 1 when a trial failed (the report holds the others), 2 on a bad
        input or without Ray, 130 after Ctrl-C.
    """
    interruptible()
    try:
        return _main(argv, prog)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def _error(prog: str, message: str) -> int:
    """Print ``PROG: error: MESSAGE (see --help)`` on stderr; return exit status 2."""
    print(f"{prog}: error: {' '.join(message.split())} (see --help)", file=sys.stderr)
    return 2


def _prepare(cfg: SweepConfig, prog: str) -> tuple[int | None, bool]:
    """Reach Ray, check the CPUs, make the folders.

    Returns:
        ``(exit code, False)`` after a one-line error (Ray shut down again), else
        ``(None, owns_ray)``: whether this call started Ray (then the caller shuts it down).
    """
    import ray

    _quiet_ray_env()
    try:
        check_reachable(cfg.address)
    except ValueError as exc:
        return _error(prog, str(exc)), False
    owns_ray = not ray.is_initialized()
    joins = parse_address(cfg.address)[0] != "local"   # a local start spawns Ray's daemons
    if owns_ray:
        try:
            with _held_stderr_fd() if joins else contextlib.nullcontext():
                _init_ray(cfg)
        except Exception as exc:  # noqa: BLE001 - Ray raises many kinds on a bad cluster
            ray.shutdown()
            where = f"--address {cfg.address}" if cfg.address else "the local Ray instance"
            message = " ".join(str(exc).split())[:300]
            return _error(prog, f"{where}: Ray did not start ({type(exc).__name__}: "
                          f"{message})"), False
    folders = [cfg.out_dir] if cfg.storage is None or "://" in cfg.storage else [
        Path(cfg.storage), cfg.out_dir]
    try:
        cpus = float(ray.cluster_resources().get("CPU", 0))
        if cfg.cpus_per_trial > cpus:
            raise UsageError(f"--cpus-per-trial {cfg.cpus_per_trial:g} is more than the "
                             f"{cpus:g} CPUs of the Ray cluster: no trial could start")
        for folder in folders:
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UsageError(f"cannot create {folder}: {exc}") from None
    except ValueError as exc:
        if owns_ray:
            ray.shutdown()
        return _error(prog, str(exc)), False
    except BaseException:
        if owns_ray:
            ray.shutdown()
        raise
    return None, owns_ray


def _main(argv: list[str] | None, prog: str) -> int:
    """:func:`main` without its Ctrl-C handling."""
    with warnings.catch_warnings(record=True) as held:
        try:
            cfg = parse_args(argv, prog)
        except SystemExit as exc:  # --help (0) or a one-line usage error (2), already printed
            return exc.code if isinstance(exc.code, int) else 2
        try:
            import ray
            from ray import tune  # noqa: F401
        except ImportError:
            return _error(prog, 'needs Ray Tune: pip install "etc-envs[ray]" (in a checkout: '
                      'pip install ".[ray]")')
        t0 = time.time()
        code, owns_ray = _prepare(cfg, prog)
        if code is not None:
            return code
    for w in held:   # the inputs are good: what was held back is shown now
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    base, out_dir = cfg.base, cfg.out_dir
    try:
        learned, trials = run_sweep(cfg)
        resources = ray.cluster_resources()
    finally:
        if owns_ray:
            ray.shutdown()
    sweep_s = time.time() - t0

    import torch

    torch.set_num_threads(1)
    from etc_envs.experiments.benchmark import run_benchmark  # at each call: tests replace it

    ok = [t for t in trials if t["status"] == "ok"]
    where = f"the Ray cluster at {cfg.address}" if cfg.address else "a local Ray instance"
    notes = [f"Sweep `{cfg.name}`: {len(trials)} Ray Tune trials ({len(ok)} finished) on "
             f"{where} ({resources.get('CPU', 0):g} CPUs, {cfg.cpus_per_trial:g} per trial): "
             f"λ ∈ {{{', '.join(f'{lam:g}' for lam in base.lambdas)}}} × seeds "
             f"{{{', '.join(map(str, cfg.seeds))}}} × training scenarios "
             f"{{{', '.join(base.scenarios)}}}, PPO with {base.total_timesteps} agent-steps "
             "per trial.",
             f"Evaluated on {base.eval_episodes} held-out episodes (seed {EVAL_SEED})"
             + (f", horizon {cfg.eval_horizon:g} s" if cfg.eval_horizon else "") + ".",
             f"Trials took {sweep_s:.0f} s (Ray start included)."]
    _, report = run_benchmark([make_scenario(name, horizon=cfg.eval_horizon)
                               for name in base.eval_scenarios], out_dir,
                              eval_episodes=base.eval_episodes, eval_seed=EVAL_SEED,
                              quick=base.quick_eval, extra_points=learned,
                              title=f"etc-envs sweep report: {cfg.name}", notes=notes)
    wall = time.time() - t0
    summary = {
        "name": cfg.name, "ray_version": ray.__version__, "address": cfg.address,
        "cluster_cpus": resources.get("CPU"), "cpus_per_trial": cfg.cpus_per_trial,
        "grid": {"lambdas": list(base.lambdas), "seeds": list(cfg.seeds),
                 "scenarios": list(base.scenarios)},
        "total_timesteps": base.total_timesteps, "teams": base.teams,
        "train_horizon": base.horizon, "eval_scenarios": list(base.eval_scenarios),
        "eval_episodes": base.eval_episodes, "eval_horizon": cfg.eval_horizon,
        "eval_seed": EVAL_SEED, "quick_eval": base.quick_eval, "base": dataclasses.asdict(base),
        "trials": trials, "sweep_seconds": sweep_s, "wall_seconds": wall,
    }
    write_json(out_dir / "sweep.json", summary, sanitise=True)
    print(f"report: {report} ({len(ok)}/{len(trials)} trials, {wall:.1f} s)")
    failed = [t for t in trials if t["status"] != "ok"]
    for t in failed:
        print(f"trial failed: λ={t['lambda']} seed={t['seed']} {t['scenario']}: {t['error']}",
              file=sys.stderr)
    return 1 if failed else 0

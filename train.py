"""Train learned triggering policies with PPO and compare them with the analytic triggers.

The main job of etc-envs: ``python train.py`` trains one shared policy that decides, for
every robot and the leader, when to broadcast; then it evaluates it on held-out seeds with
the paper's event trigger (swept over its thresholds), periodic, relative and random-skip
baselines, and writes ``runs/<run-name>/`` with ``config.json``, the model zips,
``metrics.json``, ``pareto.csv``, ``pareto.png`` and ``report.md``.

Examples:
    python train.py                                  # default budget (< 20 min on 2 cores)
    python train.py --total-timesteps 4096 --out /tmp/runs --eval-episodes 2 --quick-eval
    python train.py --lambdas 0.003 0.01 0.03         # a sweep of the communication price
    python train.py --distribution random-dag        # train on random DAGs, paper held out
    python train.py --resume runs/<run-name> --total-timesteps 2000000
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Evaluation seeds start here; training seeds are ``seed + k`` far below it (the same value
#: as ``etc_envs.tuning.EVAL_SEED``; the families are tuned on ``tuning.TUNE_SEED``).
EVAL_SEED = 1_000_000
#: Config fields a ``--resume`` may change (the budget to reach, output verbosity).
RESUME_OVERRIDES = frozenset({"total_timesteps", "progress", "resume"})


@dataclass
class Config:
    """Training configuration (every field is a ``--flag``)."""

    exp_name: str = "ppo_trigger"
    """name of the experiment, part of the run name"""
    seed: int = 1
    """seed of the training run (Python, NumPy, torch and the simulators)"""
    scenarios: tuple[str, ...] = ("paper-sim-all", "paper-sim-partial")
    """scenarios trained on (their episodes use training seeds; evaluation uses held-out seeds)"""
    distribution: str | None = None
    """'random-dag': train on random rooted DAGs of 4-12 robots with random references instead"""
    eval_scenarios: tuple[str, ...] = ("paper-sim-all", "paper-sim-partial")
    """scenarios of the held-out evaluation and Pareto report"""
    total_timesteps: int = 6_000_000
    """agent-steps of training per communication price"""
    lambdas: tuple[float, ...] = (0.001, 0.003)
    """communication prices λ (one policy per value)"""
    reward: str = "team"
    """reward form: 'team' (shared) or 'local' (own disagreement and own broadcasts)"""
    objective: str = "tracking"
    """reward's error term: 'tracking' ‖δ‖, 'excess' ‖δ‖−‖δ_ideal‖ or 'fidelity' ‖X−X_ideal‖"""
    teams: int = 4
    """parallel teams per training scenario (each robot of each team is one SB3 sub-env)"""
    horizon: float | None = None
    """training episode length in seconds (None: the scenario's horizon)"""
    safety_threshold: float | None = None
    """force a broadcast when ‖e_i‖ reaches this cap, scenario units (theorem with g = cap)"""
    n_steps: int = 64
    """PPO rollout length per sub-env"""
    n_minibatches: int = 4
    """PPO minibatches per epoch (minibatch size = n_steps * sub-envs / n_minibatches)"""
    n_epochs: int = 5
    """PPO epochs per update"""
    learning_rate: float = 1e-4
    """Adam learning rate"""
    gamma: float = 0.995
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE λ"""
    ent_coef: float = 0.0
    """entropy bonus"""
    warm_start: str = "etc"
    """behaviour-clone this trigger SPEC before PPO (e.g. 'etc', 'relative:0.1'), or 'none'"""
    warm_start_steps: int = 2000
    """environment steps (of every sub-env) collected under the warm-start trigger"""
    eval_episodes: int = 32
    """held-out episodes per evaluated policy (paired: every policy sees the same ones)"""
    tune_episodes: int = 8
    """episodes per grid point when the analytic families are tuned (tuning seeds)"""
    quick_eval: bool = False
    """tune short baseline grids only (for smoke tests)"""
    out: str = "runs"
    """output directory; the run writes OUT/<run-name>/"""
    resume: str | None = None
    """continue the run in this directory (its config; models continue training)"""
    checkpoint_freq: int = 1_000_000
    """agent-steps between checkpoints"""
    progress: bool = True
    """show progress bars"""


def _field_docs(cls: type) -> dict[str, str]:
    """The docstring line under each dataclass field (cleanrl/tyro style)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = nxt.value.value  # type: ignore[union-attr]
    return docs


def parse_args(argv: list[str] | None = None) -> Config:
    """Build a :class:`Config` from the command line (``--help`` lists every field)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    docs = _field_docs(Config)
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        default = f.default
        kind = str(f.type)
        if kind == "bool":
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                                help=docs.get(f.name, ""))
        elif kind.startswith("tuple"):
            item = float if "float" in kind else str
            parser.add_argument(flag, nargs="+", type=item, default=default,
                                help=docs.get(f.name, ""))
        else:
            base = int if kind.startswith("int") else float if kind.startswith("float") else str
            conv = base
            if "None" in kind:
                def conv(text: str, base: type = base) -> object:
                    return None if text.lower() == "none" else base(text)
            parser.add_argument(flag, type=conv, default=default, help=docs.get(f.name, ""))
    args = vars(parser.parse_args(argv))
    cfg = Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in args.items()})
    for name in ("total_timesteps", "teams", "n_steps", "n_minibatches", "n_epochs",
                 "eval_episodes", "tune_episodes", "checkpoint_freq", "warm_start_steps"):
        if getattr(cfg, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    for name in ("horizon", "safety_threshold"):
        value = getattr(cfg, name)
        if value is not None and not (np.isfinite(value) and value > 0):
            parser.error(f"--{name.replace('_', '-')} must be positive (or None)")
    from etc_envs.scenarios import SCENARIO_NAMES

    for name in cfg.scenarios + cfg.eval_scenarios:
        if name not in SCENARIO_NAMES:
            parser.error(f"unknown scenario {name!r}; choose from {', '.join(SCENARIO_NAMES)}")
    from etc_envs.core import check_objective, check_reward_mode

    try:
        check_reward_mode(cfg.reward)
        check_objective(cfg.objective)
    except ValueError as exc:
        parser.error(f"--{exc}")
    if any(lam < 0 for lam in cfg.lambdas):
        parser.error("--lambdas must be non-negative")
    if cfg.warm_start != "none":
        from baselines.spec import parse_policy

        try:
            parse_policy(cfg.warm_start)
        except ValueError as exc:
            parser.error(f"--warm-start: {exc}")
    if cfg.distribution not in (None, "random-dag"):
        parser.error("--distribution must be 'random-dag' (or omitted)")
    return cfg


def explicit_fields(argv: list[str] | None) -> set[str]:
    """Config fields given on the command line (``--no-progress`` counts as ``progress``)."""
    names = {f.name for f in dataclasses.fields(Config)}
    given = set()
    for token in sys.argv[1:] if argv is None else argv:
        if token.startswith("--"):
            name = token[2:].split("=", 1)[0].replace("-", "_")
            name = name[3:] if name.startswith("no_") and name[3:] in names else name
            if name in names:
                given.add(name)
    return given


def seed_everything(seed: int) -> None:
    """The one seeding block: Python, NumPy's legacy global state and torch.

    Torch runs on one thread with deterministic algorithms, so a run's parameters depend on
    its seed and configuration only, never on the machine's load (nothing in training reads
    a clock). Across machines, floating-point differences of the CPU and the BLAS build can
    still change the trained parameters.
    """
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)


def unique_run_dir(out: Path, name: str) -> Path:
    """Create and return ``out/name``, or ``out/name-2``, ``-3``, ... if that exists.

    ``mkdir`` without ``exist_ok`` is atomic, so two runs started in the same second (the
    run name holds the time in seconds) never share a folder.
    """
    out.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        path = out / (name if k == 1 else f"{name}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RuntimeError(f"could not create a run folder for {name} in {out}")


def training_scenarios(cfg: Config) -> list:
    """The scenarios the policy trains on (a random-DAG family or named scenarios)."""
    from etc_envs.scenarios import make_scenario

    horizon = cfg.horizon
    if cfg.distribution == "random-dag":
        rng = np.random.default_rng(cfg.seed)
        sizes = rng.integers(4, 13, size=6)
        return [make_scenario("random-dag", n=int(n), topology_seed=int(rng.integers(1 << 30)),
                              horizon=horizon) for n in sizes]
    return [make_scenario(name, horizon=horizon) for name in cfg.scenarios]


def warm_start(model, env, spec: str, steps: int, seed: int, epochs: int = 20,  # noqa: ANN001
               batch: int = 4096) -> float:
    """Behaviour-clone an analytic trigger into ``model``'s policy; returns its accuracy.

    The trigger (a policy SPEC such as ``etc`` or ``relative:0.1``) runs on the training
    simulators for ``steps`` steps; the shared policy is fitted to its decisions on every
    agent's local observation. The paper trigger is a function of that observation
    (feature 0 is ``‖e_i‖/g(t)``; it fires at 1), so the policy can represent it. Starting PPO
    there, instead of from a coin flip per step, lets it look for improvements on it.
    """
    import torch

    from baselines.spec import parse_policy

    policies = [parse_policy(spec) for _ in env.sims]
    obs = env.reset()
    xs, ys = [], []
    for _ in range(steps):
        actions = np.concatenate([pol(sim).ravel() for pol, sim in zip(policies, env.sims,
                                                                        strict=True)])
        xs.append(obs)
        ys.append(actions)
        obs, _, _, _ = env.step(actions.astype(np.int64))
    x = torch.as_tensor(np.concatenate(xs))
    y = torch.as_tensor(np.concatenate(ys)).long()
    policy = model.policy
    optim = torch.optim.Adam(policy.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        for idx in torch.randperm(len(x), generator=gen).split(batch):
            loss = -policy.get_distribution(x[idx]).log_prob(y[idx]).mean()
            optim.zero_grad()
            loss.backward()
            optim.step()
    with torch.no_grad():
        pred = policy.get_distribution(x).distribution.probs.argmax(-1)
    return float((pred == y).float().mean())


def train_one(cfg: Config, price: float, run_dir: Path) -> Path:
    """Train (or continue) the policy for one communication price; returns its zip."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CheckpointCallback
    from stable_baselines3.common.vec_env import VecMonitor

    from etc_envs.envs.sb3_vec_env import TriggerVecEnv

    tag = f"lambda{price:g}"
    model_path = run_dir / f"model_{tag}.zip"
    ckpt_dir = run_dir / "checkpoints" / tag
    checkpoints = sorted(ckpt_dir.glob("*.zip"), key=lambda p: p.stat().st_mtime)
    start = model_path if model_path.exists() else (checkpoints[-1] if checkpoints else None)
    resumed = PPO.load(start, device="cpu") if cfg.resume and start is not None else None
    done = 0 if resumed is None else resumed.num_timesteps
    # a resumed run's environments continue from fresh seeds, not the first episodes again
    env = VecMonitor(TriggerVecEnv(training_scenarios(cfg), teams=cfg.teams, price=price,
                                   reward=cfg.reward,  # type: ignore[arg-type]
                                   safety_threshold=cfg.safety_threshold,
                                   seed=cfg.seed + done,
                                   objective=cfg.objective))  # type: ignore[arg-type]
    if resumed is not None:
        model = resumed
        model.set_env(env)
        print(f"resuming {tag} from {start} at {model.num_timesteps} agent-steps")
    else:
        batch_size = max(1, cfg.n_steps * env.num_envs // cfg.n_minibatches)
        model = PPO("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=batch_size,
                    n_epochs=cfg.n_epochs, learning_rate=cfg.learning_rate, gamma=cfg.gamma,
                    gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef, seed=cfg.seed,
                    policy_kwargs={"net_arch": [64, 64]},
                    tensorboard_log=str(run_dir / "tb"), device="cpu", verbose=0)
        if cfg.warm_start != "none":
            acc = warm_start(model, env.venv, cfg.warm_start, cfg.warm_start_steps, cfg.seed)
            print(f"{tag}: warm start from {cfg.warm_start}, accuracy {acc:.4f}")
    remaining = cfg.total_timesteps - model.num_timesteps
    if remaining > 0:
        every = max(1, cfg.checkpoint_freq // env.num_envs)
        callback = CheckpointCallback(every, str(ckpt_dir), name_prefix=tag)
        model.learn(remaining, callback=callback, tb_log_name=tag,
                    reset_num_timesteps=False, progress_bar=cfg.progress)
    model.save(model_path)
    env.close()
    return model_path


def main(argv: list[str] | None = None) -> int:
    """Train, evaluate on held-out seeds, write the report; returns an exit code."""
    cfg = parse_args(argv)
    if cfg.resume:
        run_dir = Path(cfg.resume)
        saved = run_dir / "config.json"
        if not saved.is_file():
            print(f"train.py: error: no config.json in {run_dir}", file=sys.stderr)
            return 2
        old = json.loads(saved.read_text())
        given = explicit_fields(argv)
        changed = sorted(given - RESUME_OVERRIDES)
        if changed:
            print("train.py: error: --resume continues the saved config; it cannot change "
                  + ", ".join("--" + c.replace("_", "-") for c in changed), file=sys.stderr)
            return 2
        keep = {k: getattr(cfg, k) for k in given & RESUME_OVERRIDES}
        cfg = Config(**{**{k: tuple(v) if isinstance(v, list) else v for k, v in old.items()},
                        **keep, "resume": cfg.resume})
    else:
        tag = cfg.distribution or "+".join(cfg.scenarios)
        run_name = f"{tag}__{cfg.exp_name}__{cfg.seed}__{int(time.time())}"
        run_dir = unique_run_dir(Path(cfg.out), run_name)
    (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    print(f"run directory: {run_dir}")

    # --- seeding: one block, everything else draws from seeded generators
    seed_everything(cfg.seed)
    from etc_envs.benchmark import run_benchmark
    from etc_envs.scenarios import make_scenario

    t0 = time.time()
    models = {price: train_one(cfg, price, run_dir) for price in cfg.lambdas}
    train_s = time.time() - t0

    labels = {f"learned λ={price:g}": str(path) for price, path in models.items()}
    notes = [f"Run `{run_dir.name}`: PPO, {cfg.total_timesteps} agent-steps per λ, objective "
             f"`{cfg.objective}`, trained on {cfg.distribution or ', '.join(cfg.scenarios)} "
             f"(seeds from {cfg.seed}); training took {train_s:.0f} s."]
    if cfg.safety_threshold is not None:
        notes.append(f"Safety cap ‖e_i‖ ≤ {cfg.safety_threshold:g} on the learned policies: "
                     "forced broadcasts are counted in their rows (`forced_events`).")
    points, report = run_benchmark(
        [make_scenario(name) for name in cfg.eval_scenarios], run_dir, policies=labels,
        prices={label: price for label, price in zip(labels, models, strict=True)},
        tune_episodes=cfg.tune_episodes, eval_episodes=cfg.eval_episodes,
        quick=cfg.quick_eval, safety_threshold=cfg.safety_threshold,
        title=f"etc-envs training report: {run_dir.name}", notes=notes,
        progress=cfg.progress)
    wall = time.time() - t0
    (run_dir / "metrics.json").write_text(json.dumps(
        {"points": points, "train_seconds": train_s, "wall_seconds": wall,
         "models": {f"{k:g}": str(v) for k, v in models.items()}}, indent=1))
    print(f"report: {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

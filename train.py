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
import io
import json
import math
import numbers
import os
import random
import re
import sys
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, NoReturn

import numpy as np

#: Evaluation seeds start here; training seeds are ``seed + k`` far below it (the same value
#: as ``etc_envs.tuning.EVAL_SEED``; the families are tuned on ``tuning.TUNE_SEED``).
EVAL_SEED = 1_000_000
#: Config fields a ``--resume`` may change (the budget to reach, output verbosity; the trust
#: opt-in always comes from the command line, never from a saved config).
RESUME_OVERRIDES = frozenset({"total_timesteps", "progress", "resume", "trust_policy_file"})
#: Config fields a saved ``config.json`` may lack (added after runs were saved without them).
RESUME_OPTIONAL = frozenset({"trust_policy_file"})
#: Largest seed (NumPy's legacy seeding takes 32 bits).
MAX_SEED = 2**32 - 1
#: Run and sweep names: a letter or digit, then letters, digits, ``.``, ``_``, ``+``, ``-``.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,119}")


class OneLineArgumentParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line, ``PROG: error: MESSAGE (see --help)``, exit 2."""

    def error(self, message: str) -> NoReturn:  # noqa: D102
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())} (see --help)\n")


def check_name(name: object, flag: str) -> str:
    """A run or sweep name usable as one folder name (no separators, no leading dot).

    Raises:
        ValueError: the name could leave its output folder or is not a plain folder name.
    """
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ValueError(f"{flag} must be 1-120 letters, digits, '.', '_', '+' or '-', starting "
                         f"with a letter or digit (it names a folder), got {name!r}")
    return name


def check_output_dir(path: object, flag: str, *, must_exist: bool = False) -> Path:
    """A folder that exists or can be created, and that this process may write in.

    Nothing is created; the nearest existing ancestor of a missing folder must be a writable
    directory.

    Raises:
        ValueError: the path is empty, is (or lies below) a file, is missing while
            ``must_exist``, or is not writable.
    """
    if not isinstance(path, str) or not path.strip():
        raise ValueError(f"{flag} must be a folder path, got {path!r}")
    target = Path(path).absolute()
    if target.exists():
        if not target.is_dir():
            raise ValueError(f"{flag} {path} is not a directory")
    elif must_exist:
        raise ValueError(f"{flag} {path}: no such directory")
    else:
        target = next(p for p in target.parents if p.exists())
        if not target.is_dir():
            raise ValueError(f"{flag} {path} cannot be created: {target} is not a directory")
    if not os.access(target, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {path}: {target} is not writable")
    return Path(path)


def check_horizon(horizon: float | None, scenarios: list, flag: str) -> None:
    """``None``, or a finite horizon that every scenario accepts (``>= dt``, no overflow).

    Args:
        horizon: the episode length (s), or ``None`` for each scenario's own.
        scenarios: scenario names or :class:`etc_envs.scenarios.Scenario` objects.
        flag: the option named in the error.

    Raises:
        ValueError: the horizon is not a positive finite number, is shorter than a
            scenario's time step or longer than its reference allows.
    """
    if horizon is None:
        return
    if not (math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"{flag} must be a positive finite number of seconds, got {horizon}")
    from etc_envs.scenarios import make_scenario

    for scenario in scenarios:
        name = scenario if isinstance(scenario, str) else scenario.name
        try:
            sc = (make_scenario(scenario) if isinstance(scenario, str)
                  else scenario).with_horizon(horizon)
            sc.c_r  # noqa: B018 - the reference's speed bound; raises where it overflows
        except ValueError as exc:
            raise ValueError(f"{flag} {horizon:g} does not fit scenario {name}: {exc}") from None


def check_prices(prices: object, flag: str) -> tuple[float, ...]:
    """Communication prices: finite, in ``[0, MAX_PRICE]``, distinct at ``%g`` precision.

    Raises:
        ValueError: a price is not a number, is out of range, or two print the same.
    """
    from etc_envs.reward import check_price

    if not isinstance(prices, (list, tuple)) or not prices:
        raise ValueError(f"{flag} needs at least one value, got {prices!r}")
    out = []
    for price in prices:
        try:
            out.append(check_price(price))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{flag}: {exc}") from None
    tags = [f"{p:g}" for p in out]
    if len(set(tags)) != len(tags):
        raise ValueError(f"{flag} has a value twice (as printed with %g: {', '.join(tags)})")
    return tuple(out)


def _sanitise_json(obj: Any) -> Any:
    """``obj`` as strict JSON: NumPy scalars as numbers, non-finite as null, others as text."""
    if isinstance(obj, dict):
        return {str(k): _sanitise_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_sanitise_json(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj if obj is None or isinstance(obj, str) else str(obj)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``path`` through a temporary file in its folder and a rename (never half-written).

    Raises:
        OSError: the folder is not writable (the temporary file is removed).
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: Path, obj: Any, *, sanitise: bool = False, indent: int = 2) -> None:
    """Write strict JSON atomically (``allow_nan=False``; ``sanitise``: non-finite as null).

    Raises:
        ValueError: ``obj`` holds a non-finite number and ``sanitise`` is off.
    """
    text = json.dumps(_sanitise_json(obj) if sanitise else obj, indent=indent,
                      allow_nan=False)
    write_atomic(path, text.encode())


def save_model_atomic(model: Any, path: Path) -> None:
    """``model.save`` to a temporary file in ``path``'s folder, then rename onto ``path``."""
    buffer = io.BytesIO()
    model.save(buffer)
    write_atomic(path, buffer.getvalue())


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
    trust_policy_file: bool = False
    """load a --warm-start PATH.zip with SB3's pickle loader, which runs code stored in the file
    (only for files you trust; never taken from a saved config on --resume)"""

    def __post_init__(self) -> None:
        """Check every field: types, ranges, finiteness, names and paths.

        Raises:
            ValueError: one line naming the ``--flag`` and what is wrong with it.
        """
        self._check_types()
        check_name(self.exp_name, "--exp-name")
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"--seed must be in [0, {MAX_SEED}], got {self.seed}")
        from etc_envs.reward import check_objective, check_reward_mode
        from etc_envs.scenarios import SCENARIO_NAMES

        for name in ("scenarios", "eval_scenarios"):
            flag = "--" + name.replace("_", "-")
            values = getattr(self, name)
            if not values:
                raise ValueError(f"{flag} needs at least one scenario")
            for value in values:
                if value not in SCENARIO_NAMES:
                    raise ValueError(f"{flag}: unknown scenario {value!r}; choose from "
                                     f"{', '.join(SCENARIO_NAMES)}")
            if len(set(values)) != len(values):
                raise ValueError(f"{flag} names a scenario twice")
        if self.distribution not in (None, "random-dag"):
            raise ValueError("--distribution must be 'random-dag' (or omitted), "
                             f"got {self.distribution!r}")
        self.lambdas = check_prices(self.lambdas, "--lambdas")
        for name, check in (("reward", check_reward_mode), ("objective", check_objective)):
            try:
                check(getattr(self, name))
            except ValueError as exc:
                raise ValueError(f"--{name}: {exc}") from None
        for name in ("total_timesteps", "teams", "n_steps", "n_minibatches", "n_epochs",
                     "warm_start_steps", "eval_episodes", "tune_episodes", "checkpoint_freq"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, "
                                 f"got {getattr(self, name)}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"--learning-rate must be positive and finite, "
                             f"got {self.learning_rate}")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0 < value <= 1:  # NaN fails too
                raise ValueError(f"--{name.replace('_', '-')} must be in (0, 1], got {value}")
        if not (math.isfinite(self.ent_coef) and self.ent_coef >= 0):
            raise ValueError(f"--ent-coef must be finite and >= 0, got {self.ent_coef}")
        if self.safety_threshold is not None and not (
                math.isfinite(self.safety_threshold) and self.safety_threshold > 0):
            raise ValueError("--safety-threshold must be positive and finite (or None), "
                             f"got {self.safety_threshold}")
        check_horizon(self.horizon, training_scenarios(self, horizon=None), "--horizon")
        if self.warm_start != "none":
            from baselines.spec import parse_policy

            try:
                parse_policy(self.warm_start, trust=self.trust_policy_file)
            except ValueError as exc:
                raise ValueError(f"--warm-start: {exc}") from None
        if self.resume is not None:
            check_output_dir(self.resume, "--resume", must_exist=True)
        else:  # a resumed run writes into its own folder; its saved --out is not used
            check_output_dir(self.out, "--out")

    def _check_types(self) -> None:
        """Each field has its annotated type (JSON lists become tuples, ints floats)."""
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), str(f.type)
            flag = "--" + f.name.replace("_", "-")
            if value is None and "None" in kind:
                continue
            if kind.startswith("tuple"):
                if not isinstance(value, (tuple, list)):
                    raise ValueError(f"{flag} must be a list, got {value!r}")
                item = "float" if "float" in kind else "str"
                value = tuple(_typed(v, item, flag) for v in value)
            else:
                value = _typed(value, kind.split(" | ")[0], flag)
            setattr(self, f.name, value)


def _typed(value: object, kind: str, flag: str) -> Any:
    """``value`` as the type named ``kind`` (bool, int, float, str), or ValueError."""
    if kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "int":
        ok = isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
        value = int(value) if ok else value  # type: ignore[call-overload]
    elif kind == "float":
        ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
        value = float(value) if ok else value  # type: ignore[arg-type]
    else:
        ok = isinstance(value, str)
    if not ok:
        what = {"bool": "true or false", "int": "an integer", "float": "a number"}
        raise ValueError(f"{flag} must be {what.get(kind, 'a string')}, got {value!r}")
    return value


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
    """Build a :class:`Config` from the command line (``--help`` lists every field).

    Raises:
        SystemExit: 0 after ``--help``; 2 after a one-line error on stderr for a bad flag or
            value (:meth:`Config.__post_init__` checks every field).
    """
    parser = OneLineArgumentParser(prog="train.py", description=__doc__.split("\n\n")[0],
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
                conv.__name__ = base.__name__  # argparse names it in "invalid ... value"
            parser.add_argument(flag, type=conv, default=default, help=docs.get(f.name, ""))
    args = vars(parser.parse_args(argv))
    try:
        return Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in args.items()})
    except ValueError as exc:
        parser.error(str(exc))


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

    Raises:
        ValueError: ``name`` is not a plain folder name (it would leave ``out``).
        OSError: the folder cannot be created.
    """
    if not (re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", name) and len(name) <= 240):
        raise ValueError(f"run name {name!r} is not a plain folder name")
    out.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        path = out / (name if k == 1 else f"{name}-{k}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        return path
    raise RuntimeError(f"could not create a run folder for {name} in {out}")


_KEEP = object()


def training_scenarios(cfg: Config, horizon: float | None | object = _KEEP) -> list:
    """The scenarios the policy trains on (a random-DAG family or named scenarios).

    Args:
        cfg: the configuration.
        horizon: the episode length to give them (default: ``cfg.horizon``).
    """
    from etc_envs.scenarios import make_scenario

    horizon = cfg.horizon if horizon is _KEEP else horizon
    if cfg.distribution == "random-dag":
        rng = np.random.default_rng(cfg.seed)
        sizes = rng.integers(4, 13, size=6)
        return [make_scenario("random-dag", n=int(n), topology_seed=int(rng.integers(1 << 30)),
                              horizon=horizon) for n in sizes]
    return [make_scenario(name, horizon=horizon) for name in cfg.scenarios]


def warm_start(model, env, spec: str, steps: int, seed: int, epochs: int = 20,  # noqa: ANN001
               batch: int = 4096, *, trust: bool = False) -> float:
    """Behaviour-clone an analytic trigger into ``model``'s policy; returns its accuracy.

    The trigger (a policy SPEC such as ``etc`` or ``relative:0.1``) runs on the training
    simulators for ``steps`` steps; the shared policy is fitted to its decisions on every
    agent's local observation. The paper trigger is a function of that observation
    (feature 0 is ``‖e_i‖/g(t)``; it fires at 1), so the policy can represent it. Starting PPO
    there, instead of from a coin flip per step, lets it look for improvements on it.
    ``trust`` is passed to :func:`baselines.spec.parse_policy` (a model zip as the teacher).
    """
    import torch

    from baselines.spec import parse_policy

    policies = [parse_policy(spec, trust=trust) for _ in env.sims]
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


class ResumePoint(NamedTuple):
    """A saved model a run continues from (read without unpickling anything)."""

    path: Path
    num_timesteps: int
    n_updates: int
    params: dict


def read_checkpoint(path: Path) -> ResumePoint:
    """Read a model zip of this run without unpickling: its JSON ``data`` and its weights.

    The step counters come from the zip's plain JSON ``data``; the policy and optimizer
    state from its ``.pth`` entries, read with ``torch.load(weights_only=True)``.

    Raises:
        ValueError: the file is damaged (cut short, not a zip, bad JSON, missing entries,
            weights that are not plain tensors).
    """
    import torch

    from baselines.learned import read_model_data

    data = read_model_data(path)
    steps = data.get("num_timesteps")
    updates = data.get("_n_updates", 0)
    for name, value in (("num_timesteps", steps), ("_n_updates", updates)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{path}: {name} is {value!r}, not a count")
    params = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for name in ("policy", "policy.optimizer"):
                with archive.open(f"{name}.pth") as fh:
                    params[name] = torch.load(io.BytesIO(fh.read()), map_location="cpu",
                                              weights_only=True)
    except KeyError as exc:
        raise ValueError(f"{path}: incomplete model zip ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - zipfile, zlib and torch raise many kinds
        message = " ".join(str(exc).split())[:160]
        raise ValueError(f"{path}: unreadable weights ({type(exc).__name__}: {message})") \
            from None
    return ResumePoint(path, steps, updates, params)


def find_resume_point(run_dir: Path, tag: str) -> ResumePoint | None:
    """The most-trained zip of ``tag`` in ``run_dir`` that loads: the final model or a checkpoint.

    Damaged files (a save cut short by Ctrl-C or a full disk) are skipped with a warning on
    stderr naming each; the message of the run says which file it continues from.

    Returns:
        ``None`` when the run has no model or checkpoint for ``tag`` yet.

    Raises:
        ValueError: there are saved zips for ``tag`` but none of them loads.
    """
    candidates = [run_dir / f"model_{tag}.zip"]
    candidates += sorted((run_dir / "checkpoints" / tag).glob("*.zip"))
    candidates = [c for c in candidates if c.is_file()]
    good, bad = [], []
    for path in candidates:
        try:
            good.append(read_checkpoint(path))
        except ValueError as exc:
            bad.append(path)
            print(f"train.py: warning: skipping {path}: {exc}", file=sys.stderr)
    if not good:
        if bad:
            raise ValueError(f"--resume: none of the {len(bad)} saved models of {tag} in "
                             f"{run_dir} loads (see the warnings above)")
        return None
    # most agent-steps first; among equals the final model, then the newest file
    return max(good, key=lambda r: (r.num_timesteps, r.path.parent == run_dir,
                                    r.path.stat().st_mtime))


class AtomicCheckpoint:
    """SB3 callback factory: a checkpoint every ``every`` calls, written atomically."""

    @staticmethod
    def make(every: int, directory: Path, prefix: str):  # noqa: ANN205 - an SB3 BaseCallback
        """A callback saving ``directory/{prefix}_{steps}_steps.zip`` every ``every`` calls."""
        from stable_baselines3.common.callbacks import BaseCallback

        class _Callback(BaseCallback):
            def _on_step(self) -> bool:
                if self.n_calls % every == 0:
                    directory.mkdir(parents=True, exist_ok=True)
                    save_model_atomic(self.model,
                                      directory / f"{prefix}_{self.num_timesteps}_steps.zip")
                return True

        return _Callback()


def build_model(cfg: Config, env, run_dir: Path):  # noqa: ANN001, ANN201 - SB3 objects
    """A fresh PPO model with the configuration's hyperparameters (also the base of a resume)."""
    from stable_baselines3 import PPO

    batch_size = max(1, cfg.n_steps * env.num_envs // cfg.n_minibatches)
    return PPO("MlpPolicy", env, n_steps=cfg.n_steps, batch_size=batch_size,
               n_epochs=cfg.n_epochs, learning_rate=cfg.learning_rate, gamma=cfg.gamma,
               gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef, seed=cfg.seed,
               policy_kwargs={"net_arch": [64, 64]},
               tensorboard_log=str(run_dir / "tb"), device="cpu", verbose=0)


def train_one(cfg: Config, price: float, run_dir: Path,
              start: ResumePoint | None | object = _KEEP) -> Path:
    """Train (or continue) the policy for one communication price; returns its zip.

    A resumed model is rebuilt from the configuration (the same hyperparameters as a fresh
    run) and takes the saved weights, optimizer state and step counters; nothing in the saved
    zips is unpickled.

    Args:
        cfg: the configuration.
        price: the communication price λ.
        run_dir: the run folder (models, checkpoints and logs go there).
        start: where to continue from (default: :func:`find_resume_point` when
            ``cfg.resume``, else a fresh model); ``None``: a fresh model.

    Raises:
        ValueError: the resume point does not fit this configuration's policy.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    from etc_envs.envs.sb3_vec_env import TriggerVecEnv

    tag = f"lambda{price:g}"
    model_path = run_dir / f"model_{tag}.zip"
    ckpt_dir = run_dir / "checkpoints" / tag
    if start is _KEEP:
        start = find_resume_point(run_dir, tag) if cfg.resume else None
    assert start is None or isinstance(start, ResumePoint)
    done = 0 if start is None else start.num_timesteps
    # a resumed run's environments continue from fresh seeds, not the first episodes again
    env = VecMonitor(TriggerVecEnv(training_scenarios(cfg), teams=cfg.teams, price=price,
                                   reward=cfg.reward,  # type: ignore[arg-type]
                                   safety_threshold=cfg.safety_threshold,
                                   seed=cfg.seed + done,
                                   objective=cfg.objective))  # type: ignore[arg-type]
    model = build_model(cfg, env, run_dir)
    if start is not None:
        try:
            model.set_parameters(start.params, exact_match=True, device="cpu")
        except (RuntimeError, ValueError, KeyError) as exc:
            message = " ".join(str(exc).split())[:200]
            raise ValueError(f"{start.path} does not fit this run's policy ({message})") \
                from None
        model.num_timesteps = start.num_timesteps
        model._n_updates = start.n_updates
        print(f"resuming {tag} from {start.path} at {model.num_timesteps} agent-steps")
    elif cfg.warm_start != "none":
        acc = warm_start(model, env.venv, cfg.warm_start, cfg.warm_start_steps, cfg.seed,
                         trust=cfg.trust_policy_file)
        print(f"{tag}: warm start from {cfg.warm_start}, accuracy {acc:.4f}")
    remaining = cfg.total_timesteps - model.num_timesteps
    if remaining > 0:
        every = max(1, cfg.checkpoint_freq // env.num_envs)
        callback = AtomicCheckpoint.make(every, ckpt_dir, tag)
        model.learn(remaining, callback=callback, tb_log_name=tag,
                    reset_num_timesteps=False, progress_bar=cfg.progress)
    save_model_atomic(model, model_path)
    env.close()
    return model_path


def _error(message: str) -> int:
    """Print ``train.py: error: MESSAGE (see --help)`` on stderr; return exit status 2."""
    print(f"train.py: error: {' '.join(message.split())} (see --help)", file=sys.stderr)
    return 2


def resume_config(cli: Config, given: set[str]) -> Config:
    """The saved configuration of ``cli.resume`` with the fields a resume may change.

    Args:
        cli: the configuration from the command line (``resume`` set).
        given: the fields given on the command line (:func:`explicit_fields`).

    Raises:
        ValueError: a field that a resume cannot change was given, or the folder's
            ``config.json`` is missing, not JSON, incomplete, or invalid (one line).
    """
    run_dir = Path(str(cli.resume))
    saved = run_dir / "config.json"
    if not saved.is_file():
        raise ValueError(f"--resume: no config.json in {run_dir}")
    changed = sorted(given - RESUME_OVERRIDES)
    if changed:
        raise ValueError("--resume continues the saved config; it cannot change "
                         + ", ".join("--" + c.replace("_", "-") for c in changed))
    try:
        old = json.loads(saved.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"--resume: {saved} is not readable JSON ({exc})") from None
    if not isinstance(old, dict):
        raise ValueError(f"--resume: {saved} is not a JSON object")
    names = {f.name for f in dataclasses.fields(Config)}
    unknown, missing = sorted(set(old) - names), sorted(names - set(old) - RESUME_OPTIONAL)
    if unknown:
        raise ValueError(f"--resume: {saved} has unknown fields: {', '.join(unknown)}")
    if missing:
        raise ValueError(f"--resume: {saved} is incomplete, it lacks {', '.join(missing)}")
    keep = {k: getattr(cli, k) for k in given & RESUME_OVERRIDES}
    keep["trust_policy_file"] = cli.trust_policy_file  # never from the saved file
    try:
        return Config(**{**old, **keep, "resume": cli.resume})
    except ValueError as exc:
        raise ValueError(f"--resume: {saved} is invalid: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    """Train, evaluate on held-out seeds, write the report; returns an exit code.

    Every input is checked before any work starts; a bad one is one line
    ``train.py: error: ...`` on stderr and exit status 2.
    """
    try:
        cfg = parse_args(argv)
    except SystemExit as exc:  # --help (0) or a one-line usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else 2
    starts: dict[float, ResumePoint | None] = {}
    try:
        if cfg.resume:
            cfg = resume_config(cfg, explicit_fields(argv))
            run_dir = Path(cfg.resume)
            starts = {price: find_resume_point(run_dir, f"lambda{price:g}")
                      for price in cfg.lambdas}
        else:
            tag = cfg.distribution or "+".join(cfg.scenarios)
            run_name = f"{tag}__{cfg.exp_name}__{cfg.seed}__{int(time.time())}"
            run_dir = unique_run_dir(Path(cfg.out), run_name)
        write_json(run_dir / "config.json", dataclasses.asdict(cfg))
    except (ValueError, OSError) as exc:
        return _error(str(exc))
    print(f"run directory: {run_dir}")

    # --- seeding: one block, everything else draws from seeded generators
    seed_everything(cfg.seed)
    from etc_envs.benchmark import run_benchmark
    from etc_envs.scenarios import make_scenario

    t0 = time.time()
    models = {price: train_one(cfg, price, run_dir, starts.get(price) if cfg.resume else None)
              for price in cfg.lambdas}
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
    write_json(run_dir / "metrics.json",
               {"points": points, "train_seconds": train_s, "wall_seconds": wall,
                "models": {f"{k:g}": str(v) for k, v in models.items()}},
               sanitise=True, indent=1)
    print(f"report: {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

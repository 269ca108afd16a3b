"""Training learned triggers as a library: the configuration, one λ's PPO run, warm start.

``train.py`` (one run: train every λ, then the benchmark report) and ``sweep.py`` (a λ × seed
× scenario grid as Ray Tune trials) are thin entry points on this module:

- :class:`Config` is every setting of a run, validated once in ``__post_init__``; its fields
  are the command line of both scripts (:func:`parse_cli`, on tyro).
- :func:`train_one` trains (or resumes) the shared PPO policy for one price λ (a threshold
  action on a tuned base rule, :func:`task_specs`, or a binary one after an optional
  behaviour-cloning :func:`warm_start`), then keeps the start unless a snapshot has a
  significant paired J_λ gain over it on the tuning seeds (:func:`select_candidate`).
- :func:`seed_everything` is the one seeding block; held-out evaluation uses
  :data:`EVAL_SEED` (the benchmark's).

Run folders, atomic writes and resume points are :mod:`etc_envs.runs`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
import random
import re
import sys
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple, TypeVar

import numpy as np

from etc_envs.actions import ActionKind
from etc_envs.baselines import families
from etc_envs.checks import Choice, UsageError, is_integer, is_real, machine_memory
from etc_envs.experiments.tuning import EVAL_SEED
from etc_envs.observation import (
    OBS_DIM,
    OBSERVATION_FEATURES,
    Observation,
    obs_dim,
    observation_features,
)
from etc_envs.reward import Objective, RewardMode
from etc_envs.runs import (
    AtomicCheckpoint,
    ResumePoint,
    Terminated,
    check_output_dir,
    find_resume_point,
    read_checkpoint,
    rollout_progress_bar,
    save_model_atomic,
    write_atomic,
)
from etc_envs.sim.links import Hold

# what a user calls (the rest stays importable, for the tests and the entry points)
__all__ = ["Config", "EVAL_SEED", "MAX_SEED", "parse_cli", "explicit_fields",
           "seed_everything", "warm_start", "best_teacher", "remember_teachers",
           "known_teachers", "build_model", "task_specs", "base_spec", "policy_meta",
           "choose_snapshot", "paired_gain", "model_tag", "train_one", "resume_config",
           "check_resume_point", "run_complete", "machine_memory", "plan", "plan_lines"]

T = TypeVar("T")


class Algorithm(Choice):
    """The learning algorithm of a run (``train.py --algo``).

    ``PPO`` (``"ppo"``): SB3's PPO with an MLP policy. ``RECURRENT_PPO``
    (``"recurrent-ppo"``): sb3-contrib's RecurrentPPO with ``MlpLstmPolicy``. A str enum;
    :class:`Config` stores :attr:`value`.
    """

    PPO = "ppo"
    RECURRENT_PPO = "recurrent-ppo"

    @classmethod
    def parse(cls, value: Any, what: str = "algo") -> Algorithm:
        """The algorithm ``value`` names (an Algorithm, ``"ppo"`` or ``"recurrent-ppo"``).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


# The command line's choices, read from the enums: tyro lists them in --help and refuses
# others; Config.__post_init__ parses them again (a saved config.json, a Config in code).
# The fields store the plain str.
ActionChoice = Literal[ActionKind.values()]  # type: ignore[valid-type]
RewardChoice = Literal[RewardMode.values()]  # type: ignore[valid-type]
ObjectiveChoice = Literal[Objective.values()]  # type: ignore[valid-type]
AlgorithmChoice = Literal[Algorithm.values()]  # type: ignore[valid-type]
ObservationChoice = Literal[Observation.values()]  # type: ignore[valid-type]

#: Config fields a ``--resume`` may change (the budget to reach, output verbosity; the trust
#: opt-in always comes from the command line, never from a saved config).
RESUME_OVERRIDES = frozenset({"total_timesteps", "progress", "resume", "trust_policy_file"})
#: Config fields a saved ``config.json`` may lack (added after runs were saved without them).
RESUME_OPTIONAL = frozenset({"trust_policy_file", "train_seeds", "warm_start_rounds"})
#: What a saved ``config.json`` from before a field existed meant by it (runs saved before the
#: threshold action trained binary policies on the zero-order hold).
RESUME_LEGACY: dict[str, Any] = {"action": "binary", "hold": None, "base": "predictive",
                                 "action_range": 4.0, "action_std": 0.1, "smoke": False,
                                 "sde": False, "select": "last", "candidates": 2,
                                 # runs saved before the recurrent policy, the feedback
                                 # observation and --no-limit: PPO, default, the limit drawn
                                 "algo": "ppo", "lstm_hidden_size": 64, "observation": "default",
                                 "limit": True}
#: Largest seed (NumPy's legacy seeding takes 32 bits).
MAX_SEED = 2**32 - 1
#: Largest ``--total-timesteps``: 10^10 agent-steps per λ and seed. The batched core trains
#: at about 10^4-10^5 agent-steps per CPU-second, so this is already days of one run; a larger
#: budget cannot finish (and 10^30 would never stop).
MAX_TIMESTEPS = 10**10
#: Run and sweep names: a letter or digit, then letters, digits, ``.``, ``_``, ``+``, ``-``.
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,119}")


def check_name(name: object, flag: str) -> str:
    """A run or sweep name usable as one folder name (no separators, no leading dot).

    Raises:
        ValueError: the name could leave its output folder or is not a plain folder name.
    """
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise UsageError(f"{flag} must be 1-120 letters, digits, '.', '_', '+' or '-', starting "
                         f"with a letter or digit (it names a folder), got {name!r}")
    return name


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
        raise UsageError(f"{flag} must be a positive finite number of seconds, got {horizon}")
    from etc_envs.scenarios import make_scenario

    for scenario in scenarios:
        name = scenario if isinstance(scenario, str) else scenario.name
        try:
            sc = (make_scenario(scenario) if isinstance(scenario, str)
                  else scenario).with_horizon(horizon)
            sc.c_r  # noqa: B018 - the reference's speed bound; raises where it overflows
        except ValueError as exc:
            raise UsageError(f"{flag} {horizon:g} does not fit scenario {name}: {exc}") from None


def check_prices(prices: object, flag: str) -> tuple[float, ...]:
    """Communication prices: finite, in ``[0, MAX_PRICE]``, distinct at ``%g`` precision.

    Raises:
        ValueError: a price is not a number, is out of range, or two print the same.
    """
    from etc_envs.reward import check_price

    if not isinstance(prices, (list, tuple)) or not prices:
        raise UsageError(f"{flag} needs at least one value, got {prices!r}")
    out = []
    for price in prices:
        try:
            out.append(check_price(price))
        except (TypeError, ValueError) as exc:
            raise UsageError(f"{flag}: {exc}") from None
    tags = [f"{p:g}" for p in out]
    if len(set(tags)) != len(tags):
        raise UsageError(f"{flag} has a value twice (as printed with %g: {', '.join(tags)})")
    return tuple(out)


@dataclass
class Config:
    """Train learned triggers with PPO; evaluate them against the tuned analytic triggers.

    Every field is a ``--flag`` of ``train.py`` and ``sweep.py``, checked in ``__post_init__``.
    """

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
    total_timesteps: int = 250_000
    """agent-steps of training per communication price"""
    lambdas: tuple[float, ...] = (0.0003, 0.001, 0.003)
    """communication prices λ (one policy per value and training seed)"""
    train_seeds: int = 3
    """training seeds per λ: seed, seed+1, ... (the report gives IQMs over them)"""
    reward: RewardChoice = "team"
    """reward form: 'team' (shared) or 'local' (own disagreement and own broadcasts)"""
    objective: ObjectiveChoice = "fidelity"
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
    learning_rate: float = 3e-5
    """Adam learning rate"""
    gamma: float = 0.995
    """discount factor"""
    gae_lambda: float = 0.95
    """GAE λ"""
    ent_coef: float = 0.0
    """entropy bonus"""
    action: ActionChoice = "threshold"
    """'threshold': each agent's action scales the threshold of the base rule (--base) by
    R^a, a in [-1, 1] (action 0 is the base rule exactly); 'binary': broadcast or hold"""
    base: str = "predictive"
    """the threshold action's base rule at each λ: 'predictive' or 'mixed' (that family,
    tuned on tuning seeds, leader split included), 'best' (the lower J_λ of the two), or a
    SPEC used on every scenario"""
    action_range: float = 4.0
    """R > 1: a threshold action's multiplier spans [1/R, R]"""
    action_std: float = 0.1
    """initial standard deviation of the threshold action's Gaussian head (PPO explores with it)"""
    select: str = "tuning"
    """which policy a run keeps: 'tuning' (the start, for a threshold action the base rule,
    unless one of the --candidates snapshots taken during training has a significant paired
    J_λ gain over it on the tuning seeds, 95 % interval below 0: then the least J_λ of those;
    below 8 --tune-episodes no gain is significant; the held-out seeds are never read) or
    'last' (the final weights)"""
    candidates: int = 2
    """snapshots taken during training for --select tuning (besides the start; the last is the
    final weights)"""
    sde: bool = False
    """explore with generalized state-dependent noise (SB3's gSDE), drawn once per rollout, so a
    threshold action's exploration persists over many steps instead of flickering each step"""
    hold: str | None = None
    """link hold the policy runs on: 'zero-order' or 'first-order' (None: the base rule's for a
    threshold action, zero-order for a binary one); the saved policy carries it"""
    warm_start: str = "best"
    """behaviour-clone a trigger before PPO: 'best' (binary: the best tuned zero-order-hold
    family at each λ, chosen on tuning seeds; threshold: start at the base rule, action 0),
    a SPEC (e.g. 'etc', 'lookahead:0.1:predictive:0.05', DAgger from it), or 'none'"""
    warm_start_steps: int = 2000
    """environment steps (of every sub-env) collected per behaviour-cloning round"""
    warm_start_rounds: int = 2
    """behaviour-cloning rounds: round 1 follows the teacher, later rounds the student with
    the teacher's labels (DAgger), every round refits on all data"""
    eval_episodes: int = 32
    """held-out episodes per evaluated policy (paired: every policy sees the same ones)"""
    tune_episodes: int = 8
    """episodes per grid point when the analytic families are tuned (tuning seeds)"""
    quick_eval: bool = False
    """tune short baseline grids only (for smoke tests)"""
    limit: bool = True
    """draw the limit beside the best rule in the report; --no-limit skips its rollouts
    (minutes of CPU: 6 of a 7-minute run of 50,000 agent-steps), for runs whose limit was
    measured once already (studies/causal_room.py)"""
    smoke: bool = False
    """a smoke run (under two minutes): 4096 agent-steps, one λ, one seed, the first training
    and evaluation scenario only, 5 s episodes, quick grids, 2 held-out episodes, no limit;
    overrides those settings (a --resume of a smoke run keeps its saved ones, so a larger
    --total-timesteps trains further)"""
    out: str = "runs"
    """output directory; the run writes OUT/<run-name>/"""
    resume: str | None = None
    """continue the run in this directory (its config; models continue training)"""
    checkpoint_freq: int = 1_000_000
    """agent-steps between checkpoints"""
    progress: bool = True
    """show progress bars"""
    algo: AlgorithmChoice = "ppo"
    """'ppo' (SB3's PPO, an MLP policy) or 'recurrent-ppo' (sb3-contrib's RecurrentPPO with
    MlpLstmPolicy: each agent's policy carries an LSTM state through its episode; threshold
    action with --warm-start best or none)"""
    lstm_hidden_size: int = 64
    """hidden units of --algo recurrent-ppo's LSTM"""
    observation: ObservationChoice = "default"
    """the agents' observation: 'default' or 'feedback' (channel feedback appended: the share
    of the last broadcast's listeners reached, collided last step, in-neighbours' broadcasts
    last step; etc_envs.observation)"""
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
            raise UsageError(f"--seed must be in [0, {MAX_SEED}], got {self.seed}")
        if self.train_seeds > 1 and self.seed + self.train_seeds - 1 > MAX_SEED:
            raise UsageError(f"--seed + --train-seeds - 1 must be at most {MAX_SEED}")
        from etc_envs.scenarios import SCENARIO_NAMES

        for name in ("scenarios", "eval_scenarios"):
            flag = "--" + name.replace("_", "-")
            values = getattr(self, name)
            if not values:
                raise UsageError(f"{flag} needs at least one scenario")
            for value in values:
                if value not in SCENARIO_NAMES:
                    raise UsageError(f"{flag}: unknown scenario {value!r}; choose from "
                                     f"{', '.join(SCENARIO_NAMES)}")
            if len(set(values)) != len(values):
                raise UsageError(f"{flag} names a scenario twice")
        if self.smoke and self.resume is None:   # a resume takes its saved config as it is
            self.total_timesteps, self.lambdas, self.train_seeds = 4096, self.lambdas[:1], 1
            self.scenarios, self.eval_scenarios = self.scenarios[:1], self.eval_scenarios[:1]
            self.horizon = 5.0 if self.horizon is None else min(self.horizon, 5.0)
            self.quick_eval, self.eval_episodes, self.tune_episodes = True, 2, 2
            self.warm_start_steps, self.warm_start_rounds = min(self.warm_start_steps, 200), 1
            self.checkpoint_freq = min(self.checkpoint_freq, self.total_timesteps)
        self.algo = Algorithm.parse(self.algo, "--algo").value
        self.observation = Observation.parse(self.observation, "--observation").value
        if self.algo == Algorithm.RECURRENT_PPO:
            if self.lstm_hidden_size < 1:
                raise UsageError(f"--lstm-hidden-size must be >= 1, got {self.lstm_hidden_size}")
            if self.warm_start not in ("none", "best") or ActionKind.parse(
                    self.action, "--action") != "threshold":
                raise UsageError("--algo recurrent-ppo trains a threshold action (--action "
                                 "threshold) from its base rule (--warm-start best or none); "
                                 "behaviour cloning into an LSTM is not supported")
            if self.sde:
                raise UsageError("--algo recurrent-ppo does not take --sde")
        if self.select not in ("tuning", "last"):
            raise UsageError(f"--select must be 'tuning' or 'last', got {self.select!r}")
        self.action = ActionKind.parse(self.action, "--action").value
        if self.hold is not None:   # kept as given (config.json); Hold.parse names the hold
            Hold.parse(self.hold, "--hold")
        if self.base not in ("predictive", "mixed", "best"):
            from etc_envs.baselines.spec import parse_policy

            try:
                rule = getattr(parse_policy(self.base), "rule", None)
            except ValueError as exc:
                raise UsageError(f"--base: {exc}") from None
            if rule is None:
                raise UsageError("--base must be predictive, mixed, best or a predictive / "
                                 f"mixed SPEC (a rule with a threshold), got {self.base!r}")
        from etc_envs.actions import MAX_ACTION_RANGE, MIN_ACTION_RANGE

        if not (math.isfinite(self.action_range)
                and MIN_ACTION_RANGE <= self.action_range <= MAX_ACTION_RANGE):
            raise UsageError(f"--action-range must be a number in [{MIN_ACTION_RANGE:g}, "
                             f"{MAX_ACTION_RANGE:g}] (R^a spans [1/R, R]; below 1.01 the "
                             f"action has no effect), got {self.action_range!r}")
        if not (math.isfinite(self.action_std) and self.action_std > 0):
            raise UsageError(f"--action-std must be positive and finite, got {self.action_std}")
        if self.distribution not in (None, "random-dag"):
            raise UsageError("--distribution must be 'random-dag' (or omitted), "
                             f"got {self.distribution!r}")
        self.lambdas = check_prices(self.lambdas, "--lambdas")
        self.reward = RewardMode.parse(self.reward, "--reward").value
        self.objective = Objective.parse(self.objective, "--objective").value
        for name in ("total_timesteps", "teams", "n_steps", "n_minibatches", "n_epochs",
                     "warm_start_steps", "warm_start_rounds", "eval_episodes", "tune_episodes",
                     "checkpoint_freq", "train_seeds", "candidates"):
            if getattr(self, name) < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 1, "
                                 f"got {getattr(self, name)}")
        if self.total_timesteps > MAX_TIMESTEPS:
            raise UsageError(f"--total-timesteps must be at most {MAX_TIMESTEPS} (10^10 "
                             "agent-steps, days of training; a larger budget cannot finish), "
                             f"got {self.total_timesteps}")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise UsageError(f"--learning-rate must be positive and finite, "
                             f"got {self.learning_rate}")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not 0 < value <= 1:  # NaN fails too
                raise UsageError(f"--{name.replace('_', '-')} must be in (0, 1], got {value}")
        if not (math.isfinite(self.ent_coef) and self.ent_coef >= 0):
            raise UsageError(f"--ent-coef must be finite and >= 0, got {self.ent_coef}")
        if self.safety_threshold is not None and not (
                math.isfinite(self.safety_threshold) and self.safety_threshold > 0):
            raise UsageError("--safety-threshold must be positive and finite (or None), "
                             f"got {self.safety_threshold}")
        check_horizon(self.horizon, training_scenarios(self, horizon=None), "--horizon")
        if self.warm_start not in ("none", "best"):
            from etc_envs.baselines.spec import parse_policy

            try:
                parse_policy(self.warm_start, trust=self.trust_policy_file)
            except ValueError as exc:
                raise UsageError(f"--warm-start: {exc}") from None
        if self.resume is not None:
            check_output_dir(self.resume, "--resume", must_exist=True)
        else:  # a resumed run writes into its own folder; its saved --out is not used
            check_output_dir(self.out, "--out")
        _check_memory(self)

    def _check_types(self) -> None:
        """Each field has its annotated type (JSON lists become tuples, ints floats)."""
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), str(f.type)
            flag = "--" + f.name.replace("_", "-")
            if value is None and "None" in kind:
                continue
            if kind.startswith("tuple"):
                if not isinstance(value, (tuple, list)):
                    raise UsageError(f"{flag} must be a list, got {value!r}")
                item = "float" if "float" in kind else "str"
                value = tuple(_typed(v, item, flag) for v in value)
            else:
                value = _typed(value, kind.split(" | ")[0], flag)
            setattr(self, f.name, value)


#: Bytes of every rollout sample (one sub-env, one step) beyond its observation: SB3's rollout
#: buffer and its flattened copy, the per-step tensors and infos (measured: 1-3 KiB in all).
_SAMPLE_BYTES = 1024
#: Bytes of every minibatch sample during an update: the two MLPs' activations and gradients.
_MINIBATCH_BYTES = 1536
#: Bytes of every sub-env's batched simulator state (measured: about 1.6 KiB).
_SUB_ENV_BYTES = 2048
#: Bytes of the interpreter, NumPy, torch and SB3 before anything is built.
_BASE_BYTES = 256 * 1024**2


def sub_envs(cfg: Config) -> int:
    """The SB3 sub-envs of ``cfg``'s training: ``teams`` × (robots + leader) per scenario."""
    return cfg.teams * sum(sc.topology.n + 1 for sc in training_scenarios(cfg))


def estimate_memory(cfg: Config) -> int:
    """The bytes a training run of ``cfg`` needs at its peak, from the configuration alone.

    Nothing is built; the estimate errs high (measured runs used 0.6-1× of it). With
    ``S = sub_envs(cfg)`` (teams × agents of every training scenario), ``N = n_steps`` and
    ``D = OBS_DIM`` it is the sum of:

    - the batched simulators: ``S × 2 KiB`` (their state, observations and SB3's infos);
    - PPO's rollout: ``N × S`` samples of ``(D + 7) × 4`` bytes (observation, action, reward,
      return, episode start, value, log-probability, advantage as float32), twice (SB3
      flattens the buffer into a copy for the update), plus 1 KiB each for the per-step
      tensors and infos;
    - one update's minibatch, ``N × S / n_minibatches`` samples of 1.5 KiB (the policy and
      value networks' activations and gradients);
    - a behaviour-cloning warm start (a binary action with ``--warm-start`` not ``none``):
      ``warm_start_steps × warm_start_rounds × S`` observations and labels, three times
      (the collected arrays, their concatenation, its tensor);
    - 256 MiB for the interpreter, NumPy, torch and SB3.
    """
    envs = sub_envs(cfg)
    samples = cfg.n_steps * envs
    total = _BASE_BYTES + envs * _SUB_ENV_BYTES
    total += samples * (2 * (OBS_DIM + 7) * 4 + _SAMPLE_BYTES)
    total += -(-samples // cfg.n_minibatches) * _MINIBATCH_BYTES
    if cfg.action == "binary" and cfg.warm_start != "none":
        total += cfg.warm_start_steps * cfg.warm_start_rounds * envs * (OBS_DIM + 1) * 4 * 3
    return total


def _check_memory(cfg: Config) -> None:
    """Refuse a configuration whose :func:`estimate_memory` exceeds the machine's memory."""
    need, have = estimate_memory(cfg), machine_memory()
    if have is not None and need > have:
        gib = 1024**3
        raise UsageError(
            f"--teams {cfg.teams} with --n-steps {cfg.n_steps} ({sub_envs(cfg)} sub-envs) "
            f"needs about {need / gib:.3g} GiB for the rollout buffer and the simulators, more "
            f"than this machine's {have / gib:.3g} GiB of memory; use fewer --teams or "
            "--n-steps (or more --n-minibatches)")


# The plan's rates (:func:`plan`). Measured 2026-12-22 on the 2-core machine of the README's
# timings, with other jobs running (load about 2), on the default Config unless said:
#: Agent-steps of PPO per CPU-second, rollouts on the batched core and updates together
#: (``train_one`` with ``--select last`` at 10k and 60k agent-steps: 50k more took 2.2 s).
_PPO_AGENT_STEPS_PER_CPU_S = 22_000
#: Agent-steps per CPU-second of a snapshot's tuning-seed episodes under ``--select tuning``
#: (the same 60k run with ``--select tuning``: 14.4 s more for 3 snapshots × 8 episodes ×
#: 2 scenarios of 66,000 agent-steps). Also taken, unmeasured, for a warm start's rollouts.
_SNAPSHOT_AGENT_STEPS_PER_CPU_S = 230_000
#: Held-out agent-steps per CPU-second: the part every batch of policies pays once, and each
#: policy's own (``evaluate_each`` of 1, 3 and 9 policies on 32 episodes of paper-sim-all:
#: 6.2 s, 11.6 s, 27.7 s, so 3.5 s + 2.7 s per policy).
_HELD_OUT_BATCH_AGENT_STEPS_PER_CPU_S = 600_000
_HELD_OUT_POLICY_AGENT_STEPS_PER_CPU_S = 780_000
#: CPU seconds of the imports (torch, SB3) and of the report (tables, pareto.png): a smoke
#: run took 21.4 s, of which metrics.json's times hold 18.3 s (training 5.6 s, benchmark 7 s).
_START_CPU_S, _REPORT_CPU_S = 5.0, 6.0


class PlanStage(NamedTuple):
    """One stage of the main job with its estimated CPU time (:func:`plan`)."""

    name: str
    what: str
    cpu_s: float


def _episode_steps(scenario: Any) -> int:
    """Agent-steps of one episode of ``scenario``: (robots + leader) × steps."""
    return (scenario.topology.n + 1) * int(scenario.params.num_steps)


def _names(names: Sequence[str]) -> str:
    """``a, b`` or ``a, b ×6`` (a name that comes several times: random DAGs)."""
    counts = dict.fromkeys(names, 0)
    for name in names:
        counts[name] += 1
    return ", ".join(name if k == 1 else f"{name} ×{k}" for name, k in counts.items())


def _plural(count: int, word: str, many: str | None = None) -> str:
    return f"{count} {word if count == 1 else many or word + 's'}"


def plan(cfg: Config, trained: Mapping[tuple[int, float], int] | None = None
         ) -> list[PlanStage]:
    """The stages of the main job for ``cfg`` and the CPU time each is estimated to take.

    The estimate is the configuration's budgets (agent-steps, episodes, scenarios, policies,
    whether a shipped tuned table fits) at rates measured once on a 2-core machine: the
    training's and the learned policies' above, the benchmark's own estimate
    (:func:`etc_envs.experiments.cost.benchmark_cpu_s`, which the benchmark prints again
    when it starts) for its tuned rules, held-out fronts and limit. It is of order, not
    exact: another CPU, a loaded machine or a scenario unlike the paper's moves it (the
    default job: 8.4 min estimated, 544 s CPU measured). Nothing is built, run or tuned.

    Args:
        cfg: the configuration (a resumed run's: its saved one).
        trained: agent-steps already trained per ``(seed, λ)`` (a resume); those models
            train only the rest, and one at its budget is left as it is.
    """
    from etc_envs.experiments.cost import benchmark_cpu_s, tuning_cpu_s
    from etc_envs.experiments.limit import (
        LIMIT_EPISODES,
        LIMIT_FUTURES,
        LIMIT_HORIZON,
        LIMIT_LOOKAHEAD,
        LIMIT_MAX_AGENTS,
        LIMIT_PRICES,
        quick_limit,
    )
    from etc_envs.experiments.tuned import TunerSettings, find_table
    from etc_envs.experiments.tuning import DEFAULT_PRICES, FAMILIES, SHIPPED_TABLES, TUNE_SEED
    from etc_envs.scenarios import make_scenario

    trained = dict(trained or {})
    train_scs = training_scenarios(cfg)
    eval_scs = [make_scenario(name, horizon=cfg.horizon if cfg.smoke else None)
                for name in cfg.eval_scenarios]
    keys = [(cfg.seed + k, price) for k in range(cfg.train_seeds) for price in cfg.lambdas]
    todo = [key for key in keys if trained.get(key, 0) < cfg.total_timesteps]
    policies = _plural(len(keys), "policy", "policies")
    stages = [PlanStage("start-up", "imports (torch, SB3), the simulators", _START_CPU_S)]

    # the tuned rules: the base rule (or the teachers) on each training scenario
    # (best_teacher's settings), then every family on each evaluation scenario (the
    # benchmark's: the default λ and the policies' own)
    wanted = set(cfg.lambdas)
    bench = TunerSettings(cfg.tune_episodes, TUNE_SEED, tuple(sorted(
        {*DEFAULT_PRICES, *wanted})), cfg.quick_eval)
    limit = (LIMIT_EPISODES, LIMIT_HORIZON, LIMIT_LOOKAHEAD, LIMIT_FUTURES)
    episodes, horizon, lookahead, futures = quick_limit(*limit) if cfg.quick_eval else limit
    cost = benchmark_cpu_s(
        eval_scs, FAMILIES, settings=bench, eval_episodes=cfg.eval_episodes,
        tables=SHIPPED_TABLES, limit=False if cfg.smoke or not cfg.limit else None,
        limit_prices=len(LIMIT_PRICES), limit_episodes=episodes, limit_horizon=horizon,
        limit_lookahead=lookahead, limit_futures=futures)
    fams: tuple[str, ...] = ()
    if any(trained.get(key, 0) == 0 for key in todo):
        if cfg.action == "threshold" and cfg.base in ("predictive", "mixed", "best"):
            fams = BASE_FAMILIES if cfg.base == "best" else (cfg.base,)
        elif cfg.action == "binary" and cfg.warm_start == "best":
            fams = TEACHER_FAMILIES
    base = TunerSettings(cfg.tune_episodes, TUNE_SEED, tuple(sorted(
        DEFAULT_PRICES if wanted <= set(DEFAULT_PRICES) else wanted)), cfg.quick_eval)
    tuned, what = cost["tuning"], []
    role = "the teachers" if cfg.action == "binary" else "the base rule"
    for label, scs, count, settings in ((role, train_scs, len(fams), base),
                                        ("every family", eval_scs, len(FAMILIES) - 1, bench)):
        shipped, searched = [], []   # FAMILIES less 'always', which has nothing to tune
        for sc in scs if count else ():
            if find_table(sc.fingerprint, settings, SHIPPED_TABLES)[0] is not None:
                shipped.append(sc.name)
                continue
            searched.append(sc.name)
            if label == role:   # the benchmark's searches are in cost["tuning"]
                tuned += count / (len(FAMILIES) - 1) * tuning_cpu_s(
                    sc, cfg.tune_episodes, quick=cfg.quick_eval)
        if shipped:
            what.append(f"{label} from the shipped tables on {_names(shipped)}")
        if searched:
            what.append(f"{label} searched now on {_names(searched)} (no shipped table fits)")
    stages.append(PlanStage("tuned rules", "; ".join(what), tuned))

    rollout = cfg.n_steps * sub_envs(cfg)
    snapshot = cfg.tune_episodes * sum(_episode_steps(sc) for sc in train_scs)
    ppo = shots = clone = 0.0
    first: set[float] = set()
    for seed, price in todo:
        done = trained.get((seed, price), 0)
        ppo += -(-(cfg.total_timesteps - done) // rollout) * rollout
        if cfg.select == "tuning":   # the start once per λ (every seed starts alike)
            shots += cfg.candidates + (done == 0 and price not in first)
            first.add(price)
        if done == 0 and cfg.action == "binary" and cfg.warm_start != "none":
            clone += cfg.warm_start_rounds * cfg.warm_start_steps * sub_envs(cfg)
    what = (f"{len(todo)} of {policies}" if len(todo) < len(keys) else policies)
    what += (f" ({_plural(len(cfg.lambdas), 'λ', 'λ')} × {_plural(cfg.train_seeds, 'seed')}), "
             f"{cfg.total_timesteps:,} agent-steps each on "
             f"{cfg.distribution or ', '.join(cfg.scenarios)}")
    if trained:
        left = sum(cfg.total_timesteps - trained.get(key, 0) for key in todo)
        what += f" ({left:,} left in all)"
    if cfg.select == "tuning":
        what += f", then their snapshots on {cfg.tune_episodes} tuning episodes"
    stages.append(PlanStage("training", what, ppo / _PPO_AGENT_STEPS_PER_CPU_S
                            + (shots * snapshot + clone) / _SNAPSHOT_AGENT_STEPS_PER_CPU_S))

    learned = sum(cfg.eval_episodes * _episode_steps(sc) for sc in eval_scs) * (
        1 / _HELD_OUT_BATCH_AGENT_STEPS_PER_CPU_S
        + len(keys) / _HELD_OUT_POLICY_AGENT_STEPS_PER_CPU_S)
    stages.append(PlanStage(
        "evaluation", f"every tuned family and the {policies} on {cfg.eval_episodes} "
        f"held-out episodes of {', '.join(cfg.eval_scenarios)}", cost["held_out"] + learned))
    points = sum(len(LIMIT_PRICES) for sc in eval_scs
                 if not cfg.smoke and cfg.limit and sc.topology.n + 1 <= LIMIT_MAX_AGENTS)
    if points:
        stages.append(PlanStage("limit", f"{points} points ({len(LIMIT_PRICES)} λ on each "
                                f"scenario of at most {LIMIT_MAX_AGENTS} agents)",
                                cost["limit"]))
    else:
        why = ("--smoke" if cfg.smoke else "--no-limit" if not cfg.limit
               else f"teams above {LIMIT_MAX_AGENTS} agents")
        stages.append(PlanStage("limit", f"not run ({why})", 0.0))
    stages.append(PlanStage("report", "report.md, pareto.csv, pareto.png", _REPORT_CPU_S))
    return stages


def _duration(seconds: float) -> str:
    """``<1 s``, ``~12 s``, ``~3.4 min`` or ``~1.2 h``: an estimate, rounded."""
    if seconds < 0.5:
        return "<1 s"
    if seconds < 90:
        return f"~{max(1, round(seconds))} s"
    if seconds < 90 * 60:
        return f"~{seconds / 60:.1f} min"
    return f"~{seconds / 3600:.1f} h"


def plan_lines(cfg: Config, trained: Mapping[tuple[int, float], int] | None = None
               ) -> list[str]:
    """The plan of :func:`plan` as the lines the main job prints first."""
    stages = plan(cfg, trained)
    total = _duration(sum(st.cpu_s for st in stages))
    width = max(len(total), *(len(_duration(st.cpu_s)) for st in stages))
    lines = ["plan (estimated CPU time, rough: rates measured once on 2 cores, read ±30 %; "
             "wall time about the same on an idle machine):"]
    lines += [f"  {'-' if st.what.startswith('not run') else _duration(st.cpu_s):>{width}}  "
              f"{st.name}: {st.what}" for st in stages]
    lines.append(f"  {total:>{width}}  in all")
    return lines


def _typed(value: object, kind: str, flag: str) -> Any:
    """``value`` as the type named ``kind`` (bool, int, float, str), or ValueError."""
    if kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "int":
        ok = is_integer(value)
        value = int(value) if ok else value  # type: ignore[call-overload]
    elif kind == "float":
        ok = is_real(value)
        value = float(value) if ok else value  # type: ignore[arg-type]
    else:
        ok = isinstance(value, str)
    if not ok:
        what = {"bool": "true or false", "int": "an integer", "float": "a number"}
        raise UsageError(f"{flag} must be {what.get(kind, 'a string')}, got {value!r}")
    return value


def parse_cli(cls: type[T], argv: list[str] | None, prog: str) -> T:
    """Build ``cls`` (a dataclass such as :class:`Config`) from the command line with tyro.

    ``--help`` lists every field with its docstring; a bad flag or value (tyro's parse errors
    and the dataclass's own ``__post_init__`` checks) is ONE line on stderr,
    ``PROG: error: MESSAGE (see --help)``, instead of tyro's panel.

    Raises:
        SystemExit: 0 after ``--help``; 2 after a one-line error.
    """
    import tyro

    buf = io.StringIO()
    try:
        with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(buf):
            return tyro.cli(cls, args=argv, prog=prog, description=_summary(cls))
    except Terminated:   # SIGTERM while parsing: no usage error
        raise
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stdout.write(buf.getvalue())
            raise
        message = _tyro_message(buf.getvalue(), cls)
    except ValueError as exc:   # a nested dataclass's own check (tyro passes those through)
        message = " ".join(str(exc).split())
    print(f"{prog}: error: {message} (see --help)", file=sys.stderr)
    raise SystemExit(2)


def _summary(cls: type) -> str:
    doc = (cls.__doc__ or "").strip()
    return doc.split("\n\n")[0]


def _tyro_message(text: str, cls: type) -> str:
    """The message of a tyro error panel (printed as plain text when not on a terminal)."""
    lines = [line.strip().strip("│╭╮╰╯").strip() for line in text.splitlines()]
    rules = [k for k, line in enumerate(lines) if line and set(line) <= set("-─")]
    if rules:
        end = next((k for k in rules if k > rules[0]), len(lines))
        lines = lines[rules[0] + 1:end]
    message = " ".join(line for line in lines if line)
    message = re.sub(rf"^Error parsing {cls.__name__}: ", "", message)
    return " ".join(message.split())[:600] or "invalid arguments"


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


def warm_start(model, env, spec: str | list[str], steps: int, seed: int,  # noqa: ANN001
               epochs: int = 20, batch: int = 4096, *, rounds: int = 1,
               trust: bool = False,
               log: Callable[[str], None] | None = None) -> dict[str, float]:
    """Behaviour-clone an analytic trigger into ``model``'s policy (DAgger after round 1).

    Round 1 runs the teacher (a policy SPEC such as ``etc`` or ``mixed:0.01,0.02``, or one
    SPEC per training simulator) on the training simulators for ``steps`` steps and fits the
    shared policy to its decisions on every agent's local observation. Each later round runs
    the *student* (the policy's most likely action) for ``steps`` steps, labels every state
    with the teacher's decision there, and refits on all data so far (DAgger, Ross et al.
    2011): a student that misses a broadcast sees where that leads and what the teacher does
    there. The paper trigger is a function of the observation (feature 0 is ``‖e_i‖/g(t)``;
    it fires at 1), so the policy can represent it; the other rules are close to functions of
    it. ``trust`` is passed to :func:`etc_envs.baselines.spec.parse_policy` (a model zip as
    teacher).

    The teacher may be a limit (:class:`etc_envs.baselines.lookahead.Lookahead`): the
    clairvoyant ``lookahead:H[,price=λ]:BASE`` or the causal
    ``lookahead:H[,price=λ],futures=K:BASE``, called on each sub-env's simulator (it needs
    the twin, which the default ``fidelity`` objective builds), which it snapshots and
    restores around its rollouts, so the episodes go on as if it had not looked
    (``tests/training/test_training.py``). Give it ``price=`` the run's λ (its default is 1e-3). It
    costs ``(n+2)·H/dt`` simulated steps per step (``K`` times that when causal), about
    0.1-0.2 CPU-s per step on ``paper-sim-all`` with H = 0.1 s, nearly whatever the number
    of teams. Its record of the error each agent broadcasts at (its terminal cost) follows
    its own labels, also in the rounds the student acts, and runs on across the env's
    automatic resets.

    ``log``, when given, gets one line after each round (its samples, the fit's accuracy
    on all data so far and on the round's own states, the base rule's there, the teacher's
    send fraction there, and the CPU seconds so far).

    Returns:
        ``accuracy`` (on all data), ``send_fraction`` (the teacher's),
        ``predicted_send_fraction`` (the student's, on the same states) and, for a threshold
        action, ``base_accuracy``: the base rule's (action 0's) agreement with the teacher on
        the same states, what ``accuracy`` must beat to mean the student learnt anything.
    """
    import torch

    from etc_envs.baselines.spec import parse_policy

    specs = [spec] * len(env.sims) if isinstance(spec, str) else list(spec)
    teachers = [parse_policy(s, trust=trust) for s in specs]
    policy = model.policy
    continuous = env.tasks[0].action.continuous
    if continuous:   # the teacher's decision is send iff a ≤ log(‖e‖/c)/log R
        column = OBSERVATION_FEATURES.index("error_over_base")
        log_range = math.log(env.tasks[0].action.range)
    optim = torch.optim.Adam(policy.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(seed)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []

    def send_probability(x: torch.Tensor) -> torch.Tensor:
        """The student's probability of broadcasting.

        Binary: its softmax. Threshold: the mass of a Gaussian around its mean action below
        the cut where ``R^a·c`` meets ``‖e‖``, with a fixed width of 0.25 (action units) so
        that states far from the cut still pull the mean (the fit moves the mean only; the
        policy's own std is left to PPO).
        """
        dist = policy.get_distribution(x).distribution
        if not continuous:
            return dist.probs[:, 1]
        cut = torch.log(x[:, column].clamp_min(1e-6)) / log_range
        return torch.special.ndtr((cut - dist.mean[:, 0]) / 0.25)

    clock = time.process_time()
    def base_agrees(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """How often the base rule (action 0: send iff ``‖e‖ ≥ c``) agrees with the labels."""
        return ((x[:, column] >= 1.0) == y.bool()).float().mean()

    for round_ in range(max(1, int(rounds))):
        obs = env.reset()
        for pol, sim in zip(teachers, env.sims, strict=True):
            if hasattr(pol, "reset"):
                pol.reset(sim)
        for _ in range(steps):
            labels = np.concatenate([pol(sim).ravel() for pol, sim in zip(teachers, env.sims,
                                                                          strict=True)])
            xs.append(obs)
            ys.append(labels)
            if round_ == 0:   # the teacher acts (its own send mask, whatever the action)
                obs = env.step_masks(labels)[0]
                continue
            with torch.no_grad():
                dist = policy.get_distribution(torch.as_tensor(obs)).distribution
                act = dist.mean.numpy() if continuous else dist.probs.argmax(-1).numpy()
            obs, _, _, _ = env.step(act)
        x = torch.as_tensor(np.concatenate(xs))
        y = torch.as_tensor(np.concatenate(ys)).float()
        for _ in range(epochs):
            for idx in torch.randperm(len(x), generator=gen).split(batch):
                p_send = send_probability(x[idx]).clamp(1e-6, 1 - 1e-6)
                loss = torch.nn.functional.binary_cross_entropy(p_send, y[idx])
                optim.zero_grad()
                loss.backward()
                optim.step()
        if log is not None:
            with torch.no_grad():
                hit = (send_probability(x) >= 0.5) == y.bool()
            mine = slice(len(x) - steps * len(obs), None)   # the states this round visited
            base = (f", the base rule's {float(base_agrees(x[mine], y[mine])):.4f}"
                    if continuous else "")
            log(f"round {round_ + 1}/{max(1, int(rounds))} "
                f"({'teacher' if round_ == 0 else 'student'} acts): {len(x)} samples, "
                f"accuracy {float(hit.float().mean()):.4f}; on this round's states "
                f"{float(hit[mine].float().mean()):.4f}{base}, the teacher sends "
                f"{float(y[mine].mean()):.4f}; {time.process_time() - clock:.0f} CPU-s")
    with torch.no_grad():
        pred = send_probability(x) >= 0.5
    out = {"accuracy": float((pred == y.bool()).float().mean()),
           "send_fraction": float(y.mean()),
           "predicted_send_fraction": float(pred.float().mean())}
    if continuous:
        out["base_accuracy"] = float(base_agrees(x, y))
    return out


#: Families a ``--warm-start best`` teacher comes from: the zero-order-hold rules (the
#: learned policy broadcasts positions only; ``predictive`` needs the first-order hold).
TEACHER_FAMILIES: tuple[str, ...] = families.names(teacher=True)
#: Families a threshold action's base rule comes from (the rules with a threshold to scale).
BASE_FAMILIES: tuple[str, ...] = families.names(base=True)
#: Rules chosen so far, by ``(scenario fingerprint, λ, tuning episodes, quick, families)``.
_TEACHERS: dict[tuple[str, float, int, bool, str], str] = {}


def remember_teachers(teachers: Mapping[str, str]) -> None:
    """Take teachers chosen elsewhere (``{key: spec}`` from :func:`known_teachers`).

    A sweep chooses them once in the driver and gives them to every trial, so that no trial
    tunes the families again. A key names its scenario by fingerprint
    (:attr:`etc_envs.scenarios.Scenario.fingerprint`), so a teacher is never reused for
    another scenario of the same name.
    """
    for key, spec in teachers.items():
        fingerprint, price, episodes, quick, fams = json.loads(key)
        _TEACHERS[(str(fingerprint), float(price), int(episodes), bool(quick), str(fams))] = \
            str(spec)


def known_teachers() -> dict[str, str]:
    """The teachers chosen so far in this process, as JSON-able ``{key: spec}``."""
    return {json.dumps(list(key)): spec for key, spec in _TEACHERS.items()}


def best_teacher(scenario: Any, price: float, *, episodes: int = 8, quick: bool = False,
                 prices: Sequence[float] = (),
                 families: Sequence[str] = TEACHER_FAMILIES) -> str:
    """The SPEC of the best tuned rule of ``families`` at ``price`` on ``scenario``.

    Each family's search comes from the scenario's shipped tuned table where one fits
    (:func:`etc_envs.experiments.tuning.tune_records`), else it is tuned now on the tuning
    seeds; the choice is the point with the least ``J_λ = comm_error/ℓ + λ·rate`` *on the
    tuning seeds* among each family's chosen points (its tuning front and J_λ-best points,
    as :func:`~etc_envs.experiments.tuning.best_tuned` reads the benchmark's rows). The
    held-out seeds are never used. One search serves ``price`` and every λ in ``prices``;
    the choices are cached per scenario fingerprint and family set. The default families
    are the zero-order-hold rules (a binary policy's teacher); a threshold action's base
    comes from :data:`BASE_FAMILIES`.
    """
    from etc_envs.experiments.tuned import TunerSettings
    from etc_envs.experiments.tuning import (
        DEFAULT_PRICES,
        TUNE_SEED,
        chosen_points,
        j_of_point,
        tune_records,
    )

    fams = ",".join(families)
    scene = scenario.fingerprint or f"unfingerprinted:{id(scenario)}"
    key = (scene, float(price), int(episodes), bool(quick), fams)
    if key not in _TEACHERS:
        wanted = sorted({float(price), *(float(q) for q in prices)})
        # the benchmark's settings (its prices): a shipped table then serves; a λ beyond
        # them is tuned now for the λ asked for
        tune_prices = DEFAULT_PRICES if set(wanted) <= set(DEFAULT_PRICES) else wanted
        settings = TunerSettings(tune_episodes=int(episodes), tune_seed=TUNE_SEED,
                                 prices=tune_prices, quick=bool(quick))
        records = tune_records(scenario, families, settings)
        ell = scenario.length_scale
        for lam in wanted:
            points = [p for rec in records for p, _, _ in chosen_points(rec, wanted, 16)]
            if not points:
                raise UsageError(f"no tuned point of {fams} on {scenario.name}")
            best = min(points, key=lambda p, lam=lam: j_of_point(p, lam, ell))
            _TEACHERS[(scene, lam, int(episodes), bool(quick), fams)] = str(best["spec"])
    return _TEACHERS[key]


def build_model(cfg: Config, env, run_dir: Path):  # noqa: ANN001, ANN201 - SB3 objects
    """A fresh PPO model with the configuration's hyperparameters (also the base of a resume).

    A threshold action gets PPO's Gaussian head with its mean's last layer set to zero, so
    the untrained policy's most likely action is 0 everywhere: the base rule exactly. PPO,
    not SAC: it trains on the many sub-envs of one batched core without a replay buffer
    (~10⁵ transitions per update here), and it is what the binary policies use, so the two
    action kinds differ in the action only.
    """
    batch_size = max(1, cfg.n_steps * env.num_envs // cfg.n_minibatches)
    if cfg.algo == Algorithm.RECURRENT_PPO:
        from sb3_contrib import RecurrentPPO as algorithm

        policy = "MlpLstmPolicy"
    else:
        from stable_baselines3 import PPO as algorithm

        policy = "MlpPolicy"
    model = algorithm(policy, env, n_steps=cfg.n_steps, batch_size=batch_size,
                n_epochs=cfg.n_epochs, learning_rate=cfg.learning_rate, gamma=cfg.gamma,
                gae_lambda=cfg.gae_lambda, ent_coef=cfg.ent_coef, seed=cfg.seed,
                use_sde=_uses_sde(cfg), sde_sample_freq=-1, policy_kwargs=_policy_kwargs(cfg),
                tensorboard_log=str(run_dir / "tb"), device="cpu", verbose=0)
    if cfg.action == "threshold":
        import torch

        with torch.no_grad():
            model.policy.action_net.weight.zero_()
            model.policy.action_net.bias.zero_()
    return model


def _policy_kwargs(cfg: Config) -> dict[str, Any]:
    """The ``policy_kwargs`` of :func:`build_model` (what a resume point must fit)."""
    kwargs: dict[str, Any] = {"net_arch": [64, 64]}
    if cfg.algo == Algorithm.RECURRENT_PPO:
        kwargs["lstm_hidden_size"] = cfg.lstm_hidden_size
    if cfg.action == "threshold":
        kwargs["log_std_init"] = math.log(cfg.action_std)
    return kwargs


def _uses_sde(cfg: Config) -> bool:
    return cfg.sde and cfg.action == "threshold"


def _shape(value: Any) -> str:
    return str(tuple(value.shape)) if hasattr(value, "shape") else type(value).__name__


def check_resume_point(cfg: Config, start: ResumePoint) -> None:
    """Check that a resume point fits ``cfg``'s policy and budget, before any work starts.

    The policy's weights must have :func:`build_model`'s names and shapes, the optimizer's
    state must fit those weights, and the agent-steps the zip claims must lie within the
    budget: at most ``--total-timesteps`` plus one rollout (``n_steps`` × :func:`sub_envs`),
    what PPO overshoots it by. Nothing is unpickled; the policy is rebuilt from the spaces
    (no simulator, no tuning).

    Raises:
        ValueError: one line naming the zip and the mismatch.
    """
    import gymnasium as gym
    from stable_baselines3.common.policies import ActorCriticPolicy

    from etc_envs.envs._common import agent_observation_space

    if cfg.algo == Algorithm.RECURRENT_PPO:
        from sb3_contrib.common.recurrent.policies import (
            RecurrentActorCriticPolicy as ActorCriticPolicy,
        )

    rollout = cfg.n_steps * sub_envs(cfg)
    if start.num_timesteps > cfg.total_timesteps + rollout:
        claim = (f"--resume: {start.path} claims {start.num_timesteps} agent-steps, more than "
                 f"this run's budget can reach (--total-timesteps {cfg.total_timesteps} plus "
                 f"one rollout of {rollout})")
        if start.num_timesteps > MAX_TIMESTEPS + rollout:
            raise UsageError(f"{claim}, and more than any budget can (at most {MAX_TIMESTEPS}):"
                             " a damaged or edited checkpoint; nothing was changed")
        raise UsageError(f"{claim}: a budget below what the run trained (it is complete at "
                         f"{start.num_timesteps} agent-steps; --total-timesteps "
                         f"{start.num_timesteps} leaves it as it is, a larger one trains "
                         "further), or a damaged or edited checkpoint; nothing was changed")
    action = (gym.spaces.Box(-1.0, 1.0, (1,), np.float32) if cfg.action == "threshold"
              else gym.spaces.Discrete(2))
    policy = ActorCriticPolicy(agent_observation_space(obs_dim(cfg.observation)), action,
                               lambda _: cfg.learning_rate,
                               use_sde=_uses_sde(cfg), **_policy_kwargs(cfg))
    where = f"--resume: {start.path} does not fit this run's policy"
    weights, expected = start.params.get("policy"), policy.state_dict()
    if not isinstance(weights, dict):
        raise UsageError(f"{where}: its policy weights are not a state dict")
    for name in sorted(set(expected) | set(weights)):
        if name not in weights:
            raise UsageError(f"{where}: it lacks the weight {name}")
        if name not in expected:
            raise UsageError(f"{where}: it has a weight {name} this policy does not")
        if _shape(weights[name]) != _shape(expected[name]):
            raise UsageError(f"{where}: weight {name} has shape {_shape(weights[name])}, this "
                             f"run's policy {_shape(expected[name])} (another architecture)")
    try:
        policy.optimizer.load_state_dict(start.params.get("policy.optimizer"))
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds on a foreign state
        message = " ".join(str(exc).split())[:160]
        raise UsageError(f"{where}: its optimizer state does not ({message})") from None
    for param, state in policy.optimizer.state.items():
        for key, value in state.items():
            if key != "step" and _shape(value) != _shape(param):
                raise UsageError(f"{where}: optimizer state {key} has shape {_shape(value)} "
                                 f"for a weight of shape {_shape(param)}")


def task_specs(cfg: Config, price: float, scenarios: Sequence[Any]) -> list[Any]:
    """The training tasks at ``price``: one per scenario, with its base rule and hold.

    A threshold action's base rule on each scenario is ``cfg.base`` (a family tuned on the
    tuning seeds for ``price``, :func:`best_teacher`, or a SPEC).
    """
    from etc_envs.baselines.spec import parse_policy
    from etc_envs.task import TaskSpec

    hold = Hold.parse(cfg.hold).value if cfg.hold else None
    out = []
    for sc in scenarios:
        base = None
        if cfg.action == "threshold":
            base = parse_policy(base_spec(cfg, sc, price)).rule()
        out.append(TaskSpec.from_kwargs(
            sc, price=price, reward=cfg.reward,  # type: ignore[arg-type]
            objective=cfg.objective,  # type: ignore[arg-type]
            safety_threshold=cfg.safety_threshold, action=cfg.action,  # type: ignore[arg-type]
            base=base, action_range=cfg.action_range,
            hold=hold if hold is not None else (None if base else "zero"),
            observation=cfg.observation))
    return out


def base_spec(cfg: Config, scenario: Any, price: float) -> str:
    """The SPEC of the threshold action's base rule on ``scenario`` at ``price``."""
    if cfg.base not in ("predictive", "mixed", "best"):
        return cfg.base
    families = BASE_FAMILIES if cfg.base == "best" else (cfg.base,)
    return best_teacher(scenario, price, episodes=cfg.tune_episodes, quick=cfg.quick_eval,
                        prices=cfg.lambdas, families=families)


def policy_meta(cfg: Config, price: float, tasks: Sequence[Any]) -> dict[str, Any]:
    """What the saved zip carries besides its weights.

    :func:`etc_envs.baselines.read_policy_meta` reads it back.
    """
    meta: dict[str, Any] = {"action": cfg.action, "hold": tasks[0].hold, "price": price,
                            "features": list(observation_features(cfg.observation)),
                            "trained_on": [t.scenario.name for t in tasks]}
    if cfg.action == "threshold":
        meta.update(action_range=cfg.action_range,
                    bases={t.scenario.name: t.base.spec for t in tasks},
                    base_family=tasks[0].base.spec.split(":")[0])
    return meta


def model_tag(cfg: Config, price: float) -> str:
    """The name of a run's model for ``price`` and ``cfg.seed``.

    ``lambda0.001`` with one training seed, ``lambda0.001_seed2`` with several; the model's
    zip is ``model_<tag>.zip`` and its checkpoints are in ``checkpoints/<tag>/``.
    """
    return f"lambda{price:g}" if cfg.train_seeds == 1 else f"lambda{price:g}_seed{cfg.seed}"


def train_one(cfg: Config, price: float, run_dir: Path,
              start: ResumePoint | None | object = _KEEP) -> Path:
    """Train (or continue) the policy for one communication price; returns its zip.

    With ``cfg.select == "tuning"`` the returned zip is the snapshot :func:`select_candidate`
    keeps: the start, unless a snapshot's paired ``J_λ`` gain over it on the tuning seeds is
    significant (95 % interval below 0); one line per snapshot (steps, ``J_λ``, ``dJ`` and its
    interval) is printed, and the zip's ``selected`` metadata holds the table and the
    reason. Every snapshot stays in ``run_dir/candidates/<tag>/``.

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

    tag = model_tag(cfg, price)
    model_path = run_dir / f"model_{tag}.zip"
    ckpt_dir = run_dir / "checkpoints" / tag
    if start is _KEEP:
        start = find_resume_point(run_dir, tag) if cfg.resume else None
    assert start is None or isinstance(start, ResumePoint)
    if start is not None and run_complete(cfg, start, model_path):
        print(f"{tag}: complete at {start.num_timesteps} agent-steps (--total-timesteps "
              f"{cfg.total_timesteps}); {model_path} left as it is")
        return model_path
    done = 0 if start is None else start.num_timesteps
    # a resumed run's environments continue from fresh seeds, not the first episodes again
    scenarios = training_scenarios(cfg)
    tasks = task_specs(cfg, price, scenarios)
    env = VecMonitor(TriggerVecEnv(tasks, teams=cfg.teams, seed=cfg.seed + done))
    model = build_model(cfg, env, run_dir)
    if start is not None:
        try:
            model.set_parameters(start.params, exact_match=True, device="cpu")
        except (RuntimeError, ValueError, KeyError) as exc:
            message = " ".join(str(exc).split())[:200]
            raise UsageError(f"{start.path} does not fit this run's policy ({message})") \
                from None
        model.num_timesteps = start.num_timesteps
        model._n_updates = start.n_updates
        model._total_timesteps = max(cfg.total_timesteps, start.num_timesteps)  # if not learning
        print(f"resuming {tag} from {start.path} at {model.num_timesteps} agent-steps")
    elif cfg.action == "threshold" and cfg.warm_start == "best":
        bases = ", ".join(dict.fromkeys(t.base.spec for t in tasks))
        print(f"{tag}: starts at its base rule ({bases}): action 0")
    elif cfg.warm_start != "none":
        specs: str | list[str] = cfg.warm_start
        if cfg.warm_start == "best":
            specs = [best_teacher(sc, price, episodes=cfg.tune_episodes, quick=cfg.quick_eval,
                                  prices=cfg.lambdas)
                     for sc in scenarios]   # one simulator per scenario
        fit = warm_start(model, env.venv, specs, cfg.warm_start_steps, cfg.seed,
                         rounds=cfg.warm_start_rounds, trust=cfg.trust_policy_file)
        teacher = ", ".join(dict.fromkeys([specs] if isinstance(specs, str) else specs))
        print(f"{tag}: warm start from {teacher} ({cfg.warm_start_rounds} rounds), accuracy "
              f"{fit['accuracy']:.4f}, sends {fit['predicted_send_fraction']:.4f} "
              f"(teacher {fit['send_fraction']:.4f})")
    meta = policy_meta(cfg, price, tasks)
    cand_dir = run_dir / "candidates" / tag
    remaining = cfg.total_timesteps - model.num_timesteps
    callbacks = []
    if cfg.select == "tuning":
        cand_dir.mkdir(parents=True, exist_ok=True)
        if model.num_timesteps == 0:   # the start (a threshold action: the base rule) competes
            save_model_atomic(model, cand_dir / f"{tag}_0_steps.zip", meta=meta)
        if remaining > 0:
            calls = max(1, remaining // env.num_envs // cfg.candidates)
            callbacks.append(AtomicCheckpoint.make(calls, cand_dir, tag, meta=meta))
    if remaining > 0:
        every = max(1, cfg.checkpoint_freq // env.num_envs)
        callbacks.append(AtomicCheckpoint.make(every, ckpt_dir, tag))
        if cfg.progress:   # its total: the whole rollouts learn() runs
            callbacks.append(rollout_progress_bar())
        model.learn(remaining, callback=callbacks, tb_log_name=tag,
                    reset_num_timesteps=False)
    env.close()
    if cfg.select == "last":
        save_model_atomic(model, model_path, meta=meta)
        return model_path
    rollout = cfg.n_steps * env.num_envs
    for path in cand_dir.glob(f"{tag}_*_steps.zip"):   # a snapshot at the end is the final
        steps = _snapshot_steps(path)
        if steps and model.num_timesteps - steps <= rollout:
            path.unlink()
    save_model_atomic(model, cand_dir / f"{tag}_{model.num_timesteps}_steps.zip", meta=meta)
    chosen, table = select_candidate(cfg, price, sorted(cand_dir.glob(f"{tag}_*_steps.zip")))
    for row in table:
        print(snapshot_line(tag, row))
    print(f"{tag}: kept the policy at {chosen['steps']} agent-steps (J_λ {chosen['J']:.5g} on "
          f"the tuning seeds; {chosen['reason']})")
    from etc_envs.baselines.learned import POLICY_META

    raw = io.BytesIO(Path(chosen["path"]).read_bytes())
    out = io.BytesIO()
    with zipfile.ZipFile(raw) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.namelist():
            if item != POLICY_META:
                dst.writestr(item, src.read(item))
        dst.writestr(POLICY_META, json.dumps(
            {**meta, "selected": {"steps": chosen["steps"], "rule": SELECTION_RULE,
                                  "reason": chosen["reason"], "candidates": table}},
            indent=1, sort_keys=True))
    write_atomic(model_path, out.getvalue())
    return model_path


def run_complete(cfg: Config, start: ResumePoint, model_path: Path) -> bool:
    """Whether a resumed model needs no more training: its budget reached, its zip saved.

    Then :func:`train_one` leaves ``model_path`` as it is (byte for byte).
    """
    if start.num_timesteps < cfg.total_timesteps or not model_path.is_file():
        return False
    try:
        read_checkpoint(model_path)
    except ValueError:   # a damaged final zip is written again from the resume point
        return False
    return True


def _snapshot_steps(path: Path) -> int:
    """The agent-steps in a snapshot's name ``<tag>_<steps>_steps.zip``."""
    match = re.search(r"_(\d+)_steps\.zip$", path.name)
    return int(match.group(1)) if match else 0


#: Tuning-seed figures ``(stopped, comm_error, rate)`` of start snapshots already evaluated
#: in this process (:func:`_start_key`): every training seed of one λ starts at the same rule.
#: ``comm_error`` and ``rate`` are per-episode arrays (the paired differences need them).
_STARTS: dict[tuple[Any, ...], tuple[bool, np.ndarray, np.ndarray]] = {}


def _start_key(policy: Any, scenario: Any, episodes: int, seed: int) -> tuple[Any, ...] | None:
    """What a threshold policy's run depends on when its mean head is exactly zero, or None.

    A threshold run's start (:func:`build_model` zeroes the Gaussian mean's last layer)
    acts 0 on every observation whatever its other weights (NaN where an observation is
    NaN, alike): it sends exactly what its base rule sends, so the start snapshots of
    several training seeds of one λ, bound to one rule, give the same episodes. The key is
    that rule, the hold, the action's range and the episodes; ``None`` for any other policy.
    """
    head = getattr(getattr(policy.model, "policy", None), "action_net", None)
    if (not policy.continuous or not policy.deterministic or head is None
            or head.weight.any() or head.bias.any() or scenario.fingerprint is None):
        return None
    return ("start", policy.base, policy.hold, policy._range, scenario.fingerprint,
            int(episodes), int(seed))


#: The ``rule`` of a kept zip's ``selected`` metadata (:func:`choose_snapshot`).
SELECTION_RULE = ("the start (the reference) unless a snapshot's paired J_λ gain over it on "
                  "the tuning seeds is significant (95 % paired bootstrap interval below 0); "
                  "then the least J_λ among those")


#: The fewest paired tuning episodes from which :func:`paired_gain` gives an interval (so
#: that ``--select tuning`` can keep a trained snapshot). The percentile bootstrap is too
#: narrow on few episodes: on pure noise (normal paired differences, 300 draws each) its
#: upper end fell below 0 for 25 % of 2 episodes, 14 % of 3, 11 % of 4, 9 % of 8 and 3 % of 16
#: (2.5 % is nominal); below 8, the default ``--tune-episodes``, the start is kept.
MIN_PAIRED_EPISODES = 8


def paired_gain(j: Sequence[float] | np.ndarray, reference: Sequence[float] | np.ndarray, *,
                minimum: int = MIN_PAIRED_EPISODES
                ) -> tuple[float, tuple[float, float] | None]:
    """The mean paired difference ``j − reference`` and its 95 % paired bootstrap interval.

    ``j[e]`` and ``reference[e]`` are one policy's and the reference's ``J_λ`` on the same
    episode ``e`` (common random numbers), so each episode's difference is one unit and the
    interval is :func:`etc_envs.experiments.stats.bootstrap_ci` of the differences (the
    paired bootstrap: both are resampled with the same episodes).

    Args:
        j: the policy's ``J_λ`` per episode.
        reference: the reference's, on the same episodes.
        minimum: the fewest episodes that give an interval (at least 2; default
            :data:`MIN_PAIRED_EPISODES`).

    Returns:
        ``(mean, (low, high))``; the interval is ``None`` for fewer than ``minimum`` episodes
        or a non-finite difference (a diverged episode), and the mean NaN where it is not
        finite.
    """
    from etc_envs.experiments.stats import bootstrap_ci

    diff = np.asarray(j, dtype=float).ravel() - np.asarray(reference, dtype=float).ravel()
    with np.errstate(all="ignore"):
        mean = float(np.mean(diff)) if diff.size else math.nan
    interval = bootstrap_ci(diff) if diff.size >= max(2, int(minimum)) else None
    return (mean if math.isfinite(mean) else math.nan), interval


def choose_snapshot(rows: Sequence[Mapping[str, Any]], reference: int = 0
                    ) -> tuple[int, str]:
    """Which snapshot a ``--select tuning`` run keeps, and why (a pure function of the table).

    ``rows[reference]`` is the reference (the start; see :func:`select_candidate`); every
    row has ``J`` (mean ``J_λ`` on the tuning episodes), ``dJ_high`` (the upper end of the
    95 % paired interval of its ``J`` minus the reference's, ``None`` where there is none)
    and ``failed``. A snapshot other than the reference is kept only when its gain is
    significant, ``dJ_high < 0``, and it did not fail; among those, the least ``J``. Else
    the reference is kept. A failed reference gives way to the non-failed snapshot with the
    least ``J`` (no gain over a failed rule needs proof); when every snapshot failed, the
    least ``J`` of all is kept (a policy must be saved; the reason says so).

    Returns:
        ``(index into rows, reason)``.

    Raises:
        UsageError: no rows, or ``reference`` is not an index of them.
    """
    if not rows:
        raise UsageError("choose_snapshot needs at least one snapshot")
    if not 0 <= reference < len(rows):
        raise UsageError(f"reference must index the {len(rows)} snapshots, got {reference}")

    def least(indices: Sequence[int]) -> int:
        return min(indices, key=lambda k: (not math.isfinite(rows[k]["J"]), rows[k]["J"], k))

    ok = [k for k, r in enumerate(rows) if not r["failed"]]
    if not ok:
        return least(range(len(rows))), "every snapshot failed; the least J_λ on the tuning seeds"
    if rows[reference]["failed"]:
        return least(ok), ("the reference failed; the least J_λ on the tuning seeds among the "
                           "snapshots that did not")
    gains = [k for k in ok if k != reference and rows[k]["dJ_high"] is not None
             and rows[k]["dJ_high"] < 0]
    if not gains:
        return reference, ("the reference: no snapshot's paired J_λ gain on the tuning seeds "
                           "is significant (95 % interval below 0)")
    return least(gains), ("the least J_λ on the tuning seeds among the snapshots with a "
                          "significant paired gain over the reference (95 % interval below 0)")


def select_candidate(cfg: Config, price: float, paths: Sequence[Path]
                     ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The snapshot to keep: a significant paired ``J_λ`` gain on the tuning seeds, or the start.

    Each snapshot runs ``cfg.tune_episodes`` episodes of the tuning seed on every training
    scenario, the same episodes for every snapshot (common random numbers). An episode's
    ``J_λ = comm_error/ℓ + λ·rate`` is averaged over the scenarios (episode ``e`` of every
    scenario is one paired unit), ``J`` is its mean over the episodes, and ``dJ`` the mean
    paired difference to the *reference* with a 95 % paired bootstrap interval
    (:func:`paired_gain`). The reference is the snapshot with the fewest agent-steps: the
    start (0 steps) whenever the run saved one, i.e. for a threshold action the base rule
    itself (its untrained mean head acts 0), for a binary action the policy PPO started
    from (the behaviour-cloned teacher, or the untrained policy with ``--warm-start none``).
    A resumed run whose start snapshot is gone compares with its earliest snapshot. The
    choice is :func:`choose_snapshot`: a snapshot is kept instead of the reference only
    when the upper end of its interval is below 0 (no interval below
    :data:`MIN_PAIRED_EPISODES` tuning episodes: the start is kept); a snapshot that fails
    (no broadcast on an episode, or comm_error beyond ℓ) is never kept unless all do. The
    held-out seeds are never read.

    Returns:
        ``(chosen, table)``: rows sorted by steps with ``path`` (chosen only), ``steps``,
        ``J``, ``dJ``, ``dJ_low``, ``dJ_high`` (``None`` where undefined), ``failed`` and
        ``reference``; ``chosen`` also has ``reason``.
    """
    from etc_envs.baselines.learned import LearnedTrigger
    from etc_envs.experiments.metrics import evaluate_many
    from etc_envs.experiments.tuning import TUNE_SEED

    policies = [LearnedTrigger(path) for path in paths]
    js: list[list[np.ndarray]] = [[] for _ in paths]   # per snapshot: per scenario, episodes
    failed = [False] * len(paths)
    for sc in training_scenarios(cfg):   # every snapshot on the same episodes, as one batch
        bound = [p.for_scenario(sc) for p in policies]
        keys = [_start_key(p, sc, cfg.tune_episodes, TUNE_SEED) for p in bound]
        first = {key: keys.index(key) for key in keys if key is not None}
        todo = [k for k, key in enumerate(keys)
                if key is None or (key not in _STARTS and first[key] == k)]
        figures: dict[int, tuple[bool, np.ndarray, np.ndarray]] = {}
        for k, stats in zip(todo, evaluate_many(sc, [bound[k] for k in todo],
                                                episodes=cfg.tune_episodes, seed=TUNE_SEED),
                            strict=True):
            rate = np.asarray(stats["events_per_agent_per_s"], dtype=float).ravel()
            error = np.asarray(stats["comm_error"], dtype=float).ravel()
            figures[k] = (bool((rate <= 0).any()), error, rate)
            if keys[k] is not None:
                _STARTS[keys[k]] = figures[k]
        for k, key in enumerate(keys):
            stopped, error, rate = figures[k] if key is None else _STARTS[key]
            failed[k] |= stopped or not float(np.mean(error)) <= sc.length_scale
            js[k].append(error / sc.length_scale + price * rate)
    per_episode = [np.mean(np.stack(j), axis=0) for j in js]
    order = sorted(range(len(paths)), key=lambda k: _snapshot_steps(paths[k]))
    ref = order[0]
    table = []
    for k in order:
        d_mean, interval = paired_gain(per_episode[k], per_episode[ref])
        table.append({"path": str(paths[k]), "steps": _snapshot_steps(paths[k]),
                      "J": float(np.mean(per_episode[k])),
                      "dJ": None if math.isnan(d_mean) else d_mean,
                      "dJ_low": None if interval is None else interval[0],
                      "dJ_high": None if interval is None else interval[1],
                      "failed": failed[k], "reference": k == ref})
    index, reason = choose_snapshot(table, reference=0)
    chosen = {**table[index], "reason": reason}
    return chosen, [{k: v for k, v in r.items() if k != "path"} for r in table]


def snapshot_line(tag: str, row: Mapping[str, Any]) -> str:
    """One snapshot of :func:`select_candidate`'s table as the line ``train_one`` prints."""
    head = f"{tag}: snapshot at {row['steps']} agent-steps: J_λ {row['J']:.5g}"
    if row.get("reference"):
        return head + " (the reference)" + (", failed" if row["failed"] else "")
    d, lo, hi = row["dJ"], row["dJ_low"], row["dJ_high"]
    diff = "n/a" if d is None else f"{d:+.3g}"
    interval = "no interval" if lo is None or hi is None else f"[{lo:+.3g}, {hi:+.3g}]"
    return head + f", dJ {diff} {interval}" + (", failed" if row["failed"] else "")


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
        raise UsageError(f"--resume: no config.json in {run_dir}")
    changed = sorted(given - RESUME_OVERRIDES)
    if changed:
        raise UsageError("--resume continues the saved config; it cannot change "
                         + ", ".join("--" + c.replace("_", "-") for c in changed))
    try:
        old = json.loads(saved.read_text(encoding="utf-8"))
    except RecursionError:
        raise UsageError(f"--resume: {saved} is nested too deeply to be a run's config") from None
    except (OSError, ValueError) as exc:   # bad UTF-8, bad JSON, a 5,000-digit integer
        raise UsageError(f"--resume: {saved} is not readable JSON ({str(exc)[:120]})") from None
    if not isinstance(old, dict):
        raise UsageError(f"--resume: {saved} is not a JSON object")
    names = {f.name for f in dataclasses.fields(Config)}
    unknown = sorted(set(old) - names)
    missing = sorted(names - set(old) - RESUME_OPTIONAL - set(RESUME_LEGACY))
    if unknown:
        raise UsageError(f"--resume: {saved} has unknown fields: {', '.join(unknown)}")
    if missing:
        raise UsageError(f"--resume: {saved} is incomplete, it lacks {', '.join(missing)}")
    keep = {k: getattr(cli, k) for k in given & RESUME_OVERRIDES}
    keep["trust_policy_file"] = cli.trust_policy_file  # never from the saved file
    legacy = {k: v for k, v in RESUME_LEGACY.items() if k not in old}
    try:
        return Config(**{**legacy, **old, **keep, "resume": cli.resume})
    except ValueError as exc:
        raise UsageError(f"--resume: {saved} is invalid: {exc}") from None



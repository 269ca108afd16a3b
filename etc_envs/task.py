"""The RL task every adapter runs: a scenario, a reward, a safety cap, an action, one seeding rule.

:class:`TaskSpec` is frozen and validated once. The four adapters (PettingZoo parallel env,
Gymnasium env and VectorEnv, SB3 ``TriggerVecEnv``) take one (or, for ``TriggerVecEnv``,
several sharing a reward) plus only their own arguments (``num_envs``, ``render_mode``,
``teams``, ...); :meth:`TaskSpec.from_kwargs` builds one from the keyword arguments the
adapters accept for convenience (``scenario=``, ``price=``, ``objective=``, ...).

**Seeding** (one rule, :func:`core_seed`): an adapter's ``reset(seed=s)`` seeds its core with
``core_seed(s)``, the first 63-bit draw of ``numpy.random.default_rng(s)`` (the number a
Gymnasium env draws from its ``np_random`` seeded ``s``); a vector env gives sub-env ``i``
``core_seed(s + i)``; ``seed=None`` continues the core's generators.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast, overload

import numpy as np

from etc_envs.actions import Action, ActionKind, ThresholdRule
from etc_envs.checks import UsageError, is_integer, known_fields, optional, real, short
from etc_envs.observation import Observation, obs_dim
from etc_envs.reward import Objective, Reward, RewardMode
from etc_envs.scenarios import Scenario, make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import Hold, HoldMode
from etc_envs.topology import Topology

__all__ = ["TaskSpec", "core_seed", "check_seed", "build_scenario"]


def check_seed(seed: Any) -> int | None:
    """``seed`` as an int (``None`` stays ``None``); ``ValueError`` for a bool, float, str...

    Gymnasium accepts ``seed=True`` (a bool is an int); here it is an error, like every other
    silent coercion.
    """
    if seed is None:
        return None
    if not is_integer(seed):
        raise UsageError(f"seed must be an integer or None, got {short(seed)}")
    if seed < 0:
        raise UsageError(f"seed must be >= 0, got {seed}")
    return int(seed)


@overload
def core_seed(seed: int) -> int: ...
@overload
def core_seed(seed: None) -> None: ...
def core_seed(seed: int | None) -> int | None:
    """The core seed of an adapter reset with ``seed`` (the module's one seeding rule)."""
    seed = check_seed(seed)
    return None if seed is None else int(np.random.default_rng(seed).integers(2**63))


def build_scenario(scenario: str | Scenario, topology: Topology | None = None,
                   horizon: float | None = None,
                   scenario_kwargs: Mapping[str, Any] | None = None) -> Scenario:
    """A scenario from a name (with parameters) or a :class:`Scenario`, overridden.

    Raises:
        TypeError: ``topology`` or ``scenario_kwargs`` of the wrong kind.
        ValueError: unknown scenario name or parameter, or parameters for a built scenario.
    """
    if topology is not None and not isinstance(topology, Topology):
        raise TypeError(f"topology must be a Topology or None, got {type(topology).__name__}")
    horizon = optional(real, horizon, "horizon")
    if scenario_kwargs is not None and (
            not isinstance(scenario_kwargs, Mapping)
            or not all(isinstance(k, str) for k in scenario_kwargs)):
        raise TypeError("scenario_kwargs must be a mapping of parameter names to values, "
                        f"got {short(scenario_kwargs)}")
    if isinstance(scenario, Scenario):
        if scenario_kwargs:
            raise UsageError("scenario_kwargs only apply to a scenario given by name, "
                             f"got {short(dict(scenario_kwargs))} with Scenario "
                             f"{scenario.name!r}")
        if topology is not None:
            scenario = scenario.with_topology(topology)
        return scenario if horizon is None else scenario.with_horizon(horizon)
    if not isinstance(scenario, str):
        raise UsageError(f"scenario must be a name or a Scenario, got {type(scenario).__name__}")
    try:
        return make_scenario(scenario, topology=topology, horizon=horizon,
                             **dict(scenario_kwargs or {}))
    except (TypeError, ValueError) as exc:
        if not scenario_kwargs or "scenario_kwargs" in str(exc):
            raise
        # the factories' own messages need not name the parameter (e.g. int('x'))
        raise type(exc)(f"scenario_kwargs {short(dict(scenario_kwargs))} of scenario "
                        f"{scenario!r}: {exc}") from None


@known_fields
@dataclass(frozen=True)
class TaskSpec:
    """A scenario, the reward, the safety cap and the action: what an adapter runs.

    Attributes:
        scenario: the scenario (with ``hold`` applied to its links).
        reward: the reward (price λ, objective, team/local mode).
        safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap (``None``: off).
        action: what an agent's action means (:mod:`etc_envs.actions`): a broadcast
            decision (default) or a multiplier on a base rule's threshold.
        hold: ``"zero"`` or ``"first_order"``: the link hold the task runs on (``None``: the
            base rule's hold for a threshold action, else the scenario's own).
        observation: ``"default"`` (the ``OBS_DIM`` features) or ``"feedback"`` (channel
            feedback appended, :mod:`etc_envs.observation`; an
            :class:`~etc_envs.observation.Observation`, stored as its str).
    """

    scenario: Scenario
    reward: Reward = field(default_factory=Reward)
    safety_threshold: float | None = None
    action: Action = field(default_factory=Action)
    hold: str | None = None
    observation: str = Observation.DEFAULT.value

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Scenario):
            raise TypeError(f"scenario must be a Scenario, got {type(self.scenario).__name__}")
        if not isinstance(self.reward, Reward):
            raise TypeError(f"reward must be a Reward, got {type(self.reward).__name__}")
        if not isinstance(self.action, Action):
            raise TypeError(f"action must be an etc_envs.actions.Action, got "
                            f"{type(self.action).__name__}")
        object.__setattr__(self, "safety_threshold",
                           optional(real, self.safety_threshold, "safety_threshold",
                                    minimum=0.0, open_min=True))
        hold = self.hold
        if hold is None and self.action.base is not None:
            hold = self.action.base.hold
        hold = Hold.parse(self.scenario.hold if hold is None else hold).value
        if hold != self.scenario.hold:
            # (a Hold's value is one of the HoldMode names)
            scenario = self.scenario.with_links(hold=cast(HoldMode, hold))
            object.__setattr__(self, "scenario", scenario)
        object.__setattr__(self, "hold", hold)
        object.__setattr__(self, "observation", Observation.parse(self.observation).value)

    @property
    def obs_dim(self) -> int:
        """Features per agent of the task's observation (``OBS_DIM``, ``+ 3`` with feedback)."""
        return obs_dim(self.observation)

    @property
    def base(self) -> ThresholdRule | None:
        """The base rule of a threshold action (``None`` for a binary one)."""
        return self.action.base

    @classmethod
    def from_kwargs(cls, scenario: str | Scenario = "paper-sim-partial", *,
                    topology: Topology | None = None, horizon: float | None = None,
                    scenario_kwargs: Mapping[str, Any] | None = None, price: float = 0.01,
                    reward: RewardMode | str = "team", objective: Objective | str = "tracking",
                    safety_threshold: float | None = None, action: ActionKind | str = "binary",
                    base: ThresholdRule | None = None, action_range: float = 4.0,
                    hold: str | None = None, observation: str = "default") -> TaskSpec:
        """A spec from the adapters' keyword arguments (``reward`` is the mode).

        Args:
            scenario: a name from :data:`etc_envs.SCENARIO_NAMES` or a :class:`Scenario`.
            topology: replaces the scenario's graph, α and leader links.
            horizon: episode length in seconds.
            scenario_kwargs: parameters of a named scenario.
            price: λ ≥ 0, the price of one broadcast.
            reward: ``"team"`` or ``"local"``.
            objective: ``"tracking"``, ``"excess"`` or ``"fidelity"``.
            safety_threshold: the broadcast cap.
            action: ``"binary"`` or ``"threshold"`` (:class:`etc_envs.actions.Action`).
            base: the threshold action's base rule.
            action_range: ``R``: a threshold action's multiplier spans ``[1/R, R]``.
            hold: ``"zero"`` or ``"first_order"`` (``None``: see :class:`TaskSpec`).
            observation: ``"default"`` or ``"feedback"`` (see :class:`TaskSpec`).
        """
        return cls(build_scenario(scenario, topology, horizon, scenario_kwargs),
                   Reward(price=price, objective=objective, mode=reward), safety_threshold,
                   Action(action, base, action_range), hold, observation)

    def make_simulator(self, num_envs: int = 1, seed: int | None = None) -> Simulator:
        """The batched core of this task (with the twin when the reward needs it)."""
        return self.scenario.make_simulator(num_envs, seed=seed,
                                            safety_threshold=self.safety_threshold,
                                            twin=self.reward.needs_twin)


def spec_from(spec: TaskSpec | None, kwargs: Mapping[str, Any]) -> TaskSpec:
    """The adapters' one entry: a given spec, or one built from keyword arguments.

    Raises:
        TypeError: both a spec and task keyword arguments, or an unknown keyword.
    """
    if spec is not None:
        if kwargs:
            raise TypeError(f"give either spec or task keyword arguments, not both: "
                            f"{sorted(kwargs)}")
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"spec must be a TaskSpec, got {type(spec).__name__}")
        return spec
    try:
        return TaskSpec.from_kwargs(**kwargs)
    except TypeError as exc:
        if "unexpected keyword argument" in str(exc):
            raise TypeError(f"unknown argument: {exc}") from None
        raise

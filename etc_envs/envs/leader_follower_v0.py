"""PettingZoo parallel env: every robot and the leader decide when to broadcast (``B = 1`` core)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import conversions, wrappers

from etc_envs.checks import UsageError, integer, optional
from etc_envs.envs._common import (
    RENDER_FPS,
    RENDER_MODES,
    CoreAdapter,
    agent_action_space,
    agent_observation_space,
    binary_actions,
    send_mask,
)
from etc_envs.observation import OBS_CLIP
from etc_envs.sim.core import MESSAGE_KEYS, StepResult
from etc_envs.task import TaskSpec, check_seed

__all__ = ["LeaderFollowerParallelEnv", "parallel_env", "raw_env", "env", "LEGACY_AGENT_NAMES"]

#: Agent names of earlier versions and the names that replaced them.
LEGACY_AGENT_NAMES: dict[str, str] = {"leader": "leader_0"}

#: Action types the fast check of :meth:`LeaderFollowerParallelEnv.step` takes as they are.
_PLAIN_TYPES = frozenset({int, bool})
_BITS = frozenset({0, 1})

ObsDict = dict[str, np.ndarray]
InfoDict = dict[str, dict[str, Any]]


class LeaderFollowerParallelEnv(CoreAdapter, ParallelEnv):
    """Leader-follower team over a weighted digraph; each agent learns *when to broadcast*.

    ## Description

    ``n`` follower robots track a leader (reference robot) over a weight-unbalanced digraph
    (paper sec. III): ``w_ij > 0`` means robot *i* listens to robot *j*, and robots with leader
    access ``m_i = 1`` also listen to the leader. Each follower applies
    ``u_i = −Σ_j w_ij (x̂_i − x̂_j) − α m_i (x̂_i − x̂_L)`` on the *last broadcast* values
    ``x̂``, so a robot that stays silent lets its sampling error ``e_i = x̂_i − x_i`` grow and
    its neighbours steer on stale data. Every step of ``dt`` seconds each agent (the leader
    included) decides whether to broadcast its current state. The paper's event trigger
    (``‖e_i‖ ≥ g(t)``, :class:`etc_envs.baselines.PaperETC`) is the analytic baseline. This env is
    the ``B = 1`` view of :class:`etc_envs.sim.core.Simulator`, exposed as :attr:`sim`.

    The task (scenario, reward, safety cap) is one :class:`etc_envs.task.TaskSpec`, given as
    ``task=`` or built from the keyword arguments below (``TaskSpec.from_kwargs``).

    Agents are ``["leader_0", "robot_1", ..., "robot_n"]`` (agent index 0 of the core is the
    leader), PettingZoo's ``<descriptor>_<number>`` form; before version 0.2 the leader was
    named ``"leader"`` (:data:`LEGACY_AGENT_NAMES` maps the old name to the new one).

    ## Action Space

    ``Discrete(2)`` per agent:

    | Num | Action                                   |
    |-----|------------------------------------------|
    | 0   | hold: keep the last broadcast value       |
    | 1   | broadcast: ``x̂_i ← x_i(t)`` this step    |

    With ``action="threshold"`` (and a ``base`` rule, :mod:`etc_envs.actions`) the action is
    ``Box(-1, 1, (1,), float32)`` per agent instead: ``a`` scales the base rule's threshold by
    ``R^a``, and ``a = 0`` is the base rule exactly.

    With ``safety_threshold`` set, a broadcast is forced when ``‖e_i‖`` reaches it
    (reported as ``forced`` in the infos).

    ## Observation Space

    ``Box(-10, 10, (18,), float32)`` per agent, only what that agent knows locally
    (``etc_envs.observation.OBSERVATION_FEATURES``; ``g(t)`` is the scenario's trigger threshold,
    values are clipped to ±10):

    | Num | Observation                                                  | Min | Max |
    |-----|--------------------------------------------------------------|-----|-----|
    | 0   | error_norm_over_threshold ``‖e_i‖ / g(t)`` (paper fires at 1) | 0   | 10  |
    | 1   | error_x_over_threshold ``e_i,x / g(t)``                      | -10 | 10  |
    | 2   | error_y_over_threshold ``e_i,y / g(t)``                      | -10 | 10  |
    | 3   | threshold_decay ``g(t) / g(0)``                              | 0   | 1   |
    | 4   | steps_since_broadcast (steps since last broadcast / 100)      | 0   | 10  |
    | 5   | velocity_x_step ``u_x·dt / g(t)`` commanded (leader: ``ẋ_L``) | -10 | 10  |
    | 6   | velocity_y_step ``u_y·dt / g(t)``                            | -10 | 10  |
    | 7   | speed_step ``‖u‖·dt / g(t)``                                 | 0   | 10  |
    | 8   | hears_leader ``m_i`` (1 for the leader)                      | 0   | 1   |
    | 9   | is_leader (1 for the leader)                                 | 0   | 1   |
    | 10  | time_fraction ``t / horizon``                                | 0   | 1   |
    | 11  | in_weight ``(Σ_j w_ij + α m_i) / 10``                        | 0   | 10  |
    | 12  | error_over_base ``‖e_i‖ / c_i(t)`` (base rule; none: ``/ g``) | 0   | 10  |
    | 13  | out_weight ``Σ_j w_ji / 10`` (leader: ``α Σ_j m_j / 10``)    | 0   | 10  |
    | 14  | hops_to_leader (path length from the leader / 10)            | 0   | 10  |
    | 15  | oldest_message_age (steps since its most silent in-neighbour sent / 100) | 0 | 10 |
    | 16  | newest_message_age (steps since an in-neighbour last sent / 100) | 0 | 10 |
    | 17  | neighbour_rate (in-neighbours' broadcasts per step so far)   | 0   | 1   |

    ## Rewards

    ``reward="team"`` (default): every agent gets ``−(‖δ‖_F/ℓ)·dt − λ·(broadcasts this
    step)/(n+1)`` with ``δ = X − 1 ⊗ x_L`` after the step and ``ℓ`` the scenario's length
    scale, so ``return / T ≈ −mean_disagreement/ℓ − λ·events_per_agent_per_s`` (right-endpoint
    sum against the trapezoid rule of ``evaluate``).
    ``reward="local"``: follower *i* gets ``−(‖x_i − x_L‖/ℓ)·dt − λ·send_i``; the leader gets
    the mean disagreement of the robots that hear it in place of its own.
    ``objective`` replaces ``‖δ‖`` (``"tracking"``, the default) by ``‖δ‖ − ‖δ_ideal‖``
    (``"excess"``) or ``‖X − X_ideal‖`` (``"fidelity"``), measured against the
    ideal-communication twin that then runs beside the team
    (:meth:`etc_envs.sim.core.Simulator.rewards`); infos then also carry ``comm_error`` and
    ``ideal_disagreement``.

    ## Starting State

    The leader starts at ``x_L(0)`` of the scenario's reference (random references are
    redrawn); followers start uniformly in a disc of the scenario's ``init_spread`` around it
    (unicycles with uniform random headings). Every ``x̂`` starts at the initial state (the
    broadcast at ``t = 0`` is not counted as an event).

    ## Episode End

    Every agent is truncated when ``t`` reaches the scenario's horizon (``horizon / dt``
    steps) or after ``max_cycles`` steps, whichever comes first, and is then removed from
    :attr:`agents`. Every agent is *terminated* when the team diverges (``‖δ‖`` not finite or
    above ``DIVERGENCE_LIMIT`` length scales; ``infos[a]["diverged"]`` is then ``True``, the
    observations stay finite and the rewards' error term is capped).

    ## Arguments

    - ``task``: a :class:`etc_envs.task.TaskSpec` (then none of the task arguments below).
    - ``scenario``: a name from :data:`etc_envs.SCENARIO_NAMES` or a :class:`Scenario`
      (default ``"paper-sim-partial"``).
    - ``topology``: a :class:`Topology` that replaces the scenario's graph, α and leader links.
    - ``horizon``: episode length in seconds (default: the scenario's).
    - ``price``: λ ≥ 0, the price of one broadcast (default ``0.01``).
    - ``reward``: ``"team"`` or ``"local"``.
    - ``objective``: ``"tracking"``, ``"excess"`` or ``"fidelity"``.
    - ``safety_threshold``: force a broadcast when ``‖e_i‖`` reaches this cap (``None``: off).
    - ``render_mode``: ``None``, ``"human"`` or ``"rgb_array"``.
    - ``scenario_kwargs``: parameters of a named scenario (``random-dag``: ``n``,
      ``topology_seed``, ...).
    - ``max_cycles``: truncate after this many steps (``None``: the scenario's horizon).

    ## Version History

    - v0: initial version.

    ## Example

    >>> from etc_envs.envs import parallel_env
    >>> env = parallel_env(scenario="paper-experiment", horizon=0.05)
    >>> obs, infos = env.reset(seed=0)
    >>> env.agents
    ['leader_0', 'robot_1', 'robot_2', 'robot_3', 'robot_4']
    >>> while env.agents:
    ...     actions = {agent: int(obs[agent][0] >= 1.0) for agent in env.agents}
    ...     obs, rewards, terminations, truncations, infos = env.step(actions)
    >>> truncations["leader_0"], round(infos["leader_0"]["t"], 2)
    (True, 0.05)
    """

    metadata = {"name": "leader_follower_v0", "render_modes": RENDER_MODES,
                "render_fps": RENDER_FPS, "is_parallelizable": True}

    def __init__(self, task: TaskSpec | None = None, *, render_mode: str | None = None,
                 max_cycles: int | None = None, **task_kwargs: Any) -> None:
        self.max_cycles = optional(integer, max_cycles, "max_cycles", minimum=1)
        self._init_core(1, task, task_kwargs, render_mode)
        n = self.sim.n
        self.possible_agents = ["leader_0"] + [f"robot_{i}" for i in range(1, n + 1)]
        self.agents: list[str] = []
        self.observation_spaces = {a: agent_observation_space(self.task.obs_dim)
                                   for a in self.possible_agents}
        self.action_spaces = {a: agent_action_space(self.task.action)
                              for a in self.possible_agents}
        #: Global state for centralised critics: every agent's observation, flattened.
        self.state_space = spaces.Box(-OBS_CLIP, OBS_CLIP, ((n + 1) * self.task.obs_dim,),
                                      np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        """The observation space of ``agent`` (the same object on every call).

        Raises:
            ValueError: ``agent`` is not one of :attr:`possible_agents`.
        """
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Space:
        """The action space of ``agent`` (the same object on every call).

        Raises:
            ValueError: ``agent`` is not one of :attr:`possible_agents`.
        """
        return self.action_spaces[self._known(agent)]

    def _known(self, agent: Any) -> str:
        if not isinstance(agent, str) or agent not in self.observation_spaces:
            agents = self.possible_agents
            raise UsageError(f"unknown agent {agent!r}; the agents are {agents[0]!r} … "
                             f"{agents[-1]!r} ({len(agents)} of them)")
        return agent

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[ObsDict, InfoDict]:
        """Start an episode; a ``seed`` re-seeds the core (and the action spaces).

        Args:
            seed: re-seeds the simulator's generator; ``None`` continues it.
            options: unused.

        Returns:
            Observations and infos, one entry per agent.
        """
        seed = check_seed(seed)
        if seed is not None:
            for i, agent in enumerate(self.possible_agents):
                self.action_spaces[agent].seed(int(seed) + i)
        self._reset_core(seed)
        self.agents = self.possible_agents[:]
        self._last_sent = None
        if self.render_mode == "human":
            self.render()
        return self._observations(), self._infos(None)

    def step(self, actions: Mapping[str, Any]
             ) -> tuple[ObsDict, dict[str, float], dict[str, bool], dict[str, bool], InfoDict]:
        """Apply every live agent's broadcast decision and advance the core by ``dt``.

        Args:
            actions: ``{agent: 0 or 1}`` for every live agent (a threshold action: one
                number in ``[−1, 1]`` each, :mod:`etc_envs.actions`).

        Returns:
            Observations, rewards, terminations, truncations and infos, one entry per agent
            that was live before the step.

        Raises:
            ValueError: an action is missing, unknown, or not 0/1.
            RuntimeError: the episode is over (call :meth:`reset`).
        """
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() before step()")
        try:   # every live agent is every possible agent (they leave all at once)
            values = [actions[a] for a in self.agents]
        except (KeyError, TypeError):
            values = None
        if values is None or len(actions) != len(values):
            missing = [a for a in self.agents if a not in actions]
            unknown = [a for a in actions if a not in self.agents]
            raise UsageError(f"actions must cover exactly the live agents: missing {missing}, "
                             f"unknown {unknown}")
        if self.task.action.continuous:
            # not cast to float here: the action's send_mask refuses complex or text dtypes
            values = [np.asarray(v).reshape(-1) for v in values]
            if any(v.shape != (1,) for v in values):
                raise UsageError("threshold actions are one number per agent")
            send = send_mask(self.task, self.sim, np.concatenate(values)[None],
                             (1, len(self.possible_agents)))
            return self._advance(send)
        if _PLAIN_TYPES.issuperset(map(type, values)) and _BITS.issuperset(values):
            return self._advance(np.array([values], dtype=bool))   # plain ints / bools
        try:   # other 0/1 scalars, without numpy's per-call overhead
            ok = all(v == 0 or v == 1 for v in values) and not any(
                isinstance(v, (str, bytes, np.ndarray, complex, np.complexfloating))
                for v in values)   # 1+0j == 1: the slow path refuses it by dtype
        except (TypeError, ValueError):
            ok = False
        if ok:
            send = np.array([values], dtype=bool)
        else:   # checks shapes and values and says what is wrong
            send = binary_actions([values], (1, len(self.possible_agents)))
        return self._advance(send)

    def _advance(self, send: np.ndarray
                 ) -> tuple[ObsDict, dict[str, float], dict[str, bool], dict[str, bool], InfoDict]:
        """Step the core with the ``(1, n+1)`` send mask; the parallel API's return value."""
        result = self.sim.step(send)
        self._last_sent = result.sent[0]
        rewards = self.task.reward.compute(self.sim, result)[0]
        diverged = bool(result.diverged[0])
        done = bool(result.truncated[0]) or (
            self.max_cycles is not None and int(self.sim.steps[0]) >= self.max_cycles)
        agents = self.agents
        obs, infos = self._observations(), self._infos(result)
        reward_dict = dict(zip(agents, rewards.tolist(), strict=True))
        terminations = dict.fromkeys(agents, diverged)
        truncations = dict.fromkeys(agents, done and not diverged)
        if done or diverged:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, reward_dict, terminations, truncations, infos

    def _observations(self) -> ObsDict:
        return dict(zip(self.possible_agents, self._observe()[0], strict=True))

    def _infos(self, result: StepResult | None) -> InfoDict:
        sim = self.sim
        n1 = sim.n + 1
        if result is None:
            sent = forced = [False] * n1
            dis = float(sim.disagreement()[0])
            messages = dict.fromkeys(MESSAGE_KEYS, 0)
        else:
            sent, forced = result.sent[0].tolist(), result.forced[0].tolist()
            dis = float(result.disagreement[0])
            messages = {"messages_sent": int(result.messages_sent[0]),
                        "messages_dropped": int(result.messages_dropped[0]),
                        "messages_delivered": int(result.messages_delivered[0])}
        # the same content as step_info (for B = 1), as Python scalars built in one go
        stats = sim.stats
        common = {"disagreement": dis, "t": int(sim.steps[0]) * sim.params.dt,
                  "diverged": bool(stats.diverged[0]), **messages}
        if sim.params.twin:
            if result is not None and result.comm_error is not None:
                # the step computed them on the state the infos describe
                # (a twin's step sets both)
                comm, ideal = result.comm_error, cast(np.ndarray, result.ideal_disagreement)
            else:
                comm, ideal = sim.comm_error(), sim.ideal_disagreement()
            common["comm_error"] = float(comm[0])
            common["ideal_disagreement"] = float(ideal[0])
        per = zip(sent, forced, stats.events[0].tolist(), strict=True)
        return {a: {"sent": s, "forced": f, "events": e, **common}
                for a, (s, f, e) in zip(self.possible_agents, per, strict=True)}

    def state(self) -> np.ndarray:
        """Every agent's observation, flattened: ``((n+1)·OBS_DIM,)`` float32."""
        return self._observe()[0].ravel()

    def close(self) -> None:
        """Close the render window, if any."""
        self._close_renderer()


def parallel_env(**kwargs: Any) -> LeaderFollowerParallelEnv:
    """The parallel env (see :class:`LeaderFollowerParallelEnv` for the arguments)."""
    return LeaderFollowerParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> conversions.parallel_to_aec_wrapper:
    """The AEC form of the parallel env, unwrapped."""
    return conversions.parallel_to_aec(parallel_env(**kwargs))


class _EndEnforcingWrapper(wrappers.OrderEnforcingWrapper):
    """PettingZoo's order checks, and an error (not a warning) on a step after the end."""

    def step(self, action: Any) -> None:
        """Step the agent to act; ``RuntimeError`` once every agent is done (reset first)."""
        if self._has_reset and not self.env.agents:
            raise RuntimeError("the episode is over (every agent is terminated or truncated): "
                               "call reset() before step()")
        super().step(action)


def env(**kwargs: Any) -> wrappers.OrderEnforcingWrapper:
    """The AEC env with PettingZoo's usual checks (action bounds, call order).

    A step after the episode has ended raises ``RuntimeError``, as the parallel env's does
    (PettingZoo's own wrapper only logs a warning).
    """
    aec = wrappers.AssertOutOfBoundsWrapper(raw_env(**kwargs))
    return _EndEnforcingWrapper(aec)

"""Gymnasium env and its batched twin: one centralised agent decides every broadcast."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from etc_envs.core import MESSAGE_KEYS, Objective, StepResult
from etc_envs.envs._common import (
    RENDER_FPS,
    RENDER_MODES,
    CoreAdapter,
    binary_actions,
    scalar_extras,
    step_info,
    team_observation_space,
)
from etc_envs.scenarios import Scenario
from etc_envs.topology import Topology

__all__ = ["LeaderFollowerEnv", "LeaderFollowerVectorEnv"]

class LeaderFollowerEnv(CoreAdapter, gymnasium.Env):
    """Leader-follower team over a weighted digraph; one agent decides *who broadcasts when*.

    ## Description

    The centralised form of :class:`etc_envs.envs.LeaderFollowerParallelEnv` (same dynamics,
    same core, ``B = 1``, exposed as :attr:`sim`): ``n`` follower robots track a leader over
    a weight-unbalanced digraph, each steering on the *last broadcast* states of the robots it
    listens to, and every ``dt`` seconds a single agent chooses which of the ``n + 1`` agents
    (column 0: the leader) broadcast their current state. Use it to learn or test centralised
    schedules; the parallel env is the decentralised problem.

    ## Action Space

    ``MultiBinary(n+1)``: entry ``i`` is 1 when agent ``i`` broadcasts this step (0: the
    leader, ``i ≥ 1``: robot ``i``), 0 when it holds. With ``safety_threshold`` set, a
    broadcast is forced when ``‖e_i‖`` reaches it.

    ## Observation Space

    ``Box(-10, 10, (n+1, 12), float32)``: row ``i`` is agent ``i``'s local observation, so
    column ``Num`` of the ``| Num | Observation | Min | Max |`` table of
    :class:`~etc_envs.envs.LeaderFollowerParallelEnv` (``etc_envs.core.OBSERVATION_FEATURES``:
    sampling error over ``g(t)``, threshold decay, steps since broadcast, own velocity per step
    over ``g(t)``, leader access, leader flag, time fraction, in-weight).

    ## Rewards

    The team reward: ``−(‖δ‖_F/ℓ)·dt − λ·(broadcasts this step)/(n+1)`` with
    ``δ = X − 1 ⊗ x_L`` after the step and ``ℓ`` the scenario's length scale, so
    ``return / T ≈ −mean_disagreement/ℓ − λ·events_per_agent_per_s`` (right-endpoint sum
    against the trapezoid rule of ``evaluate``). ``objective="excess"`` or ``"fidelity"``
    measures ``‖δ‖ − ‖δ_ideal‖`` or ``‖X − X_ideal‖`` against the ideal-communication twin
    in place of ``‖δ‖`` (:meth:`etc_envs.core.Simulator.rewards`).

    ## Starting State

    The leader starts at ``x_L(0)`` (random references are redrawn), followers uniformly in
    a disc of the scenario's ``init_spread`` around it (unicycles with random headings); every
    ``x̂`` is the initial state. ``reset(seed=s)`` seeds the core from ``np_random``; the
    core's generator is the env's only randomness.

    ## Episode End

    ``terminated`` is always ``False``; ``truncated`` is ``True`` when ``t`` reaches the
    scenario's horizon (the env truncates itself; no ``TimeLimit`` is needed).

    ## Arguments

    ``scenario``, ``topology``, ``horizon``, ``price``, ``safety_threshold``, ``render_mode``,
    ``scenario_kwargs`` and ``objective`` as in
    :class:`~etc_envs.envs.LeaderFollowerParallelEnv`.

    ## Version History

    - v0: initial version.

    ## Example

    >>> import gymnasium as gym
    >>> import etc_envs
    >>> env = gym.make("etc_envs/LeaderFollower-v0", scenario="paper-experiment", horizon=0.05)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (5, 12)
    >>> obs, reward, terminated, truncated, info = env.step(obs[:, 0] >= 1.0)
    >>> info["events"].shape, terminated, truncated
    ((5,), False, False)
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, *, scenario: str | Scenario = "paper-sim-partial",
                 topology: Topology | None = None, horizon: float | None = None,
                 price: float = 0.01, safety_threshold: float | None = None,
                 render_mode: str | None = None,
                 scenario_kwargs: Mapping[str, Any] | None = None,
                 objective: Objective = "tracking") -> None:
        self._init_core(1, scenario=scenario, topology=topology, horizon=horizon, price=price,
                        safety_threshold=safety_threshold, render_mode=render_mode,
                        scenario_kwargs=scenario_kwargs, objective=objective)
        self.action_space = spaces.MultiBinary(self.sim.n + 1)
        self.observation_space = team_observation_space(self.sim.n + 1)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; a ``seed`` seeds the core from ``np_random``, else it continues.

        Args:
            seed: seed of ``np_random``.
            options: unused.

        Returns:
            The observation ``(n+1, OBS_DIM)`` and the info.
        """
        super().reset(seed=seed)
        self._reset_core(seed)
        if self.render_mode == "human":
            self.render()
        return self.sim.observe()[0], self._info(None)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Broadcast for the agents whose entry of ``action`` is 1, advance by ``dt``.

        Args:
            action: ``(n+1,)`` of 0/1 (column 0: the leader).

        Returns:
            observation, reward, terminated (always ``False``), truncated, info.
        """
        send = binary_actions(action, self.action_space.shape)
        result = self.sim.step(send[None])
        self._last_sent = result.sent[0]
        reward = float(self.sim.rewards(result, self.price, "team", self.objective)[0, 0])
        if self.render_mode == "human":
            self.render()
        return (self.sim.observe()[0], reward, False, bool(result.truncated[0]),
                self._info(result))

    def _info(self, result: StepResult | None) -> dict[str, Any]:
        info = step_info(self.sim, result)
        return {"events": info["events"][0], "disagreement": float(info["disagreement"][0]),
                "sent": info["sent"][0], "forced": info["forced"][0], "t": float(info["t"][0]),
                **scalar_extras(info, 0)}

    def close(self) -> None:
        """Close the render window, if any."""
        self._close_renderer()


class LeaderFollowerVectorEnv(CoreAdapter, gymnasium.vector.VectorEnv):
    """``num_envs`` copies of :class:`LeaderFollowerEnv` stepped as one batched core.

    Spaces, rewards and episodes are those of :class:`LeaderFollowerEnv`, with a leading
    batch axis: observations ``(num_envs, n+1, 12)``, actions ``MultiBinary((num_envs, n+1))``,
    rewards ``(num_envs,)`` and infos of arrays (``events``/``sent``/``forced``
    ``(num_envs, n+1)``, ``disagreement``/``t`` ``(num_envs,)``, each with its ``_key`` mask).

    Autoreset is ``NEXT_STEP``: the step after an environment truncates ignores its action,
    resets it and returns its reset observation with reward 0, ``terminated = truncated =
    False`` and its reset info. ``reset(seed=s)`` seeds the one core from ``np_random``.

    Args:
        num_envs: batch size.
        scenario: as in :class:`LeaderFollowerEnv`; so are the other keyword arguments.
        topology: replaces the scenario's graph.
        horizon: episode length (s).
        price: λ ≥ 0, the price of one broadcast.
        safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap.
        render_mode: ``None``, ``"human"`` or ``"rgb_array"`` (renders environment 0).
        scenario_kwargs: parameters of a named scenario.
        objective: ``"tracking"``, ``"excess"`` or ``"fidelity"``.

    Example:
        >>> import gymnasium as gym
        >>> import etc_envs
        >>> envs = gym.make_vec("etc_envs/LeaderFollower-v0", num_envs=3,
        ...                     scenario="paper-experiment", horizon=0.05)
        >>> obs, infos = envs.reset(seed=0)
        >>> obs.shape, envs.action_space.shape
        ((3, 5, 12), (3, 5))
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS,
                "autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, scenario: str | Scenario = "paper-sim-partial",
                 topology: Topology | None = None, horizon: float | None = None,
                 price: float = 0.01, safety_threshold: float | None = None,
                 render_mode: str | None = None,
                 scenario_kwargs: Mapping[str, Any] | None = None,
                 objective: Objective = "tracking") -> None:
        self._init_core(num_envs, scenario=scenario, topology=topology, horizon=horizon,
                        price=price, safety_threshold=safety_threshold,
                        render_mode=render_mode, scenario_kwargs=scenario_kwargs,
                        objective=objective)
        self.num_envs = self.sim.num_envs
        self.single_action_space = spaces.MultiBinary(self.sim.n + 1)
        self.single_observation_space = team_observation_space(self.sim.n + 1)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every environment; a ``seed`` seeds the core from ``np_random``.

        The batch shares one core generator, so a list of per-environment seeds (Gymnasium's
        ``VectorEnv`` convention) is combined into one with ``numpy.random.SeedSequence``.

        Args:
            seed: seed of ``np_random``: an int, or one int per environment.
            options: unused.

        Returns:
            Observations ``(num_envs, n+1, OBS_DIM)`` and infos.
        """
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed list has {len(seed)} entries, expected {self.num_envs}")
            seed = int(np.random.SeedSequence([int(s) for s in seed]).generate_state(1)[0])
        super().reset(seed=seed)
        self._reset_core(seed)
        self._autoreset[:] = False
        return self.sim.observe(), self._infos(None)

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every environment; those that truncated last step are reset instead.

        Args:
            actions: ``(num_envs, n+1)`` of 0/1.

        Returns:
            observations, rewards, terminations, truncations, infos (all batched).
        """
        send = binary_actions(actions, self.action_space.shape) & ~self._autoreset[:, None]
        # the core steps the whole batch; environments due for autoreset are stepped past
        # their horizon and then reset, which discards that step (its random draws for
        # position noise or packet loss are spent all the same)
        result = self.sim.step(send)
        rewards = self.sim.rewards(result, self.price, "team", self.objective)[:, 0]
        truncated = result.truncated.copy()
        done = np.flatnonzero(self._autoreset)
        if done.size:
            self.sim.reset(indices=done)
            result.sent[done] = False
            result.forced[done] = False
            for key in MESSAGE_KEYS:  # the discarded step's radio traffic
                getattr(result, key)[done] = 0
            result.disagreement[done] = self.sim.disagreement()[done]
            rewards[done] = 0.0
            truncated[done] = False
        self._autoreset = truncated
        self._last_sent = result.sent
        return (self.sim.observe(), rewards, np.zeros(self.num_envs, dtype=bool), truncated,
                self._infos(result))

    def _infos(self, result: StepResult | None) -> dict[str, Any]:
        info: dict[str, Any] = step_info(self.sim, result)
        info.update({f"_{key}": np.ones(self.num_envs, dtype=bool) for key in list(info)})
        return info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Environment 0's frame as a one-frame tuple (Gymnasium's ``VectorEnv`` convention)."""
        frame = super().render()
        return None if frame is None else (frame,)

    def close_extras(self, **kwargs: Any) -> None:
        """Close the render window, if any."""
        self._close_renderer()

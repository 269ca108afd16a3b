"""Gymnasium env and its batched twin: one centralised agent decides every broadcast."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, cast

import gymnasium
import numpy as np
from gymnasium.envs.registration import EnvSpec
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from etc_envs.checks import UsageError, integer, optional
from etc_envs.envs._common import (
    RENDER_FPS,
    RENDER_MODES,
    CoreAdapter,
    scalar_extras,
    send_mask,
    step_info,
    team_action_space,
    team_observation_space,
)
from etc_envs.reward import RewardMode
from etc_envs.sim.core import StepResult
from etc_envs.task import TaskSpec, check_seed, core_seed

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

    ``Box(-10, 10, (n+1, OBS_DIM), float32)``: row ``i`` is agent ``i``'s local observation, so
    column ``Num`` of the ``| Num | Observation | Min | Max |`` table of
    :class:`~etc_envs.envs.LeaderFollowerParallelEnv`
    (``etc_envs.observation.OBSERVATION_FEATURES``: sampling error over ``g(t)``, threshold
    decay, steps since broadcast, own velocity per step over ``g(t)``, leader access, leader
    flag, time fraction, in-weight).

    ## Rewards

    The team reward: ``−(‖δ‖_F/ℓ)·dt − λ·(broadcasts this step)/(n+1)`` with
    ``δ = X − 1 ⊗ x_L`` after the step and ``ℓ`` the scenario's length scale, so
    ``return / T ≈ −mean_disagreement/ℓ − λ·events_per_agent_per_s`` (right-endpoint sum
    against the trapezoid rule of ``evaluate``). ``objective="excess"`` or ``"fidelity"``
    measures ``‖δ‖ − ‖δ_ideal‖`` or ``‖X − X_ideal‖`` against the ideal-communication twin
    in place of ``‖δ‖`` (:meth:`etc_envs.sim.core.Simulator.rewards`).

    ## Starting State

    The leader starts at ``x_L(0)`` (random references are redrawn), followers uniformly in
    a disc of the scenario's ``init_spread`` around it (unicycles with random headings); every
    ``x̂`` is the initial state. ``reset(seed=s)`` seeds the core from ``np_random``; the
    core's generator is the env's only randomness.

    ## Episode End

    ``truncated`` is ``True`` when ``t`` reaches the scenario's horizon (the env truncates
    itself; ``env.spec.max_episode_steps`` is the horizon in steps, so wrappers such as
    ``TimeAwareObservation`` know it). ``terminated`` is ``True`` when the team diverges
    (``info["diverged"]``: ``‖δ‖`` not finite or above ``DIVERGENCE_LIMIT`` length scales;
    the observation stays finite and the reward's error term is capped). Stepping after
    either without ``reset`` raises ``RuntimeError``.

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
    (5, 18)
    >>> obs, reward, terminated, truncated, info = env.step(obs[:, 0] >= 1.0)
    >>> info["events"].shape, terminated, truncated
    ((5,), False, False)
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, task: TaskSpec | None = None, *, render_mode: str | None = None,
                 **task_kwargs: Any) -> None:
        self._init_core(1, task, task_kwargs, render_mode)
        if self.task.reward.mode != RewardMode.TEAM:
            raise UsageError("the Gymnasium env has one agent: its reward mode is 'team'")
        self.action_space = team_action_space(self.task.action, self.sim.n + 1)
        self.observation_space = team_observation_space(self.sim.n + 1, self.task.obs_dim)
        self._over = True

    @property
    def spec(self) -> EnvSpec | None:
        """The env's spec; ``max_episode_steps`` is this instance's horizon in steps."""
        return self.__dict__.get("_spec")

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self.sim.num_steps)
        self._spec = value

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
        self._over = False
        if self.render_mode == "human":
            self.render()
        return self._observe()[0], self._info(None)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Broadcast for the agents whose entry of ``action`` is 1, advance by ``dt``.

        Args:
            action: ``(n+1,)`` of 0/1 (column 0: the leader).

        Returns:
            observation, reward, terminated (the team diverged), truncated (horizon), info.

        Raises:
            RuntimeError: the episode is over (or was never started): call :meth:`reset`.
        """
        shape = cast("tuple[int, ...]", self.action_space.shape)   # (a Box or MultiBinary's)
        send = send_mask(self.task, self.sim, action, shape)
        if self._over:
            raise RuntimeError("the episode is over: call reset() before step()")
        result = self.sim.step(send)
        self._last_sent = result.sent[0]
        reward = float(self.task.reward.compute(self.sim, result)[0, 0])
        terminated = bool(result.diverged[0])
        truncated = bool(result.truncated[0]) and not terminated
        self._over = terminated or truncated
        if self.render_mode == "human":
            self.render()
        return self._observe()[0], reward, terminated, truncated, self._info(result)

    def _info(self, result: StepResult | None) -> dict[str, Any]:
        info = step_info(self.sim, result)
        return {"events": info["events"][0], "disagreement": float(info["disagreement"][0]),
                "sent": info["sent"][0], "forced": info["forced"][0], "t": float(info["t"][0]),
                "diverged": bool(info["diverged"][0]), **scalar_extras(info, 0)}

    def close(self) -> None:
        """Close the render window, if any."""
        self._close_renderer()


class LeaderFollowerVectorEnv(CoreAdapter, gymnasium.vector.VectorEnv):
    """``num_envs`` copies of :class:`LeaderFollowerEnv` stepped as one batched core.

    Spaces, rewards and episodes are those of :class:`LeaderFollowerEnv`, with a leading
    batch axis: observations ``(num_envs, n+1, OBS_DIM)``, actions ``MultiBinary((num_envs, n+1))``,
    rewards ``(num_envs,)`` and infos of arrays (``events``/``sent``/``forced``
    ``(num_envs, n+1)``, ``disagreement``/``t``/``diverged`` ``(num_envs,)``, each with its
    ``_key`` mask). ``terminated`` marks a diverged team, ``truncated`` the horizon.

    **Autoreset** (``autoreset_mode``, also in ``metadata``), as Gymnasium's vector envs:

    * ``NEXT_STEP`` (default): the step after an environment ends ignores its action, resets
      it and returns its reset observation with reward 0, ``terminated = truncated = False``
      and its reset info;
    * ``SAME_STEP``: an environment that ends is reset in the same step; its last observation
      and info are in ``infos["final_obs"]`` / ``infos["final_info"]`` (masks
      ``_final_obs`` / ``_final_info``), the returned observation is the reset one;
    * ``DISABLED``: nothing is reset; reset ended environments with
      ``reset(options={"reset_mask": mask})`` before stepping them again.

    **Seeding** follows Gymnasium's convention: ``reset(seed=s)`` gives sub-env ``i`` the
    episode of ``gym.make(...).reset(seed=s + i)`` (the same as the ``sync`` and ``async``
    vector modes); a list gives sub-env ``i`` the seed ``seed[i]``. Every sub-env has its own
    generator (:class:`etc_envs.sim.core.PerEnvGenerator`), so a sub-env's episode does not depend
    on the others'.

    Args:
        num_envs: batch size (an integer ≥ 1).
        scenario: as in :class:`LeaderFollowerEnv`; so are the other keyword arguments.
        topology: replaces the scenario's graph.
        horizon: episode length (s).
        price: λ ≥ 0, the price of one broadcast.
        safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap.
        render_mode: ``None``, ``"human"`` (shows environment 0) or ``"rgb_array"``
            (``render()`` returns one frame per sub-env).
        scenario_kwargs: parameters of a named scenario.
        objective: ``"tracking"``, ``"excess"`` or ``"fidelity"``.
        autoreset_mode: a ``gymnasium.vector.AutoresetMode`` or its value (``"NextStep"``,
            ``"SameStep"``, ``"Disabled"``).
        max_episode_steps: truncate each episode after this many steps, as the
            ``TimeLimit`` that ``gym.make_vec(..., max_episode_steps=K)`` puts on every
            sub-env in the ``sync`` and ``async`` modes (``None``: at the scenario's horizon).

    Example:
        >>> import gymnasium as gym
        >>> import etc_envs
        >>> envs = gym.make_vec("etc_envs/LeaderFollower-v0", num_envs=3,
        ...                     scenario="paper-experiment", horizon=0.05)
        >>> obs, infos = envs.reset(seed=0)
        >>> obs.shape, envs.action_space.shape
        ((3, 5, 18), (3, 5))
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, task: TaskSpec | None = None, *,
                 render_mode: str | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, **task_kwargs: Any) -> None:
        try:
            num_envs = integer(num_envs, "num_envs", minimum=1)
            self.max_episode_steps = optional(integer, max_episode_steps, "max_episode_steps",
                                              minimum=1)
        except TypeError as exc:
            raise UsageError(str(exc)) from None
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in AutoresetMode)
            raise UsageError(f"autoreset_mode must be one of {choices}, got "
                             f"{autoreset_mode!r}") from None
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self._init_core(num_envs, task, task_kwargs, render_mode)
        if self.task.reward.mode != RewardMode.TEAM:
            raise UsageError("the Gymnasium env has one agent per team: its reward mode is "
                             "'team'")
        self.num_envs = self.sim.num_envs
        self.single_action_space = team_action_space(self.task.action, self.sim.n + 1)
        self.single_observation_space = team_observation_space(self.sim.n + 1, self.task.obs_dim)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._ended = np.zeros(self.num_envs, dtype=bool)  # ended at the last step
        self._per_env_seeded = False

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every environment (or those of ``options["reset_mask"]``).

        Args:
            seed: an int ``s`` (sub-env ``i`` gets ``s + i``), one int or ``None`` per
                sub-env, or ``None`` (each sub-env's generator continues).
            options: ``{"reset_mask": bool array (num_envs,)}`` resets only those sub-envs
                (with ``DISABLED`` autoreset, the way to restart ended ones).

        Returns:
            Observations ``(num_envs, n+1, OBS_DIM)`` and infos.
        """
        seeds = self._seed_list(seed)
        mask = self._reset_mask(options)
        if seed is not None and not isinstance(seed, (list, tuple)):
            super().reset(seed=int(cast(int, seed)))   # the vector env's own np_random
        rows = np.flatnonzero(mask)
        if not self._per_env_seeded:
            # the first reset gives every sub-env its own generator (fresh entropy if unseeded)
            self.sim.reset(seed=[self._core_seed(s) for s in seeds])
            self._per_env_seeded = True
            rows = np.arange(self.num_envs)
        else:
            for i in rows:
                if seeds[i] is not None:
                    self.sim.reseed(int(i), self._core_seed(seeds[i]))
            self.sim.reset(indices=None if rows.size == self.num_envs else rows)
        self._ended[rows] = False
        self._last_sent = None
        return self._observe(), self._infos(None)

    @staticmethod
    def _core_seed(seed: int | None) -> int:
        """The core seed of a sub-env reset with ``seed`` (fresh entropy for ``None``)."""
        if seed is None:
            return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(1))
        return int(core_seed(seed))

    def _seed_list(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise UsageError(f"seed list has {len(seed)} entries, expected {self.num_envs}")
            for s in seed:
                check_seed(s)
            return [None if s is None else int(s) for s in seed]
        check_seed(seed)
        return [int(cast(int, seed)) + i for i in range(self.num_envs)]

    def _reset_mask(self, options: dict[str, Any] | None) -> np.ndarray:
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise UsageError(f"unknown reset options {sorted(options)}; only 'reset_mask'")
        if mask is None:
            return np.ones(self.num_envs, dtype=bool)
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ \
                or mask.shape != (self.num_envs,):
            raise UsageError(f"options['reset_mask'] must be a bool array of shape "
                             f"({self.num_envs},), got {mask!r}")
        if not mask.any():
            raise UsageError("options['reset_mask'] must select at least one environment")
        return mask

    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every environment, resetting ended ones as ``autoreset_mode`` says.

        Args:
            actions: ``(num_envs, n+1)`` of 0/1.

        Returns:
            observations, rewards, terminations (diverged), truncations (horizon), infos.

        Raises:
            RuntimeError: with ``DISABLED`` autoreset, an ended environment was not reset.
        """
        shape = cast("tuple[int, ...]", self.action_space.shape)   # (a Box or MultiBinary's)
        send = send_mask(self.task, self.sim, actions, shape)
        mode = self.autoreset_mode
        pending = np.flatnonzero(self._ended)
        if mode == AutoresetMode.DISABLED and pending.size:
            raise RuntimeError(f"environments {pending.tolist()} ended; reset them with "
                               "reset(options={'reset_mask': mask}) before stepping them")
        if mode == AutoresetMode.NEXT_STEP:
            send = send & ~self._ended[:, None]
        # the core steps the whole batch; environments due for autoreset are stepped past
        # their end and then reset, which discards that step (its random draws for position
        # noise or packet loss are spent all the same)
        result = self.sim.step(send)
        rewards = self.task.reward.compute(self.sim, result)[:, 0]
        terminated = result.diverged.copy()
        truncated = result.truncated & ~terminated
        if self.max_episode_steps is not None:   # the TimeLimit of the sync/async modes
            truncated |= (self.sim.steps >= self.max_episode_steps) & ~terminated
        infos = self._infos(result)
        obs = None
        if mode == AutoresetMode.NEXT_STEP and pending.size:
            self.sim.reset(indices=pending)
            rewards[pending] = 0.0
            terminated[pending] = truncated[pending] = False
            _copy_rows(infos, self._infos(None), pending)
        ended = terminated | truncated
        if mode == AutoresetMode.SAME_STEP and ended.any():
            done = np.flatnonzero(ended)
            final_obs = np.empty(self.num_envs, dtype=object)
            stepped = self._observe()
            for i in done:
                final_obs[i] = stepped[i]
            final_info = {k: v for k, v in infos.items() if not k.startswith("_")}
            final_info = {**{k: v.copy() for k, v in final_info.items()},
                          **{f"_{k}": ended.copy() for k in final_info}}
            self.sim.reset(indices=done)
            _copy_rows(infos, self._infos(None), done)
            infos.update({"final_obs": final_obs, "_final_obs": ended.copy(),
                          "final_info": final_info, "_final_info": ended.copy()})
            obs = self._observe()
            self._ended[:] = False
        else:
            self._ended = ended
        self._last_sent = result.sent
        return (self._observe() if obs is None else obs, rewards, terminated, truncated,
                infos)

    def _infos(self, result: StepResult | None) -> dict[str, Any]:
        info: dict[str, Any] = step_info(self.sim, result)
        info.update({f"_{key}": np.ones(self.num_envs, dtype=bool) for key in list(info)})
        return info

    def render(self) -> tuple[np.ndarray, ...] | None:  # type: ignore[override]  # VectorEnv's
        """One frame per sub-env in ``rgb_array`` mode (Gymnasium's ``VectorEnv`` convention).

        ``human`` mode shows environment 0 and returns ``None``.
        """
        if self.render_mode != "rgb_array":
            super().render()
            return None
        if self._renderer is None:
            from etc_envs.render import Renderer  # matplotlib: only when rendering

            self._renderer = Renderer(fps=RENDER_FPS)
        return tuple(self._renderer.render(self.sim, i, flash=self._last_sent)
                     for i in range(self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Close the render window, if any."""
        self._close_renderer()


def _copy_rows(target: dict[str, Any], source: dict[str, Any], rows: np.ndarray) -> None:
    """Overwrite rows of the batched infos ``target`` with those of ``source``."""
    for key, value in source.items():
        if not key.startswith("_"):
            target[key][rows] = value[rows]

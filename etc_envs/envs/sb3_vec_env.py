"""Stable-Baselines3 ``VecEnv`` over the batched core: one sub-env per (team, agent) pair.

A shared policy then learns from every robot at once and runs decentralised: each sub-env's
observation is one agent's local observation (:meth:`etc_envs.core.Simulator.observe`, whose
``is_leader`` feature tells the leader apart). Several scenarios (for example random DAGs of
different sizes) can be mixed; each keeps its own batched simulator and the sub-envs are
their concatenation, team-major then agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from etc_envs.core import (
    OBS_DIM,
    Objective,
    RewardMode,
    Simulator,
    check_objective,
    check_price,
    check_reward_mode,
)
from etc_envs.envs._common import (
    _optional_real,
    agent_observation_space,
    binary_actions,
    check_seed,
)
from etc_envs.scenarios import Scenario, make_scenario

__all__ = ["TriggerVecEnv"]


class TriggerVecEnv(VecEnv):
    """SB3 ``VecEnv``: every (team, agent) pair of one or more batched simulators is a sub-env.

    It follows ``DummyVecEnv``'s contract: automatic reset of finished teams, the final
    observation in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]``
    (``True`` at the horizon; a team that diverges ends with ``infos[i]["diverged"] = True``
    and ``TimeLimit.truncated = False``, a termination), and seeds from :meth:`seed` applied
    at the next :meth:`reset`. The simulation step is vectorised (a Python loop runs only over
    the few scenarios); the infos list is built per sub-env, as SB3 requires. With
    ``render_mode="rgb_array"``, :meth:`render` returns a frame of team 0 of the first
    scenario (what SB3's ``VecVideoRecorder`` records).

    Args:
        scenarios: a scenario, a scenario name, or a sequence of them.
        teams: teams (batch size ``B``) per scenario.
        price: λ, the price of one broadcast in the reward.
        reward: ``"team"`` or ``"local"`` (see :meth:`etc_envs.core.Simulator.rewards`).
        safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap.
        seed: seed of the first reset (scenario ``k`` gets ``seed + first sub-env of k``).
        objective: ``"tracking"``, ``"excess"`` or ``"fidelity"`` (the last two run the
            ideal-communication twin beside every team).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    def __init__(self, scenarios: Scenario | str | Sequence[Scenario | str], *, teams: int = 8,
                 price: float = 0.01, reward: RewardMode = "team",
                 safety_threshold: float | None = None, seed: int | None = None,
                 objective: Objective = "tracking", render_mode: str | None = None) -> None:
        if isinstance(scenarios, (Scenario, str)):
            scenarios = [scenarios]
        self.scenarios = [make_scenario(s) if isinstance(s, str) else s for s in scenarios]
        if not self.scenarios:
            raise ValueError("TriggerVecEnv needs at least one scenario")
        if isinstance(teams, bool) or not isinstance(teams, (int, np.integer)) or teams < 1:
            raise ValueError(f"teams must be an integer >= 1, got {teams!r}")
        self.price = check_price(price)
        self.reward_mode: RewardMode = check_reward_mode(reward)
        self.objective: Objective = check_objective(objective)
        safety_threshold = _optional_real(safety_threshold, "safety_threshold")
        seed = check_seed(seed)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._renderer = None
        self.sims: list[Simulator] = [
            s.make_simulator(num_envs=int(teams), seed=seed, safety_threshold=safety_threshold,
                             twin=self.objective != "tracking")
            for s in self.scenarios]
        sizes = [sim.num_envs * (sim.n + 1) for sim in self.sims]
        self._bounds = np.concatenate([[0], np.cumsum(sizes)])
        super().__init__(int(self._bounds[-1]), agent_observation_space(), gym.spaces.Discrete(2))
        if seed is not None:
            self.seed(seed)
        self._actions = np.zeros(self.num_envs, dtype=bool)

    # ------------------------------------------------------------- VecEnv API
    def reset(self) -> VecEnvObs:
        """Reset every team (applying pending seeds) and return all observations."""
        for k, sim in enumerate(self.sims):
            seed = self._seeds[int(self._bounds[k])]
            sim.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return self._observe()

    def step_async(self, actions: np.ndarray) -> None:  # noqa: D102
        self._actions = binary_actions(np.asarray(actions).reshape(-1), (self.num_envs,))

    def step_wait(self) -> VecEnvStepReturn:  # noqa: D102
        obs = np.empty((self.num_envs, OBS_DIM), dtype=np.float32)
        rewards = np.empty(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for k, sim in enumerate(self.sims):
            lo, hi = int(self._bounds[k]), int(self._bounds[k + 1])
            n1 = sim.n + 1
            result = sim.step(self._actions[lo:hi].reshape(sim.num_envs, n1))
            rewards[lo:hi] = sim.rewards(result, self.price, self.reward_mode,
                                         self.objective).ravel()
            block = sim.observe().reshape(-1, OBS_DIM)
            finished = np.flatnonzero(result.truncated | result.diverged)
            if finished.size:
                rows = (finished[:, None] * n1 + np.arange(n1)).ravel()
                dones[lo + rows] = True
                for r in rows:
                    team = r // n1
                    diverged = bool(result.diverged[team])
                    infos[lo + r]["terminal_observation"] = block[r].copy()
                    infos[lo + r]["TimeLimit.truncated"] = not diverged
                    if diverged:
                        infos[lo + r]["diverged"] = True
                sim.reset(indices=finished)
                block = sim.observe().reshape(-1, OBS_DIM)
            obs[lo:hi] = block
            forced = np.flatnonzero(result.forced.ravel())
            for r in forced:
                infos[lo + r]["forced"] = True
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Close the renderer, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """A frame of team 0 of the first scenario (``rgb_array`` mode), else ``None``."""
        if (mode or self.render_mode) != "rgb_array":
            return None
        if self._renderer is None:
            from etc_envs.render import Renderer

            self._renderer = Renderer()
        return self._renderer.render(self.sims[0], 0)

    def get_images(self) -> list[np.ndarray]:
        """One frame per team of the first scenario (SB3's ``VecEnv.get_images``)."""
        if self.render_mode != "rgb_array":
            return []
        frame = self.render()
        assert frame is not None
        return [self._renderer.render(self.sims[0], k) for k in range(self.sims[0].num_envs)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attributes are shared by all sub-envs: the same value for each index."""
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set a shared attribute (it applies to every sub-env)."""
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method of this vec env once per requested index."""
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        """Sub-envs are views of the core, never Gymnasium-wrapped."""
        return [False for _ in self._get_indices(indices)]

    # --------------------------------------------------------------- helpers
    def _observe(self) -> np.ndarray:
        return np.concatenate([sim.observe().reshape(-1, OBS_DIM) for sim in self.sims])

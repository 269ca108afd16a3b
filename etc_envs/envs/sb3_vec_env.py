"""Stable-Baselines3 ``VecEnv`` over the batched core: one sub-env per (team, agent) pair.

A shared policy then learns from every robot at once and runs decentralised: each sub-env's
observation is one agent's local observation (:func:`etc_envs.observation.observe`, whose
``is_leader`` feature tells the leader apart). Several tasks (for example random DAGs of
different sizes) can be mixed; each keeps its own batched simulator and the sub-envs are
their concatenation, team-major then agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from etc_envs.checks import UsageError, integer
from etc_envs.envs._common import agent_action_space, agent_observation_space
from etc_envs.observation import observe
from etc_envs.reward import RewardMode
from etc_envs.scenarios import Scenario
from etc_envs.sim.core import Simulator
from etc_envs.task import TaskSpec, check_seed, core_seed, spec_from

if TYPE_CHECKING:   # matplotlib: loaded only when rendering
    from etc_envs.render import Renderer

__all__ = ["TriggerVecEnv", "SubEnv", "evaluate_teams"]


@dataclass(frozen=True)
class SubEnv:
    """What one sub-env of a :class:`TriggerVecEnv` is: one agent of one team of a task.

    ``get_attr`` reads these fields (``task``, ``scenario``, ``team``, ``agent``; anything
    else falls back to the vec env's shared attributes).
    """

    task: TaskSpec
    team: int
    agent: int

    @property
    def scenario(self) -> Scenario:
        """The sub-env's scenario."""
        return self.task.scenario


class TriggerVecEnv(VecEnv):
    """SB3 ``VecEnv``: every (team, agent) pair of one or more batched simulators is a sub-env.

    It follows ``DummyVecEnv``'s contract: automatic reset of finished teams, the final
    observation in ``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]``
    (``True`` at the horizon; a team that diverges ends with ``infos[i]["diverged"] = True``
    and ``TimeLimit.truncated = False``, a termination), and seeds from :meth:`seed` applied
    at the next :meth:`reset` (the simulator of task ``k`` gets ``core_seed(seed + first
    sub-env of k)``, :func:`etc_envs.task.core_seed`). The simulation step is vectorised (a
    Python loop runs only over the few tasks); the infos list is built per sub-env, as SB3
    requires. ``get_attr`` / ``env_method`` act on sub-envs (:class:`SubEnv`; ``"reset"``
    resets the teams of the given sub-envs). With ``render_mode="rgb_array"``,
    :meth:`render` returns a frame of team 0 of the first task (what SB3's
    ``VecVideoRecorder`` records).

    Args:
        tasks: a :class:`~etc_envs.task.TaskSpec`, a scenario, a scenario name, or a sequence
            of them; scenarios and names are made tasks with ``task_kwargs``.
        teams: teams (batch size ``B``) per task.
        seed: seed of the first reset.
        render_mode: ``None`` or ``"rgb_array"``.
        **task_kwargs: :meth:`TaskSpec.from_kwargs` arguments for tasks given as scenarios:
            ``price``, ``reward`` (``"team"`` / ``"local"``), ``objective``,
            ``safety_threshold``, ``horizon``...
    """

    def __init__(self, tasks: TaskSpec | Scenario | str | Sequence[TaskSpec | Scenario | str],
                 *, teams: int = 8, seed: int | None = None, render_mode: str | None = None,
                 **task_kwargs: Any) -> None:
        if isinstance(tasks, (TaskSpec, Scenario, str)):
            tasks = [tasks]
        if not isinstance(tasks, (list, tuple)) or not tasks or not all(
                isinstance(t, (TaskSpec, Scenario, str)) for t in tasks):
            raise TypeError(f"tasks must be a TaskSpec, a Scenario, a scenario name or a "
                            f"non-empty list of them, got {tasks!r:.80}")
        self.tasks: list[TaskSpec] = []
        for t in tasks:
            if isinstance(t, TaskSpec) and task_kwargs:
                raise TypeError("task keyword arguments apply to scenarios, not to TaskSpecs: "
                                f"{sorted(task_kwargs)}")
            self.tasks.append(t if isinstance(t, TaskSpec)
                              else spec_from(None, {"scenario": t, **task_kwargs}))
        if not self.tasks:
            raise UsageError("TriggerVecEnv needs at least one task")
        rewards = {t.reward for t in self.tasks}
        if len(rewards) > 1:
            raise UsageError(f"every task of one TriggerVecEnv shares its reward, got {rewards}")
        if len({t.observation for t in self.tasks}) > 1:
            raise UsageError("every task of one TriggerVecEnv shares its observation, got "
                             f"{sorted({t.observation for t in self.tasks})}")
        kinds = {(t.action.kind, t.action.range) for t in self.tasks}
        if len(kinds) > 1:
            raise UsageError("every task of one TriggerVecEnv shares its action kind and "
                             f"range, got {sorted(kinds)}")
        try:
            teams = integer(teams, "teams", minimum=1)
        except TypeError as exc:
            raise UsageError(str(exc)) from None
        seed = check_seed(seed)
        if render_mode not in (None, "rgb_array"):
            raise UsageError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.reward = self.tasks[0].reward
        self._renderer: Renderer | None = None
        self.sims: list[Simulator] = [t.make_simulator(num_envs=teams) for t in self.tasks]
        sizes = [sim.num_envs * (sim.n + 1) for sim in self.sims]
        self._bounds = np.concatenate([[0], np.cumsum(sizes)])
        self._dim = self.tasks[0].obs_dim
        super().__init__(int(self._bounds[-1]), agent_observation_space(self._dim),
                         agent_action_space(self.tasks[0].action))
        if seed is not None:   # (SB3's seed(None) would draw from NumPy's global generator)
            self.seed(seed)
        self._actions = np.zeros(self.num_envs, dtype=self.action_space.dtype)

    @property
    def scenarios(self) -> list[Scenario]:
        """The tasks' scenarios, in order."""
        return [t.scenario for t in self.tasks]

    @property
    def price(self) -> float:
        """λ, the price of one broadcast."""
        return self.reward.price

    @property
    def objective(self) -> str:
        """What the reward's error term measures."""
        return self.reward.objective

    @property
    def reward_mode(self) -> str:
        """``"team"`` or ``"local"``."""
        return self.reward.mode

    # ------------------------------------------------------------- VecEnv API
    def seed(self, seed: int | None = None) -> Sequence[None | int]:
        """Seed the next :meth:`reset` (SB3's rule: sub-env ``i`` gets ``seed + i``).

        Raises:
            ValueError: ``seed`` is not a non-negative integer or ``None`` (a bool or a
                string is refused, not coerced).
        """
        return super().seed(check_seed(seed))

    def reset(self) -> VecEnvObs:
        """Reset every team (applying pending seeds) and return all observations."""
        for k, sim in enumerate(self.sims):
            sim.reset(seed=core_seed(self._seeds[int(self._bounds[k])]))
        self._reset_seeds()
        self._reset_options()
        return self._observe()

    def step_async(self, actions: np.ndarray) -> None:  # noqa: D102
        actions = np.asarray(actions)
        if actions.size != self.num_envs:
            raise UsageError(f"actions have shape {actions.shape}, expected ({self.num_envs},)")
        self._actions = actions.reshape(-1)

    def step_wait(self) -> VecEnvStepReturn:  # noqa: D102
        sends = []
        for k, (sim, task) in enumerate(zip(self.sims, self.tasks, strict=True)):
            lo, hi = int(self._bounds[k]), int(self._bounds[k + 1])
            acts = self._actions[lo:hi].reshape(sim.num_envs, sim.n + 1)
            sends.append(task.action.send_mask(sim, acts))
        return self._advance(sends)

    def step_masks(self, send: np.ndarray) -> VecEnvStepReturn:
        """Step with broadcast decisions ``(num_envs,)`` themselves, whatever the action kind.

        What a teacher does on a threshold-action env (:func:`etc_envs.training.warm_start`):
        its decisions are not a function of one threshold multiplier.
        """
        send = np.asarray(send, dtype=bool).reshape(-1)
        if send.size != self.num_envs:
            raise UsageError(f"send mask has {send.size} entries, expected {self.num_envs}")
        return self._advance([send[int(self._bounds[k]):int(self._bounds[k + 1])]
                              .reshape(sim.num_envs, sim.n + 1)
                              for k, sim in enumerate(self.sims)])

    def _advance(self, sends: list[np.ndarray]) -> VecEnvStepReturn:
        """Step every simulator with its ``(B, n+1)`` send mask; SB3's step return."""
        obs = np.empty((self.num_envs, self._dim), dtype=np.float32)
        rewards = np.empty(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for k, sim in enumerate(self.sims):
            lo, hi = int(self._bounds[k]), int(self._bounds[k + 1])
            n1 = sim.n + 1
            task = self.tasks[k]
            result = sim.step(sends[k])
            rewards[lo:hi] = self.reward.compute(sim, result).ravel()
            block = observe(sim, task.base, task.observation).reshape(-1, self._dim)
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
                block = observe(sim, task.base, task.observation).reshape(-1, self._dim)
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
        """A frame of team 0 of the first task (``rgb_array`` mode), else ``None``."""
        if (mode or self.render_mode) != "rgb_array":
            return None
        return self._team_frame(0, 0)

    def get_images(self) -> list[np.ndarray]:
        """One frame per team of the first task (SB3's ``VecEnv.get_images``)."""
        if self.render_mode != "rgb_array":
            return []
        return [self._team_frame(0, k) for k in range(self.sims[0].num_envs)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The attribute of each requested sub-env (:class:`SubEnv`, else the shared one)."""
        out = []
        for i in self._get_indices(indices):
            sub = self.sub_env(i)
            out.append(getattr(sub, attr_name) if hasattr(sub, attr_name)
                       else getattr(self, attr_name))
        return out

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set a shared attribute; it applies to every sub-env, so ``indices`` must be all.

        Raises:
            ValueError: a subset of sub-envs (their attributes are shared), or a field of
                :class:`SubEnv`.
        """
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise UsageError("TriggerVecEnv's attributes are shared by all sub-envs: set them "
                             "for every index")
        if attr_name in ("task", "team", "agent", "scenario"):
            raise UsageError(f"{attr_name!r} is fixed per sub-env")
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call a method on each requested sub-env.

        ``"reset"`` resets the team of each sub-env (each team once) and returns each
        sub-env's new observation; ``"render"`` returns its team's frame. Any other name is
        a method of :class:`SubEnv`.
        """
        idx = list(self._get_indices(indices))
        if method_name == "reset":
            teams: dict[int, set[int]] = {}
            for i in idx:
                k, team, _ = self._locate(i)
                teams.setdefault(k, set()).add(team)
            for k, rows in teams.items():
                self.sims[k].reset(indices=np.array(sorted(rows)))
            obs = self._observe()
            return [obs[i] for i in idx]
        if method_name == "render":
            return [self._team_frame(*self._locate(i)[:2]) for i in idx]
        return [getattr(self.sub_env(i), method_name)(*method_args, **method_kwargs)
                for i in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        """Sub-envs are views of the core, never Gymnasium-wrapped."""
        return [False for _ in self._get_indices(indices)]

    # --------------------------------------------------------------- helpers
    def _locate(self, index: int) -> tuple[int, int, int]:
        """``(task, team, agent)`` of sub-env ``index``."""
        if not 0 <= index < self.num_envs:
            raise IndexError(f"sub-env index {index} outside 0..{self.num_envs - 1}")
        k = int(np.searchsorted(self._bounds, index, side="right") - 1)
        team, agent = divmod(index - int(self._bounds[k]), self.sims[k].n + 1)
        return k, team, agent

    def sub_env(self, index: int) -> SubEnv:
        """What sub-env ``index`` is (its task, team and agent)."""
        k, team, agent = self._locate(index)
        return SubEnv(self.tasks[k], team, agent)

    def _team_frame(self, k: int, team: int) -> np.ndarray:
        if self._renderer is None:
            from etc_envs.render import Renderer  # matplotlib: only when rendering

            self._renderer = Renderer()
        return self._renderer.render(self.sims[k], team)

    def _observe(self) -> np.ndarray:
        return np.concatenate([observe(sim, task.base, task.observation).reshape(-1, self._dim)
                               for sim, task in zip(self.sims, self.tasks, strict=True)])


def evaluate_teams(model: Any, env: TriggerVecEnv, n_eval_episodes: int = 10,
                   deterministic: bool = True, return_episode_rewards: bool = False
                   ) -> tuple[float, float] | tuple[list[float], list[int]]:
    """SB3's ``evaluate_policy`` for :class:`TriggerVecEnv`, counting each team episode once.

    ``stable_baselines3.common.evaluation.evaluate_policy`` sees every (team, agent) sub-env
    as an episode of its own: with the team reward, every agent of a team receives the team's
    reward, so one team episode is counted ``n+1`` times (its mean is right, its count and
    spread are not). Here a team's return is the sum of its team reward over the episode (the
    reward of the team's first sub-env; with ``reward="local"``, the sum over its agents),
    and each team contributes ``n_eval_episodes / teams`` episodes, as ``evaluate_policy``
    spreads episodes over its envs (so teams that end early, by diverging, do not weigh more).

    Args:
        model: anything with SB3's ``predict(obs, deterministic=...)``.
        env: the vec env (it is reset first).
        n_eval_episodes: team episodes to run.
        deterministic: the policy's most likely action.
        return_episode_rewards: return the per-episode returns and lengths (steps) instead.

    Returns:
        ``(mean, std)`` of the team returns, or ``(returns, lengths)``.

    Raises:
        ValueError: ``n_eval_episodes`` is not a positive integer.
    """
    try:
        n_eval_episodes = integer(n_eval_episodes, "n_eval_episodes", minimum=1)
    except TypeError as exc:
        raise UsageError(str(exc)) from None
    team_of: list[np.ndarray] = []
    first: list[int] = []
    for k, sim in enumerate(env.sims):
        base, n1 = int(env._bounds[k]), sim.n + 1
        offset = len(first)
        team_of.append(offset + np.arange(sim.num_envs * n1) // n1)
        first.extend(base + np.arange(sim.num_envs) * n1)
    team = np.concatenate(team_of)
    n_teams = len(first)
    local = env.reward_mode == RewardMode.LOCAL
    targets = np.array([(n_eval_episodes + i) // n_teams for i in range(n_teams)])
    counts = np.zeros(n_teams, dtype=int)
    current = np.zeros(n_teams)
    length = np.zeros(n_teams, dtype=int)
    returns: list[float] = []
    lengths: list[int] = []
    obs = env.reset()
    while (counts < targets).any():
        actions, _ = model.predict(obs, deterministic=deterministic)
        obs, rewards, dones, _ = env.step(actions)
        current += (np.bincount(team, weights=rewards, minlength=n_teams) if local
                    else rewards[first])
        length += 1
        for t in np.flatnonzero(dones[first]):
            if counts[t] < targets[t]:
                returns.append(float(current[t]))
                lengths.append(int(length[t]))
                counts[t] += 1
            current[t], length[t] = 0.0, 0
    if return_episode_rewards:
        return returns, lengths
    return float(np.mean(returns)), float(np.std(returns))

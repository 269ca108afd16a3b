"""What the PettingZoo, Gymnasium and vector adapters share: building the core and its spaces."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from etc_envs.actions import Action
from etc_envs.checks import UsageError
from etc_envs.observation import OBS_CLIP, OBS_DIM, observe
from etc_envs.scenarios import Scenario
from etc_envs.sim.core import MESSAGE_KEYS, Simulator, StepResult
from etc_envs.task import TaskSpec, core_seed, spec_from

if TYPE_CHECKING:
    from etc_envs.render import Renderer

RENDER_MODES = ["human", "rgb_array"]
RENDER_FPS = 30
#: Per-step message counts of :class:`~etc_envs.sim.core.StepResult` copied into infos.


def binary_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Send mask from 0/1 actions of ``shape``; ``ValueError`` for another shape or value."""
    send = np.asarray(actions)
    if send.shape != shape:
        raise UsageError(f"actions have shape {send.shape}, expected {shape}")
    return Action().send_mask(None, send)  # type: ignore[arg-type]  # binary needs no sim


def send_mask(task: TaskSpec, sim: Simulator, actions: Any,
              shape: tuple[int, ...]) -> np.ndarray:
    """The ``(B, n+1)`` send mask of a task's actions given in ``shape``.

    Raises:
        ValueError: actions of another shape, or values the task's action does not take.
    """
    a = np.asarray(actions)
    if a.shape != shape:
        raise UsageError(f"actions have shape {a.shape}, expected {shape}")
    return task.action.send_mask(sim, a.reshape(sim.num_envs, sim.n + 1))


def agent_action_space(action: Action) -> spaces.Space:
    """One agent's action: ``Discrete(2)``, or a ``Box(−1, 1, (1,))`` threshold action."""
    if action.continuous:
        return spaces.Box(-1.0, 1.0, (1,), np.float32)
    return spaces.Discrete(2)


def team_action_space(action: Action, n_agents: int) -> spaces.Space:
    """Every agent's action: ``MultiBinary(n)``, or ``Box(−1, 1, (n,))`` threshold actions."""
    if action.continuous:
        return spaces.Box(-1.0, 1.0, (n_agents,), np.float32)
    return spaces.MultiBinary(n_agents)


def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` unchanged; raises ``ValueError`` unless ``None`` or in RENDER_MODES."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise UsageError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
    return render_mode


def agent_observation_space(dim: int = OBS_DIM) -> spaces.Box:
    """One agent's observation: the core's ``OBS_DIM`` local features, clipped to ±OBS_CLIP.

    ``dim``: the features per agent (``TaskSpec.obs_dim``: ``OBS_DIM + 3`` with feedback).
    """
    return spaces.Box(-OBS_CLIP, OBS_CLIP, (dim,), np.float32)


def team_observation_space(n_agents: int, dim: int = OBS_DIM) -> spaces.Box:
    """Every agent's observation stacked, ``(n_agents, dim)`` (``dim``: ``OBS_DIM``)."""
    return spaces.Box(-OBS_CLIP, OBS_CLIP, (n_agents, dim), np.float32)


def step_info(sim: Simulator, result: StepResult | None) -> dict[str, np.ndarray]:
    """Batched step statistics for infos (after a reset, ``result=None``: nobody has sent).

    Returns:
        ``sent``, ``forced``, ``events`` ``(B, n+1)`` and ``disagreement``, ``t``,
        ``diverged`` and this
        step's radio message counts ``messages_sent``, ``messages_dropped``,
        ``messages_delivered`` ``(B,)`` (one message per broadcast and listening edge); with
        the ideal-communication twin also ``comm_error`` and ``ideal_disagreement`` ``(B,)``.
    """
    if result is None:
        none = np.zeros((sim.num_envs, sim.n + 1), dtype=bool)
        sent, forced, dis = none, none.copy(), sim.disagreement()
        zero = np.zeros(sim.num_envs, dtype=np.int64)
        messages = dict.fromkeys(MESSAGE_KEYS, zero)
    else:
        sent, forced, dis = result.sent, result.forced, result.disagreement
        messages = {key: getattr(result, key) for key in MESSAGE_KEYS}
    info = {"sent": sent.copy(), "forced": forced.copy(), "events": sim.events.copy(),
            "disagreement": np.asarray(dis, dtype=float).copy(),
            "t": sim.steps * sim.dt,   # from the step count, not an accumulated sum
            "diverged": sim.diverged.copy()}
    info.update({key: np.array(value, dtype=np.int64) for key, value in messages.items()})
    if sim.twin:
        info["comm_error"] = sim.comm_error().copy()
        info["ideal_disagreement"] = sim.ideal_disagreement().copy()
    return info


def scalar_extras(info: Mapping[str, np.ndarray], row: int) -> dict[str, int | float]:
    """One environment's message counts (and twin figures, when present) from batched infos."""
    extra: dict[str, int | float] = {key: int(info[key][row]) for key in MESSAGE_KEYS}
    extra.update({key: float(info[key][row]) for key in ("comm_error", "ideal_disagreement")
                  if key in info})
    return extra


class CoreAdapter:
    """What every adapter holds: its task, the task's batched core and a renderer.

    Subclasses call :meth:`_init_core` from their constructor and set ``_last_sent`` (the
    step's send mask, drawn as a flash) after each step.
    """

    task: TaskSpec
    sim: Simulator
    render_mode: str | None

    def _init_core(self, num_envs: int, task: TaskSpec | None, task_kwargs: Mapping[str, Any],
                   render_mode: str | None) -> None:
        self.task = spec_from(task, task_kwargs)
        self.render_mode = check_render_mode(render_mode)
        self.sim = self.task.make_simulator(int(num_envs))
        self._last_sent: np.ndarray | None = None
        self._renderer: Renderer | None = None

    @property
    def scenario(self) -> Scenario:
        """The task's scenario."""
        return self.task.scenario

    @property
    def price(self) -> float:
        """λ, the price of one broadcast."""
        return self.task.reward.price

    @property
    def objective(self) -> str:
        """What the reward's error term measures."""
        return self.task.reward.objective

    @property
    def reward_mode(self) -> str:
        """``"team"`` or ``"local"``."""
        return self.task.reward.mode

    def _observe(self) -> np.ndarray:
        """Every team's observations, ``(B, n+1, OBS_DIM)`` (with the task's base rule)."""
        return observe(self.sim, self.task.base, self.task.observation)

    def _reset_core(self, seed: int | None) -> None:
        """Reset every team of the core: ``seed`` through :func:`etc_envs.task.core_seed`."""
        self.sim.reset(seed=core_seed(seed))
        self._last_sent = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickle / deepcopy state; the render window is not copied (a copy opens its own)."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    def render(self) -> np.ndarray | None:
        """Environment 0's frame in ``rgb_array`` mode (``(H, W, 3)`` uint8), else ``None``.

        ``human`` mode shows the frame in a matplotlib window (headless: warns once).
        """
        if self.render_mode is None:
            return None
        if self._renderer is None:
            # here: matplotlib loads only for an env that renders (every adapter's render)
            from etc_envs.render import Renderer

            self._renderer = Renderer(fps=RENDER_FPS)
        frame = self._renderer.render(self.sim, flash=self._last_sent)
        if self.render_mode == "human":
            self._renderer.show(frame)
            return None
        return frame

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

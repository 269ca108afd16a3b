"""What the PettingZoo, Gymnasium and vector adapters share: building the core and its spaces."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from etc_envs.core import (
    MESSAGE_KEYS,
    OBS_CLIP,
    OBS_DIM,
    Objective,
    Simulator,
    StepResult,
    check_objective,
    check_price,
)
from etc_envs.render import Renderer
from etc_envs.scenarios import Scenario, make_scenario
from etc_envs.topology import Topology

RENDER_MODES = ["human", "rgb_array"]
RENDER_FPS = 30
#: Per-step message counts of :class:`~etc_envs.core.StepResult` copied into infos.


def build_scenario(scenario: str | Scenario, topology: Topology | None,
                   horizon: float | None, scenario_kwargs: Mapping[str, Any] | None
                   ) -> Scenario:
    """The scenario an env runs: a name (with parameters) or a :class:`Scenario`, overridden.

    Raises:
        ValueError: unknown scenario name or parameter, or parameters for a built scenario.
    """
    if topology is not None and not isinstance(topology, Topology):
        raise TypeError(f"topology must be a Topology or None, got {type(topology).__name__}")
    horizon = _optional_real(horizon, "horizon")
    if scenario_kwargs is not None and (
            not isinstance(scenario_kwargs, Mapping)
            or not all(isinstance(k, str) for k in scenario_kwargs)):
        raise TypeError("scenario_kwargs must be a mapping of parameter names to values, "
                        f"got {scenario_kwargs!r}")
    if isinstance(scenario, Scenario):
        if scenario_kwargs:
            raise ValueError("scenario_kwargs only apply to a scenario given by name, "
                             f"got {dict(scenario_kwargs)} with Scenario {scenario.name!r}")
        if topology is not None:
            scenario = scenario.with_topology(topology)
        return scenario if horizon is None else scenario.with_horizon(horizon)
    if not isinstance(scenario, str):
        raise ValueError(f"scenario must be a name or a Scenario, got {type(scenario).__name__}")
    try:
        return make_scenario(scenario, topology=topology, horizon=horizon,
                             **dict(scenario_kwargs or {}))
    except (TypeError, ValueError) as exc:
        if not scenario_kwargs or "scenario_kwargs" in str(exc):
            raise
        # the factories' own messages need not name the parameter (e.g. int('x'))
        raise type(exc)(f"scenario_kwargs {dict(scenario_kwargs)!r} of scenario "
                        f"{scenario!r}: {exc}") from None


def _optional_real(value: Any, name: str) -> float | None:
    """``value`` as a float (``None`` stays ``None``); ``TypeError`` naming ``name`` otherwise.

    Integers too large for a float become ``inf`` (rejected by the range checks after).
    """
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)) \
            or isinstance(value, np.complexfloating):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    try:
        return float(value)
    except OverflowError:
        return float("inf") if value > 0 else float("-inf")


def check_seed(seed: Any) -> int | None:
    """``seed`` as an int (``None`` stays ``None``); ``ValueError`` for a bool, float, str...

    Gymnasium accepts ``seed=True`` (a bool is an int); here it is an error, like every other
    silent coercion.
    """
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer or None, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return int(seed)


def binary_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Send mask from 0/1 actions of ``shape``; ``ValueError`` for another shape or value."""
    send = np.asarray(actions)
    if send.shape != shape:
        raise ValueError(f"actions have shape {send.shape}, expected {shape}")
    if not ((send == 0) | (send == 1)).all():  # np.isin costs ~50 µs on 11 entries
        raise ValueError("actions must be 0 (hold) or 1 (broadcast)")
    return send.astype(bool)


def check_render_mode(render_mode: str | None) -> str | None:
    """``render_mode`` unchanged; raises ``ValueError`` unless ``None`` or in RENDER_MODES."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
    return render_mode


def agent_observation_space() -> spaces.Box:
    """One agent's observation: the core's ``OBS_DIM`` local features, clipped to ±OBS_CLIP."""
    return spaces.Box(-OBS_CLIP, OBS_CLIP, (OBS_DIM,), np.float32)


def team_observation_space(n_agents: int) -> spaces.Box:
    """Every agent's observation stacked, ``(n_agents, OBS_DIM)``."""
    return spaces.Box(-OBS_CLIP, OBS_CLIP, (n_agents, OBS_DIM), np.float32)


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
    """What every adapter holds: the scenario, its batched core, λ and a renderer.

    Subclasses call :meth:`_init_core` from their constructor and set ``_last_sent`` (the
    step's send mask, drawn as a flash) after each step.
    """

    scenario: Scenario
    sim: Simulator
    price: float
    render_mode: str | None

    def _init_core(self, num_envs: int, *, scenario: str | Scenario,
                   topology: Topology | None, horizon: float | None, price: float,
                   safety_threshold: float | None, render_mode: str | None,
                   scenario_kwargs: Mapping[str, Any] | None,
                   objective: Objective = "tracking") -> None:
        self.scenario = build_scenario(scenario, topology, horizon, scenario_kwargs)
        self.price = check_price(price)
        self.objective: Objective = check_objective(objective)
        self.render_mode = check_render_mode(render_mode)
        safety_threshold = _optional_real(safety_threshold, "safety_threshold")
        self.sim = self.scenario.make_simulator(int(num_envs), safety_threshold=safety_threshold,
                                                twin=self.objective != "tracking")
        self._last_sent: np.ndarray | None = None
        self._renderer: Renderer | None = None

    def _reset_core(self, seed: int | None) -> None:
        """Reset every team of the core after ``gymnasium``'s ``reset(seed=...)``.

        A seed re-seeds the core from ``self.np_random`` (then the core's own generator is the
        only randomness); without one the core's generator continues.
        """
        check_seed(seed)
        core_seed = None if seed is None else int(self.np_random.integers(2**63))
        self.sim.reset(seed=core_seed)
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

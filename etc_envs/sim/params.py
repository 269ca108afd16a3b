"""The simulation settings of one team: one frozen, validated object (:class:`SimParams`).

A :class:`~etc_envs.scenarios.Scenario` holds one; :class:`~etc_envs.sim.core.Simulator` takes
one. A setting lives here and nowhere else: the scenario's ``with_*`` helpers are
``dataclasses.replace`` on it, and the simulator reads it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from etc_envs.checks import UsageError, known_fields, real
from etc_envs.sim.dynamics import Dynamics, SingleIntegrator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.randomization import check_randomize

__all__ = ["SimParams", "MAX_STEPS"]

#: Largest number of steps (``horizon / dt``) of an episode: 50,000 s at the paper's 5 ms.
MAX_STEPS = 10_000_000


@known_fields
@dataclass(frozen=True, eq=False)
class SimParams:
    """Timing, initial conditions, links, noise, robot model and options of a simulation.

    Attributes:
        dt: control / trigger-check period (s).
        horizon: episode length (s), at least ``dt`` and at most ``MAX_STEPS`` steps.
        init_spread: followers start uniformly in a disc of this radius around ``x_L(0)``.
        offsets: formation offsets ``(n, 2)`` (robot i's physical point is ``x_i + o_i``), or
            ``None`` for none.
        length_scale: unit of the disagreement term of the reward (scenario units).
        links: packet loss, delay and hold (:class:`~etc_envs.sim.links.LinkConfig`).
        position_noise: σ of each follower's own position measurement (units; 0: exact).
        motion_noise: σ_w of the Wiener disturbance on the followers' motion (units/√s).
        feedforward: followers add a leader-velocity estimate to the control law.
        randomize: per-episode ranges ``{"weights" | "loss" | "noise": (low, high)}``
            (:mod:`etc_envs.sim.randomization`), or ``None``.
        dynamics: ``() -> Dynamics``, the robot model (picklable).
        twin: run the ideal-communication twin beside the team (``comm_error``).
        matrix: the core's layout: ``"dense"`` (``(n, n)`` arrays), ``"sparse"`` (CSR and
            per-edge arrays, :mod:`etc_envs.sim.sparse`; ``O(B·(n + edges))`` memory) or
            ``"auto"`` (sparse for large sparse graphs, :func:`~etc_envs.sim.sparse.use_sparse`).
    """

    dt: float
    horizon: float
    init_spread: float = 1.0
    offsets: np.ndarray | None = None
    length_scale: float = 1.0
    links: LinkConfig = field(default_factory=LinkConfig)
    position_noise: float = 0.0
    motion_noise: float = 0.0
    feedforward: bool = False
    randomize: Mapping[str, tuple[float, float]] | None = None
    dynamics: Callable[[], Dynamics] = SingleIntegrator
    twin: bool = False
    matrix: str = "auto"

    def __post_init__(self) -> None:
        dt = real(self.dt, "dt", minimum=0.0, open_min=True)
        horizon = real(self.horizon, "horizon")
        if horizon < dt:
            raise UsageError(f"horizon must be finite and at least dt={dt}, got {horizon}")
        steps = horizon / dt
        if steps > MAX_STEPS + 0.5:   # refused before anything is allocated
            raise UsageError(f"horizon {horizon:g} s is {steps:.4g} steps of dt={dt:g} s; at "
                             f"most {MAX_STEPS:,} steps ({MAX_STEPS * dt:g} s) are allowed")
        fields: dict[str, Any]   # (the checked values, of several types)
        fields = {"dt": dt, "horizon": horizon,
                  "init_spread": real(self.init_spread, "init_spread", minimum=0.0),
                  "length_scale": real(self.length_scale, "length_scale", minimum=0.0,
                                       open_min=True),
                  "position_noise": real(self.position_noise, "position_noise", minimum=0.0),
                  "motion_noise": real(self.motion_noise, "motion_noise", minimum=0.0),
                  "randomize": check_randomize(self.randomize) or None,
                  "feedforward": bool(self.feedforward), "twin": bool(self.twin)}
        if not isinstance(self.links, LinkConfig):
            raise TypeError(f"links must be a LinkConfig, got {type(self.links).__name__}")
        if self.offsets is not None:
            offsets = np.array(self.offsets, dtype=float)
            if offsets.ndim != 2 or offsets.shape[1] != 2 or not np.isfinite(offsets).all():
                raise UsageError(f"offsets must be a finite (n, 2) array, got shape "
                                 f"{offsets.shape}")
            offsets.flags.writeable = False
            fields["offsets"] = offsets
        if self.matrix not in ("auto", "dense", "sparse"):
            raise UsageError(f"matrix must be 'auto', 'dense' or 'sparse', got {self.matrix!r}")
        if not callable(self.dynamics):
            raise TypeError("dynamics must be a factory () -> Dynamics")
        for key, value in fields.items():
            object.__setattr__(self, key, value)

    @property
    def num_steps(self) -> int:
        """Steps per episode, ``round(horizon / dt)``."""
        return int(round(self.horizon / self.dt))

    @property
    def random_after_reset(self) -> bool:
        """Whether an episode draws random numbers after its reset.

        Measurement noise, motion disturbances, packet losses (bursty links' chains included)
        and random delays draw as the
        episode runs (a per-episode ``randomize`` range of loss or noise too); the initial
        state, the reference and randomized weights are drawn at the reset. Without such
        draws an episode's future is a function of its state (a random trigger aside), so a
        causal rollout's sampled futures are its own: ``tests/baselines/test_triggers.py`` checks
        that the two limits then decide alike, and that such a simulator never draws.
        """
        rnd = dict(self.randomize or {})
        return bool(self.position_noise > 0 or self.motion_noise > 0 or self.links.loss > 0
                    or self.links.bursty
                    or (self.links.delay_mode == "random" and self.links.delay > 0)
                    or rnd.get("loss", (0.0, 0.0))[1] > 0
                    or rnd.get("noise", (0.0, 0.0))[1] > 0)

    def replace(self, **changes: Any) -> SimParams:
        """A copy with some settings changed (validated again)."""
        return replace(self, **changes)

"""The ideal-communication twin: the same teams broadcasting at every check over ideal links.

:class:`IdealTwin` runs inside :class:`~etc_envs.sim.core.Simulator` (``params.twin``), in
lockstep with the main run, from the same initial states and with the same reference, robot
model, randomized parameters, position-noise and motion-disturbance draws. It draws no
random numbers of its own, so the main run's draws are what they are without it. Each step
it gives ``‖X − X_ideal‖_F`` (the benchmark's ``comm_error``) and its own ``‖δ_ideal‖_F``;
for the ``always`` trigger on ideal links both equal the main run's (0 and ``‖δ‖``) bit for
bit, because the twin computes its control with the simulator's own routine.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["IdealTwin"]


class IdealTwin:
    """The twin's state ``(n+1, B, 2)`` (row 0 mirrors ``x_L(t)``) and its robot model.

    The twin knows nothing of the simulator class: the simulator passes it what it needs
    (its state buffers, control law and leader signal) at each call.

    Args:
        n: followers per team.
        num_envs: batch size ``B``.
        dynamics: the main run's robot model (copied).
        feedforward: the main run uses leader-velocity feed-forward.
    """

    def __init__(self, n: int, num_envs: int, dynamics: Any, feedforward: bool) -> None:
        b = num_envs
        self.pos = np.zeros((n + 1, b, 2))
        self.meas = self.pos            # measured positions (a copy only with noise)
        self.u = np.zeros((n, b, 2))
        self.dynamics = copy.deepcopy(dynamics)
        self.ff_est = np.zeros((n, b, 2)) if feedforward else None

    @property
    def x(self) -> np.ndarray:
        """The twin's follower states, ``(B, n, 2)`` (a view)."""
        return self.pos[1:].transpose(1, 0, 2)

    def reset(self, rows: np.ndarray, pos: np.ndarray, meas: np.ndarray, dynamics: Any,
              ff_est: np.ndarray | None) -> None:
        """Start the twin of environments ``rows`` from the main run's state.

        Args:
            rows: the environments to reset.
            pos: the main run's agent-major positions ``(n+1, B, 2)``.
            meas: its measured positions (``pos`` itself without noise).
            dynamics: its robot model (whose state is copied).
            ff_est: its feed-forward estimates ``(n, B, 2)``, or ``None``.
        """
        self.pos[:, rows] = pos[:, rows]
        if meas is pos:
            self.meas = self.pos
        else:
            if self.meas is self.pos:
                self.meas = self.pos.copy()
            self.meas[:, rows] = meas[:, rows]
        self.dynamics.copy_state(dynamics, rows)
        if self.ff_est is not None and ff_est is not None:
            self.ff_est[:, rows] = ff_est[:, rows]

    def measure(self, rows: slice | np.ndarray | None, noise: np.ndarray | None) -> None:
        """Measure with the main run's noise draws (``noise=None``: exact positions)."""
        if noise is None:
            self.meas = self.pos
            return
        if self.meas is self.pos:
            self.meas = self.pos.copy()
        rows = slice(None) if rows is None else rows
        self.meas[1:].transpose(1, 0, 2)[rows] = self.x[rows] + noise

    def step(self, x_l: np.ndarray, law: Any, leader_velocity: Callable[[], np.ndarray],
             dt: float, single_integrator: bool) -> None:
        """Broadcast at every check (every value fresh), apply the control, move.

        Args:
            x_l: the leader's position ``x_L(t)``, ``(B, 2)``.
            law: the main run's :class:`~etc_envs.sim.control.ControlLaw`.
            leader_velocity: ``ẋ_L(t)`` on demand (feed-forward only).
            dt: the step.
            single_integrator: the robots are single integrators (``ẋ = u``, in place).
        """
        self.pos[0] = x_l
        if self.meas is not self.pos:
            self.meas[0] = x_l
        law.ideal_into(self.meas, self.u)
        if self.ff_est is not None:
            # every twin robot re-broadcasts its estimate at every check
            self.ff_est = law.ff.estimates(self.ff_est, leader_velocity())
            np.add(self.u, self.ff_est, out=self.u)
        if single_integrator:   # ẋ = u held over dt
            self.pos[1:] += self.u * dt
        else:
            self.dynamics.advance(self.x, self.u.transpose(1, 0, 2), dt)

    def comm_error(self, pos: np.ndarray, work: np.ndarray) -> np.ndarray:
        """``‖X − X_ideal‖_F`` per environment, ``(B,)``, for the main run's ``pos``."""
        d = np.subtract(pos[1:], self.pos[1:], out=work)
        return np.sqrt(np.einsum("ibk,ibk->b", d, d))

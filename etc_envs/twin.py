"""The ideal-communication twin: the same teams broadcasting at every check over ideal links.

:class:`IdealTwin` runs inside :class:`~etc_envs.core.Simulator` (``params.twin``), in
lockstep with the main run, from the same initial states and with the same reference, robot
model, randomized parameters, position-noise and motion-disturbance draws. It draws no
random numbers of its own, so the main run's draws are what they are without it. Each step
it gives ``‖X − X_ideal‖_F`` (the benchmark's ``comm_error``) and its own ``‖δ_ideal‖_F``;
for the ``always`` trigger on ideal links both equal the main run's (0 and ``‖δ‖``) bit for
bit, because the twin computes its control with the simulator's own routine.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from etc_envs.core import Simulator

__all__ = ["IdealTwin"]


class IdealTwin:
    """The twin's state ``(n+1, B, 2)`` (row 0 mirrors ``x_L(t)``) and its robot model.

    Args:
        sim: the simulator it shadows (its dynamics are copied).
    """

    def __init__(self, sim: Simulator) -> None:
        n, b = sim.n, sim.num_envs
        self.pos = np.zeros((n + 1, b, 2))
        self.meas = self.pos            # measured positions (a copy only with noise)
        self.u = np.zeros((n, b, 2))
        self.dynamics = copy.deepcopy(sim.dynamics)
        self.ff_est = np.zeros((n, b, 2)) if sim.feedforward else None

    @property
    def x(self) -> np.ndarray:
        """The twin's follower states, ``(B, n, 2)`` (a view)."""
        return self.pos[1:].transpose(1, 0, 2)

    def reset(self, sim: Simulator, rows: np.ndarray) -> None:
        """Start the twin of environments ``rows`` from the main run's state."""
        self.pos[:, rows] = sim._pos[:, rows]
        if sim._meas is sim._pos:
            self.meas = self.pos
        else:
            if self.meas is self.pos:
                self.meas = self.pos.copy()
            self.meas[:, rows] = sim._meas[:, rows]
        self.dynamics.copy_state(sim.dynamics, rows)
        if self.ff_est is not None:
            self.ff_est[:, rows] = sim.law.ff.est[:, rows]

    def measure(self, rows: slice | np.ndarray | None, noise: np.ndarray | None) -> None:
        """Measure with the main run's noise draws (``noise=None``: exact positions)."""
        if noise is None:
            self.meas = self.pos
            return
        if self.meas is self.pos:
            self.meas = self.pos.copy()
        rows = slice(None) if rows is None else rows
        self.meas[1:].transpose(1, 0, 2)[rows] = self.x[rows] + noise

    def step(self, sim: Simulator) -> None:
        """Broadcast at every check (every value fresh), apply the control, move."""
        x_l = sim._leader_now()
        self.pos[0] = x_l
        if self.meas is not self.pos:
            self.meas[0] = x_l
        sim.law.ideal_into(self.meas, self.u)
        if self.ff_est is not None:
            # every twin robot re-broadcasts its estimate at every check
            self.ff_est = sim.law.ff.estimates(self.ff_est, sim._leader_velocity_now())
            np.add(self.u, self.ff_est, out=self.u)
        if sim.single_integrator:   # ẋ = u held over dt
            self.pos[1:] += self.u * sim.dt
        else:
            self.dynamics.advance(self.x, self.u.transpose(1, 0, 2), sim.dt)

    def comm_error(self, pos: np.ndarray, work: np.ndarray) -> np.ndarray:
        """``‖X − X_ideal‖_F`` per environment, ``(B,)``, for the main run's ``pos``."""
        d = np.subtract(pos[1:], self.pos[1:], out=work)
        return np.sqrt(np.einsum("ibk,ibk->b", d, d))

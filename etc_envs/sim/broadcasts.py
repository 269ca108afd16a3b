"""The agents' last broadcasts (paper sec. III): ``x̂``, when they were sent, what they carried.

A robot's control law uses only last-broadcast values; its sampling error is
``e_i = x̂_i − x_i(t)``. :class:`Broadcasts` holds those values for a batch in the core's
agent-major layout, the time of each agent's last broadcast, and (first-order hold, an
extension) the velocity each broadcast carried. :meth:`Broadcasts.send` applies one step's
send mask: it overwrites ``x̂`` of the senders, records the events in the episode statistics,
hands the feed-forward estimates on (:mod:`etc_envs.sim.feedforward`) and puts the messages on
the links (:mod:`etc_envs.sim.links`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from etc_envs.sim.episode import EpisodeStats
from etc_envs.sim.feedforward import LeaderVelocityEstimates
from etc_envs.sim.links import Links

__all__ = ["Broadcasts"]


class Broadcasts:
    """Last broadcast values, times and velocities of ``B`` teams of ``n`` followers.

    Args:
        n: followers per team.
        num_envs: batch size ``B``.
        links: the batch's links (messages and, over lossy or delayed links, the receivers'
            copies).
        ff: the leader-velocity estimates a broadcast carries, or ``None``.
        first_order: broadcasts carry the sender's velocity (first-order hold).

    Attributes:
        values: ``x̂`` agent-major, ``(n+1, B, 2)``; row 0 is the leader's ``x̂_L``.
        last_event: time of each agent's last broadcast, ``(B, n+1)`` (0 at reset).
        has_event: whether the agent broadcast since reset, ``(B, n+1)``.
        velocity: velocity each agent's last broadcast carried, ``(B, n+1, 2)``.
    """

    def __init__(self, n: int, num_envs: int, links: Links,
                 ff: LeaderVelocityEstimates | None, first_order: bool) -> None:
        self.n, self.links, self.ff, self.first_order = n, links, ff, first_order
        self.values = np.zeros((n + 1, num_envs, 2))
        self.last_event = np.zeros((num_envs, n + 1))
        self.has_event = np.zeros((num_envs, n + 1), dtype=bool)
        self.velocity = np.zeros((num_envs, n + 1, 2))

    def reset(self, rows: np.ndarray, leader: np.ndarray, followers: np.ndarray,
              leader_velocity: np.ndarray) -> None:
        """The reset broadcast at ``t = 0`` of environments ``rows`` (not counted as an event).

        Args:
            rows: the environments, ``(m,)``.
            leader: their ``x_L(0)``, ``(m, 2)``.
            followers: their initial follower states, ``(m, n, 2)``.
            leader_velocity: ``ẋ_L(0)`` of every environment, ``(B, 2)``; the followers
                send zero velocity until the simulator knows their control
                (:meth:`carry_reset_velocity`).
        """
        self.values[1:].transpose(1, 0, 2)[rows] = followers
        self.values[0][rows] = leader
        self.last_event[rows] = 0.0
        self.has_event[rows] = False
        if self.ff is not None:  # the reset broadcast carries ẋ_L(0) to every robot
            self.ff.reset(rows, leader_velocity)
        self.velocity[rows] = 0.0
        self.velocity[rows, 0] = leader_velocity[rows]
        carried = None if self.ff is None else self.ff.carried(leader_velocity)[rows]
        self.links.reset(rows, np.concatenate([leader[:, None], followers], axis=1),
                         self.velocity[rows], carried)

    def carry_velocity(self, send: np.ndarray, u: np.ndarray, leader_velocity: np.ndarray,
                       steps: np.ndarray) -> None:
        """First-order hold: this step's broadcasts carry the velocity applied from now on.

        A receiver extrapolates ``x̂_j + v_j·(t − t_j)``; the sender's best ``v_j`` is the
        velocity it applies from ``t_j`` on: the follower's control computed right after the
        step's broadcasts and deliveries (``u``), the leader's ``ẋ_L(t_j)``. The control at
        ``t_j`` does not depend on it (a fresh message is extrapolated over zero time), so it
        is written into the step's messages after the control is known. (Before, a message
        carried the control of the step that had just ended, stale at once: the predictive
        trigger then fired one step after every broadcast whose control changed, a rate floor
        its Δ did not control.)

        Args:
            send: ``(B, n+1)`` who broadcast this step (forced included; every agent at a
                reset).
            u: the followers' control from now on, ``(B, n, 2)``.
            leader_velocity: ``ẋ_L(t)``, ``(B, 2)``.
            steps: each environment's step index (the stamp of this step's messages).
        """
        vel = np.concatenate([leader_velocity[:, None], u], axis=1)
        np.copyto(self.velocity, vel, where=send[..., None])
        if self.links.copies:
            self.links.revise_velocity(vel, steps)

    def carry_reset_velocity(self, rows: np.ndarray, u: np.ndarray,
                             leader_velocity: np.ndarray) -> None:
        """First-order hold: the reset broadcast of ``rows`` carries the velocity from t = 0.

        The followers' control at reset ``u`` ``(B, n, 2)`` and the leader's ``ẋ_L(0)``
        ``(B, 2)``, as :meth:`carry_velocity` does for a step's broadcasts.
        """
        self.velocity[rows, 0] = leader_velocity[rows]
        self.velocity[rows, 1:] = u[rows]
        self.links.reset_velocity(rows, self.velocity[rows])

    def extrapolation(self, t: np.ndarray) -> np.ndarray:
        """First-order hold: ``v̂·(t − t_last)`` per agent, ``(B, n+1, 2)``."""
        age = t[:, None] - self.last_event
        return self.velocity * age[..., None]

    def send(self, send: np.ndarray, forced: np.ndarray | None, measured: np.ndarray,
             t: np.ndarray, steps: np.ndarray,
             leader_velocity: Callable[[], np.ndarray], rng: Any, stats: EpisodeStats
             ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Broadcast for the agents of ``send``: ``x̂ ← x̃(t)``, ``x̂_L ← x_L(t)``.

        Args:
            send: ``(B, n+1)`` who broadcasts (forced included).
            forced: ``(B, n+1)`` broadcasts the safety cap forced, or ``None`` without one.
            measured: agent-major positions ``(n+1, B, 2)`` (row 0: ``x_L(t)``).
            t: each environment's time.
            steps: each environment's step index (the message stamp).
            leader_velocity: ``ẋ_L(t)`` on demand.
            rng: the simulator's generator (loss and random delays).
            stats: the episode statistics (events and messages are recorded).

        Returns:
            The senders' flat indices into the agent-major ``(n+1, B)`` and the step's
            ``(sent, dropped, delivered)`` message counts.

        With the first-order hold the messages leave with the velocity of the sender's last
        broadcast; :meth:`carry_velocity` then writes the velocity the sender applies from now
        on (its control computed after this step's deliveries) into them.
        """
        # who sends, as flat indices: env-major (b·(n+1) + j) and agent-major (j·B + b);
        # scatter / gather on these beats masked updates (np.copyto(where=...)) by far
        b = send.shape[0]
        flat = np.flatnonzero(send)
        if b == 1:   # one team: both orders are the agent index
            env, agent = np.zeros(flat.size, dtype=flat.dtype), flat
            major = flat
        else:
            env, agent = np.divmod(flat, self.n + 1)
            major = agent * b + env
        # each (x, y) pair moved as one complex128, bit for bit
        xh = self.values.view(np.complex128).reshape(-1)
        xh[major] = measured.view(np.complex128).reshape(-1)[major]
        stats.record_broadcasts(send, forced, flat, t[env], self.last_event, self.has_event)
        if self.ff is not None:   # a broadcast carries the sender's leader-velocity estimate
            self.ff.on_broadcast(major[agent > 0] - b)
        if not self.links.copies:
            counts = self.links.ideal_counts(send)
        else:   # values: [x̂_L, x̂] env-major, a view
            carried = None if self.ff is None else self.ff.carried(leader_velocity())
            counts = self.links.transmit(send, self.values.transpose(1, 0, 2), self.velocity,
                                         steps, t, rng, carried)
        stats.record_messages(*counts)
        return major, counts

"""The control law of the followers (eq. controlLaw), on ideal links or on receivers' copies.

``u_i = −Σ_j w_ij (x̂_i − x̂_j) − α m_i (x̂_i − x̂_L) (+ v̂_i) = −(H x̂)_i + α m_i x̂_L (+ v̂_i)``
with ``H = L + αM``. :class:`ControlLaw` holds ``H``, the edge gains and the in-weights
(per environment once weights are randomized) and computes ``u`` for a batch in the
agent-major layout ``(n, B, 2)``: on ideal links ONE ``(n, n) @ (n, 2B)`` product; over lossy
or delayed links from each receiver's own copies (:class:`~etc_envs.sim.links.Links`). With
feed-forward it adds the leader-velocity estimates (:mod:`etc_envs.sim.feedforward`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numpy as np

from etc_envs.sim.feedforward import LeaderVelocityEstimates
from etc_envs.sim.links import Links
from etc_envs.topology import Topology

__all__ = ["ControlLaw"]


class ControlLaw:
    """``H``, the gains and the feed-forward estimates of a batch of teams.

    Args:
        topology: the graph, leader links and α.
        links: the batch's links (their gains, and the receivers' copies when they keep any).
        num_envs: batch size ``B``.
        per_env: give every environment its own weights (randomized weights).
        feedforward: add leader-velocity estimates (:class:`LeaderVelocityEstimates`).

    Attributes:
        H: ``L + αM``, ``(n, n)`` or ``(B, n, n)``.
        gains: ``[α m_i, w_ij]``, ``(n, n+1)`` or ``(B, n, n+1)``.
        in_weight: ``Σ_j w_ij + α m_i``, ``(n,)`` or ``(B, n)``.
        ff: the feed-forward estimates, or ``None``.
    """

    def __init__(self, topology: Topology, links: Links, num_envs: int, per_env: bool,
                 feedforward: bool) -> None:
        b, n = int(num_envs), topology.n
        self.n, self.links = n, links
        self.H = np.ascontiguousarray(topology.pinned_laplacian)
        self.in_weight = np.diag(self.H).copy()
        self.gains = links.gains
        self._own_gain = self.gains.sum(axis=1)[None, :, None]
        if per_env:
            self.H = np.repeat(self.H[None], b, axis=0)
            self.gains = np.repeat(self.gains[None], b, axis=0)
            self._own_gain = np.repeat(self._own_gain, b, axis=0)
            self.in_weight = np.repeat(self.in_weight[None], b, axis=0)
        self._neg_H = -self.H if self.H.ndim == 2 else None
        #: the pattern randomized weights are drawn on, ``(n, n)`` bool
        self.weight_edges = links.gains[:, 1:] > 0
        self._lead = (topology.alpha * topology.leader_access)[:, None, None]  # (n, 1, 1)
        self._lead_rows = np.flatnonzero(topology.leader_access)
        self._alpha_m = topology.alpha * topology.leader_access
        self._lead_buf = np.empty((b, 2))
        self._work = np.empty((n, b, 2))
        self.ff = (LeaderVelocityEstimates(self.gains, topology.leader_access, b)
                   if feedforward else None)

    def set_weights(self, rows: np.ndarray, weights: np.ndarray) -> None:
        """Give environments ``rows`` the edge weights ``weights`` ``(m, n, n)`` (same graph)."""
        n = self.n
        h = -weights
        diag = weights.sum(axis=2) + self._alpha_m
        h[:, np.arange(n), np.arange(n)] = diag
        self.H[rows] = h
        self.gains[rows, :, 1:] = weights
        self._own_gain[rows, :, 0] = diag
        self.in_weight[rows] = diag
        if self.ff is not None:
            self.ff.refresh(self.gains)

    def ideal_into(self, xh: np.ndarray, out: np.ndarray, flat: np.ndarray | None = None
                   ) -> None:
        """``u = −H x̂ + α m x̂_L`` on ideal links into ``out`` ``(n, B, 2)``.

        ``xh``: an agent-major ``(n+1, B, 2)`` buffer of broadcast values (row 0: x̂_L);
        ``flat``: its rows 1..n as ``(n, 2B)``, when the caller has that view.
        """
        if self._neg_H is not None:   # one (n, n) @ (n, 2B) product
            np.matmul(self._neg_H, xh[1:].reshape(self.n, -1) if flat is None else flat,
                      out=out.reshape(self.n, -1))
        else:   # per-environment H (randomized weights): B products
            out.transpose(1, 0, 2)[...] = -np.matmul(self.H, xh[1:].transpose(1, 0, 2))
        rows = self._lead_rows
        if 2 * len(rows) <= self.n:   # few robots hear the leader: only their rows
            lead = self._lead_buf
            for i in rows:
                np.multiply(self._lead[i], xh[0], out=lead)
                np.add(out[i], lead, out=out[i])
        elif len(rows):
            np.add(out, np.multiply(self._lead, xh[0], out=self._work), out=out)

    def apply(self, out: np.ndarray, xh: np.ndarray, flat: np.ndarray,
              extrapolation: np.ndarray | None, t: np.ndarray,
              leader_velocity: Callable[[], np.ndarray]) -> None:
        """The control law on the last broadcast values, into ``out`` ``(n, B, 2)``.

        Args:
            out: the control, agent-major.
            xh: broadcast values ``(n+1, B, 2)`` (row 0: the leader's).
            flat: ``xh``'s rows 1..n as ``(n, 2B)``.
            extrapolation: the first-order hold's ``v̂·(t − t_last)``, agent-major, or
                ``None`` (zero-order hold).
            t: each environment's time (receivers' copies are read at it).
            leader_velocity: ``ẋ_L(t)`` on demand (feed-forward only).
        """
        if not self.links.copies:
            if extrapolation is not None:  # every receiver extrapolates the same broadcast
                self.ideal_into(xh + extrapolation, out)
            else:
                self.ideal_into(xh, out, flat)
            if self.ff is not None:
                self.ff.est = self.ff.estimates(self.ff.sent, leader_velocity())
                np.add(out, self.ff.est, out=out)
            return
        self._on_copies(out, xh, extrapolation, t)
        if self.ff is not None:   # each receiver averages its own copies of the estimates
            # (links built with estimates: feed-forward gives both or neither)
            copies = cast(np.ndarray, self.links.estimate)
            self.ff.est = self.ff.from_copies(copies, leader_velocity())
            np.add(out, self.ff.est, out=out)

    def _on_copies(self, out: np.ndarray, xh: np.ndarray, extrapolation: np.ndarray | None,
                   t: np.ndarray) -> None:
        """The control law on each receiver's own copies (lossy or delayed links)."""
        # u_i = −(Σ_j w_ij + α m_i) x̂_i + Σ_j w_ij x̂_j^(i) + α m_i x̂_L^(i)
        own = xh[1:].transpose(1, 0, 2)
        if extrapolation is not None:
            own = own + extrapolation[1:].transpose(1, 0, 2)
        subscripts = "bij,bijk->bik" if self.gains.ndim == 3 else "ij,bijk->bik"
        u = np.einsum(subscripts, self.gains, self.links.received(t))
        u -= self._own_gain * own
        out.transpose(1, 0, 2)[...] = u

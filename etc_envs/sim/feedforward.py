"""Leader-velocity feed-forward (an extension beyond the paper): the estimates and their flow.

With ``params.feedforward`` each follower adds an estimate ``v̂_i`` of the leader's velocity
to its control law, ``u_i = −z_i + v̂_i``. A robot that hears the leader uses ``ẋ_L(t)``
(exact); any other robot uses the in-weighted mean ``Σ_j w_ij v̂_j^b / Σ_j w_ij`` of the
estimates its neighbours sent with their last broadcasts (``v̂_j^b``: a broadcast carries the
sender's current estimate). On a DAG rooted at the leader the estimates reach ``ẋ_L``
whenever the leader's velocity is constant and the robots broadcast. The reset broadcast
carries ``ẋ_L(0)``. Over lossy or delayed links each receiver averages its own copies of
the estimates (they travel with the broadcasts, :class:`~etc_envs.sim.links.Links`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["LeaderVelocityEstimates"]


class LeaderVelocityEstimates:
    """The estimates ``v̂`` held by the followers and those their last broadcasts carried.

    Args:
        gains: control-law gains ``(n, n+1)`` (``(B, n, n+1)`` randomized): column 0 is
            ``α m_i``, columns ``1..n`` the weights ``w_ij``.
        leader_access: ``m_i`` per follower, ``(n,)``.
        num_envs: batch size ``B``.

    Attributes:
        est: ``v̂_i`` held since the last control update, ``(n, B, 2)``.
        sent: ``v̂_j^b`` carried by each robot's last broadcast, ``(n, B, 2)``.
        weights: averaging weights ``w_ij / Σ_j w_ij`` (0 on leader-hearing rows).
    """

    def __init__(self, gains: np.ndarray, leader_access: np.ndarray, num_envs: int) -> None:
        n = leader_access.shape[0]
        self.leader_rows = np.flatnonzero(leader_access)
        self._hears = leader_access[:, None] > 0
        self.est = np.zeros((n, num_envs, 2))
        self.sent = np.zeros((n, num_envs, 2))
        self.weights = self._weights(gains)

    def _weights(self, gains: np.ndarray) -> np.ndarray:
        w = gains[..., 1:]
        total = w.sum(axis=-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(self._hears | (total == 0), 0.0, w / total)
        return np.ascontiguousarray(out)

    def refresh(self, gains: np.ndarray) -> None:
        """Recompute the averaging weights after the gains changed (randomization)."""
        self.weights = self._weights(gains)

    def reset(self, rows: np.ndarray, leader_velocity: np.ndarray) -> None:
        """The reset broadcast carries ``ẋ_L(0)`` to every robot of environments ``rows``."""
        self.sent[:, rows] = leader_velocity[rows]

    def estimates(self, sent: np.ndarray, leader_velocity: np.ndarray) -> np.ndarray:
        """``v̂`` from the broadcast estimates ``sent`` ``(n, B, 2)`` (ideal links)."""
        n = sent.shape[0]
        if self.weights.ndim == 2:
            est = np.matmul(self.weights, sent.reshape(n, -1)).reshape(sent.shape)
        else:
            est = np.matmul(self.weights, sent.transpose(1, 0, 2)).transpose(1, 0, 2)
            est = np.ascontiguousarray(est)
        est[self.leader_rows] = leader_velocity
        return est

    def from_copies(self, copies: np.ndarray, leader_velocity: np.ndarray) -> np.ndarray:
        """``v̂`` from each receiver's own copies ``(B, n, n+1, 2)`` (lossy links)."""
        sub = "bij,bijk->bik" if self.weights.ndim == 3 else "ij,bijk->bik"
        est = np.einsum(sub, self.weights, copies[:, :, 1:])
        est = np.ascontiguousarray(est.transpose(1, 0, 2))
        est[self.leader_rows] = leader_velocity
        return est

    def on_broadcast(self, rows: np.ndarray) -> None:
        """Followers at flat indices ``rows`` of ``(n, B)`` broadcast their estimates."""
        self.sent.reshape(-1, 2)[rows] = self.est.reshape(-1, 2)[rows]

    def carried(self, leader_velocity: np.ndarray) -> np.ndarray:
        """Every agent's last broadcast estimate, ``(B, n+1, 2)`` (column 0: ``ẋ_L``)."""
        n, b, _ = self.sent.shape
        out = np.empty((b, n + 1, 2))
        out[:, 0] = leader_velocity
        out[:, 1:] = self.sent.transpose(1, 0, 2)
        return out

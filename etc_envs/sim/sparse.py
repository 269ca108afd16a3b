"""The sparse path of the core: the control law, links and feed-forward on per-edge arrays.

The dense path (:mod:`etc_envs.sim.control`, :mod:`etc_envs.sim.links`) holds ``H`` as an
``(n, n)`` array (``(B, n, n)`` with randomized weights) and, over lossy or delayed links,
every receiver's copies as ``(B, n, n+1, 2)``. That is the fastest layout for small teams and
impossible for a swarm: at ``n = 10,000`` one ``(n, n)`` float array is 800 MB. Here the same
quantities live on the team's *listening edges* (``E = nnz(W) + #leader links``), so memory is
``O(B·(n + E))``:

* ``H`` is a ``scipy.sparse`` CSR matrix applied to the agent-major ``(n, 2B)`` block;
* randomized weights are per-edge arrays ``(E, B)``, never ``(B, n, n)``;
* receivers' copies, the messages in flight and their stamps are per-edge ``(E, B, ...)``.

:class:`~etc_envs.sim.core.Simulator` picks this path from the graph's density
(``SimParams.matrix = "auto"``, :func:`use_sparse`) or as forced (``"sparse"`` / ``"dense"``).
Both paths give the same trajectories to rounding (``tests/sim/test_sparse.py`` checks 1e-12) on
every setting that draws no random numbers per edge. Two settings do: randomized weights and
packet loss (and random delays) draw one number per *edge* here and one per *matrix entry*
(``(n, n)`` or ``(n, n+1)``) on the dense path, so with those on the two paths see different
random streams (each correct; only the draws differ).

The three classes subclass their dense counterparts for the methods they share, and build
their own state (their ``__init__`` never calls the dense one, which allocates ``(n, n)``).

Edges are kept in CSR order of ``G = [α m | W]`` ``(n, n+1)``: by receiver, then by sender
(column 0: the leader), so the follower edges, in order, are ``W``'s CSR order.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from etc_envs.sim.channel import Channel
from etc_envs.sim.control import ControlLaw
from etc_envs.sim.feedforward import LeaderVelocityEstimates
from etc_envs.sim.links import LinkConfig, Links
from etc_envs.topology import Topology

__all__ = ["EdgeGraph", "SparseControlLaw", "EdgeLinks", "SparseLeaderVelocityEstimates",
           "use_sparse", "SPARSE_MIN_N", "SPARSE_MAX_DENSITY"]

#: ``matrix="auto"`` takes the sparse path from this many followers on ...
SPARSE_MIN_N = 256
#: ... when at most this fraction of the ``n²`` follower pairs are edges.
SPARSE_MAX_DENSITY = 0.05


def use_sparse(topology: Topology, matrix: str) -> bool:
    """Whether a simulator of ``topology`` takes the sparse path (``matrix``: auto/dense/sparse).

    ``"auto"`` picks it for ``n ≥ SPARSE_MIN_N`` followers with a density ``nnz / n²`` of at
    most ``SPARSE_MAX_DENSITY`` (where the CSR product beats the dense one; see
    ``studies/README.md``).
    """
    if matrix != "auto":
        return matrix == "sparse"
    n = topology.n
    return n >= SPARSE_MIN_N and topology.nnz <= SPARSE_MAX_DENSITY * n * n


class EdgeGraph:
    """The listening edges of a team, in CSR order of ``G = [α m | W]`` ``(n, n+1)``.

    Args:
        topology: the graph, leader links and α.

    Attributes:
        n: followers.
        num_edges: ``E``, listening edges (follower edges and leader links).
        senders: each edge's sender ``(E,)`` (0: the leader, ``j``: follower ``j``).
        receivers: each edge's receiver, a follower row ``0..n-1`` ``(E,)``.
        gains: the control-law gain of each edge, ``α m_i`` or ``w_ij`` ``(E,)``.
        follower: edges whose sender is a follower ``(E,)`` bool (``W``'s CSR order).
        listeners: listening edges per sender ``(n+1,)`` (messages one broadcast costs).
        weights: ``W`` as CSR ``(n, n)``; ``H``: ``L + αM`` as CSR.
    """

    def __init__(self, topology: Topology) -> None:
        n = self.n = topology.n
        w = self.weights = topology.weights_csr   # canonical: sorted, no diagonal, no zeros
        lead = topology.alpha * np.asarray(topology.leader_access, dtype=float)
        g = sp.hstack([sp.csr_array(lead[:, None]), w], format="csr")
        g.eliminate_zeros()
        g.sort_indices()
        self.indptr = g.indptr.astype(np.int64)
        self.senders = g.indices.astype(np.int64)
        self.gains = np.array(g.data, dtype=float)
        self.num_edges = e = len(self.senders)
        self.receivers = np.repeat(np.arange(n), np.diff(self.indptr))
        self.follower = self.senders > 0
        self.listeners = np.bincount(self.senders, minlength=n + 1).astype(np.int64)
        # scatter-add of per-edge values onto their receivers: (n, E) with ones
        self.scatter_matrix = sp.csr_array((np.ones(e), np.arange(e), self.indptr),
                                           shape=(n, e))
        self.H = topology.pinned_laplacian_csr

    def scatter(self, per_edge: np.ndarray) -> np.ndarray:
        """``Σ`` of per-edge values ``(E, B, 2)`` over each receiver's edges, ``(n, B, 2)``."""
        e = per_edge.shape[0]
        out = self.scatter_matrix @ per_edge.reshape(e, -1)
        return np.asarray(out).reshape((self.n,) + per_edge.shape[1:])

    def edge_values(self, dense: np.ndarray) -> np.ndarray:
        """The follower-edge entries of ``(m, n, n)`` weight matrices, ``(m, nnz)``."""
        rows = self.receivers[self.follower]
        cols = self.senders[self.follower] - 1
        return dense[:, rows, cols]


class SparseLeaderVelocityEstimates(LeaderVelocityEstimates):
    """Leader-velocity estimates (:mod:`etc_envs.sim.feedforward`) on per-edge weights.

    The same attributes and methods (``reset``, ``on_broadcast`` and ``carried`` are
    :class:`~etc_envs.sim.feedforward.LeaderVelocityEstimates`'s); ``weights`` is the CSR of
    ``w_ij / Σ_j w_ij`` (0 on leader-hearing rows), or per-edge ``(nnz, B)`` weights once
    randomized.
    """

    def __init__(self, graph: EdgeGraph, gains: np.ndarray, leader_access: np.ndarray,
                 num_envs: int) -> None:
        n = graph.n
        self.graph = graph
        self.leader_rows = np.flatnonzero(leader_access)
        self._hears = np.asarray(leader_access) > 0
        self.est = np.zeros((n, num_envs, 2))
        self.sent = np.zeros((n, num_envs, 2))
        f = graph.follower
        self._rows, self._cols = graph.receivers[f], graph.senders[f] - 1
        self._scatter = sp.csr_array(graph.scatter_matrix[:, np.flatnonzero(f)])
        self.refresh(gains)

    def refresh(self, gains: np.ndarray) -> None:
        """Recompute the averaging weights from the edge gains ``(E,)`` or ``(E, B)``."""
        w = gains[self.graph.follower]
        total = (self._scatter @ w)[self._rows]
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = w / total
        zero = self._hears[self._rows].reshape((-1,) + (1,) * (w.ndim - 1)) | (total == 0)
        norm[np.broadcast_to(zero, norm.shape)] = 0.0
        self._norm = norm
        n = self.graph.n
        self.weights = (sp.csr_array((norm, (self._rows, self._cols)), shape=(n, n))
                        if norm.ndim == 1 else norm)

    def _average(self, values: np.ndarray) -> np.ndarray:
        """``Σ_j w̄_ij value_j`` of per-follower-edge ``values`` ``(nnz, B, 2)``, ``(n, B, 2)``."""
        norm = self._norm if self._norm.ndim == 2 else self._norm[:, None]
        weighted = values * norm[..., None]
        e = weighted.shape[0]
        return np.asarray(self._scatter @ weighted.reshape(e, -1)).reshape(
            (self.graph.n,) + weighted.shape[1:])

    def estimates(self, sent: np.ndarray, leader_velocity: np.ndarray) -> np.ndarray:
        """``v̂`` from the broadcast estimates ``sent`` ``(n, B, 2)`` (ideal links)."""
        if self._norm.ndim == 1:   # one CSR product on the (n, 2B) block
            n, b, _ = sent.shape
            est = np.asarray(self.weights @ sent.reshape(n, -1)).reshape(n, b, 2)
        else:
            est = self._average(sent[self._cols])
        est[self.leader_rows] = leader_velocity
        return est

    def from_copies(self, copies: np.ndarray, leader_velocity: np.ndarray) -> np.ndarray:
        """``v̂`` from each receiver's own copies, per edge ``(E, B, 2)`` (lossy links)."""
        est = self._average(copies[self.graph.follower])
        est[self.leader_rows] = leader_velocity
        return est


class EdgeLinks(Links):
    """:class:`~etc_envs.sim.links.Links` on per-edge arrays (the sparse path).

    The same behaviour, counts and methods (``set_loss`` and ``ideal_counts`` are
    :class:`~etc_envs.sim.links.Links`'s); the receivers' copies are per listening edge:

    Attributes:
        value: receiver copies ``x̂_j^(i)`` per edge, ``(E, B, 2)``.
        velocity: their sent velocities (first-order hold), same shape.
        sent_time: their broadcast times ``(E, B)``; ``stamp``: their step indices
            (``-1``: the reset broadcast).
        estimate: the senders' leader-velocity estimates of those copies (feed-forward).
    """

    def __init__(self, config: LinkConfig, graph: EdgeGraph, num_envs: int,
                 lossy: bool = False, estimates: bool = False) -> None:
        self.config, self.graph = config, graph
        self.active = not config.ideal or lossy
        self.channel = Channel(config.capacity, config.contention, graph.n + 1, num_envs)
        self.copies = (config.loss > 0 or config.delay > 0 or lossy or self.channel.binds
                       or config.bursty)
        self.listeners = graph.listeners
        b = int(num_envs)
        e = graph.num_edges if self.copies else 0   # ideal links keep no copies
        slots = config.delay + 1
        self.loss = np.full(b, config.loss)
        self.value = np.zeros((e, b, 2))
        self.velocity = np.zeros((e, b, 2))
        self.sent_time = np.zeros((e, b))
        self.stamp = np.full((e, b), -1, dtype=np.int64)
        self.ignored = np.zeros(b, dtype=np.int64)
        self.bad = np.zeros((e, b) if config.bursty else (0, b), dtype=bool)   # per edge
        # messages in flight, slot = arrival step mod (delay + 1), the newest per slot and edge
        self._value = np.zeros((e, b, slots, 2))
        self._velocity = np.zeros((e, b, slots, 2))
        self._time = np.zeros((e, b, slots))
        self._stamp = np.full((e, b, slots), -1, dtype=np.int64)
        self._count = np.zeros((e, b, slots), dtype=np.int64)
        self.estimate = np.zeros((e, b, 2)) if estimates else None
        self._estimate = np.zeros((e, b, slots, 2)) if estimates else None

    def _per_edge(self, agents: np.ndarray) -> np.ndarray:
        """``(m, n+1, 2)`` per-agent values as ``(E, m, 2)`` per-edge (their senders')."""
        return agents[:, self.graph.senders].transpose(1, 0, 2)

    def reset(self, indices: np.ndarray, values: np.ndarray, velocities: np.ndarray,
              estimates: np.ndarray | None = None) -> None:
        """The reset broadcast at ``t = 0`` (see ``Links.reset``)."""
        self.channel.reset(indices)
        if not self.copies:
            return
        if self.estimate is not None and estimates is not None:
            self.estimate[:, indices] = self._per_edge(estimates)
        self.value[:, indices] = self._per_edge(values)
        self.velocity[:, indices] = self._per_edge(velocities)
        self.sent_time[:, indices] = 0.0
        self.stamp[:, indices] = -1
        self.ignored[indices] = 0
        self.bad[:, indices] = False
        self._stamp[:, indices] = -1
        self._count[:, indices] = 0

    def reset_velocity(self, rows: np.ndarray, velocities: np.ndarray) -> None:
        """First-order hold: every copy of ``rows`` takes its sender's ``velocities[m, j]``."""
        if self.copies and self.config.hold == "first_order":
            self.velocity[:, rows] = self._per_edge(velocities)

    def revise_velocity(self, velocities: np.ndarray, steps: np.ndarray) -> None:
        """First-order hold: set the velocity of the messages stamped ``steps`` (sent now)."""
        if self.config.hold != "first_order":
            return
        vel = self._per_edge(velocities)                       # (E, B, 2)
        now = self.stamp == steps[None, :]
        np.copyto(self.velocity, vel, where=now[..., None])
        queued = self._stamp == steps[None, :, None]
        np.copyto(self._velocity, vel[:, :, None], where=queued[..., None])

    def transmit(self, send: np.ndarray, values: np.ndarray, velocities: np.ndarray,
                 steps: np.ndarray, t: np.ndarray, rng: Any,
                 estimates: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Send this step's broadcasts and deliver the messages due now (``Links.transmit``).

        The shared channel (a capacity) acts first, per team, as on the dense path; loss,
        the bursty links' chains and random delays draw one number per (environment, edge).
        """
        cfg, senders = self.config, self.graph.senders
        b = send.shape[0]
        out = self.outgoing(send)           # (E, B): one message per listening edge
        sent = out.sum(axis=0)
        dropped = np.zeros(b, dtype=np.int64)
        if self.channel.binds:   # broadcasts lost to the shared channel, on every edge
            jammed = self.outgoing(send & ~self.channel.admit(send, steps))
            out &= ~jammed
            dropped += jammed.sum(axis=0)
        if cfg.bursty or self.loss.any():
            loss = self.per_edge(self.loss)
            if cfg.bursty:   # the chains move first, on (E, B) draws: the dense path's order
                loss = self._fade(self.uniform(rng), loss)
            lost = out & (self.uniform(rng) < loss)
            out &= ~lost
            dropped += lost.sum(axis=0)
        slots = cfg.delay + 1
        ee, bb = np.nonzero(out)
        delay: np.ndarray | int = cfg.delay
        if cfg.delay_mode == "random" and cfg.delay > 0:
            delay = rng.integers(0, cfg.delay + 1, size=(b, len(senders))).T[ee, bb]
        slot = (steps[bb] + delay) % slots
        self._enqueue((ee, bb, slot), bb, senders[ee], values, velocities, t, steps,
                      estimates)
        delivered = self._deliver((slice(None), np.arange(b), steps % slots), axis=0)
        return sent, dropped, delivered

    def delivery(self, last_step: np.ndarray) -> np.ndarray:
        """Per sender, the share of its listening edges its last broadcast was not lost on.

        ``Links.delivery`` on per-edge arrays: ``(B, n+1)``, read-only.
        """
        out = np.ones(last_step.shape)
        if not self.copies:
            return out
        reach = np.zeros(last_step.shape[::-1])                              # (n+1, B)
        np.add.at(reach, self.graph.senders, self.acknowledged(last_step))
        listeners = self.listeners[None, :]
        np.divide(reach.T, listeners, out=out, where=listeners > 0)
        return out

    def outgoing(self, send: np.ndarray) -> np.ndarray:
        """The listening edges whose sender broadcasts in ``send`` ``(B, n+1)``, ``(E, B)``."""
        return send[:, self.graph.senders].T

    def per_edge(self, values: np.ndarray) -> np.ndarray:
        """Per-environment ``values`` ``(B,)`` shaped to broadcast against ``(E, B)``."""
        return values[None, :]

    def uniform(self, rng: Any) -> np.ndarray:
        """One uniform draw per (edge, environment), ``(E, B)``, drawn environment-major."""
        return rng.random(self.stamp.shape[::-1]).T

    def acknowledged(self, last_step: np.ndarray) -> np.ndarray:
        """Per edge, whether its sender's last broadcast was not lost on it, ``(E, B)``."""
        sent = last_step[:, self.graph.senders].T                            # (E, B)
        got = self.stamp == sent
        if self.config.delay > 0:
            got |= ((self._stamp == sent[..., None]) & (self._count > 0)).any(axis=2)
        return got

    def listener_error(self, measured: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Per sender, its worst-informed listener's error, ``(B, n+1)`` (see the dense links)."""
        off = np.linalg.norm(self.received(t) - measured[:, self.graph.senders].transpose(1, 0, 2),
                             axis=-1)                                            # (E, B)
        out = np.zeros((measured.shape[1], measured.shape[0]))
        np.maximum.at(out, self.graph.senders, off)
        return out.T

    def received(self, t: np.ndarray) -> np.ndarray:
        """What each receiver uses for each sender now, per edge ``(E, B, 2)``."""
        if self.config.hold == "zero":
            return self.value
        age = t[None, :] - self.sent_time
        return self.value + self.velocity * age[..., None]


class SparseControlLaw(ControlLaw):
    """:class:`~etc_envs.sim.control.ControlLaw` with ``H`` as CSR and per-edge gains.

    The same :meth:`~ControlLaw.apply`; ``H`` is the shared CSR ``L + αM``; with randomized
    weights each environment's gains are per edge, ``edge_gains`` ``(E, B)`` (``H`` is then
    ``None``).

    Args:
        topology: the graph, leader links and α.
        links: the batch's :class:`EdgeLinks`.
        num_envs: batch size ``B``.
        per_env: give every environment its own weights (randomized weights).
        feedforward: add leader-velocity estimates.
        graph: the team's :class:`EdgeGraph` (the links' own).
    """

    def __init__(self, topology: Topology, links: EdgeLinks, num_envs: int, per_env: bool,
                 feedforward: bool, graph: EdgeGraph) -> None:
        b, n = int(num_envs), topology.n
        self.n, self.links, self.graph = n, links, graph
        self.H: Any   # the shared CSR H (scipy: Any to mypy), or None with per-edge gains
        in_weight = graph.H.diagonal()
        self.edge_gains: np.ndarray | None = None
        if per_env:
            self.H = None
            self.edge_gains = np.repeat(graph.gains[:, None], b, axis=1)   # (E, B)
            self.in_weight = np.repeat(in_weight[None], b, axis=0)          # (B, n)
            self._own_gain = np.ascontiguousarray(self.in_weight.T)[..., None]   # (n, B, 1)
        else:
            self.H = graph.H
            self.in_weight = in_weight
            self._own_gain = in_weight[:, None, None]
        self._neg_H = None if self.H is None else sp.csr_array(-graph.H)
        self.gains = graph.gains if self.edge_gains is None else self.edge_gains
        self._lead = (topology.alpha * np.asarray(topology.leader_access))[:, None, None]
        self._lead_rows = np.flatnonzero(topology.leader_access)
        #: the follower-edge pattern randomized weights are drawn on (one per edge)
        self.weight_edges = np.ones(int(graph.follower.sum()), dtype=bool)
        self.ff = (SparseLeaderVelocityEstimates(graph, self.gains, topology.leader_access, b)
                   if feedforward else None)

    def set_weights(self, rows: np.ndarray, weights: np.ndarray) -> None:
        """Give environments ``rows`` the follower-edge weights ``(m, nnz)`` (or ``(m, n, n)``)."""
        weights = np.asarray(weights, dtype=float)
        if weights.ndim == 3:
            weights = self.graph.edge_values(weights)
        assert self.edge_gains is not None, "set_weights needs per-environment weights"
        g = self.edge_gains
        g[np.flatnonzero(self.graph.follower)[:, None], rows] = weights.T
        own = self.graph.scatter_matrix @ g[:, rows]            # (n, m)
        self._own_gain[:, rows, 0] = own
        self.in_weight[rows] = own.T
        if self.ff is not None:
            self.ff.refresh(g)

    def _from_edges(self, per_edge: np.ndarray, own: np.ndarray, out: np.ndarray) -> None:
        """``u = Σ_e g_e value_e − own_gain · own`` into ``out`` ``(n, B, 2)``."""
        g = self.gains if self.gains.ndim == 2 else self.gains[:, None]
        u = self.graph.scatter(per_edge * g[..., None])
        u -= self._own_gain * own
        out[...] = u

    def ideal_into(self, xh: np.ndarray, out: np.ndarray, flat: np.ndarray | None = None
                   ) -> None:
        """``u = −H x̂ + α m x̂_L`` on ideal links into ``out`` ``(n, B, 2)``."""
        if self._neg_H is None:   # per-environment gains: on the edges
            self._from_edges(xh[self.graph.senders], xh[1:], out)
            return
        block = xh[1:].reshape(self.n, -1) if flat is None else flat
        out.reshape(self.n, -1)[...] = self._neg_H @ block
        rows = self._lead_rows
        if len(rows):
            out[rows] += self._lead[rows] * xh[0]

    def _on_copies(self, out: np.ndarray, xh: np.ndarray, extrapolation: np.ndarray | None,
                   t: np.ndarray) -> None:
        """The control law on each receiver's own copies, per edge."""
        own = xh[1:]
        if extrapolation is not None:
            own = own + extrapolation[1:]
        self._from_edges(self.links.received(t), own, out)

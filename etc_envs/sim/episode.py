"""Per-environment statistics of the running episodes (:class:`EpisodeStats`).

The simulator records what happened since each environment's reset here: broadcasts,
forced broadcasts, the shortest inter-event times, the integral of ``‖δ‖``, the largest
follower speed and hold ratio, radio messages and the divergence flag (of the main run or,
with the ideal-communication twin, of the twin). Every array has the batch as
its first axis; :meth:`EpisodeStats.reset` clears the rows of environments that restart.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["EpisodeStats"]


@dataclass
class EpisodeStats:
    """What the episodes did since their reset (``B`` rows each).

    Attributes:
        events: broadcasts per agent, ``(B, n+1)`` (forced ones included).
        forced_events: broadcasts the safety cap forced, ``(B, n+1)``.
        min_inter_event: shortest time between two broadcasts of an agent, ``(B, n+1)``
            (``inf`` until it broadcast twice; the reset broadcast does not count).
        disagreement_integral: ``∫‖δ‖_F dt`` (right-endpoint sums), ``(B,)``.
            Not what ``evaluate`` reports: its ``mean_disagreement`` is the trapezoid rule of
            :mod:`etc_envs.experiments.metrics` (``time_average``).
        initial_disagreement: ``‖δ(0)‖_F``, ``(B,)``.
        max_follower_speed: largest commanded follower speed, ``(B,)``.
        max_hold_ratio: largest ``‖e_i‖/g(t)`` of an agent that held, ``(B,)``.
        messages_sent: radio messages (broadcast × listening edge), ``(B,)``.
        messages_dropped: messages lost on the links, ``(B,)``.
        messages_delivered: messages delivered (late ones included), ``(B,)``.
        diverged: flagged as diverged (sticky until reset), ``(B,)`` bool.
    """

    events: np.ndarray
    forced_events: np.ndarray
    min_inter_event: np.ndarray
    disagreement_integral: np.ndarray
    initial_disagreement: np.ndarray
    max_follower_speed: np.ndarray
    max_hold_ratio: np.ndarray
    messages_sent: np.ndarray
    messages_dropped: np.ndarray
    messages_delivered: np.ndarray
    diverged: np.ndarray

    @classmethod
    def zeros(cls, num_envs: int, agents: int) -> EpisodeStats:
        """Statistics of ``num_envs`` fresh episodes of ``agents`` agents (leader included)."""
        b = int(num_envs)
        ints = {"events", "forced_events", "messages_sent", "messages_dropped",
                "messages_delivered"}
        out = {}
        for f in fields(cls):
            shape = (b, agents) if f.name in ("events", "forced_events", "min_inter_event") \
                else (b,)
            dtype = np.int64 if f.name in ints else bool if f.name == "diverged" else float
            out[f.name] = np.zeros(shape, dtype=dtype)
        stats = cls(**out)
        stats.min_inter_event[...] = np.inf
        return stats

    def reset(self, rows: np.ndarray) -> None:
        """Clear the rows of the environments ``rows`` (their episodes restart)."""
        for f in fields(self):
            getattr(self, f.name)[rows] = 0
        self.min_inter_event[rows] = np.inf

    def record_broadcasts(self, send: np.ndarray, forced: np.ndarray | None,
                          flat: np.ndarray, t_sent: np.ndarray, last_event: np.ndarray,
                          has_event: np.ndarray) -> None:
        """Count a step's broadcasts; update the shortest inter-event times.

        Args:
            send: ``(B, n+1)`` who broadcast (forced included).
            forced: ``(B, n+1)`` who was forced, or ``None`` without a safety cap.
            flat: the senders' flat indices into ``(B, n+1)``.
            t_sent: their environments' times.
            last_event: ``(B, n+1)`` time of each agent's last broadcast (updated here).
            has_event: ``(B, n+1)`` whether it broadcast since reset (updated here).
        """
        last = last_event.reshape(-1)
        has = has_event.reshape(-1)
        again = has[flat]
        k = flat[again]
        gaps = self.min_inter_event.reshape(-1)
        gaps[k] = np.minimum(gaps[k], t_sent[again] - last[k])
        has[flat] = True
        last[flat] = t_sent
        self.events += send
        if forced is not None:
            self.forced_events += forced

    def record_hold(self, err: np.ndarray, senders: np.ndarray, g: np.ndarray,
                    work: np.ndarray) -> None:
        """Update ``max_hold_ratio`` with the largest ``‖e_i‖/g(t)`` of the agents that held.

        Args:
            err: ``‖e_i‖`` per agent, ``(B, n+1)``.
            senders: the senders' flat indices into the agent-major ``(n+1, B)``.
            g: the threshold ``g(t)``, ``(B,)``.
            work: an ``(n+1, B)`` float workspace.
        """
        # max_i ‖e_i‖/g = (max_i ‖e_i‖)/g exactly: rounding is monotonic
        work[...] = err.T
        work.reshape(-1)[senders] = 0.0
        ratio = np.maximum.reduce(work, axis=0)   # work.max(axis=0) without its wrapper
        ratio /= g
        np.maximum(self.max_hold_ratio, ratio, out=self.max_hold_ratio)

    def record_speed(self, u: np.ndarray, work: np.ndarray, sq: np.ndarray) -> None:
        """Update ``max_follower_speed`` with ``max_i ‖u_i‖`` of an agent-major ``u`` ``(n, B, 2)``.

        ``work`` (like ``u``) and ``sq`` ``(n, B)`` are workspaces.
        """
        np.multiply(u, u, out=work)
        np.add(work[..., 0], work[..., 1], out=sq)
        speed = np.maximum.reduce(sq, axis=0)
        np.sqrt(speed, out=speed)   # max_i ‖u_i‖ = sqrt(max_i ‖u_i‖²) exactly
        np.maximum(self.max_follower_speed, speed, out=self.max_follower_speed)

    def record_messages(self, sent: np.ndarray, dropped: np.ndarray,
                        delivered: np.ndarray) -> None:
        """Add a step's radio message counts (each ``(B,)``)."""
        self.messages_sent += sent
        self.messages_dropped += dropped
        self.messages_delivered += delivered

    def flag_divergence(self, disagreement: np.ndarray, limit: float) -> bool:
        """Flag environments whose ``disagreement`` is not finite or above ``limit``.

        Returns:
            Whether any environment was flagged now.
        """
        ok = disagreement <= limit   # NaN compares False: flagged too
        if np.count_nonzero(ok) == ok.size:   # (cheaper than ok.all() on small batches)
            return False
        self.diverged |= ~ok
        return True

"""A shared radio channel: at most ``capacity`` broadcasts per step get through (an extension).

The paper's robots broadcast over links of unlimited capacity: any number of agents may
broadcast in one step and every message arrives. A real team shares one radio channel. With
``LinkConfig(capacity=C)`` each team (each environment of the batch) carries at most ``C``
broadcasts per step, counted over all ``n + 1`` agents (the leader included). When more
agents broadcast in a step, the :class:`Contention` rule decides:

* ``"collide"`` (slotted ALOHA): the broadcasts interfere and *every* broadcast of that step
  is lost on every listening edge; nobody gets through.
* ``"queue"`` (an ideal medium-access scheduler): ``C`` of them get through and the rest are
  lost (not held to the next step: a sender that still needs to be heard broadcasts again).
  The ``C`` are chosen deterministically, oldest waiting first: the senders whose last
  broadcast that got through is oldest (a reset counts as step ``-1``) win; ties go round
  robin, to the agent ``j`` with the least ``(j − k) mod (n + 1)`` at step ``k``, so no agent is
  favoured by its index.

Either way a lost broadcast is a lost message, as with packet loss: the event counts at the
sender, which takes ``x̂_i ← x_i`` as always (it does not know better unless it reads
:attr:`Channel.collided`), its messages count as sent and dropped, and the receivers keep the
copy they held. The channel draws no random numbers, so a scenario's episodes stay a function
of their seeds and states (``SimParams.random_after_reset`` does not change).

**Sender feedback.** :attr:`Channel.collided` ``(B, n+1)`` says per agent whether its last
broadcast was lost to the channel (a collision, or a lost turn of the queue); it is False
after a reset and keeps its value while the agent holds. A trigger may read it
(``Simulator.collided``) to retransmit or back off. It is simulator state: snapshots,
restores and copies carry it.

A capacity of ``n + 1`` or more never binds: such links behave exactly as without one
(:attr:`Channel.binds` is False; no per-receiver copies are kept for it).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from etc_envs.checks import Choice, UsageError, is_whole, short

__all__ = ["Channel", "Contention", "ContentionMode", "binds", "check_capacity"]


class Contention(Choice):
    """What a shared channel does with more broadcasts than its capacity in one step.

    ``COLLIDE`` (``"collide"``, slotted ALOHA): every broadcast of that step is lost.
    ``QUEUE`` (``"queue"``): ``capacity`` of them get through, oldest waiting first; the
    rest are lost. A str enum; settings store :attr:`value`.
    """

    COLLIDE = "collide"
    QUEUE = "queue"

    @classmethod
    def parse(cls, value: Any, what: str = "contention") -> Contention:
        """The contention rule ``value`` names (a Contention, ``"collide"`` or ``"queue"``).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


#: The contention rule's values.
ContentionMode = Literal["collide", "queue"]


def check_capacity(value: Any) -> int | None:
    """``value`` as a channel capacity: ``None`` (unlimited) or an integer ``≥ 1``.

    An integral float (``2.0``) is accepted, as for ``delay``.

    Raises:
        UsageError: a bool, a non-integral number, another type, or a value below 1.
    """
    if value is None:
        return None
    if not is_whole(value):
        raise UsageError(f"capacity must be None or an integer number of broadcasts per "
                         f"step, got {short(value)}")
    if int(value) < 1:
        raise UsageError(f"capacity must be >= 1 broadcast per step (None: unlimited), "
                         f"got {short(value)}")
    return int(value)


def binds(capacity: int | None, agents: int) -> bool:
    """Whether a capacity can ever bind on a team of ``agents`` (``capacity < agents``)."""
    return capacity is not None and capacity < agents


class Channel:
    """The shared channel of ``B`` teams of ``agents`` agents: who gets through each step.

    Args:
        capacity: broadcasts per step and team, or ``None`` (unlimited).
        contention: ``"collide"`` or ``"queue"``.
        agents: agents per team, ``n + 1`` (the leader included).
        num_envs: batch size ``B``.

    Attributes:
        binds: whether the capacity can ever bind (``capacity < agents``).
        collided: whether each agent's last broadcast was lost to the channel, ``(B, n+1)``.
        through: step index of each agent's last broadcast that got through, ``(B, n+1)``
            (``-1``: none since reset); the queue's priority.
        collisions: broadcasts lost to the channel since reset, ``(B,)``.
    """

    def __init__(self, capacity: int | None, contention: str, agents: int,
                 num_envs: int) -> None:
        self.capacity = capacity
        self.contention = Contention.parse(contention).value
        self.agents = int(agents)
        self.binds = binds(capacity, self.agents)
        b = int(num_envs)
        self.collided = np.zeros((b, self.agents), dtype=bool)
        self.through = np.full((b, self.agents), -1, dtype=np.int64)
        self.collisions = np.zeros(b, dtype=np.int64)

    def reset(self, rows: np.ndarray) -> None:
        """Environments ``rows`` start afresh: nothing collided, nobody got through yet."""
        self.collided[rows] = False
        self.through[rows] = -1
        self.collisions[rows] = 0

    def admit(self, send: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The broadcasts of ``send`` ``(B, n+1)`` that get through this step (a new array).

        Updates :attr:`collided` of the senders, :attr:`through` of those that got through
        and :attr:`collisions`. ``steps``: each environment's step index ``(B,)``.
        """
        if not self.binds:
            return send
        cap = self.capacity
        assert cap is not None
        over = send.sum(axis=1) > cap                         # (B,) teams over capacity
        if not over.any():
            passed = send
        elif self.contention == Contention.COLLIDE:
            passed = send & ~over[:, None]
        else:
            passed = send.copy()
            rows = np.flatnonzero(over)
            m = self.agents
            # oldest waiting first: the last step that got through, then round robin
            turn = (np.arange(m)[None, :] - steps[rows, None]) % m
            key = (self.through[rows] + 1) * m + turn
            key = np.where(send[rows], key, np.iinfo(np.int64).max)
            order = np.argsort(key, axis=1, kind="stable")
            rank = np.empty_like(order)
            np.put_along_axis(rank, order, np.arange(m)[None, :].repeat(len(rows), 0), 1)
            passed[rows] = send[rows] & (rank < cap)
        lost = send & ~passed
        self.collided[send] = lost[send]
        np.copyto(self.through, steps[:, None], where=passed)
        self.collisions += lost.sum(axis=1)
        return passed

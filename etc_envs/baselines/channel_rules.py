"""Trigger rules for imperfect channels: retransmit after a collision or a loss, or take turns.

On a channel of capacity ``C`` (``LinkConfig.capacity``) a broadcast can be lost to a
collision (``contention="collide"``) or to a lost turn of the queue (``"queue"``). The sender
has taken ``x̂_i ← x_i`` all the same, so :class:`~etc_envs.baselines.triggers.Predictive`'s
error ``‖x̂_i + v_i·(t − t_i) − x_i‖`` restarts from 0 and the rule holds, while every receiver
still extrapolates the broadcast before: the robot is not heard until its error grows to Δ
again. :class:`PredictiveBackoff` uses the channel's feedback
(:attr:`~etc_envs.sim.core.Simulator.collided`) to broadcast again, after a backoff that
spreads the colliding senders over a window of ``W`` checks (slotted ALOHA with a
deterministic, per-agent backoff: two agents that collided in the same step never retry in
the same step when ``W ≥ n + 1``).

:class:`SlottedPredictive` avoids collisions instead (time-division access, TDMA): agent
``j`` may broadcast only at the checks ``k`` with ``(k − j) mod P = 0``, and does when
:class:`Predictive` would; with ``P ≥ ⌈(n+1)/C⌉`` no more than ``C`` agents share a slot, so
the channel never binds.

:class:`PredictiveResend` is the link layer's automatic repeat request (ARQ) for lossy and
bursty links (``LinkConfig.loss``, ``burst_enter``): it reads the acknowledgement
(:attr:`~etc_envs.sim.core.Simulator.delivery`, the share of its last broadcast's listeners
that got it) and broadcasts again ``R`` checks later while fewer than a share ``Q`` did. On a
bursty link waiting pays: a retry sent at once falls in the same bad spell.

:class:`HeardPredictive` gates that retry on what it would fix: it retries ``R`` checks after
a lost broadcast only once the copy its worst-informed listener holds is off by ``ρ·Δ``
(:meth:`~etc_envs.sim.core.Simulator.listener_error`, known from the per-listener
acknowledgements), so a stale copy that has drifted little is not refreshed yet.

All four are opt-in engineered families of :mod:`etc_envs.baselines.families`
(``slotted:DELTA,P[,leader=C]``, ``backoff:DELTA,W[,leader=C]``,
``resend:DELTA,R[,share=Q][,leader=C]``, ``heard:DELTA,R[,retry=RHO][,leader=C]``);
``slotted``, ``backoff`` and ``heard`` are not a threshold action's base rule (``rule`` is
``None``), ``resend`` is (the action scales its threshold and leaves its retries).
With ``W`` at any value :class:`PredictiveBackoff` is
:class:`Predictive` exactly on a channel that never loses a broadcast (``collided`` stays
False); :class:`SlottedPredictive` with ``P = 1`` is :class:`Predictive` everywhere, and
:class:`PredictiveResend` and :class:`HeardPredictive` are :class:`Predictive` on links that
lose nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from etc_envs.actions import ThresholdRule, retries_due
from etc_envs.baselines.triggers import Predictive, _col, _leader_spec, _num
from etc_envs.checks import UsageError, is_whole, real

if TYPE_CHECKING:
    from etc_envs.sim.core import Simulator

__all__ = ["HeardPredictive", "PredictiveBackoff", "PredictiveResend", "SlottedPredictive"]


def _checks(value: object, what: str) -> int:
    """A whole number of checks ``>= 1`` (an int, or a float that is one).

    Raises:
        UsageError: anything else, naming ``what``.
    """
    if not is_whole(value) or value < 1:   # type: ignore[operator]
        raise UsageError(f"{what} must be an integer number of checks >= 1, got {value!r}")
    return int(value)   # type: ignore[call-overload]


class PredictiveBackoff(Predictive):
    """Predictive send-on-delta that retransmits a broadcast the shared channel lost.

    Agent ``i`` broadcasts when :class:`~etc_envs.baselines.triggers.Predictive` does
    (``‖e_i‖ ≥ Δ`` under the first-order hold), or when its last broadcast, made at step
    ``k``, was lost to the channel (``sim.collided[:, i]``) and this is step
    ``k + 1 + ((i + k) mod W)``: it backs off ``1..W`` checks, by its index and the step it
    collided at (so the order rotates from one collision to the next and no agent is always
    last). A retransmission that collides again backs off again from its own step. Everything
    it reads is the robot's own: its error, its broadcast clock (``sim.last_event``) and the
    channel's feedback on its own broadcast. ``W = 1`` retries at the next check.

    Args:
        delta: Δ > 0 (scenario units).
        window: the backoff window ``W`` in checks, an integer ``≥ 1``.
        leader: the leader's own Δ (``None``: ``delta``).
    """

    def __init__(self, delta: float, window: int, leader: float | None = None) -> None:
        super().__init__(delta, leader)
        self.window = _checks(window, "backoff window")
        self.spec = f"backoff:{_num(delta)},{self.window}{_leader_spec(self.leader)}"

    _array_params: tuple[str, ...] = ("delta", "leader_delta", "window")
    #: Not a threshold action's base rule: Predictive's threshold alone drops the backoff.
    rule = None  # type: ignore[assignment]  # (the method masked: callable(rule) is False)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        send = super().__call__(sim)
        collided = getattr(sim, "collided", None)
        if collided is None or not collided.any():
            return send
        last = sim.last_event_step                           # (B, n+1) step of the last try
        since = sim.steps[:, None] - last                    # checks since it
        agents = np.arange(sim.n + 1)[None, :]
        window = _col(self.window)
        backoff = 1 + np.mod(agents + last, window)
        send |= collided & (since == backoff)
        return send


class SlottedPredictive(Predictive):
    """Predictive send-on-delta in the agent's own time slot (TDMA on the shared channel).

    Agent ``j`` broadcasts at check ``k`` when ``(k − j) mod P = 0`` and ``‖e_j‖ ≥ Δ``
    (:class:`~etc_envs.baselines.triggers.Predictive`'s error, first-order hold); between its
    slots it holds, however large its error. The slots need only the team's common clock
    (the step count). At most ``⌈(n+1)/P⌉`` agents share a slot, so on a channel of capacity
    ``C`` with ``P ≥ ⌈(n+1)/C⌉`` no broadcast is lost to it. Each agent broadcasts at most
    ``1/(P·dt)`` times per second.

    Args:
        delta: Δ > 0 (scenario units).
        period: the slot period ``P`` in checks, an integer ``≥ 1`` (1: :class:`Predictive`).
        leader: the leader's own Δ (``None``: ``delta``).
    """

    def __init__(self, delta: float, period: int, leader: float | None = None) -> None:
        super().__init__(delta, leader)
        self.period = _checks(period, "slot period")
        self.spec = f"slotted:{_num(delta)},{self.period}{_leader_spec(self.leader)}"

    _array_params: tuple[str, ...] = ("delta", "leader_delta", "period")
    #: Not a threshold action's base rule: Predictive's threshold alone drops the slots.
    rule = None  # type: ignore[assignment]  # (the method masked: callable(rule) is False)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        send = super().__call__(sim)
        agents = np.arange(sim.n + 1)[None, :]
        mine = np.mod(sim.steps[:, None] - agents, _col(self.period)) == 0
        return send & mine


class PredictiveResend(Predictive):
    """Predictive send-on-delta that retransmits a broadcast the links lost (ARQ).

    Agent ``i`` broadcasts when :class:`~etc_envs.baselines.triggers.Predictive` does
    (``‖e_i‖ ≥ Δ`` under the first-order hold), or when fewer than a share ``Q`` of its last
    broadcast's listeners got it (``sim.delivery[:, i] < Q``) and ``R`` checks have passed
    since that broadcast. A retry that is lost again waits ``R`` checks again from its own
    step; a retry resets the error as any broadcast does. Everything it reads is the robot's
    own: its error, its broadcast clock and the acknowledgements of its own broadcast.
    ``R = 1`` retries at the next check; ``Q = 1`` retries whenever one listener missed it.

    Args:
        delta: Δ > 0 (scenario units).
        wait: the checks ``R`` between a lost broadcast and its retry, an integer ``≥ 1``.
        share: retry while less than this share of the listeners got the last broadcast, in
            ``(0, 1]``.
        leader: the leader's own Δ (``None``: ``delta``).
    """

    def __init__(self, delta: float, wait: int, share: float = 1.0,
                 leader: float | None = None) -> None:
        super().__init__(delta, leader)
        self.wait = _checks(wait, "resend wait")
        self.share = real(share, "resend share", minimum=0.0, maximum=1.0, open_min=True)
        share_spec = "" if self.share == 1.0 else f",share={_num(self.share)}"
        self.spec = f"resend:{_num(delta)},{self.wait}{share_spec}{_leader_spec(self.leader)}"

    _array_params: tuple[str, ...] = ("delta", "leader_delta", "wait", "share")

    def rule(self) -> ThresholdRule:
        """The rule as the base of a threshold action: predictive's threshold and the retries.

        The action scales the threshold; the retries stay the rule's
        (:meth:`ThresholdRule.send <etc_envs.actions.ThresholdRule.send>`).
        """
        return ThresholdRule(self.delta, self.leader_delta, 0.0, self.hold, self.spec,
                             wait=self.wait, share=self.share)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        send = super().__call__(sim)
        send |= retries_due(sim, _col(self.wait), _col(self.share))
        return send


class HeardPredictive(Predictive):
    """Predictive send-on-delta whose repeat request waits for what its listeners miss.

    :class:`PredictiveResend` retries ``R`` checks after a lost broadcast whatever has
    happened since. This rule retries when that is worth a message: agent ``i`` broadcasts
    when :class:`~etc_envs.baselines.triggers.Predictive` does (``‖e_i‖ ≥ Δ``), or when some
    listener missed its last broadcast (``sim.delivery[:, i] < 1``), ``R`` checks have passed
    since it, and the error its worst-informed listener sees
    (:meth:`~etc_envs.sim.core.Simulator.listener_error`, from the copies its
    acknowledgements say each listener holds) is at least ``ρ·Δ``. So a stale copy that has
    drifted far is refreshed at ``R``, one that has not waits until it has, and ``R`` keeps
    the retries out of the rest of a bad spell. Everything it reads is the robot's own: its
    measurement, its broadcast clock and its per-listener acknowledgements. ``ρ → 0`` is
    ``resend:Δ,R`` (``share=1``) on every link; on links that lose nothing it is
    :class:`Predictive`.

    Args:
        delta: Δ > 0 (scenario units).
        wait: the checks ``R`` after a broadcast before its retry may go, an integer ``≥ 1``.
        retry: ``ρ > 0``, the worst listener's error that makes a retry worth it, in units of
            the agent's own Δ (the leader's for the leader).
        leader: the leader's own Δ (``None``: ``delta``).
    """

    def __init__(self, delta: float, wait: int, retry: float = 1.0,
                 leader: float | None = None) -> None:
        super().__init__(delta, leader)
        self.wait = _checks(wait, "heard wait")
        self.retry = real(retry, "heard retry", minimum=0.0, open_min=True)
        retry_spec = "" if self.retry == 1.0 else f",retry={_num(self.retry)}"
        self.spec = f"heard:{_num(delta)},{self.wait}{retry_spec}{_leader_spec(self.leader)}"

    _array_params: tuple[str, ...] = ("delta", "leader_delta", "wait", "retry")
    #: Not a threshold action's base rule: Predictive's threshold alone drops the retries.
    rule = None  # type: ignore[assignment]  # (the method masked: callable(rule) is False)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        send = super().__call__(sim)
        if not sim.links.copies:
            return send
        due = retries_due(sim, _col(self.wait), 1.0)
        if due.any():   # the retry level in Predictive's own form: followers, then the leader
            heard, retry = sim.listener_error(), _col(self.retry)
            worth = heard >= _col(self.delta) * retry
            worth[:, 0] = heard[:, 0] >= self.leader_delta * self.retry
            send |= due & worth
        return send

"""Radio links between agents: packet loss, delay and what each receiver holds.

The paper assumes ideal links: a broadcast reaches every robot that listens to the sender at
the instant it is made. A :class:`Links` model replaces that with one radio message per
*(broadcast, listening edge)*: robot ``i`` listens to robot ``j`` when ``w_ij > 0`` and to the
leader when ``m_i = 1``. Each message is

* **dropped** independently with probability ``loss``;
* otherwise **delayed** by ``delay`` steps (``delay_mode="fixed"``) or by a delay drawn
  uniformly from ``0..delay`` steps per message (``delay_mode="random"``). A message sent in
  step ``k`` arrives in step ``k + d`` before that step's control is computed, so with
  ``d = 0`` it is used at once (the paper's model) and with ``d = k`` it is first used ``k``
  steps later.

Every receiver ``i`` keeps its own copy ``x̂_j^(i)`` of each sender ``j`` it listens to (and
of the leader): the last value it got. A message older than the copy it holds (random delays
can reorder messages) is ignored. Events are counted at the sender; per link the counts
satisfy ``sent = dropped + delivered + in flight``, ``delivered`` counted on arrival
(ignored late messages included).

**First-order hold (an extension beyond the paper).** With ``hold="first_order"`` a message
carries the sender's state *and* the velocity ``v_j`` it applies from the broadcast time
``t_j`` on (a follower's control computed at ``t_j``, the leader's ``ẋ_L(t_j)``); a receiver
uses ``x̂_j + v_j·(t − t_j)`` in place of ``x̂_j``, and the sender's own sampling error is
measured against the same extrapolation, so a robot moving at constant speed need not
broadcast. The paper's analysis covers only ``hold="zero"``.

**Shared channel (an extension beyond the paper).** With ``capacity=C`` the team's agents
share one channel that carries at most ``C`` broadcasts per step (:mod:`etc_envs.sim.channel`):
when more agents broadcast, ``contention="collide"`` loses all of that step's broadcasts on
every edge and ``"queue"`` lets ``C`` through (oldest waiting first) and loses the rest. The
channel acts before the per-message loss and delay; its lost messages count as dropped.

**Bursty links (an extension beyond the paper).** With ``burst_enter > 0`` every listening
edge carries a Gilbert–Elliott channel: a two-state Markov chain, *good* or *bad*, that moves
once per step before that step's messages are sent (good → bad with probability
``burst_enter``, bad → good with ``burst_exit``). A message on a good edge is lost with
probability ``loss``, on a bad one with ``burst_loss`` (default 1: a fade). Every edge starts
good at each reset. Bad spells last ``1/burst_exit`` steps on average and a fraction
``π_bad = burst_enter/(burst_enter + burst_exit)`` of the time, so the mean loss is
``(1 − π_bad)·loss + π_bad·burst_loss``; losses come in bursts, and a sender told of its last
delivery (``Simulator.delivery``) learns something about the next one. ``burst_enter = 0`` (the
default) is the paper's memoryless loss, bit for bit: the chain draws nothing.

All randomness comes from the generator passed to :meth:`Links.transmit` (the simulator's
single generator). Per-receiver copies are kept only when receivers can disagree (loss or
delay, :attr:`Links.copies`); otherwise every receiver holds the sender's broadcast itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from etc_envs.checks import Choice, UsageError, is_whole, known_fields, real
from etc_envs.sim.channel import Channel, Contention, ContentionMode, check_capacity
from etc_envs.topology import Topology

__all__ = ["LinkConfig", "Links", "Hold", "HoldMode", "DelayMode", "listening_edges",
           "edge_gains"]


class Hold(Choice):
    """What a receiver does with a sender's last message: the link hold.

    ``ZERO`` (``"zero"``, the paper): receivers hold the last value. ``FIRST_ORDER``
    (``"first_order"``, an extension): receivers extrapolate with the sent velocity. A str
    enum, so ``Hold.FIRST_ORDER == "first_order"``; write :attr:`value` where a str is stored.
    """

    ZERO = "zero"
    FIRST_ORDER = "first_order"

    @classmethod
    def parse(cls, value: Any, what: str = "hold") -> Hold:
        """The hold ``value`` names (a Hold, or one of its spellings).

        Accepted: a :class:`Hold`, ``"zero"`` / ``"first_order"``, or the command-line
        spellings ``"zero-order"`` / ``"first-order"``.

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)

    @classmethod
    def spellings(cls) -> Mapping[str, Hold]:
        """The values and the command-line spellings ``zero-order`` / ``first-order``."""
        return _HOLD_SPELLINGS


#: Every spelling :meth:`Hold.parse` accepts, and the hold it names.
_HOLD_SPELLINGS: dict[str, Hold] = {"zero": Hold.ZERO, "first_order": Hold.FIRST_ORDER,
                                    "zero-order": Hold.ZERO, "first-order": Hold.FIRST_ORDER}
#: The hold's values (kept for compatibility: :class:`Hold` is the type).
HoldMode = Literal["zero", "first_order"]


class DelayMode(Choice):
    """How a message's delay is drawn: the link delay mode.

    ``FIXED`` (``"fixed"``): every message takes ``delay`` steps. ``RANDOM`` (``"random"``):
    each message takes a delay drawn uniformly from ``0..delay``. A str enum; settings store
    :attr:`value`.
    """

    FIXED = "fixed"
    RANDOM = "random"

    @classmethod
    def parse(cls, value: Any, what: str = "delay_mode") -> DelayMode:
        """The delay mode ``value`` names (a DelayMode, ``"fixed"`` or ``"random"``).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


@known_fields
@dataclass(frozen=True)
class LinkConfig:
    """Link parameters shared by every link of a team.

    Attributes:
        loss: probability that one message (one broadcast on one listening edge) is lost,
            in ``[0, 1)``.
        delay: delay in steps (``fixed``) or the largest delay (``random``), an int ``≥ 0``.
        delay_mode: ``"fixed"`` or ``"random"`` (uniform in ``0..delay`` per message; a
            :class:`DelayMode`, stored as its str).
        hold: ``"zero"`` (the paper: receivers hold the last value) or ``"first_order"``
            (extension: receivers extrapolate with the sent velocity).
        capacity: broadcasts per step the team's shared channel carries (an extension,
            :mod:`etc_envs.sim.channel`), an int ``≥ 1``, or ``None`` (unlimited: the paper).
        contention: what happens when more agents broadcast in a step than ``capacity``:
            ``"collide"`` (slotted ALOHA: all of that step's broadcasts are lost) or
            ``"queue"`` (``capacity`` get through, oldest waiting first; the rest are lost).
            Only with a capacity.

        burst_enter: bursty links (Gilbert–Elliott, an extension): the probability per step
            that a good listening edge turns bad, in ``[0, 1)``; ``0`` (the default): no
            bursts, the paper's memoryless loss.
        burst_exit: the probability per step that a bad edge turns good again, in ``(0, 1]``
            (mean bad spell ``1/burst_exit`` steps). Only with ``burst_enter > 0``.
        burst_loss: the probability that a message on a bad edge is lost, in ``(0, 1]``
            (``loss`` is the good edges'). Only with ``burst_enter > 0``.

    The repr names ``capacity`` and ``contention`` only when a capacity is set, and the
    ``burst_*`` fields only with bursts, so links without them print (and identify
    snapshots and shipped tables) as before those options existed.
    """

    loss: float = 0.0
    delay: int = 0
    delay_mode: str = DelayMode.FIXED.value
    hold: HoldMode = "zero"
    capacity: int | None = None
    contention: ContentionMode = "collide"
    burst_enter: float = 0.0
    burst_exit: float = 1.0
    burst_loss: float = 1.0

    def __post_init__(self) -> None:
        try:
            loss = float(self.loss)
        except (TypeError, ValueError):
            raise UsageError(f"loss must be a number in [0, 1), got {self.loss!r}") from None
        if not (np.isfinite(loss) and 0.0 <= loss < 1.0):
            raise UsageError(f"loss must lie in [0, 1), got {self.loss!r}")
        if not is_whole(self.delay):
            raise UsageError(f"delay must be an integer number of steps, got {self.delay!r}")
        delay = int(self.delay)
        if delay < 0:
            raise UsageError(f"delay must be >= 0 steps, got {self.delay!r}")
        object.__setattr__(self, "delay_mode", DelayMode.parse(self.delay_mode).value)
        # the plain str: the scenario's definition (its fingerprint) and repr hash it
        object.__setattr__(self, "hold", Hold.parse(self.hold).value)
        object.__setattr__(self, "loss", loss)
        object.__setattr__(self, "delay", delay)
        capacity = check_capacity(self.capacity)
        contention = Contention.parse(self.contention).value
        if capacity is None and contention != Contention.COLLIDE:
            raise UsageError(f"contention={contention!r} needs a channel capacity "
                             "(capacity=C broadcasts per step)")
        object.__setattr__(self, "capacity", capacity)
        object.__setattr__(self, "contention", contention)
        enter = real(self.burst_enter, "burst_enter", minimum=0.0, maximum=1.0, open_max=True)
        leave = real(self.burst_exit, "burst_exit", minimum=0.0, maximum=1.0, open_min=True)
        fade = real(self.burst_loss, "burst_loss", minimum=0.0, maximum=1.0, open_min=True)
        if enter == 0.0 and (leave, fade) != (1.0, 1.0):
            raise UsageError("burst_exit and burst_loss describe bursty links: they need "
                             "burst_enter > 0 (the probability per step that a link turns bad)")
        object.__setattr__(self, "burst_enter", enter)
        object.__setattr__(self, "burst_exit", leave)
        object.__setattr__(self, "burst_loss", fade)

    def __repr__(self) -> str:
        text = (f"LinkConfig(loss={self.loss!r}, delay={self.delay!r}, "
                f"delay_mode={self.delay_mode!r}, hold={self.hold!r}")
        if self.capacity is not None:
            text += f", capacity={self.capacity!r}, contention={self.contention!r}"
        if self.bursty:
            text += (f", burst_enter={self.burst_enter!r}, burst_exit={self.burst_exit!r}, "
                     f"burst_loss={self.burst_loss!r}")
        return text + ")"

    @property
    def bursty(self) -> bool:
        """True when the links are Gilbert–Elliott channels (``burst_enter > 0``)."""
        return self.burst_enter > 0.0

    @property
    def mean_loss(self) -> float:
        """The long-run share of messages lost: ``loss``, or the Gilbert–Elliott mean."""
        if not self.bursty:
            return self.loss
        bad = self.burst_enter / (self.burst_enter + self.burst_exit)
        return (1.0 - bad) * self.loss + bad * self.burst_loss

    @property
    def ideal(self) -> bool:
        """True for the paper's links: no loss or bursts, no delay, zero-order hold, no channel."""
        return (self.loss == 0.0 and self.delay == 0 and self.hold == "zero"
                and self.capacity is None and not self.bursty)


def listening_edges(topology: Topology) -> np.ndarray:
    """``(n, n+1)`` bool: entry ``[i, j]`` is True when follower ``i+1`` listens to agent ``j``.

    Agent 0 is the leader (``m_i = 1``); agent ``j ≥ 1`` is follower ``j`` (``w_ij > 0``).
    """
    return edge_gains(topology) > 0


def edge_gains(topology: Topology) -> np.ndarray:
    """``(n, n+1)`` control-law gains: ``[i, 0] = α m_i``, ``[i, j] = w_ij`` (no self loops)."""
    w = np.array(topology.weights, dtype=float)
    np.fill_diagonal(w, 0.0)
    lead = topology.alpha * np.asarray(topology.leader_access, dtype=float)
    return np.concatenate([lead[:, None], w], axis=1)


class Links:
    """Batched lossy, delayed links of ``B`` teams and every receiver's copies.

    Args:
        config: the link parameters.
        topology: who listens to whom.
        num_envs: batch size ``B``.
        lossy: the loss may be set above 0 later (per-episode randomization), so the links
            must keep every receiver's copies from the start.
        estimates: messages also carry the sender's leader-velocity estimate (feed-forward,
            see :mod:`etc_envs.sim.core`); receivers keep a copy of it beside the state.

    Attributes:
        loss: per-environment loss probability ``(B,)`` (randomization may change rows).
        value: receiver copies ``x̂_j^(i)``, ``(B, n, n+1, 2)`` (only listening edges matter;
            empty, ``(B, 0, 0, 2)``, unless :attr:`copies`).
        velocity: sent velocities ``v_j`` of those copies (first-order hold), same shape.
        sent_time: broadcast times ``t_j`` of those copies, ``(B, n, n+1)``.
        stamp: step index at which each copy was broadcast (``-1``: the reset broadcast).
        ignored: cumulative messages that arrived older than the copy held, ``(B,)``.
        estimate: the senders' leader-velocity estimates of those copies, same shape as
            ``value`` (``None`` unless ``estimates``).
        channel: the shared channel (:class:`~etc_envs.sim.channel.Channel`): who got
            through, :attr:`collided` feedback, collisions.
        bad: the Gilbert–Elliott state of every listening edge, ``(B, n, n+1)`` bool (True:
            bad); empty unless the links are bursty.
    """

    def __init__(self, config: LinkConfig, topology: Topology, num_envs: int,
                 lossy: bool = False, estimates: bool = False) -> None:
        self.config = config
        # fixed for the simulator's life
        self.active = not config.ideal or lossy
        #: the team's shared channel (:mod:`etc_envs.sim.channel`); it binds only with a
        #: capacity below the n + 1 agents
        self.channel = Channel(config.capacity, config.contention, topology.n + 1, num_envs)
        #: receivers can hold different copies of a sender (loss, delay or a channel that
        #: binds): only then does the simulator keep per-receiver copies up to date
        #: (``transmit``). A first-order hold on links that deliver every message at once is
        #: the same for every receiver, and the simulator extrapolates the shared broadcast
        #: values instead.
        self.copies = (config.loss > 0 or config.delay > 0 or lossy or self.channel.binds
                       or config.bursty)
        self.gains = edge_gains(topology)
        self.edges = self.gains > 0
        #: listening edges per sender ``(n+1,)``: messages one broadcast of agent j costs.
        self.listeners = self.edges.sum(axis=0).astype(np.int64)
        b = int(num_envs)
        # receivers' copies (B, n, n+1, ...) only where receivers can disagree; ideal links
        # keep empty ones (a 10,000-robot team's would be 1.6 GB per environment)
        n, m = (topology.n, topology.n + 1) if self.copies else (0, 0)
        slots = config.delay + 1
        self.loss = np.full(b, config.loss)
        self.value = np.zeros((b, n, m, 2))
        self.velocity = np.zeros((b, n, m, 2))
        self.sent_time = np.zeros((b, n, m))
        self.stamp = np.full((b, n, m), -1, dtype=np.int64)
        self.ignored = np.zeros(b, dtype=np.int64)
        self.bad = np.zeros((b, n, m) if config.bursty else (b, 0, 0), dtype=bool)
        # ring buffer of messages in flight, slot = arrival step mod (delay + 1); at most one
        # (the newest) message per slot and edge is kept, ``_count`` keeps the tally
        self._value = np.zeros((b, slots, n, m, 2))
        self._velocity = np.zeros((b, slots, n, m, 2))
        self._time = np.zeros((b, slots, n, m))
        self._stamp = np.full((b, slots, n, m), -1, dtype=np.int64)
        self._count = np.zeros((b, slots, n, m), dtype=np.int64)
        self.estimate: np.ndarray | None = np.zeros((b, n, m, 2)) if estimates else None
        self._estimate: np.ndarray | None = (np.zeros((b, slots, n, m, 2)) if estimates
                                             else None)

    def set_loss(self, indices: np.ndarray, loss: np.ndarray) -> None:
        """Set the loss probability of environments ``indices`` (each in ``[0, 1)``).

        Raises:
            ValueError: a loss outside ``[0, 1)``, or a positive loss on links built ideal
                (without ``lossy=True`` their receiver copies are not kept).
        """
        loss = np.asarray(loss, dtype=float)
        if not np.all((loss >= 0.0) & (loss < 1.0)):
            raise UsageError(f"loss must lie in [0, 1), got {loss}")
        if not self.copies and loss.any():
            raise UsageError("these links were built ideal; build them with lossy=True")
        self.loss[indices] = loss

    def reset(self, indices: np.ndarray, values: np.ndarray, velocities: np.ndarray,
              estimates: np.ndarray | None = None) -> None:
        """The reset broadcast at ``t = 0``: every receiver holds ``values``, nothing in flight.

        Args:
            indices: environments to reset, ``(m,)``.
            values: every agent's state ``(m, n+1, 2)`` (column 0: the leader).
            velocities: every agent's velocity ``(m, n+1, 2)`` (first-order hold).
            estimates: every agent's leader-velocity estimate ``(m, n+1, 2)`` (when the
                links carry estimates).
        """
        self.channel.reset(indices)
        if not self.copies:
            return
        if self.estimate is not None and estimates is not None:
            self.estimate[indices] = estimates[:, None]
        self.value[indices] = values[:, None]
        self.velocity[indices] = velocities[:, None]
        self.sent_time[indices] = 0.0
        self.stamp[indices] = -1
        self.ignored[indices] = 0
        self.bad[indices] = False
        self._stamp[indices] = -1
        self._count[indices] = 0

    def reset_velocity(self, rows: np.ndarray, velocities: np.ndarray) -> None:
        """First-order hold: every copy of ``rows`` takes its sender's ``velocities[m, j]``."""
        if self.copies and self.config.hold == "first_order":
            self.velocity[rows] = velocities[:, None]

    def revise_velocity(self, velocities: np.ndarray, steps: np.ndarray) -> None:
        """First-order hold: set the velocity of the messages stamped ``steps`` (sent now).

        Both the copies in flight and the ones delivered this step (no delay) take the
        sender's ``velocities[b, j]``, ``(B, n+1, 2)``; older messages keep theirs.
        """
        if self.config.hold != "first_order":
            return
        now = self.stamp == steps[:, None, None]                      # delivered at once
        np.copyto(self.velocity, velocities[:, None], where=now[..., None])
        queued = self._stamp == steps[:, None, None, None]            # still in flight
        np.copyto(self._velocity, velocities[:, None, None], where=queued[..., None])

    def ideal_counts(self, send: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(sent, dropped, delivered)`` of broadcasts ``send`` ``(B, n+1)`` on ideal links.

        One message per listener of each sender, none dropped, all delivered at once.
        """
        sent = np.matmul(send, self.listeners)
        return sent, np.zeros(send.shape[0], dtype=np.int64), sent

    def transmit(self, send: np.ndarray, values: np.ndarray, velocities: np.ndarray,
                 steps: np.ndarray, t: np.ndarray, rng: np.random.Generator,
                 estimates: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Send this step's broadcasts and deliver the messages due now.

        Args:
            send: ``(B, n+1)`` agents that broadcast.
            values: broadcast states ``(B, n+1, 2)`` (read for senders only).
            velocities: broadcast velocities ``(B, n+1, 2)`` (first-order hold).
            steps: each environment's step index ``(B,)`` (the message stamp).
            t: each environment's time ``(B,)``.
            rng: the simulator's generator (loss and random delays).
            estimates: broadcast leader-velocity estimates ``(B, n+1, 2)`` (when the links
                carry estimates).

        Returns:
            ``(sent, dropped, delivered)`` message counts of this step, each ``(B,)``.
        """
        cfg = self.config
        b = send.shape[0]
        out = self.outgoing(send)  # (B, n, n+1): one message per listening edge
        sent = out.sum(axis=(1, 2))
        dropped = np.zeros(b, dtype=np.int64)
        if self.channel.binds:   # broadcasts lost to the shared channel, on every edge
            jammed = self.outgoing(send & ~self.channel.admit(send, steps))
            out &= ~jammed
            dropped += jammed.sum(axis=(1, 2))
        if cfg.bursty or self.loss.any():
            loss = self.per_edge(self.loss)
            if cfg.bursty:   # the chains move first, on a draw of their own
                loss = self._fade(self.uniform(rng), loss)
            lost = out & (self.uniform(rng) < loss)
            out &= ~lost
            dropped += lost.sum(axis=(1, 2))
        slots = cfg.delay + 1
        bi, ii, jj = np.nonzero(out)
        delay: np.ndarray | int = cfg.delay
        if cfg.delay_mode == "random" and cfg.delay > 0:
            delay = rng.integers(0, cfg.delay + 1, size=out.shape)[bi, ii, jj]
        slot = (steps[bi] + delay) % slots
        self._enqueue((bi, slot, ii, jj), bi, jj, values, velocities, t, steps, estimates)
        delivered = self._deliver((np.arange(b), steps % slots), axis=(1, 2))
        return sent, dropped, delivered

    def _fade(self, draw: np.ndarray, loss: np.ndarray) -> np.ndarray:
        """Move every edge's Gilbert–Elliott chain one step on ``draw``; each edge's loss now.

        ``draw`` holds one uniform number per edge, in :attr:`bad`'s shape: a good edge turns
        bad when it is below ``burst_enter``, a bad one good when it is below ``burst_exit``.
        Returns the loss probability of a message on each edge (``loss`` on good edges,
        ``burst_loss`` on bad ones), broadcast against ``loss``.
        """
        cfg = self.config
        np.copyto(self.bad, np.where(self.bad, draw >= cfg.burst_exit, draw < cfg.burst_enter))
        return np.where(self.bad, cfg.burst_loss, loss)

    def _enqueue(self, where: tuple, env: np.ndarray, sender: np.ndarray, values: np.ndarray,
                 velocities: np.ndarray, t: np.ndarray, steps: np.ndarray,
                 estimates: np.ndarray | None) -> None:
        """Put the messages of environments ``env`` from ``sender`` in flight at ``where``.

        ``where`` indexes the ring buffers (one entry per message); the message carries the
        sender's value (its velocity with the first-order hold, its estimate with
        feed-forward), the broadcast time and the step stamp.
        """
        self._value[where] = values[env, sender]
        if self.config.hold == "first_order":
            self._velocity[where] = velocities[env, sender]
        self._time[where] = t[env]
        if self._estimate is not None and estimates is not None:
            self._estimate[where] = estimates[env, sender]
        self._stamp[where] = steps[env]
        self._count[where] += 1

    def _deliver(self, due: tuple, axis: int | tuple[int, ...]) -> np.ndarray:
        """Deliver the ring-buffer slot ``due`` (each environment's slot of this step).

        A message replaces the held copy only if newer; older ones are counted as ignored.
        ``axis``: the axes of a slot's counts that are not the environment's.

        Returns:
            Messages delivered per environment, ``(B,)`` (ignored ones included).
        """
        delivered = self._count[due].sum(axis=axis)
        fresh = self._stamp[due] > self.stamp
        self.ignored += delivered - fresh.sum(axis=axis)
        np.copyto(self.value, self._value[due], where=fresh[..., None])
        if self.config.hold == "first_order":
            np.copyto(self.velocity, self._velocity[due], where=fresh[..., None])
        np.copyto(self.sent_time, self._time[due], where=fresh)
        if self.estimate is not None and self._estimate is not None:   # (both, or neither)
            np.copyto(self.estimate, self._estimate[due], where=fresh[..., None])
        np.copyto(self.stamp, self._stamp[due], where=fresh)
        self._count[due] = 0
        self._stamp[due] = -1
        return delivered

    def delivery(self, last_step: np.ndarray) -> np.ndarray:
        """Per sender, the share of its listening edges its last broadcast was not lost on.

        Read-only (it draws nothing). ``last_step[b, j]`` ``(B, n+1)`` is the step index of
        sender ``j``'s last broadcast (``-1``: the reset broadcast); one of its messages
        counts when the copy held on the edge carries that stamp or it is still in flight.
        ``(B, n+1)`` floats; 1 for a sender nobody listens to, and 1 everywhere on links
        that keep no copies (they lose nothing).
        """
        out = np.ones(last_step.shape)
        if not self.copies:
            return out
        got = self.acknowledged(last_step)
        np.divide(got.sum(axis=1), self.listeners, out=out, where=self.listeners > 0)
        return out

    def outgoing(self, send: np.ndarray) -> np.ndarray:
        """The listening edges whose sender broadcasts in ``send`` ``(B, n+1)``.

        In :attr:`bad`'s layout (here ``(B, n, n+1)``).
        """
        return send[:, None, :] & self.edges

    def per_edge(self, values: np.ndarray) -> np.ndarray:
        """Per-environment ``values`` ``(B,)`` shaped to broadcast against :attr:`bad`."""
        return values[:, None, None]

    def uniform(self, rng: Any) -> np.ndarray:
        """One uniform draw per edge of every environment, in :attr:`bad`'s layout.

        Drawn environment-major (``rng`` may be a per-environment generator), as every draw
        of :meth:`transmit` is. Only on links that keep copies.
        """
        return rng.random(self.stamp.shape)

    def draw_bad(self, belief: np.ndarray, rng: Any) -> None:
        """Set every edge's chain state to a draw from ``belief`` (its probability of bad).

        A causal rollout's present as the senders know it (``lookahead:...,links=acks``,
        with :meth:`bad_belief`), instead of the links' true state.
        """
        np.copyto(self.bad, self.uniform(rng) < belief)

    def acknowledged(self, last_step: np.ndarray) -> np.ndarray:
        """Per listening edge, whether its sender's last broadcast was not lost on it.

        The per-listener acknowledgement behind :meth:`delivery`, in :attr:`bad`'s layout
        (here ``(B, n, n+1)`` bool, False off the listening edges); ``last_step`` as there.
        Only on links that keep copies.
        """
        sent = last_step[:, None, :]                                         # (B, 1, n+1)
        got = self.stamp == sent                                             # (B, n, n+1)
        if self.config.delay > 0:
            got |= ((self._stamp == sent[:, None]) & (self._count > 0)).any(axis=1)
        return got & self.edges

    def bad_belief(self, belief: np.ndarray, moves: np.ndarray, send: np.ndarray,
                   acked: np.ndarray) -> np.ndarray:
        """One update of each edge's probability of being bad, from its sender's view.

        The Gilbert–Elliott chain's forward filter: ``belief`` (in :attr:`bad`'s layout)
        moves ``moves`` ``(B,)`` steps of the chain (towards ``π_bad``), then, on the edges
        whose sender broadcast at the last of them (``send`` ``(B, n+1)``), it is
        conditioned on the acknowledgement ``acked`` (:meth:`acknowledged`): Bayes' rule with
        the loss ``burst_loss`` of a bad edge and ``loss`` of a good one. This is all a
        sender learns of its links: a message lost to a binding shared channel would read
        as a fade, so the channel is not modelled here.

        Returns:
            The new belief, floats in ``[0, 1]`` in :attr:`bad`'s layout.
        """
        cfg = self.config
        stay = 1.0 - cfg.burst_enter - cfg.burst_exit     # the chain's second eigenvalue
        pi = cfg.burst_enter / (cfg.burst_enter + cfg.burst_exit)
        prior = pi + (belief - pi) * self.per_edge(stay ** np.asarray(moves, dtype=float))
        lose_good = self.per_edge(self.loss)
        like_bad = np.where(acked, 1.0 - cfg.burst_loss, cfg.burst_loss)
        like_good = np.where(acked, 1.0 - lose_good, lose_good)
        with np.errstate(invalid="ignore", divide="ignore"):   # 0/0 only where nothing was
            post = prior * like_bad / (prior * like_bad + (1.0 - prior) * like_good)   # sent
        return np.where(self.outgoing(send), post, prior)

    def listener_error(self, measured: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Per sender, how far its worst-informed listener's copy is from it, ``(B, n+1)``.

        ``max_j ‖received_ji(t) − measured_i‖`` over sender ``i``'s listening edges (0 for a
        sender nobody listens to): the error its listeners see, which its per-listener
        acknowledgements tell it (which of its messages each one holds). Read-only.

        Args:
            measured: each sender's own measured state, ``(B, n+1, 2)`` (column 0: the leader).
            t: each environment's time ``(B,)``.
        """
        off = np.linalg.norm(self.received(t) - measured[:, None], axis=-1)   # (B, n, n+1)
        return np.where(self.edges, off, 0.0).max(axis=1)

    def received(self, t: np.ndarray) -> np.ndarray:
        """What each receiver uses for each sender now, ``(B, n, n+1, 2)``.

        Zero-order hold: the held copy. First-order hold: ``x̂_j + v_j·(t − t_j)``.
        """
        if self.config.hold == "zero":
            return self.value
        age = t[:, None, None] - self.sent_time
        return self.value + self.velocity * age[..., None]

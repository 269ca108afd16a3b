"""The limits: centralised triggers that no decentralised rule can beat by much.

``lookahead:H:BASE`` (:class:`Lookahead`) is Bertsekas' *multiagent rollout* (one agent at
a time) of a base trigger on an exact copy of the simulator. At every check it starts from
the base rule's decisions and, for agent 0 (the leader), 1, …, n in turn, compares the cost
of the next ``H`` seconds with this agent's decision flipped against the cost with it kept
(the agents decided before it keep their new decisions, the base rule decides every later
check), and keeps whichever is cheaper, episode by episode. The cost is the benchmark's
``J_λ`` summed over the window::

    J = Σ_k comm_error(t_k)·dt / ℓ  +  λ · broadcasts / (n+1)

plus, at the window's end, the part of a broadcast each agent owes:
``λ/(n+1)·Σ_i min(1, ‖e_i‖ / ē_i)`` with ``ē_i`` the mean sampling error at which agent i
broadcast so far in the episode (0 before its first broadcast). Without this terminal cost
a truncated window makes an early broadcast free whenever the base would broadcast inside
the window anyway, and the rollout floods the links (measured on ``paper-sim-all``: 2.3×
the base's events, a worse J). So a flip that saves a broadcast is kept when the
comm_error it costs over ``H`` is worth less than λ. The rollouts run on the simulator
itself (:meth:`~etc_envs.sim.core.Simulator.snapshot` before,
:meth:`~etc_envs.sim.core.Simulator.restore` after each), so they see the episode's future
exactly: its reference, noise and losses (every generator is restored). The rollout's
cost-improvement property holds for the windowed cost only; over the episode the result is
an empirical reference (measured on ``paper-sim-all``, 4 episodes of 5 s, H = 0.1 s:
J 5 % below its base's at λ = 1e-3 and 1e-4, 0.93× the events of the base family's front at
equal comm_error).

**Clairvoyant and causal.** Rolled out on the simulator itself, the limit knows more than
any trigger could: the disturbances, noise and losses of the next ``H`` seconds
(``futures=0``, the clairvoyant limit; on ``noisy-team`` that foresight is most of its
room). ``lookahead:H,futures=K:BASE`` is the *causal* limit: every rollout runs instead on
``K`` sampled futures (:meth:`~etc_envs.sim.core.Simulator.sample_future`: fresh draws of
every disturbance, noise, loss and delay from the scenario's distributions, never the
episode's own), the same ``K`` for every candidate decision of the check (common random
numbers), and a decision is kept when it lowers the windowed ``J`` summed over the ``K``
futures (their mean). What it still knows that a decentralised trigger does not is the
whole team's state now, and the leader's planned trajectory (drawn at reset, as the
episode's reference). It costs ``K`` times the clairvoyant limit.

**Links known from acknowledgements.** On bursty links (a Gilbert–Elliott chain per edge,
:class:`~etc_envs.sim.links.LinkConfig`) the causal limit still starts every rollout from the
links' true present state, good or bad, which no sender sees.
``lookahead:H,futures=K,links=acks:BASE`` starts each sampled future instead from a draw of
every edge's state from its sender's belief: the chain's forward filter on that sender's
acknowledgements (:meth:`~etc_envs.sim.links.Links.bad_belief`: the chain's drift between
broadcasts, Bayes' rule on each broadcast's per-listener acknowledgement), the same draw for
every candidate decision. The gap between the two causal limits is room that only the
links' true state gives. The ``acks`` limit is the reference for what acknowledgements allow:
it still knows the team's positions, which a local trigger does not, and like every
rollout it is a good policy, not a proven optimum.

It is a *reference*, not a competitor: it needs every agent's state at every check (it is
centralised), and it costs ``(n+2)·H/dt`` simulated steps per step (``K`` times that when
causal). The benchmark draws its fronts as "limit (clairvoyant)", "limit (causal)" and, on
bursty links, "limit (acks)", and never calls one ``best``.
"""

from __future__ import annotations

import copy
import math
from typing import Any, cast

import numpy as np

from etc_envs.checks import UsageError
from etc_envs.sim.core import Simulator

__all__ = ["Lookahead", "DEFAULT_LIMIT_PRICE", "LINK_KNOWLEDGE", "MAX_FUTURES",
           "MAX_ROLLOUT_STEPS"]

#: λ of ``lookahead:H:BASE`` without ``price=``.
DEFAULT_LIMIT_PRICE = 1e-3
#: What a lookahead's rollouts know of the links' present state (``links=``): the truth, or
#: what the senders' acknowledgements tell (bursty links only).
LINK_KNOWLEDGE = ("true", "acks")
#: The most sampled futures a causal limit takes (each costs one clairvoyant limit).
MAX_FUTURES = 64
#: The most simulated steps one episode of a lookahead may cost (:meth:`Lookahead.cost`;
#: about an hour at the ~8,000 small-batch steps per second of a 2-core machine).
MAX_ROLLOUT_STEPS = 30_000_000


def _num(value: float) -> str:
    return f"{value:.6g}"


class Lookahead:
    """``lookahead:H[,price=λ][,futures=K][,links=acks]:BASE``: one-agent-at-a-time rollout.

    Args:
        horizon: the lookahead ``H`` (s), at least one check.
        base: the base trigger (an analytic policy; its ``hold`` is the rollout's too).
        price: λ of the cost ``J`` (≥ 0).
        futures: ``0``: roll out on the episode's own future (clairvoyant); ``K ≥ 1``: on
            ``K`` sampled futures (causal, common random numbers across the candidates).
        links: ``"true"``: the rollouts start from the links' true state; ``"acks"`` (causal
            only, on bursty links): from a draw of it from the senders' acknowledgements.

    Raises:
        ValueError: a non-positive or non-finite ``H``, a negative λ, a negative or
            non-integer ``futures``, ``links`` neither ``"true"`` nor ``"acks"`` (or
            ``"acks"`` with the clairvoyant ``futures=0``), or a base that is itself a
            lookahead.
        TypeError: a base that is not a trigger policy (a spec string, ``None``).
    """

    #: Lookaheads of one ``H`` over stackable bases of one class run as one batch
    #: (:meth:`_stack`): the rollouts cost about what one lookahead's cost, since a small
    #: batch's step is overhead, not arithmetic.
    stackable = True

    def __init__(self, horizon: float, base: Any, price: float = DEFAULT_LIMIT_PRICE,
                 futures: int = 0, links: str = "true") -> None:
        if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
            raise UsageError(f"lookahead horizon must be a positive number of seconds, "
                             f"got {horizon!r}")
        if not (isinstance(price, (int, float)) and math.isfinite(price) and price >= 0):
            raise UsageError(f"lookahead price must be a non-negative number, got {price!r}")
        if (isinstance(futures, bool) or not isinstance(futures, (int, np.integer))
                or not 0 <= futures <= MAX_FUTURES):
            raise UsageError(f"lookahead futures must be an integer from 0 (clairvoyant) to "
                             f"{MAX_FUTURES}, got {futures!r}")
        if links not in LINK_KNOWLEDGE:
            raise UsageError(f"lookahead links must be one of {', '.join(LINK_KNOWLEDGE)} "
                             f"(acks: bursty links known from acknowledgements), got {links!r}")
        if links == "acks" and not futures:
            raise UsageError("lookahead links=acks needs sampled futures (futures=K, K >= 1): "
                             "the clairvoyant limit rolls out on the links' own future")
        if isinstance(base, Lookahead):
            raise UsageError("lookahead's base must be a decentralised rule, not a lookahead")
        if isinstance(base, str) or not callable(base):
            raise TypeError(f"lookahead's base must be a trigger policy (e.g. "
                            f"parse_policy('predictive:0.0025')), got {type(base).__name__}")
        self.horizon, self.base, self.price = float(horizon), base, float(price)
        self.futures, self.links = int(futures), str(links)
        self.hold = getattr(base, "hold", None)
        price_spec = "" if self.price == DEFAULT_LIMIT_PRICE else f",price={_num(self.price)}"
        futures_spec = f",futures={self.futures}" if self.futures else ""
        links_spec = ",links=acks" if self.links == "acks" else ""
        self.spec = (f"lookahead:{_num(self.horizon)}{price_spec}{futures_spec}{links_spec}:"
                     f"{getattr(base, 'spec', base)}")
        self.rollouts = 0
        self._at_send: np.ndarray | None = None   # per episode and agent, set by reset
        self._sends: np.ndarray | None = None
        # links=acks: each edge's probability of bad as its sender knows it, and the step
        # count it is up to date with (set by reset)
        self._belief: np.ndarray | None = None
        self._seen: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"Lookahead({self.spec!r})"

    def stack_key(self) -> tuple[Any, ...]:
        """What lookaheads must share to run as one batch: ``H``, ``K``, ``links``, the base."""
        return (Lookahead, self.hold, self.horizon, self.futures, self.links, type(self.base),
                getattr(self.base, "stackable", False))

    @classmethod
    def _stack(cls, policies: Any, repeats: int) -> Lookahead:
        """One lookahead applying ``policies[k]`` (its base and λ) to rows ``k·repeats …``.

        Raises:
            TypeError: the lookaheads differ in ``H`` or their bases cannot be stacked.
        """
        from etc_envs.baselines.triggers import stack_policies

        keys = {p.stack_key() for p in policies}
        if len(keys) != 1 or not next(iter(keys))[-1]:
            raise TypeError("lookaheads stack only with one H over bases of one stackable "
                            "class")
        new = copy.copy(policies[0])
        try:
            new.base = stack_policies([p.base for p in policies], repeats)
        except ValueError as exc:
            raise TypeError(str(exc)) from None
        new.price = np.repeat(np.array([p.price for p in policies], dtype=float), repeats)
        new.spec = "stack[" + "; ".join(p.spec for p in policies) + "]"
        new.rollouts, new._at_send, new._sends = 0, None, None
        new._belief = new._seen = None
        return new

    def cost(self, sim: Simulator) -> int:
        """Simulated steps (of the whole batch) one episode of ``sim`` costs.

        ``(n+2)·H/dt`` rollout steps per step, per sampled future, over the episode's steps.
        """
        return (sim.n + 2) * self._steps(sim) * max(1, self.futures) * int(sim.num_steps)

    def _steps(self, sim: Simulator) -> int:
        """The window's checks: ``H / dt``, at least one."""
        return max(1, round(self.horizon / sim.dt))

    def reset(self, sim: Simulator) -> None:
        """Reset the base rule (``reset(sim)`` when it has one) and the error records.

        Raises:
            ValueError: ``H`` is longer than the episode, one episode would cost more
                than :data:`MAX_ROLLOUT_STEPS` simulated steps (the estimate is in the
                message, with what to shorten), or ``links=acks`` on links that are not
                bursty or have a binding shared channel.
        """
        if self.horizon > sim.horizon + 1e-12:
            raise UsageError(f"lookahead H = {_num(self.horizon)} s is longer than the episode "
                             f"({_num(sim.horizon)} s); take H <= the horizon (the limit uses "
                             f"0.1 s)")
        cost = self.cost(sim)
        if cost > MAX_ROLLOUT_STEPS:
            raise UsageError(
                f"lookahead H = {_num(self.horizon)} s would simulate {cost:.3g} steps for one "
                f"episode of "
                f"{sim.num_steps} steps ({sim.n + 1} agents, (n+2)·H/dt = "
                f"{cost // int(sim.num_steps) // max(1, self.futures)} rollout steps per step"
                f"{f', {self.futures} futures' if self.futures else ''}); at most "
                f"{MAX_ROLLOUT_STEPS:.0e} are allowed (about an hour): shorten H, the horizon "
                f"or the futures, or take a smaller team")
        if self.links == "acks":
            if not sim.links.config.bursty:
                raise UsageError("lookahead links=acks needs bursty links (burst_enter > 0): "
                                 "on these links no state is hidden from the senders")
            if sim.links.channel.binds:
                raise UsageError("lookahead links=acks does not model a binding shared "
                                 "channel (its lost turns would read as fades); drop the "
                                 "capacity or links=acks")
            self._belief = np.zeros(sim.links.bad.shape)   # every edge starts good
            self._seen = np.array(sim.steps, dtype=np.int64)
        if hasattr(self.base, "reset"):
            self.base.reset(sim)
        self._at_send = np.zeros((sim.num_envs, sim.n + 1))
        self._sends = np.zeros((sim.num_envs, sim.n + 1))

    def _update_belief(self, sim: Simulator) -> None:
        """``links=acks``: bring each edge's belief up to this step.

        The last broadcasts' acknowledgements included; an episode reset since then starts
        its edges good again.
        """
        links, belief = sim.links, cast(np.ndarray, self._belief)   # (reset)
        steps = np.array(sim.steps, dtype=np.int64)
        restarted = steps < cast(np.ndarray, self._seen)
        belief = np.where(links.per_edge(restarted), 0.0, belief)
        seen = np.where(restarted, 0, cast(np.ndarray, self._seen))
        # the broadcasts of the last step, each conditioned on once (a second call in one step
        # only keeps the belief)
        sent = sim.sent_last_step & (steps > seen)[:, None]
        self._belief = links.bad_belief(belief, steps - seen, sent, sim.acknowledgements)
        self._seen = steps

    def __call__(self, sim: Simulator) -> np.ndarray:
        """The send mask ``(B, n+1)`` of this check; ``sim`` is left as it was."""
        if not getattr(sim, "twin", False):
            raise UsageError("lookahead needs the ideal-communication twin (comm_error): build "
                             "the simulator with twin=True (evaluate does)")
        if self._sends is None or self._sends.shape != (sim.num_envs, sim.n + 1):
            self.reset(sim)
        if self.links == "acks":
            self._update_belief(sim)
        steps = self._steps(sim)
        err = np.array(sim.sampling_error_norm())
        decided = np.array(self.base(sim), dtype=bool)
        # the error at which each agent broadcasts, on average so far (the terminal cost's
        # scale); 0 (no terminal cost) for an agent that has not broadcast yet
        sends, at_send = cast(np.ndarray, self._sends), cast(np.ndarray, self._at_send)  # (reset)
        level = np.where(sends > 0, at_send / np.maximum(sends, 1), np.inf)
        snap, base_now = sim.snapshot(), copy.deepcopy(self.base)
        try:
            cost = self._cost(sim, snap, base_now, decided, steps, level)
            for agent in range(sim.n + 1):
                trial = decided.copy()
                trial[:, agent] = ~trial[:, agent]
                other = self._cost(sim, snap, base_now, trial, steps, level)
                better = other < cost
                decided[better, agent] = trial[better, agent]
                cost = np.where(better, other, cost)
        finally:
            sim.restore(snap)
        self._at_send += np.where(decided, err, 0.0)
        self._sends += decided
        return decided

    def _cost(self, sim: Simulator, snap: Any, base: Any, first: np.ndarray,
              steps: int, level: np.ndarray) -> np.ndarray:
        """``J`` per episode from ``snap``, summed over the futures (clairvoyant: the one)."""
        if not self.futures:
            return self._window(sim, snap, base, first, steps, level, None)
        total = np.zeros(sim.num_envs)
        for k in range(self.futures):
            total += self._window(sim, snap, base, first, steps, level, k)
        return total

    def _window(self, sim: Simulator, snap: Any, base: Any, first: np.ndarray,
                steps: int, level: np.ndarray, future: int | None) -> np.ndarray:
        """``J`` per episode of ``steps`` checks from ``snap``: ``first`` now, base after.

        On the episode's own future (``future=None``) or on sampled future ``future``.
        """
        sim.restore(snap)
        if future is not None:
            sim.sample_future(future)
            if self.links == "acks":   # the links' present as the senders know it
                sim.links.draw_bad(cast(np.ndarray, self._belief), sim.rng)
        base = copy.deepcopy(base)
        cost = np.zeros(sim.num_envs)
        scale = sim.dt / sim.length_scale
        weight = self.price / (sim.n + 1)
        send = first
        with np.errstate(all="ignore"):
            for k in range(steps):
                res = sim.step(send)
                cost += res.comm_error * scale + weight * res.sent.sum(axis=1)
                if k + 1 < steps:
                    send = base(sim)
            # the broadcast each agent owes at the window's end: its error over the error it
            # broadcasts at (without it, an early broadcast is free whenever the base would
            # broadcast inside the window anyway, and the rollout floods the links)
            owed = np.array(sim.sampling_error_norm()) / level
            cost += weight * np.minimum(owed, 1.0).sum(axis=1)
        self.rollouts += 1
        return np.where(np.isfinite(cost), cost, np.inf)

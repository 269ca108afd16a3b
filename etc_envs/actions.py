"""What an agent's action means: a broadcast decision, or a multiplier on a base rule's threshold.

Two action kinds, one per :class:`~etc_envs.task.TaskSpec`:

- ``"binary"`` (the default): ``0`` holds, ``1`` broadcasts.
- ``"threshold"`` (a residual on a tuned rule): agent ``i``'s action ``a_i ∈ [−1, 1]``
  scales the base rule's threshold by ``m_i = R^{a_i}`` (``R`` = :attr:`Action.range`), and
  the agent broadcasts when ``‖e_i‖ ≥ m_i·c_i(t)``. **Action 0 is the base rule exactly**
  (``m = 1.0`` and ``c·1.0 == c`` in floating point), so a policy starts at the tuned rule and
  is judged by whether it improves on it; it cannot stop broadcasting, since its threshold is
  at most ``R`` times the rule's.

The base rule is a :class:`ThresholdRule`: ``‖e_i‖ ≥ σ‖z_i‖ + c`` for followers and
``‖e_L‖ ≥ c_L`` for the leader, which covers ``predictive:Δ[,leader=C]`` (σ = 0, on the
first-order hold) and ``mixed:σ,c0[,leader=C]`` (:meth:`etc_envs.baselines.Predictive.rule`,
:meth:`etc_envs.baselines.MixedThreshold.rule`); with a repeat request (``wait``, ``share``:
:func:`retries_due`) it is ``resend:Δ,R[,share=Q]``, whose retries the action leaves as they
are (it scales the threshold only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from etc_envs.checks import Choice, UsageError, integer, known_fields, real, short
from etc_envs.sim.links import Hold

if TYPE_CHECKING:
    from etc_envs.sim.core import Simulator

__all__ = ["ACTION_KINDS", "ActionKind", "ThresholdRule", "Action", "error_norm",
           "retries_due", "MIN_ACTION_RANGE", "MAX_ACTION_RANGE"]



class ActionKind(Choice):
    """What an agent's action means (:class:`Action`): the action kind of a task.

    ``BINARY`` (``"binary"``, the default): 0 holds, 1 broadcasts. ``THRESHOLD``
    (``"threshold"``): a multiplier ``R^a`` on a base rule's threshold. A str enum, so
    ``ActionKind.THRESHOLD == "threshold"``; settings store :attr:`value`.
    """

    BINARY = "binary"
    THRESHOLD = "threshold"

    @classmethod
    def parse(cls, value: Any, what: str = "action kind") -> ActionKind:
        """The action kind ``value`` names (an ActionKind, ``"binary"`` or ``"threshold"``).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


#: The action kinds' strings (kept for compatibility: :class:`ActionKind` is the type).
ACTION_KINDS: tuple[str, ...] = ActionKind.values()


def error_norm(sim: Simulator) -> np.ndarray:
    """``‖e_i‖`` per agent ``(B, n+1)``, from the simulator's per-step cache when it has one."""
    cached = getattr(sim, "sampling_error_norm", None)
    if cached is not None:
        return cached()
    return np.linalg.norm(sim.sampling_error(), axis=-1)


def retries_due(sim: Simulator, wait: Any, share: Any) -> np.ndarray:
    """The agents whose repeat request is due now, ``(B, n+1)`` bool.

    An agent retries when fewer than a share ``share`` of its last broadcast's listeners got
    it (``sim.delivery < share``) and ``wait`` checks have passed since that broadcast.
    ``wait`` and ``share`` are numbers or per-environment columns ``(B, 1)``. On links that
    lose nothing no retry is ever due (and nothing is read).
    """
    due = np.zeros((sim.num_envs, sim.n + 1), dtype=bool)
    if not sim.links.copies:
        return due
    missed = sim.delivery < share
    if missed.any():
        since = sim.steps[:, None] - sim.last_event_step   # checks since that broadcast
        np.logical_and(missed, since >= wait, out=due)
    return due


#: The action range ``R`` allowed (the multiplier ``R^a`` spans ``[1/R, R]``).
MIN_ACTION_RANGE, MAX_ACTION_RANGE = 1.01, 1e6


@known_fields
@dataclass(frozen=True)
class ThresholdRule:
    """A send-on-delta rule: followers at ``‖e_i‖ ≥ σ‖z_i‖ + level``, the leader at its own.

    The leader broadcasts at ``‖e_L‖ ≥ leader``.

    Attributes:
        level: the followers' absolute threshold (scenario units), > 0.
        leader: the leader's threshold, > 0.
        sigma: the followers' relative part σ ≥ 0 (``z_i`` their local disagreement).
        hold: the link hold the rule was tuned on (``"first_order"`` for ``predictive``).
        spec: the policy SPEC the rule came from (for reports).
        wait: a repeat request (``resend``): an agent also broadcasts ``wait`` checks after
            a broadcast fewer than a share ``share`` of its listeners got
            (:func:`retries_due`); ``None``: none. Not in the repr: ``spec`` names it.
        share: the repeat request's share, in ``(0, 1]``.
    """

    level: float
    leader: float
    sigma: float = 0.0
    hold: str | None = None
    spec: str = ""
    wait: int | None = field(default=None, repr=False)
    share: float = field(default=1.0, repr=False)

    def __post_init__(self) -> None:
        for name in ("level", "leader"):
            object.__setattr__(self, name, real(getattr(self, name), name, minimum=0.0,
                                                open_min=True))
        object.__setattr__(self, "sigma", real(self.sigma, "sigma", minimum=0.0))
        if self.hold is not None:
            object.__setattr__(self, "hold", Hold.parse(self.hold, "hold (or None)").value)
        if self.wait is not None:
            object.__setattr__(self, "wait", integer(self.wait, "wait", minimum=1))
        object.__setattr__(self, "share", real(self.share, "share", minimum=0.0, maximum=1.0,
                                               open_min=True))

    def thresholds(self, sim: Simulator) -> np.ndarray:
        """Each agent's threshold now, ``(B, n+1)`` (the leader in column 0)."""
        out = np.empty((sim.num_envs, sim.n + 1))
        out[:, 0] = self.leader
        if self.sigma:
            z = np.linalg.norm(sim.local_disagreement(), axis=-1)
            with np.errstate(over="ignore"):
                out[:, 1:] = self.sigma * z + self.level
        else:
            out[:, 1:] = self.level
        return out

    def send(self, sim: Simulator, multipliers: np.ndarray | float = 1.0) -> np.ndarray:
        """The rule's send mask with each threshold scaled by ``multipliers`` (``(B, n+1)``).

        With a repeat request the due retries are added, whatever the multipliers.
        """
        send = error_norm(sim) >= self.thresholds(sim) * multipliers
        if self.wait is not None:
            send |= retries_due(sim, self.wait, self.share)
        return send


@known_fields
@dataclass(frozen=True)
class Action:
    """The action kind of a task and, for ``"threshold"``, its base rule and range.

    Attributes:
        kind: ``"binary"`` or ``"threshold"`` (an :class:`ActionKind`, stored as its str).
        base: the :class:`ThresholdRule` a threshold action scales (required for it).
        range: ``R > 1``: the multiplier ``R^a`` spans ``[1/R, R]``.
    """

    kind: str = ActionKind.BINARY.value
    base: ThresholdRule | None = None
    range: float = 4.0

    def __post_init__(self) -> None:
        # the plain str: a task's repr and the policy zip's metadata hold it
        object.__setattr__(self, "kind", ActionKind.parse(self.kind).value)
        # R^a spans [1/R, R]: below 1.01 the action moves the threshold by under 1 %, which
        # is no action; above 1e6 the threshold leaves any scale the rule was tuned at
        object.__setattr__(self, "range", real(self.range, "action range",
                                               minimum=MIN_ACTION_RANGE,
                                               maximum=MAX_ACTION_RANGE))
        if self.kind == ActionKind.THRESHOLD and not isinstance(self.base, ThresholdRule):
            raise UsageError("a threshold action needs a base rule (a ThresholdRule, e.g. "
                             "baselines.Predictive(delta).rule()), got "
                             f"{short(self.base)}")
        if self.kind == ActionKind.BINARY and self.base is not None:
            raise UsageError("a binary action takes no base rule")

    @property
    def continuous(self) -> bool:
        """Whether actions are real numbers (``"threshold"``)."""
        return self.kind == "threshold"   # the stored str (read every step)

    def multipliers(self, actions: np.ndarray) -> np.ndarray:
        """``R^a`` for actions clipped to ``[−1, 1]`` (NaN counts as 0: the base rule)."""
        a = np.nan_to_num(np.asarray(actions, dtype=float), nan=0.0)
        return np.exp(np.clip(a, -1.0, 1.0) * math.log(self.range))

    def send_mask(self, sim: Simulator, actions: Any) -> np.ndarray:
        """The ``(B, n+1)`` send mask of ``actions`` (already of that shape).

        Raises:
            ValueError: binary actions other than 0/1, or threshold actions that are not
                finite numbers (NaN would otherwise compare as "hold").
        """
        a = np.asarray(actions)
        if not self.continuous:
            if a.dtype.kind not in "biuf":   # 1+0j == 1, "1" is not a number
                raise UsageError(f"actions must be 0 (hold) or 1 (broadcast) as integers, got "
                                 f"dtype {a.dtype}")
            if not ((a == 0) | (a == 1)).all():  # np.isin costs ~50 µs on 11 entries
                raise UsageError("actions must be 0 (hold) or 1 (broadcast)")
            return a.astype(bool)
        if a.dtype.kind not in "fiu":   # not bool, complex, strings or objects
            raise UsageError(f"threshold actions must be numbers, got dtype {a.dtype}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():   # NaN would compare as "hold"
            bad = tuple(np.argwhere(~np.isfinite(a))[0].tolist())
            where = f"environment {bad[0]}, agent {bad[-1]}" if a.ndim > 1 else f"agent {bad[-1]}"
            raise UsageError(f"threshold actions must be finite numbers, got {float(a[bad])} "
                             f"({where})")
        assert self.base is not None
        return self.base.send(sim, self.multipliers(a))

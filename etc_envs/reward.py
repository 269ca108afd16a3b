"""The reward of the RL task: an error cost plus the price of broadcasts.

:class:`Reward` is frozen and validated once; it owns the communication price λ, the
*objective* (what the error term measures) and the *mode* (team or local), and computes a
step's per-agent rewards from the simulator (:meth:`Reward.compute`). Every adapter and the
rollouts use it, so the formula is written once, here:

* ``"tracking"``: ``E = ‖δ‖_F``, the paper's disagreement ``δ = X − 1 ⊗ x_L``;
* ``"excess"``: ``E = ‖δ‖_F − ‖δ_ideal‖_F``, the part of it the ideal-communication twin
  does not have (same optimum as ``tracking``, far less variance: the control law's lag
  cancels);
* ``"fidelity"``: ``E = ‖X − X_ideal‖_F``, the deviation from the twin (the benchmark's
  ``comm_error``).

``team``: every agent gets ``−(E/ℓ)·dt − λ·(broadcasts this step)/(n+1)``, so an episode's
return over its length is ``≈ −mean(E)/ℓ − λ·events_per_agent_per_s`` (right-endpoint sums
against the trapezoid means of ``evaluate``): λ is the slope of the trade-off on the Pareto
plot. ``local``: follower i gets ``−(E_i/ℓ)·dt − λ·send_i`` with its own share
(``‖x_i − x_L‖``, ``‖x_i − x_L‖ − ‖x_i^ideal − x_L‖`` or ``‖x_i − x_i^ideal‖``); the
leader gets the mean of the robots that hear it in place of its own. In a diverged
environment the error is capped at ``DIVERGENCE_LIMIT·ℓ`` (NaN counts as the cap), so
rewards stay finite. ``excess`` and ``fidelity`` need the twin
(:attr:`Reward.needs_twin`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from etc_envs.checks import Choice, known_fields, real
from etc_envs.sim.core import DIVERGENCE_LIMIT

if TYPE_CHECKING:
    from etc_envs.sim.core import Simulator, StepResult

__all__ = ["Reward", "RewardMode", "Objective", "OBJECTIVES", "MAX_PRICE", "check_price",
           "check_objective", "check_reward_mode"]



class RewardMode(Choice):
    """Who a step's reward is for: the team, or each agent.

    ``TEAM`` (``"team"``): shared by every agent. ``LOCAL`` (``"local"``): each agent's own
    error and own broadcasts. A str enum; settings store :attr:`value`.
    """

    TEAM = "team"
    LOCAL = "local"

    @classmethod
    def parse(cls, value: Any, what: str = "reward") -> RewardMode:
        """The reward mode ``value`` names (a RewardMode, ``"team"`` or ``"local"``).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


class Objective(Choice):
    """What the error term of the reward measures (see the module docstring).

    ``TRACKING`` (``"tracking"``): ``‖δ‖_F``. ``EXCESS`` (``"excess"``):
    ``‖δ‖_F − ‖δ_ideal‖_F``. ``FIDELITY`` (``"fidelity"``): ``‖X − X_ideal‖_F``. A str enum;
    settings store :attr:`value`.
    """

    TRACKING = "tracking"
    EXCESS = "excess"
    FIDELITY = "fidelity"

    @classmethod
    def parse(cls, value: Any, what: str = "objective") -> Objective:
        """The objective ``value`` names (an Objective or one of :meth:`values`).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


#: The objectives' strings (kept for compatibility: :class:`Objective` is the type).
OBJECTIVES: tuple[str, ...] = Objective.values()
#: Largest accepted broadcast price λ: a bound on the reward scale, so returns of long
#: episodes stay in a range where float32 buffers (SB3) and summaries keep their precision.
MAX_PRICE = 1e6


def check_reward_mode(mode: Any) -> str:
    """``mode`` as its plain str (kept for compatibility: :meth:`RewardMode.parse`)."""
    return RewardMode.parse(mode).value


def check_objective(objective: Any) -> str:
    """``objective`` as its plain str (kept for compatibility: :meth:`Objective.parse`)."""
    return Objective.parse(objective).value


def check_price(price: float) -> float:
    """λ as a float; ``ValueError`` unless finite and in ``[0, MAX_PRICE]``.

    Raises:
        TypeError: ``price`` is not a real number.
        ValueError: ``price`` is negative, not finite or above :data:`MAX_PRICE`.
    """
    return real(price, "price", minimum=0.0, maximum=MAX_PRICE) + 0.0   # -0.0 is 0.0


@known_fields
@dataclass(frozen=True)
class Reward:
    """A step's reward: ``−(error/ℓ)·dt − λ·broadcasts`` (see the module docstring).

    Attributes:
        price: λ ≥ 0, the price of one broadcast.
        objective: ``"tracking"``, ``"excess"`` or ``"fidelity"`` (an :class:`Objective`,
            stored as its str).
        mode: ``"team"`` (shared) or ``"local"`` (own error and own broadcasts; a
            :class:`RewardMode`, stored as its str).
    """

    price: float = 0.01
    objective: str = Objective.TRACKING.value
    mode: str = RewardMode.TEAM.value

    def __post_init__(self) -> None:
        object.__setattr__(self, "price", check_price(self.price))
        # the plain str: a task's repr and the environments' metadata hold it
        object.__setattr__(self, "objective", Objective.parse(self.objective).value)
        object.__setattr__(self, "mode", RewardMode.parse(self.mode).value)

    @property
    def needs_twin(self) -> bool:
        """Whether the error term needs the ideal-communication twin."""
        return self.objective != "tracking"   # the stored str (read every step)

    def compute(self, sim: Simulator, result: StepResult) -> np.ndarray:
        """Per-agent rewards ``(B, n+1)`` of the step that produced ``result``.

        Raises:
            RuntimeError: the objective needs the twin and ``sim`` runs without it.
        """
        if self.needs_twin and not sim.twin:
            raise RuntimeError(f"objective {self.objective!r} needs the ideal-communication "
                               "twin: build the simulator with twin=True")
        params = sim.params
        scale = params.dt / params.length_scale
        price = self.price
        if self.mode == "team":   # the stored str (an enum compare costs ~50 ns a step)
            if self.objective == "tracking":
                err = result.disagreement
            elif self.objective == "excess":
                err = result.disagreement - result.ideal_disagreement
            else:   # fidelity needs the twin (needs_twin): the step has comm_error
                err = cast(np.ndarray, result.comm_error)
            n1 = sim.n + 1
            # the agents' mean as np.mean computes it (sum, then divide), without its
            # overhead; the sum of 0/1 floats is the (exact) count of senders
            count = np.add.reduce(result.sent, axis=1)
            if sim.any_diverged:
                err = _capped(err, params.length_scale)
            elif err.shape[0] == 1:   # one team: the same float64 arithmetic on scalars
                r0 = -(float(err[0]) * scale + price * (int(count[0]) / n1))
                out = np.empty((1, n1))
                out.fill(r0)
                return out
            r = -(err * scale + price * (count / n1))
            return np.repeat(r[:, None], n1, axis=1)
        sent = result.sent.astype(float)
        if self.objective == "tracking":
            per = sim.follower_disagreement()
        else:
            ideal = sim.x_ideal
            if self.objective == "excess":
                lead = sim.leader_position()[:, None, :]
                per = sim.follower_disagreement() - np.linalg.norm(ideal - lead, axis=-1)
            else:
                per = np.linalg.norm(sim.x - ideal, axis=-1)
        if sim.any_diverged:
            per = _capped(per, params.length_scale)
        per = per * scale
        access = sim.topology.leader_access
        leader = (per * access).sum(axis=1) / access.sum()
        return -(np.concatenate([leader[:, None], per], axis=1) + price * sent)


def _capped(err: np.ndarray, length_scale: float) -> np.ndarray:
    """Error terms capped at ``±DIVERGENCE_LIMIT·ℓ`` (NaN as the cap): finite rewards."""
    limit = DIVERGENCE_LIMIT * length_scale
    return np.clip(np.nan_to_num(err, nan=limit, posinf=limit, neginf=-limit), -limit, limit)

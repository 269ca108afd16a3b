"""Analytic trigger policies with one batched interface.

A trigger policy maps the simulator's current state to a send mask ``(B, n+1)`` (column 0:
the leader). Every rule below uses only what each agent knows locally (its own sampling
error, its own broadcast clock, the broadcasts it receives), so they run decentralised.

Sources of the rules (``z_i`` is robot i's local disagreement of broadcast values,
:meth:`etc_envs.sim.core.Simulator.local_disagreement`):

* :class:`PaperETC`: ``‖e_i‖ ≥ c0 + c1·e^{−rate·t}``, the paper's trigger and the
  time-dependent threshold of Seyboth, Dimarogonas and Johansson, "Event-based broadcasting
  for multi-agent average consensus", Automatica 49(1), 2013.
* :class:`RelativeThreshold`: ``‖e_i‖ > σ‖z_i‖``, Dimarogonas, Frazzoli and Johansson,
  "Distributed event-triggered control for multi-agent systems", IEEE TAC 57(5), 2012.
* :class:`MixedThreshold`: ``‖e_i‖ ≥ σ‖z_i‖ + c0``, the mixed relative/absolute rule of
  Donkers and Heemels, "Output-based event-triggered control with guaranteed L∞-gain and
  improved and decentralized event-triggering", IEEE TAC 57(6), 2012 (in consensus:
  Nowzari, Garcia and Cortés, "Event-triggered communication and control of networked
  systems for multi-agent consensus", Automatica 105, 2019).
* :class:`DynamicTrigger`: Girard, "Dynamic triggering mechanisms for event-triggered
  control", IEEE TAC 60(7), 2015; for multi-agent systems Yi, Liu, Dimarogonas and
  Johansson, "Dynamic event-triggered and self-triggered control for multi-agent systems",
  IEEE TAC 64(8), 2019.
* :class:`Predictive`: send-on-delta with a linear predictor, Suh, "Send-on-delta sensor data
  transmission with a linear predictor", Sensors 7(4), 2007 (send-on-delta: Miśkowicz,
  Sensors 6(1), 2006).
* :class:`FilteredPredictive`: the same send-on-delta on a first-order low-pass filtered
  measurement, with an optional hysteresis band (a Schmitt trigger): the classical remedies
  for a level crossing that fires on sensing noise. Opt-in: it is not one of the
  default tuned families.
* :class:`Periodic` (time-triggered) and :class:`Always` are the classical references; in
  consensus, periodic sampling can beat level-triggered ETC (Meister et al., Nonlinear
  Analysis: Hybrid Systems, 2024; Antunes and Hespanha, 2023).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from etc_envs.actions import ThresholdRule
from etc_envs.actions import error_norm as _error_norm
from etc_envs.analysis import ExponentialThreshold
from etc_envs.checks import UsageError
from etc_envs.sim.core import Simulator

__all__ = ["TriggerPolicy", "PaperETC", "Periodic", "Always", "RelativeThreshold", "RandomSkip",
           "MixedThreshold", "DynamicTrigger", "Predictive", "FilteredPredictive",
           "stack_policies"]


def _col(value: float | np.ndarray) -> float | np.ndarray:
    """A parameter to broadcast against ``(B, k)``: a scalar as is, ``(B,)`` as ``(B, 1)``."""
    return value[:, None] if isinstance(value, np.ndarray) else value


def _num(value: float) -> str:
    """Shortest text that parses back to the same float (so a spec rebuilds its policy)."""
    return repr(float(value))


class TriggerPolicy:
    """Base class of batched trigger policies: ``policy(sim) -> (B, n+1) bool``."""

    #: A short spec string that rebuilds the policy (see :func:`etc_envs.baselines.parse_policy`).
    spec: str = ""
    #: The link hold the rule is designed for (``None``: whatever the scenario has);
    #: :func:`etc_envs.experiments.metrics.evaluate` switches the scenario's links to it.
    hold: str | None = None

    def reset(self, sim: Simulator, indices: np.ndarray | None = None) -> None:
        """Called after the simulator resets ``indices`` (all when ``None``)."""

    def __call__(self, sim: Simulator) -> np.ndarray:
        """The send mask for the simulator's current step."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec!r})"

    #: Numeric parameters that :func:`stack_policies` turns into per-environment arrays.
    _array_params: tuple[str, ...] = ()
    #: Whether :func:`stack_policies` can batch policies of this class.
    stackable: bool = True

    @classmethod
    def _stack(cls, policies: Sequence[TriggerPolicy], repeats: int) -> TriggerPolicy:
        """One policy of this class applying ``policies[k]`` to rows ``k·repeats …``."""
        if not cls.stackable:
            raise TypeError(f"{cls.__name__} policies cannot be stacked")
        new = copy.copy(policies[0])
        for name in cls._array_params:
            values = [getattr(p, name) for p in policies]
            if all(v is None for v in values):
                continue
            if any(v is None for v in values):
                raise UsageError(f"cannot stack {cls.__name__} policies where only some "
                                 f"leave {name} to the scenario")
            setattr(new, name, np.repeat(np.asarray(values, dtype=float), repeats))
        new.spec = "stack[" + "; ".join(p.spec for p in policies) + "]"
        return new


def stack_policies(policies: Sequence[TriggerPolicy], repeats: int) -> TriggerPolicy:
    """One batched policy for a simulator of ``len(policies)·repeats`` environments.

    Environments ``k·repeats … (k+1)·repeats − 1`` follow ``policies[k]``: the parameters
    become per-environment arrays, so a whole sweep of one family runs as one batch (with
    ``Simulator(repeats=len(policies))`` every block sees the same episodes). Row for row the
    decisions are those of the separate policies.

    Raises:
        ValueError: the policies are not all of one class, or the class cannot be stacked
            (learned policies).
    """
    if not policies:
        raise UsageError("nothing to stack")
    cls = type(policies[0])
    if any(type(p) is not cls for p in policies):
        raise UsageError("stack_policies needs policies of one class")
    try:
        return cls._stack(policies, int(repeats))
    except TypeError as exc:
        raise UsageError(str(exc)) from None


class PaperETC(TriggerPolicy):
    """The paper's event trigger: agent i broadcasts when ``‖e_i(t)‖ ≥ g(t)``, leader included.

    ``g(t) = c0 + c1·exp(−rate·t)``; each parameter left ``None`` takes the scenario's value
    (``sim.threshold``, whose rate is ``−μ(A)`` of the scenario's graph). With ``leader=C``
    the leader broadcasts when ``‖e_L‖ ≥ C`` instead (its own constant threshold: a leader
    error moves every follower, so it may pay to keep it smaller).

    Args:
        c0: constant part of ``g``.
        c1: decaying part of ``g``.
        rate: decay rate of ``g`` (1/s).
        leader: the leader's constant threshold (``None``: ``g(t)`` like the followers).
    """

    def __init__(self, c0: float | None = None, c1: float | None = None,
                 rate: float | None = None, leader: float | None = None) -> None:
        self.params = {"c0": c0, "c1": c1, "rate": rate}
        for key, value in self.params.items():
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise UsageError(f"etc parameter {key} must be a non-negative number, got {value}")
        self.leader = _check_leader(leader)
        given = ",".join(f"{k}={_num(v)}" for k, v in self.params.items() if v is not None)
        if self.leader is not None:
            given = ",".join(filter(None, [given, f"leader={_num(self.leader)}"]))
        self.spec = f"etc:{given}" if given else "etc"
        # (the scenario's threshold, and this policy's: an ExponentialThreshold, or a stacked
        # policy's per-environment (c0, c1, rate) arrays)
        self._cache: tuple[ExponentialThreshold, Any] | None = None
        # validate now; a parameter left to the scenario is probed with 1 (scenario rates are
        # always > 0, so c0 = 0 with the scenario's rate is rejected here as it would be later)
        probe = {k: 1.0 if v is None else v for k, v in self.params.items()}
        ExponentialThreshold(**probe)

    def threshold_for(self, sim: Simulator) -> ExponentialThreshold:
        """The threshold this trigger uses on ``sim``'s scenario."""
        base = sim.threshold
        if self._cache is None or self._cache[0] is not base:
            fields = {k: (getattr(base, k) if v is None else v) for k, v in self.params.items()}
            self._cache = (base, ExponentialThreshold(**fields))
        return self._cache[1]

    _stacked: list[dict[str, float | None]] | None = None
    _repeats: int = 1
    #: per-environment leader thresholds of a stacked policy (NaN: g(t)), or None
    _stacked_leader: np.ndarray | None = None

    @classmethod
    def _stack(cls, policies: Sequence[TriggerPolicy], repeats: int) -> TriggerPolicy:
        etcs = cast("Sequence[PaperETC]", policies)   # (stack_policies: all of this class)
        new = copy.copy(etcs[0])
        new._stacked = [dict(p.params) for p in etcs]
        new._repeats = repeats
        new._cache = None
        leaders = [p.leader for p in etcs]
        new._stacked_leader = None if all(v is None for v in leaders) else np.repeat(
            np.array([np.nan if v is None else v for v in leaders], dtype=float), repeats)
        new.spec = "stack[" + "; ".join(p.spec for p in policies) + "]"
        return new

    def _stacked_threshold(self, sim: Simulator) -> np.ndarray:
        """``g(t)`` per environment of a stacked policy (parameters left ``None``: scenario)."""
        base = sim.threshold
        if self._cache is None or self._cache[0] is not base:
            arrays = []
            for key in ("c0", "c1", "rate"):
                vals = [getattr(base, key) if p[key] is None else p[key]
                        for p in self._stacked or []]
                arrays.append(np.repeat(np.asarray(vals, dtype=float), self._repeats))
            for fields in self._stacked or []:  # each set must be a valid threshold
                ExponentialThreshold(**{k: getattr(base, k) if v is None else v
                                        for k, v in fields.items()})
            self._cache = (base, tuple(arrays))
        c0, c1, rate = self._cache[1]
        with np.errstate(over="ignore"):
            return c0 + c1 * np.exp(-rate * sim.t)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        err = _error_norm(sim)
        if self._stacked is not None:
            send = err >= self._stacked_threshold(sim)[:, None]
            if self._stacked_leader is not None:
                own = ~np.isnan(self._stacked_leader)
                send[own, 0] = err[own, 0] >= self._stacked_leader[own]
            return send
        send = err >= np.asarray(self.threshold_for(sim)(sim.t))[:, None]
        if self.leader is not None:
            send[:, 0] = err[:, 0] >= self.leader
        return send


class Periodic(TriggerPolicy):
    """Every agent broadcasts once every ``period`` seconds (rounded to whole steps).

    Args:
        period: the followers' period (s).
        leader: the leader's own period (s; ``None``: ``period``).
    """

    def __init__(self, period: float, leader: float | None = None) -> None:
        if not (np.isfinite(period) and period > 0):
            raise UsageError(f"period must be a positive number of seconds, got {period}")
        self.period = float(period)
        self.leader = _check_leader(leader, "leader period")
        self.leader_period = self.period if self.leader is None else self.leader
        self.spec = f"periodic:{_num(period)}{_leader_spec(self.leader)}"

    _array_params = ("period", "leader_period")

    @staticmethod
    def _every(period: float | np.ndarray, dt: float) -> float | np.ndarray:
        """Whole steps between broadcasts (at least 1; a huge period: never due)."""
        steps = period / dt  # may be inf for a huge period
        if isinstance(steps, np.ndarray):
            return np.where(steps < 2.0**62, np.maximum(1.0, np.rint(steps)), 2.0**62)
        return max(1, int(round(steps))) if steps < 2.0**62 else 2**62

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        since = np.rint((sim.t[:, None] - sim.last_event) / sim.dt)
        send = since >= _col(self._every(self.period, sim.dt))
        send[:, 0] = since[:, 0] >= self._every(self.leader_period, sim.dt)
        return send


class Always(TriggerPolicy):
    """Every agent broadcasts at every step (time-triggered at the check period ``dt``)."""

    spec = "always"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        return np.ones((sim.num_envs, sim.n + 1), dtype=bool)


def _leader_sends(sim: Simulator, err: np.ndarray, leader: float | None) -> np.ndarray:
    """The leader's rule of the relative-type triggers: ``‖e_L‖ ≥ leader`` (``None``: g(t))."""
    g = sim.threshold_value() if leader is None else leader
    return err[:, 0] >= g


def _check_leader(leader: float | None, what: str = "leader threshold") -> float | None:
    if leader is None:
        return None
    if not (np.isfinite(leader) and leader > 0):
        raise UsageError(f"{what} must be a positive number, got {leader}")
    return float(leader)


def _leader_spec(leader: float | None) -> str:
    return "" if leader is None else f",leader={_num(leader)}"


class RelativeThreshold(TriggerPolicy):
    """Relative trigger: follower i broadcasts when ``‖e_i‖ > σ‖z_i‖``.

    ``z_i = Σ_j w_ij (x̂_i − x̂_j) + α m_i (x̂_i − x̂_L)`` is the robot's local disagreement of
    broadcast values (``= −u_i``). The leader has no neighbours to compare with, so it uses
    ``‖e_L‖ ≥ leader`` (default: the scenario's paper threshold ``g(t)``).

    Args:
        sigma: σ > 0.
        leader: the leader's constant threshold (``None``: ``g(t)``).
    """

    def __init__(self, sigma: float, leader: float | None = None) -> None:
        if not (np.isfinite(sigma) and sigma > 0):
            raise UsageError(f"sigma must be a positive number, got {sigma}")
        self.sigma = float(sigma)
        self.leader = _check_leader(leader)
        self.spec = f"relative:{_num(sigma)}{_leader_spec(self.leader)}"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        err = _error_norm(sim)
        z = np.linalg.norm(sim.local_disagreement(), axis=-1)
        send = np.empty_like(err, dtype=bool)
        send[:, 0] = _leader_sends(sim, err, self.leader)
        with np.errstate(over="ignore"):  # a huge σ: σ‖z‖ = inf, never sends
            send[:, 1:] = err[:, 1:] > _col(self.sigma) * z
        return send

    _array_params = ("sigma", "leader")


class MixedThreshold(TriggerPolicy):
    """Mixed relative/absolute trigger: agent i broadcasts when ``‖e_i‖ ≥ σ‖z_i‖ + c0``.

    The absolute part ``c0 > 0`` keeps inter-event times away from zero near consensus, where
    a purely relative rule fires ever more often. The leader has ``z_L = 0``: it broadcasts
    when ``‖e_L‖ ≥ leader`` (default ``c0``).

    Args:
        sigma: σ ≥ 0.
        c0: absolute part (scenario units), > 0.
        leader: the leader's constant threshold (``None``: ``c0``).
    """

    def __init__(self, sigma: float, c0: float, leader: float | None = None) -> None:
        if not (np.isfinite(sigma) and sigma >= 0):
            raise UsageError(f"mixed sigma must be a non-negative number, got {sigma}")
        if not (np.isfinite(c0) and c0 > 0):
            raise UsageError(f"mixed c0 must be a positive number, got {c0}")
        self.sigma, self.c0 = float(sigma), float(c0)
        self.leader = _check_leader(leader)
        self.leader_c0 = self.c0 if self.leader is None else self.leader
        self.spec = f"mixed:{_num(sigma)},{_num(c0)}{_leader_spec(self.leader)}"

    def rule(self) -> ThresholdRule:
        """The rule as the base of a threshold action (:mod:`etc_envs.actions`)."""
        return ThresholdRule(self.c0, self.leader_c0, self.sigma, self.hold, self.spec)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        err = _error_norm(sim)
        z = np.linalg.norm(sim.local_disagreement(), axis=-1)
        send = np.empty_like(err, dtype=bool)
        send[:, 0] = err[:, 0] >= self.leader_c0
        with np.errstate(over="ignore"):
            send[:, 1:] = err[:, 1:] >= _col(self.sigma) * z + _col(self.c0)
        return send

    _array_params = ("sigma", "c0", "leader_c0")


class DynamicTrigger(TriggerPolicy):
    """Girard's dynamic trigger with an internal variable ``η_i ≥ 0`` per follower.

    ``η̇_i = −β η_i + σ‖z_i‖² − ‖e_i‖²`` (integrated with forward Euler every ``dt``, from
    ``η_i(0) = 0``, after the step's broadcasts reset ``e_i``), and robot i broadcasts when
    ``θ (‖e_i‖² − σ‖z_i‖²) ≥ η_i``. σ multiplies *squared* norms: with ``θ → ∞`` the rule is
    the static ``‖e_i‖ ≥ √σ‖z_i‖``, the relative trigger with ``√σ``; a finite θ lets
    ``η_i`` bank the slack of the static rule so robots wait longer. The leader has no
    ``z``: it uses ``‖e_L‖ ≥ leader`` (default: the scenario's ``g(t)``). ``η`` restarts for
    every environment whose step count is 0 (a fresh episode, auto-resets included).

    Args:
        sigma: σ > 0.
        beta: decay β > 0 (1/s).
        theta: θ > 0.
        leader: the leader's constant threshold (``None``: ``g(t)``).
    """

    def __init__(self, sigma: float, beta: float, theta: float,
                 leader: float | None = None) -> None:
        for name, value in (("sigma", sigma), ("beta", beta), ("theta", theta)):
            if not (np.isfinite(value) and value > 0):
                raise UsageError(f"dynamic {name} must be a positive number, got {value}")
        self.sigma, self.beta, self.theta = float(sigma), float(beta), float(theta)
        self.leader = _check_leader(leader)
        self.spec = (f"dynamic:{_num(sigma)},{_num(beta)},{_num(theta)}"
                     f"{_leader_spec(self.leader)}")
        self.eta: np.ndarray | None = None

    @classmethod
    def _stack(cls, policies: Sequence[TriggerPolicy], repeats: int) -> TriggerPolicy:
        new = super()._stack(policies, repeats)
        new.eta = None  # type: ignore[attr-defined]
        return new

    def reset(self, sim: Simulator, indices: np.ndarray | None = None) -> None:  # noqa: D102
        if self.eta is None or self.eta.shape != (sim.num_envs, sim.n):
            self.eta = np.zeros((sim.num_envs, sim.n))
        self.eta[slice(None) if indices is None else indices] = 0.0

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        if self.eta is None or self.eta.shape != (sim.num_envs, sim.n):
            self.reset(sim)
        eta = cast(np.ndarray, self.eta)   # (reset made it)
        eta[sim.steps == 0] = 0.0
        err = _error_norm(sim)
        z = sim.local_disagreement()
        z2 = np.einsum("bij,bij->bi", z, z)
        e2 = err[:, 1:] ** 2
        send = np.empty_like(err, dtype=bool)
        send[:, 0] = _leader_sends(sim, err, self.leader)
        with np.errstate(over="ignore", invalid="ignore"):
            slack = _col(self.sigma) * z2
            send[:, 1:] = _col(self.theta) * (e2 - slack) >= eta
            e2[send[:, 1:]] = 0.0          # a broadcast resets the sampling error
            eta += sim.dt * (-_col(self.beta) * eta + slack - e2)
        np.maximum(eta, 0.0, out=eta)      # η ≥ 0 (it is, up to the Euler step)
        return send

    _array_params = ("sigma", "beta", "theta", "leader")


class Predictive(TriggerPolicy):
    """Predictive send-on-delta: broadcast when the receivers' prediction is off by ``Δ``.

    Every broadcast carries the sender's state and the velocity it applies from then on;
    receivers extrapolate ``x̂_j + v_j·(t − t_j)`` (the first-order hold of
    :mod:`etc_envs.sim.links`), and agent i broadcasts when ``‖x̂_i + v_i·(t − t_i) − x_i(t)‖ ≥ Δ``,
    which is ``‖e_i‖ ≥ Δ`` under that hold. The rule needs the first-order hold (:attr:`hold`):
    :func:`etc_envs.experiments.metrics.evaluate` switches the scenario's links to it. A message
    then carries 4 numbers, not 2 (``payload_per_agent_per_s`` weighs them).

    Changed: the message used to carry the control of the step that had just ended,
    stale at once, so a robot whose control changed when it broadcast was off by
    ``Δu·dt`` one step later and broadcast again: a rate floor Δ did not control (~6.2
    events/agent/s on ``paper-sim-all`` at any Δ ≥ 0.04 m). It now carries the control
    computed right after the broadcast (:meth:`etc_envs.sim.broadcasts.Broadcasts.carry_velocity`),
    and the rate falls with Δ (below 2.5 /s at Δ = 0.32 m). The old protocol was a defect, not
    a design, so it is not kept. At large Δ the rate still levels off: the closed loop is
    linear, so with a leader that moves little against Δ the team's motion scales with Δ and
    so does the time to drift by Δ.

    Args:
        delta: Δ > 0 (scenario units).
        leader: the leader's own Δ (``None``: ``delta``).
    """

    hold = "first_order"

    def __init__(self, delta: float, leader: float | None = None) -> None:
        if not (np.isfinite(delta) and delta > 0):
            raise UsageError(f"predictive delta must be a positive number, got {delta}")
        self.delta = float(delta)
        self.leader = _check_leader(leader)
        self.leader_delta = self.delta if self.leader is None else self.leader
        self.spec = f"predictive:{_num(delta)}{_leader_spec(self.leader)}"

    def rule(self) -> ThresholdRule:
        """The rule as the base of a threshold action (:mod:`etc_envs.actions`)."""
        return ThresholdRule(self.delta, self.leader_delta, 0.0, self.hold, self.spec)

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        if sim.links.config.hold != "first_order":
            raise UsageError("predictive send-on-delta needs the first-order hold: evaluate it "
                             "on scenario.with_links(hold='first_order')")
        err = _error_norm(sim)
        send = err >= _col(self.delta)
        send[:, 0] = err[:, 0] >= self.leader_delta
        return send

    _array_params: tuple[str, ...] = ("delta", "leader_delta")


class FilteredPredictive(TriggerPolicy):
    """Predictive send-on-delta on a low-pass filtered position, with optional hysteresis.

    :class:`Predictive` compares the receivers' prediction with what the robot *measures*,
    ``‖x̂_i + v_i·(t − t_i) − x̃_i(t)‖ ≥ Δ``; with position noise (``x̃_i = x_i + N(0, σ²I)``,
    drawn afresh every step, :mod:`etc_envs.sim.core`) that error carries the noise of
    ``x̃_i``, so a small Δ fires on noise. This rule compares the prediction with a
    first-order low-pass estimate ``a_i`` of the robot's own position instead, updated once
    per check (before the decision) from the new measurement::

        a_i ← ā_i + (dt/τ')·(x̃_i − ā_i),   ā_i = a_i + u_i·dt,   τ' = max(τ, dt)

    ``u_i`` is the velocity the robot commanded over the step that just ended
    (:attr:`~etc_envs.sim.core.Simulator.u`, its own control): the filter moves with the robot
    and smooths only the noise, with the time constant τ. Without that prediction step
    (``a_i ← a_i + (dt/τ')·(x̃_i − a_i)``) the estimate lags a moving robot by ``u_i·τ``,
    which the rule reads as error: measured on ``paper-sim-all:position_noise=0.001`` that
    form fired *more* than :class:`Predictive` at every Δ (e.g. 8.5 against 4.0
    events/agent/s at Δ = 0.005, τ = 4·dt), so it is not offered. It is computed as
    ``x̃_i + (1 − dt/τ')·(ā_i − x̃_i)``, so ``τ ≤ dt`` gives ``a_i = x̃_i`` exactly (the rule
    is then :class:`Predictive` bit for bit); ``a_i`` starts at the first measurement of every
    episode (a step count of 0, auto-resets included). The follower's error is
    ``ε_i = ‖x̂_i + v_i·(t − t_i) − a_i‖``; everything in it is the robot's own (its
    measurements, its control, its last message, its clock), never the true state ``x_i``.
    A broadcast still sends the raw ``x̃_i`` (the simulator decides what a message carries,
    the trigger only when), so right after one ``ε_i`` is ``‖x̃_i(t_k) − a_i(t_k)‖``, not 0.

    **Hysteresis** ``H ∈ [0, 1)`` (a Schmitt trigger on ``ε_i``): an *armed* follower
    broadcasts at ``ε_i ≥ Δ``. A broadcast disarms it (read from its own broadcast clock, so a
    broadcast forced by a safety cap or chosen by a lookahead counts too); it re-arms at the
    first check where ``ε_i ≤ Δ·(1 − H)``, and while disarmed it broadcasts only at
    ``ε_i ≥ Δ·(1 + H)``. After a broadcast whose noisy sample leaves the error near Δ, the
    plain rule fires again at once (chattering); this one waits for the band's upper edge, and
    the error stays below ``Δ·(1 + H)`` whatever happens. ``H = 0`` is no hysteresis.

    The leader measures ``x_L`` exactly (noise is only on the followers), so it keeps
    :class:`Predictive`'s rule, ``‖e_L‖ ≥ leader`` (default Δ), unfiltered. Like
    :class:`Predictive` the rule needs the first-order hold (:attr:`hold`). It cannot be
    the base of a threshold action (:mod:`etc_envs.actions` scales a level against the raw
    ``‖e_i‖``; the filter would need a state there), so it has no ``rule()``.

    Args:
        delta: Δ > 0 (scenario units).
        tau: the filter's time constant τ ≥ 0 (s; at most ``dt``: no filter).
        hyst: the hysteresis H, ``0 ≤ H < 1`` (0: none).
        leader: the leader's own Δ (``None``: ``delta``).
    """

    hold = "first_order"

    def __init__(self, delta: float, tau: float, hyst: float = 0.0,
                 leader: float | None = None) -> None:
        if not (np.isfinite(delta) and delta > 0):
            raise UsageError(f"filtered delta must be a positive number, got {delta}")
        if not (np.isfinite(tau) and tau >= 0):
            raise UsageError(f"filtered tau must be a non-negative number of seconds, got {tau}")
        if not (np.isfinite(hyst) and 0 <= hyst < 1):
            raise UsageError(f"filtered hysteresis must lie in [0, 1), got {hyst}")
        self.delta, self.tau, self.hyst = float(delta), float(tau), float(hyst)
        self.leader = _check_leader(leader)
        self.leader_delta = self.delta if self.leader is None else self.leader
        self.spec = (f"filtered:{_num(delta)},{_num(tau)}"
                     f"{f',hyst={_num(hyst)}' if self.hyst else ''}{_leader_spec(self.leader)}")
        self._a: np.ndarray | None = None       # (B, n, 2) filtered positions a_i
        self._armed: np.ndarray | None = None   # (B, n) armed (hysteresis)
        self._seen: np.ndarray | None = None    # (B,) the step count a last took in

    _array_params = ("delta", "leader_delta", "tau", "hyst")

    @classmethod
    def _stack(cls, policies: Sequence[TriggerPolicy], repeats: int) -> TriggerPolicy:
        new = super()._stack(policies, repeats)
        new._a = new._armed = new._seen = None  # type: ignore[attr-defined]
        return new

    def reset(self, sim: Simulator, indices: np.ndarray | None = None) -> None:  # noqa: D102
        if (self._a is None or self._armed is None or self._seen is None   # (all, or none)
                or self._a.shape != (sim.num_envs, sim.n, 2)):
            self._a = np.array(sim.x_measured, dtype=float)
            self._armed = np.ones((sim.num_envs, sim.n), dtype=bool)
            self._seen = np.array(sim.steps, copy=True)
            return
        rows = slice(None) if indices is None else indices
        self._a[rows] = sim.x_measured[rows]
        self._armed[rows] = True
        self._seen[rows] = sim.steps[rows]

    def filtered_position(self, sim: Simulator) -> np.ndarray:
        """The filter ``a`` ``(B, n, 2)`` after this check's measurement (a live array).

        It takes in each step's measurement once, however often it is asked at that step.
        """
        if self._a is None or self._a.shape != (sim.num_envs, sim.n, 2):
            self.reset(sim)
        # (reset made all three)
        a, armed, seen = (cast(np.ndarray, self._a), cast(np.ndarray, self._armed),
                          cast(np.ndarray, self._seen))
        y = sim.x_measured
        fresh = sim.steps == 0
        due = (sim.steps != seen) & ~fresh
        if fresh.any():
            a[fresh] = y[fresh]
            armed[fresh] = True
        if due.any():
            keep = np.broadcast_to(1.0 - sim.dt / np.maximum(self.tau, sim.dt),
                                   (sim.num_envs,))[due, None, None]
            yd = y[due]
            with np.errstate(all="ignore"):   # a diverged episode: inf − inf
                ahead = a[due] + sim.u[due] * sim.dt   # where the robot's command took it
                a[due] = np.where(keep == 0.0, yd, yd + keep * (ahead - yd))
        seen[...] = sim.steps
        return a

    def filtered_error_norm(self, sim: Simulator) -> np.ndarray:
        """The followers' ``ε_i = ‖x̂_i + v_i·(t − t_i) − a_i‖``, ``(B, n)``."""
        a = self.filtered_position(sim)
        # x̂ + v(t − t_i) − x̃ (the simulator's own), plus x̃ − a: exactly it when a = x̃
        e = sim.sampling_error(copy=False)[:, 1:] + (sim.x_measured - a)
        sq = e * e
        return np.sqrt(sq[..., 0] + sq[..., 1])

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        if sim.links.config.hold != "first_order":
            raise UsageError("filtered send-on-delta needs the first-order hold: evaluate it "
                             "on scenario.with_links(hold='first_order')")
        eps = self.filtered_error_norm(sim)
        err = _error_norm(sim)
        send = np.empty_like(err, dtype=bool)
        send[:, 0] = err[:, 0] >= self.leader_delta
        delta = _col(self.delta)
        if not np.any(self.hyst):
            send[:, 1:] = eps >= delta
            return send
        # (filtered_error_norm made the filter's state)
        armed, hyst = cast(np.ndarray, self._armed), _col(self.hyst)
        # a broadcast at the previous check (the robot's own clock) disarms
        since = np.rint((sim.t[:, None] - sim.last_event[:, 1:]) / sim.dt)
        armed[(since == 1) & (sim.steps[:, None] > 0)] = False
        armed |= eps <= delta * (1.0 - hyst)
        send[:, 1:] = np.where(armed, eps >= delta, eps >= delta * (1.0 + hyst))
        return send


class RandomSkip(TriggerPolicy):
    """Broadcast every step but skip each broadcast with probability ``p``.

    The draws come from the simulator's one generator (``sim.rng``), so a rollout stays
    reproducible from its seed; the same generator also draws packet loss, random delays,
    position noise and reset states, so with those enabled, ``random:P`` sees other draws of
    them than a deterministic trigger does on the same seed.
    """

    def __init__(self, p: float) -> None:
        if not (np.isfinite(p) and 0 <= p < 1):
            raise UsageError(f"skip probability must lie in [0, 1), got {p}")
        self.p = float(p)
        self.spec = f"random:{_num(p)}"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        return sim.rng.uniform(size=(sim.num_envs, sim.n + 1)) >= _col(self.p)

    _array_params = ("p",)

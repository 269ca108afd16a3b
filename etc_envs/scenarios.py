"""Named scenarios: topology + reference + trigger threshold + dynamics + timing.

=====================  ========  =====  ======  ====================================
name                   robots    α      T (s)   what
=====================  ========  =====  ======  ====================================
``paper-sim-all``      10        2.5    30      paper sec. IV, every robot hears the leader
``paper-sim-partial``  10        5.0    30      paper sec. IV, robots 1, 2, 5, 9 hear it
``paper-experiment``   4         3.5    49      paper's 5-robot experiment (cm), unicycles
``random-dag``         1–64 (6)  2.0    20      seeded random rooted DAG + random reference
``paper-sim-all-ff``   10        2.5    30      paper-sim-all + leader-velocity feed-forward
``stop-and-go``        10        2.5    30      paper-sim-all graph, stop-and-go leader
``noisy-team``         10        2.5    30      paper-sim-all + Wiener motion disturbances
``large-dag``          100       2.0    20      seeded sparse random rooted DAG, deep
``noisy-sensing``      10        2.5    30      paper-sim-all + 1 mm position noise
``lossy-team``         10        2.5    30      paper-sim-all + 30 % packet loss per link
``bursty-team``        10        2.5    30      paper-sim-all + bursty (Gilbert–Elliott) links
=====================  ========  =====  ======  ====================================

**Scenarios where communication matters.** On the paper's own scenarios about 98 % of
the mean ``‖δ‖`` is the control law's lag behind a moving leader (it has no velocity
feed-forward), whatever the trigger. The last four scenarios are built so that the
deviation from ideal communication (``comm_error``, see
:mod:`etc_envs.experiments.metrics`) is large and depends strongly on the trigger:

* ``paper-sim-all-ff``: the paper's graph and reference; every broadcast also carries the
  sender's leader-velocity estimate and followers add it to the control law (exact for the
  robots that hear the leader, here all of them; the distributed estimate for the others is
  documented in :mod:`etc_envs.sim.core`). ``always`` then tracks to about 0.02 m.
* ``stop-and-go``: the paper-sim-all graph; the leader drives straight runs of 1–3 s at up
  to 0.4 m/s in random directions, with stops in between (:class:`StopAndGo`), and the
  followers do not know its velocity.
* ``noisy-team``: paper-sim-all with Wiener disturbances of σ_w = 0.05 m/√s on every
  follower's motion (``x ← x + σ_w √dt ξ`` per step, from a generator of their own): the
  sampling errors grow without the robots' own commands, and so does the need to broadcast.
* ``large-dag``: a seeded sparse random rooted DAG of ``n`` robots (default 100, 2 to 10,000;
  in-degree about 2, 5 % hear the leader), random smooth reference at up to 0.4 m/s,
  dt = 10 ms. The graph is built sparse (no (n, n) matrix; a second at n = 10,000) and its
  analysis runs on the sparse ``H`` above :data:`etc_envs.analysis.DENSE_MAX` robots.

**Scenarios with room for a causal trigger.** ``noisy-sensing``: paper-sim-all where every
follower measures its own position with Gaussian noise of σ = 1 mm per axis (a camera or
UWB fix; ``SimParams.position_noise``). Send-on-delta then fires on noise: the measured error
crosses a small threshold on a noise spike, not on motion. A filtered rule (``filtered``,
:class:`~etc_envs.baselines.triggers.FilteredPredictive`) takes part of that room; the
causal limit, which rolls out on sampled futures only, still needs about half the best rule's
events at λ = 1e-4 (README, "What the benchmark measures"). ``lossy-team``: paper-sim-all
where every message (one broadcast on one listening edge) is lost with probability 0.3,
independently. Against the rules without acknowledgements the causal limit, which sees the
whole team (the receivers' copies included), needs about two thirds of the best rule's events
at λ = 1e-4; a sender told of its deliveries (``Simulator.delivery``) retransmits what was lost
(``resend``, :class:`~etc_envs.baselines.channel_rules.PredictiveResend`), and against that
rule the causal limit has no room left: a better rule took it, so ``lossy-team`` is no
longer in :data:`ROOM_SCENARIOS`.
``bursty-team``: paper-sim-all where every listening edge is a Gilbert–Elliott channel
(:mod:`etc_envs.sim.links`): bad spells of 0.2 s on average, a quarter of the time, in which
every message on the edge is lost; good edges lose nothing. Losses come in bursts, so a
sender told of its last delivery (``Simulator.delivery``) knows something about the next
one, and a broadcast into a bad spell does harm: the sender's own copy moves on, its
receivers' do not. Against the best rule (``resend``) the causal limit, which knows every
link's present state but not its future, needs 0.57× of its events at λ = 1e-3 and reaches a
comm_error at λ = 1e-4 that no rule reaches at any rate (README, "What the benchmark
measures"). Most of that room is reachable from the senders' acknowledgements: the ``acks``
limit, which knows the links' present state only from them, has 0.84× the best rule's
comm_error at its rate at λ = 1e-4 (the causal limit 0.80×; 8 held-out episodes). A repeat
request that waits until the stale copy matters (``heard``,
:class:`~etc_envs.baselines.channel_rules.HeardPredictive`) is about 1 % better than
``resend`` and takes about 3 % of that room.

The paper's trigger is ``g(t) = c0 + c1·exp(μ(A)·t)``. The scenarios compute ``μ`` from the
graph (``μ₂`` when negative, else the diagonal certificate's μ), so ``g`` decays at the rate
the graph really has: the simulation graph gives ``μ₂ = −1.0245`` and ``−0.1092`` where the
paper printed ``−1.97`` and ``−0.25`` (see README, "Reproducing the paper").

**Choice of dt.** The trigger is only checked every ``dt``, so ``‖e_i‖`` can overshoot
``g`` by up to ``‖ẋ_i‖·dt``, and a coarse ``dt`` merges events. With ``g → c0 = 0.01 m`` and
speeds near ``c_r ≈ 0.43 m/s`` the paper trigger's inter-event time is about 23 ms. Measured
on ``paper-sim-all`` (4 episodes, seed 1), the paper trigger's events per agent per second
are 18.4, 20.3, 21.7, 22.4, 22.9 for ``dt`` = 20, 10, 5, 2.5, 1 ms with the mean disagreement
unchanged (0.305–0.306 m); ``dt = 5 ms`` is within 6 % of the 1 ms rate, so the simulation
scenarios use it. The valid bound (:func:`etc_envs.analysis.valid_bound`) includes the
overshoot of checking every ``dt``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cached_property, partial
from typing import Any

import numpy as np

from etc_envs import analysis
from etc_envs.analysis import EulerStability, ExponentialThreshold, StabilityReport
from etc_envs.checks import UsageError, nbytes, real
from etc_envs.sim.core import Simulator
from etc_envs.sim.dynamics import DifferentialDrive, Unicycle
from etc_envs.sim.links import DelayMode, HoldMode
from etc_envs.sim.params import MAX_STEPS, SimParams
from etc_envs.sim.references import (
    ExperimentSinusoid,
    PaperSimulationReference,
    RandomSmoothReference,
    Reference,
    StopAndGo,
)
from etc_envs.topology import Topology, paper_experiment, paper_simulation, random_dag

__all__ = ["Scenario", "SCENARIO_NAMES", "ROBOT_DEFAULTS", "make_scenario", "paper_threshold",
           "COMMUNICATION_SCENARIOS", "NOISY_TEAM_SIGMA", "MAX_STEPS", "describe"]

#: The largest reference speed a scenario takes (units/s): beyond it positions over a long
#: episode and the analysis's squared terms leave the floating-point range.
MAX_SPEED = 1e6

#: Realistic-robot defaults of :meth:`Scenario.with_robot`, in metres, seconds and radians.
ROBOT_DEFAULTS: dict[str, float] = {"v_max": 0.2, "omega_max": 2.0, "lookahead": 0.05}
#: Scenario units per metre.
_UNIT_SCALE: dict[str, float] = {"m": 1.0, "cm": 100.0}


@dataclass(frozen=True)
class Scenario:
    """A reproducible experiment setting; :meth:`make_simulator` builds the batched core.

    Attributes:
        name: registry name.
        description: one line for tables and ``info``.
        topology: follower digraph, leader links and α.
        reference_factory: ``num_envs -> Reference`` (fresh object per simulator).
        c0: constant part of the paper threshold ``g``.
        c1: decaying part of ``g``.
        params: the simulation settings (:class:`~etc_envs.sim.params.SimParams`: dt, horizon,
            initial spread, offsets, length scale, links, noise, randomization, robot model,
            feed-forward); each is also readable under its old name (``scenario.dt``,
            ``scenario.loss``, ``scenario.dynamics_factory``, ...) and changed with
            :meth:`with_params` or the ``with_*`` helpers.
        units: length unit, for labels.
        speed_bound: ``c_r`` when known analytically (else estimated over the horizon).
    """

    name: str
    description: str
    topology: Topology
    reference_factory: Callable[[int], Reference]
    c0: float
    c1: float
    params: SimParams
    units: str = "m"
    speed_bound: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.params, SimParams):
            raise TypeError(f"params must be SimParams, got {type(self.params).__name__}")
        offsets = self.params.offsets
        if offsets is not None and offsets.shape != (self.topology.n, 2):
            raise UsageError(f"offsets must have shape ({self.topology.n}, 2), got "
                             f"{offsets.shape}")
        if self.speed_bound is not None:   # c_r of the analysis: a speed, so positive
            # and bounded: positions grow as speed × horizon, and the analysis squares them
            real(self.speed_bound, f"{self.name} parameter max_speed", minimum=0.0,
                 open_min=True, maximum=MAX_SPEED)

    # ------------------------------------------------ the settings, by their old names
    dt = property(lambda self: self.params.dt, doc="Trigger-check and control period (s).")
    horizon = property(lambda self: self.params.horizon, doc="Episode length (s).")
    init_spread = property(lambda self: self.params.init_spread,
                           doc="Radius of the disc the followers start in.")
    offsets = property(lambda self: self.params.offsets, doc="Formation offsets or None.")
    length_scale = property(lambda self: self.params.length_scale,
                            doc="Unit of the reward's error term.")
    dynamics_factory = property(lambda self: self.params.dynamics,
                                doc="``() -> Dynamics``.")
    position_noise = property(lambda self: self.params.position_noise,
                              doc="σ of the position measurement.")
    motion_noise = property(lambda self: self.params.motion_noise,
                            doc="σ_w of the motion disturbances.")
    feedforward = property(lambda self: self.params.feedforward,
                           doc="Leader-velocity feed-forward on or off.")
    randomize = property(lambda self: self.params.randomize,
                         doc="Per-episode randomization ranges or None.")
    link_config = property(lambda self: self.params.links, doc="The link parameters.")
    loss = property(lambda self: self.params.links.loss, doc="Packet loss probability.")
    delay = property(lambda self: self.params.links.delay, doc="Message delay (steps).")
    delay_mode = property(lambda self: self.params.links.delay_mode,
                          doc="``fixed`` or ``random``.")
    hold = property(lambda self: self.params.links.hold, doc="``zero`` or ``first_order``.")

    def with_params(self, **changes: Any) -> Scenario:
        """The same scenario with some :class:`~etc_envs.sim.params.SimParams` changed."""
        return replace(self, params=self.params.replace(**changes))

    # ------------------------------------------------------------ identity
    @cached_property
    def definition(self) -> dict[str, Any] | None:
        """What the scenario simulates, as canonical JSON-able data (``None``: not describable).

        The topology (weights, leader access, α), the reference factory, ``c0``, ``c1``, every
        :class:`~etc_envs.sim.params.SimParams` setting that differs from its default (links,
        dt, horizon, noise, randomization, robot model, matrix path; not ``twin``, which only
        adds the ideal twin beside the same run), the units and ``c_r``. Not the name or the
        description: two scenarios with equal definitions run the same episodes. A factory
        that is not a module-level class or function (or a ``functools.partial`` of one, with
        describable arguments) cannot be described, and the scenario then has no definition.
        """
        try:
            params = describe(self.params.replace(twin=False))
            return {"topology": describe(self.topology),
                    "reference_factory": describe(self.reference_factory),
                    "c0": describe(self.c0), "c1": describe(self.c1), "params": params,
                    "units": self.units, "speed_bound": describe(self.speed_bound)}
        except TypeError:
            return None

    @cached_property
    def fingerprint(self) -> str | None:
        """SHA-256 of :attr:`definition` (hex), or ``None`` when it has none.

        Equal for scenarios that simulate the same thing, in any process; it changes with any
        setting (another ``--loss``, horizon, graph or reference parameter). Tuned tables
        (:mod:`etc_envs.experiments.tuned`) are reused only for their own fingerprint.
        """
        if self.definition is None:
            return None
        text = json.dumps(self.definition, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    # ---------------------------------------------------------- derived math
    # cached per object; dataclasses.replace builds a new object, so nothing goes stale
    @cached_property
    def certificate(self) -> analysis.Certificate:
        """Stability certificate of the scenario's graph (2-norm or diagonal)."""
        # a Topology is validated: the leader reaches every robot
        return analysis.certificate(analysis.pinned_matrix(self.topology), reachable=True)

    @property
    def threshold(self) -> ExponentialThreshold:
        """The paper trigger ``g(t) = c0 + c1·exp(μ t)`` with μ from the certificate."""
        return paper_threshold(self.c0, self.c1, self.certificate.mu)

    @cached_property
    def c_r(self) -> float:
        """Reference speed ``c_r``: the known bound, else a dense-grid estimate of ``sup ‖ẋ_L‖``.

        The estimate takes the analytic velocity at 200,001 points of ``[0, horizon]``.
        """
        if self.speed_bound is not None:
            return float(self.speed_bound)
        ref = self.reference_factory(1)
        return analysis.reference_speed_bound(ref.velocity, self.horizon)

    def analysis(self) -> StabilityReport:
        """μ, ‖A‖, K, c_r, ε, τ and the certificate for this scenario."""
        return analysis.analyze(self.topology, self.threshold, self.c_r, cert=self.certificate)

    def euler_stability(self) -> EulerStability:   # (in the class, analysis is the method)
        """Forward-Euler stability of the always-broadcasting loop at this scenario's ``dt``."""
        return analysis.euler_stability(analysis.pinned_matrix(self.topology), self.dt)

    def bounds(self, t: np.ndarray, delta0: float, overshoot: float = 0.0,
               threshold: ExponentialThreshold | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """The paper's printed bound and the valid bound on ``‖δ(t)‖`` under the paper trigger.

        Args:
            t: times (s).
            delta0: ``‖δ(0)‖``.
            overshoot: largest distance an agent moves in one ``dt`` (adds to ``g``).
            threshold: the ``g`` of the theorem (default: the scenario's trigger threshold;
                a safety cap ``X`` is ``ExponentialThreshold(X, 0, 0)``).

        Returns:
            ``(paper, valid)``; ``paper`` is NaN where ``μ₂ ≥ 0`` (no 2-norm bound).
        """
        rep = self.analysis()
        n, thr = self.topology.n, threshold or self.threshold
        if rep.mu < 0:
            paper = analysis.paper_bound(t, delta0, rep.mu, rep.K, thr, n, self.c_r)
        else:
            paper = np.full(np.shape(t), np.nan)
        cert = rep.certificate
        valid = analysis.valid_bound(t, delta0, cert.mu, rep.K, thr, n, self.c_r,
                                     factor=cert.factor, overshoot=overshoot, dt=self.dt)
        return np.asarray(paper), np.asarray(valid)

    # -------------------------------------------------------------- builders
    def with_topology(self, topology: Topology) -> Scenario:
        """The same scenario on another graph (α and leader links come with the graph)."""
        if topology.n != self.topology.n and self.params.offsets is not None:
            raise UsageError(f"scenario {self.name!r} has formation offsets for "
                             f"{self.topology.n} robots; the topology has {topology.n}")
        return replace(self, topology=topology)

    def with_horizon(self, horizon: float) -> Scenario:
        """The same scenario with another episode length (s).

        The one horizon limit of every command, checked here, before any simulation: at
        least ``dt``, at most :data:`MAX_STEPS` steps of ``dt``, and (for a reference whose
        speed is not known analytically) no later than the time from which the reference's
        speed overflows float64 (the paper's simulation reference: t ≈ 29,718 s).

        Raises:
            ValueError: the horizon is outside these limits.
        """
        horizon = real(horizon, "horizon", minimum=0.0, open_min=True)
        if self.speed_bound is None:   # the overflow is the user's limit: found first
            ref = self.reference_factory(1)
            analysis.reference_speed_bound(ref.velocity, horizon)   # raises past an overflow
        return self.with_params(horizon=horizon)   # SimParams checks dt and MAX_STEPS

    def with_links(self, loss: float | None = None, delay: int | None = None,
                   delay_mode: DelayMode | None = None, hold: HoldMode | None = None,
                   capacity: int | None = None, contention: str | None = None,
                   burst_enter: float | None = None, burst_exit: float | None = None,
                   burst_loss: float | None = None) -> Scenario:
        """The same scenario with other link parameters (``None`` keeps the current value).

        Args:
            loss: packet loss probability per message, in ``[0, 1)``.
            delay: delay in steps, an int ``≥ 0``.
            delay_mode: ``"fixed"`` or ``"random"`` (uniform in ``0..delay``).
            hold: ``"zero"`` or ``"first_order"`` (extension beyond the paper).
            capacity: broadcasts per step the team's shared channel carries, an int ``≥ 1``
                (extension, :mod:`etc_envs.sim.channel`; to remove one,
                ``with_params(links=replace(links, capacity=None))``).
            contention: ``"collide"`` (slotted ALOHA: every broadcast of a step over
                capacity is lost) or ``"queue"`` (``capacity`` get through, oldest waiting
                first); needs a capacity.
            burst_enter: bursty (Gilbert–Elliott) links: the probability per step that a
                good link turns bad (``0``: memoryless loss, the paper's special case).
            burst_exit: the probability per step that a bad link turns good again.
            burst_loss: the probability that a message on a bad link is lost (``loss`` is
                the good links').

        Raises:
            ValueError: a parameter out of range (a :class:`~etc_envs.checks.UsageError`).
        """
        changes: dict[str, Any] = {"loss": loss, "delay": delay, "delay_mode": delay_mode,
                                   "hold": hold, "capacity": capacity, "contention": contention,
                                   "burst_enter": burst_enter, "burst_exit": burst_exit,
                                   "burst_loss": burst_loss}
        links = replace(self.params.links,
                        **{k: v for k, v in changes.items() if v is not None})
        return self.with_params(links=links)

    def with_robot(self, control_period: float = 0.1, *, v_max: float | None = None,
                   omega_max: float | None = None, lookahead: float | None = None,
                   lag: float = 0.0, position_noise: float = 0.0, substeps: int = 10
                   ) -> Scenario:
        """The same scenario on realistic differential-drive robots (not used by default).

        The robot runs one loop every ``control_period`` seconds: it measures its position,
        checks its trigger, broadcasts and computes ``(v, ω)`` (eq. roboteq3) once, and holds
        them until the next loop (zero-order hold). So the scenario's ``dt`` becomes the
        control period (trigger checks and link delays are then counted in 100 ms steps)
        and the unicycle is integrated with ``substeps`` sub-steps
        (:class:`~etc_envs.sim.dynamics.DifferentialDrive`).

        Defaults, for a small differential-drive robot, given in metres and converted to the
        scenario's units (``cm``: ×100): ``v_max = 0.2 m/s`` (TurtleBot3 Burger: 0.22 m/s,
        e-puck: 0.13 m/s; the paper says its experiment's reference reached ``c_r = 20 cm/s``,
        though its printed formula gives 0.31 cm/s), ``ω_max = 2 rad/s`` (Burger: 2.84 rad/s),
        look-ahead ``a = 0.05 m`` (about half such a robot's wheel base: small ``a`` lets the
        point turn sharply but asks for ``ω ≈ ‖u‖/a``, so ``ω_max`` binds first). The experiment's
        100 ms loop is the default ``control_period``.

        Args:
            control_period: the robot's loop period (s); the new ``dt``.
            v_max: linear speed limit (units/s).
            omega_max: angular speed limit (rad/s).
            lookahead: look-ahead distance ``a`` (units).
            lag: first-order actuator time constant (s), 0 for none (e.g. 0.1).
            position_noise: σ of the robot's own position measurement (units), e.g.
                0.005 m of odometry or camera tracking noise.
            substeps: integration sub-steps per control period.

        Raises:
            ValueError: a parameter out of range.
        """
        control_period = real(control_period, "control_period", minimum=0.0, open_min=True,
                              maximum=self.horizon)
        scale = _UNIT_SCALE.get(self.units, 1.0)
        params: dict[str, Any]   # (the robot's settings, of several types)
        params = {"lookahead": ROBOT_DEFAULTS["lookahead"] * scale if lookahead is None
                  else lookahead,
                  "v_max": ROBOT_DEFAULTS["v_max"] * scale if v_max is None else v_max,
                  "omega_max": ROBOT_DEFAULTS["omega_max"] if omega_max is None else omega_max,
                  "lag": lag, "substeps": substeps}
        DifferentialDrive(**params)  # validate now
        return self.with_params(dt=control_period, position_noise=position_noise,
                                dynamics=partial(DifferentialDrive, **params))

    def batch_bytes(self, num_envs: int, *, twin: bool = False) -> int:
        """The memory a simulator of ``num_envs`` episodes of this scenario holds (estimate).

        Measured, not modelled: the arrays of a 1- and a 2-episode simulator give the fixed
        part and the part per episode, which is then scaled to ``num_envs`` (the batch's
        arrays are all ``(B, ...)``). Records a rollout keeps come on top
        (:func:`etc_envs.experiments.metrics.rollout_bytes`).
        """
        one = nbytes(self.make_simulator(1, seed=0, twin=twin))
        two = nbytes(self.make_simulator(2, seed=0, twin=twin))
        return one + (two - one) * (int(num_envs) - 1)

    def make_simulator(self, num_envs: int = 1, seed: int | Sequence[Any] | None = None,
                       safety_threshold: float | None = None, twin: bool = False,
                       repeats: int = 1) -> Simulator:
        """Build the batched simulator of this scenario.

        Args:
            num_envs: batch size ``B``.
            seed: seed of the simulator's generator (a list: one per episode,
                :func:`~etc_envs.sim.rng.episode_seeds`).
            safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap.
            twin: also run the ideal-communication twin (``comm_error``).
            repeats: the batch is this many copies of the same ``B / repeats`` episodes
                (paired evaluation of several triggers in one run).
        """
        params = self.params.replace(twin=True) if twin else self.params
        return Simulator(self.topology, self.reference_factory(num_envs), self.threshold,
                         params, num_envs=num_envs, seed=seed,
                         safety_threshold=safety_threshold, repeats=repeats)


def describe(value: Any) -> Any:
    """``value`` as canonical JSON-able data, for :attr:`Scenario.definition`.

    Numbers exactly (``float.hex``), arrays by dtype, shape and SHA-256 of their bytes, a
    :class:`~etc_envs.topology.Topology` by its weights, leader access and α (not its name),
    mappings with sorted keys, dataclasses by their fields that differ from the field's
    default (so that a setting added later, at a default that changes nothing, keeps every
    fingerprint), ``functools.partial`` by its
    function and arguments, module-level classes and functions by ``module:qualname``, and an
    instance of a module-level class whose attributes are all describable (a picklable
    factory such as ``_Fixed``) by its class and attributes.

    Raises:
        TypeError: ``value`` (or a part of it) cannot be described (a lambda, a local
            function, an object of unknown kind).
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return {"float": float(value).hex()}
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        return {"array": str(data.dtype), "shape": list(data.shape),
                "sha256": hashlib.sha256(data.tobytes()).hexdigest()}
    if isinstance(value, Topology):
        csr = value.weights_csr
        return {"n": value.n, "alpha": describe(value.alpha),
                "leader_access": describe(np.asarray(value.leader_access, dtype=np.int8)),
                "indptr": describe(np.asarray(csr.indptr, dtype=np.int64)),
                "indices": describe(np.asarray(csr.indices, dtype=np.int64)),
                "weights": describe(np.asarray(csr.data, dtype=np.float64))}
    if isinstance(value, Mapping):
        return {"mapping": sorted([str(k), describe(v)] for k, v in value.items())}
    if isinstance(value, (list, tuple)):
        return [describe(v) for v in value]
    if isinstance(value, partial):
        return {"partial": describe(value.func), "args": describe(list(value.args)),
                "kwargs": describe(dict(value.keywords))}
    if isinstance(value, type) or inspect.isfunction(value):
        qualname = getattr(value, "__qualname__", "")
        if "<" in qualname:   # <lambda>, <locals>: no stable name
            raise TypeError(f"cannot describe {qualname}")
        return f"{value.__module__}:{qualname}"
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {}
        for f in dataclasses.fields(value):
            here = describe(getattr(value, f.name))
            if f.default is not dataclasses.MISSING:
                default: Any = describe(f.default)
            elif f.default_factory is not dataclasses.MISSING:
                default = describe(f.default_factory())
            else:
                default = dataclasses.MISSING
            if here != default:   # a new setting at its default keeps every fingerprint
                fields[f.name] = here
        return {"dataclass": describe(type(value)), "fields": fields}
    if hasattr(value, "__dict__") and not callable(getattr(value, "__self__", None)):
        return {"object": describe(type(value)), "state": describe(dict(vars(value)))}
    raise TypeError(f"cannot describe a {type(value).__name__}")


def paper_threshold(c0: float, c1: float, mu: float) -> ExponentialThreshold:
    """``g(t) = c0 + c1·exp(μ t)`` as an :class:`ExponentialThreshold` (needs ``μ < 0``)."""
    if not mu < 0:
        raise UsageError(f"the paper trigger needs a negative log norm, got mu={mu}")
    return ExponentialThreshold(c0=c0, c1=c1, rate=-mu)


class _Fixed:
    """A picklable ``num_envs -> Reference`` factory for a reference shared by the batch."""

    def __init__(self, cls: type[Reference]) -> None:
        self.cls = cls

    def __call__(self, num_envs: int) -> Reference:
        return self.cls()


def _random_reference(num_envs: int, max_speed: float) -> Reference:
    return RandomSmoothReference(batch_size=num_envs, max_speed=max_speed)


def _paper_sim(access: str) -> Scenario:
    topo = paper_simulation(leader_links=access)
    return Scenario(
        name=f"paper-sim-{access}",
        description=("paper simulation graph, "
                     + ("all robots hear the leader, α=2.5" if access == "all"
                        else "robots 1, 2, 5, 9 hear the leader, α=5")),
        topology=topo,
        reference_factory=_Fixed(PaperSimulationReference),
        c0=0.01, c1=0.01, params=SimParams(dt=0.005, horizon=30.0, init_spread=1.0))


def _paper_experiment() -> Scenario:
    topo = paper_experiment()
    # the robots' frames were spaced 60 cm apart on the horizontal axis
    offsets = np.stack([60.0 * np.arange(1, topo.n + 1), np.zeros(topo.n)], axis=-1)
    return Scenario(
        name="paper-experiment",
        description="paper experiment: 4 followers + leader r0, sinusoid (cm), unicycles",
        topology=topo,
        reference_factory=_Fixed(ExperimentSinusoid),
        c0=0.1, c1=25.0, units="cm",
        params=SimParams(dt=0.01, horizon=49.0, init_spread=10.0, offsets=offsets,
                         length_scale=10.0, dynamics=partial(Unicycle, lookahead=5.0)))


def _check_dag_parameters(scenario: str, n: object, topology_seed: object, low: int,
                          high: int) -> None:
    """``n`` and ``topology_seed`` of a random-DAG scenario: integers, ``low <= n <= high``."""
    for name, value in (("n", n), ("topology_seed", topology_seed)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise UsageError(f"{scenario} parameter {name} must be an integer, got {value!r}")
    if not low <= n <= high:  # type: ignore[operator]
        raise UsageError(f"{scenario} needs {low} <= n <= {high} robots, got {n}")
    if topology_seed < 0:  # type: ignore[operator]
        raise UsageError(f"{scenario} parameter topology_seed must be >= 0, got {topology_seed}")


def _random_dag(n: int = 6, topology_seed: int = 0, alpha: float = 2.0,
                max_speed: float = 0.4, edge_prob: float = 0.3,
                leader_prob: float = 0.3) -> Scenario:
    _check_dag_parameters("random-dag", n, topology_seed, 1, 64)
    topo = random_dag(int(n), seed=int(topology_seed), alpha=alpha, edge_prob=edge_prob,
                      leader_prob=leader_prob)
    return Scenario(
        name="random-dag",
        description=f"random rooted DAG (n={n}, seed={topology_seed}), random smooth reference",
        topology=topo,
        reference_factory=partial(_random_reference, max_speed=max_speed),
        c0=0.01, c1=0.01, params=SimParams(dt=0.01, horizon=20.0, init_spread=1.0),
        speed_bound=max_speed)


def _paper_sim_ff() -> Scenario:
    return replace(_paper_sim("all").with_params(feedforward=True), name="paper-sim-all-ff",
                   description="paper-sim-all with leader-velocity feed-forward")


def _stop_and_go_reference(num_envs: int, max_speed: float) -> Reference:
    return StopAndGo(batch_size=num_envs, max_speed=max_speed)


def _stop_and_go(max_speed: float = 0.4) -> Scenario:
    return replace(_paper_sim("all"), name="stop-and-go",
                   description="paper-sim-all graph, stop-and-go leader (straight runs, "
                               "stops), velocity unknown to the followers",
                   reference_factory=partial(_stop_and_go_reference, max_speed=max_speed),
                   speed_bound=max_speed)


#: σ_w of the ``noisy-team`` scenario's Wiener disturbances (m/√s).
NOISY_TEAM_SIGMA = 0.05


def _noisy_team(sigma: float = NOISY_TEAM_SIGMA) -> Scenario:
    return replace(_paper_sim("all").with_params(motion_noise=sigma), name="noisy-team",
                   description=f"paper-sim-all with Wiener motion disturbances, "
                               f"σ_w={sigma:g} m/√s")


#: σ of the ``noisy-sensing`` scenario's position measurements (m per axis).
NOISY_SENSING_SIGMA = 0.001


def _noisy_sensing(sigma: float = NOISY_SENSING_SIGMA) -> Scenario:
    return replace(_paper_sim("all").with_params(position_noise=sigma), name="noisy-sensing",
                   description=f"paper-sim-all with position measurement noise, "
                               f"σ={sigma:g} m")


#: The ``lossy-team`` scenario's probability that one message is lost.
LOSSY_TEAM_LOSS = 0.3


def _lossy_team(loss: float = LOSSY_TEAM_LOSS) -> Scenario:
    return replace(_paper_sim("all").with_links(loss=loss), name="lossy-team",
                   description=f"paper-sim-all with packet loss {loss:g} per message")


#: The ``bursty-team`` scenario's mean bad spell of a link (s) and its share of the time.
BURSTY_TEAM_SPELL, BURSTY_TEAM_BAD = 0.2, 0.25


def _bursty_team(spell: float = BURSTY_TEAM_SPELL, bad: float = BURSTY_TEAM_BAD) -> Scenario:
    base = _paper_sim("all")
    dt = base.params.dt
    spell = real(spell, f"bursty-team spell (the mean bad spell, s; at least dt = {dt:g})",
                 minimum=dt)
    bad = real(bad, "bursty-team bad (the share of time a link is bad)", minimum=0.0,
               maximum=1.0, open_min=True, open_max=True)
    leave = dt / spell                       # bad → good per step: spells of spell/dt steps
    enter = leave * bad / (1 - bad)          # good → bad: bad a share `bad` of the time
    if enter >= 1:
        raise UsageError(f"bursty-team bad={bad!r} with spell={spell!r} s needs a link to turn "
                         "bad more than once per step; take a longer spell or a smaller share")
    return replace(base.with_links(burst_enter=enter, burst_exit=leave), name="bursty-team",
                   description=f"paper-sim-all with bursty links: bad spells of {spell:g} s, "
                               f"{bad:g} of the time, lose every message")


def _large_dag(n: int = 100, topology_seed: int = 0, alpha: float = 2.0,
               max_speed: float = 0.4, edge_prob: float | None = None,
               leader_prob: float = 0.05) -> Scenario:
    _check_dag_parameters("large-dag", n, topology_seed, 2, 10_000)
    # about one extra in-edge per robot on average beyond its tree parent
    edge_prob = 2.0 / n if edge_prob is None else edge_prob
    topo = random_dag(int(n), seed=int(topology_seed), alpha=alpha, edge_prob=edge_prob,
                      leader_prob=leader_prob)
    return Scenario(
        name="large-dag",
        description=f"sparse random rooted DAG (n={n}, seed={topology_seed}), random smooth "
                    "reference",
        topology=topo,
        reference_factory=partial(_random_reference, max_speed=max_speed),
        c0=0.01, c1=0.01, params=SimParams(dt=0.01, horizon=20.0, init_spread=1.0),
        speed_bound=max_speed)


_FACTORIES: dict[str, Callable[..., Scenario]] = {
    "paper-sim-all": lambda: _paper_sim("all"),
    "paper-sim-partial": lambda: _paper_sim("partial"),
    "paper-experiment": _paper_experiment,
    "random-dag": _random_dag,
    "paper-sim-all-ff": _paper_sim_ff,
    "stop-and-go": _stop_and_go,
    "noisy-team": _noisy_team,
    "large-dag": _large_dag,
    "noisy-sensing": _noisy_sensing,
    "lossy-team": _lossy_team,
    "bursty-team": _bursty_team,
}
#: The scenarios built so that communication, not the control law's lag, dominates.
COMMUNICATION_SCENARIOS: tuple[str, ...] = ("paper-sim-all-ff", "stop-and-go", "noisy-team",
                                            "large-dag")
#: The scenarios where the causal limit leaves room below the best tuned rule (README, "Room
#: a causal trigger can take"); their shipped tables include the engineered families.
ROOM_SCENARIOS: tuple[str, ...] = ("noisy-sensing", "bursty-team")
#: Names accepted by :func:`make_scenario`.
SCENARIO_NAMES: tuple[str, ...] = tuple(_FACTORIES)


def make_scenario(name: str, topology: Topology | None = None, horizon: float | None = None,
                  randomize: Mapping[str, tuple[float, float]] | None = None,
                  **kwargs: object) -> Scenario:
    """Build a scenario by name.

    Args:
        name: one of :data:`SCENARIO_NAMES`.
        topology: replaces the scenario's graph, α and leader links.
        horizon: replaces the episode length (s).
        randomize: per-episode ranges for training, e.g. ``{"weights": (0.5, 5.0),
            "loss": (0.0, 0.3), "noise": (0.0, 0.01)}`` (drawn at each reset, seeded).
        **kwargs: scenario parameters (``random-dag`` and ``large-dag``: ``n``,
            ``topology_seed``, ``alpha``, ``max_speed``, ``edge_prob``, ``leader_prob``;
            ``stop-and-go``: ``max_speed``; ``noisy-team`` and ``noisy-sensing``:
            ``sigma``; ``lossy-team``: ``loss``; ``bursty-team``: ``spell``, ``bad``).

    Raises:
        TypeError: a name that is not a string, or a topology that is not a
            :class:`~etc_envs.topology.Topology`.
        ValueError: unknown name or parameter.
    """
    if not isinstance(name, str):
        raise TypeError(f"scenario name must be a string, one of {', '.join(SCENARIO_NAMES)}; "
                        f"got {type(name).__name__}")
    if topology is not None and not isinstance(topology, Topology):
        raise TypeError(f"topology must be a Topology (Topology.from_dict(...), "
                        f"etc_envs.topology.io.load(path)), got {type(topology).__name__}")
    if name not in _FACTORIES:
        raise UsageError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIO_NAMES)}")
    known = [k for k in inspect.signature(_FACTORIES[name]).parameters]
    unknown = sorted(set(kwargs) - set(known))
    if unknown:
        takes = f"takes {', '.join(known)}" if known else "takes no parameters"
        raise UsageError(f"scenario {name!r} {takes}; got {', '.join(unknown)}")
    try:
        scenario = _FACTORIES[name](**kwargs)
    except TypeError as exc:
        raise UsageError(f"bad parameters for scenario {name!r}: {exc}") from None
    if topology is not None:
        scenario = scenario.with_topology(topology)
    if horizon is not None:
        scenario = scenario.with_horizon(horizon)
    if randomize:
        scenario = scenario.with_params(randomize=randomize)
    return scenario

"""Batched event-triggered leader-follower simulator (no Gymnasium, no PettingZoo).

State arrays are batch first: ``(B, n, 2)`` for ``B`` environments of ``n`` followers in
the plane. Agent index 0 is the leader (reference robot); agents ``1..n`` are the followers,
so per-agent arrays are ``(B, n + 1)``.

One step of period ``dt`` at time ``t`` (paper sec. III):

1. every agent compares its sampling error ``e_i = x̂_i − x_i(t)`` (eq. samplingError) with
   whatever its trigger decides: the *send mask* passed to :meth:`Simulator.step`. A robot that
   broadcasts sets ``x̂_i ← x_i(t)``; the leader sets ``x̂_L ← x_L(t)``. An optional safety cap
   forces a broadcast when ``‖e_i‖`` reaches it (counted separately).
2. each follower applies the control law (eq. controlLaw) on last-broadcast values only,
   ``u_i = −Σ_j w_ij (x̂_i − x̂_j) − α m_i (x̂_i − x̂_L) = −(H x̂)_i + α m_i x̂_L``, held for ``dt``.
3. the dynamics advance, ``t ← t + dt``, and the disagreement ``δ = X − 1 ⊗ x_L`` (eq.
   disagreementMatrix) and event statistics are accumulated.

At reset every agent's ``x̂`` is its initial state (the initial broadcast at ``t = 0``, not
counted as an event, and not the start of an inter-event time). There is no Python loop
over robots or environments in :meth:`step`.

**Links.** By default links are ideal (the paper): every broadcast reaches every listener at
once and step 2 uses ``x̂``. With packet ``loss``, a ``delay`` or first-order ``hold``
(:mod:`etc_envs.links`), each receiver ``i`` holds its own copy ``x̂_j^(i)`` of every agent it
listens to, and step 2 becomes ``u_i = −Σ_j w_ij (x̂_i − x̂_j^(i)) − α m_i (x̂_i − x̂_L^(i))``
with the robot's own ``x̂_i``. Events are counted at the sender; :class:`StepResult` and the
cumulative ``messages_*`` counters count one message per (broadcast, listening edge).

**Position noise.** With ``position_noise = σ > 0`` each follower measures its own position
as ``x̃_i = x_i + N(0, σ² I)``, drawn afresh after every step; its sampling error is
``x̂_i − x̃_i`` and a broadcast sends ``x̃_i``. Disagreement metrics use the true ``x``.

**Motion disturbances.** With ``motion_noise = σ_w > 0`` every follower's motion is
perturbed by a Wiener process, ``x ← x + σ_w·√dt·ξ`` after each step (``ξ ~ N(0, I)``),
drawn from a generator of its own (spawned from the simulator's), so a trigger that draws
random numbers does not change the disturbances other triggers see.

**Leader-velocity feed-forward** (``feedforward=True``, an extension beyond the paper):
each follower adds an estimate ``v̂_i`` of the leader's velocity to its control law,
``u_i = −z_i + v̂_i``. A robot that hears the leader uses ``ẋ_L(t)`` (exact); any other
robot uses the in-weighted mean ``Σ_j w_ij v̂_j^b / Σ_j w_ij`` of the estimates its
neighbours sent with their last broadcasts (``v̂_j^b``: a broadcast carries the sender's
current estimate). On a DAG rooted at the leader the estimates reach ``ẋ_L`` whenever the
leader's velocity is constant and the robots broadcast. The reset broadcast carries
``ẋ_L(0)``. Over lossy or delayed links each receiver averages its own copies of the
estimates (they travel with the broadcasts).

**Ideal-communication twin** (``twin=True``): the same teams run in lockstep with every
agent broadcasting at every check over ideal links, from the same initial states, with the
same reference, robot model, randomized parameters, position-noise and motion-disturbance
draws (the twin draws no random numbers of its own, so the main run's draws are those it has
without the twin). Each step reports ``‖X − X_ideal‖_F`` (``comm_error``) and the twin's
``‖δ_ideal‖_F``; both are 0 / equal to the main run's for the ``always`` trigger on ideal
links. The twin costs one more control product and dynamics update per step; it is off by
default.

**Divergence.** An environment whose ``‖δ‖_F`` (or its twin's) is not finite or exceeds
``DIVERGENCE_LIMIT · length_scale`` is flagged in :attr:`Simulator.diverged` (sticky until
its reset).

**Randomization.** ``randomize`` draws per environment at each of its resets, from uniform
ranges: ``"weights"`` (every edge weight of the same graph, so ``H = L + αM`` becomes a
per-environment ``(B, n, n)``; the threshold ``g`` stays the scenario's), ``"loss"`` and
``"noise"`` (``position_noise``). Batched random references are redrawn at every reset anyway.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from etc_envs.analysis import ExponentialThreshold
from etc_envs.dynamics import Dynamics, SingleIntegrator
from etc_envs.links import DelayMode, HoldMode, LinkConfig, Links
from etc_envs.randomization import check_randomize, draw
from etc_envs.references import Reference
from etc_envs.rng import PerEnvGenerator, RepeatedGenerator
from etc_envs.topology import Topology

__all__ = ["Simulator", "StepResult", "MESSAGE_KEYS", "DIVERGENCE_LIMIT",
           "REFERENCE_TABLE_LIMIT"]

#: ``‖δ‖_F`` above this many length scales marks an environment as diverged.
DIVERGENCE_LIMIT = 1e6
#: Largest ``B·(steps + 1)`` for which the reference is tabulated on the time grid.
REFERENCE_TABLE_LIMIT = 2**16
#: Per-step and cumulative radio message counts, fields of :class:`StepResult` and the core.
MESSAGE_KEYS = ("messages_sent", "messages_dropped", "messages_delivered")


@dataclass
class StepResult:
    """What one batched step produced (all arrays have leading axis ``B``)."""

    sent: np.ndarray          # (B, n+1) bool: agents that broadcast this step (forced included)
    forced: np.ndarray        # (B, n+1) bool: broadcasts forced by the safety cap
    disagreement: np.ndarray  # (B,) ‖δ(t + dt)‖_F after the step
    truncated: np.ndarray     # (B,) bool: horizon reached
    messages_sent: np.ndarray       # (B,) int: one per (broadcast, listening edge)
    messages_dropped: np.ndarray    # (B,) int: lost on the link
    messages_delivered: np.ndarray  # (B,) int: arrived this step (late ones included)
    diverged: np.ndarray | None = None           # (B,) bool: flagged as diverged (sticky)
    ideal_disagreement: np.ndarray | None = None  # (B,) the twin's ‖δ_ideal‖_F (twin only)
    comm_error: np.ndarray | None = None          # (B,) ‖X − X_ideal‖_F (twin only)


class Simulator:
    """Batched simulator of ``B`` leader-follower teams sharing one topology.

    Args:
        topology: the follower digraph, leader links and gain α.
        reference: leader trajectory; a batched reference must have ``batch_size == num_envs``.
        threshold: the scenario's trigger threshold ``g(t)`` (scales observations; the paper
            trigger baseline and the bounds use it).
        dt: control / trigger-check period in seconds.
        horizon: episode length in seconds (episodes are truncated there).
        num_envs: batch size ``B``.
        dynamics: :class:`~etc_envs.dynamics.Dynamics` (copied); single integrator by default.
        init_spread: followers start uniformly in a disc of this radius around ``x_L(0)``.
        offsets: formation offsets ``(n, 2)``: robot i's physical point is ``x_i + o_i``.
        length_scale: unit of disagreement in the reward (scenario units).
        safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap (``None``: off).
        seed: seed of the simulator's single ``numpy.random.Generator``.
        loss: probability that one message (broadcast × listening edge) is lost, in ``[0, 1)``.
        delay: message delay in steps (``delay_mode="random"``: the largest delay).
        delay_mode: ``"fixed"`` or ``"random"`` (uniform in ``0..delay`` per message).
        hold: ``"zero"`` (paper) or ``"first_order"`` (extension: receivers extrapolate with
            the sent velocity; see :mod:`etc_envs.links`).
        position_noise: standard deviation σ of each follower's own position measurement
            (scenario units; 0: exact).
        randomize: ``{"weights" | "loss" | "noise": (low, high)}`` drawn per episode.
        motion_noise: σ_w of the Wiener disturbance on every follower's motion
            (units/√s; 0: none).
        feedforward: add the leader-velocity estimate ``v̂_i`` to the control law.
        twin: run the ideal-communication twin in lockstep (``comm_error``).
        repeats: the batch is ``repeats`` copies of ``num_envs / repeats`` episodes: every
            random draw is made for one copy and repeated (:class:`RepeatedGenerator`), so
            several triggers evaluated on the copies see the same episodes (paired). Such a
            batch resets as a whole.

    Attributes:
        links: the :class:`~etc_envs.links.Links` model (receiver copies, messages in flight).
        messages_sent: cumulative messages per environment since its reset, ``(B,)``.
        messages_dropped: cumulative lost messages, ``(B,)``.
        messages_delivered: cumulative delivered messages, ``(B,)``.
        position_noise: per-environment σ of the position measurement, ``(B,)``.
        x_measured: the followers' measured positions ``x̃``, ``(B, n, 2)`` (``x`` itself
            while every σ is 0).
        diverged: environments flagged as diverged since their reset, ``(B,)`` bool.
        x_ideal: the twin's follower states, ``(B, n, 2)`` (``None`` without the twin).
        comm_error_integral: ``∫‖X − X_ideal‖_F dt`` since reset, ``(B,)`` (twin only).
        ideal_disagreement_integral: ``∫‖δ_ideal‖_F dt`` since reset, ``(B,)`` (twin only).
    """

    def __init__(self, topology: Topology, reference: Reference, threshold: ExponentialThreshold,
                 *, dt: float, horizon: float, num_envs: int = 1,
                 dynamics: Dynamics | None = None, init_spread: float = 1.0,
                 offsets: np.ndarray | None = None, length_scale: float = 1.0,
                 safety_threshold: float | None = None, seed: int | None = None,
                 loss: float = 0.0, delay: int = 0, delay_mode: DelayMode = "fixed",
                 hold: HoldMode = "zero", position_noise: float = 0.0,
                 randomize: Mapping[str, tuple[float, float]] | None = None,
                 motion_noise: float = 0.0, feedforward: bool = False,
                 twin: bool = False, repeats: int = 1) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        if not (np.isfinite(horizon) and horizon >= dt):
            raise ValueError(f"horizon must be finite and at least dt={dt}, got {horizon}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if int(repeats) < 1 or int(num_envs) % int(repeats):
            raise ValueError(f"repeats must be >= 1 and divide num_envs={num_envs}, "
                             f"got {repeats}")
        self.repeats = int(repeats)
        if not (np.isfinite(init_spread) and init_spread >= 0):
            raise ValueError(f"init_spread must be non-negative and finite, got {init_spread}")
        if not (np.isfinite(length_scale) and length_scale > 0):
            raise ValueError(f"length_scale must be positive and finite, got {length_scale}")
        if safety_threshold is not None and not (
                np.isfinite(safety_threshold) and safety_threshold > 0):
            raise ValueError(
                f"safety_threshold must be positive and finite or None, got {safety_threshold}")
        if not (np.isfinite(position_noise) and position_noise >= 0):
            raise ValueError(
                f"position_noise must be non-negative and finite, got {position_noise}")
        if not (np.isfinite(motion_noise) and motion_noise >= 0):
            raise ValueError(f"motion_noise must be non-negative and finite, got {motion_noise}")
        batch = getattr(reference, "batch_size", None)
        if batch is not None and batch != num_envs:
            raise ValueError(f"batched reference has batch_size {batch}, expected {num_envs}")
        self.topology = topology
        self.reference = reference
        self.threshold = threshold
        self.dt = float(dt)
        self.horizon = float(horizon)
        self.num_steps = int(round(self.horizon / self.dt))
        self.num_envs = int(num_envs)
        self.n = topology.n
        self.dynamics = copy.deepcopy(dynamics) if dynamics is not None else SingleIntegrator()
        self.init_spread = float(init_spread)
        self.length_scale = float(length_scale)
        self.safety_threshold = safety_threshold
        offsets = np.zeros((self.n, 2)) if offsets is None else np.asarray(offsets, float)
        if offsets.shape != (self.n, 2):
            raise ValueError(f"offsets must have shape ({self.n}, 2), got {offsets.shape}")
        self.offsets = offsets
        # H = L + αM and the leader input gain α·m: u = −H x̂ + α m x̂_L
        self._H = np.ascontiguousarray(topology.pinned_laplacian)
        self._in_weight = np.diag(topology.pinned_laplacian).copy()  # Σ_j w_ij + α m_i
        self.randomize = check_randomize(randomize)
        self.links = Links(LinkConfig(loss=loss, delay=delay, delay_mode=delay_mode, hold=hold),
                           topology, self.num_envs, lossy="loss" in self.randomize,
                           estimates=bool(feedforward))
        self._first_order = hold == "first_order"
        self.feedforward = bool(feedforward)
        self.motion_noise = float(motion_noise)
        self.twin = bool(twin)
        self._gains = self.links.gains
        self._own_gain = self._gains.sum(axis=1)[None, :, None]  # Σ_j w_ij + α m_i
        if "weights" in self.randomize:
            # per-environment weights on the same graph: H, gains and in-weights get axis B
            b1 = self.num_envs
            self._H = np.repeat(self._H[None], b1, axis=0)
            self._gains = np.repeat(self._gains[None], b1, axis=0)
            self._own_gain = np.repeat(self._own_gain, b1, axis=0)
            self._in_weight = np.repeat(self._in_weight[None], b1, axis=0)
        self._seed_generators(seed)
        b, n = self.num_envs, self.n
        self.t = np.zeros(b)
        self.steps = np.zeros(b, dtype=np.int64)
        # Internal layout is agent-major, (n+1, B, 2): row 0 is the leader, rows 1..n the
        # followers, so the control law's H x̂ is ONE (n, n) @ (n, 2B) product instead of B
        # tiny ones, and the sampling error of every agent is one subtraction. The public
        # attributes ``x``, ``x_hat``, ``leader_hat``, ``u`` (and ``x_measured``) are
        # (B, n, 2) / (B, 2) *views* onto that memory: reading and writing them in place
        # (``sim.x_hat[...] = ...``) reads and writes the simulator's state.
        self._pos = np.zeros((n + 1, b, 2))   # row 0: x_L(t) (cached, see _leader_now); 1..n: x
        self._xh = np.zeros((n + 1, b, 2))    # row 0: x̂_L; rows 1..n: x̂
        self._u = np.zeros((n, b, 2))         # control held over the current step
        self._meas = self._pos                # measured positions (a copy only with noise)
        self._neg_H = -self._H if self._H.ndim == 2 else None
        self._lead = (topology.alpha * topology.leader_access)[:, None, None]  # (n, 1, 1)
        self._lead_rows = np.flatnonzero(topology.leader_access)
        self._listener_count = self.links.listeners.astype(np.int64)  # messages per broadcast
        self._single_integrator = type(self.dynamics).advance is SingleIntegrator.advance
        # preallocated workspaces of the step
        self._work = np.empty((n + 1, b, 2))
        self._sq = np.empty((n + 1, b))
        self._dis_buf = np.empty((b, n, 2))
        # per-step caches, keyed on the bytes of ``t`` (so in-place writes to ``sim.t`` are
        # noticed; a bytes comparison is 5-10x cheaper than np.array_equal on small batches)
        # and invalidated by reset()
        self._xl_t = b""                      # key of x_L(t) held in _pos[0]
        self._t_grid: np.ndarray | None = None  # the times t reaches (reference tables)
        self._tables: tuple[np.ndarray, np.ndarray] | None = None
        self._table_arrays: tuple[np.ndarray, np.ndarray] | None = None
        self._env_range = np.arange(b)
        self._vl = np.zeros((b, 2))
        self._vl_t = b""                      # key of ẋ_L(t) held in _vl
        self._g = np.zeros(b)                 # g(t)
        self._g_t = b""
        self._err = np.zeros((b, n + 1))      # ‖e_i‖ per agent, (B, n+1)
        self._e = np.zeros((n + 1, b, 2))     # e_i itself, agent-major
        self._err_t = b""                     # key of _err and _e: t, and the state version
        self._err_version = -1
        self._version = 0                     # bumped by step() and reset()
        self.last_event = np.zeros((b, n + 1))
        self._has_event = np.zeros((b, n + 1), dtype=bool)
        self.events = np.zeros((b, n + 1), dtype=np.int64)
        self.forced_events = np.zeros((b, n + 1), dtype=np.int64)
        self.min_inter_event = np.full((b, n + 1), np.inf)
        self.disagreement_integral = np.zeros(b)
        self.initial_disagreement = np.zeros(b)
        self.max_follower_speed = np.zeros(b)
        self.max_hold_ratio = np.zeros(b)      # max ‖e_i‖/g(t) over agents that held
        self.broadcast_velocity = np.zeros((b, n + 1, 2))  # sent velocities (first-order hold)
        self.messages_sent = np.zeros(b, dtype=np.int64)
        self.messages_dropped = np.zeros(b, dtype=np.int64)
        self.messages_delivered = np.zeros(b, dtype=np.int64)
        self.position_noise = np.full(b, float(position_noise))
        self.diverged = np.zeros(b, dtype=bool)
        self._any_diverged = False
        self._noise = np.zeros((b, n, 2))     # this step's position-noise draws (σ included)
        if self.feedforward:
            self._ff_est = np.zeros((n, b, 2))      # v̂_i held since the last control update
            self._ff_sent = np.zeros((n, b, 2))     # v̂_j^b carried by j's last broadcast
            self._ff_mean = self._ff_weights()
        # the ideal-communication twin: its own follower states, row 0 mirrors x_L(t)
        self._tpos = self._tmeas = self._tu = self._twin_dynamics = None
        self.comm_error_integral = np.zeros(b)
        self.ideal_disagreement_integral = np.zeros(b)
        if self.twin:
            self._tpos = np.zeros((n + 1, b, 2))
            self._tmeas = self._tpos
            self._tu = np.zeros((n, b, 2))
            self._twin_dynamics = copy.deepcopy(self.dynamics)
            if self.feedforward:
                self._tff_est = np.zeros((n, b, 2))
        self._make_views()
        self.reset()

    def _seed_generators(self, seed: int | list[int] | None) -> None:
        """The simulator's generator and the disturbance generator spawned from it.

        A list of ``num_envs`` seeds gives every environment its own generator
        (:class:`PerEnvGenerator`).
        """
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"a list of seeds needs one per environment "
                                 f"({self.num_envs}), got {len(seed)}")
            if self.repeats > 1:
                raise ValueError("a repeated batch takes one seed, not one per environment")
            self.rng = PerEnvGenerator([np.random.default_rng(s) for s in seed])
            self.disturbance_rng = self.rng.spawn(1)[0]
            return
        self.rng = np.random.default_rng(seed)
        if self.repeats > 1:
            self.rng = RepeatedGenerator(self.rng, self.repeats, self.num_envs)
        # spawning does not draw from ``rng``: its stream is what it was without disturbances
        self.disturbance_rng = self.rng.spawn(1)[0]

    def reseed(self, index: int, seed: int) -> None:
        """Give environment ``index`` a fresh generator seeded ``seed``.

        Its next reset draws from it, as a one-environment simulator seeded ``seed`` would.

        Raises:
            ValueError: the simulator does not keep one generator per environment (seed it
                with a list first, ``reset(seed=[...])``).
        """
        if not isinstance(self.rng, PerEnvGenerator):
            raise ValueError("reseed needs per-environment generators: reset(seed=[...]) "
                             "first")
        gen = np.random.default_rng(seed)
        self.rng.generators[index] = gen
        self.disturbance_rng.generators[index] = gen.spawn(1)[0]

    def _ff_weights(self) -> np.ndarray:
        """Feed-forward averaging weights ``w_ij / Σ_j w_ij`` (0 on leader-hearing rows).

        ``(n, n)``, or ``(B, n, n)`` with randomized weights.
        """
        w = self._gains[..., 1:]
        total = w.sum(axis=-1, keepdims=True)
        hears = self.topology.leader_access[:, None] > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(hears | (total == 0), 0.0, w / total)
        return np.ascontiguousarray(out)

    #: attributes that are views onto other buffers: rebuilt, not copied, by copy / pickle
    _VIEWS = ("_x_view", "_xh_view", "_u_view", "_meas_view", "_xh_flat", "_work_n",
              "_tx_view", "_tmeas_view")

    def _make_views(self) -> None:
        n, b = self.n, self.num_envs
        self._x_view = self._pos[1:].transpose(1, 0, 2)
        self._xh_view = self._xh[1:].transpose(1, 0, 2)
        self._u_view = self._u.transpose(1, 0, 2)
        self._meas_view = (self._x_view if self._meas is self._pos
                           else self._meas[1:].transpose(1, 0, 2))
        self._xh_flat = self._xh[1:].reshape(n, 2 * b)  # (n, 2B) views for the product
        self._work_n = self._work[1:]
        self._tx_view = self._tmeas_view = None
        if self._tpos is not None:
            self._tx_view = self._tpos[1:].transpose(1, 0, 2)
            self._tmeas_view = (self._tx_view if self._tmeas is self._tpos
                                else self._tmeas[1:].transpose(1, 0, 2))

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    # ------------------------------------------------------------ state views
    # (B, n, 2) views onto the agent-major buffers; assigning writes in place.
    @property
    def x(self) -> np.ndarray:
        """Agreement states ``X`` (physical point minus offset), ``(B, n, 2)`` (a view)."""
        return self._x_view

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._x_view[...] = value

    @property
    def x_hat(self) -> np.ndarray:
        """Last broadcast follower states ``x̂``, ``(B, n, 2)`` (a view)."""
        return self._xh_view

    @x_hat.setter
    def x_hat(self, value: np.ndarray) -> None:
        self._xh_view[...] = value

    @property
    def leader_hat(self) -> np.ndarray:
        """Last broadcast leader state ``x̂_L``, ``(B, 2)`` (a view)."""
        return self._xh[0]

    @leader_hat.setter
    def leader_hat(self, value: np.ndarray) -> None:
        self._xh[0] = value

    @property
    def u(self) -> np.ndarray:
        """Control held over the current step, ``(B, n, 2)`` (a view)."""
        return self._u_view

    @u.setter
    def u(self, value: np.ndarray) -> None:
        self._u_view[...] = value

    @property
    def x_measured(self) -> np.ndarray:
        """Measured follower positions ``x̃``, ``(B, n, 2)``: ``x`` itself while every σ is 0."""
        return self._meas_view

    @property
    def x_ideal(self) -> np.ndarray | None:
        """The twin's follower states ``(B, n, 2)`` (a view; ``None`` without the twin)."""
        return self._tx_view

    def invalidate_cache(self) -> None:
        """Forget the per-step caches (``x_L(t)``, ``ẋ_L(t)``, ``‖e_i‖``).

        The caches notice writes to ``t`` and every step and reset; call this after writing
        other state (``x``, ``x_hat``, ``leader_hat``) in place between a trigger's
        :meth:`sampling_error_norm` and :meth:`step`, or after changing the reference.
        """
        self._xl_t = self._vl_t = self._g_t = b""
        self._err_version = -1
        self._version += 1
        self._tables = None   # rebuilt at the next reset (the reference may have changed)

    # ------------------------------------------------------------------ reset
    def reset(self, indices: np.ndarray | int | None = None,
              seed: int | list[int] | None = None) -> None:
        """Reset all environments (``indices=None``), one (an int) or several (an array).

        Args:
            indices: which environments to reset.
            seed: when given, re-seed the simulator's generator first; a list of
                ``num_envs`` seeds gives each environment a generator of its own (each then
                draws what a one-environment simulator with that seed draws).
        """
        if seed is not None:
            self._seed_generators(seed)
        if indices is None:
            idx = np.arange(self.num_envs)
        else:
            idx = np.atleast_1d(np.asarray(indices, dtype=np.int64))
            if idx.size and (idx.min() < 0 or idx.max() >= self.num_envs):
                raise ValueError(f"env indices must lie in 0..{self.num_envs - 1}, got {idx}")
        m = len(idx)
        # the draws of a partial reset come from the reset environments' own generators
        rng = self.rng.for_rows(idx) if (indices is not None and isinstance(
            self.rng, PerEnvGenerator)) else self.rng
        self.reference.resample(rng, idx if indices is not None else None)
        self.dynamics.reset(self.num_envs, self.n, rng,
                            None if indices is None else idx)
        self.invalidate_cache()
        self._build_reference_tables()
        self.t[idx] = 0.0
        self.steps[idx] = 0
        x_l0 = self._leader_now()[idx]  # (m, 2)
        radius = self.init_spread * np.sqrt(rng.uniform(size=(m, self.n)))
        angle = rng.uniform(0.0, 2 * np.pi, size=(m, self.n))
        start = x_l0[:, None, :] + np.stack(
            [radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
        self.x[idx] = start
        self.x_hat[idx] = start
        self.leader_hat[idx] = x_l0
        self.last_event[idx] = 0.0
        self._has_event[idx] = False
        self.events[idx] = 0
        self.forced_events[idx] = 0
        self.min_inter_event[idx] = np.inf
        self.disagreement_integral[idx] = 0.0
        self.max_follower_speed[idx] = 0.0
        self.max_hold_ratio[idx] = 0.0
        self.initial_disagreement[idx] = np.linalg.norm(
            (start - x_l0[:, None, :]).reshape(m, -1), axis=1)
        self.messages_sent[idx] = 0
        self.messages_dropped[idx] = 0
        self.messages_delivered[idx] = 0
        self.diverged[idx] = False
        self._any_diverged = bool(self.diverged.any())
        self.comm_error_integral[idx] = 0.0
        self.ideal_disagreement_integral[idx] = 0.0
        if self.feedforward:  # the reset broadcast carries ẋ_L(0) to every robot
            self._ff_sent[:, idx] = self._leader_velocity_now()[idx]
        # the reset broadcast: followers at rest, the leader with its reference velocity
        self.broadcast_velocity[idx] = 0.0
        self.broadcast_velocity[idx, 0] = self._leader_velocity_now()[idx]
        self.links.reset(idx, np.concatenate([x_l0[:, None], start], axis=1),
                         self.broadcast_velocity[idx],
                         self._sent_estimates()[idx] if self.feedforward else None)
        self._draw_randomized(idx, rng)
        self._measure(None if indices is None else idx, rng)
        if indices is None:
            self._control_into(self._u)
        else:
            u = np.empty_like(self._u)
            self._control_into(u)
            self._u[:, idx] = u[:, idx]
        if self.twin:
            self._reset_twin(idx)

    def _reset_twin(self, idx: np.ndarray) -> None:
        """Start the twin of environments ``idx`` from the main run's state."""
        self._tpos[:, idx] = self._pos[:, idx]
        if self._meas is self._pos:
            self._tmeas = self._tpos
        else:
            if self._tmeas is self._tpos:
                self._tmeas = self._tpos.copy()
            self._tmeas[:, idx] = self._meas[:, idx]
        self._make_views()
        self._twin_dynamics.copy_state(self.dynamics, idx)
        if self.feedforward:
            self._tff_est[:, idx] = self._ff_est[:, idx]

    def _draw_randomized(self, idx: np.ndarray, rng) -> None:  # noqa: ANN001
        """Draw and apply the randomized parameters of environments ``idx`` from ``rng``."""
        if not self.randomize:
            return
        n = self.n
        drawn = draw(self.randomize, self.links.gains[:, 1:] > 0, len(idx), rng)
        if drawn.weights is not None:
            w = drawn.weights
            lead = self.topology.alpha * self.topology.leader_access
            h = -w
            diag = w.sum(axis=2) + lead
            h[:, np.arange(n), np.arange(n)] = diag
            self._H[idx] = h
            self._gains[idx, :, 1:] = w
            self._own_gain[idx, :, 0] = diag
            self._in_weight[idx] = diag
            if self.feedforward:
                self._ff_mean = self._ff_weights()
        if drawn.loss is not None:
            self.links.set_loss(idx, drawn.loss)
        if drawn.noise is not None:
            self.position_noise[idx] = drawn.noise

    # ---------------------------------------------------------------- caches
    def _build_reference_tables(self) -> None:
        """Tabulate ``x_L`` and ``ẋ_L`` on the episode's time grid (small batches only).

        The grid is the times the simulator reaches, ``0, dt, dt + dt, ...`` accumulated as
        ``t += dt`` does, so a table entry is the value the reference returns at that ``t``
        (references are elementwise in time). Looking a value up costs ~1 µs where evaluating
        the reference costs ~10 µs, which dominates a small batch's step. Large batches (more
        than ``REFERENCE_TABLE_LIMIT`` entries) evaluate the reference every step. The tables
        are filled in place, in chunks of time, so resets allocate nothing that stays.
        """
        steps, b = self.num_steps, self.num_envs
        if b * (steps + 1) > REFERENCE_TABLE_LIMIT:
            self._tables = None
            return
        if self._t_grid is None:
            grid = np.full(steps + 1, self.dt)
            grid[0] = 0.0
            self._t_grid = np.add.accumulate(grid)   # sequential sums, as t += dt
        if self._table_arrays is None:
            self._table_arrays = (np.empty((steps + 1, b, 2)), np.empty((steps + 1, b, 2)))
        pos, vel = self._table_arrays
        ref = self.reference
        for lo in range(0, steps + 1, 512):
            times = self._t_grid[lo:lo + 512]
            if ref.batch_size is None:
                pos[lo:lo + 512] = ref.position(times)[:, None]
                vel[lo:lo + 512] = ref.velocity(times)[:, None]
            else:
                grid = np.broadcast_to(times, (b, times.size))
                pos[lo:lo + 512] = ref.position(grid).transpose(1, 0, 2)
                vel[lo:lo + 512] = ref.velocity(grid).transpose(1, 0, 2)
        self._tables = self._table_arrays

    def _table_rows(self) -> np.ndarray | None:
        """Row of every environment in the reference tables, or ``None`` if ``t`` is off-grid."""
        if self._tables is None:
            return None
        steps = self.steps
        if steps.max() > self.num_steps or self._t_grid[steps].tobytes() != self.t.tobytes():
            return None
        return steps

    def _reference_at(self, fn, t: np.ndarray) -> np.ndarray:
        """``fn(t)`` for a reference method (``position`` / ``velocity``).

        A shared reference at one common time is evaluated once and broadcast (it is
        elementwise, so the numbers are the same).
        """
        if self.reference.batch_size is None and t.size > 1 and t[0] == t.min() == t.max():
            return fn(t[:1])
        return fn(t)

    def _leader_now(self) -> np.ndarray:
        """``x_L(t)``, ``(B, 2)``, evaluated once per distinct ``t`` (held in ``_pos[0]``)."""
        key = self.t.tobytes()
        if key != self._xl_t:
            rows = self._table_rows()
            if rows is None:
                self._pos[0] = self._reference_at(self.reference.position, self.t)
            else:
                self._pos[0] = self._tables[0][rows, self._env_range]
            if self._meas is not self._pos:
                self._meas[0] = self._pos[0]
            self._xl_t = key
        return self._pos[0]

    def _leader_velocity_now(self) -> np.ndarray:
        """``ẋ_L(t)``, ``(B, 2)``, evaluated once per distinct ``t``."""
        key = self.t.tobytes()
        if key != self._vl_t:
            rows = self._table_rows()
            if rows is None:
                self._vl[...] = self._reference_at(self.reference.velocity, self.t)
            else:
                self._vl[...] = self._tables[1][rows, self._env_range]
            self._vl_t = key
        return self._vl

    # --------------------------------------------------------------- queries
    def leader_position(self) -> np.ndarray:
        """``x_L(t)`` for every environment, ``(B, 2)`` (a fresh array)."""
        return self._leader_now().copy()

    def leader_velocity(self, copy: bool = True) -> np.ndarray:
        """``ẋ_L(t)`` for every environment, ``(B, 2)`` (``copy=False``: the cached array)."""
        v = self._leader_velocity_now()
        return v.copy() if copy else v

    def sampling_error(self, copy: bool = True) -> np.ndarray:
        """``e = x̂ − x(t)`` per agent, ``(B, n+1, 2)``; column 0 is the leader's ``e_L``.

        With first-order hold ``x̂`` is the extrapolation ``x̂ + v̂·(t − t_last)`` that the
        agent's receivers use. ``copy=False`` returns a read-only view of the per-step cache.
        """
        self.sampling_error_norm()   # computes e once per step (agent-major, cached)
        view = self._e.transpose(1, 0, 2)
        return view.copy() if copy else view

    @property
    def in_weights(self) -> np.ndarray:
        """Each follower's in-weight ``Σ_j w_ij + α m_i``, ``(n,)`` (``(B, n)`` randomized)."""
        return self._in_weight

    @property
    def any_diverged(self) -> bool:
        """Whether any environment is flagged as diverged."""
        return self._any_diverged

    def sampling_error_norm(self) -> np.ndarray:
        """``‖e_i‖`` per agent, ``(B, n+1)`` (column 0: the leader), computed once per step.

        The same numbers as ``np.linalg.norm(sim.sampling_error(), axis=-1)``. The result is
        cached until the next :meth:`step` / :meth:`reset` or a write to ``t`` (so a trigger
        and the step share one computation); treat it as read-only.
        """
        key = self.t.tobytes()
        if self._err_version == self._version and key == self._err_t:
            return self._err
        self._leader_now()  # row 0 of _pos / _meas holds x_L(t): e_L = x̂_L − x_L(t)
        e = self._e
        np.subtract(self._xh, self._meas, out=e)
        if self._first_order:
            e += self._extrapolation().transpose(1, 0, 2)
        sq = np.multiply(e, e, out=self._work)
        np.add(sq[..., 0], sq[..., 1], out=self._sq)
        np.sqrt(self._sq, out=self._sq)
        self._err[...] = self._sq.T
        self._err_t = key
        self._err_version = self._version
        return self._err

    def _measure(self, indices: np.ndarray | None = None, rng=None) -> None:  # noqa: ANN001
        """Draw position measurements ``x̃ = x + N(0, σ²)`` for ``indices`` (all: ``None``).

        ``rng`` draws them (default: the simulator's generator).
        """
        if not self.position_noise.any():
            self._meas = self._pos
            self._meas_view = self._x_view
            if self._tpos is not None and self._tmeas is not self._tpos:
                self._tmeas = self._tpos
                self._make_views()
            return
        if self._meas is self._pos:
            self._meas = self._pos.copy()
            self._meas_view = self._meas[1:].transpose(1, 0, 2)
        rows = slice(None) if indices is None else indices
        x = self.x[rows]
        sigma = self.position_noise[rows, None, None]
        noise = (self.rng if rng is None else rng).standard_normal(x.shape) * sigma
        self._meas_view[rows] = x + noise
        if self._tpos is not None:
            # the twin measures with the same noise draws
            if self._tmeas is self._tpos:
                self._tmeas = self._tpos.copy()
                self._make_views()
            self._tmeas_view[rows] = self._tx_view[rows] + noise

    def _extrapolation(self) -> np.ndarray:
        """First-order hold: ``v̂·(t − t_last)`` per agent, ``(B, n+1, 2)``."""
        age = self.t[:, None] - self.last_event
        return self.broadcast_velocity * age[..., None]

    def threshold_value(self) -> np.ndarray:
        """The scenario's trigger threshold ``g(t)``, ``(B,)`` (cached per ``t``; read-only)."""
        key = self.t.tobytes()
        if key != self._g_t:
            self._g = np.array(self.threshold(self.t), dtype=float)
            self._g.flags.writeable = False
            self._g_t = key
        return self._g

    def local_disagreement(self) -> np.ndarray:
        """``z_i = Σ_j w_ij (x̂_i − x̂_j) + α m_i (x̂_i − x̂_L)``, ``(B, n, 2)``.

        ``z_i = −u_i``; with feed-forward ``z_i = v̂_i − u_i``.
        """
        if self.feedforward:
            return np.subtract(self._ff_est, self._u).transpose(1, 0, 2).copy()
        return np.negative(self.u, order="C")

    def disagreement(self) -> np.ndarray:
        """``‖δ(t)‖_F`` with ``δ = X − 1 ⊗ x_L`` (eq. disagreementMatrix), ``(B,)``."""
        return self._disagreement_of(self._pos)

    def _disagreement_of(self, pos: np.ndarray) -> np.ndarray:
        """``‖X − 1 ⊗ x_L‖_F`` for the followers of an agent-major ``pos``, ``(B,)``."""
        d = self._dis_buf
        # δ in the agent-major layout, then transposed to (B, n, 2) as complex pairs (fast)
        np.subtract(pos[1:], self._leader_now(), out=self._work_n)
        d.view(np.complex128)[..., 0] = self._work_n.view(np.complex128)[..., 0].T
        return np.sqrt(np.einsum("bij,bij->b", d, d))

    def ideal_disagreement(self) -> np.ndarray:
        """The twin's ``‖δ_ideal(t)‖_F``, ``(B,)``.

        Raises:
            RuntimeError: the simulator runs without the twin.
        """
        self._need_twin("ideal_disagreement")
        return self._disagreement_of(self._tpos)

    def comm_error(self) -> np.ndarray:
        """``‖X(t) − X_ideal(t)‖_F`` over the followers, ``(B,)``.

        Raises:
            RuntimeError: the simulator runs without the twin.
        """
        self._need_twin("comm_error")
        d = np.subtract(self._pos[1:], self._tpos[1:], out=self._work_n)
        return np.sqrt(np.einsum("ibk,ibk->b", d, d))

    def _need_twin(self, what: str) -> None:
        if not self.twin:
            raise RuntimeError(f"{what} needs the ideal-communication twin: build the "
                               "simulator with twin=True")

    def follower_disagreement(self) -> np.ndarray:
        """Per-robot ``‖x_i − x_L‖``, ``(B, n)``."""
        d = np.subtract(self.x, self._leader_now()[:, None, :], out=self._dis_buf)
        return np.linalg.norm(d, axis=-1)

    def positions(self) -> np.ndarray:
        """Physical points ``x_i + o_i`` (formation offsets applied), ``(B, n, 2)``."""
        return np.add(self.x, self.offsets, order="C")

    def _ideal_control_into(self, xh: np.ndarray, out: np.ndarray,
                            flat: np.ndarray | None = None) -> None:
        """Eq. controlLaw on ideal links, ``u = −H x̂ + α m x̂_L``, into ``out`` ``(n, B, 2)``.

        ``xh`` is an agent-major ``(n+1, B, 2)`` buffer of broadcast values (row 0: x̂_L);
        ``flat`` its rows 1..n as ``(n, 2B)`` when the caller has that view already.
        """
        if self._neg_H is not None:
            # one (n, n) @ (n, 2B) product
            if flat is None:
                flat = xh[1:].reshape(self.n, -1)
            np.matmul(self._neg_H, flat, out=out.reshape(self.n, -1))
        else:
            # per-environment H (randomized weights): B products
            out.transpose(1, 0, 2)[...] = -np.matmul(self._H, xh[1:].transpose(1, 0, 2))
        rows = self._lead_rows
        if 2 * len(rows) <= self.n:   # few robots hear the leader: only their rows
            lead = self._dis_buf[:, 0]
            for i in rows:
                np.multiply(self._lead[i], xh[0], out=lead)
                np.add(out[i], lead, out=out[i])
        elif len(rows):
            lead = np.multiply(self._lead, xh[0], out=self._work_n)
            np.add(out, lead, out=out)

    def _sent_estimates(self) -> np.ndarray:
        """Every agent's last broadcast leader-velocity estimate, ``(B, n+1, 2)``.

        Column 0 (the leader) carries ``ẋ_L(t)``; receivers that hear the leader use the
        exact velocity anyway.
        """
        out = np.empty((self.num_envs, self.n + 1, 2))
        out[:, 0] = self._leader_velocity_now()
        out[:, 1:] = self._ff_sent.transpose(1, 0, 2)
        return out

    def _feedforward(self, sent: np.ndarray) -> np.ndarray:
        """Leader-velocity estimates ``v̂_i`` ``(n, B, 2)`` from the broadcast ones ``sent``."""
        if self._ff_mean.ndim == 2:
            est = np.matmul(self._ff_mean, sent.reshape(self.n, -1)).reshape(sent.shape)
        else:
            est = np.matmul(self._ff_mean, sent.transpose(1, 0, 2)).transpose(1, 0, 2)
            est = np.ascontiguousarray(est)
        est[self._lead_rows] = self._leader_velocity_now()
        return est

    def _control_into(self, out: np.ndarray) -> None:
        """The control law on last-broadcast values, written to ``out`` ``(n, B, 2)``."""
        if not self.links.copies:
            if self._first_order:  # every receiver extrapolates the same broadcast
                self._ideal_control_into(self._xh + self._extrapolation().transpose(1, 0, 2),
                                         out)
            else:
                self._ideal_control_into(self._xh, out, self._xh_flat)
            if self.feedforward:
                self._ff_est = self._feedforward(self._ff_sent)
                np.add(out, self._ff_est, out=out)
            return
        # on each receiver's own copies:
        # u_i = −(Σ_j w_ij + α m_i) x̂_i + Σ_j w_ij x̂_j^(i) + α m_i x̂_L^(i)
        own = self.x_hat
        if self._first_order:
            own = own + self._extrapolation()[:, 1:]
        subscripts = "bij,bijk->bik" if self._gains.ndim == 3 else "ij,bijk->bik"
        u = np.einsum(subscripts, self._gains, self.links.received(self.t))
        u -= self._own_gain * own
        out.transpose(1, 0, 2)[...] = u
        if self.feedforward:
            # each receiver averages its own copies of its neighbours' estimates
            sub = "bij,bijk->bik" if self._ff_mean.ndim == 3 else "ij,bijk->bik"
            est = np.einsum(sub, self._ff_mean, self.links.estimate[:, :, 1:])
            est = np.ascontiguousarray(est.transpose(1, 0, 2))
            est[self._lead_rows] = self._leader_velocity_now()
            self._ff_est = est
            np.add(out, est, out=out)

    def _advance(self, pos: np.ndarray, u: np.ndarray, dynamics: Dynamics) -> None:
        """Move the followers of an agent-major ``pos`` under the held control ``u``.

        The twin's motion; :meth:`step` inlines the same for the main run (the B = 1 path is
        call-overhead bound).
        """
        if self._single_integrator:
            # ẋ = u held over dt (SingleIntegrator.advance, in place on the agent-major state)
            work = self._work_n
            np.multiply(u, self.dt, out=work)
            np.add(pos[1:], work, out=pos[1:])
        else:
            dynamics.advance(pos[1:].transpose(1, 0, 2), u.transpose(1, 0, 2), self.dt)

    def _flag_divergence(self, dis: np.ndarray) -> None:
        """Flag environments whose ``dis`` is not finite or above the divergence limit."""
        ok = dis <= DIVERGENCE_LIMIT * self.length_scale   # NaN compares False: flagged too
        if np.count_nonzero(ok) != ok.size:   # (cheaper than ok.all() on small batches)
            self.diverged |= ~ok
            self._any_diverged = True

    def _twin_step(self) -> None:
        """The twin broadcasts at every check over ideal links: its control, then its motion."""
        x_l = self._leader_now()
        self._tpos[0] = x_l
        if self._tmeas is not self._tpos:
            self._tmeas[0] = x_l
        self._ideal_control_into(self._tmeas, self._tu)
        if self.feedforward:
            # every twin robot re-broadcasts its estimate at every check
            self._tff_est = self._feedforward(self._tff_est)
            np.add(self._tu, self._tff_est, out=self._tu)
        self._advance(self._tpos, self._tu, self._twin_dynamics)

    def _control(self) -> np.ndarray:
        """The control law as a fresh ``(B, n, 2)`` array (see :meth:`_control_into`)."""
        out = np.empty((self.n, self.num_envs, 2))
        self._control_into(out)
        return out.transpose(1, 0, 2)

    # ------------------------------------------------------------------ step
    def step(self, send: np.ndarray) -> StepResult:
        """Advance every environment by ``dt``.

        Args:
            send: ``(B, n+1)`` send mask (column 0: the leader): bool, or integers 0/1.

        Returns:
            A :class:`StepResult`.

        Raises:
            ValueError: a mask of another shape, another dtype (float, complex) or other
                values.
        """
        send = np.asarray(send)
        expected = (self.num_envs, self.n + 1)
        if send.shape != expected:
            raise ValueError(f"send mask has shape {send.shape}, expected {expected}")
        kind = send.dtype.kind
        if kind != "b":
            # only 0/1 integers are a mask: 2, -1, 0.5, NaN or complex are not broadcasts
            if kind not in "iu":
                raise ValueError(f"send mask must be bool or 0/1 integers, got dtype "
                                 f"{send.dtype}")
            if send.size and (send.min() < 0 or send.max() > 1):
                raise ValueError("send mask entries must be 0 (hold) or 1 (broadcast), got "
                                 f"values in [{send.min()}, {send.max()}]")
        send = send.astype(bool)  # our own copy (returned in the StepResult)
        err = self.sampling_error_norm()  # (B, n+1), shared with a trigger that asked for it
        self._leader_now()                # x_L(t) in row 0 of _pos (and _meas)
        if self.safety_threshold is not None:
            forced = (err >= self.safety_threshold) & ~send
            send |= forced
        else:
            forced = np.zeros(send.shape, dtype=bool)
        # who sends, as flat indices: env-major (b·(n+1) + j) and agent-major (j·B + b);
        # scatter / gather on these beats masked updates (np.copyto(where=...)) by far
        n1, b = self.n + 1, self.num_envs
        flat = np.flatnonzero(send)
        env, agent = np.divmod(flat, n1)
        major = agent * b + env
        # the theorem needs ‖e_i‖ < g(t) for every agent that holds: record the worst ratio
        # (max_i ‖e_i‖/g = (max_i ‖e_i‖)/g exactly: rounding is monotonic)
        held = self._sq
        held[...] = err.T
        held.reshape(-1)[major] = 0.0
        held_ratio = held.max(axis=0)
        held_ratio /= self.threshold_value()
        np.maximum(self.max_hold_ratio, held_ratio, out=self.max_hold_ratio)
        # broadcasts: x̂ ← x(t) (x̃ with noise) and x̂_L ← x_L(t) for the agents that send
        # (each (x, y) pair moved as one complex128, bit for bit)
        xh = self._xh.view(np.complex128).reshape(-1)
        xh[major] = self._meas.view(np.complex128).reshape(-1)[major]
        # inter-event times count between broadcasts made in steps (not the reset broadcast)
        t_sent = self.t[env]
        last = self.last_event.reshape(-1)
        has = self._has_event.reshape(-1)
        again = has[flat]
        k = flat[again]
        gaps = self.min_inter_event.reshape(-1)
        gaps[k] = np.minimum(gaps[k], t_sent[again] - last[k])
        has[flat] = True
        last[flat] = t_sent
        self.events += send
        if self.safety_threshold is not None:
            self.forced_events += forced
        if self.feedforward:   # a broadcast carries the sender's leader-velocity estimate
            rows = major[agent > 0] - b   # followers' flat indices into (n, B)
            self._ff_sent.reshape(-1, 2)[rows] = self._ff_est.reshape(-1, 2)[rows]
        if self._first_order:
            vel = np.concatenate([self._leader_velocity_now()[:, None], self.u], axis=1)
            np.copyto(self.broadcast_velocity, vel, where=send[..., None])
        if self.links.copies:
            values = np.concatenate([self.leader_hat[:, None], self.x_hat], axis=1)
            n_sent, n_dropped, n_delivered = self.links.transmit(
                send, values, self.broadcast_velocity, self.steps, self.t, self.rng,
                self._sent_estimates() if self.feedforward else None)
            self.messages_dropped += n_dropped
        else:
            n_sent = np.matmul(send, self._listener_count)   # messages: listeners of senders
            n_dropped = np.zeros(self.num_envs, dtype=np.int64)
            n_delivered = n_sent
        self.messages_sent += n_sent
        self.messages_delivered += n_delivered
        # control from last-broadcast values, held over the step
        self._control_into(self._u)
        # max_i ‖u_i‖ = sqrt(max_i ‖u_i‖²) exactly (sqrt is monotonic)
        work = self._work_n
        np.multiply(self._u, self._u, out=work)
        sq = self._sq[1:]
        np.add(work[..., 0], work[..., 1], out=sq)
        speed = sq.max(axis=0)
        np.sqrt(speed, out=speed)
        np.maximum(self.max_follower_speed, speed, out=self.max_follower_speed)
        if self.twin:
            self._twin_step()
        if self._single_integrator:
            # ẋ = u held over dt (SingleIntegrator.advance, in place on the agent-major state)
            np.multiply(self._u, self.dt, out=work)
            np.add(self._pos[1:], work, out=self._pos[1:])
        else:
            self.dynamics.advance(self.x, self.u, self.dt)
        if self.motion_noise > 0:
            kick = self.disturbance_rng.standard_normal((b, self.n, 2)).transpose(1, 0, 2)
            kick *= self.motion_noise * np.sqrt(self.dt)
            self._pos[1:] += kick
            if self.twin:
                self._tpos[1:] += kick
        self._version += 1
        self._measure()
        self.t += self.dt
        self.steps += 1
        dis = self._disagreement_of(self._pos)
        self.disagreement_integral += dis * self.dt
        self._flag_divergence(dis)
        ideal = comm = None
        if self.twin:
            ideal = self.ideal_disagreement()
            comm = self.comm_error()
            self.ideal_disagreement_integral += ideal * self.dt
            self.comm_error_integral += comm * self.dt
            self._flag_divergence(ideal)
        truncated = self.steps >= self.num_steps
        return StepResult(sent=send, forced=forced, disagreement=dis, truncated=truncated,
                          messages_sent=n_sent, messages_dropped=n_dropped,
                          messages_delivered=n_delivered, diverged=self.diverged.copy(),
                          ideal_disagreement=ideal, comm_error=comm)

"""Batched event-triggered leader-follower simulator: the physics (no RL, no Gymnasium).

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
   disagreementMatrix) and the episode statistics (:mod:`etc_envs.sim.episode`) are updated.

At reset every agent's ``x̂`` is its initial state (the initial broadcast at ``t = 0``, not
counted as an event, and not the start of an inter-event time). There is no Python loop
over robots or environments in :meth:`Simulator.step`. The settings come from one
:class:`~etc_envs.sim.params.SimParams`.

**Links** (:mod:`etc_envs.sim.links`). With packet loss or delay each receiver ``i`` holds its
own copy ``x̂_j^(i)`` of every agent it listens to and the control law uses them; events are
counted at the sender, messages per (broadcast, listening edge). A first-order hold
(receivers extrapolate with the sent velocity) on links that deliver every message at once is
the same for every receiver and uses the shared broadcast values.

**Shared channel** (:mod:`etc_envs.sim.channel`). With ``LinkConfig.capacity = C`` at most
``C`` broadcasts per step get through per team (collisions or a queue beyond); a lost one
counts as an event at its sender, as a lost message does, and :attr:`Simulator.collided`
tells the sender (snapshots carry it).

**Position noise.** With ``position_noise = σ > 0`` each follower measures its own position
as ``x̃_i = x_i + N(0, σ² I)``, drawn afresh after every step; its sampling error is
``x̂_i − x̃_i`` and a broadcast sends ``x̃_i``. Disagreement metrics use the true ``x``.

**Motion disturbances.** With ``motion_noise = σ_w > 0`` every follower's motion is
perturbed by a Wiener process, ``x ← x + σ_w·√dt·ξ`` after each step, drawn from a generator
of its own (spawned from the simulator's), so a trigger that draws random numbers does not
change the disturbances other triggers see.

**Also:** leader-velocity feed-forward (:mod:`etc_envs.sim.feedforward`), the
ideal-communication twin (:mod:`etc_envs.sim.twin`), per-episode randomization
(:mod:`etc_envs.sim.randomization`), paired and per-environment generators
(:mod:`etc_envs.sim.rng`).

**Divergence.** An environment whose ``‖δ‖_F`` (or its twin's) is not finite or exceeds
``DIVERGENCE_LIMIT · length_scale`` is flagged in ``stats.diverged`` (sticky until reset).
"""

from __future__ import annotations

import copy
import hashlib
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any, cast

import numpy as np

from etc_envs.analysis import ExponentialThreshold
from etc_envs.checks import UsageError, check_memory, integer, optional, real
from etc_envs.checks import indices as check_indices
from etc_envs.sim import fast
from etc_envs.sim.broadcasts import Broadcasts
from etc_envs.sim.control import ControlLaw
from etc_envs.sim.dynamics import Dynamics, SingleIntegrator
from etc_envs.sim.episode import EpisodeStats
from etc_envs.sim.links import LinkConfig, Links
from etc_envs.sim.params import SimParams
from etc_envs.sim.randomization import apply_draws, initial_states
from etc_envs.sim.references import REFERENCE_TABLE_LIMIT, LeaderSignal, Reference
from etc_envs.sim.rng import Generators
from etc_envs.sim.sparse import EdgeGraph, EdgeLinks, SparseControlLaw, use_sparse
from etc_envs.sim.twin import IdealTwin
from etc_envs.topology import Topology

__all__ = ["Simulator", "Snapshot", "StepResult", "MESSAGE_KEYS", "DIVERGENCE_LIMIT",
           "REFERENCE_TABLE_LIMIT"]

#: ``‖δ‖_F`` above this many length scales marks an environment as diverged.
DIVERGENCE_LIMIT = 1e6
#: Per-step and cumulative radio message counts, fields of :class:`StepResult` and the core.
MESSAGE_KEYS = ("messages_sent", "messages_dropped", "messages_delivered")
_STATS = frozenset(f.name for f in fields(EpisodeStats))
#: Settings of :class:`SimParams` also read as simulator attributes (``sim.horizon``, ...).
_SETTINGS = frozenset({"horizon", "init_spread", "length_scale", "motion_noise",
                       "feedforward", "twin"})


def _digest(*parts: Any) -> str:
    """A short SHA-256 of ``parts`` (arrays by dtype, shape and bytes; the rest by ``repr``)."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            data = np.ascontiguousarray(part)
            h.update(f"{data.dtype}{data.shape}".encode())
            h.update(data.tobytes())
        else:
            h.update(repr(part).encode())
        h.update(b"|")
    return h.hexdigest()[:12]


def _identity(sim: Simulator, reference: Reference) -> dict[str, str]:
    """What a snapshot of ``sim`` may only be restored into: one short string per aspect."""
    p, top = sim.params, sim.topology
    csr = top.weights_csr
    ref = type(reference)
    return {
        "batch": f"{sim.num_envs} environments of {sim.n} robots, {sim.repeats} repeat(s)",
        "topology": _digest(np.asarray(csr.indptr, dtype=np.int64),
                            np.asarray(csr.indices, dtype=np.int64),
                            np.asarray(csr.data, dtype=np.float64),
                            np.asarray(top.leader_access, dtype=np.int8), float(top.alpha)),
        "reference": f"{ref.__module__}.{ref.__qualname__}",
        "threshold": repr(sim.threshold),
        "links": repr(p.links),
        "noise": f"position {p.position_noise!r}, motion {p.motion_noise!r}",
        "timing": f"dt {p.dt!r}, horizon {p.horizon!r}",
        "robot": repr(p.dynamics),
        "twin": "with the ideal twin" if p.twin else "without the twin",
        "matrix": "sparse" if sim.sparse else "dense",
        "options": _digest(p.init_spread, p.length_scale, p.feedforward,
                           sorted((p.randomize or {}).items()),
                           np.zeros(0) if p.offsets is None else np.asarray(p.offsets),
                           sim.safety_threshold),
    }


def _state(buffer: str, doc: str, key: Any = None) -> property:
    """A read/write property onto ``buffer`` (or ``buffer[key]``); writes go in place."""
    if key is None:
        return property(lambda self: getattr(self, buffer), lambda self, v: getattr(
            self, buffer).__setitem__(Ellipsis, v), doc=doc)
    return property(lambda self: getattr(self, buffer)[key],
                    lambda self, v: getattr(self, buffer).__setitem__(key, v), doc=doc)


@dataclass(frozen=True)
class Snapshot:
    """The state of a :class:`Simulator` at one moment (:meth:`Simulator.snapshot`).

    Opaque: pass it to :meth:`Simulator.restore` of the simulator it was taken from (or of a
    copy of it); it shares no memory with the simulator. ``source`` says what it was taken
    from (:attr:`Simulator.identity`), so that a restore into another simulator is refused.
    """

    state: dict = field(repr=False)
    source: dict = field(default_factory=dict, repr=False)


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
    diverged: np.ndarray      # (B,) bool: flagged as diverged (sticky)
    ideal_disagreement: np.ndarray | None = None  # (B,) the twin's ‖δ_ideal‖_F (twin only)
    comm_error: np.ndarray | None = None          # (B,) ‖X − X_ideal‖_F (twin only)


class Simulator:
    """Batched simulator of ``B`` leader-follower teams sharing one topology.

    Args:
        topology: the follower digraph, leader links and gain α.
        reference: leader trajectory; a batched reference must have ``batch_size == num_envs``.
        threshold: the scenario's trigger threshold ``g(t)`` (the paper trigger and the
            observations use it).
        params: the simulation settings (:class:`~etc_envs.sim.params.SimParams`).
        num_envs: batch size ``B``.
        seed: seed of the simulator's generator; a list (ints or ``SeedSequence``s,
            :func:`~etc_envs.sim.rng.episode_seeds`) gives each episode a generator of its own
            (one per environment, or per episode of a repeated batch).
        safety_threshold: force a broadcast when ``‖e_i‖`` reaches this cap (``None``: off).
        repeats: the batch is ``repeats`` copies of ``num_envs / repeats`` episodes (paired
            evaluation, :class:`~etc_envs.sim.rng.RepeatedGenerator`); it resets as a whole.

    Settings read as attributes too (``sim.dt``, ``sim.horizon``), and the episode statistics
    ``sim.stats`` (:class:`~etc_envs.sim.episode.EpisodeStats`) too (``sim.events``). The old
    keyword settings (``dt=..., loss=...``) work for one release with a ``DeprecationWarning``.
    """

    def __init__(self, topology: Topology, reference: Reference, threshold: ExponentialThreshold,
                 params: SimParams | None = None, *, num_envs: int = 1,
                 seed: int | Sequence[Any] | None = None, safety_threshold: float | None = None,
                 repeats: int = 1, **legacy: Any) -> None:
        params = _legacy_params(params, legacy)
        b, self.repeats, self.safety_threshold = _check_batch(
            topology, reference, params, num_envs, repeats, safety_threshold)
        n = topology.n
        self.topology, self.threshold, self.params = topology, threshold, params
        self.num_envs, self.n, self.num_steps = b, n, params.num_steps
        self.dynamics = params.dynamics()
        self.offsets = np.zeros((n, 2)) if params.offsets is None else params.offsets
        lossy, per_env = "loss" in self.randomize, "weights" in self.randomize
        #: the sparse path (CSR ``H``, per-edge links and weights, :mod:`etc_envs.sim.sparse`)
        self.sparse = use_sparse(topology, params.matrix)
        self.links: Links
        self.law: ControlLaw
        if self.sparse:
            graph = EdgeGraph(topology)
            self.links = EdgeLinks(params.links, graph, b, lossy=lossy,
                                   estimates=params.feedforward)
            self.law = SparseControlLaw(topology, self.links, b, per_env=per_env,
                                        feedforward=params.feedforward, graph=graph)
        else:
            self.links = Links(params.links, topology, b, lossy=lossy,
                               estimates=params.feedforward)
            # H = L + αM and the gains; per environment when weights are drawn
            self.law = ControlLaw(topology, self.links, b, per_env=per_env,
                                  feedforward=params.feedforward)
        self._ff = self.law.ff
        self.single_integrator = type(self.dynamics).advance is SingleIntegrator.advance
        self._gens = Generators(seed, b, self.repeats)
        self.t = np.zeros(b)
        self.steps = np.zeros(b, dtype=np.int64)
        # Agent-major layout (n+1, B, 2): row 0 the leader, rows 1..n the followers, so the
        # control law is ONE (n, n) @ (n, 2B) product and every agent's sampling error one
        # subtraction. ``x``, ``x_hat``, ``leader_hat``, ``u`` are (B, n, 2) / (B, 2) views.
        self._pos = np.zeros((n + 1, b, 2))   # row 0: x_L(t) (cached, see _leader_now); 1..n: x
        self.broadcasts = Broadcasts(n, b, self.links, self._ff, self.first_order)
        self._xh = self.broadcasts.values     # row 0: x̂_L; rows 1..n: x̂
        self._u = np.zeros((n, b, 2))         # control held over the current step
        self._meas = self._pos                # measured positions (a copy only with noise)
        self._work = np.empty((n + 1, b, 2))  # workspaces of the step
        self._sq = np.empty((n + 1, b))
        self._dis_buf = np.empty((b, n, 2))
        # per-step caches, keyed on the bytes of ``t`` (in-place writes to ``t`` are noticed)
        self._xl_t = self._vl_t = self._g_t = self._err_t = b""
        self._vl, self._g = np.zeros((b, 2)), np.zeros(b)
        self._err, self._e = np.zeros((b, n + 1)), np.zeros((n + 1, b, 2))
        self._err_version, self._version = -1, 0
        self._env_range = np.arange(b)
        self._leader = LeaderSignal(reference, params.dt, self.num_steps, b)
        self.position_noise = np.full(b, params.position_noise)
        self.stats = EpisodeStats.zeros(b, n + 1)
        self._any_diverged = False
        self._twin = (IdealTwin(n, b, self.dynamics, params.feedforward) if params.twin
                      else None)
        #: the numba kernels run the step (:mod:`etc_envs.sim.fast`; numpy is the reference)
        self.fast = fast.covers(self)
        self._make_views()
        self.reset()

    # ------------------------------------------------------------ settings
    dt = property(lambda self: self.params.dt, doc="Trigger-check and control period (s).")
    randomize = property(lambda self: self.params.randomize or {}, doc="Randomized ranges.")
    first_order = property(lambda self: self.params.links.hold == "first_order",
                           doc="Whether receivers extrapolate (first-order hold).")

    def __getattr__(self, name: str) -> Any:
        # the episode statistics and the settings under their names (sim.events, sim.horizon)
        state = self.__dict__
        if name in _STATS and "stats" in state:
            return getattr(state["stats"], name)
        if name in _SETTINGS and "params" in state:
            return getattr(state["params"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    rng = property(lambda self: self._gens.main,
                   doc="The simulator's generator (resets, noise, losses, random triggers).")
    disturbance_rng = property(lambda self: self._gens.disturbance,
                               doc="The motion-disturbance generator (spawned from ``rng``).")
    @cached_property
    def identity(self) -> dict[str, str]:
        """What a snapshot of this simulator may be restored into (one string per aspect).

        Derived from the settings when first needed (a snapshot or a restore), not at
        construction: most simulators are never snapshot.
        """
        return _identity(self, self.reference)

    reference = property(lambda self: self._leader.reference,
                         doc="The leader trajectory.")

    def reseed(self, index: int, seed: int) -> None:
        """Give environment ``index`` a fresh generator seeded ``seed`` for its next reset.

        Raises:
            ValueError: the simulator has no per-environment generators (``reset(seed=[...])``).
        """
        self._gens.reseed(index, seed)

    def sample_future(self, k: int) -> None:
        """Draw from here on from sampled future ``k`` instead of the episode's own future.

        Every random draw after this call (disturbances, measurement noise, losses, random
        delays, a random trigger's) comes from fresh generators that depend on the episodes'
        seeds, their step counts and ``k`` only (:meth:`~etc_envs.sim.rng.Generators.future`),
        never on the draws the episodes would make: a causal rollout's futures. Restore a
        snapshot to return to the episodes' own. What was drawn at reset (the reference, the
        randomized parameters) stays: it is the episode, not its future.
        """
        self._gens = self._gens.future(self.steps, k)

    #: attributes that are views onto other buffers: rebuilt, not copied, by copy / pickle
    _VIEWS = ("_x_view", "_xh_view", "_u_view", "_meas_view", "_xh_flat", "_work_n")

    def _make_views(self) -> None:
        self._x_view = self._pos[1:].transpose(1, 0, 2)
        self._xh_view = self._xh[1:].transpose(1, 0, 2)
        self._u_view = self._u.transpose(1, 0, 2)
        self._meas_view = (self._x_view if self._meas is self._pos
                           else self._meas[1:].transpose(1, 0, 2))
        self._xh_flat = self._xh[1:].reshape(self.n, 2 * self.num_envs)  # for the product
        self._work_n = self._work[1:]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()

    def snapshot(self) -> Snapshot:
        """The whole state of every environment, for :meth:`restore`.

        A deep copy of everything the simulator holds: positions and robot-model states, the
        broadcasts and what each receiver holds, the link queues with their pending delays,
        the twin, feed-forward estimates, episode statistics, the reference, the caches and
        every random generator. After ``restore(snap)`` the simulator steps on exactly as it
        did after ``snapshot()`` (bit for bit), however often it is restored.
        """
        return Snapshot(copy.deepcopy(self.__getstate__()), dict(self.identity))

    def restore(self, snapshot: Snapshot) -> None:
        """Return to the state of ``snapshot`` (taken from this simulator or a copy of it).

        Raises:
            TypeError: ``snapshot`` is not a :class:`Snapshot`.
            ValueError: it was taken from another simulator: another shape, topology,
                reference, threshold, links, noise, timing, robot model, twin, matrix path
                or options (the error names what differs). A simulator built alike (the
                same scenario, the same batch) counts as the same.
        """
        if not isinstance(snapshot, Snapshot):
            raise TypeError(f"restore needs a Snapshot from Simulator.snapshot(), got "
                            f"{type(snapshot).__name__}")
        differ = [k for k in self.identity if snapshot.source.get(k) != self.identity[k]]
        if differ:
            details = "; ".join(f"{k}: snapshot {snapshot.source.get(k, 'unknown')}, this "
                                f"simulator {self.identity[k]}" for k in differ)
            raise UsageError(f"snapshot taken from another simulator ({', '.join(differ)} "
                             f"differ: {details}); restore a snapshot only into the "
                             f"simulator it was taken from, or a copy of it")
        self.__setstate__(copy.deepcopy(snapshot.state))

    # ------------------------------------------------------------ state views
    x = _state("_x_view", "Agreement states ``X`` (physical point minus offset), (B, n, 2).")
    x_hat = _state("_xh_view", "Last broadcast follower states ``x̂``, (B, n, 2).")
    leader_hat = _state("_xh", "Last broadcast leader state ``x̂_L``, (B, 2).", 0)
    u = _state("_u_view", "Control held over the current step, (B, n, 2).")
    x_measured = property(lambda self: self._meas_view,
                          doc="Measured positions ``x̃`` (``x`` itself while σ = 0), (B, n, 2).")
    x_ideal = property(lambda self: None if self._twin is None else self._twin.x,
                       doc="The twin's follower states (B, n, 2), or None without it.")
    in_weights = property(lambda self: self.law.in_weight,
                          doc="Each follower's ``Σ_j w_ij + α m_i``, (n,) or (B, n).")
    any_diverged = property(lambda self: self._any_diverged, doc="Any environment diverged.")
    @property
    def pinned_laplacian(self) -> Any:
        """``H = L + αM``: (n, n) or (B, n, n) read-only; on the sparse path its CSR matrix.

        Raises:
            ValueError: on the sparse path with randomized weights (each environment's gains
                are per edge: ``sim.law.edge_gains``, ``(E, B)``).
        """
        if not self.sparse:
            return _read_only(self.law.H)
        if self.law.H is None:
            raise UsageError("on the sparse path randomized weights are per edge: read "
                             "sim.law.edge_gains (E, B) with sim.law.graph")
        return self.law.H.copy()

    gains = property(lambda self: _read_only(self.law.gains),
                     doc="Control-law gains ``[α m_i, w_ij]``, (n, n+1) or (B, n, n+1); on "
                         "the sparse path per edge, (E,) or (E, B) (``sim.law.graph``).")
    has_broadcast = property(lambda self: _read_only(self.broadcasts.has_event),
                             doc="Agents that broadcast since reset, (B, n+1) (read-only).")
    collided = property(
        lambda self: _read_only(self.links.channel.collided),
        doc="Whether each agent's last broadcast was lost to the shared channel (a "
            "collision, or a lost turn of the queue: ``LinkConfig.capacity``), (B, n+1) "
            "(read-only; False after a reset, and always without a binding capacity).")
    last_event = property(lambda self: self.broadcasts.last_event,
                          doc="Time of each agent's last broadcast, (B, n+1).")

    @property
    def last_event_step(self) -> np.ndarray:
        """The step index of each agent's last broadcast, ``(B, n+1)`` int (0: the reset's).

        Times are sums of ``dt``, so rounding ``last_event / dt`` recovers the step exactly;
        ``steps[:, None] - last_event_step`` is the checks since it.
        """
        return np.rint(self.broadcasts.last_event / self.dt).astype(np.int64)

    @property
    def sent_last_step(self) -> np.ndarray:
        """The agents that broadcast in the step just simulated, ``(B, n+1)`` bool.

        The reset broadcast does not count: False everywhere before the first step.
        """
        return self.broadcasts.has_event & (self.last_event_step == self.steps[:, None] - 1)

    @property
    def delivery(self) -> np.ndarray:
        """Per agent, the share of its last broadcast's listening edges that did not lose it.

        The link layer's acknowledgement, ``(B, n+1)`` floats in ``[0, 1]``: the messages of
        each agent's last broadcast (the reset broadcast at ``t = 0`` included) not dropped by
        loss, a bad spell of a bursty link or the shared channel (delivered or still in
        flight), over its listening edges; 1 for an agent nobody listens to and on links
        that lose nothing. Read-only: it draws nothing (:meth:`Links.delivery
        <etc_envs.sim.links.Links.delivery>`).
        """
        return self.links.delivery(self._last_stamp())

    @property
    def acknowledgements(self) -> np.ndarray:
        """Per listening edge, whether its sender's last broadcast was not lost on it.

        The per-listener acknowledgements whose share is :attr:`delivery`, in the layout of
        ``links.bad`` (``(B, n, n+1)`` bool, False off the listening edges; per edge,
        ``(E, B)``, on the sparse path). Only on links that keep copies (lossy, delayed,
        bursty or a binding channel): elsewhere nothing is lost. Read-only: it draws nothing.

        Raises:
            ValueError: the links keep no copies.
        """
        if not self.links.copies:
            raise UsageError("these links lose nothing and keep no per-listener copies: "
                             "every broadcast is acknowledged (see delivery)")
        return self.links.acknowledged(self._last_stamp())

    def listener_error(self) -> np.ndarray:
        """Per agent, its error as its worst-informed listener sees it, ``(B, n+1)``.

        ``max(‖e_i‖, max_j ‖x̂_ji(t) − x̃_i(t)‖)`` over agent ``i``'s listening edges ``j``,
        ``x̂_ji(t)`` the copy of ``i`` that listener ``j`` holds (extrapolated under the
        first-order hold) and ``x̃_i`` what ``i`` measures of itself. Where every listener
        holds the agent's last broadcast it is the own error ``‖e_i‖`` (to rounding); after a
        lost broadcast it stays as large as the stale copy makes it, while ``‖e_i‖`` restarts
        from 0. A sender knows it from its per-listener acknowledgements (which of its messages
        each listener holds). On links that lose nothing it is ``‖e_i‖``. Read-only.
        """
        own = self.sampling_error_norm()        # also puts x_L(t) in row 0 of the measured
        if not self.links.copies:
            return own.copy()
        heard = self.links.listener_error(self._meas.transpose(1, 0, 2), self.t)
        return np.maximum(own, heard)

    def _last_stamp(self) -> np.ndarray:
        """Each agent's last broadcast's message stamp, ``(B, n+1)`` (-1: the reset's)."""
        return np.where(self.broadcasts.has_event, self.last_event_step, -1)
    broadcast_velocity = property(lambda self: self.broadcasts.velocity,
                                  doc="Velocity each last broadcast carried, (B, n+1, 2).")
    agent_major_positions = property(lambda self: _read_only(self._pos),
                                     doc="The state buffer ``(n+1, B, 2)`` (read-only).")
    feedforward_estimates = property(
        lambda self: None if self._ff is None else self._ff.est.transpose(1, 0, 2),
        doc="Followers' leader-velocity estimates ``v̂`` (B, n, 2), or None.")

    def invalidate_cache(self) -> None:
        """Forget the per-step caches (``x_L(t)``, ``ẋ_L(t)``, ``g(t)``, ``‖e_i‖``).

        The caches notice writes to ``t`` and every step and reset; call this after writing
        other state (``x``, ``x_hat``, ``leader_hat``) in place between a trigger's
        :meth:`sampling_error_norm` and :meth:`step`, or after changing the reference.
        """
        self._xl_t = self._vl_t = self._g_t = b""
        self._err_version = -1
        self._version += 1
        self._leader.table_ok = False   # refilled at the next reset (the reference changed?)

    # ------------------------------------------------------------------ reset
    def reset(self, indices: np.ndarray | int | None = None,
              seed: int | Sequence[Any] | None = None) -> None:
        """Reset all environments (``indices=None``), one (an int) or several (an array).

        Args:
            indices: which environments to reset.
            seed: when given, re-seed the simulator's generator first; a list of
                ``num_envs`` seeds gives each environment a generator of its own.
        """
        if seed is not None:
            self._gens = Generators(seed, self.num_envs, self.repeats)
        idx = self._env_range if indices is None else check_indices(indices, self.num_envs)
        # the draws of a partial reset come from the reset environments' own generators
        rng = self._gens.for_rows(None if indices is None else idx)
        self.reference.resample(rng, idx if indices is not None else None)
        self.dynamics.reset(self.num_envs, self.n, rng, None if indices is None else idx)
        self.invalidate_cache()
        self._leader.refill()
        self.t[idx] = 0.0
        self.steps[idx] = 0
        x_l0 = self._leader_now()[idx]  # (m, 2)
        start = initial_states(x_l0, self.n, self.params.init_spread, rng)
        self.x[idx] = start
        self.broadcasts.reset(idx, x_l0, start, self._leader_velocity_now())
        self.stats.reset(idx)
        self.stats.initial_disagreement[idx] = np.linalg.norm(
            (start - x_l0[:, None, :]).reshape(len(idx), -1), axis=1)
        self._any_diverged = bool(self.stats.diverged.any())
        if self.randomize:
            apply_draws(self.randomize, idx, rng, self.law, self.links, self.position_noise)
        self._measure(None if indices is None else idx, rng)
        if indices is None:
            self._control_into(self._u)
        else:
            # the control law is computed for the whole batch; only the reset environments
            # may take its results (their u, and their feed-forward estimates: the others'
            # would move to the leader's velocity one step early)
            u = np.empty_like(self._u)
            ff = self._ff
            held = None if ff is None else ff.est.copy()
            self._control_into(u)
            self._u[:, idx] = u[:, idx]
            if ff is not None and held is not None:
                held[:, idx] = ff.est[:, idx]
                ff.est = held
        if self.first_order:   # the reset broadcast carries the velocity applied from t = 0
            self.broadcasts.carry_reset_velocity(idx, self.u, self._leader_velocity_now())
        if self._twin is not None:
            self._twin.reset(idx, self._pos, self._meas, self.dynamics,
                             None if self._ff is None else self._ff.est)

    # ---------------------------------------------------------------- caches
    def _leader_now(self) -> np.ndarray:
        """``x_L(t)``, ``(B, 2)``, evaluated once per distinct ``t`` (held in ``_pos[0]``)."""
        key = self.t.tobytes()
        if key != self._xl_t:
            self._pos[0] = self._leader.at(0, self.t, self.steps)
            if self._meas is not self._pos:
                self._meas[0] = self._pos[0]
            self._xl_t = key
        return self._pos[0]

    def _leader_velocity_now(self) -> np.ndarray:
        """``ẋ_L(t)``, ``(B, 2)``, evaluated once per distinct ``t``."""
        key = self.t.tobytes()
        if key != self._vl_t:
            self._vl[...] = self._leader.at(1, self.t, self.steps)
            self._vl_t = key
        return self._vl

    def threshold_value(self) -> np.ndarray:
        """The scenario's trigger threshold ``g(t)``, ``(B,)`` (cached per ``t``; read-only)."""
        key = self.t.tobytes()
        if key != self._g_t:
            self._g = _read_only(np.array(self.threshold(self.t), dtype=float))
            self._g_t = key
        return self._g

    def sampling_error_norm(self) -> np.ndarray:
        """``‖e_i‖`` per agent, ``(B, n+1)`` (column 0: the leader), computed once per step.

        The same numbers as ``np.linalg.norm(sim.sampling_error(), axis=-1)``; cached until
        the next step / reset or a write to ``t`` (a trigger and the step share it).
        """
        key = self.t.tobytes()
        if self._err_version == self._version and key == self._err_t:
            return self._err
        self._leader_now()  # row 0 of _pos / _meas holds x_L(t): e_L = x̂_L − x_L(t)
        e = self._e
        if self.fast:
            fast.kernels().error_norm(self._xh, self._meas, e, self._err)
            self._err_t, self._err_version = key, self._version
            return self._err
        np.subtract(self._xh, self._meas, out=e)
        if self.first_order:
            e += self.broadcasts.extrapolation(self.t).transpose(1, 0, 2)
        sq = np.multiply(e, e, out=self._work)
        np.add(sq[..., 0], sq[..., 1], out=self._sq)
        np.sqrt(self._sq, out=self._sq)
        self._err[...] = self._sq.T
        self._err_t, self._err_version = key, self._version
        return self._err

    def _measure(self, indices: np.ndarray | None = None, rng: Any = None) -> None:
        """Draw position measurements ``x̃ = x + N(0, σ²)`` for ``indices`` (all: ``None``)."""
        if not np.count_nonzero(self.position_noise):   # (.any() costs more on one team)
            self._meas, self._meas_view = self._pos, self._x_view
            if self._twin is not None:
                self._twin.measure(None, None)
            return
        if self._meas is self._pos:
            self._meas = self._pos.copy()
            self._meas_view = self._meas[1:].transpose(1, 0, 2)
        rows = slice(None) if indices is None else indices
        x = self.x[rows]
        noise = ((self.rng if rng is None else rng).standard_normal(x.shape)
                 * self.position_noise[rows, None, None])
        self._meas_view[rows] = x + noise
        if self._twin is not None:   # the twin measures with the same noise draws
            self._twin.measure(rows, noise)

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

        With first-order hold ``x̂`` is the receivers' extrapolation. ``copy=False`` returns a
        view of the per-step cache (treat it as read-only).
        """
        self.sampling_error_norm()
        view = self._e.transpose(1, 0, 2)
        return view.copy() if copy else view

    def local_disagreement(self) -> np.ndarray:
        """``z_i = Σ_j w_ij (x̂_i − x̂_j) + α m_i (x̂_i − x̂_L)`` (``= v̂_i − u_i``), (B, n, 2)."""
        if self._ff is not None:
            return np.subtract(self._ff.est, self._u).transpose(1, 0, 2).copy()
        return np.negative(self.u, order="C")

    def disagreement(self) -> np.ndarray:
        """``‖δ(t)‖_F`` with ``δ = X − 1 ⊗ x_L`` (eq. disagreementMatrix), ``(B,)``."""
        return self._disagreement_of(self._pos)

    def _disagreement_of(self, pos: np.ndarray) -> np.ndarray:
        """``‖X − 1 ⊗ x_L‖_F`` for the followers of an agent-major ``pos``, ``(B,)``."""
        d = self._dis_buf
        # δ in the agent-major layout, then transposed to (B, n, 2) as complex pairs (fast)
        np.subtract(pos[1:], self._leader_now(), out=self._work_n)
        if self.num_envs == 1:   # (n, 1, 2) is (1, n, 2) in memory: the same bytes
            d = self._work_n.reshape(1, self.n, 2)
        else:
            d.view(np.complex128)[..., 0] = self._work_n.view(np.complex128)[..., 0].T
        return np.sqrt(np.einsum("bij,bij->b", d, d))

    def ideal_disagreement(self) -> np.ndarray:
        """The twin's ``‖δ_ideal(t)‖_F``, ``(B,)`` (``RuntimeError`` without the twin)."""
        return self._disagreement_of(self._need_twin("ideal_disagreement").pos)

    def comm_error(self) -> np.ndarray:
        """``‖X(t) − X_ideal(t)‖_F`` over the followers, ``(B,)`` (needs the twin)."""
        return self._need_twin("comm_error").comm_error(self._pos, self._work_n)

    def _need_twin(self, what: str) -> IdealTwin:
        if self._twin is None:
            raise RuntimeError(f"{what} needs the ideal-communication twin: build the "
                               "simulator with twin=True")
        return self._twin

    def follower_disagreement(self) -> np.ndarray:
        """Per-robot ``‖x_i − x_L‖``, ``(B, n)``."""
        d = np.subtract(self.x, self._leader_now()[:, None, :], out=self._dis_buf)
        return np.linalg.norm(d, axis=-1)

    def positions(self) -> np.ndarray:
        """Physical points ``x_i + o_i`` (formation offsets applied), ``(B, n, 2)``."""
        return np.add(self.x, self.offsets, order="C")

    # --------------------------------------------------------------- control
    def _control_into(self, out: np.ndarray) -> None:
        """The control law on last-broadcast values, written to ``out`` ``(n, B, 2)``."""
        ext = (self.broadcasts.extrapolation(self.t).transpose(1, 0, 2) if self.first_order
               else None)
        self.law.apply(out, self._xh, self._xh_flat, ext, self.t, self._leader_velocity_now)

    def control(self) -> np.ndarray:
        """The control law on the current broadcast values, a fresh ``(B, n, 2)`` array."""
        out = np.empty((self.n, self.num_envs, 2))
        self._control_into(out)
        return out.transpose(1, 0, 2)

    # ------------------------------------------------------------------ step
    def step(self, send: np.ndarray) -> StepResult:
        """Advance every environment by ``dt``.

        Args:
            send: ``(B, n+1)`` send mask (column 0: the leader): bool, or 0/1 as integers
                or floats (exactly 0.0 or 1.0).

        Raises:
            ValueError: a mask of another shape, another dtype (float, complex) or other
                values.
        """
        send = _check_mask(send, (self.num_envs, self.n + 1))
        if self.fast and self._meas is self._pos and not np.count_nonzero(self.position_noise):
            return self._fast_step(send)
        stats = self.stats
        err = self.sampling_error_norm()  # (B, n+1), shared with a trigger that asked for it
        self._leader_now()                # x_L(t) in row 0 of _pos (and _meas)
        forced = None
        if self.safety_threshold is not None:
            forced = (err >= self.safety_threshold) & ~send
            send |= forced
        # x̂ ← x̃(t) (x(t) without noise) and x̂_L ← x_L(t) for the senders; events, messages
        major, counts = self.broadcasts.send(send, forced, self._meas, self.t, self.steps,
                                             self._leader_velocity_now, self.rng, stats)
        # the theorem needs ‖e_i‖ < g(t) for every agent that holds: record the worst ratio
        stats.record_hold(err, major, self.threshold_value(), self._sq)
        self._control_into(self._u)   # control from last-broadcast values, held over the step
        if self.first_order:          # the messages carry the velocity applied from now on
            self.broadcasts.carry_velocity(send, self.u, self._leader_velocity_now(),
                                           self.steps)
        stats.record_speed(self._u, self._work_n, self._sq[1:])
        if self._twin is not None:
            self._twin.step(self._leader_now(), self.law, self._leader_velocity_now, self.dt,
                            self.single_integrator)
        if self.single_integrator:   # ẋ = u held over dt, in place
            np.multiply(self._u, self.dt, out=self._work_n)
            np.add(self._pos[1:], self._work_n, out=self._pos[1:])
        else:
            self.dynamics.advance(self.x, self.u, self.dt)
        if self.params.motion_noise > 0:
            kick = self._motion_kick()
            self._pos[1:] += kick
            if self._twin is not None:
                self._twin.pos[1:] += kick
        self._version += 1
        self._measure()
        self.t += self.dt
        self.steps += 1
        dis = self._disagreement_of(self._pos)
        stats.disagreement_integral += dis * self.dt
        limit = DIVERGENCE_LIMIT * self.params.length_scale
        self._any_diverged |= stats.flag_divergence(dis, limit)
        ideal = comm = None
        if self._twin is not None:
            ideal, comm = self.ideal_disagreement(), self.comm_error()
            self._any_diverged |= stats.flag_divergence(ideal, limit)
        if forced is None:
            forced = np.zeros(send.shape, dtype=bool)
        return StepResult(sent=send, forced=forced, disagreement=dis,
                          truncated=self.steps >= self.num_steps, messages_sent=counts[0],
                          messages_dropped=counts[1], messages_delivered=counts[2],
                          diverged=stats.diverged.copy(), ideal_disagreement=ideal,
                          comm_error=comm)

    def _motion_kick(self) -> np.ndarray:
        """This step's Wiener increments ``σ_w·√dt·ξ`` of the followers, agent-major."""
        kick = self.disturbance_rng.standard_normal(self.x.shape).transpose(1, 0, 2)
        kick *= self.params.motion_noise * np.sqrt(self.dt)
        return kick

    def _fast_step(self, send: np.ndarray) -> StepResult:
        """:meth:`step` with the kernels of :mod:`etc_envs.sim.fast` (the same bits).

        ``send`` is the checked mask (a copy); forced broadcasts are added to it.
        """
        k = fast.kernels()
        stats, b, n, dt = self.stats, self.num_envs, self.n, self.dt
        err = self.sampling_error_norm()
        xl = self._leader_now()
        forced = np.zeros(send.shape, dtype=bool)
        cap = self.safety_threshold
        counts = np.empty(b, dtype=np.int64)
        k.broadcast(send, forced, cap is not None, 0.0 if cap is None else cap, err,
                    self._xh, self._meas, self.t, self.broadcasts.last_event,
                    self.broadcasts.has_event, stats.min_inter_event, stats.events,
                    stats.forced_events, self.threshold_value(), stats.max_hold_ratio,
                    self.links.listeners, counts, stats.messages_sent,
                    stats.messages_delivered)
        law, twin = self.law, self._twin
        neg_h = cast(np.ndarray, law._neg_H)   # one dense H: fast.covers checked it
        np.matmul(neg_h, self._xh_flat, out=self._u.reshape(n, -1))
        all_rows = 2 * len(law._lead_rows) > n
        if twin is not None:
            twin.pos[0] = xl
            np.matmul(neg_h, twin.pos[1:].reshape(n, -1), out=twin.u.reshape(n, -1))
            twin_pos, twin_u = twin.pos, twin.u
        else:
            twin_pos, twin_u = self._pos, self._u
        kick = self._work_n
        if self.params.motion_noise > 0:
            kick = self._motion_kick()
        d_main, d_twin, d_comm, xl_next = self._fast_buffers()
        args = (self._u, law._alpha_m, all_rows, self._xh, self._pos, stats.max_follower_speed,
                twin is not None, twin_u, twin_pos, dt, kick is not self._work_n, kick,
                self.t, self.steps)
        table = self._leader.table
        if not (self._leader.table_ok and table is not None   # (table_ok: there is a table)
                and k.advance(*args, True, table.times, table.position, xl_next, d_main,
                              d_twin, d_comm)):
            # x_L(t + dt) off the table: from the reference, as _leader_now reads it
            xl_next[...] = self._leader.at(0, self.t + dt, self.steps + 1)
            k.advance(*args, False, self.t, self._pos, xl_next, d_main, d_twin, d_comm)
        self._xl_t = self.t.tobytes()   # row 0 of _pos holds x_L(t + dt) now
        self._version += 1
        dis = np.sqrt(np.einsum("bij,bij->b", d_main, d_main))
        ideal = comm = None
        if twin is not None:
            ideal = np.sqrt(np.einsum("bij,bij->b", d_twin, d_twin))
            comm = np.sqrt(np.einsum("ibk,ibk->b", d_comm, d_comm))
        limit = DIVERGENCE_LIMIT * self.params.length_scale
        if k.settle(dis, twin is not None, dis if ideal is None else ideal, dt, limit,
                    stats.disagreement_integral, stats.diverged):
            self._any_diverged = True
        return StepResult(sent=send, forced=forced, disagreement=dis,
                          truncated=self.steps >= self.num_steps, messages_sent=counts,
                          messages_dropped=np.zeros(b, dtype=np.int64),
                          messages_delivered=counts, diverged=stats.diverged.copy(),
                          ideal_disagreement=ideal, comm_error=comm)

    def _fast_buffers(self) -> tuple[np.ndarray, ...]:
        """The kernels' ``δ``, ``δ_ideal`` ``(B, n, 2)``, ``X − X_ideal`` ``(n, B, 2)``, ``x_L``."""
        bufs = self.__dict__.get("_fast_bufs")
        if bufs is None:
            b, n = self.num_envs, self.n
            bufs = (np.empty((b, n, 2)), np.empty((b, n, 2)), np.empty((n, b, 2)),
                    np.empty((b, 2)))
            self._fast_bufs = bufs
        return bufs


def _check_batch(topology: Topology, reference: Reference, params: SimParams, num_envs: Any,
                 repeats: Any, safety_threshold: Any) -> tuple[int, int, float | None]:
    """``(num_envs, repeats, safety_threshold)`` checked against each other and the inputs."""
    b = integer(num_envs, "num_envs", minimum=1)
    repeats = integer(repeats, "repeats", minimum=1)
    if b % repeats:
        raise UsageError(f"repeats must divide num_envs={b}, got {repeats}")
    batch = getattr(reference, "batch_size", None)
    if batch is not None and batch != b:
        raise UsageError(f"batched reference has batch_size {batch}, expected {b}")
    n = topology.n
    if params.offsets is not None and params.offsets.shape != (n, 2):
        raise UsageError(f"offsets must have shape ({n}, 2), got {params.offsets.shape}")
    cap = optional(real, safety_threshold, "safety_threshold", minimum=0.0, open_min=True)
    delay = params.links.delay
    if delay > params.num_steps:
        raise UsageError(f"a link delay of {delay} steps is longer than the episode "
                         f"({params.num_steps} steps of dt = {params.dt:g} s)")
    # a lower bound of what the batch allocates (a dozen (n+1, B, 2) state arrays, the link
    # queues' (delay+1) slots per receiver copy: (n, n+1) dense, one per edge sparse),
    # refused before numpy's allocator is asked
    copies = (int(topology.weights_csr.nnz) + n if use_sparse(topology, params.matrix)
              else n * (n + 1))
    need = 8 * b * ((n + 1) * 2 * 12 + (delay + 1) * copies * 2 * (delay > 0))
    check_memory(need, f"a simulator of {b:,} environments of {n + 1} agents"
                 + (f" with a {delay}-step link delay" if delay else ""))
    return b, repeats, cap


def _check_mask(send: Any, shape: tuple[int, int]) -> np.ndarray:
    """A copy of ``send`` as bool; ``ValueError`` unless it is a ``shape`` bool/0-1 mask."""
    send = np.asarray(send)
    if send.shape != shape:
        raise UsageError(f"send mask has shape {send.shape}, expected {shape}")
    kind = send.dtype.kind
    if kind != "b":
        # only 0/1 are a mask (as integers or exactly as floats, the way a policy's output
        # often comes): 2, -1, 0.5, NaN or complex are not broadcasts
        if kind not in "iuf":
            raise UsageError(f"send mask must be bool or 0/1 numbers, got dtype {send.dtype}")
        if kind == "f" and not ((send == 0) | (send == 1)).all():
            bad = send[(send != 0) & (send != 1)].ravel()[0]
            raise UsageError(f"send mask entries must be 0 (hold) or 1 (broadcast), got "
                             f"{float(bad)}")
        if send.size and (send.min() < 0 or send.max() > 1):
            raise UsageError("send mask entries must be 0 (hold) or 1 (broadcast), got "
                             f"values in [{send.min()}, {send.max()}]")
    return send.astype(bool)


def _read_only(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


#: Settings earlier versions took as keyword arguments, and where they live now.
_LEGACY = {"dt", "horizon", "init_spread", "offsets", "length_scale", "position_noise",
           "motion_noise", "feedforward", "randomize", "twin"}
_LEGACY_LINKS = {"loss", "delay", "delay_mode", "hold"}


def _legacy_params(params: SimParams | None, legacy: dict[str, Any]) -> SimParams:
    """``params``, or (deprecated) the :class:`SimParams` of old keyword arguments."""
    unknown = set(legacy) - _LEGACY - _LEGACY_LINKS - {"dynamics"}
    if unknown:
        raise TypeError(f"Simulator got unexpected keyword arguments {sorted(unknown)}")
    if params is not None:
        if legacy:
            raise TypeError("give either params or the old keyword settings, not both: "
                            f"{sorted(legacy)}")
        if not isinstance(params, SimParams):
            raise TypeError(f"params must be SimParams, got {type(params).__name__}")
        return params
    if "dt" not in legacy or "horizon" not in legacy:
        raise TypeError("Simulator needs params=SimParams(dt=..., horizon=...)")
    warnings.warn("Simulator(..., dt=..., horizon=..., ...) is deprecated: pass "
                  "params=etc_envs.sim.params.SimParams(...)", DeprecationWarning, stacklevel=3)
    kwargs = {k: v for k, v in legacy.items() if k in _LEGACY}
    links = {k: v for k, v in legacy.items() if k in _LEGACY_LINKS}
    if links:
        kwargs["links"] = LinkConfig(**links)
    if legacy.get("dynamics") is not None:
        kwargs["dynamics"] = _CopyOf(legacy["dynamics"])
    return SimParams(**kwargs)


class _CopyOf:
    """A picklable dynamics factory returning copies of one object (the legacy path)."""

    def __init__(self, obj: Dynamics) -> None:
        self.obj = obj

    def __call__(self) -> Dynamics:
        return copy.deepcopy(self.obj)

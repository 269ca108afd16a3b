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

**Randomization.** ``randomize`` draws per environment at each of its resets, from uniform
ranges: ``"weights"`` (every edge weight of the same graph, so ``H = L + αM`` becomes a
per-environment ``(B, n, n)``; the threshold ``g`` stays the scenario's), ``"loss"`` and
``"noise"`` (``position_noise``). Batched random references are redrawn at every reset anyway.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from etc_envs.analysis import ExponentialThreshold
from etc_envs.dynamics import Dynamics, SingleIntegrator
from etc_envs.links import DelayMode, HoldMode, LinkConfig, Links
from etc_envs.references import Reference
from etc_envs.topology import Topology

__all__ = ["Simulator", "StepResult", "OBS_DIM", "OBSERVATION_FEATURES", "RewardMode",
           "RANDOMIZE_KEYS", "check_randomize"]

#: Parameters :class:`Simulator` can draw per episode, with their allowed ranges.
RANDOMIZE_KEYS: dict[str, tuple[float, float]] = {
    "weights": (0.0, np.inf),   # edge weights w_ij > 0 (same graph)
    "loss": (0.0, 1.0),         # packet loss probability, in [0, 1)
    "noise": (0.0, np.inf),     # position noise σ >= 0 (scenario units)
}


def check_randomize(randomize: Mapping[str, tuple[float, float]] | None
                    ) -> dict[str, tuple[float, float]]:
    """Validated ``{key: (low, high)}`` ranges of per-episode randomization.

    Raises:
        ValueError: unknown key, or a range that is not ``low <= high`` inside the allowed one.
    """
    out: dict[str, tuple[float, float]] = {}
    for key, bounds in dict(randomize or {}).items():
        if key not in RANDOMIZE_KEYS:
            raise ValueError(f"unknown randomize key {key!r}; choose from {sorted(RANDOMIZE_KEYS)}")
        try:
            lo, hi = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"randomize[{key!r}] must be (low, high), got {bounds!r}") from None
        floor, ceil = RANDOMIZE_KEYS[key]
        ok = np.isfinite(lo) and np.isfinite(hi) and floor <= lo <= hi
        ok = ok and (hi < ceil) and not (key == "weights" and lo <= 0)
        if not ok:
            raise ValueError(f"randomize[{key!r}] must satisfy {floor} <= low <= high < {ceil}"
                             f"{' and low > 0' if key == 'weights' else ''}, got {bounds!r}")
        out[key] = (lo, hi)
    return out

RewardMode = Literal["team", "local"]

#: Names of the per-agent observation features, in order (see :meth:`Simulator.observe`).
OBSERVATION_FEATURES: tuple[str, ...] = (
    "error_norm_over_threshold",   # ‖e_i‖ / g(t)
    "error_x_over_threshold",      # e_i,x / g(t)
    "error_y_over_threshold",      # e_i,y / g(t)
    "threshold_decay",             # g(t) / g(0)
    "steps_since_broadcast",       # (steps since last broadcast) / 100
    "velocity_x_step",             # v_x·dt / g(t): own velocity (leader: ẋ_L)
    "velocity_y_step",             # v_y·dt / g(t)
    "speed_step",                  # ‖v‖·dt / g(t): fraction of the threshold covered per step
    "hears_leader",                # m_i (1 for the leader itself)
    "is_leader",                   # 1 for the leader, 0 for followers
    "time_fraction",               # t / horizon
    "in_weight",                   # (Σ_j w_ij + α m_i) / 10: how strongly the robot is pulled
)
OBS_DIM = len(OBSERVATION_FEATURES)
#: Observations are clipped to ``[-OBS_CLIP, OBS_CLIP]``.
OBS_CLIP = 10.0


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

    Attributes:
        links: the :class:`~etc_envs.links.Links` model (receiver copies, messages in flight).
        messages_sent: cumulative messages per environment since its reset, ``(B,)``.
        messages_dropped: cumulative lost messages, ``(B,)``.
        messages_delivered: cumulative delivered messages, ``(B,)``.
        position_noise: per-environment σ of the position measurement, ``(B,)``.
        x_measured: the followers' measured positions ``x̃``, ``(B, n, 2)`` (``x`` itself
            while every σ is 0).
    """

    def __init__(self, topology: Topology, reference: Reference, threshold: ExponentialThreshold,
                 *, dt: float, horizon: float, num_envs: int = 1,
                 dynamics: Dynamics | None = None, init_spread: float = 1.0,
                 offsets: np.ndarray | None = None, length_scale: float = 1.0,
                 safety_threshold: float | None = None, seed: int | None = None,
                 loss: float = 0.0, delay: int = 0, delay_mode: DelayMode = "fixed",
                 hold: HoldMode = "zero", position_noise: float = 0.0,
                 randomize: Mapping[str, tuple[float, float]] | None = None) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        if not (np.isfinite(horizon) and horizon >= dt):
            raise ValueError(f"horizon must be finite and at least dt={dt}, got {horizon}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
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
        self._leader_gain = (topology.alpha * topology.leader_access)[None, :, None]
        self._static_obs = self._static_features()
        self.links = Links(LinkConfig(loss=loss, delay=delay, delay_mode=delay_mode, hold=hold),
                           topology, self.num_envs)
        self._first_order = hold == "first_order"
        self.randomize = check_randomize(randomize)
        self._gains = self.links.gains
        self._own_gain = self._gains.sum(axis=1)[None, :, None]  # Σ_j w_ij + α m_i
        if "weights" in self.randomize:
            # per-environment weights on the same graph: H, gains and in-weights get axis B
            b1 = self.num_envs
            self._H = np.repeat(self._H[None], b1, axis=0)
            self._gains = np.repeat(self._gains[None], b1, axis=0)
            self._own_gain = np.repeat(self._own_gain, b1, axis=0)
            self._static_obs = np.repeat(self._static_obs[None], b1, axis=0)
        self.rng = np.random.default_rng(seed)
        b, n = self.num_envs, self.n
        self.t = np.zeros(b)
        self.steps = np.zeros(b, dtype=np.int64)
        self.x = np.zeros((b, n, 2))           # agreement states X (physical point minus offset)
        self.x_hat = np.zeros((b, n, 2))       # last broadcast follower states
        self.leader_hat = np.zeros((b, 2))     # last broadcast leader state x̂_L
        self.u = np.zeros((b, n, 2))           # control held over the current step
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
        self.x_measured = self.x
        self.reset()

    # ------------------------------------------------------------------ reset
    def reset(self, indices: np.ndarray | int | None = None, seed: int | None = None) -> None:
        """Reset all environments (``indices=None``), one (an int) or several (an array).

        Args:
            indices: which environments to reset.
            seed: when given, re-seed the simulator's generator first.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        if indices is None:
            idx = np.arange(self.num_envs)
        else:
            idx = np.atleast_1d(np.asarray(indices, dtype=np.int64))
            if idx.size and (idx.min() < 0 or idx.max() >= self.num_envs):
                raise ValueError(f"env indices must lie in 0..{self.num_envs - 1}, got {idx}")
        m = len(idx)
        self.reference.resample(self.rng, idx if indices is not None else None)
        self.dynamics.reset(self.num_envs, self.n, self.rng,
                            None if indices is None else idx)
        self.t[idx] = 0.0
        self.steps[idx] = 0
        x_l0 = self.reference.position(self.t)[idx]  # (m, 2)
        radius = self.init_spread * np.sqrt(self.rng.uniform(size=(m, self.n)))
        angle = self.rng.uniform(0.0, 2 * np.pi, size=(m, self.n))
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
        # the reset broadcast: followers at rest, the leader with its reference velocity
        self.broadcast_velocity[idx] = 0.0
        self.broadcast_velocity[idx, 0] = self.reference.velocity(self.t)[idx]
        self.links.reset(idx, np.concatenate([x_l0[:, None], start], axis=1),
                         self.broadcast_velocity[idx])
        self._draw_randomized(idx)
        self._measure(None if indices is None else idx)
        self.u[idx] = self._control()[idx]

    def _draw_randomized(self, idx: np.ndarray) -> None:
        """Draw the randomized parameters of environments ``idx`` (see ``randomize``)."""
        m, n = len(idx), self.n
        if "weights" in self.randomize:
            lo, hi = self.randomize["weights"]
            w = self.rng.uniform(lo, hi, size=(m, n, n)) * (self.links.gains[:, 1:] > 0)
            lead = self.topology.alpha * self.topology.leader_access
            h = -w
            diag = w.sum(axis=2) + lead
            h[:, np.arange(n), np.arange(n)] = diag
            self._H[idx] = h
            self._gains[idx, :, 1:] = w
            self._own_gain[idx, :, 0] = diag
            self._static_obs[idx, 1:, 2] = diag / 10.0
        if "loss" in self.randomize:
            self.links.set_loss(idx, self.rng.uniform(*self.randomize["loss"], size=m))
        if "noise" in self.randomize:
            self.position_noise[idx] = self.rng.uniform(*self.randomize["noise"], size=m)

    # --------------------------------------------------------------- queries
    def leader_position(self) -> np.ndarray:
        """``x_L(t)`` for every environment, ``(B, 2)``."""
        return self.reference.position(self.t)

    def leader_velocity(self) -> np.ndarray:
        """``ẋ_L(t)`` for every environment, ``(B, 2)``."""
        return self.reference.velocity(self.t)

    def sampling_error(self) -> np.ndarray:
        """``e = x̂ − x(t)`` per agent, ``(B, n+1, 2)``; column 0 is the leader's ``e_L``.

        With first-order hold ``x̂`` is the extrapolation ``x̂ + v̂·(t − t_last)`` that the
        agent's receivers use.
        """
        e = np.empty((self.num_envs, self.n + 1, 2))
        e[:, 0] = self.leader_hat - self.leader_position()
        np.subtract(self.x_hat, self.x_measured, out=e[:, 1:])
        if self._first_order:
            e += self._extrapolation()
        return e

    def _measure(self, indices: np.ndarray | None = None) -> None:
        """Draw position measurements ``x̃ = x + N(0, σ²)`` for ``indices`` (all: ``None``)."""
        if not self.position_noise.any():
            self.x_measured = self.x
            return
        if self.x_measured is self.x:
            self.x_measured = self.x.copy()
        rows = slice(None) if indices is None else indices
        x = self.x[rows]
        sigma = self.position_noise[rows, None, None]
        self.x_measured[rows] = x + self.rng.standard_normal(x.shape) * sigma

    def _extrapolation(self) -> np.ndarray:
        """First-order hold: ``v̂·(t − t_last)`` per agent, ``(B, n+1, 2)``."""
        age = self.t[:, None] - self.last_event
        return self.broadcast_velocity * age[..., None]

    def threshold_value(self) -> np.ndarray:
        """The scenario's trigger threshold ``g(t)``, ``(B,)``."""
        return np.asarray(self.threshold(self.t), dtype=float)

    def local_disagreement(self) -> np.ndarray:
        """``z_i = Σ_j w_ij (x̂_i − x̂_j) + α m_i (x̂_i − x̂_L)`` (``= −u_i``), ``(B, n, 2)``."""
        return -self.u

    def disagreement(self) -> np.ndarray:
        """``‖δ(t)‖_F`` with ``δ = X − 1 ⊗ x_L`` (eq. disagreementMatrix), ``(B,)``."""
        d = self.x - self.leader_position()[:, None, :]
        return np.sqrt(np.einsum("bij,bij->b", d, d))

    def follower_disagreement(self) -> np.ndarray:
        """Per-robot ``‖x_i − x_L‖``, ``(B, n)``."""
        return np.linalg.norm(self.x - self.leader_position()[:, None, :], axis=-1)

    def positions(self) -> np.ndarray:
        """Physical points ``x_i + o_i`` (formation offsets applied), ``(B, n, 2)``."""
        return self.x + self.offsets

    def _control(self) -> np.ndarray:
        if not self.links.active:
            # eq. controlLaw on broadcast values: u = −H x̂ + α m x̂_L
            u = -np.matmul(self._H, self.x_hat)
            u += self._leader_gain * self.leader_hat[:, None, :]
            return u
        # on each receiver's own copies:
        # u_i = −(Σ_j w_ij + α m_i) x̂_i + Σ_j w_ij x̂_j^(i) + α m_i x̂_L^(i)
        own = self.x_hat
        if self._first_order:
            own = own + self._extrapolation()[:, 1:]
        subscripts = "bij,bijk->bik" if self._gains.ndim == 3 else "ij,bijk->bik"
        u = np.einsum(subscripts, self._gains, self.links.received(self.t))
        u -= self._own_gain * own
        return u

    # ------------------------------------------------------------------ step
    def step(self, send: np.ndarray) -> StepResult:
        """Advance every environment by ``dt``.

        Args:
            send: ``(B, n+1)`` boolean send mask (column 0: the leader).

        Returns:
            A :class:`StepResult`.
        """
        send = np.asarray(send)
        expected = (self.num_envs, self.n + 1)
        if send.shape != expected:
            raise ValueError(f"send mask has shape {send.shape}, expected {expected}")
        send = send.astype(bool)
        x_l = self.leader_position()
        err = np.sqrt(np.einsum("bij,bij->bi", *(2 * (self.sampling_error(),))))
        if self.safety_threshold is not None:
            forced = (err >= self.safety_threshold) & ~send
            send = send | forced
        else:
            forced = np.zeros_like(send)
        # the theorem needs ‖e_i‖ < g(t) for every agent that holds: record the worst ratio
        held_ratio = np.where(send, 0.0, err / self.threshold_value()[:, None]).max(axis=1)
        np.maximum(self.max_hold_ratio, held_ratio, out=self.max_hold_ratio)
        # broadcasts: x̂ ← x(t) for the agents that send
        np.copyto(self.leader_hat, x_l, where=send[:, :1])
        np.copyto(self.x_hat, self.x_measured, where=send[:, 1:, None])
        t_now = self.t[:, None]
        # inter-event times count between broadcasts made in steps (not the reset broadcast)
        gaps = np.where(send & self._has_event, t_now - self.last_event, np.inf)
        self._has_event |= send
        np.minimum(self.min_inter_event, gaps, out=self.min_inter_event)
        np.copyto(self.last_event, np.broadcast_to(t_now, send.shape), where=send)
        self.events += send
        self.forced_events += forced
        if self.links.active:
            if self._first_order:
                vel = np.concatenate([self.leader_velocity()[:, None], self.u], axis=1)
                np.copyto(self.broadcast_velocity, vel, where=send[..., None])
            values = np.concatenate([self.leader_hat[:, None], self.x_hat], axis=1)
            n_sent, n_dropped, n_delivered = self.links.transmit(
                send, values, self.broadcast_velocity, self.steps, self.t, self.rng)
        else:
            n_sent = send @ self.links.listeners
            n_dropped = np.zeros(self.num_envs, dtype=np.int64)
            n_delivered = n_sent
        self.messages_sent += n_sent
        self.messages_dropped += n_dropped
        self.messages_delivered += n_delivered
        # control from last-broadcast values, held over the step
        self.u = self._control()
        speed = np.sqrt(np.einsum("bij,bij->bi", self.u, self.u)).max(axis=1)
        np.maximum(self.max_follower_speed, speed, out=self.max_follower_speed)
        self.dynamics.advance(self.x, self.u, self.dt)
        self._measure()
        self.t += self.dt
        self.steps += 1
        dis = self.disagreement()
        self.disagreement_integral += dis * self.dt
        truncated = self.steps >= self.num_steps
        return StepResult(sent=send, forced=forced, disagreement=dis, truncated=truncated,
                          messages_sent=n_sent, messages_dropped=n_dropped,
                          messages_delivered=n_delivered)

    # ----------------------------------------------------------- observation
    def _static_features(self) -> np.ndarray:
        hears = np.concatenate([[1.0], self.topology.leader_access])
        is_leader = np.zeros(self.n + 1)
        is_leader[0] = 1.0
        pull = np.concatenate([[0.0], np.diag(self.topology.pinned_laplacian)]) / 10.0
        return np.stack([hears, is_leader, pull], axis=-1)

    def observe(self) -> np.ndarray:
        """Per-agent local observations, ``(B, n+1, OBS_DIM)`` float32, clipped to ±10.

        Each row holds only what that agent knows locally:

        | Index | Feature                     | Meaning                                        |
        |-------|-----------------------------|------------------------------------------------|
        | 0     | error_norm_over_threshold   | ``‖e_i‖ / g(t)`` (the paper trigger fires at 1) |
        | 1, 2  | error_x/y_over_threshold    | ``e_i / g(t)``                                  |
        | 3     | threshold_decay             | ``g(t) / g(0)``                                 |
        | 4     | steps_since_broadcast       | steps since its last broadcast / 100            |
        | 5, 6  | velocity_x/y_step           | own velocity ``·dt / g(t)`` (leader: ``ẋ_L``)   |
        | 7     | speed_step                  | ``‖v‖·dt / g(t)``                               |
        | 8     | hears_leader                | ``m_i`` (1 for the leader)                      |
        | 9     | is_leader                   | 1 for the leader                                |
        | 10    | time_fraction               | ``t / horizon``                                 |
        | 11    | in_weight                   | ``(Σ_j w_ij + α m_i) / 10``                     |
        """
        b, n1 = self.num_envs, self.n + 1
        g = self.threshold_value()[:, None]
        obs = np.empty((b, n1, OBS_DIM))
        e = self.sampling_error() / g[..., None]
        obs[..., 1:3] = e
        obs[..., 0] = np.sqrt(np.einsum("bij,bij->bi", e, e))
        obs[..., 3] = g / self.threshold.sup
        obs[..., 4] = (self.t[:, None] - self.last_event) / (100.0 * self.dt)
        vel = np.empty((b, n1, 2))
        vel[:, 0] = self.leader_velocity()
        vel[:, 1:] = self.u
        vel *= self.dt / g[..., None]
        obs[..., 5:7] = vel
        obs[..., 7] = np.sqrt(np.einsum("bij,bij->bi", vel, vel))
        obs[..., 8:10] = self._static_obs[..., :2]
        obs[..., 10] = (self.t / self.horizon)[:, None]
        obs[..., 11] = self._static_obs[..., 2]
        np.clip(obs, -OBS_CLIP, OBS_CLIP, out=obs)
        return obs.astype(np.float32)

    # ---------------------------------------------------------------- reward
    def rewards(self, result: StepResult, price: float, mode: RewardMode = "team"
                ) -> np.ndarray:
        """Per-agent rewards ``(B, n+1)`` for a step: disagreement cost plus broadcast price.

        ``team``: every agent gets ``−(‖δ‖_F/ℓ)·dt − λ·(broadcasts this step)/(n+1)``, so an
        episode's return divided by its length is ``−mean_disagreement/ℓ −
        λ·events_per_agent_per_s``: λ is the slope of the trade-off on the Pareto plot.
        ``local``: follower i gets ``−(‖x_i − x_L‖/ℓ)·dt − λ·send_i``; the leader gets the mean
        disagreement of the robots that hear it in place of its own.

        Args:
            result: the step's :class:`StepResult`.
            price: λ ≥ 0, the price of one broadcast.
            mode: ``"team"`` or ``"local"``.
        """
        sent = result.sent.astype(float)
        if mode == "team":
            cost = result.disagreement * (self.dt / self.length_scale)
            r = -(cost + price * sent.mean(axis=1))
            return np.repeat(r[:, None], self.n + 1, axis=1)
        if mode == "local":
            per = self.follower_disagreement() * (self.dt / self.length_scale)
            access = self.topology.leader_access
            leader = (per * access).sum(axis=1) / access.sum()
            return -(np.concatenate([leader[:, None], per], axis=1) + price * sent)
        raise ValueError(f"reward must be 'team' or 'local', got {mode!r}")

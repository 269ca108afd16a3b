"""What each agent observes: its local features, one table for every adapter.

:func:`observe` returns ``(B, n+1, OBS_DIM)`` float32 observations, clipped to
``±OBS_CLIP``; row ``i`` of a team holds only what agent ``i`` knows locally (agent 0 is the
leader), so a policy acting on a row runs decentralised. ``g(t)`` is the scenario's trigger
threshold; ``e_i = x̂_i − x_i(t)`` the agent's sampling error (with the first-order hold, the
receivers' extrapolation error).

| Index | Feature                     | Meaning                                        | Range   |
|-------|-----------------------------|------------------------------------------------|---------|
| 0     | error_norm_over_threshold   | ``‖e_i‖ / g(t)`` (the paper trigger fires at 1) | 0…10    |
| 1, 2  | error_x/y_over_threshold    | ``e_i / g(t)``                                  | −10…10  |
| 3     | threshold_decay             | ``g(t) / g(0)``                                 | 0…1     |
| 4     | steps_since_broadcast       | steps since its last broadcast / 100            | 0…10    |
| 5, 6  | velocity_x/y_step           | commanded ``u_i·dt / g(t)`` (leader: ``ẋ_L``)   | −10…10  |
| 7     | speed_step                  | ``‖v‖·dt / g(t)``                               | 0…10    |
| 8     | hears_leader                | ``m_i`` (1 for the leader)                      | 0, 1    |
| 9     | is_leader                   | 1 for the leader                                | 0, 1    |
| 10    | time_fraction               | ``t / horizon``                                 | 0…1     |
| 11    | in_weight                   | ``(Σ_j w_ij + α m_i) / 10``                     | 0…10    |
| 12    | error_over_base             | ``‖e_i‖ / c_i(t)`` (base rule; none: ``/ g``)   | 0…10    |
| 13    | out_weight                  | ``Σ_j w_ji / 10`` (leader: ``α Σ_j m_j / 10``)  | 0…10    |
| 14    | hops_to_leader              | path length from the leader / 10 (none: 10)     | 0…10    |
| 15    | oldest_message_age          | steps since its most silent in-neighbour sent   | 0…10    |
| 16    | newest_message_age          | steps since an in-neighbour last sent           | 0…10    |
| 17    | neighbour_rate              | in-neighbours' broadcasts per step so far       | 0…1     |

Features 12–17 tell an agent where it sits in the network and how fresh what it
holds is; 0–11 are the first release's. ``c_i(t)`` is the base rule's threshold of a
threshold action (:mod:`etc_envs.actions`). Ages are in steps / 100 (the leader, which hears
nobody, gets 0); the rate is a mean over the agent's in-neighbours. The message ages count
from the senders' last broadcasts (what every receiver holds on ideal links; with loss or
delay a receiver may hold an older copy).

A diverged team (``sim.diverged``) still gets finite observations (NaN → 0, ±inf → ±10).

**Channel feedback (opt-in, ``observation="feedback"``).** :class:`Observation` ``FEEDBACK``
appends three features after the table above (``OBS_DIM + 3`` in all; the default
observation is unchanged, bit for bit):

| Index | Feature                        | Meaning                                      | Range |
|-------|--------------------------------|----------------------------------------------|-------|
| 18    | delivery_fraction              | its last broadcast's listeners not lost      | 0…1   |
| 19    | collided_last_step             | it broadcast last step; the channel lost it  | 0, 1  |
| 20    | neighbour_broadcasts_last_step | its in-neighbours that broadcast last step   | 0…1   |

Feature 18 is the link layer's acknowledgement: the messages of the agent's last broadcast
(the reset broadcast at ``t = 0`` included) that were not dropped (by loss or the shared
channel), delivered or still in flight, over its listening edges (1 for an agent nobody
listens to, and always 1 on links that lose nothing). Feature 19 reads
``Simulator.collided`` (:mod:`etc_envs.sim.channel`) for the agents that broadcast in the
step just simulated. Feature 20 is a mean over the agent's in-neighbours (the leader, which
hears nobody, gets 0). All three read what the simulator records and draw nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from etc_envs.checks import Choice

if TYPE_CHECKING:
    from etc_envs.actions import ThresholdRule
    from etc_envs.sim.core import Simulator
    from etc_envs.topology import Topology

__all__ = ["OBSERVATION_FEATURES", "OBS_DIM", "OBS_CLIP", "FEEDBACK_FEATURES", "Observation",
           "observation_features", "obs_dim", "feedback_features", "observe", "observe_bases"]

#: Names of the per-agent observation features, in order (the table above).
OBSERVATION_FEATURES: tuple[str, ...] = (
    "error_norm_over_threshold",   # ‖e_i‖ / g(t)
    "error_x_over_threshold",      # e_i,x / g(t)
    "error_y_over_threshold",      # e_i,y / g(t)
    "threshold_decay",             # g(t) / g(0)
    "steps_since_broadcast",       # (steps since last broadcast) / 100
    "velocity_x_step",             # u_x·dt / g(t): own commanded velocity (leader: ẋ_L)
    "velocity_y_step",             # v_y·dt / g(t)
    "speed_step",                  # ‖v‖·dt / g(t): fraction of the threshold covered per step
    "hears_leader",                # m_i (1 for the leader itself)
    "is_leader",                   # 1 for the leader, 0 for followers
    "time_fraction",               # t / horizon
    "in_weight",                   # (Σ_j w_ij + α m_i) / 10: how strongly the robot is pulled
    "error_over_base",             # ‖e_i‖ / base rule's threshold (no base: / g(t))
    "out_weight",                  # Σ_j w_ji / 10: how strongly the others follow it
    "hops_to_leader",              # graph distance from the leader / 10
    "oldest_message_age",          # steps since its longest-silent in-neighbour sent / 100
    "newest_message_age",          # steps since its in-neighbours' latest broadcast / 100
    "neighbour_rate",              # in-neighbours' mean broadcasts per step so far
)
OBS_DIM = len(OBSERVATION_FEATURES)
#: Observations are clipped to ``[-OBS_CLIP, OBS_CLIP]``.
OBS_CLIP = 10.0
#: The channel-feedback features ``observation="feedback"`` appends (the module's table).
FEEDBACK_FEATURES: tuple[str, ...] = (
    "delivery_fraction",               # share of its last broadcast's listening edges not lost
    "collided_last_step",              # broadcast last step and lost to the shared channel
    "neighbour_broadcasts_last_step",  # share of its in-neighbours that broadcast last step
)


class Observation(Choice):
    """Which observation table the agents get.

    ``DEFAULT`` (``"default"``): the ``OBS_DIM`` features of :data:`OBSERVATION_FEATURES`.
    ``FEEDBACK`` (``"feedback"``): those and :data:`FEEDBACK_FEATURES` (channel feedback).
    A str enum; settings store :attr:`value`.
    """

    DEFAULT = "default"
    FEEDBACK = "feedback"

    @classmethod
    def parse(cls, value: Any, what: str = "observation") -> Observation:
        """The observation ``value`` names (an Observation, ``"default"`` or ``"feedback"``).

        Raises:
            UsageError: any other value (the message names ``what`` and the accepted values).
        """
        return cls.lookup(value, what)


def observation_features(observation: str = "default") -> tuple[str, ...]:
    """The feature names of ``observation`` (an :class:`Observation` or its value), in order."""
    if Observation.parse(observation) == Observation.FEEDBACK:
        return OBSERVATION_FEATURES + FEEDBACK_FEATURES
    return OBSERVATION_FEATURES


def obs_dim(observation: str = "default") -> int:
    """Features per agent of ``observation``: ``OBS_DIM``, or ``OBS_DIM + 3`` with feedback."""
    return len(observation_features(observation))


@lru_cache(maxsize=64)
def graph_features(topology: Topology) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the graph tells each agent: ``(listens, out_weight, hops)``.

    ``listens[i, j]`` is 1 when agent ``i`` receives agent ``j``'s broadcasts (agent 0 the
    leader; ``(n+1, n+1)`` bool), ``out_weight`` ``(n+1,)`` the weights others give agent
    ``j`` and ``hops`` ``(n+1,)`` the shortest path from the leader (``inf`` if none).
    """
    n = topology.n
    w = np.asarray(topology.weights, dtype=float)
    m = np.asarray(topology.leader_access, dtype=float)
    listens = np.zeros((n + 1, n + 1), dtype=bool)
    listens[1:, 0] = m > 0
    listens[1:, 1:] = w > 0
    out = np.concatenate([[topology.alpha * m.sum()], w.sum(axis=0)])
    hops = np.full(n + 1, np.inf)
    hops[0] = 0.0
    frontier, k = np.zeros(n + 1, dtype=bool), 0
    frontier[0] = True
    while frontier.any():
        k += 1
        frontier = listens[:, frontier].any(axis=1) & np.isinf(hops)
        hops[frontier] = k
    for a in (listens, out, hops):
        a.setflags(write=False)
    return listens, out, hops


#: ``_static_features`` per topology, keyed on its ``id`` (hashing a topology costs more
#: than a whole observation of a small team); the entry holds the topology, so the id is
#: not reused while the entry lives.
_STATIC: dict[int, tuple] = {}


def _static_features(topology: Topology) -> tuple[np.ndarray, ...]:
    """What :func:`observe` needs of the graph, computed once per topology.

    Returns ``(template, oldest_fill, newest_fill, newest_cap, listens_t, count)``: an
    ``(n+1, OBS_DIM)`` row template with the constant features (8, 9, 13, 14) filled;
    ``0`` / ``∓inf`` ``(n+1, n+1)`` fills that leave an age where agent ``i`` listens to
    ``j`` and mask it elsewhere (``age + 0.0`` is ``age`` exactly); ``0`` for the agents
    that hear nobody and ``inf`` for the others (their newest age is capped at it);
    ``listens.T`` and each agent's in-neighbour count (at least 1).
    """
    entry = _STATIC.get(id(topology))
    if entry is not None and entry[0] is topology:
        return entry[1]
    listens, out_weight, hops = graph_features(topology)
    n1 = topology.n + 1
    template = np.zeros((n1, OBS_DIM))
    template[:, 8] = np.concatenate([[1.0], topology.leader_access])
    template[0, 9] = 1.0
    template[:, 13] = out_weight / 10.0
    template[:, 14] = np.minimum(hops, 100.0) / 10.0
    oldest_fill = np.where(listens, 0.0, -np.inf)
    newest_fill = np.where(listens, 0.0, np.inf)
    newest_cap = np.where(listens.any(axis=1), np.inf, 0.0)
    count = np.maximum(listens.sum(axis=1), 1)
    out = (template, oldest_fill, newest_fill, newest_cap, listens.T, count)
    for a in out:
        a.setflags(write=False)
    if len(_STATIC) >= 64:
        _STATIC.clear()
    _STATIC[id(topology)] = (topology, out)
    return out


def observe(sim: Simulator, base: ThresholdRule | None = None,
            observation: str = "default") -> np.ndarray:
    """Every agent's local observation, ``(B, n+1, OBS_DIM)`` float32 (the module's table).

    Args:
        sim: the simulator.
        base: the base rule of a threshold action (feature 12 divides by its thresholds).
        observation: ``"default"``, or ``"feedback"``: the channel feedback appended
            (:data:`FEEDBACK_FEATURES`), ``(B, n+1, OBS_DIM + 3)``.
    """
    if observation != "default" and Observation.parse(observation) == Observation.FEEDBACK:
        return np.concatenate([observe(sim, base), feedback_features(sim)], axis=-1)
    if base is None and getattr(sim, "fast", False):
        template, oldest_fill, newest_fill, newest_cap, listens_t, count = _static_features(
            sim.topology)
        return _observe_fast(sim, sim.threshold_value(), template, oldest_fill, newest_fill,
                             newest_cap, listens_t, count)
    obs, gc = _features(sim)
    return _finish(sim, obs, gc, base)


def observe_bases(sim: Simulator, bases: Sequence[ThresholdRule | None],
                  observation: str = "default") -> list[np.ndarray]:
    """``[observe(sim, base, observation) for base in bases]``, shared features computed once.

    Only feature 12 depends on the base rule; the result is bit for bit each
    :func:`observe` call's (the same operations on the same values), at about one call's
    cost plus a copy per further base (stacked learned policies on several bases).
    """
    if observation != "default" and Observation.parse(observation) == Observation.FEEDBACK:
        feedback = feedback_features(sim)   # the same for every base: computed once
        return [np.concatenate([obs, feedback], axis=-1) for obs in observe_bases(sim, bases)]
    if len(bases) == 1:
        return [observe(sim, bases[0])]
    obs, gc = _features(sim)
    return [_finish(sim, obs.copy() if k < len(bases) - 1 else obs, gc, base)
            for k, base in enumerate(bases)]


def _features(sim: Simulator) -> tuple[np.ndarray, np.ndarray]:
    """The float64 features of :func:`observe` but feature 12 (unclipped), and ``g[:, None]``."""
    # Each feature is computed with the same floating-point operations as the plain
    # per-column formulas (tests/envs/test_lean_step.py keeps them as the reference), written
    # into one buffer with ``out=`` and with the graph's constant features from a template:
    # a small batch's cost is the number of numpy calls.
    b, n1 = sim.num_envs, sim.n + 1
    template, oldest_fill, newest_fill, newest_cap, listens_t, count = _static_features(
        sim.topology)
    dt, t = sim.dt, sim.t
    g = sim.threshold_value()
    gc = g[:, None]
    obs = np.empty((b, n1, OBS_DIM))
    obs[...] = template
    np.divide(sim.sampling_error(copy=False), gc[..., None], out=obs[..., 1:3])
    np.divide(gc, sim.threshold.sup, out=obs[..., 3])
    age = obs[..., 4]
    np.subtract(t[:, None], sim.broadcasts.last_event, out=age)
    np.divide(age, 100.0 * dt, out=age)
    vel = obs[..., 5:7]
    vel[:, 0] = sim.leader_velocity(copy=False)
    vel[:, 1:] = sim.u
    np.multiply(vel, (dt / gc)[..., None], out=vel)
    # ‖e‖ and ‖v‖ (features 0 and 7) from columns 1, 2 and 5, 6 in one go
    sq = np.multiply(obs[..., 1:7], obs[..., 1:7])
    norms = obs[..., 0:8:7]
    np.add(sq[..., 0:5:4], sq[..., 1:6:4], out=norms)
    np.sqrt(norms, out=norms)
    np.divide(t[:, None], sim.params.horizon, out=obs[..., 10])
    np.divide(sim.in_weights, 10.0, out=obs[:, 1:, 11])
    ages = np.add(age[:, None, :], oldest_fill)                              # (B, i, j)
    oldest = obs[..., 15]
    np.maximum.reduce(ages, axis=2, out=oldest)
    np.maximum(oldest, 0.0, out=oldest)       # ages are >= 0; who hears nobody: 0
    np.add(age[:, None, :], newest_fill, out=ages)
    newest = obs[..., 16]
    np.minimum.reduce(ages, axis=2, out=newest)
    np.minimum(newest, newest_cap, out=newest)
    stats = sim.stats
    rate = stats.events / np.maximum(sim.steps, 1)[:, None]                 # (B, n+1)
    np.divide(rate @ listens_t, count, out=obs[..., 17])
    return obs, gc


def feedback_features(sim: Simulator) -> np.ndarray:
    """The channel-feedback features 18-20 (the module's table), ``(B, n+1, 3)`` float32.

    Read-only: they come from what the simulator records (each broadcast's time, its
    messages' stamps through ``sim.delivery``, ``sim.collided``) and draw nothing.
    """
    b, n1 = sim.num_envs, sim.n + 1
    _, _, _, _, listens_t, count = _static_features(sim.topology)
    out = np.empty((b, n1, 3))
    out[..., 0] = sim.delivery
    recent = sim.sent_last_step
    np.logical_and(recent, sim.collided, out=out[..., 1], casting="unsafe")
    np.divide(recent.astype(float) @ listens_t, count, out=out[..., 2])
    return out.astype(np.float32)


def _finish(sim: Simulator, obs: np.ndarray, gc: np.ndarray, base: ThresholdRule | None
            ) -> np.ndarray:
    """Feature 12 for ``base`` into ``obs`` (in place), then the clip and the float32 cast."""
    if base is None:
        obs[..., 12] = obs[..., 0]
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            np.divide(np.multiply(obs[..., 0], gc), base.thresholds(sim), out=obs[..., 12])
    if sim.any_diverged:
        np.nan_to_num(obs, copy=False, nan=0.0, posinf=OBS_CLIP, neginf=-OBS_CLIP)
    # np.clip's wrapper costs more than the clipping; NaN stays NaN either way
    np.maximum(obs, -OBS_CLIP, out=obs)
    np.minimum(obs, OBS_CLIP, out=obs)
    return obs.astype(np.float32)


def _observe_fast(sim: Simulator, g: np.ndarray, template: np.ndarray,
                  oldest_fill: np.ndarray, newest_fill: np.ndarray, newest_cap: np.ndarray,
                  listens_t: np.ndarray, count: np.ndarray) -> np.ndarray:
    """:func:`observe` without a base rule by the kernel of :mod:`etc_envs.sim.fast`.

    The same bits: the in-neighbours' rate product stays numpy's (its summation order).
    """
    from etc_envs.sim import fast

    b, n1 = sim.num_envs, sim.n + 1
    rate = sim.stats.events / np.maximum(sim.steps, 1)[:, None]
    rate = np.divide(rate @ listens_t, count)
    sim.sampling_error_norm()
    out = np.empty((b, n1, OBS_DIM), dtype=np.float32)
    dt = sim.dt
    fast.kernels().observe(sim._e, g, sim.threshold.sup, sim.t, sim.broadcasts.last_event,
                           100.0 * dt, dt, sim.leader_velocity(copy=False), sim._u,
                           sim.params.horizon, sim.in_weights, rate, template, oldest_fill,
                           newest_fill, newest_cap, sim.any_diverged, OBS_CLIP, out)
    return out

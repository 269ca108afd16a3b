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

A diverged team (``sim.diverged``) still gets finite observations (NaN → 0, ±inf → ±10).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from etc_envs.core import Simulator

__all__ = ["OBSERVATION_FEATURES", "OBS_DIM", "OBS_CLIP", "observe"]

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
)
OBS_DIM = len(OBSERVATION_FEATURES)
#: Observations are clipped to ``[-OBS_CLIP, OBS_CLIP]``.
OBS_CLIP = 10.0


def observe(sim: Simulator) -> np.ndarray:
    """Every agent's local observation, ``(B, n+1, OBS_DIM)`` float32 (the module's table)."""
    b, n1 = sim.num_envs, sim.n + 1
    g = sim.threshold_value()[:, None]
    obs = np.empty((b, n1, OBS_DIM))
    e = sim.sampling_error(copy=False) / g[..., None]
    obs[..., 1:3] = e
    obs[..., 0] = np.sqrt(np.einsum("bij,bij->bi", e, e))
    obs[..., 3] = g / sim.threshold.sup
    obs[..., 4] = (sim.t[:, None] - sim.last_event) / (100.0 * sim.dt)
    vel = np.empty((b, n1, 2))
    vel[:, 0] = sim.leader_velocity(copy=False)
    vel[:, 1:] = sim.u
    vel *= sim.dt / g[..., None]
    obs[..., 5:7] = vel
    obs[..., 7] = np.sqrt(np.einsum("bij,bij->bi", vel, vel))
    topo = sim.topology
    obs[..., 8] = np.concatenate([[1.0], topo.leader_access])
    obs[..., 9] = 0.0
    obs[:, 0, 9] = 1.0
    obs[..., 10] = (sim.t / sim.horizon)[:, None]
    obs[:, 0, 11] = 0.0
    obs[:, 1:, 11] = sim.in_weights / 10.0
    if sim.any_diverged:
        np.nan_to_num(obs, copy=False, nan=0.0, posinf=OBS_CLIP, neginf=-OBS_CLIP)
    out = np.empty(obs.shape, dtype=np.float32)
    np.clip(obs, -OBS_CLIP, OBS_CLIP, out=out, casting="same_kind")
    return out

"""Reference computations for the tests: the reported figures from plain trajectories.

Nothing here calls the metrics layer, the twin or the episode statistics: the figures of
``evaluate`` are recomputed from the states of *separate* simulators (the policy's run, and
an ``always`` run on ideal links from the same seed) with arithmetic written out here.
"""

from __future__ import annotations

import numpy as np

from etc_envs.baselines.spec import parse_policy
from etc_envs.sim.rng import episode_seeds

ORACLE_KEYS = ("mean_disagreement", "ideal_disagreement", "excess_disagreement", "comm_error")


def trajectory(scenario, spec, episodes, seed):
    """Follower states ``(E, T+1, n, 2)`` and leader ``(E, T+1, 2)`` of a plain run (no twin)."""
    policy = parse_policy(spec)
    sim = scenario.make_simulator(num_envs=episodes, seed=episode_seeds(seed, episodes))
    if hasattr(policy, "reset"):
        policy.reset(sim)
    xs, leader = [sim.x.copy()], [sim.leader_position().copy()]
    for _ in range(sim.num_steps):
        sim.step(policy(sim))
        xs.append(sim.x.copy())
        leader.append(sim.leader_position().copy())
    return np.stack(xs, axis=1), np.stack(leader, axis=1), sim.dt


def time_mean(values, dt):
    """Trapezoid time average of ``(E, T+1)`` samples spaced ``dt`` apart (written out)."""
    steps = values.shape[1] - 1
    total = values.sum(axis=1) - 0.5 * (values[:, 0] + values[:, -1])
    return total * dt / (steps * dt)


def frobenius(a):
    """``‖·‖_F`` over the last two axes (robots × plane), written out."""
    return np.sqrt((a * a).sum(axis=(-1, -2)))


def oracle(scenario, spec, episodes, seed):
    """Per-episode figures of ``spec`` from two separate simulators."""
    policy = parse_policy(spec)
    hold = getattr(policy, "hold", None)
    run_on = scenario.with_links(hold=hold) if hold else scenario
    x, lead, dt = trajectory(run_on, spec, episodes, seed)
    ideal_links = scenario.with_links(loss=0.0, delay=0, delay_mode="fixed", hold="zero")
    x_ideal, lead_ideal, _ = trajectory(ideal_links, "always", episodes, seed)
    np.testing.assert_array_equal(lead, lead_ideal)   # the same leader in both runs
    own = frobenius(x - lead[:, :, None, :])
    ideal = frobenius(x_ideal - lead[:, :, None, :])
    comm = frobenius(x - x_ideal)
    return {"mean_disagreement": time_mean(own, dt),
            "ideal_disagreement": time_mean(ideal, dt),
            "excess_disagreement": time_mean(own, dt) - time_mean(ideal, dt),
            "comm_error": time_mean(comm, dt)}

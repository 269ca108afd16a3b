"""The one integrator of the time averages (metrics.trapezoid_area / time_average)."""

from __future__ import annotations

import numpy as np

from etc_envs.baselines import parse_policy
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario


def test_time_average_is_numpys_trapezoid_to_the_bit():
    rng = np.random.default_rng(3)
    dt = 0.005
    t = np.arange(401) * dt   # the rollout's clock: the steps are not all exactly dt
    y = np.abs(rng.standard_normal((5, 401))) * 10.0 ** rng.integers(-12, 3, (5, 1))
    y[1, :7] = 0.0
    horizon = float(t[-1])
    got = metrics.time_average(y, t, horizon)
    assert np.array_equal(got, np.trapezoid(y, t, axis=1) / horizon)
    assert not np.array_equal(got, y[:, 1:].sum(axis=1) * dt / horizon)   # not right-endpoint


def test_a_step_area_is_the_running_sums_half_sum_times_dt_to_the_bit():
    rng = np.random.default_rng(4)
    prev, now = np.abs(rng.standard_normal((2, 1000))) * 10.0 ** rng.integers(-12, 3, (2, 1000))
    for dt in (0.005, 0.01, 1 / 3, 0.1):
        assert np.array_equal(metrics.trapezoid_area(prev, now, dt), 0.5 * (prev + now) * dt)


def test_rollout_stats_and_per_episode_integrate_alike():
    """The running sum and the batch over the stored trajectory: the same figures."""
    scenario = make_scenario("paper-sim-all", horizon=1.0)
    policy = parse_policy("etc:c0=0.05,c1=0.0")
    batch = metrics.per_episode(metrics.rollout(
        scenario.make_simulator(num_envs=3, seed=2, twin=True), policy))
    running = metrics.rollout_stats(scenario.make_simulator(num_envs=3, seed=2, twin=True),
                                    policy)
    for key in ("mean_disagreement", "comm_error", "ideal_disagreement"):
        assert batch[key].min() > 0 or key == "comm_error"
        np.testing.assert_allclose(running[key], batch[key], rtol=1e-12, atol=0)
    assert batch["comm_error"].max() > 0

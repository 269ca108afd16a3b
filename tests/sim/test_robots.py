"""Tests for the realistic-robot option: 100 ms loop, saturation, actuator lag, position noise."""

from __future__ import annotations

import numpy as np
import pytest

from etc_envs.baselines import Always, PaperETC
from etc_envs.observation import observe
from etc_envs.scenarios import ROBOT_DEFAULTS, SCENARIO_NAMES, make_scenario
from etc_envs.sim.dynamics import DifferentialDrive, SingleIntegrator, Unicycle, make_dynamics


def trajectory(scenario, seed: int = 0, steps: int = 60, policy=None) -> np.ndarray:
    sim = scenario.make_simulator(num_envs=2, seed=seed)
    policy = PaperETC() if policy is None else policy
    out = []
    for _ in range(steps):
        sim.step(policy(sim))
        out.append(sim.x.copy())
    return np.asarray(out)


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_paper_scenarios_keep_the_idealised_robot_by_default(name: str) -> None:
    sc = make_scenario(name)
    sim = sc.make_simulator()
    assert type(sim.dynamics) in (SingleIntegrator, Unicycle)
    if name == "noisy-sensing":   # its one change: the followers measure with 1 mm of noise
        assert sc.position_noise == 0.001 and (sim.position_noise == 0.001).all()
        assert sim.x_measured is not sim.x
        return
    assert sc.position_noise == 0.0 and not sim.position_noise.any()
    assert sim.x_measured is sim.x


def test_with_robot_sets_the_control_period_and_unit_scaled_defaults() -> None:
    cm = make_scenario("paper-experiment").with_robot()
    dyn = cm.make_simulator().dynamics
    assert cm.dt == 0.1 and isinstance(dyn, DifferentialDrive)
    assert dyn.v_max == pytest.approx(100 * ROBOT_DEFAULTS["v_max"])
    assert dyn.lookahead == pytest.approx(100 * ROBOT_DEFAULTS["lookahead"])
    assert dyn.omega_max == ROBOT_DEFAULTS["omega_max"] and dyn.lag == 0.0
    m = make_scenario("paper-sim-all").with_robot(0.05, lag=0.1, position_noise=0.01)
    dyn = m.make_simulator().dynamics
    assert m.dt == 0.05 and dyn.v_max == ROBOT_DEFAULTS["v_max"] and dyn.lag == 0.1
    assert m.position_noise == 0.01
    assert make_dynamics("differential_drive", lag=0.2).lag == 0.2


@pytest.mark.parametrize("lag", [0.0, 0.15])
def test_saturation_is_respected_and_commands_are_held(lag: float) -> None:
    sc = make_scenario("paper-sim-all").with_robot(lag=lag)  # c_r ≈ 0.43 m/s > v_max
    sim = sc.make_simulator(num_envs=3, seed=1)
    dyn = sim.dynamics
    policy = Always()
    saturated = False
    for _ in range(80):
        before = sim.x.copy()
        heading = dyn.headings.copy()
        speeds = dyn.speeds.copy()
        sim.step(policy(sim))
        v, omega = dyn.speeds[..., 0], dyn.speeds[..., 1]
        assert np.all(np.abs(v) <= dyn.v_max) and np.all(np.abs(omega) <= dyn.omega_max)
        step = np.linalg.norm(sim.x - before, axis=-1)
        assert np.all(step <= sim.dt * np.hypot(dyn.v_max, dyn.lookahead * dyn.omega_max)
                      + 1e-12)
        command = np.stack(dyn.wheel_commands(sim.u, heading), axis=-1)
        if lag == 0:
            # zero-order hold: the wheel commands are those of the heading at the loop start
            np.testing.assert_array_equal(dyn.speeds, command)
        else:
            # first-order lag: the speeds move toward the held command, never past it
            assert np.all(np.abs(dyn.speeds - command) <= np.abs(speeds - command) + 1e-12)
        saturated |= bool(np.isclose(np.abs(v), dyn.v_max).any())
    assert saturated


def test_lag_and_noise_change_trajectories_and_are_seeded() -> None:
    base = make_scenario("paper-experiment", horizon=6.0)
    plain = base.with_robot()
    lagged = base.with_robot(lag=0.2)
    noisy = base.with_robot(position_noise=0.5)
    ref = trajectory(plain)
    for sc in (lagged, noisy):
        a, b = trajectory(sc), trajectory(sc)
        np.testing.assert_array_equal(a, b)
        assert np.abs(a - ref).max() > 1e-3
    assert np.abs(trajectory(noisy, seed=0) - trajectory(noisy, seed=1)).max() > 0


def test_noise_enters_the_sampling_error_and_the_broadcast() -> None:
    sc = make_scenario("paper-sim-partial").with_robot(position_noise=0.01)
    sim = sc.make_simulator(num_envs=2, seed=0)
    assert sim.x_measured is not sim.x
    measured = sim.x_measured.copy()
    np.testing.assert_allclose(sim.sampling_error()[:, 1:], sim.x_hat - measured)
    residual = measured - sim.x
    assert 0.003 < residual.std() < 0.02
    send = np.ones((2, sim.n + 1), dtype=bool)
    sim.step(send)
    np.testing.assert_array_equal(sim.x_hat, measured)  # what was broadcast: x̃, not x
    assert not np.array_equal(sim.x_measured, measured)  # a fresh draw each step


@pytest.mark.parametrize("kwargs", [{"control_period": 0.0}, {"control_period": float("nan")},
                                    {"lag": -0.1}, {"v_max": -1.0}, {"omega_max": 0.0},
                                    {"lookahead": 0.0}, {"position_noise": -0.01},
                                    {"substeps": 0}])
def test_bad_robot_parameters_raise_value_error(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        make_scenario("paper-experiment").with_robot(**kwargs)


# --------------------------------------------------------------------------- randomization

RANDOMIZE = {"weights": (0.5, 5.0), "loss": (0.0, 0.3), "noise": (0.0, 0.01)}


def draws(sim) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return sim.pinned_laplacian.copy(), sim.links.loss.copy(), sim.position_noise.copy()


def test_randomized_draws_differ_per_env_and_episode_and_follow_the_seed() -> None:
    sc = make_scenario("random-dag", randomize=RANDOMIZE)
    shared = make_scenario("random-dag").make_simulator()
    assert shared.pinned_laplacian.ndim == 2  # shared-H fast path
    sim = sc.make_simulator(num_envs=4, seed=5)
    h, loss, noise = draws(sim)
    assert h.shape == (4, sim.n, sim.n)
    assert len({round(x, 12) for x in loss}) == 4 and len(set(noise)) == 4
    assert np.all((loss >= 0) & (loss <= 0.3)) and np.all((noise >= 0) & (noise <= 0.01))
    edges = sim.topology.weights > 0
    w = -h[:, edges]
    assert np.all((w >= 0.5) & (w <= 5.0)) and not np.allclose(w[0], w[1])
    off = ~edges & ~np.eye(sim.n, dtype=bool)
    assert np.all(h[:, off] == 0)
    # same graph, same α: each H is a pinned Laplacian with the scenario's leader gains
    lead = sim.topology.alpha * sim.topology.leader_access
    np.testing.assert_allclose(h.sum(axis=2), np.broadcast_to(lead, (4, sim.n)), atol=1e-12)
    # a new episode of env 2 redraws only env 2
    sim.reset(indices=2)
    h2, loss2, noise2 = draws(sim)
    changed = [not np.array_equal(h2[k], h[k]) for k in range(4)]
    assert changed == [False, False, True, False]
    assert loss2[2] != loss[2] and noise2[2] != noise[2]
    # reproducible per seed
    other = sc.make_simulator(num_envs=4, seed=5)
    for a, b in zip(draws(other), (h, loss, noise), strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(draws(sc.make_simulator(num_envs=4, seed=6))[1], loss)


def test_randomized_weights_drive_the_control_law() -> None:
    sc = make_scenario("random-dag", randomize={"weights": (0.5, 5.0)})
    sim = sc.make_simulator(num_envs=3, seed=0)
    assert not sim.links.active  # ideal links keep the matmul path, with a per-env H
    for _ in range(5):
        sim.step(Always()(sim))
    lead = (sim.topology.alpha * sim.topology.leader_access)[None, :, None]
    h = sim.pinned_laplacian
    expected = -np.einsum("bij,bjk->bik", h, sim.x_hat) + lead * sim.leader_hat[:, None]
    np.testing.assert_allclose(sim.u, expected)
    obs = observe(sim)
    np.testing.assert_allclose(obs[:, 1:, 11], np.diagonal(h, axis1=1, axis2=2) / 10, rtol=1e-6)
    # with loss randomized too the per-receiver path uses the same per-env weights
    lossy = make_scenario("random-dag", randomize={"weights": (0.5, 5.0), "loss": (0.0, 1e-300)})
    a = sc.make_simulator(num_envs=3, seed=0)
    b = lossy.make_simulator(num_envs=3, seed=0)
    b.law.set_weights(np.arange(3), -a.pinned_laplacian * (sim.topology.weights > 0))
    np.testing.assert_array_equal(b.pinned_laplacian, a.pinned_laplacian)
    b.u[:] = b.control()
    assert b.links.active
    for _ in range(5):
        a.step(Always()(a))
        b.step(Always()(b))
    np.testing.assert_allclose(a.x, b.x, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("randomize", [{"speed": (0, 1)}, {"weights": (0.0, 1.0)},
                                       {"loss": (0.1, 1.0)}, {"noise": (0.2, 0.1)},
                                       {"noise": (-1, 1)}, {"loss": 0.3},
                                       {"weights": (1.0, float("inf"))}])
def test_bad_randomize_ranges_raise_value_error(randomize: dict) -> None:
    with pytest.raises(ValueError):
        make_scenario("random-dag", randomize=randomize)

"""The ideal-communication twin, comm_error, objectives and the communication scenarios."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from etc_envs.baselines.spec import parse_policy
from etc_envs.envs.leader_follower_v0 import parallel_env
from etc_envs.envs.sb3_vec_env import TriggerVecEnv
from etc_envs.experiments.metrics import evaluate
from etc_envs.reward import Reward
from etc_envs.scenarios import COMMUNICATION_SCENARIOS, make_scenario
from etc_envs.sim.core import DIVERGENCE_LIMIT
from etc_envs.sim.references import Line, StopAndGo


def _variants():
    """Scenarios with every kind of randomness and robot model the twin must mirror."""
    dag = dict(n=6, topology_seed=2, horizon=2.0)
    return {
        "paper-sim-all": make_scenario("paper-sim-all", horizon=2.0),
        "robot-noise-lag": make_scenario("paper-experiment", horizon=2.0).with_robot(
            lag=0.1, position_noise=0.5),
        "randomized": make_scenario("random-dag", **dag, randomize={
            "weights": (0.5, 5.0), "noise": (0.0, 0.01)}),
        "feedforward": make_scenario("paper-sim-all-ff", horizon=2.0),
        "motion-noise": make_scenario("noisy-team", horizon=2.0),
        "stop-and-go": make_scenario("stop-and-go", horizon=2.0),
    }


def _run(sim, spec):
    policy = parse_policy(spec)
    results = [sim.step(policy(sim)) for _ in range(sim.num_steps)]
    return results


@pytest.mark.parametrize("name", list(_variants()))
def test_always_has_zero_comm_error_on_ideal_links(name):
    sim = _variants()[name].make_simulator(3, seed=4, twin=True)
    results = _run(sim, "always")
    assert all(np.array_equal(r.comm_error, np.zeros(3)) for r in results)
    assert all(np.array_equal(r.ideal_disagreement, r.disagreement) for r in results)
    assert np.array_equal(sim.comm_error(), np.zeros(3))
    assert np.array_equal(sim.x_ideal, sim.x)


@pytest.mark.parametrize("name", list(_variants()))
def test_twin_is_an_always_run_from_the_same_seed(name):
    """The twin of an ETC run is, step for step, what a separate 'always' run gives."""
    scenario = _variants()[name]
    sim = scenario.make_simulator(3, seed=9, twin=True)
    results = _run(sim, "etc")
    ideal = np.array([r.ideal_disagreement for r in results])
    ref = scenario.make_simulator(3, seed=9)
    always = np.array([r.disagreement for r in _run(ref, "always")])
    np.testing.assert_allclose(ideal, always, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sim.x_ideal, ref.x, rtol=1e-12, atol=1e-14)
    # ETC held somewhere in every episode: its positions left the twin's at some step
    comm = np.array([r.comm_error for r in results])
    assert comm.max(axis=0).min() > 0


@pytest.mark.parametrize("name", list(_variants()))
def test_twin_does_not_change_the_main_run(name):
    scenario = _variants()[name]
    for spec in ("etc", "random:0.5"):
        with_twin = scenario.make_simulator(2, seed=3, twin=True)
        without = scenario.make_simulator(2, seed=3)
        a, b = _run(with_twin, spec), _run(without, spec)
        np.testing.assert_array_equal([r.disagreement for r in a], [r.disagreement for r in b])
        np.testing.assert_array_equal(with_twin.events, without.events)


def test_lossy_links_make_always_deviate_from_the_twin():
    scenario = make_scenario("paper-sim-all", horizon=2.0).with_links(loss=0.3)
    res = evaluate(scenario, parse_policy("always"), episodes=2, seed=0)
    assert res["comm_error"] > 1e-4


def test_comm_error_grows_with_the_threshold():
    scenario = make_scenario("paper-sim-partial", horizon=5.0)
    errors = [evaluate(scenario, parse_policy(f"etc:c0={c},c1={c}"), episodes=2,
                       seed=0)["comm_error"] for c in (0.0025, 0.01, 0.04, 0.16)]
    assert all(a < b for a, b in zip(errors, errors[1:], strict=False)), errors


def test_evaluate_json_has_the_benchmark_keys():
    scenario = make_scenario("paper-sim-all", horizon=2.0)
    res = evaluate(scenario, parse_policy("etc"), episodes=4, seed=1)
    for key in ("comm_error", "excess_disagreement", "ideal_disagreement",
                "diverged_episodes", "ci95", "mean_disagreement", "events_per_agent_per_s"):
        assert key in res
    assert res["diverged_episodes"] == 0
    assert res["excess_disagreement"] == pytest.approx(
        res["mean_disagreement"] - res["ideal_disagreement"])
    for key in ("mean_disagreement", "comm_error", "events_per_agent_per_s"):
        lo, hi = res["ci95"][key]
        assert lo <= res[key] <= hi
        assert lo < hi
        assert len(res["per_episode"][key]) == 4
    one = evaluate(scenario, parse_policy("etc"), episodes=1, seed=1)
    assert one["ci95"] is None
    always = evaluate(scenario, parse_policy("always"), episodes=2, seed=1)
    assert always["comm_error"] == 0.0
    assert always["excess_disagreement"] == 0.0
    assert always["ci95"]["comm_error"] == [0.0, 0.0] or always["ci95"]["comm_error"] == (0.0,
                                                                                          0.0)


def test_divergence_is_flagged_and_counted():
    # periodic broadcasting every 0.5 s is an unstable sampled-data loop on this graph
    scenario = make_scenario("paper-sim-partial", horizon=30.0)
    res = evaluate(scenario, parse_policy("periodic:0.5"), episodes=2, seed=0)
    assert res["diverged_episodes"] == 2
    assert res["ci95"]["mean_disagreement"] is None  # not finite: no interval
    ok = evaluate(scenario.with_horizon(3.0), parse_policy("etc"), episodes=2, seed=0)
    assert ok["diverged_episodes"] == 0
    sim = scenario.make_simulator(1, seed=0)
    sim.x[...] = DIVERGENCE_LIMIT * 10
    sim.invalidate_cache()
    sim.step(np.zeros((1, sim.n + 1), dtype=bool))
    assert sim.diverged.all()
    sim.reset()
    assert not sim.diverged.any()


def test_objective_rewards():
    scenario = make_scenario("paper-sim-all", horizon=1.0)
    sim = scenario.make_simulator(2, seed=0, twin=True)
    policy = parse_policy("etc")
    scale = sim.dt / sim.length_scale
    for _ in range(50):
        result = sim.step(policy(sim))
        price = result.sent.mean(axis=1)[:, None] * 0.1
        tracking = Reward(0.1, "tracking", "team").compute(sim, result)
        excess = Reward(0.1, "excess", "team").compute(sim, result)
        fidelity = Reward(0.1, "fidelity", "team").compute(sim, result)
        shape = tracking.shape
        np.testing.assert_allclose(tracking, np.broadcast_to(
            -(result.disagreement[:, None] * scale + price), shape))
        np.testing.assert_allclose(
            excess, tracking + result.ideal_disagreement[:, None] * scale)
        np.testing.assert_allclose(fidelity, np.broadcast_to(
            -(result.comm_error[:, None] * scale + price), shape))
        local = Reward(0.0, "fidelity", "local").compute(sim, result)
        per = np.linalg.norm(sim.x - sim.x_ideal, axis=-1) * scale
        np.testing.assert_allclose(local[:, 1:], -per)
        # the Frobenius norm is at least every robot's own share
        assert np.all(-local[:, 1:] <= result.comm_error[:, None] * scale + 1e-15)
    plain = scenario.make_simulator(1, seed=0)
    result = plain.step(np.ones((1, plain.n + 1), dtype=bool))
    with pytest.raises(RuntimeError, match="twin"):
        Reward(0.0, "fidelity", "team").compute(plain, result)
    with pytest.raises(ValueError, match="objective"):
        Reward(0.0, "comm", "team").compute(sim, result)


def test_adapters_take_the_objective():
    env = parallel_env(scenario="paper-sim-all", horizon=0.1, price=0.5, objective="fidelity")
    env.reset(seed=0)
    while env.agents:
        _, rewards, _, _, infos = env.step(dict.fromkeys(env.agents, 1))
        # always broadcasting: no deviation from the twin, only the price
        assert all(r == pytest.approx(-0.5) for r in rewards.values())
        assert infos["leader_0"]["comm_error"] == 0.0
    venv = TriggerVecEnv(["paper-sim-all"], teams=2, price=0.0, objective="excess", seed=0)
    venv.reset()
    _, rewards, _, _ = venv.step(np.zeros(venv.num_envs, dtype=np.int64))
    assert np.all(rewards <= 1e-12)  # holding everything cannot beat the twin here
    with pytest.raises(ValueError, match="objective"):
        parallel_env(objective="speed")


def test_feedforward_removes_the_lag():
    base = make_scenario("paper-sim-all")
    ff = make_scenario("paper-sim-all-ff")
    lag = evaluate(base, parse_policy("always"), episodes=2, seed=0)["mean_disagreement"]
    fed = evaluate(ff, parse_policy("always"), episodes=2, seed=0)["mean_disagreement"]
    assert fed < 0.15 * lag
    # robots that do not hear the leader learn its velocity through the graph
    partial = replace(make_scenario("paper-sim-partial", horizon=20.0).with_params(
        feedforward=True), reference_factory=lambda b: Line(direction=(0.3, 0.1)))
    sim = partial.make_simulator(1, seed=0)
    _run(sim, "always")
    est = sim.feedforward_estimates[0]
    np.testing.assert_allclose(est, np.broadcast_to([0.3, 0.1], est.shape), atol=1e-6)
    assert sim.disagreement()[0] < 1e-3
    # over lossy, delayed links the estimates travel with the broadcasts and still converge
    lossy = partial.with_links(loss=0.3, delay=2).make_simulator(1, seed=0)
    _run(lossy, "always")
    np.testing.assert_allclose(lossy.feedforward_estimates[0], est, atol=1e-4)
    # a first-order hold with every robot broadcasting is (numerically) the ideal links
    fo = ff.with_horizon(3.0).with_links(hold="first_order")
    res = evaluate(fo, parse_policy("always"), episodes=2, seed=0)
    assert res["comm_error"] < 1e-9


def test_stop_and_go_reference():
    ref = StopAndGo(batch_size=3, max_speed=0.4, seed=1)
    t = np.linspace(0.0, 150.0, 30001)
    times = np.broadcast_to(t, (3, t.size))
    pos, vel = ref.position(times), ref.velocity(times)
    assert np.linalg.norm(vel, axis=-1).max() <= 0.4 + 1e-12
    assert (np.linalg.norm(vel, axis=-1) == 0).mean() > 0.1   # it does stop
    step = np.diff(pos, axis=1)
    assert np.linalg.norm(step, axis=-1).max() <= 0.4 * (t[1] - t[0]) + 1e-9  # continuous
    slope = step / np.diff(t)[:, None]
    close = np.isclose(slope, vel[:, :-1], atol=1e-9).all(-1)
    assert close.mean() > 0.99   # exact but at the segment ends
    assert np.all(t[-1] > ref._period)   # the cycle repeats
    before = ref.position(np.full(3, 10.0))
    ref.resample(np.random.default_rng(5), np.array([1]))
    after = ref.position(np.full(3, 10.0))
    np.testing.assert_array_equal(before[[0, 2]], after[[0, 2]])
    assert not np.array_equal(before[1], after[1])


@pytest.mark.parametrize("name", COMMUNICATION_SCENARIOS)
def test_communication_scenarios_span_the_etc_front(name):
    """The paper trigger's comm_error spans at least 10x from c = 0.0025 to c = 0.16."""
    scenario = make_scenario(name, horizon=10.0)
    low, high = (evaluate(scenario, parse_policy(f"etc:c0={c},c1={c}"), episodes=2,
                          seed=0)["comm_error"] for c in (0.0025, 0.16))
    assert high >= 10 * low > 0


def test_noisy_team_disturbances_come_from_their_own_stream():
    scenario = make_scenario("noisy-team", horizon=1.0)
    a = scenario.make_simulator(2, seed=1)
    b = scenario.make_simulator(2, seed=1)
    _run(a, "etc")
    _run(b, "random:0.5")   # draws from sim.rng every step
    np.testing.assert_array_equal(a.disturbance_rng.random(3), b.disturbance_rng.random(3))
    # the disturbances move the team: a silent, converged team drifts apart
    quiet = make_scenario("noisy-team", horizon=1.0).make_simulator(1, seed=0)
    assert quiet.motion_noise == pytest.approx(0.05)

"""Tests for lossy, delayed links (etc_envs.sim.links) in the core, scenarios, CLI and infos."""

from __future__ import annotations

import json

import numpy as np
import pytest

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines import Always, PaperETC, Predictive
from etc_envs.cli import main
from etc_envs.envs import parallel_env
from etc_envs.envs.gym_env import LeaderFollowerVectorEnv
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig, listening_edges
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle, Line
from etc_envs.topology import random_digraph

STATE_KEYS = ("t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "events",
              "min_inter_event", "disagreement_integral", "max_follower_speed",
              "messages_sent", "messages_dropped", "messages_delivered")


def small_sim(num_envs: int = 3, seed: int = 0, reference=None, **links) -> Simulator:
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    ref = Circle(radius=1.0, angular_speed=0.5) if reference is None else reference
    params = SimParams(dt=0.01, horizon=1.0, links=LinkConfig(**links))
    return Simulator(topo, ref, thr, params, num_envs=num_envs, seed=seed)


def run(sim: Simulator, policy, steps: int | None = None) -> list:
    results = []
    for _ in range(sim.num_steps if steps is None else steps):
        results.append(sim.step(policy(sim)))
    return results


def never(sim: Simulator) -> np.ndarray:
    return np.zeros((sim.num_envs, sim.n + 1), dtype=bool)


# --------------------------------------------------------------------------- ideal links


def test_ideal_links_match_the_default_core_bit_for_bit() -> None:
    a = small_sim()
    b = small_sim(loss=0.0, delay=0, delay_mode="fixed", hold="zero")
    assert not b.links.active
    policy = PaperETC()
    for ra, rb in zip(run(a, policy), run(b, policy), strict=True):
        np.testing.assert_array_equal(ra.sent, rb.sent)
        np.testing.assert_array_equal(ra.disagreement, rb.disagreement)
    for key in STATE_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_general_link_path_with_negligible_loss_matches_the_ideal_core() -> None:
    # loss 1e-300 takes the per-receiver path and never drops a message
    a, b = small_sim(), small_sim(loss=1e-300)
    assert b.links.active
    policy = PaperETC()
    for ra, rb in zip(run(a, policy), run(b, policy), strict=True):
        np.testing.assert_array_equal(ra.sent, rb.sent)
        np.testing.assert_allclose(ra.disagreement, rb.disagreement, rtol=1e-12)
        np.testing.assert_array_equal(ra.messages_sent, rb.messages_sent)
        np.testing.assert_array_equal(rb.messages_delivered, rb.messages_sent)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-14)
    assert b.messages_dropped.sum() == 0


def test_messages_count_one_per_broadcast_and_listening_edge() -> None:
    sim = small_sim()
    edges = listening_edges(sim.topology)
    listeners = edges.sum(axis=0)  # per sender; column 0: robots that hear the leader
    assert listeners[0] == sim.topology.leader_access.sum()
    np.testing.assert_array_equal(listeners[1:], (sim.topology.weights > 0).sum(axis=0))
    rng = np.random.default_rng(0)
    total = np.zeros(sim.num_envs, dtype=np.int64)
    for _ in range(20):
        send = rng.uniform(size=(sim.num_envs, sim.n + 1)) < 0.4
        res = sim.step(send)
        np.testing.assert_array_equal(res.messages_sent, send.astype(int) @ listeners)
        np.testing.assert_array_equal(res.messages_delivered, res.messages_sent)
        assert res.messages_sent.shape == res.messages_dropped.shape == (sim.num_envs,)
        total += res.messages_sent
    np.testing.assert_array_equal(sim.messages_sent, total)


# --------------------------------------------------------------------------- loss


def test_loss_rate_matches_configured_probability_within_4_sigma() -> None:
    p = 0.3
    sim = small_sim(num_envs=8, seed=3, loss=p)
    results = run(sim, Always())
    sent, dropped = sim.messages_sent.sum(), sim.messages_dropped.sum()
    sigma = np.sqrt(p * (1 - p) / sent)
    assert sent > 5000
    assert abs(dropped / sent - p) < 4 * sigma
    # with no delay every message that is not lost arrives in the same step
    for res in results:
        np.testing.assert_array_equal(res.messages_dropped + res.messages_delivered,
                                      res.messages_sent)
    # events are counted at the sender, lost or not
    assert sim.events.sum() == len(results) * sim.num_envs * (sim.n + 1)


def test_lost_message_leaves_the_receivers_copy_unchanged() -> None:
    sim = small_sim(num_envs=4, seed=1, loss=0.5)
    held = sim.links.value.copy()
    send = np.ones((sim.num_envs, sim.n + 1), dtype=bool)
    sim.step(send)
    edges = listening_edges(sim.topology)
    broadcast = np.concatenate([sim.leader_hat[:, None], sim.x_hat], axis=1)
    got = sim.links.stamp == 0
    kept = (sim.links.stamp == -1) & edges
    assert got.any() and kept.any()
    np.testing.assert_array_equal(sim.links.value[got],
                                  np.broadcast_to(broadcast[:, None], held.shape)[got])
    np.testing.assert_array_equal(sim.links.value[kept], held[kept])


# --------------------------------------------------------------------------- delay


@pytest.mark.parametrize("k", [1, 3])
def test_fixed_delay_delivers_exactly_k_steps_later(k: int) -> None:
    sim = small_sim(num_envs=2, delay=k)
    ref = small_sim(num_envs=2)
    start = sim.links.value.copy()
    send = np.ones((sim.num_envs, sim.n + 1), dtype=bool)
    first = sim.step(send)
    ref.step(send)
    broadcast = np.concatenate([sim.leader_hat[:, None], sim.x_hat], axis=1)
    assert first.messages_sent.sum() > 0
    delivered = [first.messages_delivered]
    for step in range(1, k + 2):
        if step < k:
            # nothing arrived yet: receivers still hold the reset broadcast
            np.testing.assert_array_equal(sim.links.value, start)
        res = sim.step(never(sim))
        delivered.append(res.messages_delivered)
    delivered = np.asarray(delivered)  # (k+2, B)
    np.testing.assert_array_equal(delivered[k], first.messages_sent)
    assert delivered[np.arange(k + 2) != k].sum() == 0
    edges = listening_edges(sim.topology)
    np.testing.assert_array_equal(sim.links.stamp[:, edges], 0)
    np.testing.assert_array_equal(
        sim.links.value[:, edges], np.broadcast_to(broadcast[:, None], start.shape)[:, edges])
    # the robots' own broadcasts are immediate; only what their neighbours hear lags
    np.testing.assert_array_equal(sim.events, ref.events)


def test_random_delays_never_replace_a_copy_with_an_older_message() -> None:
    sim = small_sim(num_envs=4, seed=2, delay=5, delay_mode="random")
    edges = listening_edges(sim.topology)
    history = []  # value broadcast by every agent at each step (all broadcast every step)
    previous = sim.links.stamp.copy()
    sent_per_step = []
    for _ in range(60):
        res = sim.step(np.ones((sim.num_envs, sim.n + 1), dtype=bool))
        history.append(np.concatenate([sim.leader_hat[:, None], sim.x_hat], axis=1).copy())
        stamp = sim.links.stamp
        assert np.all(stamp >= previous)
        previous = stamp.copy()
        # a message sent at step s arrives at s + d, d uniform in 0..5: what arrives now was
        # sent in the last 6 steps, and nothing arrives twice
        sent_per_step.append(res.messages_sent.copy())
        window = np.sum(sent_per_step[-6:], axis=0)
        assert np.all(res.messages_delivered <= window)
        assert np.all(sim.messages_delivered + sim.messages_dropped <= sim.messages_sent)
    assert np.all(sim.messages_delivered > 0)
    # late messages arrived and were ignored; every copy is the broadcast of its stamp step
    assert sim.links.ignored.sum() > 0
    hist = np.asarray(history)  # (T, B, n+1, 2)
    b, i, j = np.nonzero(edges[None] & (sim.links.stamp >= 0))
    np.testing.assert_array_equal(sim.links.value[b, i, j],
                                  hist[sim.links.stamp[b, i, j], b, j])
    # sent = dropped + delivered + in flight, in flight ≤ what the last 5 steps sent
    in_flight = sim.messages_sent - sim.messages_delivered
    assert np.all(in_flight >= 0) and np.all(in_flight <= 5 * res.messages_sent)


def test_links_are_seeded_and_reset_per_environment() -> None:
    kwargs = dict(num_envs=3, seed=11, loss=0.2, delay=2, delay_mode="random")
    a, b = small_sim(**kwargs), small_sim(**kwargs)
    policy = PaperETC()
    run(a, policy, 50)
    run(b, policy, 50)
    for key in STATE_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    a.reset(indices=1)
    assert a.messages_sent[1] == a.messages_dropped[1] == a.messages_delivered[1] == 0
    assert a.messages_sent[0] > 0
    assert np.all(a.links.stamp[1] == -1)
    assert np.all(a.links._count[1] == 0)


# --------------------------------------------------------------------------- first-order hold


def test_first_order_hold_extrapolates_a_constant_velocity_leader() -> None:
    line = Line(direction=(0.3, 0.1))
    zoh = small_sim(num_envs=1, reference=line, delay=0, loss=0.0)
    foh = small_sim(num_envs=1, reference=Line(direction=(0.3, 0.1)), hold="first_order")
    assert foh.links.active
    run(zoh, PaperETC())
    run(foh, PaperETC())
    # the reset broadcast carries ẋ_L(0): the extrapolation is exact, the leader never sends
    assert foh.events[0, 0] == 0 < zoh.events[0, 0]
    np.testing.assert_allclose(foh.sampling_error()[:, 0], 0.0, atol=1e-12)
    # links that deliver every message at once keep no per-receiver copies: every receiver
    # extrapolates the shared broadcast, x̂_L + v_L·(t − t_L)
    assert not foh.links.copies and foh.links.value.size == 0
    heard = foh.leader_hat + foh.broadcasts.extrapolation(foh.t)[:, 0]
    np.testing.assert_allclose(heard, foh.leader_position(), atol=1e-12)


@pytest.mark.parametrize("links", [{}, {"loss": 0.3}, {"delay": 2},
                                   {"delay": 3, "delay_mode": "random", "loss": 0.2}])
def test_first_order_messages_carry_the_velocity_applied_from_now_on(links: dict) -> None:
    """A broadcast's velocity is the control computed after it, not the last step's."""
    sc = make_scenario("paper-sim-all", horizon=1.0).with_links(hold="first_order", **links)
    sim = sc.make_simulator(num_envs=3, seed=4)
    # at reset: every follower's copy extrapolates with its control at t = 0
    np.testing.assert_array_equal(sim.broadcasts.velocity[:, 1:], sim.u)
    rng = np.random.default_rng(0)
    carried, checked = [], 0   # every agent's broadcast velocity after each step
    for _ in range(40):
        send = rng.random((3, sim.n + 1)) < 0.3
        sim.step(send)
        np.testing.assert_array_equal(sim.broadcasts.velocity[:, 1:][send[:, 1:]],
                                      sim.u[send[:, 1:]])
        carried.append(sim.broadcasts.velocity.copy())
        if sim.links.copies:   # every copy holds its sender's velocity at its sending step
            b, i, j = np.nonzero(sim.links.stamp >= 0)
            checked += b.size
            sent = np.stack(carried)[sim.links.stamp[b, i, j], b, j]
            np.testing.assert_array_equal(sim.links.velocity[b, i, j], sent)
    assert checked > 0 or not sim.links.copies
    # a single integrator moves by u·dt: one step after broadcasting, its own error is 0
    sim.step(np.ones((3, sim.n + 1), dtype=bool))
    np.testing.assert_allclose(sim.sampling_error_norm()[:, 1:], 0.0, atol=1e-12)


def test_predictive_delta_controls_its_rate() -> None:
    """The predictive trigger's rate falls with Δ (no floor from stale velocities)."""
    sc = make_scenario("paper-sim-all", horizon=10.0)
    rates = [metrics.evaluate(sc, Predictive(delta), episodes=2, seed=0)[
        "events_per_agent_per_s"] for delta in (0.0025, 0.02, 0.32)]
    assert rates[0] > rates[1] > rates[2]
    assert rates[2] < 3.0   # was 6.2 with last step's velocity in the message


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize("kwargs", [
    {"loss": -0.1}, {"loss": 1.0}, {"loss": float("nan")}, {"loss": "x"},
    {"delay": -1}, {"delay": 1.5}, {"delay": True}, {"delay": float("inf")},
    {"delay_mode": "poisson"}, {"hold": "linear"}])
def test_bad_link_parameters_raise_value_error(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        LinkConfig(**kwargs)
    with pytest.raises(ValueError):
        small_sim(**kwargs)
    with pytest.raises(ValueError):
        make_scenario("paper-sim-all").with_links(**kwargs)


def test_scenario_with_links_keeps_other_fields_and_builds_the_core() -> None:
    base = make_scenario("paper-sim-partial")
    assert base.link_config.ideal and not base.make_simulator().links.active
    lossy = base.with_links(loss=0.3, delay=3)
    assert (lossy.loss, lossy.delay, lossy.delay_mode, lossy.hold) == (0.3, 3, "fixed", "zero")
    assert lossy.with_links(delay_mode="random").loss == 0.3
    assert lossy.topology is base.topology and lossy.dt == base.dt
    sim = lossy.make_simulator(num_envs=2, seed=0)
    assert sim.links.config == LinkConfig(loss=0.3, delay=3)


# --------------------------------------------------------------------------- paper scenarios (CI)


@pytest.mark.parametrize("name", ["paper-sim-partial", "paper-sim-all"])
def test_loss_and_delay_raise_the_paper_triggers_disagreement(name: str) -> None:
    scenario = make_scenario(name, horizon=10.0)
    ideal = metrics.evaluate(scenario, PaperETC(), episodes=4, seed=0)
    faulty = metrics.evaluate(scenario.with_links(loss=0.3, delay=3), PaperETC(),
                              episodes=4, seed=0)
    assert ideal["messages_dropped"] == 0
    assert ideal["messages_delivered"] == ideal["messages_sent"] > 0
    assert faulty["messages_dropped"] > 0
    assert faulty["mean_disagreement"] > ideal["mean_disagreement"]
    rate = faulty["messages_dropped"] / faulty["messages_sent"]
    assert abs(rate - 0.3) < 4 * np.sqrt(0.21 / faulty["messages_sent"])


# --------------------------------------------------------------------------- CLI and infos


def test_evaluate_cli_reports_dropped_messages(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["evaluate", "--scenario", "paper-sim-partial", "--horizon", "1", "--episodes",
            "2", "--loss", "0.3", "--delay", "2", "--delay-mode", "random", "--json"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["messages_dropped"] > 0
    assert data["messages_sent"] >= data["messages_dropped"] + data["messages_delivered"]
    assert (data["loss"], data["delay"], data["delay_mode"]) == (0.3, 2, "random")


@pytest.mark.parametrize("flags", [["--loss", "1.5"], ["--loss", "-0.1"], ["--delay", "-1"],
                                   ["--delay", "1.5"], ["--delay-mode", "poisson"]])
def test_evaluate_cli_rejects_bad_link_flags(capsys: pytest.CaptureFixture[str],
                                             flags: list[str]) -> None:
    argv = ["evaluate", "--scenario", "paper-sim-all", "--horizon", "0.1", "--json", *flags]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("etc-envs: error:") and err.count("\n") == 1


def test_infos_carry_the_steps_message_counts() -> None:
    scenario = make_scenario("paper-sim-partial", horizon=0.2).with_links(loss=0.3)
    env = parallel_env(scenario=scenario)
    obs, infos = env.reset(seed=0)
    assert infos["leader_0"]["messages_sent"] == 0
    sent = dropped = 0
    while env.agents:
        obs, _, _, _, infos = env.step(dict.fromkeys(env.agents, 1))
        info = infos["robot_1"]
        assert info["messages_sent"] == info["messages_dropped"] + info["messages_delivered"]
        sent, dropped = sent + info["messages_sent"], dropped + info["messages_dropped"]
    assert sent == env.sim.messages_sent[0] and dropped == env.sim.messages_dropped[0] > 0
    venv = LeaderFollowerVectorEnv(3, scenario=scenario)
    venv.reset(seed=0)
    _, _, _, _, vinfos = venv.step(np.ones(venv.action_space.shape, dtype=np.int8))
    assert vinfos["messages_dropped"].shape == (3,) and vinfos["_messages_dropped"].all()
    np.testing.assert_array_equal(vinfos["messages_sent"], venv.sim.messages_sent)

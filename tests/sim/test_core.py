"""Tests for the batched simulator core (etc_envs.sim.core) against independent computations."""

from __future__ import annotations

import re

import numpy as np
import pytest

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines import Always, PaperETC, Periodic, RandomSkip
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle
from etc_envs.topology import Topology, random_digraph

# --------------------------------------------------------------------------- helpers


def never(sim):
    return np.zeros((sim.num_envs, sim.n + 1), dtype=bool)


def pinned_laplacian_from_edges(topo: Topology) -> np.ndarray:
    """H = L + αM built from the 1-based edge list (from, to, w): `to` listens to `from`."""
    n = topo.n
    h = np.zeros((n, n))
    for src, dst, w in topo.edges:
        h[dst - 1, dst - 1] += w
        h[dst - 1, src - 1] -= w
    for i in topo.leader_links:
        h[i - 1, i - 1] += topo.alpha
    return h


def small_sim(num_envs=3, seed=0, **settings):
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr,
                     SimParams(dt=0.01, horizon=1.0, **settings), num_envs=num_envs, seed=seed)


def state(sim):
    return {k: np.array(getattr(sim, k)) for k in
            ("t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "events",
             "forced_events", "min_inter_event", "disagreement_integral",
             "initial_disagreement", "max_follower_speed")}


# --------------------------------------------------------------------------- the step


def test_step_rejects_wrong_mask_shape():
    sim = small_sim()
    with pytest.raises(ValueError, match=re.escape("(3, 5)") + ".*" + re.escape("(3, 6)")):
        sim.step(np.ones((3, 5), dtype=bool))
    with pytest.raises(ValueError, match=re.escape("(6,)")):
        sim.step(np.ones(6, dtype=bool))


def test_constructor_rejects_bad_args():
    topo = random_digraph(3, seed=0)
    thr = ExponentialThreshold(0.01, 0.01, 1.0)
    for settings in ({"dt": 0.0, "horizon": 1.0}, {"dt": 0.1, "horizon": 0.05}):
        with pytest.raises(ValueError):
            SimParams(**settings)
    params = SimParams(dt=0.1, horizon=1.0)
    for kwargs in ({"num_envs": 0}, {"safety_threshold": -1.0}, {"repeats": 2, "num_envs": 3}):
        with pytest.raises(ValueError):
            Simulator(topo, Circle(), thr, params, **kwargs)
    with pytest.raises(ValueError, match=re.escape("(3, 2)")):
        Simulator(topo, Circle(), thr, params.replace(offsets=np.zeros((2, 2))))
    with pytest.raises(TypeError, match="SimParams"):
        Simulator(topo, Circle(), thr, {"dt": 0.1, "horizon": 1.0})


def test_keyword_settings_are_deprecated_and_build_the_same_simulator():
    topo = random_digraph(3, seed=0)
    thr = ExponentialThreshold(0.01, 0.01, 1.0)
    with pytest.warns(DeprecationWarning, match="SimParams"):
        old = Simulator(topo, Circle(), thr, dt=0.1, horizon=1.0, loss=0.2, seed=3)
    new = Simulator(topo, Circle(), thr, SimParams(dt=0.1, horizon=1.0,
                                                   links=LinkConfig(loss=0.2)), seed=3)
    assert repr(old.params) == repr(new.params)   # (SimParams compares by identity)
    for _ in range(10):
        send = np.ones((1, 4), dtype=bool)
        np.testing.assert_array_equal(old.step(send).disagreement, new.step(send).disagreement)
    with pytest.raises(TypeError, match="not both"):
        Simulator(topo, Circle(), thr, SimParams(dt=0.1, horizon=1.0), dt=0.1)


# --------------------------------------------------------------------------- control law


def test_control_law_matches_per_robot_loop():
    sim = small_sim()
    topo = sim.topology
    rng = np.random.default_rng(1)
    sim.x_hat[:] = rng.normal(size=sim.x_hat.shape)
    sim.leader_hat[:] = rng.normal(size=sim.leader_hat.shape)
    x_hat, l_hat = sim.x_hat.copy(), sim.leader_hat.copy()
    x_before = sim.x.copy()
    sim.step(never(sim))
    m = np.zeros(topo.n)
    m[np.array(topo.leader_links) - 1] = 1.0
    neighbours = {i: [] for i in range(topo.n)}
    for src, dst, w in topo.edges:
        neighbours[dst - 1].append((src - 1, w))
    expected = np.zeros_like(sim.u)
    for b in range(sim.num_envs):
        for i in range(topo.n):
            u_i = np.zeros(2)
            for j, w in neighbours[i]:
                u_i -= w * (x_hat[b, i] - x_hat[b, j])
            u_i -= topo.alpha * m[i] * (x_hat[b, i] - l_hat[b])
            expected[b, i] = u_i
    np.testing.assert_allclose(sim.u, expected, atol=1e-12)
    np.testing.assert_allclose(sim.local_disagreement(), -expected, atol=1e-12)
    np.testing.assert_allclose(sim.x, x_before + sim.dt * expected, atol=1e-12)


def test_sends_reset_sampling_error_for_exactly_the_senders():
    sim = small_sim()
    rng = np.random.default_rng(2)
    for _ in range(20):
        mask = rng.uniform(size=(3, 6)) < 0.4
        x_before, xl_before = sim.x.copy(), sim.leader_position().copy()
        xh_before, lh_before = sim.x_hat.copy(), sim.leader_hat.copy()
        res = sim.step(mask)
        np.testing.assert_array_equal(res.sent, mask)
        assert not res.forced.any()
        f = mask[:, 1:]
        np.testing.assert_array_equal(sim.x_hat[f], x_before[f])      # e_i(t) = 0
        np.testing.assert_array_equal(sim.x_hat[~f], xh_before[~f])   # untouched
        lead = mask[:, 0]
        np.testing.assert_array_equal(sim.leader_hat[lead], xl_before[lead])
        np.testing.assert_array_equal(sim.leader_hat[~lead], lh_before[~lead])
        # after the move, a sender's error is exactly minus its displacement
        e = sim.sampling_error()
        np.testing.assert_allclose(e[:, 1:][f], (x_before - sim.x)[f], atol=1e-15)


def test_always_matches_forward_euler_closed_loop():
    sc = make_scenario("paper-sim-all", horizon=1.0)
    sim = sc.make_simulator(num_envs=2, seed=3)
    h = pinned_laplacian_from_edges(sc.topology)
    np.testing.assert_allclose(h, sc.topology.pinned_laplacian, atol=1e-14)
    am = sc.topology.alpha * np.isin(np.arange(1, 11), sc.topology.leader_links)
    ref = sim.reference
    x = sim.x.copy()
    policy = Always()
    for k in range(sim.num_steps):
        xl = ref.position(k * sc.dt)
        # x̂ = x(t_k), x̂_L = x_L(t_k): x_{k+1} = x_k + dt(−H x_k + α m x_L(t_k))
        x = x + sc.dt * (-np.einsum("ij,bjd->bid", h, x) + am[None, :, None] * xl)
        res = sim.step(policy(sim))
        delta = x - ref.position((k + 1) * sc.dt)[None, None, :]
        dis = np.sqrt((delta**2).sum(axis=(1, 2)))
        np.testing.assert_allclose(res.disagreement, dis, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sim.x, x, atol=1e-10)
    assert res.truncated.all()
    assert np.all(sim.events == sim.num_steps)


# --------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("policy", [PaperETC(), RandomSkip(0.7)], ids=["etc", "random"])
def test_event_statistics_consistent_with_metrics(policy):
    sc = make_scenario("random-dag", horizon=2.0)
    sim = sc.make_simulator(num_envs=3, seed=5)
    ro = metrics.rollout(sim, policy, price=0.0)
    np.testing.assert_array_equal(sim.events, ro.sent.sum(axis=1))
    for b in range(3):
        gaps = metrics.inter_event_times(ro.sent[b], sc.dt)
        for a, g in enumerate(gaps):
            want = g.min() if g.size else np.inf
            assert sim.min_inter_event[b, a] == pytest.approx(want, abs=1e-9)
    # disagreement integral = right Riemann sum of the recorded ‖δ‖
    riemann = ro.disagreement[:, 1:].sum(axis=1) * sc.dt
    np.testing.assert_allclose(sim.disagreement_integral, riemann, rtol=1e-12)
    # summarize uses the trapezoid rule: R − T = dt (δ_N − δ_0) / 2 exactly
    summ = metrics.summarize(sc, ro)
    trap = summ["mean_disagreement"] * sc.horizon * 3
    np.testing.assert_allclose(
        riemann.sum() - trap,
        sc.dt * (ro.disagreement[:, -1] - ro.disagreement[:, 0]).sum() / 2, atol=1e-10)
    assert summ["events_total"] == int(sim.events.sum())
    n1 = sc.topology.n + 1
    assert summ["events_per_agent_per_s"] == pytest.approx(sim.events.sum() / (n1 * 2.0 * 3))
    assert summ["min_inter_event_time"] == pytest.approx(sim.min_inter_event.min())


def test_initial_disagreement_matches_start_state():
    sc = make_scenario("random-dag", horizon=1.0)
    sim = sc.make_simulator(num_envs=3, seed=5)
    d = sim.x - sim.leader_position()[:, None, :]
    np.testing.assert_allclose(sim.initial_disagreement,
                               np.sqrt((d**2).sum(axis=(1, 2))), rtol=1e-14)
    np.testing.assert_allclose(sim.disagreement(), sim.initial_disagreement, rtol=1e-14)
    # followers start within init_spread of the leader
    assert np.all(np.linalg.norm(d, axis=-1) <= sc.init_spread)


def test_min_inter_event_always_and_periodic():
    sc = make_scenario("paper-sim-all", horizon=2.0)
    sim = sc.make_simulator(num_envs=2, seed=0)
    metrics.rollout(sim, Always())
    np.testing.assert_allclose(sim.min_inter_event, sc.dt, rtol=1e-9)
    sim = sc.make_simulator(num_envs=2, seed=0)
    ro = metrics.rollout(sim, Periodic(0.5))
    np.testing.assert_allclose(sim.min_inter_event, 0.5, rtol=1e-9)
    np.testing.assert_array_equal(sim.events, 3)  # t = 0.5, 1.0, 1.5 (the horizon is 2 s)
    assert metrics.summarize(sc, ro)["min_inter_event_time"] == pytest.approx(0.5)
    # never sending: no inter-event time at all
    sim = sc.make_simulator(num_envs=2, seed=0)
    ro = metrics.rollout(sim, never)
    assert np.all(np.isinf(sim.min_inter_event)) and sim.events.sum() == 0
    assert metrics.summarize(sc, ro)["min_inter_event_time"] is None


# --------------------------------------------------------------------------- reset, seeds


@pytest.mark.parametrize("name", ["random-dag", "paper-experiment"])
def test_reset_one_index_leaves_others_untouched(name):
    sc = make_scenario(name, horizon=1.0)
    sim = sc.make_simulator(num_envs=3, seed=7)
    policy = PaperETC()
    for _ in range(30):
        sim.step(policy(sim))
    before = state(sim)
    heads = None if sim.dynamics.headings is None else sim.dynamics.headings.copy()
    t_probe = np.full(3, 0.37)
    ref_before = sim.reference.position(t_probe)
    sim.reset(indices=[1])
    after = state(sim)
    for key in before:
        np.testing.assert_array_equal(after[key][[0, 2]], before[key][[0, 2]], err_msg=key)
    assert sim.t[1] == 0.0 and sim.steps[1] == 0 and sim.events[1].sum() == 0
    np.testing.assert_array_equal(sim.x_hat[1], sim.x[1])
    np.testing.assert_array_equal(sim.leader_hat[1], sim.leader_position()[1])
    assert not np.allclose(after["x"][1], before["x"][1])
    ref_after = sim.reference.position(t_probe)
    np.testing.assert_array_equal(ref_after[[0, 2]], ref_before[[0, 2]])
    if sim.reference.batch_size is not None:
        assert not np.allclose(ref_after[1], ref_before[1])  # new random reference for env 1
    if heads is not None:
        np.testing.assert_array_equal(sim.dynamics.headings[[0, 2]], heads[[0, 2]])
        assert not np.allclose(sim.dynamics.headings[1], heads[1])
    sim.reset(indices=2)  # an int works too
    assert sim.t[2] == 0.0 and sim.t[0] > 0
    with pytest.raises(ValueError, match="0..2"):
        sim.reset(indices=[3])


def test_same_seed_same_trajectory_different_seed_differs():
    sc = make_scenario("random-dag", horizon=1.0)

    def run(seed):
        sim = sc.make_simulator(num_envs=2, seed=seed)
        x0 = sim.x.copy()
        ro = metrics.rollout(sim, RandomSkip(0.5), record_positions=True)
        return x0, ro

    x_a, ro_a = run(11)
    x_b, ro_b = run(11)
    x_c, _ = run(12)
    np.testing.assert_array_equal(x_a, x_b)
    np.testing.assert_array_equal(ro_a.positions, ro_b.positions)
    np.testing.assert_array_equal(ro_a.leader, ro_b.leader)
    np.testing.assert_array_equal(ro_a.sent, ro_b.sent)
    assert not np.allclose(x_a, x_c)
    # reset(seed=...) re-seeds: equal to a fresh simulator with that seed
    sim = sc.make_simulator(num_envs=2, seed=0)
    sim.reset(seed=11)
    np.testing.assert_array_equal(sim.x, x_a)


# --------------------------------------------------------------------------- safety cap


def test_safety_threshold_forces_broadcasts():
    cap = 0.05
    sc = make_scenario("paper-sim-all", horizon=2.0)
    sim = sc.make_simulator(num_envs=2, seed=1, safety_threshold=cap)
    forced_total = 0
    for _ in range(sim.num_steps):
        x_before, xl_before = sim.x.copy(), sim.leader_position().copy()
        res = sim.step(never(sim))
        np.testing.assert_array_equal(res.sent, res.forced)
        forced_total += int(res.forced.sum())
        moved = np.concatenate([
            np.linalg.norm(sim.leader_position() - xl_before, axis=-1)[:, None],
            np.linalg.norm(sim.x - x_before, axis=-1)], axis=1)
        err = np.linalg.norm(sim.sampling_error(), axis=-1)
        assert np.all(err <= cap + moved + 1e-12)
    assert forced_total > 0
    np.testing.assert_array_equal(sim.forced_events, sim.events)
    assert sim.forced_events.sum() == forced_total
    # the leader moves at ≤ 0.43 m/s, so it needs at least cap / (0.43 dt) steps between sends
    assert sim.min_inter_event[:, 0].min() >= np.floor(cap / (0.43 * sc.dt)) * sc.dt - 1e-9


def test_safety_threshold_does_not_double_count_policy_sends():
    sc = make_scenario("paper-sim-all", horizon=0.5)
    sim = sc.make_simulator(num_envs=2, seed=1, safety_threshold=1e-6)
    metrics.rollout(sim, Always())
    assert sim.forced_events.sum() == 0
    np.testing.assert_array_equal(sim.events, sim.num_steps)

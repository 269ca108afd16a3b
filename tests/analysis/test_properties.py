"""Property tests: certificates and the valid bound over random rooted DAGs and digraphs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st
from oracles import ORACLE_KEYS, oracle
from scipy.linalg import expm

from etc_envs import analysis
from etc_envs.baselines import PaperETC
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario
from etc_envs.topology import random_dag, random_digraph

GENERATORS = {"dag": random_dag, "digraph": random_digraph}
HORIZON = 3.0
#: how many examples: the Hypothesis profile (tests/conftest.py: "ci" by default, "deep")
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def topologies(draw, max_n=8):
    kind = draw(st.sampled_from(sorted(GENERATORS)))
    n = draw(st.integers(2, max_n))
    seed = draw(st.integers(0, 2**16))
    alpha = draw(st.floats(0.5, 5.0))
    edge_prob = draw(st.sampled_from([0.1, 0.3, 0.6]))
    topo = GENERATORS[kind](n, edge_prob=edge_prob, seed=seed, alpha=alpha)
    note(f"{kind} n={n} seed={seed} alpha={alpha!r} edge_prob={edge_prob}\n{topo.to_json(None)}")
    assert topo.is_acyclic() == (kind == "dag")
    return topo


def scenario_for(topo):
    return make_scenario("random-dag", horizon=HORIZON).with_topology(topo)


def mu2_of(h):
    return float(np.linalg.eigvalsh(-(h + h.T) / 2)[-1])


@SETTINGS
@given(topo=topologies())
def test_certificate_is_negative_and_bounds_the_matrix_exponential(topo):
    sc = scenario_for(topo)
    assert sc.topology is topo
    cert = sc.certificate
    h = np.asarray(topo.pinned_laplacian)
    assert cert == analysis.certificate(h)  # the new graph's certificate, not a cached one
    assert cert.mu < 0 and cert.factor >= 1.0
    assert sc.threshold.rate == pytest.approx(-cert.mu, rel=1e-15)
    mu2 = mu2_of(h)
    if mu2 < 0:
        assert cert.norm == "2" and cert.mu == pytest.approx(mu2, rel=1e-9, abs=1e-12)
    else:
        assert cert.norm == "diagonal"
    for t in (0.0, 0.05, 0.3, 1.0, 2.5, 6.0):
        norm = np.linalg.norm(expm(-h * t), 2)
        assert norm <= cert.factor * np.exp(cert.mu * t) * (1 + 1e-9) + 1e-12


def _bound_check(topo, seed):
    sc = scenario_for(topo)
    sim = sc.make_simulator(num_envs=2, seed=seed)
    ro = metrics.rollout(sim, PaperETC(), price=0.0)
    summary = metrics.summarize(sc, ro)
    _, valid = metrics.valid_bound_curves(sc, ro)
    worst = float((ro.disagreement / valid).max())
    msg = f"seed={seed} worst ratio ‖δ‖/valid = {worst:.6f}\n{topo.to_json(None)}"
    assert summary["finite"], msg
    assert np.all(ro.disagreement <= valid * (1 + 1e-9)), msg
    assert summary["bound_violations"] == 0
    return sc, sim, ro


@SETTINGS
@given(topo=topologies(), seed=st.integers(0, 2**16))
def test_paper_trigger_respects_the_valid_bound(topo, seed):
    _bound_check(topo, seed)


def test_valid_bound_holds_on_diagonal_certificates():
    # about a third of random rooted DAGs have μ₂ ≥ 0: make sure that case is exercised
    found = 0
    for s in range(60):
        topo = random_dag(6, seed=s, alpha=1.0, edge_prob=0.3)
        if scenario_for(topo).certificate.norm == "diagonal":
            found += 1
            _bound_check(topo, s)
            if found == 3:
                break
    assert found == 3


@SETTINGS
@given(topo=topologies(), seed=st.integers(0, 2**16))
def test_no_zeno_inter_event_times(topo, seed):
    sc = scenario_for(topo)
    sim = sc.make_simulator(num_envs=2, seed=seed)
    ro = metrics.rollout(sim, PaperETC(), price=0.0)
    dt, c0 = sc.dt, sc.c0
    events = ro.sent.sum(axis=1)
    assert np.all(events < sim.num_steps)  # never an event at every single check
    assert np.all(ro.min_inter_event >= dt * (1 - 1e-9))
    # after a broadcast ‖e_i‖ grows by at most (speed · dt) per step and must reach g ≥ c0:
    # a gap of k steps needs k ≥ c0 / (speed · dt)
    speed = np.concatenate([np.full((2, 1), sc.c_r),
                            np.repeat(ro.max_follower_speed[:, None], sc.topology.n, axis=1)],
                           axis=1)
    min_steps = np.maximum(1, np.ceil(c0 / (speed * dt) - 1e-9))
    assert np.all(ro.min_inter_event >= min_steps * dt * (1 - 1e-9))
    # the leader moves at ≤ c_r = 0.4 m/s with c0 = 0.01 m and dt = 0.01 s: ≥ 3 steps
    assert np.all(ro.min_inter_event[:, 0] >= 3 * dt * (1 - 1e-9))


@SETTINGS
@given(topo=topologies(), delta0=st.floats(0.0, 5.0))
def test_valid_bound_dominates_the_printed_bound(topo, delta0):
    sc = scenario_for(topo)
    t = np.linspace(0.0, 20.0, 801)
    paper, valid = sc.bounds(t, delta0, overshoot=0.0)
    rep = sc.analysis()
    if rep.mu < 0:
        assert np.all(np.isfinite(paper))
        assert np.all(valid >= paper * (1 - 1e-12))
        # also for the un-inflated threshold (dt = 0): g decreasing ⇒ ∫e^{μ(t−s)}g(s)ds ≥ g(t)·∫
        exact = analysis.valid_bound(t, delta0, rep.certificate.mu, rep.K, sc.threshold,
                                     topo.n, sc.c_r, factor=rep.certificate.factor)
        assert np.all(exact >= paper * (1 - 1e-12))
        assert paper[0] == pytest.approx(delta0) and valid[0] >= delta0
    else:
        assert np.all(np.isnan(paper))
        assert rep.certificate.norm == "diagonal"
    assert np.all(np.isfinite(valid)) and np.all(valid[1:] > 0)


# ------------------------------------------------------------- lossy and delayed links
LINKS = st.fixed_dictionaries({
    "loss": st.sampled_from([0.0, 0.1, 0.4]),
    "delay": st.integers(0, 4),
    "delay_mode": st.sampled_from(["fixed", "random"]),
    "hold": st.sampled_from(["zero", "first_order"]),
})
LINK_HORIZON = 1.0


@SETTINGS
@given(topo=topologies(max_n=30), links=LINKS, seed=st.integers(0, 2**16))
def test_reported_errors_equal_separate_simulators_over_any_links(topo, links, seed):
    """comm_error and the disagreements against a separate ``always`` run on ideal links."""
    sc = scenario_for(topo).with_horizon(LINK_HORIZON).with_links(**links)
    res = metrics.evaluate(sc, PaperETC(), episodes=2, seed=seed)
    want = oracle(sc, "etc", episodes=2, seed=seed)
    for key in ORACLE_KEYS:
        np.testing.assert_allclose(res["per_episode"][key], want[key], rtol=1e-9, atol=1e-12,
                                   err_msg=key)


@SETTINGS
@given(topo=topologies(max_n=30), links=LINKS, seed=st.integers(0, 2**16))
def test_message_accounting_over_any_links(topo, links, seed):
    """Each broadcast is one message per listener; lost, delivered and in flight add up."""
    sc = scenario_for(topo).with_horizon(LINK_HORIZON).with_links(**links)
    sim = sc.make_simulator(num_envs=2, seed=seed)
    n = topo.n
    w = np.array(topo.weights, dtype=float)
    listeners = np.concatenate([[int(np.sum(topo.leader_access))],
                                [int(np.sum((w[:, j] > 0) & (np.arange(n) != j)))
                                 for j in range(n)]])
    policy = PaperETC()
    sent_steps, events = [], np.zeros((2, n + 1), dtype=np.int64)
    for _ in range(sim.num_steps):
        res = sim.step(policy(sim))
        events += res.sent
        np.testing.assert_array_equal(res.messages_sent, res.sent.astype(int) @ listeners)
        assert np.all(res.messages_dropped <= res.messages_sent)
        sent_steps.append(res.messages_sent.copy())
        in_flight = sim.messages_sent - sim.messages_dropped - sim.messages_delivered
        assert np.all(in_flight >= 0)
        # a message waits `delay` steps at most: in flight, it was sent in the last `delay`
        recent = np.sum(sent_steps[max(0, len(sent_steps) - links["delay"]):], axis=0) \
            if links["delay"] else np.zeros(2, dtype=np.int64)
        assert np.all(in_flight <= recent), (in_flight, recent)
    np.testing.assert_array_equal(sim.events, events)
    if links["loss"] == 0.0:
        assert np.all(sim.messages_dropped == 0)
    elif sim.messages_sent.sum() > 200:
        # about `loss` of the messages are lost (binomial; 6 standard deviations)
        total = sim.messages_sent.sum()
        sd = np.sqrt(total * links["loss"] * (1 - links["loss"]))
        assert abs(sim.messages_dropped.sum() - links["loss"] * total) <= 6 * sd + 1

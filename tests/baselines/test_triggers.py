"""Tests for the trigger policies in baselines/ and their SPEC strings."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from etc_envs.baselines import (
    Always,
    DynamicTrigger,
    Lookahead,
    MixedThreshold,
    PaperETC,
    Periodic,
    Predictive,
    RandomSkip,
    RelativeThreshold,
    parse_policy,
)
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario

# --------------------------------------------------------------------------- specs

GOOD_SPECS = [
    ("etc", PaperETC, {"params": {"c0": None, "c1": None, "rate": None}}),
    ("etc:c0=0.02,c1=0.5", PaperETC, {"params": {"c0": 0.02, "c1": 0.5, "rate": None}}),
    ("etc:c0=0.02,c1=0.5,rate=1.5", PaperETC,
     {"params": {"c0": 0.02, "c1": 0.5, "rate": 1.5}}),
    ("etc:rate=0.3", PaperETC, {"params": {"c0": None, "c1": None, "rate": 0.3}}),
    ("periodic:0.5", Periodic, {"period": 0.5}),
    ("always", Always, {}),
    ("relative:0.3", RelativeThreshold, {"sigma": 0.3}),
    ("random:0.2", RandomSkip, {"p": 0.2}),
    ("random:0", RandomSkip, {"p": 0.0}),
    ("relative:0.3,leader=0.05", RelativeThreshold, {"sigma": 0.3, "leader": 0.05}),
    ("mixed:0.1,0.02", MixedThreshold, {"sigma": 0.1, "c0": 0.02}),
    ("mixed:0,0.02", MixedThreshold, {"sigma": 0.0, "c0": 0.02}),
    ("dynamic:0.01,1,10", DynamicTrigger, {"sigma": 0.01, "beta": 1.0, "theta": 10.0,
                                           "leader": None}),
    ("dynamic:0.01,1,10,leader=0.03", DynamicTrigger, {"leader": 0.03}),
    ("predictive:0.02", Predictive, {"delta": 0.02, "hold": "first_order"}),
    ("predictive:0.02,leader=0.002", Predictive, {"delta": 0.02, "leader_delta": 0.002}),
    ("mixed:0.1,0.02,leader=0.005", MixedThreshold, {"c0": 0.02, "leader_c0": 0.005}),
    ("mixed:0.1,0.02", MixedThreshold, {"leader": None, "leader_c0": 0.02}),
    ("periodic:0.5,leader=0.1", Periodic, {"period": 0.5, "leader_period": 0.1}),
    ("etc:c0=0.02,leader=0.001", PaperETC, {"leader": 0.001}),
    ("etc:leader=0.001", PaperETC, {"leader": 0.001,
                                    "params": {"c0": None, "c1": None, "rate": None}}),
    ("lookahead:0.3:predictive:0.0025", Lookahead, {"horizon": 0.3, "price": 1e-3,
                                                    "hold": "first_order"}),
    ("lookahead:0.2,price=0.01:mixed:0.1,0.02,leader=0.005", Lookahead,
     {"horizon": 0.2, "price": 0.01, "hold": None, "futures": 0}),
    ("lookahead:0.1,futures=4:predictive:0.0025", Lookahead,
     {"futures": 4, "spec": "lookahead:0.1,futures=4:predictive:0.0025"}),
    ("lookahead:0.1, price=0.01 , futures = 2 :etc", Lookahead,
     {"futures": 2, "price": 0.01, "spec": "lookahead:0.1,price=0.01,futures=2:etc"}),
    ("lookahead:0.1,clairvoyant:etc", Lookahead, {"futures": 0, "spec": "lookahead:0.1:etc"}),
    ("lookahead:0.1,futures=0:etc", Lookahead, {"futures": 0, "spec": "lookahead:0.1:etc"}),
    ("lookahead:0.1,links=acks,futures=2:etc", Lookahead,
     {"futures": 2, "links": "acks", "spec": "lookahead:0.1,futures=2,links=acks:etc"}),
    ("lookahead:0.1,futures=2,links=true:etc", Lookahead,
     {"links": "true", "spec": "lookahead:0.1,futures=2:etc"}),
]


@pytest.mark.parametrize(("spec", "cls", "attrs"), GOOD_SPECS, ids=[s for s, _, _ in GOOD_SPECS])
def test_parse_policy_good_specs(spec, cls, attrs):
    policy = parse_policy(spec)
    assert type(policy) is cls
    for key, value in attrs.items():
        assert getattr(policy, key) == value
    again = parse_policy(policy.spec)
    assert type(again) is cls and again.spec == policy.spec
    for key, value in attrs.items():
        assert getattr(again, key) == value
    assert parse_policy(f"  {spec} ").spec == policy.spec  # surrounding blanks are ignored


def test_spec_rebuilds_the_same_parameters_exactly():
    for policy, attr in ((Periodic(0.123456789), "period"),
                         (RelativeThreshold(0.3333333333), "sigma"),
                         (RandomSkip(0.123456789), "p")):
        assert getattr(parse_policy(policy.spec), attr) == getattr(policy, attr)
    etc = PaperETC(c0=0.0123456789, c1=1.0, rate=2.0)
    assert parse_policy(etc.spec).params == etc.params


BAD_SPECS = {
    "": "empty",
    "   ": "empty",
    "foo": "unknown policy",
    "periodic:": "needs an argument",
    "periodic:-1": "period",
    "periodic:0": "period",
    "periodic:abc": "must be a number",
    "random:1.5": r"\[0, 1\)",
    "random:-0.1": r"\[0, 1\)",
    "relative:0": "sigma",
    "etc:c0": "bad etc parameter",
    "etc:q=1": "bad etc parameter",
    "etc:c0=1,c0=2": "given twice",
    "always:3": "no argument",
    "etc:c0=nan": "finite",
    "periodic:inf": "finite",
    "etc:c0=x": "must be a number",
    "mixed:0.1": "takes 2 parameters",
    "mixed:": "needs an argument",
    "mixed:0.1,0": "c0 must be a positive",
    "mixed:-0.1,0.1": "sigma must be a non-negative",
    "random:0.1,leader=1": "takes 1 parameter",
    "mixed:0.1,0.1,leader=0": "leader threshold",
    "mixed:0.1,0.1,leader=1,leader=2": "takes 2 parameters",
    "periodic:0.1,leader=-1": "leader period",
    "predictive:0.1,leader=nan": "finite",
    "etc:leader=0": "leader threshold",
    "etc:leader=1,leader=2": "given twice",
    "mixed:0.1,": "takes 2 parameters",
    "dynamic:1,2": "takes 3 parameters",
    "dynamic:0,1,1": "sigma must be a positive",
    "dynamic:1,0,1": "beta must be a positive",
    "dynamic:1,1,-1": "theta must be a positive",
    "dynamic:1,1,1,leader=0": "leader threshold",
    "dynamic:1,1,1,lead=1": "takes 3 parameters",
    "predictive:0": "delta must be a positive",
    "predictive:nan": "finite",
    "predictive:1,2": "takes 1 parameter",
    "relative:0.1,leader=inf": "finite",
    "relative:0.1,0.2": "takes 1 parameter",
    "lookahead": "lookahead:H",
    "lookahead:0.3": "lookahead:H",
    "lookahead:0.3:": "lookahead:H",
    "lookahead::etc": "lookahead:H",
    "lookahead:x:etc": "must be a number",
    "lookahead:-1:etc": "positive number of seconds",
    "lookahead:0:etc": "positive number of seconds",
    "lookahead:0.3,price=-1:etc": "non-negative",
    "lookahead:0.3,price=nan:etc": "finite",
    "lookahead:0.3,lambda=1:etc": "bad lookahead parameter",
    "lookahead:0.3,futures=-1:etc": "whole number",
    "lookahead:0.3,futures=1.5:etc": "whole number",
    "lookahead:0.3,futures=1e1:etc": "whole number",
    "lookahead:0.3,futures=:etc": "whole number",
    "lookahead:0.3,futures=65:etc": "from 0 \\(clairvoyant\\) to 64",
    "lookahead:0.3,futures=1,futures=2:etc": "given twice",
    "lookahead:0.3,price=1,price=2:etc": "given twice",
    "lookahead:0.3,clairvoyant,futures=2:etc": "given twice",
    "lookahead:0.3,futures=2,links=belief:etc": "links must be one of true, acks",
    "lookahead:0.3,links=acks:etc": "links=acks needs sampled futures",
    "lookahead:0.3,futures=2,links=acks,links=true:etc": "given twice",
    "lookahead:0.3:lookahead:0.1:etc": "analytic rule",
    "lookahead:0.3:model.zip": "analytic rule",
    "lookahead:0.3:foo": "unknown policy",
}


@pytest.mark.parametrize("spec", sorted(BAD_SPECS))
def test_parse_policy_bad_specs(spec):
    with pytest.raises(ValueError, match=BAD_SPECS[spec]):
        parse_policy(spec)


@pytest.mark.parametrize("spec", ["etc:c0=-1", "etc:c1=-0.5", "etc:rate=-2"])
def test_parse_policy_rejects_negative_etc_parameters_at_parse_time(spec):
    with pytest.raises(ValueError):
        parse_policy(spec)


# --------------------------------------------------------------------------- PaperETC


def _etc_sim():
    sc = make_scenario("random-dag", n=5, topology_seed=2, horizon=2.0)
    return sc, sc.make_simulator(num_envs=2, seed=0)


def test_paper_etc_fires_exactly_at_threshold():
    sc, sim = _etc_sim()
    sim.t[:] = [0.0, 0.7]
    rate = -sc.certificate.mu
    g = 0.01 + 0.01 * np.exp(-rate * sim.t)  # scenario: c0 = c1 = 0.01, rate = −μ
    np.testing.assert_allclose(sim.threshold_value(), g, rtol=1e-14)
    policy = PaperETC()
    # per agent, ‖e‖ as a multiple of g: above, below, exactly on, far above, zero, just below
    factors = np.array([[1 + 1e-6, 1 - 1e-6, 1.0, 3.0, 0.0, 1 - 1e-9],
                        [1 - 1e-6, 1 + 1e-6, 1.0, 0.0, 2.0, 1 + 1e-9]])
    sim.x[:] = 0.0
    exact = policy.threshold_for(sim)(sim.t)  # bit-exact g for the "exactly on" agents
    for b in range(2):
        for a in range(6):
            gb = exact[b] if factors[b, a] == 1.0 else g[b] * factors[b, a]
            err = np.array([gb, 0.0]) if a % 2 else np.array([0.0, -gb])
            if a == 0:
                sim.leader_hat[b] = sim.leader_position()[b] + err
            else:
                sim.x_hat[b, a - 1] = err
    fired = policy(sim)
    assert fired.shape == (2, 6) and fired.dtype == bool
    # the leader's error goes through a subtraction: only the margins are tested there
    np.testing.assert_array_equal(fired[:, 1:], factors[:, 1:] >= 1.0)
    np.testing.assert_array_equal(fired[:, 0], factors[:, 0] > 1.0)


def test_paper_etc_custom_parameters():
    sc, sim = _etc_sim()
    sim.t[:] = [0.4, 1.3]
    sim.x[:] = 0.0
    rng = np.random.default_rng(0)
    sim.x_hat[:] = rng.normal(scale=0.1, size=sim.x_hat.shape)
    err = np.linalg.norm(sim.sampling_error(), axis=-1)
    full = PaperETC(c0=0.05, c1=0.2, rate=0.5)
    g = 0.05 + 0.2 * np.exp(-0.5 * sim.t)
    np.testing.assert_array_equal(full(sim), err >= g[:, None])
    partial = PaperETC(c0=0.08)  # c1 and rate from the scenario
    g = 0.08 + 0.01 * np.exp(sc.certificate.mu * sim.t)
    np.testing.assert_array_equal(partial(sim), err >= g[:, None])
    assert (err >= g[:, None]).any() and not (err >= g[:, None]).all()


def test_relative_threshold_rule():
    _, sim = _etc_sim()
    rng = np.random.default_rng(1)
    for _ in range(10):
        sim.step(rng.uniform(size=(2, 6)) < 0.3)
    policy = RelativeThreshold(0.3)
    e = np.linalg.norm(sim.sampling_error(), axis=-1)
    z = np.linalg.norm(-sim.u, axis=-1)
    fired = policy(sim)
    np.testing.assert_array_equal(fired[:, 1:], e[:, 1:] > 0.3 * z)
    np.testing.assert_array_equal(fired[:, 0], e[:, 0] >= sim.threshold_value())


# --------------------------------------------------------------------------- periodic, random


@pytest.mark.parametrize(("period", "every"), [(0.05, 5), (0.0123, 1), (0.026, 3), (0.001, 1)])
def test_periodic_period_in_steps(period, every):
    # dt = 0.01 s: the period is rounded to whole steps (at least one)
    sc = make_scenario("random-dag", horizon=0.5)
    sim = sc.make_simulator(num_envs=2, seed=0)
    ro = metrics.rollout(sim, Periodic(period))
    steps = np.flatnonzero(ro.sent[0, :, 0])
    np.testing.assert_array_equal(steps, np.arange(every, sim.num_steps, every))
    assert ro.sent.all(axis=2).sum() == ro.sent.any(axis=2).sum()  # all agents in lockstep


def test_random_skip_send_rate():
    p = 0.35
    sc = make_scenario("random-dag", horizon=1.0)
    sim = sc.make_simulator(num_envs=8, seed=4)
    ro = metrics.rollout(sim, RandomSkip(p))
    count = ro.sent.size
    rate = ro.sent.mean()
    sigma = math.sqrt(p * (1 - p) / count)
    assert abs(rate - (1 - p)) < 4 * sigma
    assert parse_policy("random:0").__call__(sim).all()


# --------------------------------------------------------------------------- behaviour


@pytest.fixture(scope="module")
def paper_sim_5s():
    sc = make_scenario("paper-sim-all", horizon=5.0)
    etc = metrics.evaluate(sc, PaperETC(), episodes=3, seed=0)
    return sc, etc


def test_paper_trigger_saves_events_at_equal_tracking(paper_sim_5s):
    sc, etc = paper_sim_5s
    always = metrics.evaluate(sc, Always(), episodes=3, seed=0)
    assert etc["events_total"] < 0.25 * always["events_total"]
    assert etc["mean_disagreement"] == pytest.approx(always["mean_disagreement"], rel=0.05)
    assert etc["bound_violations"] == 0 and always["bound_violations"] == 0
    assert etc["forced_events"] == 0 and etc["finite"]


@pytest.mark.xfail(strict=True, reason="finding: on paper-sim-all (5 s, seeds 0-2) RandomSkip "
                   "at the ETC's event budget tracks ~1-2% better than the paper trigger")
def test_paper_trigger_beats_random_at_equal_budget(paper_sim_5s):
    sc, etc = paper_sim_5s
    per_step = etc["events_per_agent_per_s"] * sc.dt  # ETC's send probability per check
    rnd = metrics.evaluate(sc, RandomSkip(1.0 - per_step), episodes=3, seed=0)
    # same budget (within sampling noise: 3·1000·11 draws give σ ≈ 0.002)
    assert rnd["events_per_agent_per_s"] * sc.dt == pytest.approx(per_step, abs=0.01)
    assert etc["mean_disagreement"] <= rnd["mean_disagreement"]


def test_paper_trigger_beats_random_at_equal_budget_on_comm_error(paper_sim_5s):
    """What the xfail above misses: measured against ideal communication, ETC wins clearly."""
    sc, etc = paper_sim_5s
    per_step = etc["events_per_agent_per_s"] * sc.dt
    rnd = metrics.evaluate(sc, RandomSkip(1.0 - per_step), episodes=3, seed=0)
    assert rnd["events_per_agent_per_s"] * sc.dt == pytest.approx(per_step, abs=0.01)
    assert 3 * etc["comm_error"] < rnd["comm_error"]


# --------------------------------------------------------------------------- tuned families


def test_mixed_threshold_rule():
    sc, sim = _etc_sim()
    rng = np.random.default_rng(3)
    sim.x_hat[...] += rng.normal(scale=0.05, size=sim.x_hat.shape)
    sim.invalidate_cache()
    policy = MixedThreshold(0.2, 0.03)
    send = policy(sim)
    err = np.linalg.norm(sim.sampling_error(), axis=-1)
    z = np.linalg.norm(sim.local_disagreement(), axis=-1)
    np.testing.assert_array_equal(send[:, 1:], err[:, 1:] >= 0.2 * z + 0.03)
    np.testing.assert_array_equal(send[:, 0], err[:, 0] >= 0.03)


def test_dynamic_trigger_is_relative_with_sqrt_sigma_as_theta_grows():
    sc = make_scenario("paper-sim-all", horizon=3.0)
    dyn = metrics.evaluate(sc, parse_policy("dynamic:0.0004,1,1e15,leader=0.02"), episodes=2,
                           seed=0)
    rel = metrics.evaluate(sc, parse_policy("relative:0.02,leader=0.02"), episodes=2, seed=0)
    assert dyn["events_per_agent"] == rel["events_per_agent"]


def test_dynamic_trigger_integrates_eta_and_waits_longer():
    sc, sim = _etc_sim()
    policy = DynamicTrigger(0.01, beta=2.0, theta=5.0)
    policy.reset(sim)
    for _ in range(20):
        before = policy.eta.copy()
        err = np.linalg.norm(sim.sampling_error(), axis=-1)[:, 1:]
        z = np.linalg.norm(sim.local_disagreement(), axis=-1)
        send = policy(sim)
        np.testing.assert_array_equal(send[:, 1:], 5.0 * (err**2 - 0.01 * z**2) >= before)
        e2 = np.where(send[:, 1:], 0.0, err**2)
        want = np.maximum(before + sim.dt * (-2.0 * before + 0.01 * z**2 - e2), 0.0)
        np.testing.assert_allclose(policy.eta, want, rtol=1e-12, atol=1e-15)
        sim.step(send)
    assert policy.eta.max() > 0
    # a fresh episode (step count 0) restarts η, also without reset() (auto-resets)
    sim.reset()
    policy.eta[...] = 1e3
    err = np.linalg.norm(sim.sampling_error(), axis=-1)[:, 1:]
    z = np.linalg.norm(sim.local_disagreement(), axis=-1)
    send = policy(sim)
    e2 = np.where(send[:, 1:], 0.0, err**2)
    np.testing.assert_allclose(policy.eta, np.maximum(sim.dt * (0.01 * z**2 - e2), 0.0),
                               rtol=1e-12, atol=1e-15)
    # the banked slack makes robots wait: fewer events than the static rule it relaxes
    scenario = make_scenario("paper-sim-all", horizon=5.0)
    dyn = metrics.evaluate(scenario, parse_policy("dynamic:0.0001,1,1,leader=0.02"),
                           episodes=2, seed=0)
    rel = metrics.evaluate(scenario, parse_policy("relative:0.01,leader=0.02"), episodes=2,
                           seed=0)
    assert dyn["events_total"] < rel["events_total"]


def test_predictive_runs_on_the_first_order_hold():
    sc = make_scenario("paper-sim-all", horizon=2.0)
    res = metrics.evaluate(sc, parse_policy("predictive:0.02"), episodes=2, seed=0)
    assert res["hold"] == "first_order"
    fo = metrics.evaluate(sc.with_links(hold="first_order"), parse_policy("etc:c0=0.02,c1=0"),
                          episodes=2, seed=0)
    # on that hold, send-on-delta is a constant-threshold trigger on the extrapolation error
    assert res["events_per_agent"] == fo["events_per_agent"]
    zero = metrics.evaluate(sc, parse_policy("etc:c0=0.02,c1=0"), episodes=2, seed=0)
    assert res["events_total"] < zero["events_total"]  # the prediction saves broadcasts
    sim = sc.make_simulator(1, seed=0)
    with pytest.raises(ValueError, match="first-order hold"):
        Predictive(0.02)(sim)


def test_safety_cap_keeps_the_theorem_bound_with_g_equal_to_the_cap():
    from etc_envs.analysis import ExponentialThreshold
    from etc_envs.experiments.metrics import evaluate, rollout, valid_bound_curves

    sc = make_scenario("paper-sim-all", horizon=3.0)
    lazy = parse_policy("random:0.999")   # almost never broadcasts
    capped = evaluate(sc, lazy, episodes=4, seed=3, safety_threshold=0.02)
    assert capped["safety_threshold"] == 0.02 and capped["forced_events"] > 0
    assert capped["safety_bound_violations"] == 0
    assert "safety_bound_violations" not in evaluate(sc, lazy, episodes=2, seed=3)
    # the same check fails without the cap: the bound with g = 0.02 is then no theorem
    sim = sc.make_simulator(num_envs=4, seed=3, twin=True)
    ro = rollout(sim, parse_policy("random:0.999"))
    _, valid = valid_bound_curves(sc, ro, threshold=ExponentialThreshold(0.02, 0.0, 0.0))
    assert (ro.disagreement > valid).sum() > 0


# --------------------------------------------------------------------------- the limit


def test_lookahead_leaves_the_simulator_as_it_found_it():
    sc = make_scenario("paper-sim-partial", horizon=0.5).with_links(loss=0.2, delay=2)
    sims = [sc.make_simulator(num_envs=2, seed=3, twin=True) for _ in range(2)]
    la = parse_policy("lookahead:0.05:etc")
    la.reset(sims[0])
    for _ in range(20):
        send = la(sims[0])                 # rolls out and restores
        a, b = sims[0].step(send), sims[1].step(send)
        np.testing.assert_array_equal(a.comm_error, b.comm_error)
        np.testing.assert_array_equal(sims[0].rng.random(3), sims[1].rng.random(3))
    assert la.rollouts == 20 * (sims[0].n + 2)


def _new_draws(sim, k):
    """Replace the simulator's own future draws (its generators' streams; the episodes'
    seed sequences kept)."""
    from etc_envs.sim.rng import Generators

    keys = sim._gens.keys
    sim._gens = Generators(1000 + k, sim.num_envs)
    sim._gens.keys = keys


def _flip_links(sim, k):
    """Flip the links' present state (good or bad, which no sender sees) on every edge."""
    np.logical_not(sim.links.bad, out=sim.links.bad)


def _decisions(sc, spec, steps, perturb=None, seed=3):
    """The lookahead's send masks on ``steps`` checks of one run; with ``perturb(sim, k)``,
    each decision is also taken on a copy of the simulator that ``perturb`` changed at check
    ``k``, and both are returned."""
    import copy

    sim = sc.with_links(hold="first_order").make_simulator(num_envs=2, seed=seed, twin=True)
    la = parse_policy(spec)
    la.reset(sim)
    own, other = [], []
    for k in range(steps):
        if perturb:
            twin_sim, twin_la = copy.deepcopy(sim), copy.deepcopy(la)
            perturb(twin_sim, k)
            other.append(twin_la(twin_sim))
        send = la(sim)
        own.append(send)
        sim.step(send)
    return np.array(own), np.array(other)


def test_causal_limit_is_the_clairvoyant_one_without_randomness():
    # paper-sim-all draws nothing after its reset: every sampled future is the episode's own
    sc = make_scenario("paper-sim-all", horizon=0.4)
    clair, _ = _decisions(sc, "lookahead:0.05,price=1e-4:predictive:0.003", 30)
    causal, _ = _decisions(sc, "lookahead:0.05,price=1e-4,futures=2:predictive:0.003", 30)
    assert clair.sum() > 0
    np.testing.assert_array_equal(clair, causal)


@pytest.mark.parametrize("name", ["noisy-team", "bursty-team"])
def test_causal_limit_never_sees_the_episodes_own_future(name):
    # noisy-team's Wiener disturbances, bursty-team's link chains and losses: a decision of
    # the causal limit is the same whatever the episode's next draws are; the clairvoyant
    # limit's is not (it foresees them)
    sc = make_scenario(name, horizon=0.3)
    spec = "lookahead:0.05,price=1e-4{}:predictive:0.003"
    own, other = _decisions(sc, spec.format(",futures=2"), 16, perturb=_new_draws)
    np.testing.assert_array_equal(own, other)
    own, other = _decisions(sc, spec.format(""), 16, perturb=_new_draws)
    assert (own != other).any()


def test_the_acks_limit_never_sees_the_links_present_state():
    # links=acks: the rollouts start from the senders' belief, so the links' true present
    # state cannot change a decision; the causal limit on the true state does see it
    sc = make_scenario("bursty-team", horizon=0.3)
    spec = "lookahead:0.05,price=1e-4,futures=2{}:resend:0.002,8,share=0.8"
    own, other = _decisions(sc, spec.format(",links=acks"), 16, perturb=_flip_links)
    assert own.sum() > 0
    np.testing.assert_array_equal(own, other)
    own, other = _decisions(sc, spec.format(""), 16, perturb=_flip_links)
    assert (own != other).any()


def test_the_acks_limit_knows_an_edge_exactly_after_a_broadcast_on_it():
    # bursty-team loses nothing on a good edge and everything on a bad one: right after a
    # broadcast, its acknowledgements tell each edge's state exactly, and the limit's belief
    # is that state; on the other edges it lies strictly between 0 and 1 once they drift
    sc = make_scenario("bursty-team", horizon=0.4).with_links(hold="first_order")
    sim = sc.make_simulator(num_envs=2, seed=5, twin=True)
    la = parse_policy("lookahead:0.02,price=1e-4,futures=1,links=acks:predictive:0.002")
    la.reset(sim)
    exact = drifting = 0
    for _ in range(60):
        sim.step(la(sim))
        la._update_belief(sim)           # what the next check starts from
        sent = sim.links.outgoing(sim.sent_last_step)
        np.testing.assert_array_equal(la._belief[sent], sim.links.bad[sent])
        exact += sent.sum()
        rest = sim.links.edges[None] & ~sent
        drifting += ((la._belief[rest] > 0) & (la._belief[rest] < 1)).sum()
    assert exact > 0 and drifting > 0


@pytest.mark.parametrize(("scenario", "match"), [
    ("noisy-team", "needs bursty links"),
    ("bursty-team:capacity", "binding shared channel"),
])
def test_the_acks_limit_refuses_links_it_does_not_model(scenario, match):
    name, _, option = scenario.partition(":")
    sc = make_scenario(name, horizon=0.2)
    if option:
        sc = sc.with_links(capacity=2)
    with pytest.raises(ValueError, match=match):
        metrics.evaluate(sc, parse_policy("lookahead:0.05,futures=1,links=acks:etc"),
                         episodes=1)


def test_sampled_futures_are_fresh_repeatable_and_per_episode():
    from etc_envs.sim.rng import episode_seeds

    sc = make_scenario("noisy-team", horizon=0.3)
    seeds = episode_seeds(7, 3)
    sim = sc.make_simulator(num_envs=3, seed=seeds, twin=True)
    snap = sim.snapshot()
    draws = {}
    for k in (None, 0, 0, 1):
        sim.restore(snap)
        if k is not None:
            sim.sample_future(k)
        draws.setdefault(k, []).append(sim.disturbance_rng.standard_normal((3, 4)))
    assert np.array_equal(draws[0][0], draws[0][1])          # the same future twice
    assert not np.allclose(draws[0][0], draws[None][0])      # never the episode's own
    assert not np.allclose(draws[0][0], draws[1][0])         # futures differ
    # episode e's future does not depend on the batch it runs in
    alone = sc.make_simulator(num_envs=1, seed=seeds[1:2], twin=True)
    alone.sample_future(0)
    assert np.array_equal(alone.disturbance_rng.standard_normal((1, 4)), draws[0][0][1:2])


def test_lookahead_trades_broadcasts_against_error_by_its_price():
    sc = make_scenario("paper-sim-all", horizon=1.0)
    base = metrics.evaluate(sc, parse_policy("predictive:0.005"), episodes=2, seed=0)
    free = metrics.evaluate(sc, parse_policy("lookahead:0.05,price=0:predictive:0.005"),
                            episodes=2, seed=0)
    dear = metrics.evaluate(sc, parse_policy("lookahead:0.05,price=10:predictive:0.005"),
                            episodes=2, seed=0)
    # free broadcasts: it sends wherever that lowers the error; dear ones: it saves what it
    # can (the base still owes its broadcasts after the window: the terminal cost)
    assert free["events_per_agent_per_s"] > base["events_per_agent_per_s"]
    assert free["comm_error"] < base["comm_error"]
    assert dear["events_per_agent_per_s"] < 0.75 * base["events_per_agent_per_s"]
    assert dear["comm_error"] > base["comm_error"]
    with pytest.raises(ValueError, match="twin"):
        parse_policy("lookahead:0.05:etc")(sc.make_simulator(num_envs=1, seed=0))


@pytest.mark.parametrize("variant", ["plain", "loss", "position_noise", "random_delay",
                                     "randomize_loss", "randomize_weights", "bursty"])
def test_random_after_reset_says_whether_an_episode_draws(variant):
    # the limit report runs the causal limit only where this is True (elsewhere it is the
    # clairvoyant one, by the test above): every registered scenario, with each source
    from etc_envs.scenarios import SCENARIO_NAMES

    for name in SCENARIO_NAMES:
        sc = make_scenario(name, horizon=0.05)
        sc = {"plain": sc, "loss": sc.with_links(loss=0.2),
              "position_noise": sc.with_params(position_noise=0.01),
              "random_delay": sc.with_links(delay=2, delay_mode="random"),
              "randomize_loss": sc.with_params(randomize={"loss": (0.0, 0.2)}),
              "randomize_weights": sc.with_params(randomize={"weights": (0.5, 2.0)}),
              "bursty": sc.with_links(burst_enter=0.1, burst_exit=0.2),
              }[variant]
        sim = sc.make_simulator(num_envs=2, seed=1)
        states = (sim.rng.bit_generator.state, sim.disturbance_rng.bit_generator.state)
        for _ in range(sim.num_steps):
            sim.step(np.ones((2, sim.n + 1), dtype=bool))
        drew = states != (sim.rng.bit_generator.state, sim.disturbance_rng.bit_generator.state)
        assert drew == sc.params.random_after_reset, (name, variant)


def test_lookahead_refuses_an_h_beyond_the_episode_and_an_hour_of_rollouts():
    from etc_envs.baselines.lookahead import MAX_ROLLOUT_STEPS

    for base in ("etc", None, 3):
        with pytest.raises(TypeError, match="base must be a trigger policy"):
            Lookahead(0.1, base)

    sc = make_scenario("paper-sim-all", horizon=0.2)
    for spec in ("lookahead:1e9:etc", "lookahead:5:etc", "lookahead:0.25:etc"):
        with pytest.raises(ValueError, match="longer than the episode"):
            metrics.evaluate(sc, parse_policy(spec), episodes=1)
    la = parse_policy("lookahead:0.1,futures=3:etc")
    sim = sc.make_simulator(num_envs=1, seed=0, twin=True)
    assert la.cost(sim) == (10 + 2) * 20 * 3 * 40   # (n+2)·H/dt·K per step, 40 steps
    long = make_scenario("paper-sim-all", horizon=3000.0)
    need = parse_policy("lookahead:0.1:etc").cost(long.make_simulator(num_envs=1, seed=0))
    assert need > MAX_ROLLOUT_STEPS
    with pytest.raises(ValueError, match=re.escape(f"would simulate {need:.3g} steps")):
        metrics.evaluate(long, parse_policy("lookahead:0.1:etc"), episodes=1)

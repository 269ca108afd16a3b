"""Tests for the trigger policies in baselines/ and their SPEC strings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines import (
    Always,
    PaperETC,
    Periodic,
    RandomSkip,
    RelativeThreshold,
    parse_policy,
)
from etc_envs import metrics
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

"""The opt-in ``filtered`` family: predictive send-on-delta on a low-pass filtered position."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys

import numpy as np
import pytest
from paths import ROOT

from etc_envs.baselines.spec import parse_policy
from etc_envs.baselines.triggers import FilteredPredictive, Predictive, stack_policies
from etc_envs.experiments import metrics
from etc_envs.experiments.tuning import (
    ENGINEERED_FAMILIES,
    FAMILIES,
    TUNED_FAMILIES,
    family_grid,
    family_space,
)
from etc_envs.scenarios import make_scenario
from etc_envs.sim.references import Line

NOISE = 0.001


def _noisy(horizon: float = 1.0):
    """``paper-sim-all`` with position noise, on the first-order hold the rule needs."""
    return (make_scenario("paper-sim-all", horizon=horizon)
            .with_params(position_noise=NOISE).with_links(hold="first_order"))


def _still_reference(num_envs: int) -> Line:
    return Line(start=(0.0, 0.0), direction=(0.0, 0.0))


def _noise_only(horizon: float = 2.0):
    """A team at rest on a leader at rest: whatever fires, fires on sensing noise."""
    sc = dataclasses.replace(make_scenario("paper-sim-all", horizon=horizon),
                             reference_factory=_still_reference)
    return sc.with_params(position_noise=NOISE, init_spread=0.0).with_links(hold="first_order")


def _masks(sc, policy, *, envs: int = 3, seed: int = 7, steps: int | None = None):
    """Every step's send mask of ``policy`` on a fresh simulator, ``(steps, B, n+1)``."""
    sim = sc.make_simulator(num_envs=envs, seed=seed)
    policy.reset(sim)
    out = []
    for _ in range(sim.num_steps if steps is None else steps):
        send = np.array(policy(sim), dtype=bool)
        out.append(send)
        sim.step(send)
    return np.array(out)


# ------------------------------------------------------------------ spec grammar
@pytest.mark.parametrize("spec", [
    "filtered:0.01,0.05", "filtered:0.002,0.0", "filtered:0.01,0.05,hyst=0.25",
    "filtered:0.01,0.05,leader=0.003", "filtered:0.01,0.05,hyst=0.5,leader=0.003",
])
def test_spec_round_trips(spec):
    policy = parse_policy(spec)
    assert isinstance(policy, FilteredPredictive)
    again = parse_policy(policy.spec)
    assert again.spec == policy.spec
    assert (again.delta, again.tau, again.hyst, again.leader) == (
        policy.delta, policy.tau, policy.hyst, policy.leader)
    assert policy.hold == "first_order"


def test_spec_keywords_in_either_order():
    a = parse_policy("filtered:0.01,0.05,leader=0.002,hyst=0.3")
    b = parse_policy("filtered:0.01,0.05,hyst=0.3,leader=0.002")
    assert a.spec == b.spec == "filtered:0.01,0.05,hyst=0.3,leader=0.002"
    assert parse_policy("filtered:0.01,0.05,hyst=0").spec == "filtered:0.01,0.05"


@pytest.mark.parametrize("spec, words", [
    ("filtered", "takes 2 parameters"),
    ("filtered:", "takes 2 parameters"),
    ("filtered:0.01", "takes 2 parameters"),
    ("filtered:0.01,0.05,0.2", "takes 2 parameters"),
    ("filtered:0.01,hyst=0.2,0.05", "takes 2 parameters"),
    ("filtered:0.01,,hyst=0.2", "takes 2 parameters"),
    ("filtered:0.01,0.05,foo=1", "bad filtered parameter 'foo'"),
    ("filtered:0.01,0.05,hyst=0.1,hyst=0.2", "given twice"),
    ("filtered:x,0.05", "delta must be a number"),
    ("filtered:0.01,inf", "tau must be finite"),
    ("filtered:0,0.05", "delta must be a positive number"),
    ("filtered:0.01,-0.1", "tau must be a non-negative"),
    ("filtered:0.01,0.05,hyst=1", "hysteresis must lie in [0, 1)"),
    ("filtered:0.01,0.05,hyst=-0.1", "hysteresis must lie in [0, 1)"),
    ("filtered:0.01,0.05,leader=0", "leader threshold must be a positive"),
])
def test_bad_specs_raise_one_line_value_errors(spec, words):
    with pytest.raises(ValueError) as info:
        parse_policy(spec)
    message = str(info.value)
    assert words in message and "\n" not in message


def test_needs_the_first_order_hold():
    sim = make_scenario("paper-sim-all", horizon=0.1).make_simulator(num_envs=1, seed=0)
    with pytest.raises(ValueError, match="first-order hold"):
        parse_policy("filtered:0.01,0.05")(sim)


# ------------------------------------------------------------------ limits of the rule
@pytest.mark.parametrize("tau", [0.0, 0.005])
@pytest.mark.parametrize("leader", [None, 0.0005])
def test_no_filter_and_no_hysteresis_is_predictive_bit_for_bit(tau, leader):
    """τ ≤ dt (a = x̃ exactly) and H = 0: predictive's masks, step for step, with noise."""
    sc = _noisy()
    assert sc.dt == 0.005
    delta = 0.002   # small against the noise: both fire often and on noise
    want = _masks(sc, Predictive(delta, leader=leader))
    got = _masks(sc, FilteredPredictive(delta, tau, 0.0, leader=leader))
    assert want.any() and not want.all()
    np.testing.assert_array_equal(got, want)


def test_no_filter_is_predictive_through_evaluate_and_stacking():
    sc = _noisy(horizon=1.0)
    specs = ["filtered:0.002,0.0", "filtered:0.004,0.005,leader=0.001"]
    same = ["predictive:0.002", "predictive:0.004,leader=0.001"]
    got = metrics.evaluate_many(sc, [parse_policy(s) for s in specs], episodes=3, seed=4)
    want = metrics.evaluate_many(sc, [parse_policy(s) for s in same], episodes=3, seed=4)
    for g, w in zip(got, want, strict=True):
        for key in ("events_per_agent_per_s", "comm_error", "mean_disagreement"):
            np.testing.assert_array_equal(g[key], w[key], err_msg=key)


def test_filtering_reduces_events_on_noise_at_equal_delta():
    sc = _noise_only()
    delta = 0.002   # ~1.4σ: the noise of the sent sample and of one measurement cross it
    raw = metrics.evaluate(sc, parse_policy(f"predictive:{delta}"), episodes=4, seed=3)
    rates = [raw["events_per_agent_per_s"]]
    for tau in (0.01, 0.08):
        res = metrics.evaluate(sc, parse_policy(f"filtered:{delta},{tau}"), episodes=4, seed=3)
        rates.append(res["events_per_agent_per_s"])
    assert rates[0] > 5.0                  # the plain rule fires on noise
    assert rates[1] < 0.5 * rates[0]       # the filter halves it, at least
    assert rates[2] < rates[1]             # and a longer time constant more


def test_hysteresis_reduces_events_on_noise_at_equal_delta():
    sc = _noise_only()
    delta = 0.0015   # below the noise of one sample: the plain rule chatters
    rates = [metrics.evaluate(sc, parse_policy(f"filtered:{delta},0,hyst={h}"), episodes=4,
                              seed=3)["events_per_agent_per_s"] for h in (0.0, 0.25, 0.5)]
    assert rates[0] > rates[1] > rates[2]


def test_hysteresis_band_bounds_the_filtered_error():
    """A follower never holds at ε ≥ Δ(1+H), and is re-armed only by ε ≤ Δ(1−H)."""
    sc = _noisy(horizon=0.5)
    delta, hyst = 0.002, 0.5
    policy = FilteredPredictive(delta, 0.02, hyst)
    sim = sc.make_simulator(num_envs=2, seed=1)
    policy.reset(sim)
    held_high = 0
    for _ in range(sim.num_steps):
        send = policy(sim)
        eps = policy.filtered_error_norm(sim)      # asked again at this step: the same
        assert not np.any(~send[:, 1:] & (eps >= delta * (1 + hyst)))
        assert not np.any(send[:, 1:] & (eps < delta))
        held_high += int(np.sum(~send[:, 1:] & (eps >= delta)))
        sim.step(send)
    assert held_high > 0   # the band did hold some followers between Δ and Δ(1+H)


# ------------------------------------------------------------------ what the filter reads
def test_filter_reads_the_measurement_and_the_robots_own_control():
    """a follows x̃ and u (the robot's own), not the true x: checked by hand every step."""
    sc = _noisy(horizon=0.3)
    tau = 0.02
    policy = FilteredPredictive(0.002, tau)
    sim = sc.make_simulator(num_envs=2, seed=5)
    policy.reset(sim)
    keep = 1.0 - sim.dt / tau
    by_hand = by_truth = None
    for k in range(sim.num_steps):
        if k == 0:
            by_hand, by_truth = sim.x_measured.copy(), sim.x.copy()
        else:
            by_hand = sim.x_measured + keep * (by_hand + sim.u * sim.dt - sim.x_measured)
            by_truth = sim.x + keep * (by_truth + sim.u * sim.dt - sim.x)
        send = policy(sim)
        a = policy.filtered_position(sim)
        np.testing.assert_allclose(a, by_hand, rtol=0, atol=1e-15)
        if k > 0:   # the true state differs from the measurement by the noise
            assert np.max(np.abs(a - by_truth)) > 1e-5
        eps = np.linalg.norm(sim.sampling_error()[:, 1:] + sim.x_measured - by_hand, axis=-1)
        np.testing.assert_array_equal(send[:, 1:], eps >= 0.002)
        sim.step(send)


def test_filter_restarts_with_every_episode():
    sc = _noisy(horizon=0.2)
    policy = FilteredPredictive(0.002, 0.05)
    sim = sc.make_simulator(num_envs=3, seed=2)
    policy.reset(sim)
    for _ in range(10):
        sim.step(policy(sim))
    sim.reset(np.array([1]))
    policy(sim)
    a = policy.filtered_position(sim)
    np.testing.assert_array_equal(a[1], sim.x_measured[1])
    assert not np.array_equal(a[0], sim.x_measured[0])


# ------------------------------------------------------------------ batching
def test_stacked_evaluation_equals_separate_runs():
    sc = _noisy(horizon=1.0)
    specs = ["filtered:0.003,0.02", "filtered:0.002,0.05,hyst=0.3,leader=0.001",
             "filtered:0.004,0,hyst=0.1"]
    stacked = metrics.evaluate_many(sc, [parse_policy(s) for s in specs], episodes=3, seed=9,
                                    max_batch=6)   # chunks of two policies, then one
    rates = []
    for spec, got in zip(specs, stacked, strict=True):
        alone = metrics.evaluate(sc, parse_policy(spec), episodes=3, seed=9)["per_episode"]
        for key in ("events_per_agent_per_s", "comm_error", "mean_disagreement"):
            np.testing.assert_allclose(got[key], alone[key], rtol=1e-12, atol=1e-15,
                                       err_msg=f"{key} of {spec}")
        rates.append(float(np.mean(got["events_per_agent_per_s"])))
    assert len(set(rates)) == len(rates)
    one = stack_policies([parse_policy(s) for s in specs], 2)
    assert one.spec.startswith("stack[filtered:") and one.tau.shape == (6,)


def test_a_lookahead_runs_over_a_filtered_base():
    sc = _noisy(horizon=0.1)
    res = metrics.evaluate(sc, parse_policy("lookahead:0.02,futures=1:filtered:0.002,0.02"),
                           episodes=1, seed=0)
    assert np.isfinite(res["comm_error"]) and res["events_per_agent_per_s"] > 0


# ------------------------------------------------------------------ the tuner and the script
def test_family_is_opt_in_and_has_a_search_space():
    assert "filtered" in ENGINEERED_FAMILIES
    assert "filtered" not in FAMILIES and "filtered" not in TUNED_FAMILIES
    sc = make_scenario("paper-sim-all").with_params(position_noise=NOISE)
    space = family_space(sc, "filtered")
    assert [p.name for p in space.params] == ["level", "tau", "hyst", "leader"]
    grid = family_grid(sc, "filtered")
    policies = [parse_policy(s) for s in grid]
    assert all(isinstance(p, FilteredPredictive) for p in policies)
    # τ = dt is in the grid: the family holds predictive's own grid, up to a tiny H
    assert any(p.tau == sc.dt for p in policies)
    assert len(family_grid(sc, "filtered", quick=True)) < len(grid)
    with pytest.raises(ValueError, match="filtered"):
        family_space(sc, "no-such-family")


def _causal_room():
    path = ROOT / "studies" / "causal_room.py"
    spec = importlib.util.spec_from_file_location("causal_room_under_test", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_causal_room_families_option():
    room = _causal_room()
    assert room.parse_families("tuned") == TUNED_FAMILIES
    assert room.parse_families("tuned,filtered") == (*TUNED_FAMILIES, "filtered")
    with pytest.raises(ValueError, match="unknown family"):
        room.parse_families("tuned,nope")
    # the best front counts the opt-in families a run tuned without any patching
    # (tuning.BEST_FAMILIES; tests/experiments/test_pareto.py)

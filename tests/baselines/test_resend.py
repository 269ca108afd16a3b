"""Tests for the repeat-request rule (etc_envs.baselines.channel_rules.PredictiveResend)."""

from __future__ import annotations

import numpy as np
import pytest

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines import Predictive, parse_policy
from etc_envs.baselines.channel_rules import PredictiveResend
from etc_envs.baselines.triggers import stack_policies
from etc_envs.checks import UsageError
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle
from etc_envs.topology import random_digraph


def small_sim(num_envs: int = 3, seed: int = 0, **links) -> Simulator:
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    params = SimParams(dt=0.01, horizon=2.0, links=LinkConfig(hold="first_order", **links))
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr, params,
                     num_envs=num_envs, seed=seed)


@pytest.mark.parametrize("links", [{}, {"delay": 2}])
def test_on_links_that_lose_nothing_it_is_predictive_bit_for_bit(links):
    a, b = small_sim(**links), small_sim(**links)
    base, rule = Predictive(0.01, leader=0.004), PredictiveResend(0.01, 1, leader=0.004)
    for _ in range(a.num_steps):
        sa, sb = base(a), rule(b)
        np.testing.assert_array_equal(sa, sb)
        a.step(sa)
        b.step(sb)
    np.testing.assert_array_equal(a.x, b.x)


@pytest.mark.parametrize("wait,share", [(1, 1.0), (3, 1.0), (5, 0.5)])
def test_it_retries_r_checks_after_a_broadcast_too_few_listeners_got(wait, share):
    sim = small_sim(num_envs=4, seed=2, loss=0.4, burst_enter=0.2, burst_exit=0.2)
    rule, base = PredictiveResend(0.01, wait, share=share), Predictive(0.01)
    retries = 0
    for _ in range(sim.num_steps):
        send, plain = rule(sim), base(sim)
        since = np.rint((sim.t[:, None] - sim.last_event) / sim.dt)
        due = (sim.delivery < share) & (since >= wait)
        np.testing.assert_array_equal(send, plain | due)
        retries += int((send & ~plain).sum())
        sim.step(send)
    assert retries > 20


def test_a_retry_sent_at_once_meets_the_same_bad_spell():
    # on long bad spells, retrying at the next check is lost again far more often than a
    # retry that waits: what makes waiting a parameter worth tuning
    sc = make_scenario("paper-sim-all").with_links(burst_enter=0.01, burst_exit=0.02)
    at_once = metrics.evaluate(sc.with_horizon(5.0), parse_policy("resend:0.005,1"),
                               episodes=2, seed=3)
    later = metrics.evaluate(sc.with_horizon(5.0), parse_policy("resend:0.005,50"),
                             episodes=2, seed=3)
    assert at_once["events_per_agent_per_s"] > 2 * later["events_per_agent_per_s"]


def test_the_spec_round_trips_and_bad_ones_are_one_line():
    rule = parse_policy("resend:0.003,8,share=0.5,leader=0.001")
    assert isinstance(rule, PredictiveResend)
    assert (rule.delta, rule.wait, rule.share, rule.leader) == (0.003, 8, 0.5, 0.001)
    assert parse_policy(rule.spec).spec == rule.spec == "resend:0.003,8,share=0.5,leader=0.001"
    assert parse_policy("resend:0.003,8").spec == "resend:0.003,8"
    for bad in ("resend:0.003,0", "resend:0.003,1.5", "resend:0.003,2,share=0",
                "resend:0.003,2,share=1.5", "resend:-1,2", "resend:0.003"):
        with pytest.raises(UsageError) as err:
            parse_policy(bad)
        assert "\n" not in str(err.value)


def test_stacked_rows_decide_as_each_rule_alone():
    specs = ["resend:0.01,1", "resend:0.02,4,share=0.5", "resend:0.005,2,leader=0.001"]
    rules = [parse_policy(s) for s in specs]
    stacked = stack_policies(rules, 1)
    sim = small_sim(num_envs=3, seed=1, loss=0.3)
    for _ in range(60):
        send = stacked(sim)
        for row, rule in enumerate(rules):
            np.testing.assert_array_equal(send[row], rule(sim)[row])
        sim.step(send)


def test_as_a_threshold_actions_base_action_0_is_the_rule_and_retries_stay():
    from etc_envs.actions import Action, retries_due

    rule = PredictiveResend(0.01, 3, share=0.8, leader=0.004)
    action = Action(kind="threshold", base=rule.rule(), range=4.0)
    sim = small_sim(num_envs=3, seed=4, loss=0.2, burst_enter=0.2, burst_exit=0.3)
    high = np.ones((3, sim.n + 1))            # the largest threshold: 4× the rule's
    retried = 0
    for _ in range(sim.num_steps):
        send = rule(sim)
        np.testing.assert_array_equal(action.send_mask(sim, np.zeros((3, sim.n + 1))), send)
        due = retries_due(sim, 3, 0.8)
        assert (action.send_mask(sim, high)[due]).all()   # the action scales the threshold only
        retried += int(due.sum())
        sim.step(send)
    assert retried > 10

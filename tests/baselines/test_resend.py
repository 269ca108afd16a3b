"""Tests for the repeat-request rules (etc_envs.baselines.channel_rules: PredictiveResend,
HeardPredictive) and the listener error the second reads (Simulator.listener_error)."""

from __future__ import annotations

import numpy as np
import pytest

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines import Predictive, parse_policy
from etc_envs.baselines.channel_rules import HeardPredictive, PredictiveResend
from etc_envs.baselines.triggers import stack_policies
from etc_envs.checks import UsageError
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle
from etc_envs.topology import random_digraph


def small_sim(num_envs: int = 3, seed: int = 0, matrix: str = "auto", noise: float = 0.0,
              **links) -> Simulator:
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    params = SimParams(dt=0.01, horizon=2.0, links=LinkConfig(hold="first_order", **links),
                       matrix=matrix, position_noise=noise)
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr, params,
                     num_envs=num_envs, seed=seed)


BURSTY = {"burst_enter": 0.2, "burst_exit": 0.2, "loss": 0.1}
RULES = {"resend": lambda: PredictiveResend(0.01, 1, leader=0.004),
         "heard": lambda: HeardPredictive(0.01, 1, 0.5, leader=0.004)}


@pytest.mark.parametrize("name", RULES)
@pytest.mark.parametrize("links", [{}, {"delay": 2}])
def test_on_links_that_lose_nothing_it_is_predictive_bit_for_bit(links, name):
    a, b = small_sim(**links), small_sim(**links)
    base, rule = Predictive(0.01, leader=0.004), RULES[name]()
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


SPECS = {
    "resend": ("resend:0.003,8,share=0.5,leader=0.001", PredictiveResend,
               {"wait": 8, "share": 0.5}, "resend:0.003,8,share=0.5,leader=0.001",
               ("resend:0.003,2,share=0", "resend:0.003,2,share=1.5")),
    "heard": ("heard:0.003,8,retry=2,leader=0.001", HeardPredictive,
              {"wait": 8, "retry": 2.0}, "heard:0.003,8,retry=2.0,leader=0.001",
              ("heard:0.003,2,retry=0", "heard:0.003,2,retry=-1")),
}


@pytest.mark.parametrize("name", SPECS)
def test_the_spec_round_trips_and_bad_ones_are_one_line(name):
    spec, cls, values, written, bad_options = SPECS[name]
    rule = parse_policy(spec)
    assert isinstance(rule, cls)
    assert (rule.delta, rule.leader) == (0.003, 0.001)
    assert {k: getattr(rule, k) for k in values} == values
    assert parse_policy(rule.spec).spec == rule.spec == written
    assert parse_policy(f"{name}:0.003,8").spec == f"{name}:0.003,8"
    for bad in (f"{name}:0.003,0", f"{name}:0.003,1.5", f"{name}:-1,2", f"{name}:0.003",
                *bad_options):
        with pytest.raises(UsageError) as err:
            parse_policy(bad)
        assert "\n" not in str(err.value)


@pytest.mark.parametrize(("specs", "links"), [
    (["resend:0.01,1", "resend:0.02,4,share=0.5", "resend:0.005,2,leader=0.001"],
     {"loss": 0.3}),
    (["heard:0.01,1", "heard:0.02,4,retry=2", "heard:0.005,2,retry=0.5,leader=0.001"], BURSTY),
])
def test_stacked_rows_decide_as_each_rule_alone(specs, links):
    rules = [parse_policy(s) for s in specs]
    stacked = stack_policies(rules, 1)
    sim = small_sim(num_envs=3, seed=1, **links)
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


# ----------------------------------------------- heard: the retry gated on the stale copy

def _listener_error_by_hand(sim: Simulator) -> np.ndarray:
    """Per sender, the worst listener's ‖copy − measured‖, edge by edge from the links' state."""
    measured = np.concatenate([sim.leader_position()[:, None], sim.x_measured], axis=1)
    out = np.linalg.norm(sim.sampling_error(), axis=-1)
    links = sim.links
    edges = ([(j, i) for j in range(sim.n) for i in range(sim.n + 1) if links.edges[j, i]]
             if not sim.sparse else None)
    for b in range(sim.num_envs):
        if edges is not None:
            pairs = [((b, j, i), i) for j, i in edges]
        else:
            pairs = [((e, b), int(i)) for e, i in enumerate(links.graph.senders)]
        for where, i in pairs:
            copy = links.value[where] + links.velocity[where] * (sim.t[b] - links.sent_time[where])
            out[b, i] = max(out[b, i], float(np.linalg.norm(copy - measured[b, i])))
    return out


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
@pytest.mark.parametrize("noise", [0.0, 0.003])
def test_listener_error_is_the_worst_listeners_copy_against_the_measurement(matrix, noise):
    sim = small_sim(num_envs=2, seed=5, matrix=matrix, noise=noise, **BURSTY)
    rng = np.random.default_rng(0)
    stale = 0
    for _ in range(80):
        sim.step(rng.random((sim.num_envs, sim.n + 1)) < 0.3)
        heard, own = sim.listener_error(), np.linalg.norm(sim.sampling_error(), axis=-1)
        np.testing.assert_allclose(heard, _listener_error_by_hand(sim), rtol=0, atol=1e-12)
        # where every listener holds the last broadcast, it is the agent's own error
        everyone = sim.delivery == 1.0
        np.testing.assert_allclose(heard[everyone], own[everyone], rtol=0, atol=1e-12)
        stale += int((heard > own + 1e-9).sum())
    assert stale > 50


def test_listener_error_is_the_own_error_on_links_that_keep_no_copies():
    sim = small_sim(num_envs=2, seed=1)
    for _ in range(30):
        sim.step(Predictive(0.01)(sim))
        np.testing.assert_array_equal(sim.listener_error(), sim.sampling_error_norm())


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_heard_with_a_vanishing_retry_level_is_resend_with_share_1(matrix):
    a, b = small_sim(seed=3, matrix=matrix, **BURSTY), small_sim(seed=3, matrix=matrix, **BURSTY)
    resend, heard = PredictiveResend(0.01, 3), HeardPredictive(0.01, 3, retry=1e-9)
    retries = 0
    for _ in range(a.num_steps):
        sa, sb = resend(a), heard(b)
        np.testing.assert_array_equal(sa, sb)
        retries += int((sa & ~Predictive(0.01)(a)).sum())
        a.step(sa)
        b.step(sb)
    assert retries > 20


@pytest.mark.parametrize(("wait", "retry"), [(1, 1.0), (3, 2.0), (2, 0.5)])
def test_heard_retries_after_r_checks_when_the_worst_listener_is_off_by_rho_delta(wait, retry):
    # and it is not a threshold action's base rule: the action's threshold would drop the gate
    assert HeardPredictive(0.01, wait, retry).rule is None
    sim = small_sim(num_envs=4, seed=2, **BURSTY)
    rule, base = HeardPredictive(0.01, wait, retry, leader=0.004), Predictive(0.01, leader=0.004)
    level = np.full((sim.num_envs, sim.n + 1), 0.01)
    level[:, 0] = 0.004
    retries = skipped = 0
    for _ in range(sim.num_steps):
        send, plain = rule(sim), base(sim)
        since = np.rint((sim.t[:, None] - sim.last_event) / sim.dt)
        due = (sim.delivery < 1.0) & (since >= wait)
        worth = sim.listener_error() >= retry * level
        np.testing.assert_array_equal(send, plain | (due & worth))
        retries += int((send & ~plain).sum())
        skipped += int((due & ~worth & ~plain).sum())
        sim.step(send)
    assert retries > 20
    if retry > 1:
        assert skipped > 0    # a stale copy not yet off by rho*delta waits

"""Tests for the shared channel (etc_envs.sim.channel): LinkConfig.capacity and contention."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from paths import ROOT

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines import PaperETC, Predictive
from etc_envs.baselines.channel_rules import PredictiveBackoff, SlottedPredictive
from etc_envs.baselines.triggers import stack_policies
from etc_envs.checks import UsageError
from etc_envs.experiments import metrics
from etc_envs.scenarios import make_scenario
from etc_envs.sim.channel import Channel, Contention
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle
from etc_envs.topology import random_digraph

STATE_KEYS = ("t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "events",
              "min_inter_event", "disagreement_integral", "max_follower_speed",
              "messages_sent", "messages_dropped", "messages_delivered")


def small_sim(num_envs: int = 2, seed: int = 0, matrix: str = "auto", **links) -> Simulator:
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    params = SimParams(dt=0.01, horizon=1.0, links=LinkConfig(**links), matrix=matrix)
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr, params,
                     num_envs=num_envs, seed=seed)


def run(sim: Simulator, policy, steps: int | None = None) -> list:
    return [sim.step(policy(sim)) for _ in range(sim.num_steps if steps is None else steps)]


def mask(sim: Simulator, *agents: int) -> np.ndarray:
    send = np.zeros((sim.num_envs, sim.n + 1), dtype=bool)
    send[:, list(agents)] = True
    return send


def copies_of(sim: Simulator, sender: int) -> np.ndarray:
    """Every receiver's copy of ``sender``'s state on its listening edges, ``(B, k, 2)``."""
    rows = np.flatnonzero(sim.links.edges[:, sender])
    assert rows.size, "the sender needs a listener"
    return sim.links.value[:, rows, sender].copy()


# ------------------------------------------------------------------ the neutral value


@pytest.mark.parametrize("extra", [{}, {"loss": 0.2}, {"delay": 2, "delay_mode": "random"},
                                   {"hold": "first_order"}])
@pytest.mark.parametrize("capacity", [None, 6, 7, 100])
def test_a_capacity_that_cannot_bind_gives_todays_results_bit_for_bit(extra, capacity):
    # 6 agents (5 followers and the leader): a capacity of 6 or more never binds
    a = small_sim(seed=3, **extra)
    b = small_sim(seed=3, capacity=capacity, **extra)
    assert not b.links.channel.binds
    assert b.links.copies == a.links.copies and b.fast == a.fast
    policy = PaperETC()
    for ra, rb in zip(run(a, policy), run(b, policy), strict=True):
        np.testing.assert_array_equal(ra.sent, rb.sent)
        np.testing.assert_array_equal(ra.disagreement, rb.disagreement)
        np.testing.assert_array_equal(ra.messages_dropped, rb.messages_dropped)
    for key in STATE_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert not b.collided.any()


def test_the_option_at_its_default_keeps_the_repr_fingerprint_and_snapshot_identity():
    assert repr(LinkConfig()) == ("LinkConfig(loss=0.0, delay=0, delay_mode='fixed', "
                                  "hold='zero')")
    sc = make_scenario("paper-sim-all")
    # the shipped tuned table of paper-sim-all is keyed by this fingerprint
    assert sc.fingerprint == "4e670cb75e6c69a1f240b2eb243b0c4891774f4fe1a4dbad7b26a61f35f6b2ad"
    assert sc.with_links(loss=0.0).fingerprint == sc.fingerprint
    capped = sc.with_links(capacity=2)
    assert capped.fingerprint != sc.fingerprint
    assert capped.with_links(contention="queue").fingerprint != capped.fingerprint
    assert "capacity=2, contention='collide'" in repr(capped.params.links)
    assert not capped.params.links.ideal and sc.params.links.ideal


def test_with_links_keeps_the_channel_through_other_changes():
    sc = make_scenario("paper-sim-all").with_links(capacity=3, contention="queue")
    foh = sc.with_links(hold="first_order", loss=0.1)
    assert (foh.params.links.capacity, foh.params.links.contention) == (3, "queue")
    assert foh.params.links.hold == "first_order" and foh.params.links.loss == 0.1


# ---------------------------------------------------------------- collide semantics


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_collide_three_senders_over_capacity_two_reach_nobody(matrix):
    sim = small_sim(capacity=2, matrix=matrix)
    assert sim.links.copies and not sim.fast and sim.sparse == (matrix == "sparse")
    before = sim.links.value.copy()
    res = sim.step(mask(sim, 1, 2, 3))
    # nobody's message arrived: every receiver holds the copies it held
    np.testing.assert_array_equal(sim.links.value, before)
    np.testing.assert_array_equal(res.messages_delivered, 0)
    np.testing.assert_array_equal(res.messages_dropped, res.messages_sent)
    assert (res.messages_sent > 0).all()
    # the events still count at the senders, which know of the collision
    np.testing.assert_array_equal(sim.events, mask(sim, 1, 2, 3).astype(sim.events.dtype))
    np.testing.assert_array_equal(sim.collided, mask(sim, 1, 2, 3))
    np.testing.assert_array_equal(sim.links.channel.collisions, 3)


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_collide_two_senders_within_capacity_both_arrive(matrix):
    sim = small_sim(capacity=2, matrix=matrix)
    sim.step(mask(sim, 1, 2, 3))                 # a collision first: the flags are set
    res = sim.step(mask(sim, 2, 5))
    np.testing.assert_array_equal(res.messages_dropped, 0)
    np.testing.assert_array_equal(res.messages_delivered, res.messages_sent)
    if matrix == "dense":
        for j in (2, 5):   # every listener holds the sender's broadcast value
            held = copies_of(sim, j)
            np.testing.assert_array_equal(held, np.broadcast_to(
                sim.x_hat[:, j - 1][:, None], held.shape))
    # agent 2's last broadcast got through now; agents 1 and 3 still collided last
    np.testing.assert_array_equal(sim.collided, mask(sim, 1, 3))


def test_collide_matches_between_the_dense_and_the_sparse_path():
    a, b = small_sim(capacity=2, matrix="dense"), small_sim(capacity=2, matrix="sparse")
    policy = PaperETC()
    for ra, rb in zip(run(a, policy), run(b, policy), strict=True):
        np.testing.assert_array_equal(ra.sent, rb.sent)
        np.testing.assert_array_equal(ra.messages_dropped, rb.messages_dropped)
        np.testing.assert_allclose(ra.disagreement, rb.disagreement, rtol=1e-12)
    np.testing.assert_array_equal(a.collided, b.collided)
    assert a.links.channel.collisions.sum() > 0   # the channel did bind on this run


def test_a_binding_channel_costs_the_paper_trigger_accuracy():
    free, capped = small_sim(seed=1), small_sim(seed=1, capacity=1)
    policy = PaperETC()
    run(free, policy)
    run(capped, policy)
    assert capped.links.channel.collisions.sum() > 0
    assert capped.messages_dropped.sum() > 0 and free.messages_dropped.sum() == 0
    assert capped.disagreement_integral.mean() > free.disagreement_integral.mean()


# ------------------------------------------------------------------ queue semantics


def test_queue_lets_capacity_through_oldest_waiting_first_then_round_robin():
    sim = small_sim(num_envs=1, capacity=2, contention="queue")
    # step 0: nobody has got through yet; ties go round robin from agent (0 + step) = 0,
    # so agents 1 and 2 win over 3
    res = sim.step(mask(sim, 1, 2, 3))
    np.testing.assert_array_equal(sim.collided[0], mask(sim, 3)[0])
    lost = sim.links.listeners[3]
    np.testing.assert_array_equal(res.messages_dropped, lost)
    np.testing.assert_array_equal(res.messages_delivered, res.messages_sent - lost)
    held = copies_of(sim, 3)
    before = held.copy()
    # step 1: agent 3 has waited longest (never through), then 1 and 2 tie (step 0): the
    # round robin starts at agent 1 now, so 1 goes through and 2 loses its turn
    sim.step(mask(sim, 1, 2, 3))
    np.testing.assert_array_equal(sim.collided[0], mask(sim, 2)[0])
    assert not np.array_equal(copies_of(sim, 3), before)
    np.testing.assert_array_equal(copies_of(sim, 3), np.broadcast_to(
        sim.x_hat[:, 2][:, None], held.shape))
    np.testing.assert_array_equal(sim.links.channel.through[0, 1:4], [1, 0, 1])


def test_queue_never_loses_within_capacity_and_is_deterministic():
    a = small_sim(seed=5, capacity=2, contention="queue")
    b = small_sim(seed=5, capacity=2, contention="queue")
    policy = PaperETC()
    for ra, rb in zip(run(a, policy), run(b, policy), strict=True):
        np.testing.assert_array_equal(ra.messages_dropped, rb.messages_dropped)
        over = ra.sent.sum(axis=1) > 2
        assert (ra.messages_dropped[~over] == 0).all()
        assert (ra.messages_delivered[over] > 0).all()   # 2 of them got through
    np.testing.assert_array_equal(a.x, b.x)


def test_channel_admit_by_hand():
    ch = Channel(2, "queue", 4, 2)
    send = np.array([[1, 1, 1, 0], [1, 0, 1, 0]], dtype=bool)
    passed = ch.admit(send, np.array([0, 0]))
    np.testing.assert_array_equal(passed, [[1, 1, 0, 0], [1, 0, 1, 0]])
    np.testing.assert_array_equal(ch.collided, [[0, 0, 1, 0], [0, 0, 0, 0]])
    col = Channel(2, Contention.COLLIDE, 4, 2)
    passed = col.admit(send, np.array([0, 0]))
    np.testing.assert_array_equal(passed, [[0, 0, 0, 0], [1, 0, 1, 0]])
    np.testing.assert_array_equal(col.collisions, [3, 0])


# ------------------------------------------------------------ feedback in the state


def test_snapshot_restore_and_copies_carry_collided():
    sim = small_sim(capacity=2)
    sim.step(mask(sim, 1, 2, 3))
    snap = sim.snapshot()
    flags = sim.collided.copy()
    assert flags.any()
    sim.step(mask(sim, 1, 2))          # 1 and 2 get through: their flags clear
    assert not np.array_equal(sim.collided, flags)
    sim.restore(snap)
    np.testing.assert_array_equal(sim.collided, flags)
    for other in (copy.deepcopy(sim), pickle.loads(pickle.dumps(sim))):
        np.testing.assert_array_equal(other.collided, flags)
        other.step(mask(other, 1, 2))
        np.testing.assert_array_equal(sim.collided, flags)   # shares nothing
    sim.reset()
    assert not sim.collided.any()
    with pytest.raises(ValueError):
        sim.collided[0, 0] = True      # read-only


def test_a_snapshot_is_refused_by_a_simulator_with_another_channel():
    snap = small_sim(capacity=2).snapshot()
    with pytest.raises(UsageError, match="links"):
        small_sim(capacity=3).restore(snap)
    with pytest.raises(UsageError, match="links"):
        small_sim(capacity=2, contention="queue").restore(snap)


def test_restored_run_continues_bit_for_bit_on_a_binding_channel():
    sim = small_sim(capacity=1, contention="queue", loss=0.1)
    policy = PaperETC()
    run(sim, policy, 30)
    snap = sim.snapshot()
    first = [r.messages_dropped for r in run(sim, policy, 30)]
    x = sim.x.copy()
    sim.restore(snap)
    again = [r.messages_dropped for r in run(sim, policy, 30)]
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(sim.x, x)


# ---------------------------------------------------------------------- bad values


@pytest.mark.parametrize("kwargs", [{"capacity": 0}, {"capacity": -1}, {"capacity": 1.5},
                                    {"capacity": True}, {"capacity": "2"},
                                    {"capacity": 2, "contention": "drop"},
                                    {"capacity": 2, "contention": None},
                                    {"contention": "queue"}])
def test_bad_channel_values_are_usage_errors(kwargs):
    with pytest.raises(UsageError):
        LinkConfig(**kwargs)


def test_bad_channel_values_through_with_links():
    sc = make_scenario("paper-sim-all")
    with pytest.raises(UsageError, match="capacity"):
        sc.with_links(capacity=0)
    with pytest.raises(UsageError, match="needs a channel capacity"):
        sc.with_links(contention="queue")
    assert sc.with_links(capacity=2.0).params.links.capacity == 2


# ------------------------------------------------- a rule that uses the feedback


def test_backoff_rule_is_predictive_where_the_channel_loses_nothing():
    a = small_sim(seed=2, hold="first_order")
    b = small_sim(seed=2, hold="first_order", capacity=6)   # 6 agents: never binds
    p, q = Predictive(0.002), PredictiveBackoff(0.002, 3)
    for ra, rb in zip(run(a, p), run(b, q), strict=True):
        np.testing.assert_array_equal(ra.sent, rb.sent)
    assert q.spec == "backoff:0.002,3"


def test_backoff_rule_retransmits_once_after_its_own_backoff():
    sim = small_sim(num_envs=1, hold="first_order", capacity=2)
    rule = PredictiveBackoff(1e9, 4)          # Δ never reached: only retransmissions
    sim.step(mask(sim, 1, 2, 3))              # step 0: a collision of agents 1, 2 and 3
    fired = {}
    for k in range(1, 8):                     # hold, and ask the rule at every check
        decided = rule(sim)
        for j in np.flatnonzero(decided[0]):
            fired.setdefault(int(j), []).append(k)
        sim.step(never(sim))
    # agent j backs off 1 + ((j + 0) mod 4) checks after step 0
    assert fired == {1: [2], 2: [3], 3: [4]}


def test_backoff_rule_recovers_part_of_what_collisions_cost():
    # measured (4 episodes of 10 s): predictive 6.5 events/agent/s at comm_error 2.75e-3,
    # with the backoff (W = 11 = n + 1) 7.1 at 1.61e-3; on ideal links it is ~3e-4
    sc = make_scenario("paper-sim-all").with_horizon(10.0).with_links(capacity=2)
    plain = metrics.evaluate(sc, Predictive(0.00125), episodes=4, seed=7)
    backoff = metrics.evaluate(sc, PredictiveBackoff(0.00125, 11), episodes=4, seed=7)
    assert plain["messages_dropped"] > 0
    assert backoff["comm_error"] < 0.7 * plain["comm_error"]
    assert backoff["events_per_agent_per_s"] < 1.2 * plain["events_per_agent_per_s"]


def test_backoff_rule_stacks_and_refuses_bad_windows():
    rules = [PredictiveBackoff(0.001, 2), PredictiveBackoff(0.003, 7, leader=0.002)]
    stacked = stack_policies(rules, 2)
    sim = small_sim(num_envs=4, hold="first_order", capacity=2)
    for _ in range(40):
        got = stacked(sim)
        for k, rule in enumerate(rules):
            np.testing.assert_array_equal(got[2 * k:2 * k + 2], rule(sim)[2 * k:2 * k + 2])
        sim.step(got)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(UsageError, match="window"):
            PredictiveBackoff(0.001, bad)


def test_slotted_rule_with_one_slot_is_predictive():
    a, b = small_sim(seed=2, hold="first_order"), small_sim(seed=2, hold="first_order")
    for ra, rb in zip(run(a, Predictive(0.002)), run(b, SlottedPredictive(0.002, 1)),
                      strict=True):
        np.testing.assert_array_equal(ra.sent, rb.sent)


@pytest.mark.parametrize("capacity, period", [(1, 6), (2, 3), (3, 2)])
def test_slotted_rule_never_loses_a_broadcast_to_the_channel(capacity, period):
    # 6 agents: a period of ceil(6 / C) slots holds at most C agents per check
    sim = small_sim(hold="first_order", capacity=capacity)
    rule = SlottedPredictive(1e-6, period)
    results = run(sim, rule)
    assert sum(r.sent.sum() for r in results) > 0
    assert max(r.sent.sum(axis=1).max() for r in results) <= capacity
    assert sim.links.channel.collisions.sum() == 0 and sim.messages_dropped.sum() == 0
    sent = np.array([r.sent for r in results])          # (steps, B, n+1)
    steps = np.arange(len(results))[:, None]
    for j in range(sim.n + 1):   # agent j only in its own slots
        assert not sent[:, :, j][(steps[:, 0] - j) % period != 0].any()


def test_slotted_rule_refuses_bad_periods_and_stacks():
    for bad in (0, 2.5, False):
        with pytest.raises(UsageError, match="period"):
            SlottedPredictive(0.001, bad)
    rules = [SlottedPredictive(0.001, 2), SlottedPredictive(0.0005, 3)]
    stacked = stack_policies(rules, 1)
    sim = small_sim(num_envs=2, hold="first_order", capacity=2)
    for _ in range(30):
        got = stacked(sim)
        for k, rule in enumerate(rules):
            np.testing.assert_array_equal(got[k], rule(sim)[k])
        sim.step(got)


def never(sim: Simulator) -> np.ndarray:
    return np.zeros((sim.num_envs, sim.n + 1), dtype=bool)


def test_causal_room_takes_the_channel_options():
    import importlib.util
    import sys

    path = ROOT / "studies" / "causal_room.py"
    spec = importlib.util.spec_from_file_location("causal_room_channel_test", path)
    room = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = room
    spec.loader.exec_module(room)
    sc = room.task_scenario("paper-sim-all:capacity=2,contention=queue")
    assert (sc.params.links.capacity, sc.params.links.contention) == (2, "queue")
    assert sc.name == "paper-sim-all+capacity-2+contention-queue"
    assert room.task_scenario("paper-sim-all:capacity=1").params.links.contention == "collide"
    with pytest.raises(UsageError, match="contention"):
        room.task_scenario("paper-sim-all:capacity=2,contention=drop")
    with pytest.raises(ValueError):
        room.task_scenario("paper-sim-all:capacity=two")
    assert room._num(None) != room._num(None)   # a missing value prints as nan


def test_the_lookahead_leaves_the_channel_state_as_it_found_it():
    from etc_envs.baselines.lookahead import Lookahead

    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    params = SimParams(dt=0.01, horizon=1.0, twin=True,
                       links=LinkConfig(capacity=2, hold="first_order"))
    sims = [Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr, params, num_envs=2,
                      seed=9) for _ in range(2)]
    for sim in sims:
        sim.step(mask(sim, 1, 2, 3))
    look = Lookahead(0.05, PredictiveBackoff(0.001, 6))
    decided = look(sims[0])             # rolls out futures on snapshots and restores
    assert look.rollouts > 0
    np.testing.assert_array_equal(sims[0].collided, sims[1].collided)
    assert sims[0].collided.any()
    for sim in sims:
        sim.step(decided)
    np.testing.assert_array_equal(sims[0].collided, sims[1].collided)
    np.testing.assert_array_equal(sims[0].x, sims[1].x)

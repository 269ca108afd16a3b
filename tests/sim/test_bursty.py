"""Tests for bursty links (etc_envs.sim.links): Gilbert–Elliott channels per listening edge."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from etc_envs.analysis import ExponentialThreshold
from etc_envs.baselines import Always, PaperETC
from etc_envs.checks import UsageError
from etc_envs.scenarios import make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.links import LinkConfig
from etc_envs.sim.params import SimParams
from etc_envs.sim.references import Circle
from etc_envs.topology import random_digraph

STATE_KEYS = ("t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "events",
              "messages_sent", "messages_dropped", "messages_delivered")


def small_sim(num_envs: int = 4, seed: int = 0, matrix: str = "auto", horizon: float = 1.0,
              **links) -> Simulator:
    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    thr = ExponentialThreshold(c0=0.02, c1=0.05, rate=0.8)
    params = SimParams(dt=0.01, horizon=horizon, links=LinkConfig(**links), matrix=matrix)
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5), thr, params,
                     num_envs=num_envs, seed=seed)


def losses_per_edge(sim: Simulator, steps: int) -> np.ndarray:
    """Every agent broadcasts every step; ``(steps, B, edges)``: was the edge's message lost."""
    edges = sim.links.edges if not sim.sparse else None
    out = []
    for _ in range(steps):
        sim.step(np.ones((sim.num_envs, sim.n + 1), dtype=bool))
        stamp = sim.links.stamp   # a delivered message carries this step's stamp
        got = stamp == (sim.steps - 1)[:, None, None] if edges is not None else \
            stamp == (sim.steps - 1)[None, :]
        out.append(~got[:, edges] if edges is not None else ~got.T)
    return np.array(out)


# ------------------------------------------------------------------ the neutral value


def test_no_bursts_is_the_default_and_keeps_the_repr_and_fingerprints():
    assert LinkConfig(loss=0.3) == LinkConfig(loss=0.3, burst_enter=0.0, burst_exit=1.0,
                                              burst_loss=1.0)
    assert repr(LinkConfig(loss=0.3)) == ("LinkConfig(loss=0.3, delay=0, delay_mode='fixed', "
                                          "hold='zero')")
    assert not LinkConfig(loss=0.3).bursty and LinkConfig().ideal
    sc = make_scenario("lossy-team")
    assert sc.with_links(burst_enter=0.0).fingerprint == sc.fingerprint
    bursty = sc.with_links(burst_enter=0.01, burst_exit=0.05)
    assert bursty.fingerprint != sc.fingerprint
    assert "burst_enter=0.01, burst_exit=0.05, burst_loss=1.0" in repr(bursty.params.links)
    assert not LinkConfig(burst_enter=0.01).ideal


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
@pytest.mark.parametrize("extra", [{}, {"loss": 0.3}, {"delay": 2, "delay_mode": "random"}])
def test_the_neutral_value_gives_todays_results_bit_for_bit(matrix, extra):
    a = small_sim(matrix=matrix, **extra)
    b = small_sim(matrix=matrix, burst_enter=0.0, burst_exit=1.0, burst_loss=1.0, **extra)
    assert b.links.bad.size == 0 and b.fast == a.fast
    policy = PaperETC()
    for _ in range(a.num_steps):
        ra, rb = a.step(policy(a)), b.step(policy(b))
        np.testing.assert_array_equal(ra.sent, rb.sent)
        np.testing.assert_array_equal(ra.disagreement, rb.disagreement)
        np.testing.assert_array_equal(ra.messages_dropped, rb.messages_dropped)
    for key in STATE_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_a_chain_that_never_turns_bad_loses_nothing(matrix):
    # burst_enter 1e-300 takes the bursty path (it draws) but no edge ever turns bad
    a = small_sim(matrix=matrix)
    b = small_sim(matrix=matrix, burst_enter=1e-300)
    assert b.links.copies and not b.fast
    policy = PaperETC()
    for _ in range(a.num_steps):
        ra, rb = a.step(policy(a)), b.step(policy(b))
        np.testing.assert_array_equal(ra.sent, rb.sent)
        np.testing.assert_allclose(ra.disagreement, rb.disagreement, rtol=1e-12)
        np.testing.assert_array_equal(rb.messages_dropped, 0)
    assert not b.links.bad.any()


# ------------------------------------------------------------------ the chain


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_the_long_run_loss_is_the_chains_mean_within_4_sigma(matrix):
    enter, leave = 0.1, 0.3
    cfg = LinkConfig(burst_enter=enter, burst_exit=leave)
    sim = small_sim(num_envs=8, seed=5, matrix=matrix, horizon=6.0, burst_enter=enter,
                    burst_exit=leave)
    lost = losses_per_edge(sim, 600)[100:]      # past the start (every edge starts good)
    rate = lost.mean()
    rho = 1 - enter - leave                     # the chain's lag-one correlation
    pi = cfg.mean_loss
    assert pi == pytest.approx(0.25)
    sigma = np.sqrt(pi * (1 - pi) / lost.size * (1 + rho) / (1 - rho))
    assert abs(rate - pi) < 4 * sigma, (rate, pi, sigma)


def test_losses_come_in_bursts_of_the_configured_mean_length():
    leave = 0.2
    sim = small_sim(num_envs=8, seed=2, horizon=8.0, burst_enter=0.05, burst_exit=leave)
    lost = losses_per_edge(sim, 800).reshape(800, -1)
    # lag-one correlation of one edge's losses: 1 − enter − exit for the chain, 0 memoryless
    x = lost[:-1].astype(float).ravel(), lost[1:].astype(float).ravel()
    assert np.corrcoef(*x)[0, 1] == pytest.approx(1 - 0.05 - leave, abs=0.05)
    # bad spells (runs of losses) last 1/exit steps on average
    padded = np.vstack([np.zeros((1, lost.shape[1]), bool), lost,
                        np.zeros((1, lost.shape[1]), bool)]).astype(int)
    starts = (np.diff(padded, axis=0) == 1).sum()
    assert lost.sum() / starts == pytest.approx(1 / leave, rel=0.1)
    memoryless = losses_per_edge(small_sim(num_envs=8, seed=2, horizon=8.0, loss=0.2),
                                 800).reshape(800, -1).astype(float)
    assert abs(np.corrcoef(memoryless[:-1].ravel(), memoryless[1:].ravel())[0, 1]) < 0.03


def test_good_edges_keep_their_own_loss_and_bad_ones_burst_loss():
    sim = small_sim(num_envs=8, seed=1, horizon=6.0, loss=0.1, burst_enter=0.05,
                    burst_exit=0.05, burst_loss=0.6)
    bad, lost = [], []
    edges = sim.links.edges
    for _ in range(600):
        sim.step(np.ones((sim.num_envs, sim.n + 1), dtype=bool))
        bad.append(sim.links.bad[:, edges].copy())   # the state the step's messages met
        lost.append(sim.links.stamp[:, edges] != sim.steps[:, None] - 1)
    bad, lost = np.array(bad), np.array(lost)
    assert lost[~bad].mean() == pytest.approx(0.1, abs=0.015)
    assert lost[bad].mean() == pytest.approx(0.6, abs=0.03)


def test_every_edge_starts_good_at_reset_and_the_state_is_in_snapshots():
    sim = small_sim(burst_enter=0.3, burst_exit=0.1)
    policy = PaperETC()
    for _ in range(30):
        sim.step(policy(sim))
    assert sim.links.bad.any()
    snap = sim.snapshot()
    first = [sim.step(policy(sim)).messages_dropped for _ in range(30)]
    state, x = sim.links.bad.copy(), sim.x.copy()
    sim.restore(snap)
    again = [sim.step(policy(sim)).messages_dropped for _ in range(30)]
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(sim.links.bad, state)
    np.testing.assert_array_equal(sim.x, x)
    for other in (copy.deepcopy(sim), pickle.loads(pickle.dumps(sim))):
        np.testing.assert_array_equal(other.links.bad, state)
    sim.reset(seed=1)
    assert not sim.links.bad.any()


def test_a_snapshot_is_refused_by_a_simulator_with_other_bursts():
    snap = small_sim(burst_enter=0.1, burst_exit=0.2).snapshot()
    with pytest.raises(UsageError, match="links"):
        small_sim(burst_enter=0.1, burst_exit=0.3).restore(snap)


def test_delivery_tells_the_sender_which_share_of_its_listeners_got_it():
    sim = small_sim(num_envs=2, burst_enter=0.5, burst_exit=0.1)
    np.testing.assert_array_equal(sim.delivery, 1.0)   # the reset broadcast reached everyone
    for _ in range(20):
        sim.step(Always()(sim))
        got = sim.links.stamp == (sim.steps - 1)[:, None, None]
        listeners = sim.links.edges.sum(axis=0)
        share = (got & sim.links.edges).sum(axis=1) / np.maximum(listeners, 1)
        share[:, listeners == 0] = 1.0
        np.testing.assert_allclose(sim.delivery, share)
    assert (sim.delivery < 1).any()
    sim.delivery[...] = 0.0                  # a fresh array each time: the state is untouched
    assert (sim.delivery > 0).any()


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
def test_acknowledgements_are_per_listener_and_their_share_is_delivery(matrix):
    sim = small_sim(num_envs=2, matrix=matrix, burst_enter=0.5, burst_exit=0.1)
    for _ in range(10):
        sim.step(Always()(sim))
        acked = sim.acknowledgements
        assert acked.shape == sim.links.bad.shape
        # every agent sent this step: a listener acknowledges exactly when the edge was good
        if matrix == "dense":
            edges = sim.links.edges
            np.testing.assert_array_equal(acked, ~sim.links.bad & edges)
            share = acked.sum(axis=1) / np.maximum(edges.sum(axis=0), 1)
            share[:, edges.sum(axis=0) == 0] = 1.0
        else:
            np.testing.assert_array_equal(acked, ~sim.links.bad)
            reach = np.zeros((sim.n + 1, sim.num_envs))
            np.add.at(reach, sim.links.graph.senders, acked)
            listeners = sim.links.listeners
            share = np.where(listeners > 0, reach.T / np.maximum(listeners, 1), 1.0)
        np.testing.assert_allclose(sim.delivery, share)
    with pytest.raises(UsageError, match="keep no per-listener copies"):
        _ = small_sim().acknowledgements


def _belief_run(sim: Simulator, steps: int, p_send: float, seed: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Random broadcasts; per step, every listening edge's filtered belief and true state."""
    rng = np.random.default_rng(seed)
    belief = np.zeros(sim.links.bad.shape)
    seen = np.zeros(sim.num_envs, dtype=np.int64)
    beliefs, truth = [], []
    mask = sim.links.edges if not sim.sparse else slice(None)
    for k in range(steps):
        sim.step(rng.random((sim.num_envs, sim.n + 1)) < p_send)
        if k % 3 == 2:   # filter every third step: several chain moves between updates
            sent = sim.sent_last_step
            belief = sim.links.bad_belief(belief, sim.steps - seen, sent, sim.acknowledgements)
            seen = sim.steps.copy()
            beliefs.append(np.array(belief[:, mask] if not sim.sparse else belief))
            truth.append(np.array(sim.links.bad[:, mask] if not sim.sparse else sim.links.bad))
    return np.array(beliefs).ravel(), np.array(truth).ravel()


@pytest.mark.parametrize("matrix", ["dense", "sparse"])
@pytest.mark.parametrize(("links", "skill"), [({}, 0.7), ({"loss": 0.2, "burst_loss": 0.7},
                                                          0.95)])
def test_the_acknowledgement_filter_is_calibrated(matrix, links, skill):
    # among the edges the filter gives probability p of being bad, a share p is bad: in
    # each of five bins within 4 binomial sigma; and it knows more than the chain's mean
    # (its Brier score is below the stationary guess's: measured 0.58-0.60 of it with exact
    # acknowledgements, 0.89-0.90 with noisy ones)
    sim = small_sim(num_envs=8, matrix=matrix, horizon=100.0, burst_enter=0.05,
                    burst_exit=0.1, **links)
    belief, bad = _belief_run(sim, 600, p_send=0.3, seed=1)
    edges = np.linspace(0, 1, 6)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (belief >= lo) & ((belief < hi) | (hi == 1.0))
        if inside.sum() < 200:
            continue
        p = belief[inside].mean()
        sigma = np.sqrt(p * (1 - p) / inside.sum())
        assert abs(bad[inside].mean() - p) < 4 * sigma + 1e-9, (lo, hi)
    pi = 0.05 / 0.15
    brier, prior = np.mean((belief - bad) ** 2), np.mean((pi - bad) ** 2)
    assert brier < skill * prior


# ------------------------------------------------------------------ validation


@pytest.mark.parametrize("kwargs", [
    {"burst_enter": -0.1}, {"burst_enter": 1.0}, {"burst_enter": float("nan")},
    {"burst_enter": "x"}, {"burst_enter": 0.1, "burst_exit": 0.0},
    {"burst_enter": 0.1, "burst_exit": 1.5}, {"burst_enter": 0.1, "burst_loss": 0.0},
    {"burst_enter": 0.1, "burst_loss": 2.0}, {"burst_exit": 0.5}, {"burst_loss": 0.5}])
def test_bad_burst_parameters_are_one_line_errors(kwargs):
    with pytest.raises((UsageError, TypeError)) as err:   # TypeError: not a number
        LinkConfig(**kwargs)
    assert "\n" not in str(err.value) and "burst" in str(err.value)
    with pytest.raises((UsageError, TypeError)):
        make_scenario("paper-sim-all").with_links(**kwargs)


# ------------------------------------------------------------------ the scenario


def test_bursty_team_is_paper_sim_all_with_spells_of_its_arguments():
    sc = make_scenario("bursty-team")
    links, dt = sc.params.links, sc.params.dt
    assert links.bursty and links.loss == 0.0 and links.burst_loss == 1.0
    assert 1 / links.burst_exit * dt == pytest.approx(0.2)       # mean bad spell (s)
    assert links.mean_loss == pytest.approx(0.25)                # bad a quarter of the time
    assert sc.params.random_after_reset
    paper = make_scenario("paper-sim-all")
    assert sc.topology == paper.topology and sc.params.horizon == paper.params.horizon
    other = make_scenario("bursty-team", spell=0.5, bad=0.1)
    assert other.params.links.burst_exit * 0.5 == pytest.approx(dt)
    assert other.params.links.mean_loss == pytest.approx(0.1)
    assert other.fingerprint != sc.fingerprint


@pytest.mark.parametrize("arg", ["spell=0.001", "spell=nan", "bad=0", "bad=1", "bad=x",
                                 "spell=0.005,bad=0.99"])
def test_bad_bursty_team_arguments_are_one_line_exit_2(arg, capsys):
    from etc_envs.cli import main

    argv = ["evaluate", "--scenario", "bursty-team", "--episodes", "1", "--horizon", "0.1"]
    for item in arg.split(","):
        argv += ["--scenario-arg", item]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    name = arg.split(",")[-1].split("=")[0]
    assert len(err.splitlines()) == 1 and ("bursty-team" in err or f"'{name}'" in err), err

"""The sparse core path (etc_envs.sim.sparse) gives the dense path's trajectories.

Every setting that draws no random numbers per edge is compared step by step to 1e-12; the
per-edge draws (randomized weights, loss, random delays) are compared through their
consequences (the same weights set on both paths) and their bookkeeping.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from etc_envs.baselines.triggers import PaperETC
from etc_envs.scenarios import make_scenario
from etc_envs.sim import LinkConfig
from etc_envs.sim.sparse import SPARSE_MAX_DENSITY, SPARSE_MIN_N, use_sparse

TOL = 1e-12


def _pair(scenario, num_envs=3, seed=0, **params):
    """The scenario's simulator on the dense and on the sparse path, same seed."""
    sims = []
    for matrix in ("dense", "sparse"):
        sc = scenario.with_params(matrix=matrix, **params)
        sims.append(sc.make_simulator(num_envs=num_envs, seed=seed, twin=True))
    assert not sims[0].sparse and sims[1].sparse
    return sims


def _run_both(dense, sparse, steps, send=None):
    trigger = PaperETC()
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(steps):
        mask = trigger(dense) if send is None else rng.random(
            (dense.num_envs, dense.n + 1)) < send
        # both take the same decisions: the dense path's (its errors are compared below)
        np.testing.assert_allclose(sparse.sampling_error_norm(), dense.sampling_error_norm(),
                                   rtol=0, atol=TOL)
        a, b = dense.step(mask.copy()), sparse.step(mask.copy())
        for key in ("sent", "forced", "truncated", "messages_sent", "messages_dropped",
                    "messages_delivered", "diverged"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
        for key in ("disagreement", "ideal_disagreement", "comm_error"):
            np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=0, atol=TOL,
                                       err_msg=key)
        worst = max(worst, float(np.abs(sparse.x - dense.x).max()))
        np.testing.assert_allclose(sparse.x, dense.x, rtol=0, atol=TOL)
        np.testing.assert_allclose(sparse.x_ideal, dense.x_ideal, rtol=0, atol=TOL)
        np.testing.assert_allclose(sparse.u, dense.u, rtol=0, atol=TOL)
    return worst


CASES = {
    "paper links": {},
    "first-order hold": {"links": LinkConfig(hold="first_order")},
    "fixed delay": {"links": LinkConfig(delay=2)},
    "delay, first-order hold": {"links": LinkConfig(delay=1, hold="first_order")},
    "feed-forward": {"feedforward": True},
    "feed-forward, delay": {"feedforward": True, "links": LinkConfig(delay=2)},
    "position and motion noise": {"position_noise": 0.01, "motion_noise": 0.05},
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_sparse_and_dense_paths_give_the_same_trajectories(case):
    sc = make_scenario("random-dag", n=12, topology_seed=3).with_horizon(0.5)
    dense, sparse = _pair(sc, **CASES[case])
    _run_both(dense, sparse, steps=60)
    dense.reset(indices=[1])
    sparse.reset(indices=[1])
    _run_both(dense, sparse, steps=20)


def test_the_paper_scenario_and_a_large_dag_agree_too():
    for sc in (make_scenario("paper-sim-partial"), make_scenario("paper-experiment"),
               make_scenario("large-dag", n=300, topology_seed=0)):
        dense, sparse = _pair(sc.with_horizon(0.2), num_envs=2)
        _run_both(dense, sparse, steps=30)


@pytest.mark.parametrize("links", [LinkConfig(), LinkConfig(delay=1, hold="first_order")])
def test_randomized_weights_set_alike_on_both_paths_agree(links):
    sc = make_scenario("random-dag", n=10, topology_seed=1).with_horizon(0.5)
    # the reset draws weights per matrix entry (dense) or per edge (sparse): with a range of
    # one value both draw the same; then both get the same random weights
    dense, sparse = _pair(sc, num_envs=4, links=links, randomize={"weights": (1.0, 1.0)},
                          feedforward=True)
    weights = np.random.default_rng(7).uniform(0.5, 2.0, (4, 10, 10)) * (
        sc.topology.weights > 0)
    for sim in (dense, sparse):
        sim.law.set_weights(np.arange(4), weights)
    _run_both(dense, sparse, steps=50, send=0.4)


def test_per_edge_draws_on_the_sparse_path_keep_the_books():
    """Loss and random delays draw per edge: counts add up, copies come from real sends."""
    sc = make_scenario("random-dag", n=15, topology_seed=2).with_horizon(1.0)
    sim = sc.with_params(matrix="sparse", links=LinkConfig(loss=0.3, delay=3,
                                                            delay_mode="random"),
                         randomize={"weights": (0.5, 1.5), "loss": (0.1, 0.4)}
                         ).make_simulator(num_envs=5, seed=0, twin=True)
    rng = np.random.default_rng(0)
    sent = dropped = delivered = 0
    for _ in range(80):
        r = sim.step(rng.random((5, 16)) < 0.5)
        sent += r.messages_sent
        dropped += r.messages_dropped
        delivered += r.messages_delivered
    in_flight = (sim.links._count.sum(axis=(0, 2)))
    np.testing.assert_array_equal(sent, dropped + delivered + in_flight)
    assert (dropped > 0).all() and (sim.links.ignored >= 0).all()
    g = sim.law.edge_gains
    assert g.shape == (sim.law.graph.num_edges, 5)
    lo, hi = 0.5, 1.5
    w = g[sim.law.graph.follower]
    assert ((w >= lo) & (w <= hi)).all() and len(np.unique(w)) > w.shape[0]
    np.testing.assert_allclose(sim.in_weights.T, sim.law.graph.scatter(g[..., None])[..., 0])


def test_snapshots_restore_the_sparse_path_bit_for_bit():
    sc = make_scenario("large-dag", n=300, topology_seed=1).with_horizon(0.3)
    sim = sc.with_params(matrix="sparse", links=LinkConfig(loss=0.2, delay=1)).make_simulator(
        num_envs=2, seed=4, twin=True)
    trigger = PaperETC()
    for _ in range(5):
        sim.step(trigger(sim))
    snap = sim.snapshot()
    first = [sim.step(trigger(sim)).comm_error for _ in range(5)]
    sim.restore(snap)
    again = [sim.step(trigger(sim)).comm_error for _ in range(5)]
    np.testing.assert_array_equal(first, again)
    clone = copy.deepcopy(sim)
    np.testing.assert_array_equal(clone.step(trigger(clone)).comm_error,
                                  sim.step(trigger(sim)).comm_error)


def test_auto_picks_the_sparse_path_only_for_large_sparse_graphs():
    small = make_scenario("random-dag", n=10, topology_seed=0)
    assert not small.make_simulator().sparse
    big = make_scenario("large-dag", n=SPARSE_MIN_N, topology_seed=0).topology
    assert big.nnz <= SPARSE_MAX_DENSITY * big.n ** 2
    assert use_sparse(big, "auto") and not use_sparse(big, "dense")
    assert use_sparse(small.topology, "sparse")
    with pytest.raises(ValueError, match="matrix must be"):
        small.with_params(matrix="csr")


def test_the_sparse_path_keeps_no_dense_matrix():
    """Memory is O(B·(n + E)): nothing of size n² (or B·n²) is held by the sparse core."""
    sc = make_scenario("large-dag", n=1000, topology_seed=0).with_horizon(0.1)
    sim = sc.with_params(links=LinkConfig(delay=1), feedforward=True,
                         randomize={"weights": (0.5, 1.5)}).make_simulator(num_envs=2, twin=True)
    assert sim.sparse
    biggest = max(_array_sizes(sim.__dict__))
    edges = sim.law.graph.num_edges
    assert biggest <= 8 * 2 * max(edges, sim.n + 1) * 2, biggest


def _array_sizes(obj, seen=None):
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        yield obj.size
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _array_sizes(v, seen)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _array_sizes(v, seen)
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("etc_envs"):
        yield from _array_sizes(vars(obj), seen)
    yield 0


# ------------------------------------------------------------ baselines and adapters
# σ of the relative rules is not a multiple of dt: on a single integrator a robot whose
# neighbours hold has ‖e_i‖ = (t − t_i)‖z_i‖, so ‖e_i‖ > σ‖z_i‖ is t − t_i > σ, an exact tie
# at σ = k·dt that rounding (different on the two paths) breaks either way.
SPECS = ["etc", "periodic:0.05", "always", "relative:0.2937", "random:0.5",
         "mixed:0.2937,0.01", "dynamic:0.3,0.5,2.0", "predictive:0.02", "lookahead:0.02:etc"]


@pytest.mark.parametrize("spec", SPECS)
def test_every_baseline_gives_the_same_evaluation_on_both_paths(spec):
    from etc_envs.baselines.spec import parse_policy
    from etc_envs.experiments.metrics import evaluate

    # the limit plans by snapshots and trial rollouts every step: a short episode
    horizon = 0.03 if spec.startswith("lookahead") else 0.4
    sc = make_scenario("random-dag", n=8, topology_seed=5).with_horizon(horizon)
    dense, sparse = (evaluate(sc.with_params(matrix=m), parse_policy(spec), episodes=3,
                              seed=2) for m in ("dense", "sparse"))
    assert dense.keys() == sparse.keys()
    for key, value in dense.items():
        if isinstance(value, float):
            assert sparse[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        elif isinstance(value, (int, bool, str)):
            assert sparse[key] == value, key


def test_the_adapters_run_on_the_sparse_path():
    """PettingZoo, Gymnasium and the SB3 VecEnv see the same numbers on either path."""
    from etc_envs.envs.gym_env import LeaderFollowerEnv
    from etc_envs.envs.leader_follower_v0 import parallel_env
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv
    from etc_envs.task import TaskSpec

    base = make_scenario("random-dag", n=6, topology_seed=4).with_horizon(0.2)
    tasks = [TaskSpec(scenario=base.with_params(matrix=m)) for m in ("dense", "sparse")]
    envs = [parallel_env(task=t) for t in tasks]
    assert envs[1].sim.sparse and not envs[0].sim.sparse
    obs = [e.reset(seed=3)[0] for e in envs]
    rng = np.random.default_rng(0)
    for _ in range(30):
        for a in obs[0]:
            np.testing.assert_allclose(obs[1][a], obs[0][a], rtol=0, atol=1e-10)
        act = {a: int(rng.integers(0, 2)) for a in envs[0].agents}
        out = [e.step(act) for e in envs]
        obs = [o[0] for o in out]
        for a in out[0][1]:
            assert out[1][1][a] == pytest.approx(out[0][1][a], rel=1e-9, abs=1e-12)
        if not envs[0].agents:
            break
    gyms = [LeaderFollowerEnv(task=t) for t in tasks]
    o = [g.reset(seed=1)[0] for g in gyms]
    np.testing.assert_allclose(o[1], o[0], rtol=0, atol=1e-10)
    action = gyms[0].action_space.sample()
    steps = [g.step(action) for g in gyms]
    np.testing.assert_allclose(steps[1][0], steps[0][0], rtol=0, atol=1e-10)
    assert steps[1][1] == pytest.approx(steps[0][1], rel=1e-9, abs=1e-12)
    venvs = [TriggerVecEnv(t.scenario, teams=2, seed=0) for t in tasks]
    o = [v.reset() for v in venvs]
    np.testing.assert_allclose(o[1], o[0], rtol=0, atol=1e-10)
    acts = rng.integers(0, 2, venvs[0].num_envs)
    steps = [v.step(acts) for v in venvs]
    np.testing.assert_allclose(steps[1][1], steps[0][1], rtol=1e-9, atol=1e-12)
    assert venvs[1].sims[0].sparse and not venvs[0].sims[0].sparse

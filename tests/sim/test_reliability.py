"""Reliability (issue 4, item 6): copies and pickles continue identically, ``--horizon``
overrides the scenario's, and 10x the paper's horizons stay finite.

The paper's simulation reference grows like ``e^{0.012 t}`` (``x`` carries
``e^{0.007 t}·e^{0.005 t}``): it is kept as printed. At 300 s (10x) ``‖x_L‖`` peaks near
134 m and ``‖ẋ_L‖`` reaches about 6.2 m/s, so ``c_r`` (estimated over the horizon) and
``‖δ‖`` grow with it, but every number stays finite; the speed bound overflows float64
from ``t = 29 717.5 s``, where :func:`etc_envs.analysis.reference_speed_bound` (hence ``info`` /
``evaluate``) reports a clean error.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import etc_envs  # noqa: F401 - registers the Gymnasium ids
from etc_envs import analysis
from etc_envs.baselines.spec import parse_policy
from etc_envs.baselines.triggers import RandomSkip
from etc_envs.cli import main
from etc_envs.envs import parallel_env
from etc_envs.observation import observe
from etc_envs.scenarios import make_scenario
from etc_envs.sim.references import PaperSimulationReference

COPIERS = {"deepcopy": copy.deepcopy, "pickle": lambda obj: pickle.loads(pickle.dumps(obj))}


@contextlib.contextmanager
def strict_floats():
    """Overflow, invalid values and division by zero raise (underflow to 0 is fine)."""
    with warnings.catch_warnings(), np.errstate(over="raise", invalid="raise", divide="raise"):
        warnings.simplefilter("error", RuntimeWarning)
        yield


def _run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


# ------------------------------------------------------------------ copies continue identically
def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_same(a[key], b[key])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("how", list(COPIERS))
@pytest.mark.parametrize("scenario", ["paper-experiment", "random-dag"])
def test_parallel_env_copy_continues_identically(scenario, how):
    # 30-step episodes: copy at step 10, continue 25 steps (through truncation and a seedless
    # reset, which redraws the start and, for random-dag, the reference from the generator)
    env = parallel_env(scenario=scenario, horizon=30 * make_scenario(scenario).dt)
    env.reset(seed=3)
    policy = RandomSkip(0.5)  # decisions drawn from the copied env's own sim.rng

    def act(e):
        send = policy(e.sim)[0]
        return {a: int(send[i]) for i, a in enumerate(e.possible_agents)}

    for _ in range(10):
        env.step(act(env))
    twin = COPIERS[how](env)
    assert twin.sim is not env.sim and twin.sim.rng is not env.sim.rng
    for _ in range(25):
        if not env.agents:
            _assert_same(env.reset(), twin.reset())
            continue
        _assert_same(env.step(act(env)), twin.step(act(twin)))
    assert twin.state().tolist() == env.state().tolist()


@pytest.mark.parametrize("how", list(COPIERS))
def test_gym_env_copy_continues_identically(how):
    env = gym.make("etc_envs/LeaderFollower-v0", scenario="paper-sim-partial", horizon=0.15)
    env.reset(seed=5)
    core = env.unwrapped.sim

    def act(e):
        return RandomSkip(0.5)(e.unwrapped.sim)[0].astype(np.int8)

    for _ in range(12):
        env.step(act(env))
    twin = COPIERS[how](env)
    assert twin.unwrapped.sim is not core
    for _ in range(25):
        a, b = act(env), act(twin)
        np.testing.assert_array_equal(a, b)
        ra, rb = env.step(a), twin.step(b)
        _assert_same(ra[:4], rb[:4])
        _assert_same(ra[4], rb[4])
        if ra[3]:
            _assert_same(env.reset()[0], twin.reset()[0])
    np.testing.assert_array_equal(env.unwrapped.np_random.random(3),
                                  twin.unwrapped.np_random.random(3))


@pytest.mark.parametrize("how", list(COPIERS))
def test_simulator_copy_continues_identically(how):
    # every per-step use of the generator at once: loss, random delays, position noise and
    # per-episode randomization, on a batch of 3
    scenario = make_scenario("paper-sim-partial", horizon=1.0,
                             randomize={"weights": (0.5, 3.0), "loss": (0.0, 0.3),
                                        "noise": (0.0, 0.01)})
    scenario = scenario.with_links(loss=0.2, delay=2, delay_mode="random")
    sim = scenario.make_simulator(num_envs=3, seed=11)
    policy = parse_policy("random:0.5")
    for _ in range(20):
        sim.step(policy(sim))
    twin = COPIERS[how](sim)
    for k in range(30):
        ra, rb = sim.step(policy(sim)), twin.step(policy(twin))
        for field in ("sent", "forced", "disagreement", "truncated", "messages_sent",
                      "messages_dropped", "messages_delivered"):
            np.testing.assert_array_equal(getattr(ra, field), getattr(rb, field))
        np.testing.assert_array_equal(observe(sim), observe(twin))
        if k == 10:
            sim.reset(indices=[1])
            twin.reset(indices=[1])
    np.testing.assert_array_equal(sim.x, twin.x)
    np.testing.assert_array_equal(sim.events, twin.events)
    assert sim.rng.random() == twin.rng.random()


def test_scenario_objects_pickle():
    for name in ("paper-sim-all", "paper-experiment", "random-dag"):
        sc = make_scenario(name)
        clone = pickle.loads(pickle.dumps(sc))
        assert clone.topology == sc.topology and clone.horizon == sc.horizon


# ------------------------------------------------------------------ --horizon
@pytest.mark.parametrize("command", ["evaluate", "simulate", "info"])
def test_cli_horizon_overrides_scenario(command):
    extra = ["--episodes", "2"] if command == "evaluate" else []
    rc, out, err = _run_cli([command, "--scenario", "paper-experiment", "--horizon", "0.37",
                             "--json", *extra])
    assert rc == 0, err
    data = json.loads(out)
    assert data["horizon"] == pytest.approx(0.37)
    assert make_scenario("paper-experiment").horizon == 49.0  # the registry is unchanged
    if command != "info":
        # 37 steps of 10 ms; every agent can broadcast at most once a step
        assert data["events_total"] <= 37 * 5 * data.get("episodes", 1)
        assert np.isfinite(data["mean_disagreement"])


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf", "0.001", "x"])
def test_cli_bad_horizon_is_a_usage_error(bad):
    rc, out, err = _run_cli(["evaluate", "--scenario", "paper-experiment", "--horizon", bad])
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("etc-envs: error: ")


def test_reference_overflow_is_a_clean_error():
    # float64 holds the paper's reference speed until t = 29 717.5 s; past that, a clean error
    with strict_floats():
        assert np.isfinite(analysis.reference_speed_bound(
            PaperSimulationReference().velocity, 3000.0))
        with pytest.raises(ValueError, match="overflows"):
            analysis.reference_speed_bound(PaperSimulationReference().velocity, 1e5)
    rc, _, err = _run_cli(["info", "--scenario", "paper-sim-all", "--horizon", "1e300"])
    assert rc == 2 and "overflows" in err and err.count("\n") == 1


# ------------------------------------------------------------------ 10x horizons stay finite
def test_cli_ten_times_paper_horizon_is_finite():
    # the exponentially growing simulation reference over 300 s (10x), through the CLI
    with strict_floats():
        rc, out, err = _run_cli(["evaluate", "--scenario", "paper-sim-all", "--horizon", "300",
                                 "--policy", "periodic:0.05", "--episodes", "1", "--json"])
    assert rc == 0, err
    data = json.loads(out)
    assert data["horizon"] == pytest.approx(300.0)
    assert data["finite"] is True
    for key in ("mean_disagreement", "final_disagreement", "events_per_agent_per_s", "return"):
        assert np.isfinite(data[key]), key
    assert data["events_per_agent_per_s"] == pytest.approx(20.0, rel=0.01)
    # tracking lags the ever faster reference: ‖δ‖ grows to ~8 m at 300 s but stays bounded
    assert 1.0 < data["final_disagreement"] < 20.0


def _long_run(name: str, spec: str, scale: float = 10.0) -> dict[str, float]:
    scenario = make_scenario(name)
    horizon = scale * scenario.horizon
    scenario = scenario.with_horizon(horizon)
    sim = scenario.make_simulator(seed=0)
    policy = parse_policy(spec)
    xl = delta = 0.0
    with strict_floats():
        for _ in range(sim.num_steps):
            result = sim.step(policy(sim))
            xl = max(xl, float(np.linalg.norm(sim.leader_position()[0])))
            delta = max(delta, float(result.disagreement[0]))
            assert np.isfinite(sim.x).all()
        assert np.isfinite(observe(sim)).all()
        assert np.isfinite(scenario.analysis().epsilon)
    return {"xl": xl, "delta": delta, "final": float(result.disagreement[0]),
            "rate": float(sim.events.sum() / ((sim.n + 1) * horizon)), "dt": sim.dt}


@pytest.mark.slow
@pytest.mark.parametrize("name, xl_max, delta_max", [
    ("paper-sim-all", 140.0, 12.0),
    ("paper-sim-partial", 140.0, 25.0),
    ("paper-experiment", 75.0, 20.0),
])
def test_paper_trigger_ten_times_horizon_is_finite(name, xl_max, delta_max):
    # measured (seed 0): ‖x_L‖ ≤ 133.9 m, ‖δ‖ ≤ 8.6 / 19.3 m, 83 / 82 events per agent per s
    # for paper-sim-all / -partial over 300 s; paper-experiment over 490 s: ‖x_L‖ ≤ 68.9 cm,
    # ‖δ‖ ≤ 16.9 cm (the start), 2.9 events per agent per s
    stats = _long_run(name, "etc")
    assert stats["xl"] < xl_max
    assert stats["delta"] < delta_max
    assert 0.0 < stats["rate"] <= 1.0 / stats["dt"]


# ------------------------------------------------------------------ snapshot / restore
SNAPSHOT_SCENARIOS = {
    "lossy-random-delay-noise": lambda: make_scenario("noisy-team", horizon=2.0).with_links(
        loss=0.3, delay=3, delay_mode="random", hold="first_order"),
    "robot-feedforward": lambda: make_scenario("paper-sim-all-ff", horizon=2.0).with_robot(
        lag=0.1, position_noise=0.02).with_links(loss=0.2, delay=2),
    "randomized": lambda: make_scenario("random-dag", n=6, topology_seed=2, horizon=2.0,
                                        randomize={"weights": (0.5, 5.0),
                                                   "noise": (0.0, 0.01)}).with_links(loss=0.1),
}


def _record(sim, policy, steps):
    out = []
    for _ in range(steps):
        r = sim.step(policy(sim))
        out.append([r.sent, r.forced, r.disagreement, r.messages_sent, r.messages_dropped,
                    r.messages_delivered, r.comm_error, r.ideal_disagreement, sim.x.copy(),
                    sim.x_hat.copy(), sim.x_ideal.copy(), sim.events.copy(),
                    sim.disagreement_integral.copy(), sim.t.copy()])
    return out


@pytest.mark.parametrize("name", list(SNAPSHOT_SCENARIOS))
def test_restore_continues_bit_for_bit(name):
    sim = SNAPSHOT_SCENARIOS[name]().make_simulator(num_envs=3, seed=5, twin=True,
                                                    safety_threshold=0.2)
    policy = RandomSkip(0.6)   # draws from sim.rng every step: the generators are restored
    _record(sim, policy, 15)
    snap = sim.snapshot()
    first = _record(sim, policy, 40)
    for _ in range(2):   # restoring twice: the snapshot shares nothing with the simulator
        sim.restore(snap)
        _assert_same(_record(sim, policy, 40), first)
    assert sum(int(np.sum(step[4])) for step in first) > 0   # messages were lost
    # a partial reset after restore draws what it drew after the snapshot
    sim.restore(snap)
    sim.reset(indices=np.array([1]))
    x_a = sim.x.copy()
    sim.restore(snap)
    sim.reset(indices=np.array([1]))
    np.testing.assert_array_equal(sim.x, x_a)


def test_restore_rejects_what_is_not_its_snapshot():
    sim = make_scenario("paper-sim-all", horizon=1.0).make_simulator(num_envs=2, seed=0)
    with pytest.raises(TypeError, match="Snapshot"):
        sim.restore({"t": 0})
    other = make_scenario("paper-sim-all", horizon=1.0).make_simulator(num_envs=3, seed=0)
    with pytest.raises(ValueError, match="3 environments"):
        sim.restore(other.snapshot())


def _relabelled_graph():
    """paper-sim-all's graph with two followers' in-edges swapped: same n, same weights."""
    from etc_envs.topology import Topology

    top = make_scenario("paper-sim-all").topology
    w = np.array(top.weights_csr.toarray())
    w[[0, 1]] = w[[1, 0]]
    np.fill_diagonal(w, 0.0)
    return Topology(w, alpha=top.alpha, leader_access=top.leader_access)


#: (what the other simulator is, how it is built from paper-sim-all, what the error names)
OTHER_SIMULATORS = [
    ("another scenario", lambda: make_scenario("stop-and-go", horizon=1.0), "reference"),
    ("another graph of the same n", lambda: make_scenario(
        "paper-sim-all", topology=_relabelled_graph(), horizon=1.0), "topology"),
    ("no twin", lambda: make_scenario("paper-sim-all", horizon=1.0).with_params(twin=False),
     "twin"),
    ("sparse", lambda: make_scenario("paper-sim-all", horizon=1.0).with_params(
        matrix="sparse"), "matrix"),
    ("lossy links", lambda: make_scenario("paper-sim-all", horizon=1.0).with_links(loss=0.2),
     "links"),
    ("noise", lambda: make_scenario("paper-sim-all", horizon=1.0).with_params(
        motion_noise=0.01), "noise"),
    ("another horizon", lambda: make_scenario("paper-sim-all", horizon=2.0), "timing"),
]


@pytest.mark.parametrize(("what", "build", "named"), OTHER_SIMULATORS,
                         ids=[w for w, _, _ in OTHER_SIMULATORS])
def test_restore_refuses_a_snapshot_of_another_simulator(what, build, named):
    # silently restoring would run a mixture of the two; a copy or a simulator built alike
    # (the same scenario and batch, another seed) is the same simulator
    sc = make_scenario("paper-sim-all", horizon=1.0).with_params(twin=True)
    sim = sc.make_simulator(num_envs=2, seed=0)
    snap = sim.snapshot()
    copy.deepcopy(sim).restore(snap)
    sc.make_simulator(num_envs=2, seed=7).restore(snap)
    other_sc = build()
    if what != "no twin":
        other_sc = other_sc.with_params(twin=True)
    other = other_sc.make_simulator(num_envs=2, seed=0)
    other.step(np.ones((2, other.n + 1), dtype=bool))
    before = other.snapshot()
    with pytest.raises(ValueError, match=f"snapshot taken from another simulator.*{named}"):
        other.restore(snap)
    with pytest.raises(ValueError, match="another simulator"):
        sim.restore(other.snapshot())
    np.testing.assert_array_equal(other.x, before.state["_pos"][1:].transpose(1, 0, 2))
    assert other.t[0] > 0   # refused before anything changed


def test_restore_refuses_a_snapshot_of_another_scenarios_env():
    env = gym.make("etc_envs/LeaderFollower-v0", scenario="stop-and-go", horizon=1.0)
    env.reset(seed=0)
    mine = make_scenario("paper-sim-all", horizon=1.0).make_simulator(num_envs=1, seed=0)
    with pytest.raises(ValueError, match="another simulator"):
        env.unwrapped.sim.restore(mine.snapshot())


@pytest.mark.parametrize("name", ["paper-sim-partial", "noisy-team", "lossy-delayed"])
def test_held_out_sets_are_nested(name):
    """Episode k of a seed is the same with 8 or 32 episodes, alone or stacked (CLI too)."""
    from etc_envs.experiments.metrics import evaluate, evaluate_many

    sc = (make_scenario("paper-sim-partial", horizon=1.0).with_links(
        loss=0.3, delay=2, delay_mode="random") if name == "lossy-delayed"
        else make_scenario(name, horizon=1.0))
    small = evaluate(sc, parse_policy("random:0.5"), episodes=8, seed=42)["per_episode"]
    large = evaluate(sc, parse_policy("random:0.5"), episodes=32, seed=42)["per_episode"]
    for key in ("comm_error", "mean_disagreement", "events_per_agent_per_s"):
        np.testing.assert_array_equal(small[key], large[key][:8], err_msg=key)
    assert len(set(large["comm_error"])) == 32      # the episodes differ from each other
    stacked = evaluate_many(sc, [parse_policy("etc"), parse_policy("random:0.5")],
                            episodes=3, seed=42)[1]
    np.testing.assert_allclose(stacked["comm_error"], small["comm_error"][:3], rtol=1e-12)


def test_cli_evaluations_with_8_and_32_episodes_share_their_first_8(capsys):
    runs = []
    for episodes in (8, 32):
        assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "etc",
                     "--episodes", str(episodes), "--horizon", "1", "--seed", "5",
                     "--json"]) == 0
        runs.append(json.loads(capsys.readouterr().out)["per_episode"]["comm_error"])
    assert runs[0] == runs[1][:8]


# ------------------------------------------------------------ the Python API's own errors
@pytest.mark.parametrize(("seed", "error", "match"), [
    (1.5, TypeError, "seed must be None, a non-negative integer"),
    ("3", TypeError, "got str"),
    (-1, ValueError, "non-negative integer, got -1"),
    ({"a": 1}, TypeError, "got dict"),
    (True, TypeError, "got bool"),
    ([None], TypeError, r"seed\[0\] must be a non-negative integer or a SeedSequence"),
    (np.random.default_rng(0), TypeError, "got Generator"),
    ([], ValueError, "empty list"),
])
def test_a_seed_that_is_not_one_is_our_error(seed, error, match):
    sc = make_scenario("paper-sim-all", horizon=0.1)
    with pytest.raises(error, match=match):
        sc.make_simulator(num_envs=1, seed=seed)
    sim = sc.make_simulator(num_envs=1, seed=0)
    with pytest.raises(error, match=match):
        sim.reset(seed=seed)


def test_make_scenario_names_what_it_accepts():
    with pytest.raises(TypeError, match="scenario name must be a string"):
        make_scenario(["paper-sim-all"])
    for topology in ("x", {"robots": 3}):
        with pytest.raises(TypeError, match="topology must be a Topology"):
            make_scenario("paper-sim-all", topology=topology)


def test_a_batch_that_cannot_fit_is_refused_before_allocating(monkeypatch):
    import etc_envs.checks

    monkeypatch.setattr(etc_envs.checks, "machine_memory", lambda: 16 * 2**30)  # any machine
    sc = make_scenario("paper-sim-all", horizon=0.1)
    with pytest.raises(ValueError, match="100,000,000 environments of 11 agents needs about"):
        sc.make_simulator(num_envs=10**8, seed=0)
    with pytest.raises(ValueError, match="delay of 1000000000 steps is longer than the episode"):
        sc.with_links(delay=10**9).make_simulator(num_envs=1, seed=0)
    with pytest.raises(ValueError, match="5000-step link delay needs about"):
        make_scenario("paper-sim-all").with_links(delay=5000).make_simulator(num_envs=10**4,
                                                                          seed=0)


def test_adapters_name_what_they_accept():
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv

    for tasks in (3, None, [], [3]):
        with pytest.raises(TypeError, match="tasks must be a TaskSpec, a Scenario"):
            TriggerVecEnv(tasks)
    env = parallel_env(scenario="paper-sim-all", horizon=0.1)
    env.reset(seed=0)
    for agent in ("bogus", 3, None):
        with pytest.raises(ValueError, match="unknown agent .*'leader_0'"):
            env.observation_space(agent)
        with pytest.raises(ValueError, match="unknown agent"):
            env.action_space(agent)
    assert env.observation_space("robot_1") is env.observation_spaces["robot_1"]


@pytest.mark.parametrize("item", ["=etc", "x=", " =etc"])
def test_benchmark_refuses_an_empty_policy_label_or_spec(item, tmp_path, capsys):
    assert main(["benchmark", "--out", str(tmp_path / "o"), "--policy", item, "--quick"]) == 2
    assert "non-empty label and spec" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize(("argv", "message"), [
    (["info", "--scenario", "random-dag", "--scenario-arg", "max_speed=1e308"], "in (0, 1e+06]"),
    (["info", "--scenario", "stop-and-go", "--scenario-arg", "max_speed=1e7"], "in (0, 1e+06]"),
    (["benchmark", "--out", "OUT", "--scenario", "paper-sim-all", "--limit-horizon", "1e9"],
     "--limit-horizon: 1e+09 s is longer than the episodes"),
    (["benchmark", "--out", "OUT", "--scenario", "paper-sim-all", "--limit-horizon", "1",
      "--limit-lookahead", "2"], "--limit-lookahead: 2 s is longer than the limit's"),
])
def test_absurd_settings_are_refused_not_accepted_silently(argv, message, tmp_path, capsys):
    argv = [str(tmp_path / "o") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())   # nothing left behind


def test_a_long_evaluation_says_so_before_it_starts(monkeypatch, capsys):
    import etc_envs.experiments.metrics as metrics

    seen = {}
    monkeypatch.setattr(metrics, "evaluate", lambda *a, **kw: seen.update(kw) or {"policy": "x"})
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "etc",
                 "--episodes", "1000000", "--horizon", "0.005", "--json"]) == 0
    err = capsys.readouterr().err
    assert "evaluating 1,000,000 episodes of 1 steps: about" in err and "--progress" in err
    assert seen["episodes"] == 1_000_000
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "etc",
                 "--episodes", "10", "--horizon", "0.005", "--json"]) == 0
    assert capsys.readouterr().err == ""

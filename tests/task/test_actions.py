"""Issue 16: the threshold action, the hold in every adapter, the coupling-aware observations,
policy zips that carry their action, hold and base rule."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from etc_envs import make_scenario
from etc_envs.actions import Action, ThresholdRule
from etc_envs.baselines import MixedThreshold, Predictive
from etc_envs.baselines.learned import LearnedTrigger, read_policy_meta
from etc_envs.envs import leader_follower_v0
from etc_envs.envs.gym_env import LeaderFollowerEnv, LeaderFollowerVectorEnv
from etc_envs.envs.sb3_vec_env import TriggerVecEnv
from etc_envs.experiments.metrics import evaluate
from etc_envs.observation import OBSERVATION_FEATURES, observe
from etc_envs.task import TaskSpec
from etc_envs.topology import Topology

BASES = [Predictive(0.05, leader=0.01), MixedThreshold(0.1, 0.03, leader=0.02)]


def _task(base, scenario="paper-sim-partial", horizon=2.0, **kw):
    return TaskSpec.from_kwargs(scenario, horizon=horizon, action="threshold",
                                base=base.rule(), price=1e-3, **kw)


# ------------------------------------------------------------------ action 0 is the base rule
@pytest.mark.parametrize("base", BASES, ids=lambda b: b.spec.split(":")[0])
def test_zero_action_reproduces_the_base_rule_over_whole_episodes(base):
    """Every step's send mask of action 0 equals the rule's own, to the last event."""
    task = _task(base)
    env = TriggerVecEnv(task, teams=3, seed=5)
    env.reset()
    sim = env.sims[0]
    twin = copy.deepcopy(sim)   # the same episodes, run by the rule itself
    zeros = np.zeros((env.num_envs, 1), np.float32)
    for _ in range(sim.num_steps - 1):   # the last step ends the episode (autoreset)
        want = base(twin)
        twin.step(want)
        env.step(zeros)
        assert np.array_equal(sim.events, twin.events)   # equal counts every step: equal masks
    assert twin.events.sum() > 10 * (sim.n + 1)   # the rule did broadcast, many times
    np.testing.assert_array_equal(sim.positions(), twin.positions())


def test_zero_action_is_the_base_rule_in_the_gymnasium_and_pettingzoo_adapters():
    base = BASES[0]
    task = _task(base, horizon=1.0)
    ref = evaluate(task.scenario, base, episodes=1, seed=0)   # only to know the rule sends
    assert ref["events_per_agent_per_s"] > 0
    gym_env = LeaderFollowerEnv(task)
    vec = LeaderFollowerVectorEnv(2, task)
    par = leader_follower_v0.parallel_env(task=task)
    for env in (gym_env, vec):
        assert env.action_space.shape[-1] == task.scenario.topology.n + 1
        assert env.action_space.dtype == np.float32
    gym_env.reset(seed=3)
    vec.reset(seed=3)
    par.reset(seed=3)
    rule_sims = [copy.deepcopy(e.sim) for e in (gym_env, vec, par)]
    n1 = task.scenario.topology.n + 1
    for _ in range(gym_env.sim.num_steps - 1):
        wants = [base(s) for s in rule_sims]
        for s, w in zip(rule_sims, wants, strict=True):
            s.step(w)
        gym_env.step(np.zeros(n1, np.float32))
        vec.step(np.zeros((2, n1), np.float32))
        par.step({a: np.zeros(1, np.float32) for a in par.agents})
    for env, s in zip((gym_env, vec, par), rule_sims, strict=True):
        assert np.array_equal(env.sim.events, s.events)
        assert s.events.sum() > 0


@pytest.mark.parametrize("base", BASES, ids=lambda b: b.spec.split(":")[0])
def test_an_action_scales_the_threshold_by_range_to_the_a(base):
    """a = ±1 is the rule with every threshold ×R^±1; a = 0.5 with ×√R (per agent)."""
    task = _task(base, horizon=1.0)
    sim = task.make_simulator(4, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(60):   # a state where errors are spread around the thresholds
        sim.step(rng.uniform(size=(4, sim.n + 1)) < 0.05)
    err = np.linalg.norm(sim.sampling_error(), axis=-1)
    thr = base.rule().thresholds(sim)
    a = rng.uniform(-1, 1, size=(4, sim.n + 1))
    assert np.array_equal(task.action.send_mask(sim, a), err >= thr * 4.0 ** a)
    for sign in (-1.0, 1.0):
        scaled = type(base)(*(p * 4.0 ** sign for p in _params(base)))
        assert np.array_equal(task.action.send_mask(sim, np.full((4, sim.n + 1), sign)),
                              scaled(sim))
    # out of range actions are clipped: the multiplier never leaves [1/R, R]
    assert np.array_equal(task.action.send_mask(sim, np.full((4, sim.n + 1), 7.0)),
                          task.action.send_mask(sim, np.ones((4, sim.n + 1))))


def _params(base):
    if isinstance(base, Predictive):
        return (base.delta, base.leader_delta)
    return (base.sigma, base.c0, base.leader_c0)   # (σ‖z‖ + c0)·R = σR‖z‖ + c0·R


def test_action_and_task_validation():
    with pytest.raises(ValueError, match="needs a base rule"):
        Action("threshold")
    with pytest.raises(ValueError, match="takes no base"):
        Action("binary", BASES[0].rule())
    with pytest.raises(ValueError, match="action kind"):
        Action("continuous")
    with pytest.raises(ValueError, match="range"):
        Action("threshold", BASES[0].rule(), 1.0)
    with pytest.raises(ValueError, match="hold"):
        TaskSpec.from_kwargs("paper-sim-all", hold="second_order")
    with pytest.raises(ValueError, match="0 \\(hold\\) or 1"):
        env = TriggerVecEnv("paper-sim-all", teams=1)
        env.reset()
        env.step(np.full(11, 0.5))
    with pytest.raises(ValueError, match="shares its action"):
        TriggerVecEnv([_task(BASES[0]), TaskSpec.from_kwargs("paper-sim-all", price=1e-3)])


def test_a_task_runs_on_its_base_rules_hold_unless_told():
    assert _task(BASES[0]).hold == "first_order" == _task(BASES[0]).scenario.hold
    assert _task(BASES[1]).hold == "zero"   # mixed: the scenario's own
    binary = TaskSpec.from_kwargs("paper-sim-all", hold="first_order")
    assert binary.scenario.hold == "first_order"
    env = TriggerVecEnv(binary, teams=1)
    assert env.sims[0].first_order


# ------------------------------------------------------------------ observations
def test_graph_features_on_a_chain_and_a_fork():
    # leader -> 1 -> 2 -> 3, and 1 -> 4 with weight 2
    w = np.zeros((4, 4))
    w[1, 0], w[2, 1], w[3, 0] = 1.0, 1.0, 2.0
    topo = Topology(w, [1, 0, 0, 0], alpha=3.0)
    sim = make_scenario("paper-sim-all", topology=topo, horizon=1.0).make_simulator(2, seed=0)
    obs = observe(sim)
    col = {name: k for k, name in enumerate(OBSERVATION_FEATURES)}
    np.testing.assert_allclose(obs[0, :, col["hops_to_leader"]] * 10, [0, 1, 2, 3, 2],
                               rtol=1e-6)
    np.testing.assert_allclose(obs[0, :, col["out_weight"]] * 10, [3, 3, 1, 0, 0], rtol=1e-6)


def test_message_ages_and_neighbour_rates_follow_the_broadcasts():
    w = np.zeros((3, 3))
    w[1, 0] = w[2, 0] = w[2, 1] = 1.0   # 2 hears 1 and 3 (index 0 and 1 of the robots)
    topo = Topology(w, [1, 1, 1], alpha=1.0)
    sim = make_scenario("paper-sim-all", topology=topo, horizon=1.0).make_simulator(1, seed=0)
    col = {name: k for k, name in enumerate(OBSERVATION_FEATURES)}
    # step 1: everybody sends; steps 2..10: only the leader and robot 1 (index 1)
    sim.step(np.ones((1, 4), bool))
    for _ in range(9):
        sim.step(np.array([[True, True, False, False]]))
    obs = observe(sim)[0]
    # ages count from the check a broadcast was made at: 1 step for the last step's.
    # robot 3 (row 3) hears the leader and robot 1 (1 step) and robot 2 (10 steps)
    assert obs[3, col["newest_message_age"]] == pytest.approx(1 / 100, rel=1e-5)
    assert obs[3, col["oldest_message_age"]] == pytest.approx(10 / 100, rel=1e-5)
    # robot 2 (row 2) hears the leader and robot 1: both sent every step
    assert obs[2, col["oldest_message_age"]] == pytest.approx(1 / 100, rel=1e-5)
    # rates so far: leader 10/10, robot 1 10/10, robot 2 1/10 -> robot 3 hears (1 + 1 + 0.1)/3
    assert obs[3, col["neighbour_rate"]] == pytest.approx(2.1 / 3, rel=1e-5)
    assert obs[0, col["oldest_message_age"]] == 0.0   # the leader hears nobody


def test_error_over_base_is_the_error_in_units_of_the_base_threshold():
    base = BASES[0]
    task = _task(base, horizon=1.0)
    sim = task.make_simulator(2, seed=0)
    for _ in range(30):
        sim.step(np.zeros((2, sim.n + 1), bool))
    obs = observe(sim, task.base)
    err = np.linalg.norm(sim.sampling_error(), axis=-1)
    k = OBSERVATION_FEATURES.index("error_over_base")
    want = np.minimum(err / base.rule().thresholds(sim), 10.0)
    np.testing.assert_allclose(obs[..., k], want, rtol=1e-5)


# ------------------------------------------------------------------ saved policies
def _threshold_model(tmp_path, base=BASES[0], scenario="paper-sim-partial"):
    import train
    from etc_envs.runs import save_model_atomic
    from etc_envs.training import build_model, policy_meta

    cfg = train.Config(scenarios=(scenario,), eval_scenarios=(scenario,), base=base.spec,
                       out=str(tmp_path), progress=False, n_steps=8, teams=1)
    tasks = [_task(base, scenario=scenario, horizon=1.0)]
    env = TriggerVecEnv(tasks, teams=1, seed=0)
    model = build_model(cfg, env, tmp_path)
    path = tmp_path / "m.zip"
    save_model_atomic(model, path, meta=policy_meta(cfg, 1e-3, tasks))
    return path


def test_an_untrained_threshold_policy_is_its_base_rule_and_carries_its_hold(tmp_path):
    path = _threshold_model(tmp_path)
    meta = read_policy_meta(path)
    assert meta["action"] == "threshold" and meta["hold"] == "first_order"
    assert meta["bases"] == {"paper-sim-partial": BASES[0].spec}
    policy = LearnedTrigger(path)   # loads without unpickling
    assert policy.continuous and policy.hold == "first_order"
    sc = make_scenario("paper-sim-partial", horizon=1.0)   # zero-order hold as given
    learned = evaluate(sc, policy, episodes=3, seed=7)
    rule = evaluate(sc, BASES[0], episodes=3, seed=7)
    for key in ("events_per_agent_per_s", "comm_error", "mean_disagreement"):
        assert learned[key] == rule[key], key


def test_a_threshold_policy_without_a_base_for_the_scenario_says_how_to_give_one(tmp_path):
    policy = LearnedTrigger(_threshold_model(tmp_path))
    with pytest.raises(ValueError, match="holds none for scenario 'noisy-team'"):
        evaluate(make_scenario("noisy-team", horizon=0.2), policy, episodes=1, seed=0)
    bound = policy.for_scenario(make_scenario("noisy-team"), fallback="predictive:0.1")
    assert bound.base == Predictive(0.1).rule() and bound.hold == "first_order"
    assert LearnedTrigger(_threshold_model(tmp_path), base="predictive:0.2").for_scenario(
        "noisy-team").base.level == 0.2


def test_dagger_into_a_threshold_action_learns_the_teachers_multiplier(tmp_path):
    """A teacher that is the base rule with every threshold ×2: the student's mean action
    should move from 0 towards log(2)/log(4) = 0.5 and reproduce most decisions."""
    import train
    from etc_envs.training import build_model, warm_start

    base = BASES[0]
    cfg = train.Config(scenarios=("paper-sim-partial",), eval_scenarios=("paper-sim-partial",),
                       base=base.spec, out=str(tmp_path), progress=False, n_steps=8)
    env = TriggerVecEnv([_task(base, horizon=2.0)], teams=2, seed=0)
    model = build_model(cfg, env, tmp_path)
    fit = warm_start(model, env, "predictive:0.1,leader=0.02", steps=200, seed=0, rounds=2)
    assert fit["accuracy"] > 0.97, fit
    obs = env.reset()
    mean = model.policy.predict(obs, deterministic=True)[0]
    assert 0.3 < float(np.median(mean)) < 0.7, float(np.median(mean))


def test_threshold_rules_of_the_baselines():
    assert Predictive(0.05).rule() == ThresholdRule(0.05, 0.05, 0.0, "first_order",
                                                    "predictive:0.05")
    rule = MixedThreshold(0.1, 0.03, leader=0.02).rule()
    assert (rule.level, rule.leader, rule.sigma, rule.hold) == (0.03, 0.02, 0.1, None)
    assert math.isclose(Action("threshold", rule, 9.0).multipliers(np.array(0.5)), 3.0)


def test_a_policy_zip_from_another_observation_table_is_refused(tmp_path):
    import json
    import zipfile

    path = _threshold_model(tmp_path)
    bad = tmp_path / "old.zip"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w") as dst:
        for name in src.namelist():
            raw = src.read(name)
            if name == "etc_envs.json":
                meta = json.loads(raw)
                meta["features"] = meta["features"][:12]
                raw = json.dumps(meta).encode()
            dst.writestr(name, raw)
    with pytest.raises(ValueError, match="another observation table"):
        LearnedTrigger(bad)


def test_the_command_line_binds_a_base_rule_and_the_hold(tmp_path, capsys):
    import json

    from etc_envs.cli import main

    path = str(_threshold_model(tmp_path))
    args = ["evaluate", "--policy", path, "--episodes", "2", "--horizon", "0.5", "--json"]
    assert main([*args, "--scenario", "paper-sim-partial"]) == 0
    got = json.loads(capsys.readouterr().out)
    want = evaluate(make_scenario("paper-sim-partial", horizon=0.5), BASES[0], episodes=2,
                    seed=0)
    assert got["events_total"] == want["events_total"] and got["hold"] == "first_order"
    assert main([*args, "--scenario", "noisy-team"]) == 2          # no rule for it: says so
    assert "holds none for scenario 'noisy-team'" in capsys.readouterr().err
    assert main([*args, "--scenario", "noisy-team", "--base", "predictive:0.02"]) == 0
    got = json.loads(capsys.readouterr().out)
    want = evaluate(make_scenario("noisy-team", horizon=0.5), Predictive(0.02), episodes=2,
                    seed=0)
    assert got["events_total"] == want["events_total"]
    assert main(["evaluate", "--policy", "etc", "--base", "predictive:0.1", "--episodes", "1",
                 "--horizon", "0.1"]) == 2


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("surface", ["send_mask", "gymnasium", "parallel", "vector"])
def test_a_non_finite_threshold_action_is_an_error_not_a_hold(surface, bad):
    # NaN compares false with everything, so a NaN threshold used to mean "hold"
    import gymnasium as gym

    import etc_envs  # noqa: F401 - registers the ids
    from etc_envs.envs import LeaderFollowerVectorEnv, parallel_env

    base, kw = BASES[0].rule(), dict(scenario="paper-sim-partial", horizon=0.2,
                                     action="threshold", hold="first_order")
    if surface == "send_mask":
        task = _task(BASES[0], horizon=0.2)
        sim = task.make_simulator(2)
        step = lambda a: task.action.send_mask(sim, a)  # noqa: E731
        shape = (2, sim.n + 1)
    elif surface == "gymnasium":
        env = gym.make("etc_envs/LeaderFollower-v0", base=base, **kw)
        env.reset(seed=0)
        step, shape = env.step, env.action_space.shape
    elif surface == "vector":
        env = LeaderFollowerVectorEnv(num_envs=2, base=base, **kw)
        env.reset(seed=0)
        step, shape = env.step, env.action_space.shape
    else:
        env = parallel_env(base=base, **kw)
        env.reset(seed=0)
        step = lambda a: env.step({ag: np.array([v], dtype=np.float32)  # noqa: E731
                                   for ag, v in zip(env.agents, a.ravel(), strict=True)})
        shape = (len(env.agents),)
    actions = np.zeros(shape, dtype=np.float32)
    step(actions)   # finite actions pass
    actions.flat[1] = bad
    with pytest.raises(ValueError, match="threshold actions must be finite"):
        step(actions)

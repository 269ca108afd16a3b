"""Tests for the PettingZoo, Gymnasium and vector adapters in etc_envs.envs."""

from __future__ import annotations

import doctest
import os
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from paths import ROOT as REPO
from pettingzoo.test import api_test, parallel_api_test

import etc_envs
from etc_envs.baselines import PaperETC
from etc_envs.envs import (
    LeaderFollowerEnv,
    LeaderFollowerParallelEnv,
    LeaderFollowerVectorEnv,
    env,
    parallel_env,
    raw_env,
)
from etc_envs.observation import OBS_DIM, OBSERVATION_FEATURES
from etc_envs.scenarios import SCENARIO_NAMES, make_scenario
from etc_envs.task import core_seed

GYM_IDS = sorted(i for i in gym.registry if i.startswith("etc_envs/"))
# 20 steps of the coarsest scenario dt (0.01 s), 40 of the paper simulation's (0.005 s)
HORIZON = 0.2


def rollout_parallel(pz_env: LeaderFollowerParallelEnv, seed: int, action_seed: int = 0):
    rng = np.random.default_rng(action_seed)
    trace = [pz_env.reset(seed=seed)]
    while pz_env.agents:
        actions = {a: int(rng.integers(2)) for a in pz_env.agents}
        trace.append(pz_env.step(actions))
    return trace


def rollout_gym(gym_env: gym.Env, seed: int, action_seed: int = 0):
    rng = np.random.default_rng(action_seed)
    trace = [gym_env.reset(seed=seed)]
    n1 = gym_env.observation_space.shape[0]
    truncated = False
    while not truncated:
        step = gym_env.step(rng.integers(0, 2, size=n1, dtype=np.int8))
        truncated = step[3]
        trace.append(step)
    return trace


# ------------------------------------------------------------------ PettingZoo
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_parallel_api(name):
    parallel_api_test(parallel_env(scenario=name, horizon=HORIZON), num_cycles=100)


@pytest.mark.filterwarnings("error:We recommend agents to be named")  # names are name_number
def test_aec_api():
    api_test(env(scenario="paper-experiment", horizon=HORIZON), num_cycles=100)
    aec = raw_env(scenario="random-dag", horizon=HORIZON, scenario_kwargs={"n": 3})
    aec.reset(seed=0)
    assert aec.possible_agents == ["leader_0", "robot_1", "robot_2", "robot_3"]


def test_parallel_agents_spaces_and_infos():
    pz_env = parallel_env(scenario="paper-sim-partial", horizon=0.02)
    assert pz_env.possible_agents == ["leader_0"] + [f"robot_{i}" for i in range(1, 11)]
    assert pz_env.metadata["name"] == "leader_follower_v0"
    assert pz_env.metadata["is_parallelizable"] is True
    assert pz_env.observation_space("robot_3").shape == (OBS_DIM,)
    assert pz_env.observation_space("robot_3").dtype == np.float32
    assert pz_env.action_space("leader_0") == gym.spaces.Discrete(2)
    obs, infos = pz_env.reset(seed=1)
    assert pz_env.agents == pz_env.possible_agents
    assert infos["robot_1"] == {"sent": False, "forced": False, "events": 0,
                                "disagreement": pytest.approx(float(pz_env.sim.disagreement()[0])),
                                "t": 0.0, "messages_sent": 0, "messages_dropped": 0,
                                "messages_delivered": 0, "diverged": False}
    assert pz_env.state() in pz_env.state_space
    steps = 0
    while pz_env.agents:
        actions = dict.fromkeys(pz_env.agents, 0) | {"robot_2": 1}
        obs, rewards, terms, truncs, infos = pz_env.step(actions)
        steps += 1
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos)
        assert not any(terms.values())
    assert steps == pz_env.sim.num_steps == 4
    assert all(truncs.values()) and pz_env.agents == []
    assert infos["robot_2"]["sent"] and infos["robot_2"]["events"] == 4
    assert infos["robot_1"]["events"] == 0 and not infos["leader_0"]["sent"]
    assert infos["leader_0"]["t"] == pytest.approx(0.02)
    assert infos["leader_0"]["disagreement"] == pytest.approx(float(pz_env.sim.disagreement()[0]))
    with pytest.raises(RuntimeError, match="reset"):
        pz_env.step({})


def test_parallel_action_validation():
    pz_env = parallel_env(scenario="paper-experiment", horizon=HORIZON)
    pz_env.reset(seed=0)
    with pytest.raises(ValueError, match="robot_3"):
        pz_env.step(dict.fromkeys(["leader_0", "robot_1", "robot_2", "robot_4"], 0))
    with pytest.raises(ValueError, match="robot_9"):
        pz_env.step(dict.fromkeys(pz_env.agents + ["robot_9"], 0))
    with pytest.raises(ValueError, match="0 .hold. or 1"):
        pz_env.step(dict.fromkeys(pz_env.agents, 2))


def test_parallel_determinism():
    a = rollout_parallel(parallel_env(scenario="random-dag", horizon=HORIZON), seed=7)
    b = rollout_parallel(parallel_env(scenario="random-dag", horizon=HORIZON), seed=7)
    assert data_equivalence(a, b, exact=True)
    c = parallel_env(scenario="random-dag", horizon=HORIZON).reset(seed=8)[0]
    assert not data_equivalence(a[0][0], c)


def test_parallel_reset_without_seed_continues_generator():
    pz_env = parallel_env(scenario="paper-sim-all", horizon=HORIZON)
    first = pz_env.reset(seed=3)[0]
    second = pz_env.reset()[0]
    assert not data_equivalence(first, second)
    assert data_equivalence(pz_env.reset(seed=3)[0], first, exact=True)
    assert data_equivalence(pz_env.reset()[0], second, exact=True)


def test_rewards_team_and_local():
    team = parallel_env(scenario="paper-sim-partial", horizon=HORIZON)
    local = parallel_env(scenario="paper-sim-partial", horizon=HORIZON, reward="local")
    team.reset(seed=2)
    local.reset(seed=2)
    actions = dict.fromkeys(team.agents, 0) | {"robot_4": 1}
    r_team = team.step(actions)[1]
    r_local = local.step(actions)[1]
    assert len(set(r_team.values())) == 1
    assert len(set(r_local.values())) > 1
    # the team reward is −‖δ‖dt/ℓ − λ·(broadcasts)/(n+1)
    sim = team.sim
    expected = -(float(sim.disagreement()[0]) * sim.dt / sim.length_scale + 0.01 / 11)
    assert r_team["leader_0"] == pytest.approx(expected)


@pytest.mark.parametrize("factory", [parallel_env, LeaderFollowerEnv, LeaderFollowerVectorEnv])
def test_constructor_validation(factory):
    with pytest.raises(ValueError, match="price"):
        factory(price=-0.1)
    with pytest.raises(TypeError, match="not_a_kwarg"):
        factory(not_a_kwarg=1)
    with pytest.raises(ValueError, match="unknown scenario"):
        factory(scenario="no-such-scenario")
    with pytest.raises(ValueError, match="render_mode"):
        factory(render_mode="ascii")
    with pytest.raises(ValueError, match="random-dag"):
        factory(scenario="random-dag", scenario_kwargs={"robots": 3})


def test_parallel_bad_reward_mode_and_scenario_object():
    with pytest.raises(ValueError, match="reward"):
        parallel_env(reward="selfish")
    scenario = make_scenario("random-dag", n=5)
    pz_env = parallel_env(scenario=scenario, horizon=HORIZON)
    assert pz_env.sim.n == 5 and pz_env.sim.horizon == HORIZON
    with pytest.raises(ValueError, match="scenario_kwargs"):
        parallel_env(scenario=scenario, scenario_kwargs={"n": 3})


@pytest.mark.parametrize("name", ["paper-experiment", "random-dag", "paper-sim-partial"])
def test_parallel_env_reproduces_core_with_paper_etc(name):
    seed, horizon = 11, 1.0
    policy = PaperETC()
    pz_env = parallel_env(scenario=name, horizon=horizon)
    pz_env.reset(seed=seed)
    while pz_env.agents:
        mask = policy(pz_env.sim)[0]
        actions = {a: int(s) for a, s in zip(pz_env.agents, mask, strict=True)}
        _, _, _, _, infos = pz_env.step(actions)
    # one seeding rule for every adapter: the core gets core_seed(seed)
    sim = make_scenario(name, horizon=horizon).make_simulator(1, seed=core_seed(seed))
    for _ in range(sim.num_steps):
        sim.step(policy(sim))
    np.testing.assert_array_equal(pz_env.sim.events, sim.events)
    assert [infos[a]["events"] for a in pz_env.possible_agents] == sim.events[0].tolist()
    assert sim.events.sum() > 0


@pytest.mark.parametrize("cls", [LeaderFollowerParallelEnv, LeaderFollowerEnv])
def test_docstring_spec(cls):
    for heading in ("Description", "Action Space", "Observation Space", "Rewards",
                    "Starting State", "Episode End", "Arguments", "Version History"):
        assert f"## {heading}" in cls.__doc__
    # it has an example (test_every_docstring_example_in_the_package_runs runs it)
    (test,) = doctest.DocTestFinder(recurse=False).find(cls, globs={})
    assert len(test.examples) >= 4


#: the command-line entry (importing it runs the CLI) and the deprecated aliases of
#: ``etc_envs.experiments.*`` (the same objects, doctested there)
_NOT_DOCTESTED = {"etc_envs.__main__"}


def test_every_docstring_example_in_the_package_runs():
    import importlib
    import pkgutil

    import etc_envs
    import etc_envs.baselines as baselines

    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    attempted = 0
    for pkg in (etc_envs, baselines):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name in _NOT_DOCTESTED:
                continue
            module = importlib.import_module(info.name)
            for test in finder.find(module, info.name):
                if test.examples:
                    res = runner.run(test, out=lambda text: None)
                    assert res.failed == 0, f"{test.name}: {res}"
                    attempted += res.attempted
    assert attempted >= 15, attempted


def test_observation_table_matches_core_features():
    doc = LeaderFollowerParallelEnv.__doc__
    rows = re.findall(r"^\s*\| (\d+)\s+\| (\w+)", doc, flags=re.MULTILINE)
    table = [(int(k), feature) for k, feature in rows if feature in OBSERVATION_FEATURES]
    assert table == list(enumerate(OBSERVATION_FEATURES))


# ------------------------------------------------------------------- Gymnasium
def test_registered_ids():
    assert "etc_envs/LeaderFollower-v0" in GYM_IDS
    import importlib

    importlib.reload(etc_envs)  # re-import must not re-register (gymnasium would warn)
    assert sorted(i for i in gym.registry if i.startswith("etc_envs/")) == GYM_IDS


@pytest.mark.filterwarnings("ignore:render_mode='human' needs")  # headless check_env
@pytest.mark.parametrize("env_id", GYM_IDS)
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_check_env(env_id, name):
    gym_env = gym.make(env_id, scenario=name, horizon=HORIZON)
    check_env(gym_env.unwrapped)
    gym_env.close()


def test_make_without_import_in_subprocess():
    code = ("import sys, gymnasium as gym\n"
            "assert 'etc_envs' not in sys.modules\n"
            "e = gym.make('etc_envs:etc_envs/LeaderFollower-v0', scenario='paper-sim-all', "
            "horizon=0.05)\n"
            "obs, info = e.reset(seed=0)\n"
            "assert obs.shape == (11, 18), obs.shape\n"
            "print('ok')\n")
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": path}, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_gym_env_step_contents():
    gym_env = LeaderFollowerEnv(scenario="paper-experiment", horizon=0.03, price=0.5)
    n1 = gym_env.sim.n + 1
    assert gym_env.action_space == gym.spaces.MultiBinary(n1)
    assert gym_env.observation_space.shape == (n1, OBS_DIM)
    obs, info = gym_env.reset(seed=0)
    assert set(info) == {"events", "disagreement", "sent", "forced", "t", "messages_sent",
                         "messages_dropped", "messages_delivered", "diverged"}
    action = np.zeros(n1, dtype=np.int8)
    action[0] = 1
    for k in range(3):
        obs, reward, terminated, truncated, info = gym_env.step(action)
        assert terminated is False and truncated is (k == 2)
    assert obs in gym_env.observation_space
    assert info["events"].tolist() == [3, 0, 0, 0, 0]
    assert info["sent"].tolist() == [True, False, False, False, False]
    sim = gym_env.sim
    expected = -(float(sim.disagreement()[0]) * sim.dt / sim.length_scale + 0.5 / n1)
    assert reward == pytest.approx(expected)
    with pytest.raises(ValueError, match="shape"):
        gym_env.step(np.zeros(n1 + 1, dtype=np.int8))


def test_gym_determinism():
    a = rollout_gym(gym.make("etc_envs/LeaderFollower-v0", scenario="random-dag",
                             horizon=HORIZON), seed=5)
    b = rollout_gym(LeaderFollowerEnv(scenario="random-dag", horizon=HORIZON), seed=5)
    assert data_equivalence(a, b, exact=True)
    c = LeaderFollowerEnv(scenario="random-dag", horizon=HORIZON).reset(seed=6)[0]
    assert not data_equivalence(a[0][0], c)


# ---------------------------------------------------------------------- vector
def test_make_vec_vector_entry_point():
    venv = gym.make_vec("etc_envs/LeaderFollower-v0", num_envs=4,
                        vectorization_mode="vector_entry_point", scenario="paper-sim-all",
                        horizon=HORIZON)
    assert isinstance(venv, LeaderFollowerVectorEnv)
    obs, infos = venv.reset(seed=0)
    assert obs.shape == (4, 11, OBS_DIM) and obs.dtype == np.float32
    assert obs in venv.observation_space
    venv.close()


def test_vector_spaces_and_step():
    venv = LeaderFollowerVectorEnv(3, scenario="paper-experiment", horizon=HORIZON)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert venv.single_action_space == gym.spaces.MultiBinary(5)
    assert venv.action_space == gym.vector.utils.batch_space(venv.single_action_space, 3)
    assert venv.observation_space.shape == (3, 5, OBS_DIM)
    obs, infos = venv.reset(seed=0)
    assert obs in venv.observation_space
    obs, rewards, terms, truncs, infos = venv.step(venv.action_space.sample())
    assert obs.shape == (3, 5, OBS_DIM) and obs.dtype == np.float32
    assert rewards.shape == (3,) and terms.shape == truncs.shape == (3,)
    assert terms.dtype == truncs.dtype == bool and not terms.any() and not truncs.any()
    assert infos["events"].shape == infos["sent"].shape == infos["forced"].shape == (3, 5)
    assert infos["disagreement"].shape == infos["t"].shape == (3,)
    assert infos["_events"].all()
    # distinct environments draw distinct initial states
    assert not np.array_equal(obs[0], obs[1])
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 5), dtype=np.int8))


def test_vector_determinism():
    def run(seed):
        venv = LeaderFollowerVectorEnv(3, scenario="random-dag", horizon=0.05)
        rng = np.random.default_rng(0)
        trace = [venv.reset(seed=seed)]
        for _ in range(8):  # crosses the horizon (5 steps) and the autoreset
            trace.append(venv.step(rng.integers(0, 2, size=(3, 7), dtype=np.int8)))
        return trace

    assert data_equivalence(run(4), run(4), exact=True)
    assert not data_equivalence(run(4)[0][0], run(5)[0][0])


def test_vector_env_matches_single_env_for_one_env():
    single = rollout_gym(LeaderFollowerEnv(scenario="paper-experiment", horizon=0.05), seed=9)
    venv = LeaderFollowerVectorEnv(1, scenario="paper-experiment", horizon=0.05)
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=9)
    np.testing.assert_array_equal(obs[0], single[0][0])
    for step in single[1:]:
        obs, rewards, _, truncs, infos = venv.step(rng.integers(0, 2, size=(1, 5), dtype=np.int8))
        np.testing.assert_array_equal(obs[0], step[0])
        assert rewards[0] == step[1] and truncs[0] == step[3]
        np.testing.assert_array_equal(infos["events"][0], step[4]["events"])


def test_vector_autoreset_next_step():
    venv = LeaderFollowerVectorEnv(3, scenario="random-dag", horizon=0.05)
    venv.reset(seed=1)
    # environment 0 is two steps into its episode ahead of the others
    venv.sim.steps[0] += 2
    ones = np.ones((3, 7), dtype=np.int8)
    for _ in range(2):
        _, _, _, truncs, _ = venv.step(ones)
        assert not truncs.any()
    obs, rewards, terms, truncs, infos = venv.step(ones)
    assert truncs.tolist() == [True, False, False]
    assert infos["events"][0].tolist() == [3] * 7
    # next step: env 0 is reset (action ignored, reward 0), the others keep going
    obs, rewards, terms, truncs, infos = venv.step(ones)
    assert rewards[0] == 0.0 and rewards[1] < 0 and rewards[2] < 0
    assert not truncs[0] and not terms.any()
    assert obs[0, :, 10].tolist() == [0.0] * 7         # time fraction of a fresh episode
    assert obs[0, :, 4].tolist() == [0.0] * 7          # nobody has broadcast since reset
    assert infos["t"][0] == 0.0 and infos["events"][0].sum() == 0
    assert not infos["sent"][0].any()
    assert infos["disagreement"][0] == pytest.approx(venv.sim.disagreement()[0])
    assert infos["t"][1] == pytest.approx(0.04)
    obs, rewards, terms, truncs, infos = venv.step(ones)
    assert truncs.tolist() == [False, True, True]
    assert infos["events"][0].tolist() == [1] * 7
    obs, rewards, _, truncs, _ = venv.step(ones)
    assert rewards[0] < 0 and rewards[1] == rewards[2] == 0.0 and not truncs.any()


def test_vector_env_accepts_a_seed_list_and_rejects_non_binary_actions():
    venv = LeaderFollowerVectorEnv(2, scenario="paper-sim-all", horizon=0.1)
    a, _ = venv.reset(seed=[3, 4])
    b, _ = venv.reset(seed=[3, 4])
    c, _ = venv.reset(seed=[3, 5])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    with pytest.raises(ValueError, match="seed list"):
        venv.reset(seed=[1])
    with pytest.raises(ValueError, match="0 \\(hold\\) or 1"):
        venv.step(np.full((2, 11), 0.4))
    env = LeaderFollowerEnv(scenario="paper-sim-all", horizon=0.1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="0 \\(hold\\) or 1"):
        env.step(np.full(11, -3))


def test_gymnasium_env_raises_when_stepped_past_its_horizon():
    import gymnasium as gym

    import etc_envs  # noqa: F401 - registers the ids

    env = gym.make("etc_envs/LeaderFollower-v0", scenario="paper-sim-all", horizon=0.02)
    env.reset(seed=0)
    truncated, steps = False, 0
    while not truncated:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        assert not terminated
    assert steps == 4   # 0.02 s at 5 ms
    with pytest.raises(RuntimeError, match="episode is over"):
        env.unwrapped.step(env.action_space.sample())

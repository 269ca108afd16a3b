"""Valid inputs that diverge: flagged per environment, episodes end, JSON stays valid.

Also: the core accepts only 0/1 send masks (issue 9, items 4 and 5).
"""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest

from etc_envs.baselines.spec import parse_policy
from etc_envs.cli import main
from etc_envs.envs.gym_env import LeaderFollowerEnv, LeaderFollowerVectorEnv
from etc_envs.envs.leader_follower_v0 import parallel_env
from etc_envs.envs.sb3_vec_env import TriggerVecEnv
from etc_envs.experiments.metrics import evaluate
from etc_envs.scenarios import make_scenario
from etc_envs.topology import Topology

HEAVY = Topology.from_dict({"robots": 3, "edges": [[1, 2, 1000.0], [2, 3, 1000.0],
                                                   [1, 3, 1000.0]],
                            "alpha": 2.0, "leader_links": [1]})


def _diverging():
    """Scenarios the issue found to crash or go NaN silently."""
    return {
        "weights-1000": make_scenario("paper-sim-all", topology=HEAVY, horizon=2.0),
        "noise-1e300": make_scenario("paper-sim-all", horizon=1.0).with_robot(
            control_period=0.005, position_noise=1e300),
        "randomized-weights-1e12": make_scenario(
            "random-dag", n=6, horizon=2.0, randomize={"weights": (1e11, 1e12)}),
    }


def test_a_speed_that_would_overflow_is_refused_not_run():
    # max_speed=1e200 used to run to NaN (it was one of the diverging cases below)
    with pytest.raises(ValueError, match=r"max_speed must be finite and in \(0, 1e\+06\]"):
        make_scenario("random-dag", max_speed=1e200, horizon=2.0)


@pytest.mark.parametrize("name", list(_diverging()))
def test_evaluate_reports_diverged_episodes_and_valid_json(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")   # not a single floating-point warning escapes
        res = evaluate(_diverging()[name], parse_policy("etc"), episodes=2, seed=0)
    if name == "noise-1e300":
        # the robot's speed limits keep the true state bounded: garbage, not divergence;
        # the commanded speeds are not finite, so there is no bound to violate
        assert res["diverged_episodes"] == 0 and res["bound_violations"] == 0
        assert res["finite"]
    else:
        assert res["diverged_episodes"] == 2
        assert res["ci95"]["comm_error"] is None
        # one rule: a figure that is not a number is None and named in non_finite
        raw = float(np.mean(res["per_episode"]["comm_error"]))
        assert (res["comm_error"] is None) == (not np.isfinite(raw))
        assert ("comm_error" in res["non_finite"]) == (not np.isfinite(raw))
        assert all(res[k] is None for k in res["non_finite"]) and res["non_finite"]
    assert all(v is None or not isinstance(v, float) or np.isfinite(v) for v in res.values())
    from etc_envs.checks import json_text

    json.loads(json_text(res))   # strict JSON (no NaN / Infinity)


def test_cli_evaluate_of_a_diverging_run_exits_0_with_json(capsys, tmp_path):
    path = tmp_path / "heavy.json"
    path.write_text(json.dumps(HEAVY.to_dict()))
    rc = main(["evaluate", "--scenario", "paper-sim-all", "--topology", str(path),
               "--policy", "etc", "--episodes", "2", "--horizon", "2", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""
    data = json.loads(out)
    assert data["diverged_episodes"] == 2 and data["finite"] is False
    rc = main(["evaluate", "--scenario", "paper-sim-partial", "--policy", "periodic:0.5",
               "--horizon", "60", "--episodes", "1", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0 and err == "" and json.loads(out)["diverged_episodes"] == 1


def test_pettingzoo_env_terminates_a_diverged_team_with_finite_observations():
    env = parallel_env(scenario="paper-sim-all", topology=HEAVY, horizon=5.0)
    obs, _ = env.reset(seed=0)
    steps = 0
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(dict.fromkeys(env.agents, 1))
        steps += 1
        for agent in obs:
            assert np.isfinite(obs[agent]).all() and np.isfinite(rewards[agent])
    assert all(terms.values()) and not any(truncs.values())
    assert all(info["diverged"] for info in infos.values())
    assert steps < 5.0 / 0.005   # it ended before the horizon


def test_gym_envs_terminate_a_diverged_team():
    env = LeaderFollowerEnv(scenario="paper-sim-all", topology=HEAVY, horizon=5.0)
    env.reset(seed=0)
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(np.ones(4, dtype=np.int8))
        assert np.isfinite(obs).all() and np.isfinite(reward)
    assert terminated and not truncated and info["diverged"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.ones(4, dtype=np.int8))
    venv = LeaderFollowerVectorEnv(2, scenario="paper-sim-all", topology=HEAVY, horizon=5.0)
    venv.reset(seed=0)
    for _ in range(400):
        obs, rewards, terms, truncs, infos = venv.step(np.ones((2, 4), dtype=np.int8))
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
        if terms.any():
            break
    assert terms.all() and infos["diverged"].all()
    obs, rewards, terms, truncs, infos = venv.step(np.ones((2, 4), dtype=np.int8))
    assert not terms.any() and not infos["diverged"].any()   # autoreset (next step)


def test_sb3_vecenv_ends_a_diverged_team_as_a_termination():
    venv = TriggerVecEnv([make_scenario("paper-sim-all", topology=HEAVY, horizon=5.0)],
                         teams=2, seed=0)
    venv.reset()
    for _ in range(400):
        obs, rewards, dones, infos = venv.step(np.ones(venv.num_envs, dtype=np.int64))
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
        if dones.any():
            break
    assert dones.all()
    assert all(info["diverged"] and info["TimeLimit.truncated"] is False for info in infos)
    assert all(np.isfinite(info["terminal_observation"]).all() for info in infos)


@pytest.mark.parametrize("mask", [
    np.full((1, 11), 2), np.full((1, 11), -1), np.full((1, 11), 0.5), np.full((1, 11), np.nan),
    np.ones((1, 11), dtype=complex), np.full((1, 11), np.inf), np.full((1, 11), "1"),
], ids=["two", "minus-one", "half", "nan", "complex", "inf", "string"])
def test_core_rejects_masks_that_are_not_0_1(mask):
    sim = make_scenario("paper-sim-all", horizon=0.1).make_simulator(1, seed=0)
    with pytest.raises(ValueError, match="send mask"):
        sim.step(mask)


def test_core_accepts_bool_and_0_1_integers():
    sim = make_scenario("paper-sim-all", horizon=0.1).make_simulator(1, seed=0)
    for mask in (np.ones((1, 11), bool), np.ones((1, 11), np.int8), np.zeros((1, 11), np.uint8),
                 np.eye(1, 11, dtype=np.int64), np.eye(1, 11, k=2, dtype=np.float32),
                 np.zeros((1, 11))):   # 0.0 / 1.0 floats too: what a policy often outputs
        sim.step(mask)
    assert sim.events.sum() == 11 + 11 + 0 + 1 + 1
    assert sim.events[0, 0] == 3 and sim.events[0, 2] == 3


def test_spec_max_episode_steps_is_the_horizon():
    env = gym.make("etc_envs/LeaderFollower-v0", scenario="paper-experiment", horizon=0.05)
    assert env.spec.max_episode_steps == 5
    wrapped = gym.wrappers.TimeAwareObservation(env)
    obs, _ = wrapped.reset(seed=0)
    assert obs.shape == (5 * 18 + 1,)


def test_flag_divergence_is_sticky_and_says_whether_it_flagged():
    from etc_envs.sim.episode import EpisodeStats

    stats = EpisodeStats.zeros(5, 3)
    limit = 10.0
    fine = np.array([0.0, 1.0, limit, 9.9, 5.0])   # at the limit is not beyond it
    assert stats.flag_divergence(fine, limit) is False
    assert not stats.diverged.any()
    assert stats.flag_divergence(np.array([0.0, np.nextafter(limit, np.inf), np.nan, np.inf,
                                           1.0]), limit) is True
    np.testing.assert_array_equal(stats.diverged, [False, True, True, True, False])
    # sticky: a later finite value does not clear the flag, nor does another one's; only
    # reset does
    assert stats.flag_divergence(fine, limit) is False
    np.testing.assert_array_equal(stats.diverged, [False, True, True, True, False])
    assert stats.flag_divergence(np.array([0.0, 1.0, 1.0, 1.0, np.inf]), limit) is True
    np.testing.assert_array_equal(stats.diverged, [False, True, True, True, True])
    stats.reset(np.array([1, 2]))
    np.testing.assert_array_equal(stats.diverged, [False, False, False, True, True])
    assert stats.events.dtype == np.int64 and stats.forced_events.dtype == np.int64

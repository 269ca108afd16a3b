"""Every RL library's vector API: TorchRL, Gymnasium's recorders and seeding, SB3, PettingZoo.

Needs the ``interop`` extra (TorchRL) and moviepy (``train`` extra); the README's test
install covers both, so nothing here is skipped in CI.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import etc_envs  # noqa: F401  (registers the ids)
from etc_envs.envs import leader_follower_v0
from etc_envs.envs.gym_env import LeaderFollowerVectorEnv
from etc_envs.envs.sb3_vec_env import TriggerVecEnv
from etc_envs.observation import OBS_DIM
from etc_envs.scenarios import make_scenario

ID = "etc_envs/LeaderFollower-v0"
KW = {"scenario": "paper-experiment", "horizon": 0.05}   # 5 steps, 5 agents


def _native(num_envs=3, **kw):
    return gym.make_vec(ID, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        **{**KW, **kw})


# ------------------------------------------------------------------ TorchRL (item 9)
@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_torchrl_gym_wrapper_on_the_native_vector_env(mode):
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    venv = _native(autoreset_mode=mode)
    assert venv.metadata["autoreset_mode"] == mode
    env = GymWrapper(venv)
    check_env_specs(env)
    td = env.rollout(12, break_when_any_done=False)   # past the 5-step horizon: resets
    assert td.batch_size == (3, 12)
    assert bool(td["next", "truncated"].any())


def test_torchrl_pettingzoo_wrapper_on_the_parallel_env():
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(leader_follower_v0.parallel_env(**KW), use_mask=True)
    check_env_specs(env)
    assert env.rollout(5).batch_size == (5,)


def test_autoreset_modes_by_name_and_bad_mode():
    assert LeaderFollowerVectorEnv(2, autoreset_mode="SameStep", **KW).autoreset_mode \
        == AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match="autoreset_mode"):
        LeaderFollowerVectorEnv(2, autoreset_mode="sometimes", **KW)


def test_same_step_autoreset_returns_final_observations():
    venv = LeaderFollowerVectorEnv(2, autoreset_mode=AutoresetMode.SAME_STEP, **KW)
    venv.reset(seed=0)
    ones = np.ones((2, 5), dtype=np.int8)
    for _ in range(4):
        _, _, _, truncs, infos = venv.step(ones)
        assert not truncs.any() and "final_obs" not in infos
    obs, _, terms, truncs, infos = venv.step(ones)
    assert truncs.all() and not terms.any()
    assert infos["_final_obs"].all() and infos["final_obs"][0].shape == (5, OBS_DIM)
    assert infos["final_info"]["t"] == pytest.approx([0.05, 0.05])
    # the returned observation is the reset one (time feature back at 0), the final one not
    np.testing.assert_array_equal(obs[:, :, 10], 0.0)
    assert infos["final_obs"][0][0, 10] == pytest.approx(1.0)
    assert (infos["t"] == 0).all()


def test_disabled_autoreset_needs_reset_mask():
    venv = LeaderFollowerVectorEnv(2, autoreset_mode=AutoresetMode.DISABLED, **KW)
    venv.reset(seed=0)
    for _ in range(5):
        _, _, _, truncs, _ = venv.step(np.zeros((2, 5), dtype=np.int8))
    assert truncs.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(np.zeros((2, 5), dtype=np.int8))
    obs, infos = venv.reset(options={"reset_mask": np.array([True, False])})
    assert infos["t"][0] == 0.0
    with pytest.raises(RuntimeError, match=r"\[1\]"):   # env 1 still ended
        venv.step(np.zeros((2, 5), dtype=np.int8))
    for bad in ({"reset_mask": np.array([1, 0])}, {"reset_mask": np.zeros(2, bool)},
                {"reset_mask": np.ones(3, bool)}, {"other": 1}):
        with pytest.raises(ValueError):
            venv.reset(options=bad)


# ------------------------------------------------------------------ seeding (item 11)
def _episode(venv, seed, steps=5):
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [obs.copy()]
    for _ in range(steps):
        obs, rewards, *_ = venv.step(rng.integers(0, 2, size=venv.action_space.shape))
        out += [obs.copy(), rewards.copy()]
    return out


@pytest.mark.parametrize("kw", [KW, {"scenario": "random-dag", "horizon": 0.2},
                                {"scenario": "noisy-team", "horizon": 0.05}],
                         ids=["experiment", "random-dag", "noisy-team"])
def test_native_seeding_matches_sync_and_async(kw):
    native = gym.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point", **kw)
    sync = gym.make_vec(ID, num_envs=3, vectorization_mode="sync", **kw)
    a, b = _episode(native, 7), _episode(sync, 7)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-6)   # float32 observations
    # sub-env i is gym.make(...).reset(seed=7 + i)
    single = gym.make(ID, **kw)
    obs, _ = single.reset(seed=8)
    np.testing.assert_array_equal(obs, a[0][1])
    # a list of seeds: one per sub-env
    c = _episode(native, [8, 9, 10])
    np.testing.assert_array_equal(c[0][0], a[0][1])


def test_async_mode_agrees_too():
    native = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", **KW)
    asyn = gym.make_vec(ID, num_envs=2, vectorization_mode="async", **KW)
    try:
        np.testing.assert_array_equal(native.reset(seed=3)[0], asyn.reset(seed=3)[0])
    finally:
        asyn.close()


def test_seeds_must_be_integers():
    venv = LeaderFollowerVectorEnv(2, **KW)
    for bad in (True, 1.5, "3", [1, 2, 3], [True, 1], -1):
        with pytest.raises(ValueError):
            venv.reset(seed=bad)
    for bad in (2.7, "3", True, 0):
        with pytest.raises(ValueError, match="num_envs"):
            LeaderFollowerVectorEnv(bad, **KW)
    with pytest.raises(ValueError):
        leader_follower_v0.parallel_env(**KW).reset(seed=True)
    with pytest.raises(ValueError):
        gym.make(ID, **KW).reset(seed=True)


# ------------------------------------------------------------------ video (item 10)
def test_gymnasium_records_video_of_the_native_vector_env(tmp_path):
    from gymnasium.wrappers.vector import RecordVideo

    venv = _native(num_envs=2, render_mode="rgb_array")
    venv = RecordVideo(venv, str(tmp_path), episode_trigger=lambda k: True, fps=10)
    venv.reset(seed=0)
    for _ in range(6):
        venv.step(venv.action_space.sample())
    venv.close()
    assert list(tmp_path.glob("*.mp4"))


def test_sb3_records_video_of_the_trigger_vec_env(tmp_path):
    from stable_baselines3.common.vec_env import VecVideoRecorder

    base = TriggerVecEnv([make_scenario("paper-experiment", horizon=0.05)], teams=2, seed=0,
                         render_mode="rgb_array")
    frame = base.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert len(base.get_images()) == 2
    venv = VecVideoRecorder(base, str(tmp_path), record_video_trigger=lambda k: k == 0,
                            video_length=4)
    venv.reset()
    for _ in range(6):
        venv.step(np.zeros(venv.num_envs, dtype=np.int64))
    venv.close()
    assert list(tmp_path.glob("*.mp4"))


# ------------------------------------------------------------------ PettingZoo (item 12)
def test_pettingzoo_max_cycles_test_passes():
    from pettingzoo.test import max_cycles_test

    max_cycles_test(leader_follower_v0)


def test_max_cycles_truncates_and_info_t_counts_steps():
    env = leader_follower_v0.parallel_env(scenario="paper-sim-all", max_cycles=7)
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, _, truncs, infos = env.step(dict.fromkeys(env.agents, 0))
        steps += 1
    assert steps == 7 and all(truncs.values())
    assert infos["leader_0"]["t"] == 7 * 0.005   # steps · dt, not an accumulated sum
    with pytest.raises(ValueError, match="max_cycles"):
        leader_follower_v0.parallel_env(max_cycles=0)

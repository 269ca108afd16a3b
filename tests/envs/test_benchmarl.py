"""The BenchMARL task (etc_envs.integrations.benchmarl): tiny MAPPO and IPPO runs on CPU.

Needs the ``benchmarl`` extra, which pins a TorchRL that the ``interop`` extra's does not
allow, so it has its own venv and CI script (``.ci/benchmarl``). Without benchmarl the file
is skipped, unless ``ETC_ENVS_REQUIRE_BENCHMARL=1`` (set by ``.ci/benchmarl``): then a
missing benchmarl fails the run instead of skipping it.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys

import pytest

# first: it imports without benchmarl, and with a TorchRL newer than BenchMARL 1.5.2 knows it
# aliases the collector BenchMARL imports, so `import benchmarl` below then works too
import etc_envs.integrations.benchmarl  # noqa: F401, I001

if os.environ.get("ETC_ENVS_REQUIRE_BENCHMARL") == "1":
    import benchmarl  # noqa: F401  (ImportError: the run fails, nothing is skipped)
else:
    pytest.importorskip("benchmarl")

import torch  # noqa: E402

from etc_envs.envs import leader_follower_v0  # noqa: E402
from etc_envs.integrations.benchmarl import (  # noqa: E402
    SHARED_GROUP,
    LeaderFollowerClass,
    LeaderFollowerTask,
    leader_follower_task,
    make_experiment,
)
from etc_envs.observation import OBS_DIM  # noqa: E402

KW = {"scenario": "paper-experiment", "horizon": 0.05}   # 5 steps, 5 agents
AGENTS = leader_follower_v0.parallel_env(**KW).possible_agents
TINY = {"max_frames": 200, "frames_per_batch": 100, "n_envs": 2, "minibatch_size": 50,
        "minibatch_iters": 2, "hidden": (16, 16)}


@pytest.fixture(autouse=True)
def _one_thread():
    # tiny networks: a second intra-op thread only contends on a small shared machine
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _snapshot(exp, group):
    return {name: [p.detach().clone() for p in params]
            for name, params in exp.algorithm.get_parameters(group).items()}


def _changed(before, after):
    return any(not torch.equal(a, b.detach()) for a, b in zip(before, after, strict=True))


@pytest.mark.parametrize(("algorithm", "critic_in"), [
    ("mappo", ["state"]),                       # centralised critic on the global state
    ("ippo", [(SHARED_GROUP, "observation")]),  # each agent's critic on its own observation
])
def test_tiny_run_trains_one_shared_policy(tmp_path, algorithm, critic_in):
    exp = make_experiment(algorithm, **KW, seed=0, save_folder=tmp_path, **TINY)
    assert exp.group_map == {SHARED_GROUP: AGENTS}      # one group: every agent, leader too
    assert len(AGENTS) == 5 and AGENTS[0].startswith("leader")
    assert exp.config.share_policy_params and not exp.continuous_actions
    assert exp.max_steps == 5
    assert exp.losses[SHARED_GROUP].critic_network.in_keys == critic_in
    assert exp.folder_name.parent == tmp_path
    before = _snapshot(exp, SHARED_GROUP)

    exp.run()

    assert exp.n_iters_performed == 2 and exp.total_frames == 200
    after = exp.algorithm.get_parameters(SHARED_GROUP)
    assert set(after) == {"loss_objective", "loss_critic"}
    for name, params in after.items():
        assert _changed(before[name], params), f"{name} parameters did not change"
    td = exp.policy(exp.test_env.reset())
    action = td[SHARED_GROUP, "action"]
    assert action.shape == (len(AGENTS),) and set(action.tolist()) <= {0, 1}


def test_by_prefix_group_map_trains_a_leader_and_a_robot_policy(tmp_path):
    exp = make_experiment("mappo", **KW, group_map="by_prefix", save_folder=tmp_path,
                          **{**TINY, "max_frames": 100})
    prefix = AGENTS[0].rsplit("_", 1)[0]
    assert exp.group_map == {prefix: AGENTS[:1], "robot": AGENTS[1:]}
    leader_before = _snapshot(exp, prefix)["loss_objective"]
    exp.run()
    assert exp.n_iters_performed == 1 and exp.total_frames == 100
    assert _changed(leader_before, exp.algorithm.get_parameters(prefix)["loss_objective"])
    td = exp.policy(exp.test_env.reset())
    assert td[prefix, "action"].shape == (1,) and td["robot", "action"].shape == (4,)


def test_task_specs_follow_the_env():
    task = leader_follower_task(**KW)
    assert task.config == {"group_map": "all_in_one", **KW}
    assert task.supports_discrete_actions() and not task.supports_continuous_actions()
    env = task.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")()
    assert task.group_map(env) == {SHARED_GROUP: AGENTS}
    assert task.observation_spec(env)[SHARED_GROUP, "observation"].shape == (5, OBS_DIM)
    assert task.state_spec(env)["state"].shape == (5 * OBS_DIM,)
    assert task.action_spec(env)[SHARED_GROUP, "action"].space.n == 2
    assert task.action_mask_spec(env) is None
    assert set(task.info_spec(env)[SHARED_GROUP, "info"].keys()) >= {"sent", "disagreement"}
    assert task.max_steps(env) == 5 and not task.has_render(env)
    assert env.rollout(12, break_when_any_done=False).batch_size == (12,)   # resets at 5
    per_agent = leader_follower_task("per_agent", **KW)
    assert per_agent.group_map(per_agent.get_env_fun(1, False, 0, "cpu")()) \
        == {a: [a] for a in AGENTS}
    assert leader_follower_task(**KW, max_cycles=3).max_steps(env) == 3


def test_task_enum_yaml_and_pickling(tmp_path):
    default = LeaderFollowerTask.LEADER_FOLLOWER.get_task()
    assert isinstance(default, LeaderFollowerClass)
    assert default.config == {"group_map": "all_in_one", "scenario": "paper-experiment"}
    path = tmp_path / "task.yaml"
    path.write_text("defaults:\n  - _self_\nhorizon: 0.05\ngroup_map: by_prefix\n")
    task = LeaderFollowerTask.LEADER_FOLLOWER.get_from_yaml(str(path))
    assert task.config == {"group_map": "by_prefix", "scenario": "paper-experiment",
                           "horizon": 0.05}
    assert pickle.loads(pickle.dumps(task)) == task          # BenchMARL pickles its task


def test_bad_names_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="group_map"):
        leader_follower_task("by_name", **KW)
    with pytest.raises(ValueError, match="algorithm"):
        make_experiment("ppo", save_folder=tmp_path)
    with pytest.raises(ValueError, match="no field"):
        make_experiment("mappo", save_folder=tmp_path, n_epochs=3)


def test_import_etc_envs_does_not_import_benchmarl():
    code = ("import sys, etc_envs, etc_envs.envs, etc_envs.integrations; "
            "sys.exit('benchmarl' in sys.modules or 'torchrl' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_without_the_extra_the_module_imports_and_explains():
    # sys.modules[name] = None makes `import benchmarl` raise ImportError, as if not installed
    code = ("import sys; sys.modules['benchmarl'] = None\n"
            "import etc_envs.integrations.benchmarl as m\n"
            "assert m.SHARED_GROUP == 'agents'\n"
            "try:\n    m.make_experiment()\nexcept ImportError as e:\n"
            "    sys.exit(0 if 'benchmarl extra' in str(e) else 2)\n"
            "sys.exit(3)\n")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_threshold_action_trains_a_continuous_policy(tmp_path):
    from etc_envs.baselines import Predictive

    env_kwargs = {"action": "threshold", "base": Predictive(0.5).rule()}
    task = leader_follower_task(**KW, **env_kwargs)
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    exp = make_experiment("mappo", **KW, env_kwargs=env_kwargs, save_folder=tmp_path,
                          **{**TINY, "max_frames": 100})
    assert exp.continuous_actions
    exp.run()
    assert exp.total_frames == 100
    action = exp.policy(exp.test_env.reset())[SHARED_GROUP, "action"]
    assert action.shape == (len(AGENTS), 1) and bool((action.abs() <= 1).all())

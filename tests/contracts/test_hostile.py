"""Hostile inputs and API corners a tester found getting through (issue 17), one test each.

Each user error on the command line is one line ``etc-envs: error: ...`` and exit status 2,
before any work and with nothing half-written; in Python, a ``ValueError`` (or the
``RuntimeError`` of a step after the end) that names the problem.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from paths import ROOT
from zips import rewrite_zip

import etc_envs  # noqa: F401  (registers the ids)
from etc_envs.baselines import learned
from etc_envs.baselines.learned import PRETRAINED, load_model, pretrained_policies
from etc_envs.baselines.spec import parse_policy
from etc_envs.cli import main
from etc_envs.envs import leader_follower_v0
from etc_envs.envs.sb3_vec_env import TriggerVecEnv, evaluate_teams
from etc_envs.scenarios import make_scenario

ID = "etc_envs/LeaderFollower-v0"


def _one_line_error(capsys: pytest.CaptureFixture[str], rc: int) -> str:
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("etc-envs: error: "), err[-2000:]
    return lines[0]


# ------------------------------------------------------------------ policy files
def _bomb(path: Path, size: int) -> Path:
    """A policy zip whose ``data`` entry expands to ``size`` bytes of zeros (a zip bomb)."""
    with zipfile.ZipFile(PRETRAINED) as src, zipfile.ZipFile(
            path, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as dst:
        for info in src.infolist():
            if info.filename != "data":
                dst.writestr(info, src.read(info.filename))
        with dst.open("data", "w", force_zip64=True) as fh:
            chunk = b"\0" * 2**20
            for _ in range(size // 2**20):
                fh.write(chunk)
    return path


def test_a_zip_bomb_is_refused_from_its_directory_without_inflating(tmp_path, monkeypatch):
    monkeypatch.setattr(learned, "MAX_MEMBER_BYTES", 4 * 2**20)   # the cap made small
    bomb = _bomb(tmp_path / "bomb.zip", 8 * 2**20)
    assert bomb.stat().st_size < 2**16            # 8 MiB of zeros compress to a few KiB
    read = []
    monkeypatch.setattr(zipfile.ZipFile, "read", lambda *a, **k: read.append(a) or b"")
    for reader in (load_model, learned.read_model_data, learned.read_policy_meta):
        with pytest.raises(ValueError, match="zip member 'data' expands to 8 MiB"):
            reader(bomb)
    assert read == []                              # nothing was decompressed
    monkeypatch.undo()
    monkeypatch.setattr(learned, "MAX_MEMBER_BYTES", 64 * 2**20)
    monkeypatch.setattr(learned, "MAX_UNZIPPED_BYTES", 4 * 2**20)   # the total is capped too
    with pytest.raises(ValueError, match="the zip expands to 8 MiB"):
        load_model(bomb)


def test_the_default_caps_refuse_a_3_gib_data_entry(tmp_path, capsys):
    # the tester's bomb: a `data` entry declaring 3 GiB; the directory alone refuses it
    with zipfile.ZipFile(PRETRAINED) as src:
        infos = {i.filename: i for i in src.infolist()}
    assert all(i.file_size < learned.MAX_MEMBER_BYTES for i in infos.values())
    assert learned.MAX_MEMBER_BYTES < 3 * 2**30 and learned.MAX_UNZIPPED_BYTES < 3 * 2**30
    rc = main(["evaluate", "--scenario", "paper-sim-all", "--episodes", "1",
               "--policy", str(_bomb(tmp_path / "b.zip", learned.MAX_MEMBER_BYTES + 2**20))])
    assert "expands to 257 MiB" in _one_line_error(capsys, rc)


@pytest.mark.parametrize("kind", ["fifo", "directory", "device"])
def test_a_policy_that_is_not_a_regular_file_is_refused_without_blocking(
        tmp_path, capsys, kind):
    if kind == "fifo":
        path = tmp_path / "policy.zip"
        os.mkfifo(path)            # opening it for reading would wait for a writer forever
    elif kind == "directory":
        path = tmp_path / "policy.zip"
        path.mkdir()
    else:
        path = Path("/dev/zero.zip") if Path("/dev/zero.zip").exists() else Path("/dev/zero")
    rc = main(["evaluate", "--scenario", "paper-sim-all", "--episodes", "1",
               "--policy", f"{path}" if kind != "device" else "/dev/null/x.zip"])
    line = _one_line_error(capsys, rc)
    if kind != "device":
        assert "not a regular file" in line
    with pytest.raises(ValueError, match="not a regular file"):
        learned.read_policy_zip("/dev/zero")


def _nan_weights(tmp_path: Path) -> Path:
    import torch

    def poison(state: dict) -> None:
        first = next(iter(state))
        state[first] = torch.full_like(state[first], float("nan"))

    return rewrite_zip(PRETRAINED, tmp_path / "nan.zip", edit_weights=poison)


def test_nan_weights_are_one_line(tmp_path, capsys):
    path = _nan_weights(tmp_path)
    for trust in (False, True):
        with pytest.raises(ValueError, match="NaN or infinite"):
            load_model(path, trust=trust)
    rc = main(["evaluate", "--scenario", "paper-sim-all", "--episodes", "1", "--policy",
               str(path)])
    assert "NaN or infinite" in _one_line_error(capsys, rc)


def test_named_pretrained_policies_load_from_any_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    policy = parse_policy("pretrained")
    assert policy.spec == "pretrained" and policy.continuous
    names = pretrained_policies()
    assert names["ppo_trigger"] == PRETRAINED and len(names) >= 2
    stale = next(name for name in names if name != "ppo_trigger")
    with pytest.raises(ValueError, match="earlier release on 12 observation features"):
        parse_policy(f"pretrained:{stale}")
    with pytest.raises(ValueError, match="no shipped policy named 'nope'; the names are: "
                                         "ppo_trigger"):
        parse_policy("pretrained:nope")
    # the checkout's path from elsewhere: where the shipped ones are, and how to name them
    rc = main(["evaluate", "--scenario", "paper-sim-all", "--episodes", "1", "--policy",
               "etc_envs/baselines/pretrained/ppo_trigger.zip"])
    line = _one_line_error(capsys, rc)
    assert "--policy pretrained" in line and str(PRETRAINED.parent) in line


# ------------------------------------------------------------------ budgets
def test_absurd_episode_counts_are_refused_by_their_memory(capsys):
    for episodes in ("1" + "0" * 30, "1000000000"):
        rc = main(["evaluate", "--scenario", "paper-experiment", "--episodes", episodes])
        line = _one_line_error(capsys, rc)
        assert "needs about" in line and "more than this machine's" in line


def test_the_memory_estimate_scales_with_the_batch():
    scenario = make_scenario("paper-sim-all", horizon=1.0)
    one, many = scenario.batch_bytes(1, twin=True), scenario.batch_bytes(1001, twin=True)
    per_env = (many - one) / 1000
    sim = scenario.make_simulator(num_envs=50, twin=True)
    from etc_envs.checks import nbytes

    assert nbytes(sim) == pytest.approx(scenario.batch_bytes(50, twin=True), rel=0.05)
    assert per_env > 1000      # one episode's state is kilobytes, not nothing


# ------------------------------------------------------------------ scenario parameters
@pytest.mark.parametrize("value", ["-1", "0"])
def test_info_refuses_a_non_positive_max_speed(capsys, value):
    rc = main(["info", "--scenario", "random-dag", "--scenario-arg", f"max_speed={value}"])
    assert "max_speed must be finite and in (0, 1e+06]" in _one_line_error(capsys, rc)
    rc = main(["info", "--scenario", "paper-sim-all", "--scenario-arg", "max_speed=1"])
    assert "takes no parameters" in _one_line_error(capsys, rc)


# ------------------------------------------------------------------ actions and seeds
def test_complex_and_string_actions_are_errors_in_every_adapter():
    par = leader_follower_v0.parallel_env(scenario="paper-experiment", horizon=0.05)
    par.reset(seed=0)
    with pytest.raises(ValueError, match="as integers, got dtype complex"):
        par.step({a: 1 + 0j for a in par.agents})
    genv = gym.make(ID, scenario="paper-experiment", horizon=0.05)
    genv.reset(seed=0)
    with pytest.raises(ValueError, match="got dtype complex"):
        genv.step(np.ones(5, dtype=complex))
    with pytest.raises(ValueError, match="got dtype <U1"):
        genv.step(np.array(["1"] * 5))
    genv.step(np.ones(5, dtype=np.int8))          # 0/1 integers are fine
    genv.step(np.ones(5, dtype=bool))             # and bools


@pytest.mark.parametrize("seed", [True, "3", -1, 1.5])
def test_trigger_vec_env_seed_refuses_what_is_not_a_seed(seed):
    env = TriggerVecEnv(["paper-experiment"], teams=1, horizon=0.05)
    with pytest.raises(ValueError, match="seed must be"):
        env.seed(seed)
    assert env.seed(3)[:2] == [3, 4]


def test_the_aec_env_raises_on_a_step_after_the_end():
    env = leader_follower_v0.env(scenario="paper-experiment", horizon=0.02)
    env.reset(seed=0)
    for _ in env.agent_iter():
        _, _, term, trunc, _ = env.last()
        env.step(None if term or trunc else 1)
    with pytest.raises(RuntimeError, match="the episode is over"):
        env.step(1)
    env.reset(seed=1)                 # and a reset starts again
    assert env.agents


def test_make_vec_vector_entry_point_takes_max_episode_steps():
    kw = {"scenario": "paper-experiment", "horizon": 0.5}   # 50 steps; the limit is 5
    ones = np.ones((2, 5), dtype=np.int8)
    runs = {}
    for mode in ("vector_entry_point", "sync"):
        venv = gym.make_vec(ID, num_envs=2, vectorization_mode=mode, max_episode_steps=5,
                            **kw)
        venv.reset(seed=0)
        truncs = [venv.step(ones)[3].copy() for _ in range(6)]
        runs[mode] = np.array(truncs)
    np.testing.assert_array_equal(runs["vector_entry_point"], runs["sync"])
    assert runs["sync"][4].all() and not runs["sync"][:4].any()
    with pytest.raises(ValueError, match="max_episode_steps"):
        gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point",
                     max_episode_steps=0, **kw)


def test_evaluate_teams_counts_each_team_episode_once():
    from stable_baselines3.common.evaluation import evaluate_policy

    class Always:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.ones(len(obs), dtype=np.int64), None

    env = TriggerVecEnv(["paper-experiment"], teams=2, horizon=0.2, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # SB3: "not wrapped with a Monitor"
        sb3, _ = evaluate_policy(Always(), env, n_eval_episodes=4, return_episode_rewards=True)
    assert len(set(sb3)) == 1          # SB3's 4 "episodes": 4 agents of one team episode
    env.seed(0)
    returns, lengths = evaluate_teams(Always(), env, n_eval_episodes=4,
                                      return_episode_rewards=True)
    assert len(returns) == 4 and len(set(returns)) == 4 and lengths == [20] * 4
    assert sb3[0] in returns           # the same team return, counted once
    with pytest.raises(ValueError, match="n_eval_episodes"):
        evaluate_teams(Always(), env, n_eval_episodes=0)


# ------------------------------------------------------------------ outputs
def test_benchmark_writes_nothing_when_one_of_its_files_cannot_be_written(tmp_path, capsys):
    out = tmp_path / "b"
    (out / "report.md").mkdir(parents=True)     # report.md cannot be replaced
    rc = main(["benchmark", "--out", str(out), "--scenario", "paper-experiment", "--quick",
               "--episodes", "1", "--tune-episodes", "1", "--limit", "off", "--horizon", "0.3",
               "--family", "periodic"])
    assert "report.md exists and cannot be replaced" in _one_line_error(capsys, rc)
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]   # nothing else written
    assert [p.name for p in tmp_path.iterdir()] == ["b"]           # no staging folder left


def test_plot_paper_with_an_impossible_horizon_leaves_no_folder(tmp_path, capsys):
    out = tmp_path / "figs" / "paper"
    rc = main(["plot", "paper", "--out", str(out), "--horizon-scale", "1e9"])
    _one_line_error(capsys, rc)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ the command line
def test_help_names_the_installed_command_and_train_and_sweep(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert out.startswith("usage: etc-envs ") and " train " in out and " sweep " in out
    assert main(["train", "--bogus"]) == 2
    assert capsys.readouterr().err.startswith("etc-envs train: error: ")


def test_import_baselines_from_the_checkout_root_is_refused_in_one_line():
    # the top-level `baselines` is a link to etc_envs/baselines/, for a reader: importing it as
    # a package would give a second copy of every class, so it says which name to use
    assert (ROOT / "baselines").is_symlink()
    assert (ROOT / "baselines").resolve() == (ROOT / "etc_envs" / "baselines").resolve()
    code = ("try:\n    import baselines\nexcept ImportError as e:\n    print(e)\n"
            "import sys; print('baselines' in sys.modules, 'etc_envs.baselines' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "use `import etc_envs.baselines`" in lines[0]
    assert lines[1] == "False False"   # refused before it imported anything of ours


def test_the_training_progress_bar_ends_at_its_total():
    from stable_baselines3 import PPO

    from etc_envs.runs import rollout_progress_bar

    env = TriggerVecEnv(["paper-experiment"], teams=1, horizon=0.2, seed=0)   # 5 sub-envs
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=40, n_epochs=1, seed=0)
    bar = rollout_progress_bar()
    model.learn(100, callback=bar)                # SB3 runs 3 rollouts of 8 × 5 = 120
    assert model.num_timesteps == 120
    assert (bar.pbar.total, bar.pbar.n) == (120, 120)   # SB3's own bar: 120/100


@pytest.mark.parametrize(("make", "cls", "hint"), [
    (lambda: __import__("etc_envs.sim", fromlist=["SimParams"]).SimParams(
        dt=0.01, horizon=1.0, bogus=1), "SimParams", ""),
    (lambda: __import__("etc_envs.sim.links", fromlist=["LinkConfig"]).LinkConfig(lost=0.1),
     "LinkConfig", "did you mean 'loss'?"),
    (lambda: __import__("etc_envs.task", fromlist=["TaskSpec"]).TaskSpec(scenaro="x"),
     "TaskSpec", "did you mean 'scenario'?"),
    (lambda: __import__("etc_envs.reward", fromlist=["Reward"]).Reward(prise=1.0),
     "Reward", "did you mean 'price'?"),
    (lambda: __import__("etc_envs.actions", fromlist=["Action"]).Action(knd="threshold"),
     "Action", "did you mean 'kind'?"),
])
def test_config_dataclasses_name_an_unknown_setting(make, cls, hint):
    """Our TypeError names the class, the keyword, the closest setting and all it takes."""
    with pytest.raises(TypeError, match=f"^{cls} has no setting") as info:
        make()
    assert hint in str(info.value) and "it takes: " in str(info.value)


def test_known_fields_keeps_init_and_replace():
    import dataclasses
    import inspect

    from etc_envs.sim import SimParams

    assert list(inspect.signature(SimParams).parameters)[:2] == ["dt", "horizon"]
    params = SimParams(dt=0.01, horizon=1.0)
    assert dataclasses.replace(params, dt=0.02).dt == 0.02
    with pytest.raises(TypeError, match="has no setting 'dtt'"):
        dataclasses.replace(params, dtt=0.02)

"""Learned triggers: SB3 VecEnv contract, train.py end to end, the pretrained policy."""

from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest
from paths import ROOT

import train
from etc_envs import make_scenario
from etc_envs.baselines.learned import LearnedTrigger
from etc_envs.envs import leader_follower_v0
from etc_envs.envs.sb3_vec_env import TriggerVecEnv
from etc_envs.experiments.metrics import evaluate
from etc_envs.observation import OBS_DIM

PRETRAINED = ROOT / "etc_envs" / "baselines" / "pretrained" / "ppo_trigger.zip"




def _short(name: str, horizon: float = 0.05):
    return make_scenario(name, horizon=horizon)


# ------------------------------------------------------------------ VecEnv contract
def test_vecenv_spaces_shapes_and_autoreset():
    scenarios = [_short("paper-sim-all"), _short("random-dag", horizon=0.1)]
    env = TriggerVecEnv(scenarios, teams=3, seed=0)
    n_sub = 3 * (10 + 1) + 3 * (scenarios[1].topology.n + 1)
    assert env.num_envs == n_sub
    obs = env.reset()
    assert obs.shape == (n_sub, OBS_DIM) and obs.dtype == np.float32
    assert all(env.observation_space.contains(o) for o in obs)
    steps_all = scenarios[0].make_simulator().num_steps
    rng = np.random.default_rng(0)
    for k in range(steps_all):
        obs, rewards, dones, infos = env.step(rng.integers(0, 2, size=n_sub))
        assert obs.shape == (n_sub, OBS_DIM) and rewards.shape == (n_sub,)
        assert len(infos) == n_sub
        if k < steps_all - 1:
            assert not dones[:33].any()
    # the paper-sim-all block finishes exactly at its horizon, with terminal observations
    assert dones[:33].all()
    for info in infos[:33]:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (OBS_DIM,)
    # after the autoreset, the time feature (index 10) is back to 0 for those sub-envs
    np.testing.assert_array_equal(obs[:33, 10], 0.0)
    with pytest.raises(ValueError, match="expected"):
        env.step(np.zeros(n_sub + 1, dtype=int))


def test_vecenv_seed_applies_at_next_reset():
    env = TriggerVecEnv([_short("paper-sim-partial")], teams=2)
    env.seed(7)
    a = env.reset()
    env.seed(7)
    b = env.reset()
    env.seed(8)
    c = env.reset()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_vecenv_matches_pettingzoo_step_for_step():
    scenario = _short("paper-sim-partial", horizon=0.2)
    vec = TriggerVecEnv([scenario], teams=1, price=0.02, reward="local")
    pz = leader_follower_v0.parallel_env(scenario=scenario, price=0.02, reward="local")
    vec.seed(11)
    obs_v = vec.reset()
    obs_p, _ = pz.reset(seed=11)
    agents = pz.possible_agents
    rng = np.random.default_rng(3)
    for _ in range(scenario.make_simulator().num_steps):
        np.testing.assert_array_equal(obs_v, np.stack([obs_p[a] for a in agents]))
        act = rng.integers(0, 2, size=len(agents))
        obs_v, rew_v, done_v, infos_v = vec.step(act)
        obs_p, rew_p, _, trunc_p, _ = pz.step(dict(zip(agents, act.tolist(), strict=True)))
        np.testing.assert_allclose(rew_v, [rew_p[a] for a in agents], rtol=1e-6)
        assert done_v.tolist() == [trunc_p[a] for a in agents]
    # the last step truncated: the PettingZoo obs is the terminal observation of the VecEnv
    np.testing.assert_array_equal(np.stack([i["terminal_observation"] for i in infos_v]),
                                  np.stack([obs_p[a] for a in agents]))


def test_ppo_with_seed_runs_on_the_vecenv():
    from stable_baselines3 import PPO

    env = TriggerVecEnv([_short("paper-sim-all", horizon=0.5)], teams=2, seed=0)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=176, n_epochs=1, seed=3,
                device="cpu")
    model.learn(2 * 16 * env.num_envs)
    assert model.num_timesteps >= 2 * 16 * env.num_envs


# ------------------------------------------------------------------ train.py
def test_train_help_lists_every_config_field(capsys):
    with pytest.raises(SystemExit):
        train.parse_args(["--help"])
    out = capsys.readouterr().out
    import dataclasses

    for f in dataclasses.fields(train.Config):
        assert "--" + f.name.replace("_", "-") in out


@pytest.mark.system
def test_train_tiny_budget_end_to_end_and_resume(tmp_path, capsys):
    from stable_baselines3 import PPO

    args = ["--total-timesteps", "4096", "--out", str(tmp_path), "--eval-episodes", "1",
            "--train-seeds", "1",
            "--quick-eval", "--no-progress", "--lambdas", "0.01", "--horizon", "2",
            "--eval-scenarios", "paper-sim-all", "--checkpoint-freq", "2048"]
    assert train.main(args) == 0
    (run,) = tmp_path.iterdir()
    for name in ("report.md", "pareto.csv", "pareto.png", "config.json", "metrics.json",
                 "model_lambda0.01.zip"):
        assert (run / name).is_file(), name
    assert (run / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(open(run / "pareto.csv")))
    families = {r["family"] for r in rows}
    assert {"etc", "periodic", "relative", "random", "learned"} <= families
    assert "learned λ=0.01" in (run / "report.md").read_text()
    from etc_envs.baselines.learned import read_policy_meta

    def trained(path):   # the most-trained snapshot --select tuning chose among
        return max(r["steps"] for r in read_policy_meta(path)["selected"]["candidates"])

    meta = read_policy_meta(run / "model_lambda0.01.zip")
    assert meta["action"] == "threshold" and meta["hold"] == "first_order"
    assert meta["selected"]["steps"] in [r["steps"] for r in meta["selected"]["candidates"]]
    assert 0 in [r["steps"] for r in meta["selected"]["candidates"]]   # the start competes
    first = trained(run / "model_lambda0.01.zip")
    assert first >= 4096
    capsys.readouterr()
    # --resume continues the most-trained weights (not the kept snapshot) to a larger budget
    assert train.main(["--resume", str(run), "--total-timesteps", "8192", "--no-progress"]) == 0
    assert f"at {first} agent-steps" in capsys.readouterr().out
    resumed = trained(run / "model_lambda0.01.zip")
    assert resumed >= 8192 and resumed > first
    assert json.loads((run / "config.json").read_text())["total_timesteps"] == 8192
    for name in ("config.json", "metrics.json"):  # strict JSON: no NaN or Infinity
        json.loads((run / name).read_text(), parse_constant=lambda c: pytest.fail(c))
    # an interrupted run (no final zip) resumes from its latest checkpoint or snapshot
    (run / "model_lambda0.01.zip").unlink()
    ckpts = [*(run / "checkpoints" / "lambda0.01").glob("*.zip"),
             *(run / "candidates" / "lambda0.01").glob("*.zip")]
    assert ckpts
    latest = max(PPO.load(c, device="cpu").num_timesteps for c in ckpts)
    assert train.main(["--resume", str(run), "--no-progress"]) == 0
    assert f"at {latest} agent-steps" in capsys.readouterr().out
    # without --total-timesteps the saved budget stays; other flags cannot change on resume
    assert json.loads((run / "config.json").read_text())["total_timesteps"] == 8192
    assert train.main(["--resume", str(run), "--lambdas", "0.1"]) == 2
    assert "cannot change --lambdas" in capsys.readouterr().err


@pytest.mark.system
def test_resume_of_a_smoke_run_trains_to_a_larger_budget(tmp_path, capsys):
    # --smoke reset every Config built from the saved one to 4096 agent-steps: a resume with
    # --total-timesteps 8192 said "complete" and trained nothing
    from etc_envs.baselines.learned import read_policy_meta

    def trained(path):
        return max(r["steps"] for r in read_policy_meta(path)["selected"]["candidates"])

    assert train.main(["--smoke", "--no-progress", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("plan (estimated CPU time") and "limit: not run (--smoke)" in out
    (run,) = tmp_path.iterdir()
    (model,) = run.glob("model_*.zip")
    first = trained(model)
    assert 4096 <= first < 8192
    assert train.main(["--resume", str(run), "--total-timesteps", "8192", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "is complete" not in out and f"at {first} agent-steps" in out
    assert trained(model) >= 8192
    saved = json.loads((run / "config.json").read_text())
    assert saved["smoke"] and saved["total_timesteps"] == 8192


def test_the_plan_is_printed_first_with_an_estimate_per_stage(tmp_path, capsys, monkeypatch):
    from etc_envs import main_job

    def refuse(*args, **kwargs):
        raise AssertionError("work started")

    monkeypatch.setattr(main_job, "train_one", refuse)
    with pytest.raises(AssertionError, match="work started"):
        train.main(["--out", str(tmp_path), "--no-progress"])   # README's first command
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("plan (estimated CPU time, rough: ")
    stages = [line.split(":")[0].split()[-1] for line in lines[1:7]]
    assert stages == ["start-up", "rules", "training", "evaluation", "limit", "report"]
    assert all(line.lstrip()[0] in "~<" for line in lines[1:8]) and "in all" in lines[7]
    assert lines[8].startswith("run directory: ")   # before the first stage's output
    assert "9 policies (3 λ × 3 seeds), 250,000 agent-steps each" in lines[3]
    assert lines[2].endswith("tuned rules: the base rule from the shipped tables on "
                             "paper-sim-all, paper-sim-partial; every family from the shipped "
                             "tables on paper-sim-all, paper-sim-partial")


def test_plan_follows_the_budgets():
    from etc_envs import training

    def cpu(**kw):
        return {st.name: st.cpu_s for st in training.plan(training.Config(**kw))}

    default = cpu()
    assert 0.7 * 544 < sum(default.values()) < 1.3 * 544   # the README's measured default
    assert cpu(total_timesteps=500_000)["training"] > 1.3 * default["training"]
    assert cpu(eval_episodes=64)["evaluation"] > 1.5 * default["evaluation"]
    assert cpu(smoke=True)["limit"] == 0 and sum(cpu(smoke=True).values()) < 60
    assert cpu(lambdas=(0.02,))["tuned rules"] > 10 * default["tuned rules"]   # no table fits
    # a resume: a model at its budget trains nothing; the others only what is left
    cfg = training.Config(train_seeds=1, lambdas=(0.001, 0.003))
    half = {st.name: st for st in training.plan(cfg, {(1, 0.001): 250_000,
                                                       (1, 0.003): 125_000})}
    assert "1 of 2 policies" in half["training"].what and "125,000 left" in half["training"].what
    assert half["training"].cpu_s < 0.5 * cpu(train_seeds=1, lambdas=(0.001, 0.003))["training"]


def _policy_parameters(zip_path):
    import io
    import zipfile

    import torch

    with zipfile.ZipFile(zip_path) as zf:
        return torch.load(io.BytesIO(zf.read("policy.pth")), weights_only=True)


@pytest.mark.system
def test_same_seed_runs_started_together_are_identical(tmp_path):
    """Two runs of one config launched at the same moment: own folders, identical weights."""
    import subprocess

    cmd = [sys.executable, str(ROOT / "train.py"), "--total-timesteps", "4096",
           "--eval-episodes", "2", "--quick-eval", "--no-progress", "--lambdas", "0.01",
           "--horizon", "1", "--warm-start-steps", "100", "--eval-scenarios", "paper-sim-all",
           "--tune-episodes", "1", "--train-seeds", "1", "--out", str(tmp_path)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
             for _ in range(2)]
    try:
        for proc in procs:
            _, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, err.decode()[-2000:]
    finally:
        for proc in procs:   # never leave a child running past a failure or time-out
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    runs = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert len(runs) == 2   # never the same folder, even within one second
    a, b = (_policy_parameters(run / "model_lambda0.01.zip") for run in runs)
    assert a.keys() == b.keys()
    for key in a:
        assert torch_equal(a[key], b[key]), key


@pytest.mark.system
def test_train_several_seeds_report_iqm_over_seeds(tmp_path, capsys):
    args = ["--total-timesteps", "2048", "--out", str(tmp_path), "--eval-episodes", "2",
            "--train-seeds", "2", "--seed", "5", "--quick-eval", "--no-progress",
            "--lambdas", "0.001", "--horizon", "1", "--warm-start-steps", "50",
            "--tune-episodes", "1", "--eval-scenarios", "paper-sim-all", "--action", "binary"]
    assert train.main(args) == 0
    out = capsys.readouterr().out
    assert "warm start from " in out   # the best tuned zero-order-hold rule at λ
    (run,) = tmp_path.iterdir()
    for seed in (5, 6):
        assert (run / f"model_lambda0.001_seed{seed}.zip").is_file()
    summary = json.loads((run / "comparison.json").read_text())
    (row,) = summary["seed_table"]
    assert row["seeds"] == [5, 6] and row["lambda"] == 0.001
    assert len(row["per_seed_ratio"]) == 2 and len(row["j_ranks"]) == 2
    ratios = [r for r in row["per_seed_ratio"] if r is not None]
    if len(ratios) == 2:   # IQM of two values is their mean
        assert row["events_ratio_vs_best"] == pytest.approx(sum(ratios) / 2)
    else:   # a seed beyond the best family's sweep: the group's ratio is not a number
        assert row["events_ratio_vs_best"] is None and row["where"], row
    assert "## Learned front over training seeds" in (run / "report.md").read_text()


def torch_equal(x, y) -> bool:
    import torch

    return bool(torch.equal(x, y))


def test_train_rejects_bad_config():
    for argv in (["--eval-scenarios", "nope"], ["--teams", "0"], ["--n-minibatches", "0"],
                 ["--horizon", "-1"], ["--safety-threshold", "-3"], ["--reward", "x"]):
        with pytest.raises(SystemExit):
            train.parse_args(argv)


def test_progress_bar_dependencies_are_installed():
    # python train.py shows SB3's progress bar by default; it needs tqdm and rich
    from stable_baselines3.common.callbacks import ProgressBarCallback

    ProgressBarCallback()


def test_evaluate_cli_accepts_a_model_path(tmp_path):
    from stable_baselines3 import PPO

    from etc_envs.cli import main

    env = TriggerVecEnv([_short("paper-sim-all")], teams=1, seed=0)
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=88, seed=0, device="cpu")
    path = tmp_path / "m.zip"
    model.save(path)
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", str(path),
                 "--episodes", "1", "--horizon", "0.1", "--json"]) == 0


# ------------------------------------------------------------------ pretrained policy
def test_pretrained_policy_runs_in_pettingzoo_with_local_observations():
    assert PRETRAINED.is_file() and PRETRAINED.read_bytes()[:2] == b"PK"  # a zip, not a pointer
    from etc_envs.task import TaskSpec

    policy = LearnedTrigger(PRETRAINED)
    assert policy.continuous and policy.hold == "first_order"
    base = policy.for_scenario(make_scenario("paper-sim-partial")).base   # from the zip
    task = TaskSpec.from_kwargs("paper-sim-partial", horizon=0.5, safety_threshold=0.05,
                                action="threshold", base=base)
    env = leader_follower_v0.parallel_env(task=task)
    obs, _ = env.reset(seed=123)
    sent = 0
    while env.agents:
        # each robot decides from its own observation only
        actions = {a: policy.model.predict(obs[a], deterministic=True)[0] for a in env.agents}
        obs, _, _, _, infos = env.step(actions)
        sent += sum(info["sent"] for info in infos.values())
    assert sent > 0
    res = evaluate(make_scenario("paper-sim-partial", horizon=2.0), policy, episodes=2, seed=5,
                   safety_threshold=0.05)
    assert res["finite"] and res["events_total"] > 0


def test_start_snapshots_of_one_rule_are_evaluated_once_and_score_as_alone(tmp_path,
                                                                             monkeypatch):
    """select_candidate: the start snapshots (zero mean head) of two training seeds bound to
    one rule are one run of the tuning episodes; a trained snapshot is never served from it;
    every J equals that snapshot's J selected alone with nothing remembered."""
    import dataclasses

    import torch
    from stable_baselines3.common.vec_env import VecMonitor

    from etc_envs import training
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv
    from etc_envs.experiments import metrics
    from etc_envs.runs import save_model_atomic

    cfg = training.Config(scenarios=("paper-sim-all",), horizon=1.0, tune_episodes=2,
                          base="predictive:0.002,leader=0.002", teams=1)
    price, paths = 1e-3, []
    for seed, steps in ((1, 0), (2, 0), (3, 10)):
        run = dataclasses.replace(cfg, seed=seed)
        tasks = training.task_specs(run, price, training.training_scenarios(run))
        model = training.build_model(run, VecMonitor(TriggerVecEnv(tasks, teams=1, seed=seed)),
                                     tmp_path)
        if steps:   # a trained snapshot: its mean head moved
            with torch.no_grad():
                model.policy.action_net.weight.normal_(0.0, 0.3,
                                                       generator=torch.Generator().manual_seed(0))
        path = tmp_path / f"s{seed}_{steps}_steps.zip"
        save_model_atomic(model, path, meta=training.policy_meta(run, price, tasks))
        paths.append(path)
    evaluated = []
    real = metrics.evaluate_many

    def counting(sc, policies, **kw):
        evaluated.append(len(policies))
        return real(sc, policies, **kw)

    monkeypatch.setattr(metrics, "evaluate_many", counting)
    monkeypatch.setattr(training, "_STARTS", {})
    _, table = training.select_candidate(cfg, price, paths)
    assert evaluated == [2]   # one start and the trained snapshot; the other start reused
    assert table[0]["J"] == table[1]["J"] != table[2]["J"]
    for path, row in zip(paths, table, strict=True):
        monkeypatch.setattr(training, "_STARTS", {})
        (alone,) = training.select_candidate(cfg, price, [path])[1]
        assert alone["J"] == row["J"] and alone["failed"] == row["failed"]


def test_dagger_runs_with_the_causal_limit_as_teacher(tmp_path, monkeypatch):
    """warm_start with the causal limit ``lookahead:H,futures=K:BASE`` as teacher: its
    rollouts run on K sampled futures of each sub-env's simulator, its labels
    are not its base's, and every check leaves the simulator on the episode's own future
    (the teacher-driven round replays bit for bit from its labels alone)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from etc_envs import training
    from etc_envs.sim.core import Simulator

    sc = make_scenario("paper-sim-all", horizon=0.3).with_params(position_noise=0.001)
    cfg = training.Config(scenarios=("paper-sim-all",), horizon=0.3, teams=1,
                          base="predictive:0.002,leader=0.002", out=str(tmp_path))
    price = 1e-4
    (task,) = training.task_specs(cfg, price, [sc])
    causal = "lookahead:0.02,price=0.0001,futures=2:predictive:0.002,leader=0.002"

    def fit(spec):
        env = TriggerVecEnv([task], teams=2, seed=3)
        model = training.build_model(cfg, VecMonitor(env), tmp_path)
        taken = []
        real_step = env.step_masks

        def recording(send):
            taken.append((np.asarray(send, dtype=bool).copy(), real_step(send)[0].copy()))
            return taken[-1][1], None, None, None

        monkeypatch.setattr(env, "step_masks", recording)
        lines = []
        out = training.warm_start(model, env, spec, steps=20, seed=0, rounds=2,
                                  log=lines.append)
        assert [line.split(":")[0] for line in lines] == ["round 1/2 (teacher acts)",
                                                          "round 2/2 (student acts)"]
        assert "880 samples" in lines[1]   # 2 rounds × 20 steps × 22 sub-envs
        return out, taken

    futures = []
    real_future = Simulator.sample_future
    monkeypatch.setattr(Simulator, "sample_future",
                        lambda self, k: (futures.append(k), real_future(self, k))[1])
    result, taken = fit(causal)
    assert set(futures) == {0, 1}   # the rollouts ran on the K = 2 sampled futures
    assert len(taken) == 20         # round 1: the teacher's own masks; round 2: the student
    assert set(result) == {"accuracy", "send_fraction", "predicted_send_fraction",
                           "base_accuracy"}
    assert 0.5 <= result["accuracy"] <= 1 and 0 < result["send_fraction"] < 1
    assert result["base_accuracy"] < 1   # the limit does not decide as its base does
    futures.clear()
    base_result, _ = fit("predictive:0.002,leader=0.002")
    assert not futures
    assert base_result["send_fraction"] != result["send_fraction"]   # the limit decided
    assert base_result["base_accuracy"] == 1.0   # the base rule is action 0 exactly
    # the teacher's checks restored every generator: its masks alone replay round 1 (PPO
    # seeded the env with cfg.seed)
    replay = TriggerVecEnv([task], teams=2, seed=cfg.seed)
    replay.reset()
    for send, obs in taken:
        np.testing.assert_array_equal(replay.step_masks(send)[0], obs)


def test_no_limit_skips_the_limit_and_says_so(tmp_path):
    from etc_envs.experiments.benchmark_tasks import limit_for
    from etc_envs.training import Config, plan_lines

    cfg = Config(scenarios=("noisy-sensing",), eval_scenarios=("noisy-sensing",),
                 lambdas=(1e-4,), train_seeds=1, out=str(tmp_path))
    assert any(" limit: " in line and "points" in line for line in plan_lines(cfg))
    lines = plan_lines(Config(**{**vars(cfg), "limit": False}))
    (limit,) = [line for line in lines if " limit: " in line]
    assert limit.strip().startswith("-") and "not run (--no-limit)" in limit
    # the report says why: not asked for, never "N agents" on a team the limit would run on
    skipped = limit_for(make_scenario("noisy-sensing"), [], run=False, prices=(1e-4,),
                        episodes=1, horizon=1.0, lookahead=0.1, futures=0, seed=0)
    assert "not asked for" in skipped["skipped"] and "agents" not in skipped["skipped"]


def test_a_config_saved_before_the_recurrent_feedback_and_limit_fields_resumes(tmp_path):
    from etc_envs.training import Config, resume_config

    run = tmp_path / "run"
    run.mkdir()
    saved = {k: v for k, v in vars(Config(out=str(tmp_path))).items()
             if k not in ("algo", "lstm_hidden_size", "observation", "limit")}
    (run / "config.json").write_text(json.dumps(saved))
    cfg = resume_config(Config(resume=str(run)), {"resume"})
    assert (cfg.algo, cfg.lstm_hidden_size, cfg.observation, cfg.limit) == (
        "ppo", 64, "default", True)

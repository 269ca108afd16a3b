"""train.py and sweep.py under hostile inputs: bounded budgets, memory, clusters, Ctrl-C, resumes.

Every bad input is one line ``PROG: error: ... (see --help)`` and exit status 2 before any
work starts, with no run or sweep folder left behind; Ctrl-C is ``PROG: interrupted`` and
exit status 130; a resume never rewrites a finished run and never shares its folder.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from paths import ROOT
from processes import signalled
from zips import rewrite_zip

import sweep
import train
from etc_envs import main_job, runs, training
from etc_envs import sweep as sweep_mod


# ------------------------------------------------------------------ helpers
def _tiny_cfg(tmp_path: Path, **kw) -> training.Config:
    base = dict(scenarios=("paper-sim-all",), eval_scenarios=("paper-sim-all",),
                lambdas=(0.01,), teams=1, n_steps=8, n_minibatches=1, n_epochs=1,
                horizon=1.0, warm_start="none", total_timesteps=88, checkpoint_freq=88,
                train_seeds=1, action="binary", select="last", eval_episodes=1,
                tune_episodes=1, quick_eval=True, progress=False, out=str(tmp_path))
    return training.Config(**{**base, **kw})


def _one_line_error(captured, prog: str) -> str:
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith(f"{prog}: error: ") and err[0].endswith("(see --help)"), err[0]
    return err[0]


def _assert_refused_before_any_work(main, prog, argv, out, capsys) -> str:
    """``main`` exits 2 with one ``PROG: error: ... (see --help)`` line and writes nothing."""
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    line = _one_line_error(captured, prog)
    assert captured.out == "" and not out.exists()
    return line


@pytest.fixture
def no_work(monkeypatch):
    """Fail (quickly) if training, the benchmark or Ray is ever started."""
    def refuse(*args, **kwargs):
        raise AssertionError("work started")

    monkeypatch.setattr(main_job, "train_one", refuse)
    monkeypatch.setattr("etc_envs.experiments.benchmark.run_benchmark", refuse)
    monkeypatch.setattr(sweep_mod, "_init_ray", refuse)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished tiny run: config.json, its model at its budget (88), metrics.json."""
    out = tmp_path_factory.mktemp("finished")
    run = out / "run"
    run.mkdir()
    cfg = _tiny_cfg(out)
    training.train_one(cfg, 0.01, run)
    runs.write_json(run / "config.json", dataclasses.asdict(cfg))
    runs.write_json(run / "metrics.json", {"points": []})
    return run


@pytest.fixture
def run(finished_run, tmp_path) -> Path:
    """A private copy of :func:`finished_run`."""
    return Path(shutil.copytree(finished_run, tmp_path / "run"))


def _only_model(run: Path, raw: bytes) -> Path:
    """Make ``raw`` the run's only saved zip (no checkpoints to fall back on)."""
    shutil.rmtree(run / "checkpoints", ignore_errors=True)
    model = run / "model_lambda0.01.zip"
    model.write_bytes(raw)
    return model


def _rewrite(src: Path, edit_data=None, edit_weights=None) -> bytes:
    """An SB3 zip with its JSON ``data`` or its ``policy.pth`` state dict edited."""
    return rewrite_zip(src, edit_data=edit_data, edit_weights=edit_weights)


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != runs.LOCK_NAME}


# ------------------------------------------------------------------ 1. sweep --address, CPUs
BAD_ADDRESSES = ["999.1.1.1:1", "1.2.3:80", "host", "host:", ":80", "host:0", "host:65536",
                 "host:x", "ray://", "ray://host", "http://host:80", "a..b:1", "a-:1",
                 "a_b:1", "[::1", "[nope]:1", ""]


@pytest.mark.parametrize("address", BAD_ADDRESSES)
def test_sweep_malformed_address_is_refused_before_any_folder(tmp_path, capsys, no_work,
                                                              address):
    line = _assert_refused_before_any_work(sweep.main, "sweep.py", ["--address", address],
                                           tmp_path / "sweeps", capsys)
    assert "--address must be auto, local, ray://HOST:PORT or HOST:PORT" in line


def test_sweep_address_forms():
    assert sweep_mod.parse_address(None) == ("local", None, None)
    assert sweep_mod.parse_address("local") == ("local", None, None)
    assert sweep_mod.parse_address("auto") == ("auto", None, None)
    assert sweep_mod.parse_address("ray://head-1.cluster:10001") == \
        ("client", "head-1.cluster", 10001)
    assert sweep_mod.parse_address("10.0.0.7:6379") == ("gcs", "10.0.0.7", 6379)
    assert sweep_mod.parse_address("[::1]:6379") == ("gcs", "::1", 6379)


@pytest.mark.parametrize("address", ["127.0.0.1:1", "ray://127.0.0.1:1"])
def test_sweep_unreachable_cluster_is_one_line_in_bounded_time(tmp_path, capsys, no_work,
                                                               address):
    pytest.importorskip("ray")
    t0 = time.monotonic()
    line = _assert_refused_before_any_work(sweep.main, "sweep.py", ["--address", address],
                                           tmp_path / "sweeps", capsys)
    assert time.monotonic() - t0 < sweep_mod.CONNECT_TIMEOUT_S + 10
    what = "Ray Client server" if address.startswith("ray://") else "Ray cluster"
    assert f"--address {address}: no {what} answers at 127.0.0.1:1" in line


@pytest.mark.parametrize("argv", [["--cpus-per-trial", "1e9"],
                                  ["--num-cpus", "2", "--cpus-per-trial", "3"],
                                  ["--address", "local", "--num-cpus", "1",
                                   "--cpus-per-trial", "1.5"]], ids=" ".join)
def test_sweep_cpus_per_trial_beyond_the_cpus_is_refused(tmp_path, capsys, no_work, argv):
    line = _assert_refused_before_any_work(sweep.main, "sweep.py", argv, tmp_path / "sweeps",
                                           capsys)
    assert "--cpus-per-trial" in line and "no trial could start" in line


# ------------------------------------------------------------------ 2. budgets and memory
@pytest.mark.parametrize("main, prog", [(train.main, "train.py"), (sweep.main, "sweep.py")])
@pytest.mark.parametrize("steps", [10**30, training.MAX_TIMESTEPS + 1])
def test_budget_that_cannot_finish_is_refused(tmp_path, capsys, no_work, main, prog, steps):
    line = _assert_refused_before_any_work(main, prog, ["--total-timesteps", str(steps)],
                                           tmp_path / "runs", capsys)
    assert f"--total-timesteps must be at most {training.MAX_TIMESTEPS}" in line
    training.Config(total_timesteps=training.MAX_TIMESTEPS, out=str(tmp_path))  # the ceiling


@pytest.mark.parametrize("main, prog", [(train.main, "train.py"), (sweep.main, "sweep.py")])
@pytest.mark.parametrize("argv", [["--teams", "100000000"], ["--n-steps", "1000000000"]],
                         ids=" ".join)
def test_memory_beyond_the_machine_is_refused_before_the_run_folder(tmp_path, capsys, no_work,
                                                                    main, prog, argv):
    line = _assert_refused_before_any_work(main, prog, argv, tmp_path / "runs", capsys)
    assert "GiB" in line and "more than this machine's" in line


def test_memory_estimate_scales_and_is_checked(tmp_path, monkeypatch):
    small = _tiny_cfg(tmp_path)
    # linear in teams and n_steps beyond the fixed part; the default config is small
    a, b = (training.estimate_memory(dataclasses.replace(small, teams=t)) for t in (10, 20))
    c = training.estimate_memory(dataclasses.replace(small, teams=30))
    assert b - a == c - b > 0
    assert training.estimate_memory(training.Config(out=str(tmp_path))) < 2 * 1024**3
    assert training.sub_envs(dataclasses.replace(small, teams=3)) == 3 * 11
    monkeypatch.setattr(training, "machine_memory", lambda: 1024**3)   # a 1 GiB machine
    with pytest.raises(ValueError, match="more than this machine's 1 GiB"):
        dataclasses.replace(small, teams=20_000)
    dataclasses.replace(small, teams=10)


# ------------------------------------------------------------------ 3. hostile checkpoints
def _other_arch(run: Path, tmp_path: Path) -> bytes:
    from stable_baselines3 import PPO

    from etc_envs import make_scenario
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv

    env = TriggerVecEnv([make_scenario("paper-sim-all", horizon=0.1)], teams=1, seed=0)
    path = tmp_path / "arch16.zip"
    PPO("MlpPolicy", env, n_steps=8, batch_size=88, seed=0, device="cpu",
        policy_kwargs={"net_arch": [16, 16]}).save(path)
    return path.read_bytes()


def _transposed(state):
    name = "mlp_extractor.policy_net.0.weight"
    state[name] = state[name].T.contiguous()


@pytest.mark.parametrize("case, words", [
    ("net_arch", "weight action_net.weight has shape (2, 16), this run's policy (2, 64) "
                 "(another architecture)"),
    ("transposed", "has shape (18, 64), this run's policy (64, 18)"),
    ("missing", "it lacks the weight action_net.bias"),
])
def test_resume_of_another_architecture_is_one_line(run, tmp_path, capsys, no_work, case,
                                                    words):
    model = run / "model_lambda0.01.zip"
    if case == "net_arch":
        raw = _other_arch(run, tmp_path)
    elif case == "transposed":
        raw = _rewrite(model, edit_weights=_transposed)
    else:
        raw = _rewrite(model, edit_weights=lambda s: s.pop("action_net.bias"))
    _only_model(run, raw)
    assert train.main(["--resume", str(run), "--total-timesteps", "176"]) == 2
    line = _one_line_error(capsys.readouterr(), "train.py")
    assert f"--resume: {model} does not fit this run's policy" in line and words in line


def test_resume_of_a_checkpoint_claiming_absurd_steps_is_refused(run, capsys, no_work):
    model = _only_model(run, _rewrite(run / "model_lambda0.01.zip",
                                      edit_data=lambda d: d.update(num_timesteps=10**30)))
    before = _tree(run)
    assert train.main(["--resume", str(run)]) == 2
    line = _one_line_error(capsys.readouterr(), "train.py")
    assert f"{model} claims {10**30} agent-steps" in line and "--total-timesteps 88" in line
    assert _tree(run) == before


def test_resume_of_non_finite_weights_is_refused(run, capsys, no_work):
    def poison(state):
        state["action_net.weight"][0, 0] = float("nan")

    model = _only_model(run, _rewrite(run / "model_lambda0.01.zip", edit_weights=poison))
    with pytest.raises(ValueError, match="policy.action_net.weight holds NaN"):
        runs.read_checkpoint(model)
    assert train.main(["--resume", str(run)]) == 2
    line = _one_line_error(capsys.readouterr(), "train.py")
    assert "none of the 1 saved models" in line and "NaN or infinite" in line


def test_warm_start_of_non_finite_weights_is_one_line(finished_run, tmp_path, capsys,
                                                      no_work):
    def poison(state):
        for value in state.values():
            if value.is_floating_point():
                value.fill_(float("nan"))

    bad = tmp_path / "nan.zip"
    bad.write_bytes(_rewrite(finished_run / "model_lambda0.01.zip", edit_weights=poison))
    line = _assert_refused_before_any_work(
        train.main, "train.py", ["--warm-start", str(bad), "--action", "binary"],
        tmp_path / "runs", capsys)
    assert line.startswith("train.py: error: --warm-start") and "NaN" in line


# ------------------------------------------------------------------ 4. Ctrl-C
def _interrupt_train(tmp_path, wait, sig=signal.SIGINT, **popen):
    """Start ``train.py --smoke``, ``wait(proc)``, send ``sig``: ``(returncode, stderr)``."""
    return signalled([sys.executable, str(ROOT / "train.py"), "--smoke", "--out",
                      str(tmp_path)], sig, wait, cwd=tmp_path, **popen)


def test_ctrl_c_in_train_is_one_line_and_exit_130(tmp_path):
    def in_training(proc):
        for line in proc.stdout:   # training starts right after the run directory is made
            if line.startswith("run directory:"):
                break
        time.sleep(1.0)

    rc, err = _interrupt_train(tmp_path, in_training,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert rc == 130, err
    assert err.strip().splitlines() == ["train.py: interrupted"], err
    (run,) = tmp_path.iterdir()   # a resumable folder of whole files: no temporary ones
    assert (run / "config.json").is_file()
    assert not [p for p in run.rglob("*") if p.name.endswith(".tmp")]


@pytest.mark.parametrize("after", [0.3, 2.5])   # in the imports, then in the input checks
def test_ctrl_c_stops_train_even_when_started_with_sigint_ignored(tmp_path, after):
    # what a shell without job control does to a background job (`train.py &` in a script):
    # Python then never raised KeyboardInterrupt, and the run went on to the end
    rc, err = _interrupt_train(tmp_path, lambda proc: time.sleep(after),
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    assert rc == 130, err
    assert err.strip().splitlines()[-1] == "train.py: interrupted", err


@pytest.mark.parametrize("after", [0.1, 0.2])   # importing etc_envs, numpy, torch
def test_ctrl_c_while_train_starts_is_one_line(tmp_path, after):
    rc, err = _interrupt_train(tmp_path, lambda proc: time.sleep(after))
    assert rc == 130, err
    assert err.strip().splitlines() == ["train.py: interrupted"], err


def _interrupt_after_import(tmp_path, argv, module, delay):
    """Start ``python ARGV`` with ``-X importtime``; SIGINT ``delay`` s after ``module`` loaded.

    The import-time lines on stderr say how far the start-up is, whatever the machine's
    load: the signal lands right after ``module`` (and everything it imports) finished.
    Returns ``(returncode, stderr without the import-time lines)``.
    """
    env = {**os.environ, "PYTHONPROFILEIMPORTTIME": "1"}
    proc = subprocess.Popen([sys.executable, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    try:
        for line in proc.stderr:
            if line.startswith("import time:") and line.split("|")[-1].strip() == module:
                break
        else:
            pytest.fail(f"{module} was never imported")
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, "".join(line for line in err.splitlines(keepends=True)
                                    if not line.startswith("import time:"))


@pytest.mark.parametrize("delay", [0.1, 0.3])
def test_ctrl_c_while_etc_envs_train_imports_the_main_job_is_one_line(tmp_path, delay):
    # etc_envs.cli.main imports etc_envs.main_job (tyro and the training module) before its own
    # Ctrl-C handling: a Ctrl-C there was a KeyboardInterrupt traceback
    rc, err = _interrupt_after_import(tmp_path, ["-m", "etc_envs", "train", "--smoke"],
                                      "etc_envs.cli", delay)
    assert rc == 130, err
    assert err.strip().splitlines() == ["etc-envs: interrupted"], err


@pytest.mark.parametrize("module", ["numpy", "etc_envs.scenarios", "etc_envs.topology"])
def test_ctrl_c_while_etc_envs_evaluate_starts_is_one_line(tmp_path, module):
    """python -m etc_envs imports etc_envs/__init__.py, then the CLI (numpy, the scenarios,
    the topology: half a second) before its own Ctrl-C handling runs; the hook there turns
    a Ctrl-C into one line. The signal lands right after ``module`` loaded, inside that
    import, however loaded the machine is."""
    rc, err = _interrupt_after_import(tmp_path, ["-m", "etc_envs", "evaluate", "--scenario",
                                                 "paper-sim-all", "--policy", "paper",
                                                 "--episodes", "1", "--seed", "0"], module, 0.0)
    assert rc == 130, err
    assert err.strip().splitlines() == ["etc-envs: interrupted"], err


def test_sigterm_in_train_is_one_line_and_exit_143(tmp_path):
    def in_training(proc):
        for line in proc.stdout:
            if line.startswith("run directory:"):
                break
        time.sleep(1.0)

    # SIGTERM: kill PID, a scheduler, a container stopping
    rc, err = _interrupt_train(tmp_path, in_training, signal.SIGTERM,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert rc == runs.EXIT_TERMINATED, err
    assert err.strip().splitlines() == ["train.py: terminated"], err
    (run,) = tmp_path.iterdir()
    assert not [p for p in run.rglob("*") if p.name.endswith(".tmp")]
    runs.lock_run_dir(run).close()   # released


def test_ctrl_c_in_sweep_is_one_line_and_exit_130(tmp_path, capsys, monkeypatch):
    pytest.importorskip("ray")
    import ray

    def interrupt(cfg):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_mod, "_init_ray", lambda cfg: None)
    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 2.0})
    monkeypatch.setattr(sweep_mod, "run_sweep", interrupt)
    try:
        code = sweep.main(["--out", str(tmp_path), "--name", "s", "--num-cpus", "2"])
    except KeyboardInterrupt:
        pytest.fail("Ctrl-C escaped sweep.main")
    assert code == 130
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == ["sweep.py: interrupted"]
    assert os.environ.get("TUNE_DISABLE_SIGINT_HANDLER") == "1"   # Tune lets Ctrl-C through


# ------------------------------------------------------------------ 5. resumes
def test_sweep_resume_is_refused(tmp_path, capsys, no_work, finished_run):
    line = _assert_refused_before_any_work(sweep.main, "sweep.py",
                                           ["--resume", str(finished_run)],
                                           tmp_path / "sweeps", capsys)
    assert "--resume continues one train.py run; a sweep cannot be resumed" in line


def test_resume_of_a_finished_run_leaves_it_untouched(run, capsys, no_work):
    before = _tree(run)
    assert train.main(["--resume", str(run)]) == 0
    out = capsys.readouterr().out
    assert f"run {run} is complete" in out and "nothing to train" in out
    assert _tree(run) == before
    # the library too: train_one returns the finished model as it is, byte for byte
    model = training.train_one(_tiny_cfg(run.parent, resume=str(run)), 0.01, run)
    assert "complete at 88 agent-steps" in capsys.readouterr().out
    assert _tree(run) == before and model == run / "model_lambda0.01.zip"


def _edit_config(run: Path, **fields) -> None:
    path = run / "config.json"
    runs.write_json(path, {**json.loads(path.read_text()), **fields})


@pytest.mark.parametrize("smoke", [False, True])
@pytest.mark.parametrize("budget", [10**15, -5, 0])
def test_resume_of_a_config_with_an_absurd_budget_is_refused(run, capsys, no_work, smoke,
                                                             budget):
    # --smoke reset the saved budget to 4096 before it was checked: a config claiming 10^15
    # (or -5) agent-steps ran as if it said 4096
    _edit_config(run, total_timesteps=budget, smoke=smoke)
    before = _tree(run)
    assert train.main(["--resume", str(run)]) == 2
    line = _one_line_error(capsys.readouterr(), "train.py")
    assert f"{run / 'config.json'} is invalid: --total-timesteps must be" in line
    assert f"got {budget}" in line and _tree(run) == before


def test_resume_below_what_was_trained_says_complete_at_its_steps(run, capsys, no_work):
    before = _tree(run)   # trained to 88; a budget of 40 lies within its last rollout
    assert train.main(["--resume", str(run), "--total-timesteps", "40"]) == 0
    out = capsys.readouterr().out
    assert f"run {run} is complete at 88 agent-steps per model" in out
    assert "--total-timesteps 40" in out and _tree(run) == before


def test_resume_far_below_what_was_trained_is_refused_with_its_steps(run, capsys, no_work):
    _only_model(run, _rewrite(run / "model_lambda0.01.zip",
                              edit_data=lambda d: d.update(num_timesteps=500)))
    before = _tree(run)
    assert train.main(["--resume", str(run)]) == 2
    line = _one_line_error(capsys.readouterr(), "train.py")
    assert "claims 500 agent-steps" in line and "--total-timesteps 88 plus one rollout" in line
    assert "it is complete at 500 agent-steps; --total-timesteps 500 leaves it as it is" in line
    assert _tree(run) == before
    assert train.main(["--resume", str(run), "--total-timesteps", "500"]) == 0   # as it says
    assert f"run {run} is complete at 500 agent-steps per model" in capsys.readouterr().out


def test_resume_of_a_smoke_run_takes_a_larger_budget(tmp_path):
    # --smoke set total_timesteps to 4096 again on every Config built from the saved one: a
    # --resume with --total-timesteps 8192 said "complete" at 4096
    smoke = training.Config(smoke=True, out=str(tmp_path))
    assert smoke.total_timesteps == 4096
    runs.write_json(tmp_path / "config.json", dataclasses.asdict(smoke))
    cli = training.Config(resume=str(tmp_path), total_timesteps=8192)
    cfg = training.resume_config(cli, {"resume", "total_timesteps"})
    assert cfg.smoke and cfg.total_timesteps == 8192
    assert {k: v for k, v in dataclasses.asdict(cfg).items()
            if k not in ("total_timesteps", "resume")} == \
        {k: v for k, v in dataclasses.asdict(smoke).items() if k not in ("total_timesteps",
                                                                         "resume")}
    again = training.resume_config(dataclasses.replace(cli, total_timesteps=250_000),
                                   {"resume"})   # no budget given: the saved 4096
    assert again.total_timesteps == 4096 and dataclasses.replace(again).total_timesteps == 4096


def test_two_resumes_of_one_folder_are_refused(run, capsys, no_work):
    import fcntl

    with open(run / runs.LOCK_NAME, "ab") as held:   # another train.py holds the run
        fcntl.flock(held.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert train.main(["--resume", str(run), "--total-timesteps", "176"]) == 2
        line = _one_line_error(capsys.readouterr(), "train.py")
        assert f"{run} is in use by another train.py" in line
    lock = runs.lock_run_dir(run)   # released: the next one may take it
    with pytest.raises(ValueError, match="in use"):
        runs.lock_run_dir(run)
    lock.close()


def test_resume_after_kill_9_is_not_blocked_by_the_left_lock(tmp_path, capsys, no_work):
    proc = subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--smoke", "--out",
                             str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        for line in proc.stdout:   # printed once the folder is made, locked and configured
            if line.startswith("run directory:"):
                break
        (run,) = tmp_path.iterdir()
        with pytest.raises(ValueError, match="in use"):   # the live run holds the lock
            runs.lock_run_dir(run)
        proc.send_signal(signal.SIGKILL)   # no clean-up of any kind
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert (run / runs.LOCK_NAME).is_file()   # the file stays; the lock went with the process
    with pytest.raises(AssertionError, match="work started"):   # past every check, lock too
        train.main(["--resume", str(run)])
    captured = capsys.readouterr()
    assert "in use" not in captured.err and f"run directory: {run}" in captured.out


# ------------------------------------------------------------------ 6. warnings
def test_warnings_never_precede_the_error_line(run, capsys, monkeypatch, no_work):
    import torch

    _only_model(run, _rewrite(run / "model_lambda0.01.zip",
                              edit_weights=lambda s: s.pop("action_net.bias")))
    real_load = torch.load

    def noisy_load(*args, **kwargs):
        warnings.warn("torch says something", UserWarning, stacklevel=2)
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", noisy_load)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert train.main(["--resume", str(run), "--total-timesteps", "176"]) == 2
    assert [str(w.message) for w in seen] == []
    _one_line_error(capsys.readouterr(), "train.py")

    monkeypatch.setattr(sweep_mod, "_quiet_ray_env",
                        lambda: warnings.warn("ray says something", UserWarning, stacklevel=2))
    pytest.importorskip("ray")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert sweep.main(["--address", "127.0.0.1:1", "--out", str(run.parent / "s")]) == 2
    assert [str(w.message) for w in seen] == []
    _one_line_error(capsys.readouterr(), "sweep.py")


_IGNORED_CTRL_C = """
import sys, time, weakref
from etc_envs.runs import interruptible
if sys.argv[1] == "interruptible":
    interruptible()
class Held: pass
def callback(ref):   # as importlib's module-lock callback when SIGINT lands in it
    raise KeyboardInterrupt
try:
    held = Held(); ref = weakref.ref(held, callback); del held
    for _ in range(2000):
        time.sleep(0.001)
    print("went on")
except KeyboardInterrupt:
    print("stopped")
"""


@pytest.mark.parametrize(("mode", "expected"), [("interruptible", "stopped"),
                                                ("plain", "went on")])
def test_a_ctrl_c_python_ignores_is_raised_again(tmp_path, mode, expected):
    """A KeyboardInterrupt raised in a weakref callback is "Exception ignored" by Python (a
    train.py run once went on to the end that way); after interruptible() it stops the run."""
    proc = subprocess.run([sys.executable, "-c", _IGNORED_CTRL_C, mode], capture_output=True,
                          text=True, cwd=ROOT, timeout=120, check=False)
    assert proc.stdout.strip() == expected, proc.stderr[-2000:]


_SWALLOWING_IMPORT = """
import importlib.abc, runpy, sys, time

class Swallow(importlib.abc.MetaPathFinder):
    # what a C extension did while it initialised: the Ctrl-C's KeyboardInterrupt, swallowed
    def find_spec(self, name, path=None, target=None):
        if name == "etc_envs.main_job":
            sys.meta_path.remove(self)
            try:   # the line inside: a Ctrl-C right after it is swallowed too
                print("importing", flush=True)
                time.sleep(10)
            except KeyboardInterrupt:
                if HOW == "import-error":   # numpy's PyCapsule_Import did this
                    raise ImportError('PyCapsule_Import could not import module "datetime"')
        return None

sys.meta_path.insert(0, Swallow())
HOW = sys.argv[3]
sys.argv = [sys.argv[1], "--smoke", "--out", sys.argv[2]]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


@pytest.mark.parametrize("how", ["swallowed", "import-error"])
def test_a_ctrl_c_an_import_swallowed_still_stops_train(tmp_path, how):
    def in_the_import(proc):
        assert proc.stdout.readline().strip() == "importing"

    rc, err = signalled([sys.executable, "-c", _SWALLOWING_IMPORT, str(ROOT / "train.py"),
                         str(tmp_path / "runs"), how], signal.SIGINT, in_the_import,
                        cwd=tmp_path, timeout=30)
    assert rc == 130, err
    assert err.strip().splitlines() == ["train.py: interrupted"], err
    assert not (tmp_path / "runs").exists()   # stopped before any work

"""Issue 9: policy files never run code, atomic checkpoints, contained names, checked inputs."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import math
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from zips import rewrite_zip, tiny_ppo

import sweep
import train
from etc_envs import runs, training
from etc_envs.baselines.learned import PRETRAINED, LearnedTrigger, load_model
from etc_envs.baselines.spec import parse_policy
from etc_envs.observation import OBS_DIM

OPT_IN = "--trust-policy-file"




# ------------------------------------------------------------------ helpers
class _Payload:
    """Unpickling this creates ``marker``: what an attacker's zip would run."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def _payload(marker: Path) -> str:
    import cloudpickle

    return base64.b64encode(cloudpickle.dumps(_Payload(marker))).decode()


def _rewrite(src: Path, dst: Path, edit_data=None, extra: dict | None = None,
             replace: dict | None = None) -> Path:
    """Copy an SB3 zip, editing its JSON ``data``, adding or replacing members."""
    return rewrite_zip(src, dst, edit_data=edit_data, extra=extra, replace=replace)


def _evil_zip(tmp_path: Path, marker: Path) -> Path:
    """The pretrained policy plus one extra ``data`` entry whose pickle creates ``marker``."""
    payload = {":type:": "<class 'int'>", ":serialized:": _payload(marker)}
    return _rewrite(PRETRAINED, tmp_path / "evil.zip", lambda d: d.update(extra=payload))


class _Env(gym.Env):
    """A stand-in environment with chosen spaces (for models of the wrong shape)."""

    def __init__(self, obs_dim: int = OBS_DIM, action_space=None) -> None:
        self.observation_space = gym.spaces.Box(-10, 10, (obs_dim,), np.float32)
        self.action_space = action_space or gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def _save(model, path: Path) -> Path:
    model.save(path)
    return path


@pytest.fixture(scope="module")
def zips(tmp_path_factory):
    """Small PPO, A2C and DQN models on the real VecEnv, and models of the wrong shape."""
    from stable_baselines3 import A2C, DQN, PPO

    out = tmp_path_factory.mktemp("zips")
    ppo = tiny_ppo()
    env = ppo.get_env()
    ppo.learn(88)  # parameters away from their initial values
    return {
        "ppo": _save(ppo, out / "ppo.zip"),
        "a2c": _save(A2C("MlpPolicy", env, n_steps=8, seed=0, device="cpu"), out / "a2c.zip"),
        "dqn": _save(DQN("MlpPolicy", env, buffer_size=100, seed=0, device="cpu"),
                     out / "dqn.zip"),
        "discrete3": _save(PPO("MlpPolicy", _Env(action_space=gym.spaces.Discrete(3)),
                               n_steps=8, batch_size=8, device="cpu"), out / "d3.zip"),
        "box_action": _save(PPO("MlpPolicy", _Env(action_space=gym.spaces.Box(-1, 1, (1,))),
                                n_steps=8, batch_size=8, device="cpu"), out / "box.zip"),
        "obs5": _save(PPO("MlpPolicy", _Env(obs_dim=5), n_steps=8, batch_size=8,
                          device="cpu"), out / "obs5.zip"),
    }


@pytest.fixture
def no_unpickling(monkeypatch):
    """Fail the test if SB3's loader unpickles any ``data`` entry."""
    from stable_baselines3.common import save_util

    def refuse(*args, **kwargs):
        raise AssertionError("cloudpickle.loads was called")

    monkeypatch.setattr(save_util.cloudpickle, "loads", refuse)


# ------------------------------------------------------------------ loading policies safely
@pytest.mark.parametrize("kind", ["ppo", "a2c", "dqn"])
def test_safe_load_predicts_like_sb3_and_unpickles_nothing(zips, kind, monkeypatch):
    import stable_baselines3 as sb3

    reference = getattr(sb3, kind.upper()).load(zips[kind], device="cpu")
    from stable_baselines3.common import save_util

    monkeypatch.setattr(save_util.cloudpickle, "loads",
                        lambda *a, **k: pytest.fail("cloudpickle.loads was called"))
    model = load_model(zips[kind])
    assert type(model).__name__ == kind.upper()
    obs = np.random.default_rng(1).uniform(-3, 3, (400, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0],
                                  reference.predict(obs, deterministic=True)[0])
    assert model.num_timesteps == reference.num_timesteps


def test_shipped_policy_loads_safely(no_unpickling):
    policy = LearnedTrigger(PRETRAINED)
    assert policy.model.observation_space.shape == (OBS_DIM,)
    # a threshold policy: one multiplier exponent per agent (its zip says so)
    assert parse_policy(str(PRETRAINED)).model.action_space == gym.spaces.Box(-1, 1, (1,),
                                                                             np.float32)


def test_evil_zip_is_refused_and_its_code_never_runs(tmp_path, capsys):
    from etc_envs.cli import main as cli

    marker = tmp_path / "marker"
    evil = _evil_zip(tmp_path, marker)
    for load in (load_model, LearnedTrigger, parse_policy):
        with pytest.raises(ValueError, match=OPT_IN) as exc:
            load(str(evil))
        assert "extra" in str(exc.value) and "\n" not in str(exc.value)
    assert not marker.exists()
    # the command line: one line, exit 2, and the payload did not run
    assert cli(["evaluate", "--scenario", "paper-sim-all", "--policy", str(evil),
                "--episodes", "1", "--horizon", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and OPT_IN in err[0]
    # train.py --warm-start validates the spec through parse_policy: rejected, nothing ran
    assert train.main(["--warm-start", str(evil), "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("train.py: error: --warm-start") and OPT_IN in err[0]
    assert not marker.exists() and not (tmp_path / "runs").exists()


def test_trust_opt_in_uses_sb3s_loader(tmp_path):
    # the opt-in does what it says: SB3's loader runs the pickles (only for trusted files)
    marker = tmp_path / "marker"
    evil = _evil_zip(tmp_path, marker)
    policy = parse_policy(str(evil), trust=True)
    assert marker.exists() and isinstance(policy, LearnedTrigger)


def test_payload_hidden_in_a_known_entry_is_never_unpickled(tmp_path, no_unpickling):
    marker = tmp_path / "marker"

    def poison(data):
        for key in ("policy_class", "observation_space", "action_space", "lr_schedule"):
            data[key][":serialized:"] = _payload(marker)

    model = load_model(_rewrite(PRETRAINED, tmp_path / "hidden.zip", poison))
    assert model.action_space == gym.spaces.Box(-1, 1, (1,), np.float32)
    assert not marker.exists()


def test_payload_in_the_weights_is_refused(tmp_path):
    import torch

    marker = tmp_path / "marker"
    buf = io.BytesIO()
    torch.save({"x": _Payload(marker)}, buf)
    bad = _rewrite(PRETRAINED, tmp_path / "weights.zip", replace={"policy.pth": buf.getvalue()})
    with pytest.raises(ValueError, match=OPT_IN):
        load_model(bad)
    assert not marker.exists()


@pytest.mark.parametrize("case", ["extra_member", "custom_activation", "custom_policy",
                                  "pickled_noise"])
def test_files_that_need_unpickling_name_the_opt_in(tmp_path, case, no_unpickling):
    def edit(data):
        if case == "custom_activation":
            data["policy_kwargs"] = {":type:": "<class 'dict'>", ":serialized:": "AAAA",
                                     "activation_fn": "<class 'mine.Swish'>"}
        elif case == "custom_policy":
            data["policy_class"]["__init__"] = "<function MyPolicy.__init__ at 0x1>"
        elif case == "pickled_noise":
            data["action_noise"] = {":type:": "<class 'mine.Noise'>", ":serialized:": "AAAA"}

    extra = {"payload.pkl": b"\x80\x04N."} if case == "extra_member" else None
    path = _rewrite(PRETRAINED, tmp_path / f"{case}.zip", edit, extra=extra)
    with pytest.raises(ValueError, match=OPT_IN):
        load_model(path)


@pytest.mark.parametrize("kind, words", [("discrete3", "Discrete(3)"),
                                         ("box_action", "Box of shape (1,)"),
                                         ("obs5", "shape (5,)")])
def test_wrong_spaces_are_clear_errors_with_or_without_trust(zips, kind, words):
    for trust in (False, True):
        with pytest.raises(ValueError, match="expected") as exc:
            load_model(zips[kind], trust=trust)
        assert OPT_IN not in str(exc.value)
        if not trust:
            assert words in str(exc.value)


@pytest.mark.parametrize("case", ["truncated", "garbage", "empty", "no_data", "data_not_json",
                                  "data_not_object", "missing_file", "directory",
                                  "no_weights"])
def test_damaged_files_are_clear_errors(tmp_path, case):
    raw = PRETRAINED.read_bytes()
    path = tmp_path / f"{case}.zip"
    if case == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif case == "garbage":
        path.write_bytes(os.urandom(4096))
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "no_data":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("policy.pth", b"")
    elif case == "data_not_json":
        _rewrite(PRETRAINED, path, replace={"data": b"{not json"})
    elif case == "data_not_object":
        _rewrite(PRETRAINED, path, replace={"data": b"[1, 2]"})
    elif case == "directory":
        path.mkdir()
    elif case == "no_weights":
        with zipfile.ZipFile(PRETRAINED) as zin, zipfile.ZipFile(path, "w") as zout:
            zout.writestr("data", zin.read("data"))
    with pytest.raises(ValueError) as exc:
        load_model(path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)


def test_learned_trigger_keeps_its_signature():
    policy = LearnedTrigger(PRETRAINED, False, trust=False)
    assert policy.deterministic is False
    with pytest.raises(TypeError):
        LearnedTrigger(PRETRAINED, True, False)  # trust is keyword-only


# ------------------------------------------------------------------ train.py checkpoints
def _tiny_cfg(train, tmp_path, **kw):
    base = dict(scenarios=("paper-sim-all",), eval_scenarios=("paper-sim-all",),
                lambdas=(0.01,), teams=1, n_steps=8, n_minibatches=1, n_epochs=1,
                horizon=1.0, warm_start="none", total_timesteps=352, checkpoint_freq=88,
                train_seeds=1, action="binary", select="last",
                progress=False, out=str(tmp_path))
    return train.Config(**{**base, **kw})


def _weights(path):
    import torch

    with zipfile.ZipFile(path) as zf:
        return torch.load(io.BytesIO(zf.read("policy.pth")), weights_only=True)


def test_resume_falls_back_past_a_damaged_checkpoint_without_unpickling(
        tmp_path, capsys, no_unpickling):
    run = tmp_path / "run"
    run.mkdir()
    training.train_one(_tiny_cfg(train, tmp_path), 0.01, run)
    ckpts = run / "checkpoints" / "lambda0.01"
    names = sorted(p.name for p in ckpts.iterdir())
    assert names == [f"lambda0.01_{k}_steps.zip" for k in (176, 264, 352, 88)]  # no temp files
    assert [p.name for p in run.iterdir() if p.name.startswith(".")] == []
    # a save cut short: the newest checkpoint truncated, the final model gone
    newest = ckpts / "lambda0.01_352_steps.zip"
    newest.write_bytes(newest.read_bytes()[:1000])
    (run / "model_lambda0.01.zip").unlink()
    capsys.readouterr()
    resumed = _tiny_cfg(train, tmp_path, resume=str(run), total_timesteps=264)
    final = training.train_one(resumed, 0.01, run)
    out, err = capsys.readouterr()
    assert f"skipping {newest}" in err
    assert f"from {ckpts / 'lambda0.01_264_steps.zip'} at 264 agent-steps" in out
    # nothing left to train: the final model holds exactly the checkpoint's weights and counts
    a, b = _weights(final), _weights(ckpts / "lambda0.01_264_steps.zip")
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)
    data = json.loads(zipfile.ZipFile(final).read("data"))
    old = json.loads(zipfile.ZipFile(ckpts / "lambda0.01_264_steps.zip").read("data"))
    assert data["num_timesteps"] == 264 and data["_n_updates"] == old["_n_updates"] > 0
    # every saved zip damaged: a clear error, not a fresh start
    for path in [*ckpts.iterdir(), final]:
        path.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="none of the 5 saved models"):
        runs.find_resume_point(run, "lambda0.01")


def test_resume_never_runs_code_in_a_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    cfg = _tiny_cfg(train, tmp_path, total_timesteps=88, checkpoint_freq=10**6)
    model = training.train_one(cfg, 0.01, run)
    marker = tmp_path / "marker"
    payload = {":type:": "<class 'int'>", ":serialized:": _payload(marker)}

    def poison(data):
        data["extra"] = payload
        data["policy_class"][":serialized:"] = payload[":serialized:"]

    poisoned = _rewrite(model, tmp_path / "p.zip", poison)
    os.replace(poisoned, model)
    training.train_one(_tiny_cfg(train, tmp_path, resume=str(run), total_timesteps=88), 0.01, run)
    assert "at 88 agent-steps" in capsys.readouterr().out
    assert not marker.exists()


def test_saves_are_atomic(tmp_path):
    path = tmp_path / "model.zip"
    path.write_bytes(b"the previous good file")

    class Crashing:
        def save(self, fh):
            fh.write(b"half a zip")
            raise OSError("No space left on device")

    with pytest.raises(OSError, match="No space"):
        runs.save_model_atomic(Crashing(), path)
    assert path.read_bytes() == b"the previous good file"

    class Writer:
        def save(self, fh):
            fh.write(b"new")

    real_replace = os.replace

    def crash_on_rename(src, dst):
        raise OSError("disk full")

    os.replace = crash_on_rename
    try:
        with pytest.raises(OSError, match="disk full"):
            runs.save_model_atomic(Writer(), path)
    finally:
        os.replace = real_replace
    assert path.read_bytes() == b"the previous good file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temp file left
    runs.save_model_atomic(Writer(), path)
    assert path.read_bytes() == b"new"


def test_json_is_written_strictly(tmp_path):
    with pytest.raises(ValueError):
        runs.write_json(tmp_path / "a.json", {"x": math.nan})
    assert not (tmp_path / "a.json").exists()
    runs.write_json(tmp_path / "b.json", {"x": math.nan, "y": np.float64(np.inf),
                                           "z": [np.int64(3)]}, sanitise=True)
    text = (tmp_path / "b.json").read_text()
    assert json.loads(text) == {"x": None, "y": None, "z": [3]} and "NaN" not in text


# ------------------------------------------------------------------ train.py inputs
BAD_TRAIN = [
    ["--lambdas", "nan"], ["--lambdas", "inf"], ["--lambdas", "1e7"], ["--lambdas", "-0.1"],
    ["--lambdas", "0.01", "0.01"], ["--learning-rate", "nan"], ["--learning-rate", "0"],
    ["--learning-rate", "-1"], ["--gamma", "2"], ["--gamma", "0"], ["--gamma", "nan"],
    ["--gae-lambda", "1.5"], ["--ent-coef", "nan"], ["--horizon", "1e-9"],
    ["--horizon", "nan"], ["--horizon", "inf"], ["--horizon", "1e6"],
    ["--distribution", "random-dag", "--horizon", "0.001"], ["--safety-threshold", "nan"],
    ["--teams", "0"], ["--n-steps", "0"], ["--n-epochs", "0"], ["--total-timesteps", "0"],
    ["--checkpoint-freq", "0"], ["--seed", "-1"], ["--seed", str(2**40)],
    ["--exp-name", "../../../x"], ["--exp-name", "a/b"], ["--exp-name", ".hidden"],
    ["--exp-name", ""], ["--eval-scenarios", "nope"], ["--scenarios", "paper-sim-all",
                                                        "paper-sim-all"],
    ["--distribution", "x"], ["--reward", "x"], ["--objective", "x"], ["--warm-start", "nope"],
    ["--warm-start", "missing.zip"], ["--teams", "x"], ["--gamma", "x"], ["--bogus"],
    ["--action", "threshold", "--action-range", "1.0000000000000002"],
    ["--action", "threshold", "--action-range", "1e7"], ["--lambdas", "0", "-0"],
    ["--exp-name", "x" * 300],
]


@pytest.mark.parametrize("argv", BAD_TRAIN, ids=" ".join)
def test_train_bad_input_is_one_line_exit_2_before_any_work(tmp_path, capsys, argv):
    _assert_refused_before_any_work(train.main, "train.py", argv, tmp_path / "runs", capsys)


def _assert_refused_before_any_work(main, prog, argv, out, capsys):
    """``main`` exits 2 with one ``PROG: error: ... (see --help)`` line and writes nothing."""
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith(f"{prog}: error: ") and err[0].endswith("(see --help)")
    assert captured.out == "" and not out.exists()


def test_train_out_must_be_a_writable_folder(tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("x")
    for out in (afile, afile / "below"):
        assert train.main(["--out", str(out)]) == 2
        assert "is not a directory" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--out"):
        train.Config(out=str(afile))   # the library checks the same


@contextlib.contextmanager
def read_only_folder(path):
    """A folder nobody may write in: ``chmod 555``, or for root (who ignores modes) the
    immutable attribute (``chattr +i``), which binds root too."""
    path.mkdir()
    if not (hasattr(os, "geteuid") and os.geteuid() == 0):
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(0o755)
        return
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(path)],
                                        capture_output=True).returncode != 0:
        pytest.skip("running as root on a filesystem without chattr +i: no read-only folder")
    try:
        yield path
    finally:
        subprocess.run([chattr, "-i", str(path)], check=True)


def test_train_out_read_only_folder(tmp_path, capsys):
    with read_only_folder(tmp_path / "ro") as ro:
        with pytest.raises(OSError):   # it really is read-only for this process
            (ro / "probe").mkdir()
        assert train.main(["--out", str(ro / "runs")]) == 2
        assert "is not writable" in capsys.readouterr().err
        assert not (ro / "runs").exists()


def test_config_checks_itself():
    for kwargs in ({"gamma": 2.0}, {"lambdas": (math.nan,)}, {"teams": 0}, {"seed": 1.5},
                   {"lambdas": ("x",)}, {"progress": "yes"}, {"exp_name": "../x"}):
        with pytest.raises(ValueError):
            train.Config(**kwargs)
    assert train.Config(lambdas=[0.01]).lambdas == (0.01,)   # JSON lists are tuples
    assert train.Config(seed=np.int64(3), gamma=np.float32(0.5)).seed == 3  # NumPy numbers


def test_run_folders_stay_inside_out(tmp_path):
    for name in ("../x", "a/b", "..", ".", "", "/abs"):
        with pytest.raises(ValueError, match="plain folder name"):
            runs.unique_run_dir(tmp_path / "out", name)
    assert runs.unique_run_dir(tmp_path / "out", "ok").parent == tmp_path / "out"


def _config_text(train, tmp_path, **changes) -> str:
    import dataclasses

    saved = dataclasses.asdict(train.Config(out=str(tmp_path)))
    saved.update(changes)
    return json.dumps(saved)


@pytest.mark.parametrize("case", ["missing_dir", "no_config", "garbage", "not_object",
                                  "incomplete", "unknown_field", "nan_lambda", "gamma_2",
                                  "bad_type", "escaping_name", "trust_from_file"])
def test_train_bad_resume_folder_is_one_line_exit_2(tmp_path, capsys, case):
    run = tmp_path / "run"
    run.mkdir()
    config = run / "config.json"
    marker = tmp_path / "marker"
    if case == "missing_dir":
        run = tmp_path / "nope"
    elif case == "garbage":
        config.write_bytes(b"\x00\xff garbage")
    elif case == "not_object":
        config.write_text("[1, 2, 3]")
    elif case == "incomplete":
        saved = json.loads(_config_text(train, tmp_path))
        del saved["lambdas"]
        config.write_text(json.dumps(saved))
    elif case == "unknown_field":
        config.write_text(_config_text(train, tmp_path, surprise=1))
    elif case == "nan_lambda":
        config.write_text(_config_text(train, tmp_path, lambdas=[math.nan]))  # writes NaN
    elif case == "gamma_2":
        config.write_text(_config_text(train, tmp_path, gamma=2))
    elif case == "bad_type":
        config.write_text(_config_text(train, tmp_path, total_timesteps="lots"))
    elif case == "escaping_name":
        config.write_text(_config_text(train, tmp_path, exp_name="../../x"))
    elif case == "trust_from_file":
        # a crafted run folder cannot switch the opt-in on: the zip is still refused
        evil = _evil_zip(tmp_path, marker)
        config.write_text(_config_text(train, tmp_path, trust_policy_file=True,
                                       warm_start=str(evil)))
    assert train.main(["--resume", str(run), "--no-progress"]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, captured.err
    assert err[0].startswith("train.py: error: --resume") and "Traceback" not in captured.err
    assert not marker.exists()


# ------------------------------------------------------------------ sweep.py inputs
BAD_SWEEP = [
    ["--eval-horizon", "nan"], ["--eval-horizon", "1e-9"], ["--horizon", "inf"],
    ["--lambdas", "nan"], ["--lambdas", "1e7"], ["--lambdas", "-1"], ["--lambdas", "1", "1"],
    ["--teams", "0"], ["--total-timesteps", "0"], ["--eval-episodes", "0"], ["--seeds", "-1"],
    ["--seeds", "1", "1"], ["--num-cpus", "0"], ["--cpus-per-trial", "nan"],
    ["--cpus-per-trial", "0"], ["--name", "../x"], ["--name", "a/b"], ["--name", ".."],
    ["--scenarios", "nope"], ["--eval-scenarios", "nope"], ["--teams", "x"], ["--bogus"],
]


@pytest.mark.parametrize("argv", BAD_SWEEP, ids=" ".join)
def test_sweep_bad_input_is_one_line_exit_2_before_any_work(tmp_path, capsys, argv):
    _assert_refused_before_any_work(sweep.main, "sweep.py", argv, tmp_path / "sweeps", capsys)


def test_sweep_out_must_be_a_folder(tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("x")
    for flag in ("--out", "--storage"):
        assert sweep.main([flag, str(afile)]) == 2
        assert "is not a directory" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["ppo", "a2c", "dqn", "shipped"])
def test_a_learned_policy_acts_exactly_as_sb3_predicts(zips, kind):
    """LearnedTrigger.act runs an MlpPolicy's actor layers itself (no predict() bookkeeping):
    bit for bit SB3's deterministic predict, for PPO and A2C (binary), DQN (through
    predict) and the shipped threshold policy with its weights moved off the start."""
    import torch

    policy = LearnedTrigger(PRETRAINED if kind == "shipped" else zips[kind])
    if kind == "shipped":   # the shipped head is zero (its base rule): move every layer
        gen = torch.Generator().manual_seed(3)
        with torch.no_grad():
            for module in policy.model.policy.modules():
                if isinstance(module, torch.nn.Linear):
                    module.weight.copy_(0.2 * torch.randn(module.weight.shape, generator=gen))
    obs = np.random.default_rng(2).uniform(-3, 3, (400, OBS_DIM)).astype(np.float32)
    want = policy.model.predict(obs, deterministic=True)[0]
    got = policy.act(obs)
    assert np.array_equal(got, want) and got.dtype == want.dtype
    assert len(np.unique(got)) > 1   # the actions vary: a constant would prove nothing
    assert bool(policy._layers) == (kind in ("ppo", "a2c", "shipped"))   # DQN: predict()


def _members(src: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(src) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _hostile_zip(kind: str, dst: Path) -> Path:
    """The shipped policy made hostile in one way (each was an internal error)."""
    members = _members(PRETRAINED)
    data = json.loads(members["data"])
    if kind == "deep-json":
        members["data"] = b'{"a": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    elif kind == "huge-int":
        members["data"] = b'{"a": ' + b"9" * 5000 + b"}"
    elif kind in ("dict-activation", "list-activation"):
        pk = data.get("policy_kwargs") or {}
        pk = dict(pk) if isinstance(pk, dict) else {}
        pk["activation_fn"] = {"x": 1} if kind == "dict-activation" else [1, 2]
        data["policy_kwargs"] = pk
        members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)
    raw = bytearray(dst.read_bytes())
    if kind in ("unknown-compression", "encrypted"):
        # patch the central directory entry of "data": method 99 (unknown) or flag bit 0
        pos = 0
        while (pos := raw.find(b"PK\x01\x02", pos)) != -1:
            name_len = int.from_bytes(raw[pos + 28:pos + 30], "little")
            if raw[pos + 46:pos + 46 + name_len] == b"data":
                if kind == "encrypted":
                    raw[pos + 8] |= 0x1
                else:
                    raw[pos + 10:pos + 12] = (99).to_bytes(2, "little")
            pos += 4
        dst.write_bytes(bytes(raw))
    return dst


@pytest.mark.parametrize("kind", ["deep-json", "huge-int", "dict-activation", "list-activation",
                                  "unknown-compression", "encrypted"])
def test_a_hostile_policy_zip_is_one_line_exit_2(kind, tmp_path, capsys):
    path = _hostile_zip(kind, tmp_path / f"{kind}.zip")
    from etc_envs.cli import main

    rc = main(["evaluate", "--scenario", "paper-sim-all", "--policy", str(path),
               "--episodes", "1", "--horizon", "0.05", "--json"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "internal error" not in err and "Traceback" not in err and len(err.splitlines()) == 1
    with pytest.raises(ValueError):
        parse_policy(str(path))


def test_a_long_out_folder_and_a_deeply_nested_resume_config_are_one_line(tmp_path, capsys):
    assert train.main(["--out", str(tmp_path / ("x" * 300)), "--smoke"]) == 2
    assert "has 300 characters" in capsys.readouterr().err
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    assert train.main(["--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "nested too deeply" in err and "Traceback" not in err
    (run / "config.json").write_text('{"seed": ' + "9" * 5000 + "}")
    assert train.main(["--resume", str(run)]) == 2
    assert "not readable JSON" in capsys.readouterr().err

"""Issue 29: policy zips whose parts disagree, malformed etc_envs.json, plain threshold zips.

Each refusal is one ``ValueError`` line naming the file, the field or the mismatch and what is
accepted; on the command line ``etc-envs: error: ...`` and exit status 2.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from zips import read_meta, rewrite_zip, tiny_ppo, with_meta

from etc_envs import make_scenario
from etc_envs.baselines.learned import (
    PRETRAINED,
    LearnedTrigger,
    load_model,
    read_policy_meta,
)
from etc_envs.baselines.spec import parse_policy
from etc_envs.baselines.triggers import Predictive
from etc_envs.cli import main
from etc_envs.observation import OBS_DIM

OPT_IN = "--trust-policy-file"


def _cli(path: Path | str, *extra: str) -> list[str]:
    """``etc-envs evaluate`` of the policy zip ``path``: its argv."""
    return ["evaluate", "--scenario", "paper-sim-all", "--policy", str(path), "--episodes",
            "1", "--horizon", "0.2", "--json", *extra]


def _one_line(capsys: pytest.CaptureFixture[str], rc: int) -> str:
    err = capsys.readouterr().err
    assert rc == 2, err[-2000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("etc-envs: error: "), err[-2000:]
    assert "Traceback" not in err and "internal error" not in err
    return lines[0]


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A binary PPO (net_arch [16, 16]), a DQN, and a threshold PPO saved by plain ``save()``."""
    import warnings

    from stable_baselines3 import DQN

    out = tmp_path_factory.mktemp("models")
    ppo = tiny_ppo()
    ppo.save(out / "ppo.zip")
    DQN("MlpPolicy", ppo.get_env(), buffer_size=100, seed=0, device="cpu").save(out / "dqn.zip")
    threshold = tiny_ppo(action="threshold", base=Predictive(0.002).rule())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        threshold.learn(total_timesteps=64)
    threshold.save(out / "threshold.zip")   # plain SB3: no etc_envs.json
    return {"ppo": out / "ppo.zip", "dqn": out / "dqn.zip",
            "threshold": out / "threshold.zip"}


def _weights(path: Path) -> bytes:
    with zipfile.ZipFile(path) as archive:
        return archive.read("policy.pth")


# ------------------------------------------------------------------ 1: data vs weights
def _mismatch(kind: str, models: dict[str, Path], dst: Path) -> Path:
    """A copy of a model whose data claims something its weights are not."""
    import torch

    ppo, dqn = models["ppo"], models["dqn"]
    if kind == "dqn-weights-in-ppo":
        return rewrite_zip(ppo, dst, replace={"policy.pth": _weights(dqn)})
    if kind == "ppo-weights-in-dqn":
        return rewrite_zip(dqn, dst, replace={"policy.pth": _weights(ppo)})
    if kind == "policy-class":
        def dqn_class(data):
            data["policy_class"]["__module__"] = "stable_baselines3.dqn.policies"
            data["policy_class"]["__init__"] = "<function DQNPolicy.__init__ at 0x1>"
        return rewrite_zip(ppo, dst, edit_data=dqn_class)
    if kind == "observation":   # the first layer takes 12 inputs, the data says 18
        def narrow(state):
            key = "mlp_extractor.policy_net.0.weight"
            state[key] = state[key][:, :12].clone()
        return rewrite_zip(ppo, dst, edit_weights=narrow)
    if kind == "action-n":   # three logits, the data says Discrete(2)
        def widen(state):
            state["action_net.weight"] = torch.cat([state["action_net.weight"]] * 2)[:3]
            state["action_net.bias"] = torch.cat([state["action_net.bias"]] * 2)[:3]
        return rewrite_zip(ppo, dst, edit_weights=widen)
    if kind == "gaussian-in-binary":
        return rewrite_zip(ppo, dst, edit_weights=lambda s: s.update(log_std=torch.zeros(1)))
    if kind == "net-arch":
        return rewrite_zip(ppo, dst, edit_data=lambda d: d.update(
            policy_kwargs={"net_arch": [64, 64]}))
    if kind == "critic-arch":
        return rewrite_zip(ppo, dst, edit_data=lambda d: d.update(
            policy_kwargs={"net_arch": {"pi": [16, 16], "vf": [32]}}))
    if kind == "net-arch-type":
        return rewrite_zip(ppo, dst, edit_data=lambda d: d.update(
            policy_kwargs={"net_arch": "abc"}))
    if kind == "not-a-state-dict":
        buf = io.BytesIO()
        torch.save([torch.zeros(2)], buf)
        return rewrite_zip(ppo, dst, replace={"policy.pth": buf.getvalue()})
    field, value = {"learning-rate": ("learning_rate", "abc"),
                    "learning-rate-nan": ("learning_rate", float("nan")),
                    "clip-range": ("clip_range", -1),
                    "clip-range-null": ("clip_range", None),
                    "clip-range-vf": ("clip_range_vf", "x")}[kind]
    return rewrite_zip(ppo, dst, edit_data=lambda d: d.update({field: value}))


@pytest.mark.parametrize("kind, words", [
    ("dqn-weights-in-ppo", "declares PPO with the policy class ActorCriticPolicy, but "
                           "policy.pth holds the weights of an SB3 DQNPolicy"),
    ("ppo-weights-in-dqn", "declares DQN with the policy class DQNPolicy, but policy.pth "
                           "holds the weights of an SB3 ActorCriticPolicy"),
    ("policy-class", "names the policy class DQNPolicy but its other entries are PPO's"),
    ("observation", f"observation space of shape ({OBS_DIM},) but policy.pth's first layer "
                    "(mlp_extractor.policy_net.0.weight) takes 12 inputs"),
    ("action-n", "action space Discrete(2) but policy.pth's action head (action_net.weight) "
                 "has 3 outputs"),
    ("gaussian-in-binary", "action space Discrete(2) but policy.pth holds a Gaussian's "
                           "log_std"),
    ("net-arch", "net_arch declares the actor's hidden layers [64, 64], but policy.pth's are "
                 "[16, 16]"),
    ("critic-arch", "net_arch declares the critic's hidden layers [32], but policy.pth's are "
                    "[16, 16]"),
    ("net-arch-type", "policy_kwargs net_arch is 'abc'; SB3 builds an MLP from a list of "
                      "layer widths"),
    ("not-a-state-dict", "policy.pth is not a state dict of named tensors"),
    ("learning-rate", "data field 'learning_rate' is 'abc'; SB3 accepts a finite number >= 0"),
    ("learning-rate-nan", "data field 'learning_rate' is nan; SB3 accepts a finite number"),
    ("clip-range", "data field 'clip_range' is -1; SB3 accepts a finite number > 0"),
    ("clip-range-null", "data field 'clip_range' is None; SB3 accepts a finite number > 0"),
    ("clip-range-vf", "data field 'clip_range_vf' is 'x'; SB3 accepts null or a finite"),
])
def test_a_zip_whose_data_and_weights_disagree_is_one_line_naming_the_mismatch(
        kind, words, models, tmp_path, capsys):
    path = _mismatch(kind, models, tmp_path / f"{kind}.zip")
    for load in (load_model, LearnedTrigger, parse_policy):
        with pytest.raises(ValueError) as exc:
            load(str(path))
        message = str(exc.value)
        assert words in message and str(path) in message and "\n" not in message, message
        assert OPT_IN not in message   # trusting the file would not make it consistent
    assert words in _one_line(capsys, main(_cli(path)))


def test_training_settings_that_cannot_match_the_weights_are_harmless(models, tmp_path):
    """The learning-rate and clip-range schedules are training settings: no weight holds
    them (the optimizer state's learning rate is overwritten by the schedule at SB3's next
    update) and predicting never reads them, so a file whose schedules disagree with its
    optimizer state, or that stores a schedule other than a constant, loads and acts as
    the original does."""
    def odd(data):
        data["learning_rate"] = 0.5   # the optimizer state says 3e-4
        data["clip_range"] = {":type:": "<class 'stable_baselines3.common.utils."
                                        "FloatSchedule'>", ":serialized:": "AAAA",
                              "value_schedule": "LinearSchedule(start=0.2, end=0.0)"}

    path = rewrite_zip(models["ppo"], tmp_path / "odd.zip", edit_data=odd)
    model, reference = load_model(path), load_model(models["ppo"])
    assert model.learning_rate == 0.5 and model.clip_range(1.0) == 0.2   # SB3's default
    obs = np.random.default_rng(0).uniform(-3, 3, (300, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0],
                                  reference.predict(obs, deterministic=True)[0])


def test_the_shipped_and_trained_models_still_load(models):
    for path in (PRETRAINED, models["ppo"], models["dqn"]):
        LearnedTrigger(path)


# ------------------------------------------------------------------ 2: etc_envs.json fields
@pytest.mark.parametrize("field, value, words", [
    ("features", 5, "field 'features' must be a list of the observation's feature names, "
                    "got 5"),
    ("features", {"a": 1}, "field 'features' must be a list"),
    ("bases", ["predictive:0.002"], "field 'bases' must be an object {scenario: SPEC}"),
    ("bases", "predictive:0.002", "field 'bases' must be an object {scenario: SPEC}"),
    ("bases", None, "field 'bases' must be an object {scenario: SPEC} of "
                    "predictive:DELTA[,leader=C] or mixed:SIGMA,C0[,leader=C] rules, got None"),
    ("bases", {"paper-sim-all": "etc"}, "scenario 'paper-sim-all' has 'etc', not a base rule"),
    ("bases", {"paper-sim-all": "periodic:0.1"}, "has 'periodic:0.1', not a base rule"),
    ("bases", {"paper-sim-all": "lookahead:0.3:predictive:0.002"},
     "has 'lookahead:0.3:predictive:0.002', not a base rule"),
    ("bases", {"paper-sim-all": "pretrained"}, "has 'pretrained', not a base rule"),
    ("bases", {"paper-sim-all": 3}, "has 3, not a base rule"),
    ("bases", {"paper-sim-all": "predictive:-1"}, "field 'bases': scenario 'paper-sim-all': "
                                                  "predictive delta must be a positive"),
    ("action_range", "abc", "field 'action_range' must be a number in [1.01, 1e+06]"),
    ("action_range", None, "field 'action_range' must be a number in [1.01, 1e+06]"),
    ("action_range", [4], "field 'action_range' must be a number in [1.01, 1e+06] (R: the "
                          "multiplier R^a spans [1/R, R]), got [4]"),
    ("action_range", 1.0, "field 'action_range' must be a number in [1.01, 1e+06]"),
    ("action_range", float("nan"), "field 'action_range' must be a number"),
    ("price", "abc", "field 'price' must be a finite number >= 0"),
    ("base_family", "etc", "field 'base_family' must be 'predictive', 'mixed' or null"),
    ("hold", 3, "field 'hold' (or null) must be one of 'zero', 'first_order', "),
    ("action", ["x"], "field 'action' must be 'binary' or 'threshold'"),
])
def test_a_malformed_etc_envs_json_field_is_one_line_naming_it(field, value, words, tmp_path,
                                                               capsys):
    meta = {**read_meta(PRETRAINED), field: value}
    path = with_meta(PRETRAINED, tmp_path / "meta.zip", meta)
    for load in (read_policy_meta, LearnedTrigger, parse_policy):
        with pytest.raises(ValueError) as exc:
            load(str(path))
        message = str(exc.value)
        assert words in message and f"{path}: etc_envs.json" in message, message
        assert "\n" not in message
    assert words in _one_line(capsys, main(_cli(path)))


# ------------------------------------------------------------------ 3: plain threshold zips
def test_a_plain_threshold_zip_runs_with_an_explicit_base(models, capsys):
    import stable_baselines3 as sb3

    path = models["threshold"]
    assert read_meta(path) == {}
    policy = parse_policy(path)
    assert policy.continuous and policy.bases == {} and policy.hold is None
    # its actions are SB3's own, bit for bit
    obs = np.random.default_rng(1).uniform(-3, 3, (200, OBS_DIM)).astype(np.float32)
    want = sb3.PPO.load(path, device="cpu").predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(policy.act(obs), want)
    bound = policy.for_scenario(make_scenario("paper-sim-all"), base="predictive:0.002")
    assert bound.base == Predictive(0.002).rule() and bound.hold == "first_order"
    assert LearnedTrigger(path, base="predictive:0.002").for_scenario("x").base.level == 0.002
    # the command line: --base runs it; without one, one line says what the file lacks
    assert main(_cli(path, "--base", "predictive:0.002")) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["finite"] and result["events_total"] > 0
    line = _one_line(capsys, main(_cli(path)))
    assert ("saved without an etc_envs.json member (train.py writes it: action, bases "
            "{scenario: SPEC}, action_range, hold)") in line
    assert "--base SPEC (e.g. --base predictive:0.002)" in line


def test_load_model_of_a_plain_threshold_zip_says_what_it_lacks(models):
    # load_model checks the action space by the metadata alone, and says how to load it
    with pytest.raises(ValueError, match=r"expected Discrete\(2\)") as exc:
        load_model(models["threshold"])
    message = str(exc.value)
    assert "an etc_envs.json member (\"action\": \"threshold\"" in message
    assert "LearnedTrigger(path, base=SPEC) or --policy with --base SPEC" in message


def test_metadata_that_says_binary_for_a_box_model_names_itself(models, tmp_path):
    path = with_meta(models["threshold"], tmp_path / "said.zip", {"action": "binary"})
    with pytest.raises(ValueError, match=r"expected Discrete\(2\) \(hold / broadcast\) "
                                         r"\(its etc_envs.json says action 'binary'\)"):
        LearnedTrigger(path)


# ------------------------------------------------------------------ 4: paths
def test_a_missing_policy_path_says_no_such_file(tmp_path, capsys):
    for spec in (Path("/nonexistent/x.zip"), "/nonexistent/x.zip", Path("/nonexistent/x")):
        with pytest.raises(ValueError, match=f"^no such policy file: {spec}; "):
            parse_policy(spec)
    assert "error: no such policy file: /nonexistent/x.zip;" in _one_line(
        capsys, main(_cli("/nonexistent/x.zip")))


def test_parse_policy_takes_a_path_object(tmp_path):
    policy = parse_policy(PRETRAINED)
    assert isinstance(policy, LearnedTrigger) and policy.spec == str(PRETRAINED)
    copy = tmp_path / "model"   # a Path is a model zip's whatever its suffix
    copy.write_bytes(PRETRAINED.read_bytes())
    assert parse_policy(copy).continuous
    with pytest.raises(ValueError, match="not a readable zip archive"):
        parse_policy(Path(__file__))
    for bad in (5, None, b"x.zip"):
        with pytest.raises(ValueError, match="policy spec must be a string or a path"):
            parse_policy(bad)


# ------------------------------------------------------------------ 5: torch threads
def test_inference_runs_on_one_torch_thread_and_restores_the_count(models, monkeypatch,
                                                                   capsys, request):
    import torch

    seen: list[int] = []
    forward, predict = LearnedTrigger._forward, type(load_model(models["dqn"])).predict

    def counted(fn):
        def wrapper(*args, **kwargs):
            seen.append(torch.get_num_threads())
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(LearnedTrigger, "_forward", counted(forward))
    before = torch.get_num_threads()
    torch.set_num_threads(2)   # the caller's count (this test's process may run on one)
    request.addfinalizer(lambda: torch.set_num_threads(before))
    # the command line's evaluate of the shipped policy (its layers run directly)
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "pretrained",
                 "--episodes", "1", "--horizon", "0.2", "--json"]) == 0
    capsys.readouterr()
    assert seen and set(seen) == {1} and torch.get_num_threads() == 2
    # a DQN acts through SB3's predict(): on one thread too
    seen.clear()
    dqn = LearnedTrigger(models["dqn"])
    monkeypatch.setattr(type(dqn.model), "predict", counted(predict))
    dqn.act(np.zeros((5, OBS_DIM), np.float32))
    assert seen == [1] and torch.get_num_threads() == 2

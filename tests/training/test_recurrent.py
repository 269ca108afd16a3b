"""A recurrent learned trigger (sb3-contrib's RecurrentPPO): trains, saves, loads, evaluates."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("sb3_contrib")

from etc_envs.baselines.learned import LearnedTrigger, load_model  # noqa: E402
from etc_envs.baselines.spec import parse_policy  # noqa: E402
from etc_envs.checks import UsageError  # noqa: E402
from etc_envs.experiments import metrics  # noqa: E402
from etc_envs.observation import OBS_DIM, observation_features  # noqa: E402
from etc_envs.scenarios import make_scenario  # noqa: E402

BASE = "predictive:0.002"
SCENARIO = "paper-sim-all"


def _cfg(tmp_path, **kw):
    from etc_envs.training import Config

    return Config(out=str(tmp_path / "runs"), algo="recurrent-ppo", scenarios=(SCENARIO,),
                  eval_scenarios=(SCENARIO,), base=BASE, horizon=1.0, teams=1, n_steps=16,
                  total_timesteps=400, lambdas=(1e-3,), train_seeds=1, lstm_hidden_size=8,
                  progress=False, **kw)


@pytest.fixture(scope="module")
def recurrent_zip(tmp_path_factory):
    """A tiny RecurrentPPO threshold policy on the feedback observation, as train.py saves it."""
    from etc_envs.envs.sb3_vec_env import TriggerVecEnv
    from etc_envs.runs import save_model_atomic
    from etc_envs.training import build_model, policy_meta, task_specs

    tmp = tmp_path_factory.mktemp("recurrent")
    cfg = _cfg(tmp, observation="feedback")
    tasks = task_specs(cfg, 1e-3, [make_scenario(SCENARIO, horizon=1.0)])
    env = TriggerVecEnv(tasks, teams=1, seed=0)
    model = build_model(cfg, env, tmp)
    assert type(model).__name__ == "RecurrentPPO"
    model.learn(300)
    with_weights = np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])
    assert np.isfinite(with_weights).all()
    path = tmp / "model.zip"
    save_model_atomic(model, path, meta=policy_meta(cfg, 1e-3, tasks))
    return path


def test_config_checks_the_new_flags(tmp_path):
    with pytest.raises(UsageError, match="--algo must be"):
        _cfg(tmp_path).__class__(out=str(tmp_path), algo="sac")
    with pytest.raises(UsageError, match="--observation must be"):
        _cfg(tmp_path, observation="nope")
    with pytest.raises(UsageError, match="behaviour cloning into an LSTM"):
        _cfg(tmp_path, warm_start="etc")


def test_a_recurrent_policy_loads_without_unpickling_and_evaluates(recurrent_zip):
    model = load_model(recurrent_zip)          # the safe loader (trust=False)
    assert type(model).__name__ == "RecurrentPPO"
    assert model.observation_space.shape == (OBS_DIM + 3,)
    policy = parse_policy(str(recurrent_zip))
    assert isinstance(policy, LearnedTrigger) and policy.recurrent
    assert policy.observation == "feedback"
    bound = policy.for_scenario(make_scenario(SCENARIO))
    res = metrics.evaluate(make_scenario(SCENARIO, horizon=1.0), bound, episodes=2, seed=3,
                           price=1e-3)
    assert np.isfinite(res.mean_disagreement) and res.events_total > 0


def test_the_meta_names_the_feedback_table(recurrent_zip):
    from etc_envs.baselines.learned import read_policy_meta

    meta = read_policy_meta(recurrent_zip)
    assert meta["features"] == list(observation_features("feedback"))
    assert meta["observation"] == "feedback"


def _actions(policy, sim, steps):
    """The send masks and the LSTM hidden states of ``steps`` steps."""
    out, states = [], []
    for _ in range(steps):
        send = policy(sim)
        out.append(send.copy())
        states.append(policy._state[0].copy())
        sim.step(send)
    return np.array(out), np.array(states)


def test_evaluation_resets_the_lstm_state_between_episodes(recurrent_zip):
    """The same episode twice with one policy object: the same states and decisions."""
    scenario = make_scenario(SCENARIO, horizon=0.5)
    policy = parse_policy(str(recurrent_zip)).for_scenario(scenario)
    sim = scenario.with_links(hold=policy.hold).make_simulator(2, seed=11)
    first, h_first = _actions(policy, sim, sim.num_steps)
    assert np.abs(h_first[-1]).max() > 0     # the state moved during the episode
    sim.reset(seed=11)                       # the same episodes again, the policy not told
    second, h_second = _actions(policy, sim, sim.num_steps)
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(h_first, h_second)
    fresh = parse_policy(str(recurrent_zip)).for_scenario(scenario)
    sim.reset(seed=11)
    np.testing.assert_array_equal(_actions(fresh, sim, sim.num_steps)[1], h_first)


def test_one_team_resetting_resets_only_its_rows(recurrent_zip):
    scenario = make_scenario(SCENARIO, horizon=0.5)
    policy = parse_policy(str(recurrent_zip)).for_scenario(scenario)
    sim = scenario.with_links(hold=policy.hold).make_simulator(2, seed=5)
    _actions(policy, sim, 10)
    before = policy._state[0].copy()         # (layers, rows, hidden)
    sim.reset(indices=np.array([0]))
    obs_rows = sim.n + 1
    policy(sim)
    after = policy._state[0]
    # team 0's rows restarted from zero state, team 1's carried on: both changed, but team 0
    # now equals what a fresh state gives on the same observation
    fresh = parse_policy(str(recurrent_zip)).for_scenario(scenario)
    fresh(sim)
    np.testing.assert_allclose(after[:, :obs_rows], fresh._state[0][:, :obs_rows], rtol=1e-6)
    assert not np.allclose(after[:, obs_rows:], fresh._state[0][:, obs_rows:])
    assert before.shape == after.shape

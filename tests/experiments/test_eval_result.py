"""``EvalResult``: the one typed result of ``evaluate``; its JSON is the ``evaluate --json``."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from etc_envs.baselines import PaperETC
from etc_envs.checks import json_text
from etc_envs.experiments import metrics
from etc_envs.experiments.metrics import EvalResult, evaluate, time_average
from etc_envs.scenarios import make_scenario


@pytest.fixture(scope="module")
def result() -> EvalResult:
    return evaluate(make_scenario("paper-sim-all", horizon=0.5), PaperETC(), episodes=3, seed=1,
                    safety_threshold=0.2)


def test_evaluate_returns_one_typed_result_whose_mapping_is_its_json(result):
    assert isinstance(result, EvalResult)
    data = result.to_json()
    assert list(result) == list(data) and len(result) == len(data)
    assert dict(result) == data
    # every field is its key, under its JSON name, and the optional ones are there when set
    for field in dataclasses.fields(result):
        if field.name == "twin":   # whether the twin ran: not a figure
            assert result.twin is True and "twin" not in data
            continue
        key = "return" if field.name == "return_" else field.name
        assert data[key] == getattr(result, field.name), key
    assert result["return"] == result.return_ and "return_" not in data
    assert result.safety_threshold == 0.2 and result.seed == 1 and result.policy == "etc"
    # the writer serialises the result as its JSON, byte for byte
    assert json_text(result) == json_text(data)
    assert json.loads(json_text(result))["comm_error"] == pytest.approx(result.comm_error)


def test_the_result_is_read_only(result):
    with pytest.raises(TypeError):
        result["comm_error"] = 0.0   # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.comm_error = 0.0   # type: ignore[misc]
    copy = result.to_json()
    copy["comm_error"] = -1.0     # the caller's copy, not the result's
    assert result["comm_error"] != -1.0


def test_optional_keys_only_where_computed_or_given():
    sc = make_scenario("paper-sim-all", horizon=0.2)
    sim = sc.make_simulator(num_envs=2, seed=0)   # no twin, no cap
    ro = metrics.rollout(sim, PaperETC())
    data = EvalResult.from_rollout(sc, ro).to_json()
    for key in ("comm_error", "excess_disagreement", "ideal_disagreement",
                "safety_bound_violations", "safety_threshold", "seed", "policy"):
        assert key not in data, key
    assert data["non_finite"] == [] and data["episodes"] == 2


def test_the_figures_come_from_the_one_integrator(result):
    sc = make_scenario("paper-sim-all", horizon=0.5)
    sim = sc.make_simulator(num_envs=3, seed=metrics.episode_seeds(1, 3), twin=True,
                            safety_threshold=0.2)
    ro = metrics.rollout(sim, metrics.bind(PaperETC(), sc)[0])
    again = EvalResult.from_rollout(sc, ro, policy="etc", seed=1, safety_threshold=0.2)
    assert again.to_json() == result.to_json()
    assert result.comm_error == float(time_average(ro.comm_error, ro.t, ro.horizon).mean())
    assert result.per_episode["comm_error"] == list(
        time_average(ro.comm_error, ro.t, ro.horizon))


def test_a_figure_that_is_not_a_number_is_none_and_named():
    sc = make_scenario("paper-sim-all", horizon=0.2)
    ro = metrics.rollout(sc.make_simulator(num_envs=2, seed=0, twin=True), PaperETC())
    ro = dataclasses.replace(ro, disagreement=np.where(ro.t > 0.1, np.inf, ro.disagreement))
    res = EvalResult.from_rollout(sc, ro)
    assert res.mean_disagreement is None and res.final_disagreement is None
    assert res.non_finite == ["excess_disagreement", "final_disagreement", "mean_disagreement"]
    assert res.finite is False
    assert np.isinf(res.per_episode["mean_disagreement"]).all()   # the raw values stay
    # the twin ran: its figures are in the JSON, None where not finite
    data = res.to_json()
    assert "excess_disagreement" in data and data["excess_disagreement"] is None
    assert data["comm_error"] == res.comm_error is not None

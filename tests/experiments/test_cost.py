"""CPU-time estimates before long work (``etc_envs.experiments.cost``) and ``--max-cpu-hours``.

The estimates' rates are this machine's and are not asserted (no timed tests); what is tested
is what they count: episodes, steps and agents, tuning only where no table fits, the limit
only where it runs (twice the points where a causal one runs beside the clairvoyant one), and
that a budget refuses before any work.
"""

from __future__ import annotations

import pytest

from etc_envs.cli import main
from etc_envs.experiments.cost import (
    benchmark_cpu_s,
    check_budget,
    describe,
    evaluate_cpu_s,
    tuning_cpu_s,
)
from etc_envs.experiments.tuned import TunerSettings
from etc_envs.experiments.tuning import DEFAULT_PRICES, FAMILIES, SHIPPED_TABLES, TUNE_SEED
from etc_envs.scenarios import make_scenario

SETTINGS = TunerSettings(8, TUNE_SEED, DEFAULT_PRICES, False)


def _bench(name: str, tables=SHIPPED_TABLES, **kw) -> dict[str, float]:
    args = {"settings": SETTINGS, "eval_episodes": 32, "tables": tables, "limit": None,
            "limit_prices": 2, "limit_episodes": 4, "limit_horizon": 5.0,
            "limit_lookahead": 0.1, "limit_futures": 4, **kw}
    return benchmark_cpu_s([make_scenario(name)], FAMILIES, **args)


def test_evaluate_estimate_grows_with_episodes_steps_and_agents():
    base = make_scenario("paper-sim-all")
    assert evaluate_cpu_s(base, 2000) > evaluate_cpu_s(base, 1000) > 0
    assert evaluate_cpu_s(make_scenario("paper-sim-all", horizon=60.0), 100) > 1.9 * \
        evaluate_cpu_s(base, 100)
    big = make_scenario("large-dag")
    same_steps = make_scenario("paper-sim-all", horizon=big.params.num_steps * base.dt)
    assert same_steps.params.num_steps == big.params.num_steps
    assert evaluate_cpu_s(big, 4096) > 2 * evaluate_cpu_s(same_steps, 4096)


def test_benchmark_estimate_tunes_only_where_no_table_fits():
    shipped = _bench("paper-sim-all")
    retune = _bench("paper-sim-all", tables=None)
    assert shipped["tuning"] == 0 and retune["tuning"] > 0
    assert retune["total"] == pytest.approx(retune["tuning"] + retune["limit"]
                                            + retune["held_out"])
    # another horizon: the shipped table's fingerprint no longer fits
    other = benchmark_cpu_s([make_scenario("paper-sim-all", horizon=10.0)], FAMILIES,
                            settings=SETTINGS, eval_episodes=32, tables=SHIPPED_TABLES,
                            limit=None, limit_prices=2, limit_episodes=4, limit_horizon=5.0,
                            limit_lookahead=0.1, limit_futures=4)
    assert other["tuning"] > 0
    assert tuning_cpu_s(make_scenario("paper-sim-all"), 16) == pytest.approx(
        2 * tuning_cpu_s(make_scenario("paper-sim-all"), 8))


def test_benchmark_estimate_counts_the_limit_where_it_runs():
    assert _bench("large-dag")["limit"] == 0                  # too many agents: skipped
    assert _bench("large-dag", limit=True)["limit"] > 0
    assert _bench("paper-sim-all", limit=False)["limit"] == 0
    smooth, noisy = _bench("paper-sim-all"), _bench("noisy-team")
    clairvoyant = _bench("noisy-team", limit_futures=0)["limit"]
    # noisy-team draws after its reset: a causal point with K = 4 futures beside each
    assert noisy["limit"] == pytest.approx(5 * clairvoyant)
    assert _bench("noisy-team", limit_futures=1)["limit"] == pytest.approx(2 * clairvoyant)
    # paper-sim-all draws nothing after its reset: no causal points whatever K is
    assert smooth["limit"] == pytest.approx(_bench("paper-sim-all", limit_futures=0)["limit"])
    # bursty links: the acks limit beside the causal one, K futures each
    bursty = _bench("bursty-team", limit_futures=0)["limit"]
    assert _bench("bursty-team")["limit"] == pytest.approx(9 * bursty)


def test_check_budget_and_describe():
    check_budget(3600.0, None, "x")
    check_budget(3600.0, 1.0, "x")
    with pytest.raises(ValueError, match=r"^x would take about 2.0 CPU-hours.*--max-cpu-hours "
                                         r"1\b"):
        check_budget(7201.0, 1.0, "x")
    assert describe(30) == "30 CPU-s" and describe(600) == "10 CPU-min"


def test_evaluate_max_cpu_hours_refuses_before_any_work(capsys):
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "etc", "--episodes",
                 "1000000", "--max-cpu-hours", "0.01"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "beyond --max-cpu-hours 0.01" in err[0]


def test_evaluate_prints_its_estimate_before_the_work_when_over_a_minute(monkeypatch, capsys):
    import sys

    from etc_envs.experiments import metrics

    seen = []

    def fake_evaluate(scenario, policy, **kw):   # the work: record what was printed before
        seen.append(capsys.readouterr().err)
        return {"policy": "etc"}

    monkeypatch.setattr(metrics, "evaluate", fake_evaluate)
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "etc", "--episodes",
                 "20000", "--json"]) == 0
    assert seen and "etc-envs: evaluating 20,000 episodes of 6,000 steps: about" in seen[0]
    assert sys.modules["etc_envs.experiments.metrics"] is metrics
    seen.clear()
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "etc", "--episodes",
                 "10", "--json"]) == 0
    assert seen == [""]   # a small run says nothing


def test_benchmark_max_cpu_hours_refuses_and_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["benchmark", "--out", str(out), "--scenario", "noisy-team",
                 "--max-cpu-hours", "0.01"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("benchmark: about ") and "limit " in err[0]
    assert err[-1].startswith("etc-envs: error: the benchmark would take about")
    assert not out.exists() and list(tmp_path.iterdir()) == []

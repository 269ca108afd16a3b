"""sweep.py: λ × seed × scenario grids as Ray Tune trials, merged into one Pareto report."""

from __future__ import annotations

import csv
import json
import sys

import pytest

import sweep

FLAGS = ["--lambdas", "--seeds", "--scenarios", "--total-timesteps", "--eval-episodes",
         "--quick-eval", "--out", "--address", "--num-cpus", "--cpus-per-trial",
         "--eval-horizon"]


def test_help_lists_every_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        sweep.parse_args(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for flag in FLAGS:
        assert flag in out


def test_bad_scenario_is_a_usage_error():
    with pytest.raises(SystemExit) as exc:
        sweep.parse_args(["--scenarios", "no-such-scenario"])
    assert exc.value.code == 2


def test_without_ray_prints_install_hint_and_exits_2(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert sweep.main(["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install ".[ray]"' in err[0]


@pytest.mark.system
def test_tiny_sweep_local_merges_learned_and_baselines(tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("ray.tune")
    lambdas = [0.001, 0.01]
    args = ["--lambdas", *map(str, lambdas), "--seeds", "1", "--scenarios", "paper-sim-all",
            "--total-timesteps", "2048", "--eval-episodes", "1", "--quick-eval",
            "--eval-horizon", "2", "--num-cpus", "2", "--cpus-per-trial", "1",
            "--out", str(tmp_path), "--name", "tiny"]
    assert sweep.main(args) == 0
    out = tmp_path / "tiny"
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["wall_seconds"] > 0   # (timings are the benchmark scripts' job, not a test's)
    assert summary["grid"] == {"lambdas": lambdas, "seeds": [1], "scenarios": ["paper-sim-all"]}
    assert len(summary["trials"]) == 2
    for trial in summary["trials"]:
        assert trial["status"] == "ok" and trial["wall_seconds"] > 0
    with open(out / "pareto.csv") as fh:
        rows = list(csv.DictReader(fh))
    learned = sorted(r["label"] for r in rows if r["family"] == "learned")
    assert learned == ["learned λ=0.001 seed=1", "learned λ=0.01 seed=1"]
    families = {r["family"] for r in rows}
    assert {"etc", "periodic", "relative", "random"} <= families
    assert all(r["scenario"] == "paper-sim-all" for r in rows)
    report = (out / "report.md").read_text()
    # a sweep's report gives per-λ summaries; each policy's tables are in comparison.json
    assert "learned λ=0.001 (IQM of 1)" in report and "learned λ=0.01 (IQM of 1)" in report
    policies = json.loads((out / "comparison.json").read_text())["paper-sim-all"]["policies"]
    assert sorted(policies) == ["learned λ=0.001 seed=1", "learned λ=0.01 seed=1"]
    assert (out / "pareto.png").stat().st_size > 0


def test_mix_trains_one_policy_on_every_scenario(tmp_path):
    cfg = sweep.parse_args(["--scenarios", "paper-sim-all", "stop-and-go", "--mix",
                            "--seeds", "4", "--out", str(tmp_path), "--name", "m"])
    assert cfg.train_sets == ["paper-sim-all+stop-and-go"]
    from etc_envs.sweep import trial_config

    trial = trial_config(cfg.base, 0.003, 4, cfg.train_sets[0], str(tmp_path / "t"))
    assert trial.scenarios == ("paper-sim-all", "stop-and-go") and trial.seed == 4
    assert trial.lambdas == (0.003,) and trial.train_seeds == 1 and not trial.progress
    plain = sweep.parse_args(["--scenarios", "paper-sim-all", "stop-and-go", "--out",
                              str(tmp_path)])
    assert plain.train_sets == ["paper-sim-all", "stop-and-go"]


def test_teachers_chosen_once_reach_the_trials():
    from etc_envs import training

    saved = dict(training._TEACHERS)
    try:
        training._TEACHERS.clear()
        # keys name the scenario by its fingerprint, so another graph of the same name
        # never takes this teacher
        keys = {'["abc", 0.001, 8, false, "etc,periodic,mixed,dynamic"]': "mixed:0.01,0.02",
                '["abc", 0.001, 8, false, "predictive"]': "predictive:0.05"}
        training.remember_teachers(keys)
        assert training.known_teachers() == keys

        class Named:
            name = "paper-sim-all"
            fingerprint = "abc"

        # a remembered teacher is used as is: no tuning runs (it would need a real scenario)
        assert training.best_teacher(Named(), 0.001) == "mixed:0.01,0.02"
        assert training.best_teacher(Named(), 0.001, families=("predictive",)) == \
            "predictive:0.05"
    finally:
        training._TEACHERS.clear()
        training._TEACHERS.update(saved)


@pytest.mark.parametrize("address", [None, "local"])
def test_a_local_sweep_never_joins_a_cluster_ray_start_left(monkeypatch, address):
    """With ``address=None`` Ray joins the cluster named in /tmp/ray/ray_current_cluster (left
    by any ``ray start``, stale or not) and refuses ``num_cpus``: the CI of a machine where a
    head had once run failed that way. A local sweep asks for a private instance."""
    ray = pytest.importorskip("ray")
    from etc_envs import sweep as sweep_mod

    seen = {}
    monkeypatch.setattr(ray, "init", lambda **kw: seen.update(kw))
    sweep_mod._init_ray(sweep_mod.SweepConfig(address=address, num_cpus=2))
    assert seen["address"] == "local" and seen["num_cpus"] == 2

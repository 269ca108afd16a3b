"""Robustness report: loss × delay grid (python -m etc_envs robustness)."""

from __future__ import annotations

from etc_envs.cli import main
from etc_envs.experiments.robustness import default_policies, robustness_rows, write_robustness


def test_robustness_grid_and_report(tmp_path):
    policies = {k: v for k, v in default_policies().items() if not k.startswith("learned")}
    rows = robustness_rows(["paper-sim-partial"], policies, losses=(0.0, 0.3), delays=(0, 3),
                           episodes=2, seed=0, horizon=2.0)
    assert len(rows) == 2 * 2 * 2
    ideal = [r for r in rows if r["loss"] == 0 and r["delay"] == 0]
    assert all(r["messages_dropped"] == 0 for r in ideal)
    lossy = [r for r in rows if r["loss"] == 0.3]
    assert all(0.2 < r["messages_dropped"] / r["messages_sent"] < 0.4 for r in lossy)
    etc = {(r["loss"], r["delay"]): r["mean_disagreement"] for r in rows if r["policy"] == "etc"}
    assert etc[(0.3, 3)] > etc[(0.0, 0)]
    path = write_robustness(rows, tmp_path)
    text = path.read_text()
    assert "## paper-sim-partial" in text and "delay 3" in text
    assert (tmp_path / "robustness.png").stat().st_size > 0
    assert (tmp_path / "robustness.csv").read_text().count("\n") == len(rows) + 1


def test_robustness_cli_rejects_unknown_scenario(tmp_path, capsys):
    assert main(["robustness", "--out", str(tmp_path), "--scenario", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("etc-envs: error:")


def test_robustness_cli_default_scenarios_leave_out_learned_cells_without_a_base(tmp_path, capsys):
    """The documented command runs: paper-experiment has no shipped base rule in the zip."""
    import json

    out = tmp_path / "rob"
    assert main(["robustness", "--out", str(out), "--episodes", "1", "--horizon", "0.3",
                 "--json"]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out.strip().splitlines()[-1])
    assert {"scenario": "paper-experiment", "policy": "learned (pretrained)"} in data["skipped"]
    cells = {(r["scenario"], r["policy"]) for r in data["rows"]}
    assert ("paper-sim-all", "learned (pretrained)") in cells
    assert ("paper-experiment", "learned (pretrained)") not in cells
    assert ("paper-experiment", "etc") in cells
    assert "holds no base rule for paper-experiment" in captured.err
    assert "left out here" in (out / "robustness.md").read_text()


def test_robustness_cli_base_runs_the_learned_policy_everywhere(tmp_path, capsys):
    import json

    assert main(["robustness", "--out", str(tmp_path / "rob"), "--episodes", "1", "--horizon",
                 "0.3", "--scenario", "paper-experiment", "--base", "predictive:0.002",
                 "--json"]) == 0
    data = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert data["skipped"] == []
    assert sum(r["policy"] == "learned (pretrained)" for r in data["rows"]) == 9


def test_robustness_cli_base_without_a_threshold_is_one_line(tmp_path, capsys):
    assert main(["robustness", "--out", str(tmp_path / "rob"), "--scenario", "paper-sim-all",
                 "--base", "etc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "predictive or mixed" in err[0]
    assert not (tmp_path / "rob").exists()

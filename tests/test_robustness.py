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

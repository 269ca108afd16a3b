"""Tests of the headless figures in :mod:`etc_envs.experiments.plots`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from etc_envs.baselines import parse_policy
from etc_envs.experiments import plots
from etc_envs.experiments.metrics import rollout
from etc_envs.scenarios import make_scenario


@pytest.fixture(scope="module")
def recorded():
    scenario = make_scenario("paper-experiment", horizon=2.0)
    sim = scenario.make_simulator(num_envs=2, seed=0)
    return scenario, rollout(sim, parse_policy("etc"), record_positions=True)


def test_plot_disagreement(recorded) -> None:
    scenario, ro = recorded
    from etc_envs.experiments.metrics import valid_bound_curves

    paper, valid = valid_bound_curves(scenario, ro)
    ax = plots.new_figure().add_subplot()
    plots.plot_disagreement(ax, ro.t, ro.disagreement[0], paper[0], valid[0], "cm")
    assert len(ax.lines) == 3
    assert ax.get_yscale() == "log" and "cm" in ax.get_ylabel()
    ax2 = plots.new_figure().add_subplot()
    plots.plot_disagreement(ax2, ro.t, ro.disagreement[0], np.full_like(ro.t, np.nan), None)
    assert len(ax2.lines) == 1


def test_plot_trajectories(recorded) -> None:
    _, ro = recorded
    ax = plots.new_figure().add_subplot()
    plots.plot_trajectories(ax, ro.positions[0], ro.leader[0], "cm")
    n = ro.positions.shape[2]
    assert len(ax.lines) == 2 + 3 * n
    assert ax.lines[0].get_linestyle() == "--"
    with pytest.raises(ValueError):
        plots.plot_trajectories(ax, ro.positions[0, :, 0], None)


def test_plot_event_raster(recorded) -> None:
    _, ro = recorded
    ax = plots.new_figure().add_subplot()
    plots.plot_event_raster(ax, ro.sent[0], ro.dt)
    assert len(ax.collections) == ro.sent.shape[2]
    assert ax.get_yticklabels()[0].get_text() == "L"


def test_plot_inter_event_histogram(recorded) -> None:
    _, ro = recorded
    ax = plots.new_figure().add_subplot()
    plots.plot_inter_event_histogram(ax, ro.sent[0], ro.dt)
    assert ax.patches
    empty = plots.new_figure().add_subplot()
    plots.plot_inter_event_histogram(empty, np.zeros((10, 3), bool), 0.1)
    assert empty.texts


def test_plot_pareto() -> None:
    rng = np.random.default_rng(0)
    points = [{"family": fam, "events_per_agent_per_s": float(r),
               "mean_disagreement": float(1 / r + rng.uniform(0, 0.1))}
              for fam in ("etc", "periodic") for r in (1.0, 2.0, 5.0, 10.0)]
    points.append({"family": "always", "events_per_agent_per_s": 0.0,
                   "mean_disagreement": 1.0})  # not drawable on log axes: skipped
    ax = plots.new_figure().add_subplot()
    plots.plot_pareto(ax, points, units="m")
    assert len(ax.collections) == 2 and len(ax.lines) == 2
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    with pytest.raises(ValueError):
        plots.plot_pareto(ax, [{"family": "x"}])


def test_simulation_figure_and_save(recorded, tmp_path: Path) -> None:
    scenario, ro = recorded
    fig = plots.simulation_figure(scenario, ro, "etc")
    assert len(fig.axes) == 3
    assert "paper-experiment" in fig.get_suptitle() and "etc" in fig.get_suptitle()
    out = plots.save_figure(fig, tmp_path / "a" / "b" / "fig.png")
    assert out.read_bytes()[:4] == b"\x89PNG"
    plots.save_figure(fig, tmp_path / "fig.svg")
    assert (tmp_path / "fig.svg").stat().st_size > 0


def test_simulation_figure_needs_positions(recorded) -> None:
    scenario, ro = recorded
    from dataclasses import replace

    with pytest.raises(ValueError):
        plots.simulation_figure(scenario, replace(ro, positions=None), "etc")
    with pytest.raises(ValueError):
        plots.simulation_figure(scenario, ro, "etc", episode=5)


def test_save_figure_errors(tmp_path: Path) -> None:
    fig = plots.new_figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for bad in (blocker / "x.png", tmp_path / "x.nosuchformat", tmp_path):
        with pytest.raises(ValueError, match=str(bad.name)):
            plots.save_figure(fig, bad)

"""Tests of the command line interface (``python -m etc_envs``)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from etc_envs.cli import main
from etc_envs.scenarios import SCENARIO_NAMES

INFO_KEYS = {"n_followers", "alpha", "mu", "norm_A", "K", "c_r", "epsilon", "tau",
             "certificate", "scenario", "dt", "horizon", "units", "threshold",
             "leader_links", "edges"}
EVAL_KEYS = {"mean_disagreement", "final_disagreement", "events_total",
             "events_per_agent_per_s", "min_inter_event_time", "bound_violations", "return"}
PAPER_MU = {"paper-sim-all": -1.0245, "paper-sim-partial": -0.1092, "paper-experiment": -0.7723}
ROOT = Path(__file__).resolve().parents[1]


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    assert main(list(argv)) == 0
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, out
    return json.loads(lines[0])


def write(tmp_path: Path, text: str, name: str = "topo.json") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


SMALL = {"robots": 3, "edges": [[1, 2, 1.0], [2, 3, 2.0]], "alpha": 1.5, "leader_links": [1]}


@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_info_json_contract(capsys: pytest.CaptureFixture[str], name: str) -> None:
    data = run_json(capsys, "info", "--scenario", name, "--json")
    assert INFO_KEYS <= set(data)
    cert = data["certificate"]
    assert cert["norm"] in ("2", "diagonal")
    assert cert["mu"] < 0 and cert["factor"] >= 1.0
    assert set(data["threshold"]) >= {"c0", "c1", "rate"}
    if name in PAPER_MU:
        assert data["mu"] == pytest.approx(PAPER_MU[name], abs=1e-3)
        assert cert["norm"] == "2"
    if data["mu"] >= 0:  # no 2-norm bound: NaN radii come out as JSON null
        assert data["epsilon"] is None and data["tau"] is None
    else:
        assert math.isfinite(data["epsilon"]) and data["tau"] == pytest.approx(-1 / data["mu"])


def test_info_plain_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "--scenario", "paper-experiment"]) == 0
    out = capsys.readouterr().out
    assert "mu" in out and "epsilon" in out and "paper-experiment" in out


@pytest.mark.parametrize("spec", ["etc", "always", "periodic:0.5", "relative:0.1",
                                  "random:0.5", "etc:c0=0.02,c1=0.01", "mixed:0.1,0.02",
                                  "dynamic:0.001,1,10,leader=0.02", "predictive:0.01",
                                  "relative:0.05,leader=0.04"])
def test_evaluate_json_contract(capsys: pytest.CaptureFixture[str], spec: str) -> None:
    data = run_json(capsys, "evaluate", "--scenario", "paper-sim-all", "--policy", spec,
                    "--episodes", "2", "--horizon", "1", "--seed", "3", "--json")
    assert EVAL_KEYS <= set(data)
    assert data["episodes"] == 2 and data["horizon"] == pytest.approx(1.0)
    if spec == "always":
        assert data["events_per_agent_per_s"] == pytest.approx(1 / data["dt"])
        assert data["comm_error"] == 0.0
    for key in ("comm_error", "excess_disagreement", "ideal_disagreement",
                "diverged_episodes", "ci95"):
        assert key in data
    assert set(data["ci95"]) == {"mean_disagreement", "comm_error", "events_per_agent_per_s"}
    assert data["hold"] == ("first_order" if spec.startswith("predictive") else "zero")


def test_benchmark_command(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    data = run_json(capsys, "benchmark", "--out", str(tmp_path), "--scenario", "paper-sim-all",
                    "--horizon", "1", "--episodes", "3", "--tune-episodes", "2", "--quick",
                    "--family", "etc", "--family", "mixed", "--policy", "paper=etc", "--json")
    assert data["report"].endswith("report.md")
    assert set(data["summary"]["paper-sim-all"]["policies"]) == {"paper"}
    for name in ("report.md", "pareto.csv", "pareto.png", "points.json", "comparison.json"):
        assert (tmp_path / name).is_file()


def test_evaluate_seeds(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["evaluate", "--scenario", "paper-experiment", "--episodes", "2", "--horizon", "1",
            "--json", "--seed"]
    a = run_json(capsys, *argv, "5")
    b = run_json(capsys, *argv, "5")
    c = run_json(capsys, *argv, "6")
    assert a == b
    assert a["mean_disagreement"] != c["mean_disagreement"]


def test_evaluate_plain_and_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--scenario", "paper-experiment", "--horizon", "1",
                 "--episodes", "1", "--price", "0.5", "--safety-threshold", "1.0"]) == 0
    out = capsys.readouterr().out
    assert "mean_disagreement" in out


def test_topology_override(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = write(tmp_path, json.dumps(SMALL))
    base = run_json(capsys, "info", "--scenario", "paper-sim-all", "--json")
    data = run_json(capsys, "info", "--scenario", "paper-sim-all", "--topology", path, "--json")
    assert (base["n_followers"], base["alpha"]) == (10, 2.5)
    assert (data["n_followers"], data["alpha"]) == (3, 1.5)
    assert data["leader_links"] == [1] and data["edges"] == 2
    ev = run_json(capsys, "evaluate", "--scenario", "paper-sim-all", "--topology", path,
                  "--episodes", "2", "--horizon", "1", "--json")
    assert ev["n_followers"] == 3 and EVAL_KEYS <= set(ev)


def test_random_dag_params(capsys: pytest.CaptureFixture[str]) -> None:
    data = run_json(capsys, "info", "--scenario", "random-dag", "--param", "n=9",
                    "--param", "topology_seed=2", "--json")
    assert data["n_followers"] == 9


def test_simulate_plot(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    out = tmp_path / "sub" / "out.png"
    data = run_json(capsys, "simulate", "--scenario", "paper-sim-partial", "--horizon", "1",
                    "--policy", "etc", "--plot", str(out), "--json")
    assert EVAL_KEYS <= set(data) and data["episodes"] == 1
    assert out.stat().st_size > 1000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_plain(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "--scenario", "paper-experiment", "--horizon", "0.5"]) == 0
    assert "events_total" in capsys.readouterr().out


BAD_TOPOLOGIES = {
    "invalid-json": "{not json",
    "negative-weight": json.dumps({**SMALL, "edges": [[1, 2, -1.0], [2, 3, 2.0]]}),
    "unreachable": json.dumps({**SMALL, "edges": [[1, 2, 1.0]]}),
    "alpha-zero": json.dumps({**SMALL, "alpha": 0}),
    "alpha-negative": json.dumps({**SMALL, "alpha": -2.0}),
    "missing-key": json.dumps({"robots": 3, "edges": []}),
}
EVAL = ["evaluate", "--scenario", "paper-sim-all", "--horizon", "1", "--episodes", "1"]
BAD_ARGS = {
    "unknown-scenario": ["info", "--scenario", "nope"],
    "periodic-negative": [*EVAL, "--policy", "periodic:-1"],
    "random-2": [*EVAL, "--policy", "random:2"],
    "etc-c0-x": [*EVAL, "--policy", "etc:c0=x"],
    "unknown-policy": [*EVAL, "--policy", "foo"],
    "episodes-0": ["evaluate", "--scenario", "paper-sim-all", "--episodes", "0"],
    "episodes-negative": ["evaluate", "--scenario", "paper-sim-all", "--episodes", "-3"],
    "horizon-0": ["info", "--scenario", "paper-sim-all", "--horizon", "0"],
    "horizon-below-dt": ["info", "--scenario", "paper-sim-all", "--horizon", "0.001"],
    "horizon-abc": ["info", "--scenario", "paper-sim-all", "--horizon", "abc"],
    "seed-abc": [*EVAL, "--seed", "abc"],
    "price-nan": [*EVAL, "--price", "nan"],
    "unknown-flag": ["info", "--scenario", "paper-sim-all", "--frobnicate"],
    "unknown-command": ["frobnicate"],
    "no-command": [],
    "missing-topology": ["info", "--scenario", "paper-sim-all", "--topology",
                         "/nonexistent/topo.json"],
    "bad-param": ["info", "--scenario", "random-dag", "--param", "wings=3"],
    "plot-format": ["simulate", "--scenario", "paper-experiment", "--horizon", "0.1",
                    "--plot", "out.nosuchformat"],
    "mixed-one-arg": [*EVAL, "--policy", "mixed:0.1"],
    "mixed-c0-zero": [*EVAL, "--policy", "mixed:0.1,0"],
    "dynamic-two-args": [*EVAL, "--policy", "dynamic:0.1,1"],
    "dynamic-theta-negative": [*EVAL, "--policy", "dynamic:0.1,1,-2"],
    "predictive-zero": [*EVAL, "--policy", "predictive:0"],
    "predictive-nan": [*EVAL, "--policy", "predictive:nan"],
    "relative-leader-bad": [*EVAL, "--policy", "relative:0.1,leader=x"],
    "benchmark-no-out": ["benchmark"],
    "benchmark-bad-family": ["benchmark", "--out", "/tmp/etc_envs_bench_bad", "--family",
                             "nope"],
    "benchmark-bad-policy": ["benchmark", "--out", "/tmp/etc_envs_bench_bad", "--policy",
                             "x=mixed:0.1"],
    "benchmark-bad-scenario": ["benchmark", "--out", "/tmp/etc_envs_bench_bad", "--scenario",
                               "nope"],
    "benchmark-out-is-file": ["benchmark", "--out", __file__],
}


def assert_one_line_error(rc: int, err: str) -> None:
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("etc_envs: error:")
    assert "Traceback" not in err


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_bad_arguments(capsys: pytest.CaptureFixture[str], case: str) -> None:
    rc = main(BAD_ARGS[case])
    captured = capsys.readouterr()
    assert_one_line_error(rc, captured.err)
    assert captured.out == ""


@pytest.mark.parametrize("case", sorted(BAD_TOPOLOGIES))
def test_bad_topology_files(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                            case: str) -> None:
    path = write(tmp_path, BAD_TOPOLOGIES[case])
    rc = main(["info", "--scenario", "paper-sim-all", "--topology", path, "--json"])
    assert_one_line_error(rc, capsys.readouterr().err)


def test_size_mismatch(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # the experiment has formation offsets for 4 robots
    path = write(tmp_path, json.dumps(SMALL))
    rc = main(["info", "--scenario", "paper-experiment", "--topology", path])
    assert_one_line_error(rc, capsys.readouterr().err)


def test_unwritable_plot_path(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["simulate", "--scenario", "paper-experiment", "--horizon", "0.1",
               "--plot", str(blocker / "out.png")])
    assert_one_line_error(rc, capsys.readouterr().err)


def _run_module(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "etc_envs", *argv], capture_output=True,
                          text=True, cwd=ROOT, timeout=120, env=None)


@pytest.mark.parametrize("argv", [
    ["evaluate", "--scenario", "paper-sim-all", "--policy", "periodic:-1"],
    ["info", "--scenario", "paper-sim-all", "--horizon", "abc"],
    ["info", "--scenario", "paper-sim-all", "--topology", "/nonexistent/topo.json"],
])
def test_subprocess_errors(argv: list[str]) -> None:
    proc = _run_module(*argv)
    assert_one_line_error(proc.returncode, proc.stderr)
    assert proc.stdout == ""


def test_subprocess_info_and_simulate(tmp_path: Path) -> None:
    proc = _run_module("info", "--scenario", "paper-experiment", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["mu"] == pytest.approx(-0.7723, abs=1e-3)
    out = tmp_path / "sim.png"
    proc = _run_module("simulate", "--scenario", "paper-experiment", "--horizon", "1",
                       "--plot", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert json.loads(proc.stdout)["plot"] == str(out)

"""Tests of the command line interface (``python -m etc_envs``)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from paths import ROOT

from etc_envs.cli import main
from etc_envs.scenarios import SCENARIO_NAMES

INFO_KEYS = {"n_followers", "alpha", "mu", "norm_A", "K", "c_r", "epsilon", "tau",
             "certificate", "scenario", "dt", "horizon", "units", "threshold",
             "leader_links", "edges", "dt_stable", "dt_max", "euler_radius"}
EVAL_KEYS = {"mean_disagreement", "final_disagreement", "events_total",
             "events_per_agent_per_s", "min_inter_event_time", "bound_violations", "return"}
PAPER_MU = {"paper-sim-all": -1.0245, "paper-sim-partial": -0.1092, "paper-experiment": -0.7723}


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
    # every shipped scenario's dt is within the forward-Euler limit of its graph
    assert data["dt_stable"] is True and data["dt"] < data["dt_max"]
    assert data["euler_radius"] < 1.0
    if data["mu"] >= 0:  # no 2-norm bound: NaN radii come out as JSON null
        assert data["epsilon"] is None and data["tau"] is None
    else:
        assert math.isfinite(data["epsilon"]) and data["tau"] == pytest.approx(-1 / data["mu"])


def test_info_plain_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "--scenario", "paper-experiment"]) == 0
    out = capsys.readouterr().out
    assert "mu" in out and "epsilon" in out and "paper-experiment" in out
    assert "dt_max" in out and "beyond" not in out


HEAVY = {"robots": 3, "edges": [[1, 2, 1000.0], [2, 3, 1000.0]], "alpha": 1000.0,
         "leader_links": [1]}


def test_info_says_when_dt_is_beyond_the_euler_limit(capsys: pytest.CaptureFixture[str],
                                                     tmp_path: Path) -> None:
    # weights of 1000: H is triangular with diagonal 1000, so dt_max = 2/1000 < 5 ms
    path = write(tmp_path, json.dumps(HEAVY))
    data = run_json(capsys, "info", "--scenario", "paper-sim-all", "--topology", path, "--json")
    assert INFO_KEYS <= set(data)
    assert data["dt"] == 0.005 and data["dt_stable"] is False
    assert data["dt_max"] == pytest.approx(0.002, rel=1e-12)
    assert data["euler_radius"] == pytest.approx(4.0, rel=1e-12)  # |1 - 0.005 * 1000|
    assert data["certificate"]["mu"] < 0  # the continuous-time certificate still holds
    assert main(["info", "--scenario", "paper-sim-all", "--topology", path]) == 0
    out = capsys.readouterr().out
    assert "beyond the forward-Euler stability limit" in out
    assert "not about what is simulated" in out
    # and it is what the simulator does: broadcasting at every step, the team diverges
    ev = run_json(capsys, "evaluate", "--scenario", "paper-sim-all", "--topology", path,
                  "--policy", "always", "--horizon", "0.2", "--episodes", "1", "--json")
    assert ev["final_disagreement"] > 1e6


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
    data = run_json(capsys, "info", "--scenario", "random-dag", "--scenario-arg", "n=9",
                    "--param", "topology_seed=2", "--json")   # the old name still works
    assert data["n_followers"] == 9 and "seed=2" in data["description"]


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
    # issue 9: a duplicate key is an error, not "the last one wins"
    "duplicate-alpha": '{"robots": 3, "edges": [[1, 2, 1.0], [2, 3, 2.0]], "alpha": 1.5, '
                       '"alpha": 2.5, "leader_links": [1]}',
    "duplicate-robots": '{"robots": 3, "robots": 2, "edges": [], "alpha": 1, '
                        '"leader_links": [1, 2]}',
    "duplicate-key-nested": '{"robots": 2, "edges": [{"a": 1, "a": 2}], "alpha": 1, '
                            '"leader_links": [1]}',
    # numbers beyond Python's int-string limit (json raises a ValueError of its own)
    "robots-5000-digits": '{"robots": 1' + "0" * 5000 + ', "edges": [], "alpha": 1, '
                          '"leader_links": [1]}',
    # a 5 MB field is not echoed whole
    "huge-robots-field": json.dumps({**SMALL, "robots": "r" * 5_000_000}),
    "huge-name-field": json.dumps({**SMALL, "name": ["n" * 5_000_000]}),
    "huge-edges-field": json.dumps({**SMALL, "edges": "e" * 5_000_000}),
    "huge-unknown-key": json.dumps({**SMALL, "k" * 5_000_000: 1}),
    "huge-edge": json.dumps({**SMALL, "edges": [[1, 2, 1.0], ["w" * 5_000_000, 3, 2.0]]}),
    "huge-leader-link": json.dumps({**SMALL, "leader_links": [10**3000]}),
    "alpha-negligible": json.dumps({**SMALL, "alpha": 1e-300}),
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
    "bad-param": ["info", "--scenario", "random-dag", "--scenario-arg", "wings=3"],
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
    # issue 9: one horizon limit for every command, checked before any simulation
    "evaluate-horizon-past-reference-overflow": ["evaluate", "--scenario", "paper-sim-all",
                                                 "--horizon", "60000"],
    "info-horizon-past-reference-overflow": ["info", "--scenario", "paper-sim-all",
                                             "--horizon", "40000"],
    "simulate-horizon-too-many-steps": ["simulate", "--scenario", "random-dag",
                                        "--horizon", "1e12"],
    "plot-episode-horizon-too-many-steps": ["plot", "episode", "--scenario", "stop-and-go",
                                            "--horizon", "1e9", "--out", "/tmp/x.gif"],
    "robustness-horizon-past-overflow": ["robustness", "--out", "/tmp/etc_envs_rob_bad",
                                         "--scenario", "paper-sim-all", "--horizon", "40000"],
    "benchmark-horizon-too-many-steps": ["benchmark", "--out", "/tmp/etc_envs_bench_bad",
                                         "--scenario", "large-dag", "--horizon", "1e6"],
    # output paths, before any work
    "robustness-out-is-file": ["robustness", "--out", __file__, "--scenario", "paper-sim-all"],
    "robustness-out-below-file": ["robustness", "--out", f"{__file__}/sub"],
    "benchmark-out-below-file": ["benchmark", "--out", f"{__file__}/sub"],
    "animation-below-file": ["simulate", "--scenario", "paper-experiment", "--horizon", "0.1",
                             "--animation", f"{__file__}/x.gif"],
    "plot-below-file": ["simulate", "--scenario", "paper-experiment", "--horizon", "0.1",
                        "--plot", f"{__file__}/x.png"],
    "plot-episode-out-below-file": ["plot", "episode", "--scenario", "paper-experiment",
                                    "--horizon", "0.1", "--out", f"{__file__}/x.gif"],
    "plot-episode-out-format": ["plot", "episode", "--scenario", "paper-experiment",
                                "--horizon", "0.1", "--out", "/tmp/x.txt"],
    # repeated --param, huge inputs echoed, a negligible alpha
    "param-twice": ["info", "--scenario", "random-dag", "--scenario-arg", "n=3",
                    "--scenario-arg", "n=4"],
    "param-twice-alpha": ["evaluate", "--scenario", "random-dag", "--scenario-arg", "alpha=1",
                          "--scenario-arg", "alpha=2", "--horizon", "0.1"],
    "huge-scenario-name": ["info", "--scenario", "x" * 5_000_000],
    "huge-policy-spec": [*EVAL, "--policy", "periodic:" + "1" * 5_000_000],
    "huge-param-key": ["info", "--scenario", "random-dag",
                       "--scenario-arg", "y" * 5_000_000 + "=1"],
    "huge-param-value": ["info", "--scenario", "random-dag",
                         "--scenario-arg", "n=" + "z" * 5_000_000],
    "huge-horizon-text": ["info", "--scenario", "paper-sim-all", "--horizon", "9" * 5_000_000],
    "huge-topology-path": ["info", "--scenario", "paper-sim-all", "--topology",
                           "/nonexistent/" + "p" * 5_000_000],
    "robustness-huge-scenario": ["robustness", "--out", "/tmp/etc_envs_rob_bad", "--scenario",
                                 "s" * 5_000_000],
    "alpha-negligible": ["info", "--scenario", "random-dag", "--scenario-arg", "alpha=1e-300"],
    "lookahead-negative": [*EVAL, "--policy", "lookahead:-1:etc"],
    "lookahead-no-base": [*EVAL, "--policy", "lookahead:0.3"],
    "lookahead-bad-price": [*EVAL, "--policy", "lookahead:0.3,price=-1:etc"],
    "lookahead-nested": [*EVAL, "--policy", "lookahead:0.3:lookahead:0.1:etc"],
    "leader-zero": [*EVAL, "--policy", "periodic:0.05,leader=0"],
    "benchmark-limit-choice": ["benchmark", "--out", "/tmp/etc_envs_bench_bad", "--limit",
                               "maybe"],
    "benchmark-limit-episodes": ["benchmark", "--out", "/tmp/etc_envs_bench_bad",
                                 "--limit-episodes", "0"],
}


def assert_one_line_error(rc: int, err: str) -> None:
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err[:2000]
    assert lines[0].startswith("etc-envs: error:")
    assert "Traceback" not in err
    assert len(lines[0]) <= 600, f"{len(lines[0])} characters: {lines[0][:300]}"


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


# ------------------------------------------------------------------ issue 9
def test_alpha_negligible_is_not_called_unreachable(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["info", "--scenario", "random-dag", "--scenario-arg", "alpha=1e-300"])
    err = capsys.readouterr().err
    assert_one_line_error(rc, err)
    assert "reachable?" not in err and "leader reaches every robot" in err
    assert "alpha" in err


def test_huge_inputs_give_short_messages(capsys: pytest.CaptureFixture[str],
                                         tmp_path: Path) -> None:
    for argv in (BAD_ARGS["huge-scenario-name"], BAD_ARGS["huge-param-key"]):
        rc = main(argv)
        err = capsys.readouterr().err
        assert_one_line_error(rc, err)
        assert len(err) < 600 and "characters" in err
    path = write(tmp_path, BAD_TOPOLOGIES["huge-robots-field"])
    rc = main(["info", "--scenario", "paper-sim-all", "--topology", path])
    err = capsys.readouterr().err
    assert_one_line_error(rc, err)
    assert len(err) < 400 and "'robots' must be an integer" in err


def test_topology_file_size_is_capped(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from etc_envs import topology

    # an endless stream (a device) or a FIFO: refused before anything is read
    fifo = tmp_path / "graph.fifo"
    os.mkfifo(fifo)
    for path, kind in (("/dev/urandom", "a character device"), (str(fifo), "a FIFO")):
        rc = main(["info", "--scenario", "paper-sim-all", "--topology", path])
        err = capsys.readouterr().err
        assert_one_line_error(rc, err)
        assert kind in err and "not a regular file" in err
    # a regular file one byte over the cap (the cap made small, so the test stays fast)
    monkeypatch.setattr(topology._codec, "MAX_FILE_BYTES", 1024)  # where load() reads it
    text = json.dumps(SMALL)
    path = write(tmp_path, text + " " * (1025 - len(text)))
    rc = main(["info", "--scenario", "paper-sim-all", "--topology", path])
    err = capsys.readouterr().err
    assert_one_line_error(rc, err)
    assert "larger than" in err and path in err
    path = write(tmp_path, text + " " * (1024 - len(text)), "exact.json")
    assert main(["info", "--scenario", "paper-sim-all", "--topology", path, "--json"]) == 0


def _no_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any simulation fail loudly: the checks must all come before it."""
    from etc_envs.sim import core

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a simulation started before the inputs were checked")

    monkeypatch.setattr(core.Simulator, "__init__", refuse)


@pytest.mark.parametrize("case", [
    "evaluate-horizon-past-reference-overflow", "simulate-horizon-too-many-steps",
    "plot-episode-horizon-too-many-steps", "robustness-horizon-past-overflow",
    "benchmark-horizon-too-many-steps", "robustness-out-is-file", "robustness-out-below-file",
    "benchmark-out-below-file", "animation-below-file", "plot-below-file",
    "plot-episode-out-below-file"])
def test_checked_before_any_simulation(capsys: pytest.CaptureFixture[str],
                                       monkeypatch: pytest.MonkeyPatch, case: str) -> None:
    _no_simulation(monkeypatch)
    rc = main(BAD_ARGS[case])
    assert_one_line_error(rc, capsys.readouterr().err)


@pytest.mark.parametrize("command", [
    ["info"], ["evaluate", "--episodes", "1"], ["simulate"],
    ["plot", "episode", "--out", "/tmp/etc_envs_never.gif"]])
def test_one_horizon_limit_for_every_command(capsys: pytest.CaptureFixture[str],
                                             monkeypatch: pytest.MonkeyPatch,
                                             command: list[str]) -> None:
    _no_simulation(monkeypatch)
    messages = set()
    for horizon in ("30000", "40000", "60000"):  # the reference overflows from t ≈ 29,718 s
        rc = main([*command, "--scenario", "paper-sim-all", "--horizon", horizon])
        err = capsys.readouterr().err
        assert_one_line_error(rc, err)
        assert "overflows" in err and "29717" in err
        messages.add(err.split("(got")[0])
    assert len(messages) == 1  # the same limit, whatever the horizon asked for
    # past 1e7 steps, for a reference that never overflows
    rc = main([*command, "--scenario", "random-dag", "--horizon", "200000"])
    err = capsys.readouterr().err
    assert_one_line_error(rc, err)
    assert "10,000,000 steps" in err


def _internal_error(monkeypatch: pytest.MonkeyPatch, how: str) -> None:
    import functools

    import numpy as np

    from etc_envs import scenarios

    if how == "numpy-python":  # raised by a raise statement inside numpy
        def broken(self: object) -> object:
            return np.linalg.solve(np.zeros((2, 2)), np.ones(2))

        monkeypatch.setattr(scenarios.Scenario, "euler_stability", broken)
    elif how == "numpy-c":  # raised in C by numpy, called straight from etc_envs code
        class CFunction:
            def __get__(self, obj: object, cls: object) -> object:
                return functools.partial(np.zeros, -1)

        monkeypatch.setattr(scenarios.Scenario, "euler_stability", CFunction())
    else:  # a plain bug
        def buggy(self: object) -> object:
            return {}["missing"]

        monkeypatch.setattr(scenarios.Scenario, "euler_stability", buggy)


@pytest.mark.parametrize("how", ["numpy-python", "numpy-c", "key-error"])
def test_internal_error_says_so(capsys: pytest.CaptureFixture[str],
                                monkeypatch: pytest.MonkeyPatch, how: str) -> None:
    _internal_error(monkeypatch, how)
    rc = main(["info", "--scenario", "paper-sim-all", "--json"])
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc == 1 and captured.out == ""
    assert len(lines) == 1 and lines[0].startswith("etc-envs: internal error: ")
    assert "Traceback" not in captured.err and "please report" in captured.err


def test_validated_errors_are_user_errors() -> None:
    from etc_envs.checks import UsageError
    from etc_envs.cli import is_user_error
    from etc_envs.scenarios import make_scenario

    with pytest.raises(UsageError) as info:   # still a ValueError for Python callers
        make_scenario("nope")
    assert isinstance(info.value, ValueError) and is_user_error(info.value)
    with pytest.raises(ValueError) as info:
        int("x")  # a builtin's ValueError, not raised by a validation in etc_envs
    assert not is_user_error(info.value)


def test_the_package_raises_usage_errors_not_bare_value_errors() -> None:
    """The CLI tells a user's mistake from a bug by type: a validation raising a plain
    ValueError would print as an internal error. Every ValueError the package raises or
    builds (``raise ValueError``, ``ValueError(...)`` returned for a later raise) is one."""
    import ast

    root = ROOT
    bare = []
    for path in (root / "etc_envs").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            target = node.exc if isinstance(node, ast.Raise) else node
            target = target.func if isinstance(target, ast.Call) else target
            if isinstance(node, (ast.Raise, ast.Call)) and isinstance(target, ast.Name) \
                    and target.id == "ValueError":
                bare.append(f"{path.relative_to(root)}:{node.lineno}")
    assert bare == []


def test_ctrl_c_is_one_line(capsys: pytest.CaptureFixture[str],
                            monkeypatch: pytest.MonkeyPatch) -> None:
    from etc_envs import scenarios

    def interrupted(self: object) -> object:
        raise KeyboardInterrupt

    monkeypatch.setattr(scenarios.Scenario, "euler_stability", interrupted)
    rc = main(["info", "--scenario", "paper-sim-all"])
    captured = capsys.readouterr()
    assert rc == 130 and captured.err == "etc-envs: interrupted\n"


#: The CLI as ``python -m etc_envs`` runs it, but the first simulated step writes "ready" to
#: the file descriptor given as argv[1] (a readiness line, on its own pipe so that the CLI's
#: stdout and stderr stay the CLI's).
_READY_WRAPPER = """
import os, sys
from etc_envs import cli
from etc_envs.sim import core
fd = int(sys.argv.pop(1))
step = core.Simulator.step
def first_step(self, send):
    core.Simulator.step = step
    out = step(self, send)
    os.write(fd, b"ready\\n")
    return out
core.Simulator.step = first_step
sys.exit(cli.main(sys.argv[1:]))
"""


def test_ctrl_c_in_a_real_run() -> None:
    import os
    import select
    import signal

    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen(  # SIGINT back to its default, whatever this process inherited
        [sys.executable, "-c", _READY_WRAPPER, str(write_fd), "evaluate", "--scenario",
         "paper-sim-all", "--horizon", "29000", "--episodes", "1"], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, pass_fds=(write_fd,),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    os.close(write_fd)
    try:
        # wait for the readiness line (inside the simulation), however loaded the machine
        ready, _, _ = select.select([read_fd], [], [], 300)
        assert ready and os.read(read_fd, 64) == b"ready\n", "the child never started"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        os.close(read_fd)
        if proc.poll() is None:   # never leave the child running
            proc.kill()
            proc.communicate()
    # a run this long first says how long it would take (one line), then the interruption
    lines = err.splitlines()
    assert (proc.returncode, lines[-1], out) == (130, "etc-envs: interrupted", "")
    assert all(line.startswith("etc-envs: evaluating 1 episodes") for line in lines[:-1])
    assert len(lines) <= 2


@pytest.mark.parametrize("argv", [
    ["evaluate", "--scenario", "paper-sim-all"], ["simulate", "--scenario", "paper-sim-all"],
    ["plot", "episode", "--scenario", "paper-sim-all", "--out", "x.gif"],
    ["benchmark", "--out", "x"], ["robustness", "--out", "x"]])
def test_trust_policy_file_flag_parses(argv: list[str]) -> None:
    from etc_envs.cli import build_parser

    assert build_parser().parse_args(argv).trust_policy_file is False
    assert build_parser().parse_args([*argv, "--trust-policy-file"]).trust_policy_file is True


def test_trust_policy_file_is_passed_on(capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    import etc_envs.baselines.spec as spec_module

    real = spec_module.parse_policy
    calls: list[dict] = []

    def recording(spec: str, **kwargs: object) -> object:
        calls.append(kwargs)
        return real(spec)

    monkeypatch.setattr(spec_module, "parse_policy", recording)
    argv = ["evaluate", "--scenario", "paper-experiment", "--horizon", "0.1", "--episodes", "1",
            "--policy", "etc", "--json"]
    run_json(capsys, *argv)
    run_json(capsys, *argv, "--trust-policy-file")
    assert calls == [{}, {"trust": True}]  # without the flag, parse_policy(spec) as before


def test_info_on_the_largest_chain(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from etc_envs.topology import MAX_ROBOTS, chain

    path = tmp_path / "chain.json"
    chain(MAX_ROBOTS, seed=0).save(path)
    data = run_json(capsys, "info", "--scenario", "paper-sim-all", "--topology", str(path),
                    "--json")
    assert data["n_followers"] == MAX_ROBOTS and data["edges"] == MAX_ROBOTS - 1
    assert data["certificate"]["mu"] < 0 and data["dt_stable"] is True
    # its time (it took more than 300 s with dense O(n^3) linear algebra) is measured by
    # studies/large_graphs.py, not asserted here: a loaded machine is no failure


def test_evaluate_runs_the_limit(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["evaluate", "--scenario", "paper-sim-all", "--horizon", "0.2", "--episodes", "1",
               "--policy", "lookahead:0.02,price=0.01:predictive:0.005", "--json"])
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["policy"] == "lookahead:0.02,price=0.01:predictive:0.005"
    assert data["hold"] == "first_order" and data["floats_per_broadcast"] == 4


# ---------------------------------------------------------- user strings printed escaped
HOSTILE_NAME = "[/] \x1b]0;retitled\x07 [bold]x\u202e"


def test_info_prints_a_topology_name_with_markup_and_escapes_as_text(tmp_path, capsys):
    """Rich markup in a name is text, and ESC/OSC/bidi characters come out as escapes."""
    topo = json.loads((ROOT / "etc_envs" / "data"
                       / "example_topology.json").read_text())
    topo["name"] = HOSTILE_NAME
    path = tmp_path / "t.json"
    path.write_text(json.dumps(topo))
    assert main(["info", "--scenario", "paper-sim-all", "--topology", str(path)]) == 0
    out = capsys.readouterr().out
    assert "\x1b" not in out and "\x07" not in out and "\u202e" not in out
    assert "[/] \\x1b]0;retitled\\x07 [bold]x\\u202e" in out


def test_evaluate_table_title_with_a_markup_path(tmp_path, capsys, monkeypatch):
    folder = tmp_path / "a["
    folder.mkdir()
    shipped = ROOT / "etc_envs" / "baselines" / "pretrained"
    (folder / "]b.zip").write_bytes((shipped / "ppo_trigger.zip").read_bytes())
    monkeypatch.chdir(tmp_path)    # a short relative path: the table does not wrap it
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy", "a[/]b.zip",
                 "--episodes", "1", "--horizon", "0.1"]) == 0
    assert "a[/]b.zip" in capsys.readouterr().out


def test_error_line_escapes_control_characters(capsys):
    assert main(["evaluate", "--scenario", "paper-sim-all", "--policy",
                 "/nonexistent/\x1b[2J\x1b]0;t\x07.zip"]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\x07" not in err and "\\x1b[2J" in err
    assert len(err.strip().splitlines()) == 1


#: Every top-level key of ``evaluate --json`` (a public contract: adding or removing one is a
#: deliberate change, recorded in the CHANGELOG).
EVALUATE_JSON_KEYS = {
    "bound_violations", "capacity", "ci95", "comm_error", "contention", "delay", "delay_mode",
    "diverged_episodes", "dt",
    "episodes", "events_per_agent", "events_per_agent_per_s", "events_total",
    "excess_disagreement", "final_disagreement", "finite", "floats_per_broadcast",
    "forced_events", "hold", "horizon", "ideal_disagreement", "loss", "mean_disagreement",
    "messages_delivered", "messages_dropped", "messages_sent", "min_inter_event_time",
    "n_followers", "non_finite", "payload_per_agent_per_s", "per_episode", "policy", "price",
    "return", "scenario", "seed", "threshold_respected", "units"}


@pytest.mark.parametrize("extra", [[], ["--loss", "0.2", "--delay", "1"], ["--capacity", "2"]])
def test_evaluate_json_has_exactly_the_contract_keys(capsys: pytest.CaptureFixture[str],
                                                     extra: list[str]) -> None:
    data = run_json(capsys, "evaluate", "--scenario", "paper-sim-all", "--policy", "etc",
                    "--episodes", "2", "--horizon", "0.5", "--json", *extra)
    assert set(data) == EVALUATE_JSON_KEYS


def test_the_shared_channel_flags_reach_the_simulator(capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    base = ["evaluate", "--scenario", "paper-sim-all", "--policy", "always", "--episodes", "1",
            "--horizon", "0.2", "--json"]
    plain = run_json(capsys, *base)
    assert (plain["capacity"], plain["contention"], plain["messages_dropped"]) == (None, None, 0)
    # every agent broadcasts every step: over a channel of 1 they all collide, and a queue
    # lets exactly one broadcast a step through
    collide = run_json(capsys, *base, "--capacity", "1")
    assert (collide["capacity"], collide["contention"]) == (1, "collide")
    assert collide["messages_delivered"] == 0 < collide["messages_dropped"]
    queue = run_json(capsys, *base, "--capacity", "1", "--contention", "queue")
    assert queue["contention"] == "queue" and 0 < queue["messages_delivered"]
    assert queue["messages_delivered"] < plain["messages_delivered"]
    for bad, words in ((["--contention", "queue"], "needs --capacity"),
                       (["--capacity", "0"], "expected an integer >= 1"),
                       (["--capacity", "1", "--contention", "drop"], "invalid choice")):
        assert main(base[:-1] + bad) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err


def test_an_error_caused_by_ctrl_c_is_the_interrupt(monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    # a SIGINT inside a C extension's initialisation surfaces as its ImportError, caused by
    # the KeyboardInterrupt: exit 130 and one line, not an internal error
    from etc_envs import cli

    def interrupted_import(args: object) -> int:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ctrl_c:
            raise ImportError("initialization failed") from ctrl_c

    monkeypatch.setitem(cli._COMMANDS, "info", interrupted_import)
    assert main(["info", "--scenario", "paper-sim-all"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["etc-envs: interrupted"]

"""``benchmark --ray``: the work spread over Ray tasks gives the serial run's ``pareto.csv``.

The Ray tests share one local Ray instance of 2 CPUs (started once, about 5-10 s); they are
skipped only where ``ray`` cannot be imported. The flag checks need no Ray.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from etc_envs import cli
from etc_envs.experiments.benchmark_tasks import tuned_rows
from etc_envs.experiments.tuning import tune_families
from etc_envs.scenarios import make_scenario

NO_RAY = "ray is not installed (pip install '.[ray]')"
#: A tiny benchmark: two scenarios, three families, a policy, the limit on short episodes.
TINY = ["--scenario", "paper-sim-all", "--scenario", "stop-and-go", "--family", "etc",
        "--family", "periodic", "--family", "random", "--quick", "--episodes", "2",
        "--tune-episodes", "2", "--horizon", "1", "--policy", "p=periodic:0.05",
        "--limit", "on", "--limit-episodes", "1", "--limit-horizon", "0.03",
        "--limit-lookahead", "0.01"]


@pytest.fixture(scope="module")
def local_ray() -> Any:
    """One local Ray instance of 2 CPUs for the module (the CLI uses a running one)."""
    ray = pytest.importorskip("ray", reason=NO_RAY)
    from etc_envs.experiments.cluster import start_ray

    start_ray(num_cpus=2)
    yield ray
    ray.shutdown()


def _untimed(value: Any) -> Any:
    """``value`` without its wall and CPU times (the only thing a Ray run may change)."""
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in ("seconds", "cpu_seconds")}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


@pytest.mark.system
def test_ray_benchmark_writes_the_serial_pareto_csv(tmp_path: Path, local_ray: Any,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    serial, spread = tmp_path / "serial", tmp_path / "ray"
    assert cli.main(["benchmark", "--out", str(serial), *TINY]) == 0
    capsys.readouterr()
    assert cli.main(["benchmark", "--out", str(spread), *TINY, "--ray", "--progress"]) == 0
    out = capsys.readouterr().out
    # byte for byte, in the serial order: scenarios as given, always, the families, the policy
    assert (spread / "pareto.csv").read_bytes() == (serial / "pareto.csv").read_bytes()
    rows = (serial / "pareto.csv").read_text().splitlines()[1:]
    assert [r.split(",")[1] for r in rows if r.startswith("paper-sim-all,")][:2] == \
        ["always", "etc"]
    assert {r.split(",")[0] for r in rows} == {"paper-sim-all", "stop-and-go"}
    for name in ("points.json", "limit.json"):   # the rest too, but for the times
        got, want = (json.loads((d / name).read_text()) for d in (spread, serial))
        assert _untimed(got) == _untimed(want), name
    limit = json.loads((spread / "limit.json").read_text())
    assert all(limit[s]["points"] for s in ("paper-sim-all", "stop-and-go"))
    # every task (2 scenarios x (3 families + the limit + the policy)) said it finished
    assert out.count(" tasks)") == 10 and "stop-and-go/limit: done" in out
    assert "benchmark: paper-sim-all done in" in out
    assert "Run as 10 Ray tasks on 2 CPUs" in (spread / "report.md").read_text()


@pytest.mark.system
def test_a_real_gcs_passes_the_protocol_check(local_ray: Any) -> None:
    """The check ``--address HOST:PORT`` runs first lets a real Ray head's GCS through."""
    from etc_envs.experiments.cluster import check_reachable

    assert check_reachable(local_ray.get_runtime_context().gcs_address) is None


def test_families_tuned_one_at_a_time_reassemble_in_the_serial_order() -> None:
    scenario = make_scenario("paper-sim-all", horizon=0.5)
    kw = {"tune_episodes": 1, "eval_episodes": 1, "quick": True}
    families = ["periodic", "random", "etc"]
    whole = tune_families(scenario, families, **kw)
    parts = [tune_families(scenario, [f], **kw) for f in families]
    assert _untimed(tuned_rows(parts)) == _untimed(whole)
    assert [r["family"] for r in whole][:2] == ["always", "periodic"]
    assert tuned_rows([tune_families(scenario, [], **kw)]) == tune_families(scenario, [], **kw)
    assert tuned_rows([]) == []


def _error(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    assert cli.main(["benchmark", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("flags", [["--address", "auto"], ["--num-cpus", "2"]])
def test_ray_flags_need_ray(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                            flags: list[str]) -> None:
    line = _error(capsys, "--out", str(tmp_path / "b"), *flags)
    assert f"argument {flags[0]}: needs --ray" in line
    assert not (tmp_path / "b").exists()


def test_without_ray_one_line_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)   # `import ray` raises ImportError
    line = _error(capsys, "--out", str(tmp_path / "b"), "--ray")
    assert 'pip install "etc-envs[ray]"' in line and 'pip install ".[ray]"' in line


@pytest.mark.parametrize("address", ["host:x", "ray://", "http://host:80", "a..b:1"])
def test_bad_address_form_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      address: str) -> None:
    pytest.importorskip("ray", reason=NO_RAY)
    line = _error(capsys, "--out", str(tmp_path / "b"), "--ray", "--address", address)
    assert "--address must be auto, local, ray://HOST:PORT or HOST:PORT" in line


def test_num_cpus_is_for_a_local_instance(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray", reason=NO_RAY)
    line = _error(capsys, "--out", str(tmp_path / "b"), "--ray", "--address", "auto",
                  "--num-cpus", "2")
    assert "--num-cpus: sizes a local Ray instance" in line


def test_unreachable_cluster_is_one_line_and_writes_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ray", reason=NO_RAY)
    out = tmp_path / "b"
    line = _error(capsys, "--out", str(out), "--scenario", "paper-sim-all", "--ray",
                  "--address", "127.0.0.1:1")
    assert "--address 127.0.0.1:1: no Ray cluster answers at 127.0.0.1:1" in line
    assert not out.exists()

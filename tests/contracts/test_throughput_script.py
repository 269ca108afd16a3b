"""Smoke test of studies/throughput.py: keys present, numbers positive and finite."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from paths import ROOT

SCRIPT = ROOT / "studies" / "throughput.py"

BATCH_KEYS = ("1", "64", "1024", "4096")
SCALAR_KEYS = ("parallel_env_steps_per_s", "sb3_vecenv_agent_steps_per_s",
               "ppo_agent_steps_per_s", "ppo_env_time_fraction", "peak_rss_mb")


def _positive_finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


@pytest.mark.system
def test_throughput_quick_json():
    # the script's JSON contract, not its figures (0.05 s a measurement: they are noise);
    # the timeout only guards against a hang, far beyond what a loaded machine needs
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--budget", "0.05",
                           "--json"], cwd=ROOT, capture_output=True, text=True, timeout=1800,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stdout
    res = json.loads(lines[0])
    for table in ("core", "roofline", "core_twin", "twin_ratio"):
        assert set(res[table]) == set(BATCH_KEYS), res[table]
        for b in BATCH_KEYS:
            assert _positive_finite(res[table][b]), (table, b, res[table][b])
    for key in SCALAR_KEYS:
        assert _positive_finite(res[key]), (key, res.get(key))
    assert res["ppo_env_time_fraction"] <= 1.0
    assert set(res["core_large"]) == {"100", "200"}
    assert all(_positive_finite(v) for v in res["core_large"].values())
    assert set(res["swarm"]) == {"n1000_b64", "n10000_b8"}
    for point in res["swarm"].values():   # both large teams take the sparse path
        assert point["sparse"] is True and point["steps"] >= 20
        assert _positive_finite(point["rate"]) and _positive_finite(point["rss_mb"])
    machine = res["machine"]
    assert _positive_finite(machine["cpu_count"])
    assert isinstance(machine["numpy"], str) and machine["numpy"]
    assert isinstance(machine["python"], str) and machine["python"]
    assert res["quick"] is True
    assert res["n"] == 10
    assert isinstance(res["notes"], str) and res["notes"]
    for key in ("mpe2_simple_spread_steps_per_s", "vmas_simple_spread_agent_steps_per_s"):
        if key in res:
            assert _positive_finite(res[key]), (key, res[key])

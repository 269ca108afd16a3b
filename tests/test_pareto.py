"""Pareto comparison at equal disagreement (etc_envs.pareto.compare) and the report."""

from __future__ import annotations

import math

import pytest

from etc_envs.metrics import interpolate_rate, pareto_mask
from etc_envs.pareto import compare, write_report


def _pt(family, rate, dis, label=None, scenario="s"):
    return {"scenario": scenario, "family": family, "spec": label or family,
            "label": label or f"{family}@{rate}", "events_per_agent_per_s": rate,
            "mean_disagreement": dis, "final_disagreement": dis, "forced_events": 0,
            "bound_violations": 0, "episodes": 1, "seed": 0}


POINTS = [
    _pt("always", 200.0, 1.0),
    _pt("etc", 20.0, 1.1), _pt("etc", 5.0, 1.2), _pt("etc", 2.0, 1.6),
    _pt("periodic", 100.0, 1.05), _pt("periodic", 25.0, 1.3),
    _pt("relative", 6.0, 0.8), _pt("relative", 3.0, 3.0),   # a front that beats always
    _pt("learned", 4.0, 1.1, "a"),      # ETC needs 20 there -> ratio 0.2
    _pt("learned", 3.0, 0.9, "b"),      # better than always: unreachable for every family
    _pt("learned", 1.0, 2.0, "c"),      # more disagreement than every sweep point
]


def test_compare_interpolates_on_each_front():
    rows = {r["label"]: r for r in compare(POINTS)}
    assert rows["a"]["etc_rate"] == pytest.approx(20.0)
    assert rows["a"]["etc_ratio"] == pytest.approx(0.2)
    # periodic between (100, 1.05) and (25, 1.3), log-log interpolation at 1.1
    t = (math.log(1.1) - math.log(1.05)) / (math.log(1.3) - math.log(1.05))
    expected = math.exp(math.log(100) + t * (math.log(25) - math.log(100)))
    assert rows["a"]["periodic_rate"] == pytest.approx(expected)
    assert math.isinf(rows["b"]["etc_rate"]) and rows["b"]["etc_ratio"] == 0.0
    # relative reaches less disagreement than always: b is interpolated on its own front
    t = (math.log(0.9) - math.log(0.8)) / (math.log(3.0) - math.log(0.8))
    assert rows["b"]["relative_rate"] == pytest.approx(math.exp(math.log(6) + t * math.log(0.5)))
    # c is dominated by ETC's sparsest point (2.0, 1.6): ETC needs at most 2 events
    assert rows["c"]["etc_rate"] == 2.0 and rows["c"]["etc_bound"] == "≤"
    assert rows["c"]["etc_ratio"] == pytest.approx(0.5) and rows["a"]["etc_bound"] == ""
    assert "always_rate" not in rows["a"]


def test_family_without_points_in_a_scenario_is_not_compared():
    rows = compare([_pt("always", 200.0, 1.0, scenario="B"), _pt("etc", 5.0, 1.2),
                    _pt("learned", 4.0, 1.1, "x", scenario="B")])
    assert math.isnan(rows[0]["etc_rate"]) and math.isnan(rows[0]["etc_ratio"])


def test_pareto_mask_and_interpolation():
    keep = pareto_mask([1, 2, 3, 2.5], [3, 2, 1, 2.5])
    assert keep.tolist() == [True, True, True, False]
    assert math.isnan(interpolate_rate([1, 2], [2, 1], 5.0))


def test_write_report(tmp_path):
    path = write_report(POINTS, tmp_path, notes=["note line"])
    text = path.read_text()
    assert "note line" in text and "unreachable" in text and "| s | a |" in text
    assert "≤2" in text and "≥0.5" in text
    assert (tmp_path / "pareto.png").stat().st_size > 0
    assert (tmp_path / "pareto.csv").read_text().count("\n") == len(POINTS) + 1

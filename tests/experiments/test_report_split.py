"""pareto.py is the front maths; report.py writes the files."""

from __future__ import annotations

import ast
from pathlib import Path

from etc_envs.experiments import pareto, report


def _imports(module) -> set[str]:
    tree = ast.parse(Path(module.__file__).read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_the_front_maths_writes_no_file_and_draws_nothing():
    used = _imports(pareto)
    assert not {"csv", "matplotlib", "matplotlib.figure", "etc_envs.experiments.plots"} & used
    text = Path(pareto.__file__).read_text(encoding="utf-8")
    assert "write_text" not in text and "write_json" not in text and "open(" not in text


def test_the_report_computes_no_front():
    text = Path(report.__file__).read_text(encoding="utf-8")
    assert "class Front" not in text and "def compare_policy" not in text
    assert "paired_resamples" not in text and "pareto_mask" not in text


def test_write_report_still_resolves_from_pareto():
    from etc_envs.experiments.pareto import write_report

    assert write_report is report.write_report
    assert "write_report" not in pareto.__all__ and "write_report" in report.__all__

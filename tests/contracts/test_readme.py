"""The README's Python snippets and command-line examples run as a user would run them.

Each fenced ``python`` block of the README runs in a fresh interpreter in an empty folder;
each command of its command-line block runs there too. Budgets are cut where a snippet would
train or sweep for long: every cut is an exact text replacement listed below, and a
replacement that no longer matches the README fails the test (so a changed README is noticed,
never silently skipped).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from paths import ROOT

README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"^```(\w*)\n(.*?)^```", README, flags=re.S | re.M)
PYTHON = [code for lang, code in BLOCKS if lang == "python"]
CLI = [line for lang, code in BLOCKS if lang == "bash" for line in code.splitlines()
       if line.startswith("python -m etc_envs ")]

#: Python snippet (by its first distinctive text) -> replacements that cut its budget.
PYTHON_BUDGETS = {
    'parse_policy("etc"), episodes=10': [('episodes=10', 'episodes=2')],
}
#: CLI subcommand -> extra arguments that cut its budget.
CLI_BUDGETS = {
    "benchmark": ["--quick", "--episodes", "2", "--tune-episodes", "1", "--horizon", "1",
                  "--family", "etc"],
    "robustness": ["--episodes", "1", "--horizon", "0.3"],
}
TIMEOUT = 300


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env["MPLBACKEND"] = "Agg"
    return env


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True,
                              timeout=TIMEOUT, check=False)
    except subprocess.TimeoutExpired as exc:   # subprocess.run kills the child first
        pytest.fail(f"{argv[:4]} ran past {TIMEOUT} s: {exc}")


def test_the_readme_has_the_snippets_this_file_runs():
    assert len(PYTHON) >= 4 and len(CLI) >= 5
    for key in PYTHON_BUDGETS:
        assert sum(key in code for code in PYTHON) == 1, key
    assert any(line.split()[3] == "benchmark" for line in CLI)


@pytest.mark.parametrize("index", range(len(PYTHON)))
def test_readme_python_snippet_runs(index, tmp_path):
    code = PYTHON[index]
    for key, cuts in PYTHON_BUDGETS.items():
        if key in code:
            for old, new in cuts:
                assert old in code, (old, code)
                code = code.replace(old, new)
    proc = _run([sys.executable, "-c", code], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    if "result = evaluate(" in code:   # it prints three figures with their intervals
        lines = proc.stdout.strip().splitlines()
        assert [line.split()[0] for line in lines] == [
            "comm_error", "mean_disagreement", "events_per_agent_per_s"]
    if "evaluate_teams(" in code:   # (mean, std) of the team returns, finite
        mean, std = (float(x) for x in proc.stdout.strip().splitlines()[-1].strip("()")
                     .split(","))
        assert mean < 0 and std >= 0


@pytest.mark.parametrize("line", CLI, ids=[" ".join(c.split()[3:5]) for c in CLI])
def test_readme_command_line_example_runs(line, tmp_path):
    argv = shlex.split(line)
    command = argv[3]
    argv = [sys.executable, *argv[1:], *CLI_BUDGETS.get(command, [])]
    # as written, from the clone's root: its files (the example topology) at the same
    # relative paths, its outputs in this test's folder
    (tmp_path / "etc_envs").symlink_to(ROOT / "etc_envs", target_is_directory=True)
    proc = _run(argv, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    if "--json" in argv:
        data = json.loads(proc.stdout.strip().splitlines()[-1])
        assert isinstance(data, dict) and data
    for flag in ("--plot", "--out"):
        if flag in argv:
            assert (tmp_path / argv[argv.index(flag) + 1]).exists()


def test_train_help_runs(tmp_path):
    proc = _run([sys.executable, str(ROOT / "train.py"), "--help"], tmp_path)
    assert proc.returncode == 0 and "--total-timesteps" in proc.stdout, proc.stderr[-2000:]

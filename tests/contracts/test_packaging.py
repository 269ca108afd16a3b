"""What a user installs: the sdist and the wheel built from it, used outside the checkout.

One build per session (a module fixture): the repository's files are copied to a temporary
folder, an sdist is built there, and the wheel is built from that sdist (so a file the sdist
lacks is missing from the wheel too). The wheel is then installed with ``pip --target`` into
a folder that is put first on ``PYTHONPATH``, and every command runs in an empty folder far
from the checkout.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest
from paths import ROOT

_IGNORE = shutil.ignore_patterns(".git", "runs", "build", "dist", "*.egg-info", "__pycache__",
                                 ".pytest_cache", ".ruff_cache", ".hypothesis", "mutants",
                                 ".venv", "*.pyc")


def _run(argv: list[str], cwd: Path, env: dict[str, str] | None = None,
         timeout: float = 300) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, check=False)
    assert proc.returncode == 0, (argv, proc.stdout[-2000:], proc.stderr[-3000:])
    return proc


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The sdist, the wheel built from it, and the wheel installed into a folder."""
    base = tmp_path_factory.mktemp("packaging")
    src = base / "src"
    shutil.copytree(ROOT, src, ignore=_IGNORE)
    dist = base / "dist"
    # the sdist, and a wheel straight from the tree (its build log is where setuptools warns
    # of shipped folders missing from `packages`); the wheel used below is the sdist's
    log = _run([sys.executable, "-c", "import sys; from setuptools import build_meta as b; "
                "print(b.build_sdist(sys.argv[1])); print(b.build_wheel(sys.argv[2]))",
                str(dist), str(base / "tree-wheel")], src)
    (sdist,) = dist.glob("*.tar.gz")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
          "-w", str(dist), str(sdist)], base)
    (wheel,) = dist.glob("*.whl")
    target = base / "site"
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
          str(wheel)], base)
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    return {"sdist": sdist, "wheel": wheel, "target": target, "cwd": elsewhere, "base": base,
            "log": log.stdout + log.stderr}


@pytest.mark.system
def test_the_build_lists_every_folder_it_ships(built):
    """setuptools warns of shipped folders missing from ``packages`` (data it may drop)."""
    assert "Package would be ignored" not in built["log"]
    assert "is absent from the `packages` configuration" not in built["log"]


def _installed_env(built: dict[str, Path], *extra: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(str(p) for p in (built["target"], *extra))
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.mark.system
def test_the_wheel_installs_one_top_level_name_and_the_documented_files(built):
    names = zipfile.ZipFile(built["wheel"]).namelist()
    top = {name.split("/")[0] for name in names}
    assert top == {"etc_envs", f"{built['wheel'].name.split('-')[0]}-0.1.0.dist-info"}, top
    pretrained = "etc_envs/baselines/pretrained/"
    for name in ("ppo_trigger.zip", "config.json", "README.md", "pareto.csv", "pareto.png",
                 "report.md", "front/README.md", "front/pareto.csv", "front/sweep.json",
                 "front/generalization/report.md"):
        assert pretrained + name in names, name
    for name in ("etc_envs/data/example_topology.json", "etc_envs/py.typed",
                 "etc_envs/main_job.py", "etc_envs/baselines/learned.py"):
        assert name in names, name
    # the tuned tables of every registered scenario (experiments/tuned.py reads them)
    from etc_envs import SCENARIO_NAMES

    for scenario in SCENARIO_NAMES:
        assert f"etc_envs/data/tuned/{scenario}.json" in names, scenario
    meta = next(n for n in names if n.endswith("dist-info/METADATA"))
    text = zipfile.ZipFile(built["wheel"]).read(meta).decode()
    assert "License-Expression: MIT" in text
    assert any(n.endswith("dist-info/licenses/LICENSE") for n in names)
    extras = {line.split(": ", 1)[1] for line in text.splitlines()
              if line.startswith("Provides-Extra: ")}
    assert "bench" not in extras and {"train", "test", "benchmarl"} <= extras


@pytest.mark.system
def test_the_sdist_carries_the_scripts_and_what_its_tests_need(built):
    with tarfile.open(built["sdist"]) as tar:
        names = {name.split("/", 1)[1] for name in tar.getnames() if "/" in name}
    for name in ("train.py", "sweep.py", "LICENSE", "CITATION.cff", "CHANGELOG.md", "README.md",
                 "tests/conftest.py", "tests/oracles.py", "tests/data/pinned_evaluate.json",
                 "tests/__init__.py", "tests/paths.py", "tests/sim/__init__.py",
                 "tests/sim/test_core.py",
                 "etc_envs/baselines/pretrained/ppo_trigger.zip",
                 "etc_envs/baselines/pretrained/pareto.png",
                 "studies/planted_bugs.py", "studies/scaling.png"):
        assert name in names, name


@pytest.mark.system
def test_the_installed_wheel_works_from_any_directory(built):
    env = _installed_env(built)
    cwd = built["cwd"]
    where = _run([sys.executable, "-c", "import etc_envs, etc_envs.baselines as b; "
                  "print(etc_envs.__file__); print(b.__file__)"], cwd, env).stdout.split()
    assert all(Path(p).is_relative_to(built["target"]) for p in where), where
    # no top-level `baselines`: OpenAI's package of that name cannot collide with ours
    proc = subprocess.run([sys.executable, "-c", "import baselines"], cwd=cwd, env=env,
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 1 and "ModuleNotFoundError" in proc.stderr
    out = _run([sys.executable, "-m", "etc_envs", "evaluate", "--scenario", "paper-sim-all",
                "--policy", "pretrained", "--horizon", "0.2", "--episodes", "1", "--json"],
               cwd, env).stdout
    assert '"policy": "pretrained"' in out and '"comm_error"' in out
    # the main job and the sweep are reachable without the checkout's scripts
    assert "--total-timesteps" in _run([sys.executable, "-m", "etc_envs", "train", "--help"],
                                       cwd, env).stdout
    assert "--cpus-per-trial" in _run([sys.executable, "-m", "etc_envs", "sweep", "--help"],
                                      cwd, env).stdout
    # a path to the shipped zip from elsewhere says where the shipped policies are
    proc = subprocess.run([sys.executable, "-m", "etc_envs", "evaluate", "--scenario",
                           "paper-sim-all", "--policy", "baselines/pretrained/ppo_trigger.zip"],
                          cwd=cwd, env=env, capture_output=True, text=True, check=False)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "--policy pretrained" in proc.stderr and str(built["target"]) in proc.stderr


@pytest.mark.system
def test_a_package_named_baselines_beside_ours_changes_nothing(built):
    other = built["base"] / "openai"
    (other / "baselines").mkdir(parents=True)
    (other / "baselines" / "__init__.py").write_text("NAME = 'openai'\n")
    env = _installed_env(built, other)
    out = _run([sys.executable, "-c", "import baselines; from etc_envs.baselines import "
                "parse_policy; print(baselines.NAME, parse_policy('etc').spec)"],
               built["cwd"], env).stdout.split()
    assert out == ["openai", "etc"]


@pytest.mark.system
def test_the_unpacked_sdist_runs_its_tests(built, tmp_path):
    with tarfile.open(built["sdist"]) as tar:
        tar.extractall(tmp_path, filter="data")
    (src,) = tmp_path.iterdir()
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env["MPLBACKEND"] = "Agg"
    where = _run([sys.executable, "-c", "import etc_envs.baselines as b; print(b.__file__)"],
                 src, env).stdout.strip()
    # the sdist's, not the checkout's
    assert Path(where) == src / "etc_envs" / "baselines" / "__init__.py"
    collected = _run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p",
                      "no:randomly", "-p", "no:cacheprovider"], src, env).stdout
    assert "error" not in collected.lower().split("\n")[-2], collected[-2000:]
    assert "tests/training/test_training.py::" in collected
    assert "tests/contracts/test_security.py::" in collected
    # every layer's tests (the folders of tests/contracts/test_layout.py)
    for folder in ("sim", "topology", "task", "envs", "baselines", "experiments", "training",
                   "contracts", "cli", "analysis"):
        assert f"tests/{folder}/test_" in collected, folder
    ran = _run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p",
                "no:cacheprovider", "tests/topology/test_topology.py",
                "tests/baselines/test_triggers.py"], src, env).stdout
    assert re.search(r"^\d+ passed", ran.splitlines()[-1]), ran[-500:]   # rc 0: none failed


def test_the_paper_is_cited_not_pointed_to():
    readme = (ROOT / "README.md").read_text()
    assert "shared/paper" not in readme      # a clone has no such folder
    first = readme.split("\n\n")[1]        # the opening paragraph names the paper itself
    assert "Event-Triggered Control for Weight-Unbalanced Directed Robot Networks" in first
    cff = (ROOT / "CITATION.cff").read_text()
    assert cff.startswith("cff-version: 1.2.0\n") and "\nlicense: MIT\n" in cff
    paper = cff.split("preferred-citation:\n", 1)[1]
    assert 'title: "Event-Triggered Control for Weight-Unbalanced Directed Robot Networks"' \
        in paper
    assert [line.split(": ")[1] for line in paper.splitlines() if "family-names" in line] == [
        "Pabon", "Cardona", "Ospina", "Calderon", "Mojica-Nava"]

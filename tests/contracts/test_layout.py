"""The suite's own layout: the test files mirror the package's layers (issue 28, item 7).

Every ``tests/**/test_*.py`` lives in exactly one of the layer folders (``tests/sim/``,
``tests/contracts/``, ...), one level down, and each folder is a package (an
``__init__.py``): pytest then imports ``tests/sim/test_core.py`` as ``tests.sim.test_core``,
so two folders may hold files of the same name. ``tests/`` itself holds only the shared
helpers and the data, never a test.
"""

from __future__ import annotations

import fnmatch
import importlib
import re

import pytest
from paths import ROOT, TESTS

#: one folder per layer of the package (ARCHITECTURE.md, "Tests"), each with its one job
FOLDERS = ("sim", "topology", "task", "envs", "baselines", "experiments", "training",
           "contracts", "cli", "analysis")
#: what stays at the top of tests/: the shared helpers and the pinned data
HELPERS = {"__init__.py", "conftest.py", "paths.py", "oracles.py", "processes.py", "zips.py"}
#: test files other work added at the top while the suite moved (issue 28, item 7), as fnmatch
#: patterns: each is to move into its layer's folder, and its pattern then leaves this tuple
NOT_YET_MOVED: tuple[str, ...] = ()


def _not_yet_moved(name: str) -> bool:
    return any(fnmatch.fnmatch(name, pattern) for pattern in NOT_YET_MOVED)


def _misplaced(tests) -> list[str]:
    """The test files of ``tests`` that are not one level down in a layer folder."""
    return sorted(str(path.relative_to(tests)) for path in tests.rglob("test_*.py")
                  if (path.parent.parent != tests or path.parent.name not in FOLDERS)
                  and not (path.parent == tests and _not_yet_moved(path.name)))


def test_every_test_file_lives_in_a_layer_folder():
    assert _misplaced(TESTS) == []


def test_the_top_of_tests_holds_only_the_helpers_and_the_data():
    top = {path.name for path in TESTS.iterdir() if path.name != "__pycache__"
           and not path.name.startswith(".") and not _not_yet_moved(path.name)}
    assert top - HELPERS - set(FOLDERS) == {"data"}
    assert (TESTS / "data" / "pinned_evaluate.json").is_file()


@pytest.mark.parametrize("folder", FOLDERS)
def test_every_layer_folder_is_a_package_with_tests(folder):
    # without the __init__.py a file would be imported by its bare name, and a second file of
    # that name in another folder would fail the collection ("import file mismatch")
    assert (TESTS / folder / "__init__.py").is_file()
    assert list((TESTS / folder).glob("test_*.py")), f"tests/{folder}/ holds no test file"


def test_the_helpers_import_by_their_bare_names_and_the_root_comes_first():
    import sys

    assert ROOT == TESTS.parent and (ROOT / "pyproject.toml").is_file()
    assert sys.path.index(str(ROOT)) < sys.path.index(str(TESTS))
    for name in ("oracles", "processes", "zips", "paths"):
        assert importlib.import_module(name).__file__ == str(TESTS / f"{name}.py")
    # a test module is known by its folder: the same name in two folders stays two modules
    assert __name__ == "tests.contracts.test_layout"


def test_the_check_finds_a_test_file_left_at_the_top(tmp_path):
    for folder in ("sim", "contracts"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "test_core.py").write_text("")
    assert _misplaced(tmp_path) == []
    (tmp_path / "test_new.py").write_text("")
    (tmp_path / "sim" / "deeper").mkdir()
    (tmp_path / "sim" / "deeper" / "test_x.py").write_text("")
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "test_y.py").write_text("")
    assert _misplaced(tmp_path) == ["elsewhere/test_y.py", "sim/deeper/test_x.py", "test_new.py"]


#: the files that name test files or test ids (the README too, once its paths are the new
#: ones); CHANGELOG.md keeps the old names as history
NAMING = ("README.md", "pyproject.toml", "ARCHITECTURE.md", "MANIFEST.in", ".ci/run",
          ".ci/benchmarl", "studies/*.py",
          "studies/*.md", "etc_envs/**/*.py", "tests/**/*.py")
_NAMED = re.compile(r"\btests/([\w/]+\.py)(?:::\s*(\w+))?")


def _stale(root) -> list[str]:
    """Each ``tests/....py`` (or ``...py::test_name``) named in ``NAMING`` that does not exist."""
    stale = []
    for pattern in NAMING:
        for path in sorted(root.glob(pattern)):
            if not path.is_file() or path.name == "test_layout.py":   # its own examples
                continue
            text = path.read_text(encoding="utf-8")
            for match in _NAMED.finditer(text):
                target = root / "tests" / match[1]
                name = match[2]
                if not target.is_file() or (
                        name and not re.search(rf"^def {name}\b", target.read_text(), re.M)):
                    stale.append(f"{path.relative_to(root)}: {match[0]}")
    return stale


def test_every_test_path_named_in_the_repository_exists():
    assert _stale(ROOT) == []


def test_the_mutation_runs_select_existing_test_files():
    tomllib = pytest.importorskip("tomllib")   # Python 3.11+
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mutmut"]
    selected = config["pytest_add_cli_args_test_selection"]
    assert selected and [p for p in selected if not (ROOT / p).is_file()] == []


def test_the_stale_path_check_finds_a_moved_file_and_a_renamed_test(tmp_path):
    (tmp_path / "tests" / "sim").mkdir(parents=True)
    (tmp_path / "tests" / "sim" / "test_core.py").write_text("def test_step():\n    pass\n")
    (tmp_path / "ARCHITECTURE.md").write_text("see `tests/sim/test_core.py::test_step`\n")
    assert _stale(tmp_path) == []
    (tmp_path / "ARCHITECTURE.md").write_text(
        "`tests/test_core.py`, ``tests/sim/test_core.py::\ntest_gone``\n")
    assert _stale(tmp_path) == ["ARCHITECTURE.md: tests/test_core.py",
                                "ARCHITECTURE.md: tests/sim/test_core.py::\ntest_gone"]

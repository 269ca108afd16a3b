"""The layering and the module paths: every module in a layer of the import contract.

Moved out of tests/sim/test_core.py (issue 28, item 7). ``.ci/lint-imports`` checks the
contracts of ``pyproject.toml``; these tests check that nothing escapes them and that the old
module paths stay removed.
"""

from __future__ import annotations

import pytest
from paths import ROOT


@pytest.mark.parametrize("name", ["metrics", "pareto", "robustness", "figures", "tuning",
                                  "benchmark", "stats", "plots"])
def test_the_old_experiment_module_paths_are_gone(name):
    # deprecated (a DeprecationWarning) for one release, then removed (CHANGELOG.md); the
    # modules are etc_envs.experiments.*
    import importlib
    import sys

    sys.modules.pop(f"etc_envs.{name}", None)
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(f"etc_envs.{name}")
    assert importlib.import_module(f"etc_envs.experiments.{name}").__name__ == \
        f"etc_envs.experiments.{name}"


def test_every_module_is_in_an_import_linter_layer():
    """A module outside the layers contract is checked by nothing (main_job was)."""
    tomllib = pytest.importorskip("tomllib")   # Python 3.11+
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layered = {name.strip() for contract in config["contracts"]
               if contract["type"] == "layers" and "containers" not in contract
               for layer in contract["layers"] for name in layer.split("|")}
    package = ROOT / "etc_envs"
    modules = {f"etc_envs.{p.stem}" for p in package.glob("*.py")
               if p.stem not in ("__init__", "__main__")}
    modules |= {f"etc_envs.{p.parent.name}" for p in package.glob("*/__init__.py")}
    modules.add("etc_envs.baselines")
    assert sorted(modules - layered) == []

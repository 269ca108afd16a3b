"""etc-envs: event-triggered communication environments for leader-follower robot teams.

Importing the package registers the Gymnasium ids in the ``etc_envs/`` namespace, so both
``gym.make("etc_envs/LeaderFollower-v0")`` after ``import etc_envs`` and
``gym.make("etc_envs:etc_envs/LeaderFollower-v0")`` without it work.

The trigger policies are :mod:`etc_envs.baselines`. A wheel installs them inside the package;
in a checkout they are the repository's top-level ``baselines/`` folder, which pyproject's
``package-dir`` maps to that name (and :func:`_map_checkout_baselines` below, for a checkout
run without an install or an unpacked sdist).
"""

import os
import sys

# first of all (os and sys are loaded before any script): python -m etc_envs imports this
# package before __main__.py, and a Ctrl-C here is one line and exit 130, not a traceback
if sys.argv[:1] == ["-m"]:

    def _interrupted(kind, value, tb, _default=sys.excepthook):  # noqa: ANN001, ANN202
        """Ctrl-C while the package imports: one line and exit 130, not a traceback."""
        if issubclass(kind, KeyboardInterrupt):
            print("etc-envs: interrupted", file=sys.stderr, flush=True)
            os._exit(130)
        _default(kind, value, tb)

    sys.excepthook = _interrupted

import importlib.abc  # noqa: E402
import importlib.machinery  # noqa: E402
import importlib.util  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium  # noqa: E402

from etc_envs.scenarios import SCENARIO_NAMES, Scenario, make_scenario
from etc_envs.topology import Topology

__version__ = "0.1.0"
__all__ = ["Topology", "Scenario", "make_scenario", "SCENARIO_NAMES", "__version__"]



class _CheckoutBaselines(importlib.abc.MetaPathFinder):
    """Finds ``etc_envs.baselines`` in a checkout's top-level ``baselines/`` folder."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder

    def find_spec(self, fullname: str, path: object = None,
                  target: object = None) -> importlib.machinery.ModuleSpec | None:
        """The spec of ``etc_envs.baselines`` (its submodules follow its ``__path__``)."""
        if fullname != "etc_envs.baselines":
            return None
        return importlib.util.spec_from_file_location(
            fullname, self.folder / "__init__.py", submodule_search_locations=[str(self.folder)])


def _map_checkout_baselines() -> None:
    """In a checkout (no ``etc_envs/baselines/``), map the name to ``../baselines/``."""
    here = Path(__file__).resolve().parent
    folder = here.parent / "baselines"
    if (here / "baselines").is_dir() or not (folder / "__init__.py").is_file():
        return
    # first: before an editable install's finder, which maps the name to the folder of the
    # checkout it was installed from, not necessarily the one this etc_envs was loaded from
    sys.meta_path[:] = [f for f in sys.meta_path if type(f).__name__ != "_CheckoutBaselines"]
    sys.meta_path.insert(0, _CheckoutBaselines(folder))


_map_checkout_baselines()

# Gymnasium ids; guarded so a re-import (or importlib.reload) does not register twice. The env
# truncates itself at the scenario horizon, so no max_episode_steps / TimeLimit is set.
if "etc_envs/LeaderFollower-v0" not in gymnasium.registry:
    gymnasium.register(
        id="etc_envs/LeaderFollower-v0",
        entry_point="etc_envs.envs.gym_env:LeaderFollowerEnv",
        vector_entry_point="etc_envs.envs.gym_env:LeaderFollowerVectorEnv",
    )

"""etc-envs: event-triggered communication environments for leader-follower robot teams.

Importing the package registers the Gymnasium ids in the ``etc_envs/`` namespace, so both
``gym.make("etc_envs/LeaderFollower-v0")`` after ``import etc_envs`` (Gymnasium imported before
or after it) and ``gym.make("etc_envs:etc_envs/LeaderFollower-v0")`` without it work.

The root is light: it imports neither Gymnasium nor the simulator, so ``import
etc_envs.analysis`` or ``import etc_envs.topology`` loads only numpy, scipy and networkx.
``Scenario``, ``make_scenario``, ``SCENARIO_NAMES`` and ``Topology`` load on first use (a
module ``__getattr__``), and the ids are registered at once if Gymnasium is already imported,
else the moment it is (a one-shot ``sys.meta_path`` finder wraps Gymnasium's loader; the entry
points are strings, so registering loads no env).

The trigger policies are :mod:`etc_envs.baselines`, an ordinary subpackage
(``etc_envs/baselines/``); the repository's top-level ``baselines`` is a symbolic link to it,
for a reader of the repository, and is not an import name.
"""

import os
import sys

# first of all (os and sys are loaded before any script): python -m etc_envs imports this
# package before __main__.py, and a Ctrl-C here is one line and exit 130, not a traceback
if sys.argv[:1] == ["-m"]:

    def _interrupted(
        kind: type[BaseException],
        value: BaseException,
        tb: "types.TracebackType | None",  # types and Callable: imported below, for mypy only
        _default: "Callable[..., object]" = sys.excepthook,
    ) -> None:
        """Ctrl-C while the package imports: one line and exit 130, not a traceback."""
        if issubclass(kind, KeyboardInterrupt):
            print("etc-envs: interrupted", file=sys.stderr, flush=True)
            os._exit(130)
        _default(kind, value, tb)

    sys.excepthook = _interrupted

import importlib  # noqa: E402
import importlib.abc  # noqa: E402
import importlib.machinery  # noqa: E402
import types  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from typing import TYPE_CHECKING, Any, cast  # noqa: E402

if TYPE_CHECKING:
    from etc_envs.scenarios import SCENARIO_NAMES, Scenario, make_scenario
    from etc_envs.topology import Topology

__version__ = "0.1.0"
__all__ = ["Topology", "Scenario", "make_scenario", "SCENARIO_NAMES"]

# the names of __all__, each loaded from its module the first time it is asked for (PEP 562),
# so that `import etc_envs.analysis` or `etc_envs.topology` loads neither the simulator nor
# Gymnasium
_LAZY = {"Scenario": "etc_envs.scenarios", "make_scenario": "etc_envs.scenarios",
         "SCENARIO_NAMES": "etc_envs.scenarios", "Topology": "etc_envs.topology"}


def __getattr__(name: str) -> Any:  # noqa: ANN401 (whatever the name is bound to)
    """``etc_envs.Scenario`` and the other names of ``__all__``, imported on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value   # once: later look-ups do not come here
    return value


def __dir__() -> list[str]:
    """The module's names, the lazy ones of ``__all__`` included."""
    return sorted({*globals(), *_LAZY})


# ------------------------------------------------------------------ Gymnasium ids
_GYM_ID = "etc_envs/LeaderFollower-v0"


def _register_gym_ids() -> None:
    """Register the Gymnasium ids in the ``etc_envs/`` namespace, once.

    Guarded, so a re-import (or :func:`importlib.reload`) does not register twice (Gymnasium
    would warn). The env truncates itself at the scenario horizon, so no
    ``max_episode_steps`` / ``TimeLimit`` is set. The entry points are strings: the envs
    themselves load at the first ``gym.make``.
    """
    # here, not at the top: only called once Gymnasium is imported (the root must not load it)
    from gymnasium.envs.registration import register, registry

    if _GYM_ID in registry:
        return
    register(
        id=_GYM_ID,
        entry_point="etc_envs.envs.gym_env:LeaderFollowerEnv",
        vector_entry_point="etc_envs.envs.gym_env:LeaderFollowerVectorEnv",
    )


class _ThenRegister:
    """Gymnasium's own loader, registering our ids as soon as Gymnasium has loaded."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        """Gymnasium's loader's module."""
        return self.loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        """Run Gymnasium's ``__init__``, give the module its own loader back, register."""
        self.loader.exec_module(module)
        module.__loader__ = self.loader
        if module.__spec__ is not None:
            module.__spec__.loader = self.loader
        _drop_gymnasium_hooks()
        _register_gym_ids()

    def __getattr__(self, name: str) -> Any:  # noqa: ANN401 (the loader's own attributes)
        return getattr(self.loader, name)


class _RegisterOnGymnasium(importlib.abc.MetaPathFinder):
    """Finds ``gymnasium`` as the other finders would, with a loader that then registers."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: types.ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        """Gymnasium's spec from the finders after this one, its loader wrapped."""
        if fullname != "gymnasium":
            return None
        # the import system is iterating over sys.meta_path now: leave the list as it is
        for finder in list(sys.meta_path):
            if type(finder).__name__ == "_RegisterOnGymnasium" or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                if spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    # a loader by duck typing (it forwards every other attribute)
                    spec.loader = cast(importlib.abc.Loader, _ThenRegister(spec.loader))
                return spec
        return None


def _drop_gymnasium_hooks() -> None:
    """Take every :class:`_RegisterOnGymnasium` out of ``sys.meta_path`` (a reload's too)."""
    sys.meta_path[:] = [f for f in sys.meta_path
                        if type(f).__name__ != "_RegisterOnGymnasium"]


# Gymnasium loaded already (``gym.make("etc_envs:...")`` imports this package): register now.
# Not yet: register the moment it is, so that ``import etc_envs; import gymnasium`` finds the
# ids too, and a process that never imports Gymnasium (``import etc_envs.analysis``) never
# pays for it.
_drop_gymnasium_hooks()
if "gymnasium" in sys.modules:
    _register_gym_ids()
else:
    sys.meta_path.insert(0, _RegisterOnGymnasium())

"""A light root (issue 28, item 6): ``import etc_envs.analysis`` / ``etc_envs.topology`` load
neither Gymnasium nor the simulator, and the Gymnasium ids still exist whichever of
``etc_envs`` and ``gymnasium`` a program imports first.

Each check runs in a fresh interpreter: what a module imports is only visible before anything
else (this test session has imported everything) has loaded it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from paths import ROOT as REPO

HEAVY = ("gymnasium", "torch", "etc_envs.sim.core", "etc_envs.scenarios", "pettingzoo",
         "matplotlib")


def _python(code: str) -> str:
    """Run ``code`` in a fresh interpreter (warnings are errors): its stdout, stripped."""
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-W", "error", "-c", code], cwd=REPO,
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": path})
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.parametrize("module", ["etc_envs", "etc_envs.analysis", "etc_envs.topology"])
def test_light_modules_load_no_gymnasium_nor_simulator(module):
    loaded = _python(f"import sys, {module}\n"
                     f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    assert loaded == "[]", f"import {module} loaded {loaded}"


GYM_MAKE = ("e = gym.make({id!r}, scenario='paper-sim-all', horizon=0.05)\n"
            "obs, info = e.reset(seed=0)\n"
            "assert obs.shape == (11, 18), obs.shape\n"
            "ids = sorted(i for i in gym.registry if i.startswith('etc_envs/'))\n"
            "assert ids == ['etc_envs/LeaderFollower-v0'], ids\n"
            # the one-shot hook is gone and Gymnasium has its own loader back
            "assert not [f for f in sys.meta_path if 'Gymnasium' in type(f).__name__]\n"
            "assert type(gym.__loader__).__name__ == 'SourceFileLoader', gym.__loader__\n"
            "assert gym.__spec__.loader is gym.__loader__\n"
            "print('ok')\n")


@pytest.mark.parametrize("imports", [
    "import etc_envs\nimport gymnasium as gym\n",            # Gymnasium after the package
    "import etc_envs.analysis\nimport gymnasium as gym\n",   # after a light submodule only
    "import gymnasium as gym\nimport etc_envs\n",            # Gymnasium first
    "import gymnasium as gym\nimport etc_envs.topology\n",
    "import gymnasium.spaces\nimport etc_envs\nimport gymnasium as gym\n",
])
def test_ids_registered_in_either_import_order(imports):
    code = "import sys\n" + imports + GYM_MAKE.format(id="etc_envs/LeaderFollower-v0")
    assert _python(code) == "ok"


def test_colon_id_without_prior_import():
    code = ("import sys\nimport gymnasium as gym\nassert 'etc_envs' not in sys.modules\n"
            + GYM_MAKE.format(id="etc_envs:etc_envs/LeaderFollower-v0"))
    assert _python(code) == "ok"


def test_registered_once_across_reimports():
    # -W error: a second registration of the id would be Gymnasium's "Overriding" warning
    code = ("import importlib, sys\nimport etc_envs\nimport gymnasium as gym\n"
            "import etc_envs.envs\nimportlib.reload(etc_envs)\nimportlib.reload(etc_envs.envs)\n"
            "importlib.reload(gym)\n"
            + GYM_MAKE.format(id="etc_envs/LeaderFollower-v0"))
    assert _python(code) == "ok"


def test_all_names_resolve():
    code = ("import sys, etc_envs\n"
            "assert 'etc_envs.scenarios' not in sys.modules\n"
            "names = {n: getattr(etc_envs, n) for n in etc_envs.__all__}\n"
            "from etc_envs.scenarios import SCENARIO_NAMES, Scenario, make_scenario\n"
            "from etc_envs.topology import Topology\n"
            "assert names == {'Scenario': Scenario, 'make_scenario': make_scenario,\n"
            "                 'SCENARIO_NAMES': SCENARIO_NAMES, 'Topology': Topology}, names\n"
            "assert set(etc_envs.__all__) <= set(dir(etc_envs))\n"
            "star = {}\n"
            "exec('from etc_envs import *', star)\n"
            "assert {n: star[n] for n in etc_envs.__all__} == names\n"
            "assert etc_envs.make_scenario('paper-sim-all').name == 'paper-sim-all'\n"
            "assert etc_envs.__version__\n"
            "try:\n"
            "    etc_envs.no_such_name\n"
            "except AttributeError as exc:\n"
            "    assert 'no_such_name' in str(exc)\n"
            "else:\n"
            "    raise AssertionError('no AttributeError')\n"
            "print('ok')\n")
    assert _python(code) == "ok"


def test_submodule_import_still_works_beside_lazy_names():
    # `from etc_envs import <submodule>` goes through __getattr__ first: it must say
    # AttributeError (not KeyError or None) so the import system falls back to the submodule
    code = ("from etc_envs import analysis, topology, checks\n"
            "from etc_envs import Topology\n"
            "assert topology.Topology is Topology\n"
            "assert analysis.__name__ == 'etc_envs.analysis' and checks.UsageError\n"
            "print('ok')\n")
    assert _python(code) == "ok"


def test_envs_package_registers_even_without_the_hook():
    # a finder ahead of ours that claims gymnasium (an import hook of some tool) bypasses
    # the one-shot hook: importing the envs, as every entry point does, still registers
    code = ("import sys\nimport etc_envs\n"
            "sys.meta_path[:] = [f for f in sys.meta_path\n"
            "                    if type(f).__name__ != '_RegisterOnGymnasium']\n"
            "import gymnasium as gym\n"
            "assert 'etc_envs/LeaderFollower-v0' not in gym.registry\n"
            "import etc_envs.envs\n"
            + GYM_MAKE.format(id="etc_envs/LeaderFollower-v0"))
    assert _python(code) == "ok"


def test_envs_load_matplotlib_only_to_render():
    # every adapter's frame is drawn by etc_envs.render (matplotlib, a sixth of a second to
    # import): an env that never renders, a training worker's, does not load it
    code = ("import sys\nimport gymnasium as gym\nimport etc_envs.envs\n"
            "e = gym.make('etc_envs/LeaderFollower-v0', scenario='paper-sim-all', horizon=0.05,\n"
            "             render_mode='rgb_array')\n"
            "e.reset(seed=0)\n"
            "assert 'matplotlib' not in sys.modules and 'etc_envs.render' not in sys.modules\n"
            "assert e.render().shape == (400, 400, 3)\n"
            "assert 'etc_envs.render' in sys.modules\n"
            "print('ok')\n")
    assert _python(code) == "ok"


def test_cli_help_loads_no_rl_or_plotting_library():
    code = ("import sys\nfrom etc_envs.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as exc:\n    assert exc.code == 0\n"
            "print(sorted(m for m in ('gymnasium', 'pettingzoo', 'torch', 'stable_baselines3',\n"
            "                         'matplotlib', 'ray', 'tyro') if m in sys.modules))\n")
    assert _python(code).splitlines()[-1] == "[]"

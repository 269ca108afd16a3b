"""A type checker resolves ``etc_envs.baselines`` (issue 28, item 5).

The baseline policies once lived in a top-level folder that an import hook mapped to
``etc_envs.baselines``: no static checker follows such a hook. They are an ordinary subpackage
now, so mypy, on a user's file outside the repository, finds the module, reads its types (the
package ships ``py.typed``) and refuses a wrong use of them. The planted failure is the old
layout's: the same file against a copy of the package without ``baselines/``.

Slow (each mypy run reads numpy's and gymnasium's stubs): the second tier.
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mypy")

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "etc_envs"

USER_FILE = '''\
from etc_envs.baselines import parse_policy

reveal_type(parse_policy)
x: int = parse_policy("etc")
'''

NOT_FOUND = "Cannot find implementation or library stub"

pytestmark = pytest.mark.system


def _mypy(workdir: Path, python: str) -> subprocess.CompletedProcess[str]:
    """mypy on the user's file in ``workdir`` for the interpreter ``python`` (no config, cache)."""
    (workdir / "user.py").write_text(USER_FILE)
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--no-incremental", "--config-file", "",
         "--python-executable", python, "--no-error-summary", "user.py"],
        cwd=workdir, env={"PATH": str(Path(sys.executable).parent), "HOME": str(workdir)},
        capture_output=True, text=True, timeout=600)


def _installed_on_a_path_entry(tmp_path: Path, package: Path) -> str:
    """An interpreter that has ``package`` installed as ``etc_envs`` through a path entry.

    What a regular install or an editable one that writes a path entry (setuptools'
    ``strict`` and ``compat`` modes) gives mypy: a ``.pth`` line naming a folder that holds
    the package; here a new venv whose ``.pth`` names a folder with only a link to
    ``package`` (none of the repository's ``tests``, ``studies`` or top-level ``baselines``
    link) and this interpreter's site-packages (numpy's and gymnasium's types).
    """
    link = tmp_path / "link"
    link.mkdir()
    (link / "etc_envs").symlink_to(package, target_is_directory=True)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    python = venv / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"], check=True,
                             capture_output=True, text=True, timeout=60).stdout.strip()
    ours = [p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir()]
    (Path(purelib) / "etc_envs_test.pth").write_text("\n".join([str(link), *ours]) + "\n")
    return str(python)


def _assert_resolved(out: str) -> None:
    assert NOT_FOUND not in out, out
    revealed = [line for line in out.splitlines() if "Revealed type is" in line]
    assert len(revealed) == 1, out
    assert "TriggerPolicy" in revealed[0] and "def (spec:" in revealed[0], out
    wrong = [line for line in out.splitlines() if "user.py:4: error:" in line]
    assert len(wrong) == 1 and "[assignment]" in wrong[0], out
    assert '"TriggerPolicy"' in wrong[0] and '"int"' in wrong[0], out


def test_mypy_resolves_etc_envs_baselines_on_a_path_entry(tmp_path: Path) -> None:
    work = tmp_path / "user"
    work.mkdir()
    result = _mypy(work, _installed_on_a_path_entry(tmp_path, PACKAGE))
    assert result.returncode == 1, result.stdout + result.stderr   # the one wrong assignment
    assert all(line.startswith("user.py:") for line in result.stdout.splitlines()), \
        result.stdout   # an installed package's own errors are not the user's
    _assert_resolved(result.stdout)


def test_without_the_subpackage_mypy_cannot_find_it(tmp_path: Path) -> None:
    """The old layout's failure: no ``etc_envs/baselines/`` in the package mypy reads."""
    copy = tmp_path / "copy" / "etc_envs"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("baselines", "__pycache__",
                                                                 "data", "experiments"))
    work = tmp_path / "user"
    work.mkdir()
    result = _mypy(work, _installed_on_a_path_entry(tmp_path, copy))
    assert NOT_FOUND in result.stdout and '"etc_envs.baselines"' in result.stdout, result.stdout
    assert 'Revealed type is "Any"' in result.stdout, result.stdout


def _installed_by_finder() -> bool:
    """Whether ``etc_envs`` comes from setuptools' editable finder (an import hook)."""
    spec = importlib.util.find_spec("etc_envs")
    site = [Path(p) for p in sys.path if p.endswith("site-packages")]
    finder = any(s.glob("__editable___etc_envs*_finder.py") for s in site if s.is_dir())
    return bool(finder and spec is not None and spec.origin
                and Path(spec.origin).resolve().is_relative_to(ROOT))


@pytest.mark.xfail(_installed_by_finder(), strict=True,
                   reason="setuptools' default editable install of this flat layout is an "
                          "import hook (__editable___etc_envs_*_finder.py), which no static "
                          "checker follows: install with --config-settings "
                          "editable_mode=strict (or a regular install) for mypy to see it")
def test_mypy_resolves_etc_envs_baselines_in_this_install(tmp_path: Path) -> None:
    result = _mypy(tmp_path, sys.executable)
    _assert_resolved(result.stdout)


def test_the_public_api_type_checks() -> None:
    """``.ci/typecheck`` (pyproject's [tool.mypy]) finds no error."""
    result = subprocess.run([str(ROOT / ".ci" / "typecheck"), "--no-incremental"], cwd=ROOT,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.startswith("Success: no issues found"), result.stdout

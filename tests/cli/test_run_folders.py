"""What a stopped command leaves beside ``--out``: nothing after SIGTERM, nor (soon) after SIGKILL.

``benchmark``, ``robustness`` and ``plot paper`` write into a hidden staging folder beside
``--out`` and move the files in at the end (``etc_envs.cli._staged``). SIGTERM unwinds that
like Ctrl-C (:func:`etc_envs.runs.interruptible`), so the folder goes and ``--out`` is as it
was; SIGKILL cannot be caught, and the next run with that ``--out`` removes the folders whose
process is gone (:func:`etc_envs.runs.remove_stale_staging`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from processes import signalled

from etc_envs import runs

QUICK_BENCHMARK = ["benchmark", "--out", "o", "--quick", "--episodes", "2", "--tune-episodes",
                   "2", "--limit", "off", "--scenario", "paper-sim-all", "--horizon", "1"]
PAPER_FIGURES = ["plot", "paper", "--out", "o", "--horizon-scale", "0.1"]


def _staging(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.name.startswith(".o."))


def _start_and_signal(folder: Path, argv: list[str], sig: int) -> tuple[int, str]:
    """Start ``python -m etc_envs ARGV`` in ``folder``; once its staging folder exists, ``sig``."""
    def staged(proc: subprocess.Popen) -> None:
        deadline = time.monotonic() + 120
        while not _staging(folder):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"no staging folder appeared (exit {proc.returncode})")
            time.sleep(0.05)
        time.sleep(0.3)   # inside the work, past the folder's creation
        assert proc.poll() is None, "the command ended before it could be stopped"

    return signalled([sys.executable, "-m", "etc_envs", *argv], sig, staged, cwd=folder)


@pytest.mark.parametrize("argv", [QUICK_BENCHMARK, PAPER_FIGURES], ids=["benchmark", "paper"])
def test_sigterm_removes_the_staging_folder_and_leaves_out_as_it_was(tmp_path, argv):
    rc, err = _start_and_signal(tmp_path, argv, signal.SIGTERM)
    assert rc == runs.EXIT_TERMINATED, err
    assert err.strip().splitlines()[-1:] == ["etc-envs: terminated"], err
    assert "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == []   # no staging folder, no o/


def test_the_next_run_removes_what_sigkill_left(tmp_path):
    rc, _ = _start_and_signal(tmp_path, QUICK_BENCHMARK, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    (left,) = _staging(tmp_path)   # SIGKILL cannot be caught: the folder stays, for now
    done = subprocess.run([sys.executable, "-m", "etc_envs", *QUICK_BENCHMARK], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert not left.exists() and _staging(tmp_path) == []
    assert (tmp_path / "o" / "report.md").is_file()


def _gone_pid() -> int:
    """The id of a process that has ended (and was reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_only_this_machines_folders_of_ended_processes_are_removed(tmp_path):
    host = runs._host()
    stale = tmp_path / f".o.{host}.{_gone_pid()}.abcd_123.tmp"
    live = tmp_path / f".o.{host}.{os.getppid()}.abcd_123.tmp"
    mine = tmp_path / f".o.{host}.{os.getpid()}.abcd_123.tmp"
    other_host = tmp_path / f".o.{host}x.{_gone_pid()}.abcd_123.tmp"
    other_out = tmp_path / f".out.{host}.{_gone_pid()}.abcd_123.tmp"
    not_staging = tmp_path / ".o.notes.tmp"
    for folder in (stale, live, mine, other_host, other_out, not_staging):
        folder.mkdir()
        (folder / "report.md").write_text("x")
    (tmp_path / "o").mkdir()
    made = runs.make_staging_dir(tmp_path, "o")
    assert not stale.exists()
    assert all(p.is_dir() for p in (live, mine, other_host, other_out, not_staging))
    assert made.parent == tmp_path and made.name.startswith(f".o.{host}.{os.getpid()}.")
    assert runs._STAGING.fullmatch(made.name[len(".o"):])
    assert runs.remove_stale_staging(tmp_path, "o") == []   # its own folder is alive


def test_sigterm_handler_is_installed_once_and_never_over_anothers(monkeypatch):
    installed: dict[int, object] = {signal.SIGTERM: signal.SIG_DFL,
                                    signal.SIGINT: signal.default_int_handler}
    monkeypatch.setattr(signal, "getsignal", installed.__getitem__)
    monkeypatch.setattr(signal, "signal", installed.__setitem__)
    runs.interruptible()
    assert installed[signal.SIGTERM] is runs._on_sigterm
    with pytest.raises(runs.Terminated) as exc:
        runs._on_sigterm(signal.SIGTERM, None)
    assert exc.value.code == 143 and not isinstance(exc.value, Exception)
    assert installed[signal.SIGTERM] is signal.SIG_DFL   # a second SIGTERM ends it at once

    def theirs(signum, frame):
        pass

    installed[signal.SIGTERM] = theirs
    runs.interruptible()
    assert installed[signal.SIGTERM] is theirs
